"""The protocol file format, as pydantic models.

A protocol describes one study: the consent and instruction texts, an optional practice on a held-out
map and task, the blocks (one task each, with its conditions, trial counts, time limits and surveys),
how task and condition orders are counterbalanced, and optionally between-subject cohorts that each
bring their own practice and blocks. ``study_protocols/*.yaml`` are examples; the format is described
field by field on the models below (each field's ``description``, with its unit). The same
descriptions make the JSON Schema that editors check protocol files against
(:mod:`server.protocols.json_schema`, ``teleop-study protocol schema``).

Validation happens at two levels:

* the schema itself: unknown keys (with the valid ones named), types, positive finite time limits,
  unique ids, a fixed-first prefix shorter than the condition list, a practice whose (task, map)
  combination the main blocks do not use;
* names, when a :class:`KnownNames` is passed in the validation context under ``"names"``: tasks,
  robots and action maps must be registered, a map's ``config`` must build its config dataclass, a
  map that needs trained weights must name a ``checkpoint``, and when the context also carries a
  ``"checkpoint_dir"`` each checkpoint file must exist. Missing time limits then default to the task's
  own. :func:`server.protocols.loading.parse_protocol` supplies the registries.

A stored snapshot (``Protocol.model_dump(mode="json")``) re-validates without a context, so an old
study still loads after a plug-in is renamed.
"""

from __future__ import annotations

import string
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationInfo,
    field_validator,
    model_validator,
)

from analysis.design import AnalysisPlan, survey_metric_problems
from server.kernel.errors import TeleopStudyError
from server.protocols.instruments import INSTRUMENTS, InstrumentName

SCHEMA_VERSION = 1
#: The cohort name of a protocol without between-subject cohorts.
DEFAULT_COHORT = "main"

Identifier = Annotated[
    str,
    StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,62}$"),
    Field(description="lower-case letters, digits and underscores, starting with a letter"),
]
PositiveSeconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Text = Annotated[str, StringConstraints(max_length=20_000)]


class ProtocolError(TeleopStudyError, ValueError):
    """A protocol file is malformed or names something that does not exist."""


@dataclass(frozen=True)
class MapInfo:
    """What validation needs to know about a registered action map.

    Attributes:
        config_fields: Names of the fields of the map's config dataclass.
        needs_checkpoint: The map runs on trained weights, so a condition must name a checkpoint.
        build_config: Builds the config dataclass from a dict; raises on an invalid config.
        fixed_modes: For maps that need no checkpoint, a function ``(robot, config) -> n_modes``.
        runtime_fields: For learned maps, the config fields a study may set at load time (those that
            need no retraining, such as ``n_modes``); None when any field may be set.
    """

    config_fields: frozenset[str]
    needs_checkpoint: bool
    build_config: Callable[[dict[str, Any]], object]
    fixed_modes: Callable[[str, dict[str, Any]], int] | None = None
    runtime_fields: frozenset[str] | None = None


@dataclass(frozen=True)
class TaskInfo:
    """What validation needs to know about a registered task.

    Attributes:
        time_limit_s: The task's default trial time limit in [s].
    """

    time_limit_s: float


@dataclass(frozen=True)
class KnownNames:
    """The registered plug-ins a protocol may name."""

    tasks: dict[str, TaskInfo] = field(default_factory=dict)
    robots: frozenset[str] = frozenset()
    maps: dict[str, MapInfo] = field(default_factory=dict)


def _names(info: ValidationInfo) -> KnownNames | None:
    context = info.context or {}
    return context.get("names")


def _known(kind: str, value: str, known: object) -> str:
    names = sorted(known)  # type: ignore[call-overload]
    if value not in names:
        raise ValueError(f"unknown {kind} {value!r}; known {kind}s: {', '.join(names) or '(none)'}")
    return value


