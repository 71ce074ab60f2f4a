"""Study protocols: the file format, loading, counterbalancing, cohort allocation and plans."""

from server.protocols.allocation import CohortCount, choose_cohort, eligible_cohorts
from server.protocols.counterbalance import factor_orders, rows_for_sequence, williams_square
from server.protocols.instruments import INSTRUMENTS, Instrument, SurveyAnswerError, get_instrument
from server.protocols.loading import (
    from_snapshot,
    load_protocol,
    parse_protocol,
    registered_names,
    snapshot,
)
from server.protocols.plan import ParticipantPlan, Step, build_plan, cohort_sequence_count
from server.protocols.schema import (
    DEFAULT_COHORT,
    KnownNames,
    MapInfo,
    Protocol,
    ProtocolError,
    TaskInfo,
    resolve_checkpoint,
)

__all__ = [
    "DEFAULT_COHORT",
    "INSTRUMENTS",
    "CohortCount",
    "Instrument",
    "KnownNames",
    "MapInfo",
    "ParticipantPlan",
    "Protocol",
    "ProtocolError",
    "Step",
    "SurveyAnswerError",
    "TaskInfo",
    "build_plan",
    "choose_cohort",
    "cohort_sequence_count",
    "eligible_cohorts",
    "factor_orders",
    "from_snapshot",
    "get_instrument",
    "load_protocol",
    "parse_protocol",
    "registered_names",
    "resolve_checkpoint",
    "rows_for_sequence",
    "snapshot",
    "williams_square",
]
