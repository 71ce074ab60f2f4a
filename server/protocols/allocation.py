"""Which cohort a new participant joins.

Between-subject cohorts are filled by *completed* participants: a new participant joins the eligible
cohort with the fewest completed participants, ties broken by the fewest allocated (so a burst of
enrolments before anyone finishes still alternates), then by the cohort's order in the protocol. A
cohort with a ``site`` takes only participants enrolled at that site; enrolment without a site may
join any cohort.
"""

from __future__ import annotations

from dataclasses import dataclass

from server.kernel.errors import UnknownNameError
from server.protocols.schema import Protocol


@dataclass(frozen=True)
class CohortCount:
    """How full a cohort is.

    Attributes:
        completed: Participants who finished every step.
        allocated: Participants ever allocated (completed, active, not started or withdrawn).
    """

    completed: int = 0
    allocated: int = 0


def eligible_cohorts(protocol: Protocol, site: str | None) -> list[str]:
    """Cohorts a participant enrolled at ``site`` may join, in protocol order."""
    designs = protocol.designs()
    if site is None:
        return [design.name for design in designs]
    names = [design.name for design in designs if design.site == site]
    if not names:
        sites = sorted({design.site for design in designs if design.site})
        raise UnknownNameError("site", site, sites)
    return names


def choose_cohort(protocol: Protocol, counts: dict[str, CohortCount], *, site: str | None = None) -> str:
    """The cohort the next participant joins (see the module docstring)."""
    names = eligible_cohorts(protocol, site)
    order = {name: index for index, name in enumerate(names)}

    def fullness(name: str) -> tuple[int, int, int]:
        count = counts.get(name, CohortCount())
        return count.completed, count.allocated, order[name]

    return min(names, key=fullness)
