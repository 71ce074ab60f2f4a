"""The fixed-rate teleoperation loop, its wall-clock scheduler and the scripted expert.

Above the simulation floor (``server.sim``: scenes, kinematics, the differential IK and the
expert's servo law) and beside the action maps (``models``); nothing here imports the live,
web, API or pilot layers. ``loop.py`` is the tick, ``pacing.py`` the one tick scheduler (live
sessions and the control benchmark keep it), ``expert.py`` the scripted expert,
``simulated_participant.py`` the simulated participant (a user model that drives the loop through
the action map, as a person would) and ``screen.py`` the screen of a map with it.
"""