class StrictModel(BaseModel):
    """Base of every protocol model: unknown keys are refused with the valid keys named."""

    model_config = ConfigDict(extra="forbid", validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _refuse_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            unknown = sorted(str(key) for key in data if key not in cls.model_fields)
            if unknown:
                raise ValueError(
                    f"unknown field(s) {', '.join(repr(k) for k in unknown)}; valid fields: "
                    f"{', '.join(cls.model_fields)}"
                )
        return data


def _scheme_shorthand(value: Any) -> Any:
    return {"scheme": value} if isinstance(value, str) else value


class Counterbalance(StrictModel):
    """How an order (of conditions in a block, or of blocks) varies between participants.

    ``fixed``: the order written in the file. ``williams``: the rows of a Williams balanced Latin
    square (n rows for even n, 2n for odd n), each first-order carry-over balanced.
    ``random_permutations``: every one of the n! orders, handed out in a seed-shuffled cycle so each is
    used equally often. ``fixed_first``: the first ``first`` entries stay in place (§4.1.3 puts mode
    switching first) and the rest follow ``then``. Written either as the scheme's name or as a mapping.
    """

    scheme: Literal["fixed", "williams", "random_permutations", "fixed_first"] = Field(
        default="fixed", description="The counterbalancing scheme (see the model's description)."
    )
    first: int = Field(default=1, ge=1, description="fixed_first: how many leading entries stay in place (a count).")
    then: Literal["williams", "random_permutations"] = Field(
        default="williams", description="fixed_first: the scheme of the remaining entries."
    )


CounterbalanceField = Annotated[
    Counterbalance,
    BeforeValidator(
        _scheme_shorthand,
        json_schema_input_type=Literal["fixed", "williams", "random_permutations", "fixed_first"] | Counterbalance,
    ),
]


def _check_order_size(order: Counterbalance, n: int, what: str) -> None:
    if order.scheme == "fixed_first" and order.first >= n:
        raise ValueError(
            f"{what}: fixed_first keeps {order.first} of {n} entries in place; it needs at least "
            f"{order.first + 1} entries"
        )
    if order.scheme == "random_permutations" and n > 8:
        raise ValueError(f"{what}: random_permutations supports at most 8 entries, got {n}; use williams")


class MapChoice(StrictModel):
    """An action map as a condition or practice uses it (each field's description says what it holds)."""

    map: str = Field(description="Registered action map name (cartesian_ms, joint_ms, scl, pca, ...).")
    checkpoint: str | None = Field(
        default=None,
        description=(
            "Trained weights, for learned maps: a file path relative to the checkpoint directory "
            "(--checkpoint-dir / TELEOP_CHECKPOINT_DIR, default the checkpoints shipped in the package, "
            "models/checkpoints), without '..', so that a protocol can name no other file on the server."
        ),
    )
    config: dict[str, Any] = Field(
        default_factory=dict,
        description=(
            "Fields of the map's config dataclass (for cartesian_ms: mode_set and speeds in [m/s] and "
            "[rad/s]). For learned maps only the fields that need no retraining (n_modes of pca and dpc); "
            "the rest come from the checkpoint."
        ),
    )
    n_modes: int | None = Field(
        default=None, ge=1, le=12,
        description=(
            "Number of modes the participant can switch between (a count). Passed to maps whose config "
            "has an n_modes field; for other maps it is checked against the map when it can be built."
        ),
    )

    @field_validator("map")
    @classmethod
    def _map_registered(cls, value: str, info: ValidationInfo) -> str:
        names = _names(info)
        return _known("action map", value, names.maps) if names is not None else value

    @field_validator("checkpoint")
    @classmethod
    def _checkpoint_inside(cls, value: str | None) -> str | None:
        if value is not None:
            checkpoint_inside_problem(value)
        return value

    @model_validator(mode="after")
    def _map_details(self, info: ValidationInfo) -> MapChoice:
        names = _names(info)
        if names is None or self.map not in names.maps:
            return self
        map_info = names.maps[self.map]
        if map_info.needs_checkpoint and not self.checkpoint:
            raise ValueError(f"action map {self.map!r} runs on trained weights: set its 'checkpoint'")
        if not map_info.needs_checkpoint and self.checkpoint:
            raise ValueError(f"action map {self.map!r} takes no checkpoint; remove {self.checkpoint!r}")
        if self.n_modes is not None and "n_modes" in map_info.config_fields:
            if self.config.get("n_modes", self.n_modes) != self.n_modes:
                raise ValueError(
                    f"n_modes {self.n_modes} disagrees with config n_modes {self.config['n_modes']}"
                )
        config = self.effective_config(map_info.config_fields)
        if map_info.runtime_fields is not None:
            fixed = sorted(set(config) - map_info.runtime_fields)
            if fixed:
                raise ValueError(
                    f"config field(s) {fixed} of action map {self.map!r} are fixed by training; a study "
                    f"may set only {sorted(map_info.runtime_fields) or 'none'}"
                )
        try:
            map_info.build_config(config)
        except (TeleopStudyError, TypeError, ValueError) as exc:
            raise ValueError(str(exc)) from None
        # Store the config the map is built with, so the snapshot is complete without the registry.
        self.config = config
        checkpoint_dir: Path | None = (info.context or {}).get("checkpoint_dir")
        if self.checkpoint and checkpoint_dir is not None:
            path = resolve_checkpoint(self.checkpoint, checkpoint_dir)
            if not path.is_file():
                raise ValueError(f"checkpoint {self.checkpoint!r} not found at {path}")
        return self

    def effective_config(self, config_fields: frozenset[str] | set[str] | None = None) -> dict[str, Any]:
        """The config dict the map is built with: ``config`` plus ``n_modes`` when the map takes it."""
        config = dict(self.config)
        if self.n_modes is not None and config_fields is not None and "n_modes" in config_fields:
            config.setdefault("n_modes", self.n_modes)
        return config


def checkpoint_inside_problem(checkpoint: str) -> None:
    """Raise ValueError unless ``checkpoint`` is a relative path that stays inside its directory."""
    pure = PurePosixPath(checkpoint.replace("\\", "/"))
    if not checkpoint.strip() or pure.is_absolute() or checkpoint.startswith("~") or ".." in pure.parts:
        raise ValueError(
            f"checkpoint {checkpoint!r} must be a relative path inside the checkpoint directory, "
            "without '..' (put the file under TELEOP_CHECKPOINT_DIR)"
        )


def resolve_checkpoint(checkpoint: str, checkpoint_dir: Path) -> Path:
    """The file a ``checkpoint:`` entry names, under ``checkpoint_dir``.

    Raises:
        ValueError: The entry is absolute, holds ``..``, or resolves (through a link) outside the
            directory.
    """
    checkpoint_inside_problem(checkpoint)
    root = Path(checkpoint_dir).resolve()
    path = (root / checkpoint).resolve()
    if not path.is_relative_to(root):
        raise ValueError(f"checkpoint {checkpoint!r} resolves outside the checkpoint directory {root}")
    return path


class Condition(MapChoice):
    """One condition of a block: an action map with its weights and config."""

    name: Identifier | None = Field(
        default=None,
        description=(
            "What the export's condition column says (analysts are unblinded). Defaults to the map name; "
            "two conditions of one block that share a map need distinct names (dpc_1mode)."
        ),
    )
    label: Annotated[str, StringConstraints(min_length=1, max_length=40)] | None = Field(
        default=None,
        description=(
            "The neutral label participants see. Defaults to the protocol's label_format with a letter "
            "that runs on across the cohort's blocks (Interface A, Interface B, ...; the second block "
            "continues with the next letter), so one session never shows two maps under one label."
        ),
    )
    notes: Text = Field(default="", description="For the experimenter; never shown to participants.")

    @model_validator(mode="after")
    def _default_name(self) -> Condition:
        if self.name is None:
            if not _is_identifier(self.map):
                raise ValueError(f"map {self.map!r} is not a valid condition name; set 'name'")
            self.name = self.map
        return self


def label_letters() -> list[str]:
    """A, B, ..., Z, AA, AB, ...: enough neutral letters for any protocol."""
    single = list(string.ascii_uppercase)
    return single + [a + b for a in single for b in single]


def _is_identifier(value: str) -> bool:
    return value[:1].isalpha() and value.islower() and all(c.isalnum() or c == "_" for c in value)


class Phase(StrictModel):
    """A run of trials of one condition."""

    trials: int = Field(ge=0, le=100, description="How many trials (a count).")
    time_limit_s: PositiveSeconds | None = Field(
        default=None, description="Each trial's limit in [s]; defaults to the task's own limit."
    )


def _survey_shorthand(value: Any) -> Any:
    return {"instruments": value} if isinstance(value, list) else value


class Surveys(StrictModel):
    """Which questionnaires a block schedules, and when. Written either as the list of instruments or
    as a mapping."""

    instruments: list[InstrumentName] = Field(
        min_length=1,
        description=(
            "The questionnaires: competence (Table B.1), likert (the 10 items of Table B.2), likert5 (the "
            "5 items of §4.1.2), nasa_tlx_raw or nasa_tlx_weighted (with the 15 pairs)."
        ),
    )
    when: Literal["after_condition", "after_block"] = Field(
        default="after_condition",
        description="after_condition (after the last trial of every condition) or after_block.",
    )
    order: Literal["fixed", "random"] = Field(
        default="fixed",
        description="fixed: as listed; random: shuffled per participant and condition, from the study seed.",
    )

    @field_validator("instruments")
    @classmethod
    def _unique(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError(f"instruments are listed twice: {value}")
        if {"nasa_tlx_raw", "nasa_tlx_weighted"} <= set(value):
            raise ValueError("schedule NASA-TLX once: nasa_tlx_raw or nasa_tlx_weighted, not both")
        return value


SurveysField = Annotated[
    Surveys, BeforeValidator(_survey_shorthand, json_schema_input_type=list[InstrumentName] | Surveys)
]


def _task_registered(value: str, info: ValidationInfo) -> str:
    names = _names(info)
    return _known("task", value, names.tasks) if names is not None else value


def _robot_registered(value: str | None, info: ValidationInfo) -> str | None:
    names = _names(info)
    if value is None or names is None:
        return value
    return _known("robot", value, names.robots)


def _default_limit(limit: float | None, task: str, info: ValidationInfo) -> float | None:
    if limit is not None:
        return limit
    names = _names(info)
    if names is not None and task in names.tasks:
        return float(names.tasks[task].time_limit_s)
    return None


class Practice(MapChoice):
    """Practice before the blocks, on a map and task combination the blocks do not use (§4.2.1)."""

    task: str = Field(description="Registered task name.")
    robot: str | None = Field(default=None, description="Registered robot; defaults to the protocol's.")
    trials: int = Field(default=1, ge=1, le=20, description="Number of practice trials (a count).")
    time_limit_s: PositiveSeconds | None = Field(
        default=None, description="Each practice trial's limit in [s]; defaults to the task's own."
    )
    allow_reset: bool | None = Field(
        default=None, description="Whether the reset button works; defaults to the protocol's."
    )
    label: Annotated[str, StringConstraints(min_length=1, max_length=40)] = Field(
        default="Practice", description="What participants see."
    )
    instructions: Text = Field(default="", description="Shown before the practice.")

    _check_task = field_validator("task")(classmethod(lambda cls, v, info: _task_registered(v, info)))
    _check_robot = field_validator("robot")(classmethod(lambda cls, v, info: _robot_registered(v, info)))

    @model_validator(mode="after")
    def _limit(self, info: ValidationInfo) -> Practice:
        self.time_limit_s = _default_limit(self.time_limit_s, self.task, info)
        return self


class Block(StrictModel):
    """One task and the conditions a participant uses on it."""

    id: Identifier = Field(description="Unique within the protocol (or cohort); a lower-case identifier.")
    task: str = Field(description="Registered task name.")
    robot: str | None = Field(default=None, description="Registered robot; defaults to the protocol's.")
    title: Annotated[str, StringConstraints(max_length=200)] | None = Field(
        default=None, description="Heading participants see; defaults to the task name."
    )
    instructions: Text = Field(default="", description="Shown before the block's first trial.")
    conditions: list[Condition] = Field(
        min_length=1, max_length=12, description="The conditions, each an action map (1 to 12)."
    )
    condition_order: CounterbalanceField = Field(
        default_factory=Counterbalance, description="How the order of conditions is counterbalanced."
    )
    training: Phase = Field(
        default_factory=lambda: Phase(trials=0),
        description="Training trials per condition (counted as practice in the export).",
    )
    test: Phase = Field(description="Test trials per condition (at least one).")
    allow_reset: bool | None = Field(
        default=None, description="Whether the reset button works; defaults to the protocol's."
    )
    surveys: SurveysField | None = Field(default=None, description="Questionnaires scheduled in this block.")

    _check_task = field_validator("task")(classmethod(lambda cls, v, info: _task_registered(v, info)))
    _check_robot = field_validator("robot")(classmethod(lambda cls, v, info: _robot_registered(v, info)))

    @field_validator("test")
    @classmethod
    def _some_tests(cls, value: Phase) -> Phase:
        if value.trials < 1:
            raise ValueError("a block needs at least one test trial per condition")
        return value

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> Block:
        names = [condition.name for condition in self.conditions]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ValueError(
                f"condition names must be unique within a block; {duplicates} repeat (set 'name' on "
                "conditions that share a map)"
            )
        labels = [c.label for c in self.conditions if c.label is not None]
        if len(set(labels)) != len(labels):
            raise ValueError(f"condition labels must be unique within a block, got {labels}")
        _check_order_size(self.condition_order, len(self.conditions), "condition_order")
        self.training.time_limit_s = _default_limit(self.training.time_limit_s, self.task, info)
        self.test.time_limit_s = _default_limit(self.test.time_limit_s, self.task, info)
        return self


class Cohort(StrictModel):
    """A between-subject group with its own practice and blocks (the Shelf cohorts of §4.2)."""

    name: Identifier = Field(description="Unique cohort name (the export's cohort column); a lower-case identifier.")
    site: Identifier | None = Field(
        default=None,
        description="Where this cohort runs (kinova_lab); enrolment at a site allocates among its cohorts.",
    )
    target_n: int | None = Field(
        default=None, ge=1,
        description="Planned number of participants (a count; reported, allocation does not stop at it).",
    )
    description: Text = Field(default="", description="For the experimenter.")
    practice: Practice | None = Field(default=None, description="Replaces the protocol's practice for this cohort.")
    blocks: list[Block] | None = Field(default=None, description="Replaces the protocol's blocks for this cohort.")
    block_order: CounterbalanceField | None = Field(
        default=None, description="Replaces the protocol's block order for this cohort."
    )


class OnlineRequirements(StrictModel):
    """What an online study asks of a participant's computer, checked in the browser before the
    consent page (a failed check is stored and shown to the experimenter), and what the panel
    needs to hear back."""

    estimated_duration_min: int | None = Field(
        default=None, ge=1, le=600,
        description="How long the whole study takes, in [min]; shown on the consent page.")
    completion_code: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = Field(
        default=None,
        description="Code shown on the final page for the participant to enter on the panel (letters, "
                    "digits, '-' and '_', at most 64).")
    require_webgl: bool = Field(
        default=True, description="Whether the browser must offer WebGL (the scene viewer needs it).")
    min_frame_rate_fps: float = Field(
        default=10.0, ge=0, le=240, allow_inf_nan=False,
        description="Frames per second, in [1/s], that the browser must draw a test scene at; 0 skips it.")
    min_window_width_px: int = Field(
        default=900, ge=0, le=10_000,
        description="Smallest browser window width, in CSS pixels [px].")
    min_window_height_px: int = Field(
        default=600, ge=0, le=10_000,
        description="Smallest browser window height, in CSS pixels [px].")
    require_controller: bool = Field(
        default=True,
        description="Whether the participant must show a working controller (press a gamepad button or a key).")


class Protocol(StrictModel):
    """A whole study: one protocol file of ``teleop-study``."""

    schema_version: Literal[1] = Field(default=SCHEMA_VERSION, description="The protocol format's version; always 1.")
    name: Identifier = Field(description="The study's name (unique in a database); a lower-case identifier.")
    title: Annotated[str, StringConstraints(min_length=1, max_length=200)] = Field(
        description="Shown to participants; must not reveal the conditions."
    )
    description: Text = Field(default="", description="For the experimenter.")
    reference: Text = Field(default="", description="Where the design comes from (a thesis section).")
    robot: str = Field(description="Registered robot; the default robot of the practice and blocks.")
    target_n: int | None = Field(
        default=None, ge=1,
        description="Planned number of participants of a protocol without cohorts (a count; reported only).",
    )
    seed: int | None = Field(
        default=None, ge=0, lt=2**63,
        description=(
            "Study seed for counterbalancing (an integer in [0, 2^63)); study create --seed overrides it, "
            "and a random one is drawn (and stored) when neither is given."
        ),
    )
    consent: Annotated[str, StringConstraints(min_length=1, max_length=50_000)] = Field(
        description="Consent text shown first; the participant must accept it."
    )
    instructions: Annotated[str, StringConstraints(min_length=1, max_length=50_000)] = Field(
        description="Instructions shown after consent."
    )
    completion_url: Annotated[str, StringConstraints(pattern=r"^https?://\S+$", max_length=2000)] | None = Field(
        default=None, description="Where participants go at the end (an online panel's completion link, http(s))."
    )
    online: OnlineRequirements | None = Field(
        default=None,
        description="The system check before consent, the estimated duration and the completion code; none runs no check.",
    )
    allow_reset: bool = Field(default=True, description="Whether the reset button works, unless a block says otherwise.")
    label_format: Annotated[str, StringConstraints(pattern=r".*\{letter\}.*", max_length=40)] = Field(
        default="Interface {letter}",
        description="Neutral label pattern; {letter} is the condition's letter (see the condition's label).",
    )
    practice: Practice | None = Field(default=None, description="Practice on a held-out map and task before the blocks.")
    blocks: list[Block] = Field(
        default_factory=list, max_length=20, description="The blocks, for every cohort that does not bring its own."
    )
    block_order: CounterbalanceField = Field(
        default_factory=Counterbalance, description="How the order of blocks is counterbalanced."
    )
    cohorts: list[Cohort] = Field(
        default_factory=list, max_length=50,
        description="Between-subject cohorts; without them everyone is in cohort main.",
    )
    analysis: AnalysisPlan | None = Field(
        default=None,
        description=(
            "The comparisons the study was designed for, pooled across tasks and cohorts; every task, "
            "cohort, condition and survey metric they name must exist in the protocol."
        ),
    )

    _check_robot = field_validator("robot")(classmethod(lambda cls, v, info: _robot_registered(v, info)))

    @model_validator(mode="after")
    def _resolve(self, info: ValidationInfo) -> Protocol:
        cohort_names = [cohort.name for cohort in self.cohorts]
        if len(set(cohort_names)) != len(cohort_names):
            raise ValueError(f"cohort names must be unique, got {cohort_names}")
        if self.cohorts and self.target_n is not None:
            raise ValueError("with cohorts, set target_n on each cohort instead of the protocol")
        if not self.cohorts and not self.blocks:
            raise ValueError("a protocol needs 'blocks', or 'cohorts' that each bring their own blocks")
        for cohort in self.cohorts:
            if not (cohort.blocks or self.blocks):
                raise ValueError(f"cohort {cohort.name!r} has no blocks and the protocol has none to share")
        for design in self.designs():
            where = f"cohort {design.name!r}: " if self.cohorts else ""
            ids = [block.id for block in design.blocks]
            if len(set(ids)) != len(ids):
                raise ValueError(f"{where}block ids must be unique, got {ids}")
            _check_order_size(design.block_order, len(design.blocks), f"{where}block_order")
            if design.practice is not None:
                used = {(b.task, c.map) for b in design.blocks for c in b.conditions}
                if (design.practice.task, design.practice.map) in used:
                    raise ValueError(
                        f"{where}practice uses map {design.practice.map!r} on task "
                        f"{design.practice.task!r}, which a block also uses; practise on a held-out "
                        "map and task combination"
                    )
        # Letters run on across a cohort's blocks (A, B, C in the first block, D, E in the next), so
        # two different maps never share a label in one participant's session.
        for design in self.designs():
            letters = iter(label_letters())
            for block in design.blocks:
                for condition in block.conditions:
                    letter = next(letters)
                    if condition.label is None:
                        condition.label = self.label_format.format(letter=letter)
        if self.analysis is not None:
            self._check_analysis(self.analysis)
        names = _names(info)
        if names is not None:
            self._check_mode_counts(names)
        return self

    def _check_analysis(self, plan: AnalysisPlan) -> None:
        """Every comparison names tasks, cohorts, conditions and survey items the protocol has."""
        runs: dict[str, dict[str, tuple[set[str], set[str]]]] = {}
        for design in self.designs():
            tasks = runs.setdefault(design.name, {})
            for block in design.blocks:
                conditions, surveyed = tasks.setdefault(block.task, (set(), set()))
                conditions.update(c.name for c in block.conditions)
                if block.surveys is not None:
                    surveyed.update(INSTRUMENTS.get(name).export_name for name in block.surveys.instruments)
        plan.check_against(runs)
        items: dict[str, set[str]] = {}
        for instrument in map(INSTRUMENTS.get, INSTRUMENTS):
            names = items.setdefault(instrument.export_name, set())
            names.update(item.name for item in instrument.items)
            names.update(composite.name for composite in instrument.composites)
        for comparison in plan.comparisons:
            problems = survey_metric_problems(comparison.metrics, items)
            if problems:
                raise ValueError(f"analysis comparison {comparison.name!r}: unknown survey metric(s): {'; '.join(problems)}")

    def _check_mode_counts(self, names: KnownNames) -> None:
        """A declared ``n_modes`` must match what a map without a checkpoint really offers."""
        choices: list[tuple[str, MapChoice, str]] = []
        for design in self.designs():
            if design.practice is not None:
                choices.append(("practice", design.practice, self.robot_of(design.practice.robot)))
            for block in design.blocks:
                for condition in block.conditions:
                    where = f"block {block.id!r} condition {condition.name!r}"
                    choices.append((where, condition, self.robot_of(block.robot)))
        checked: set[tuple[str, str, str, int]] = set()
        for where, choice, robot in choices:
            map_info = names.maps.get(choice.map)
            if choice.n_modes is None or map_info is None or map_info.fixed_modes is None:
                continue
            if "n_modes" in map_info.config_fields:
                continue
            key = (choice.map, robot, repr(sorted(choice.config.items())), choice.n_modes)
            if key in checked:
                continue
            checked.add(key)
            try:
                actual = map_info.fixed_modes(robot, dict(choice.config))
            except (TeleopStudyError, TypeError, ValueError) as exc:
                raise ValueError(f"{where}: cannot build map {choice.map!r} for robot {robot!r}: {exc}") from None
            if actual != choice.n_modes:
                raise ValueError(
                    f"{where}: n_modes is {choice.n_modes} but map {choice.map!r} with this config has "
                    f"{actual} modes on robot {robot!r}"
                )

    def designs(self) -> list[CohortDesign]:
        """Every cohort with its practice, blocks and block order resolved (``main`` without cohorts)."""
        if not self.cohorts:
            return [
                CohortDesign(DEFAULT_COHORT, None, self.target_n, self.practice, list(self.blocks), self.block_order)
            ]
        return [
            CohortDesign(
                name=cohort.name,
                site=cohort.site,
                target_n=cohort.target_n,
                practice=cohort.practice if cohort.practice is not None else self.practice,
                blocks=list(cohort.blocks or self.blocks),
                block_order=cohort.block_order if cohort.block_order is not None else self.block_order,
            )
            for cohort in self.cohorts
        ]

    def design(self, cohort: str) -> CohortDesign:
        """The resolved design of one cohort; an unknown name lists the known ones."""
        for design in self.designs():
            if design.name == cohort:
                return design
        from server.kernel.errors import UnknownNameError

        raise UnknownNameError("cohort", cohort, [d.name for d in self.designs()])

    def robot_of(self, robot: str | None) -> str:
        """A block's or practice's robot, defaulting to the protocol's."""
        return robot or self.robot

    def reset_allowed(self, allow_reset: bool | None) -> bool:
        return self.allow_reset if allow_reset is None else allow_reset


@dataclass(frozen=True)
class CohortDesign:
    """One cohort's practice, blocks and block order, after inheritance from the protocol."""

    name: str
    site: str | None
    target_n: int | None
    practice: Practice | None
    blocks: list[Block]
    block_order: Counterbalance
