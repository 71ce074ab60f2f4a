"""Registered tasks. Importing this package registers every built-in task.

A new task is one module here with ``@register_task`` (imported below); ``base.py`` has the
``Task`` interface, ``_table_objects.py`` what the tasks with free objects on the table share
(binding, jittered reset, latched status, table rules, the top-down grasp) and ``_containers.py``
the cups, beans and containers of the pouring tasks.
"""

from server.sim.tasks import barrier as _barrier  # noqa: F401  (registers "barrier")
from server.sim.tasks import pick_place as _pick_place  # noqa: F401  (registers "pick_place")
from server.sim.tasks import pick_pour_place as _pick_pour_place  # noqa: F401
from server.sim.tasks import pouring as _pouring  # noqa: F401  (registers "pouring")
from server.sim.tasks import practice_blocks as _practice_blocks  # noqa: F401
from server.sim.tasks import shelf as _shelf  # noqa: F401  (registers "shelf")
from server.sim.tasks import table_cleaning as _table_cleaning  # noqa: F401
from server.sim.tasks.base import (
    TASKS,
    Task,
    TaskStatus,
    Waypoint,
    get_task,
    register_task,
    task_names,
)

__all__ = ["TASKS", "Task", "TaskStatus", "Waypoint", "get_task", "register_task", "task_names"]
