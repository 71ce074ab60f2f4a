"""The survey instruments a protocol can schedule: one registry entry per instrument, carrying
everything the platform and the analysis need.

An :class:`Instrument` holds its items (question texts, anchors, labels), its scale, the layout of
the survey page that renders it (``page``), its composite scores (``composites``, computed by
:mod:`analysis.scoring`) and its labels for tables and figures (``section``, each item's
``metric_label``, each composite's ``label``). Every export writes the instruments its study
schedules to ``instruments.json`` (:func:`instruments_document`), and the analysis scores from
those (:func:`instruments_from_document`), so it keeps no copy of its own.

Adding an instrument is this one file: define it below and add it to the tuple registered with
``INSTRUMENTS.add``. Protocols may then name it, and ``tests/test_instrument_contract.py`` checks it
(definition, export round trip, scoring, labels, page) as it checks every entry.

Item names are what ``surveys.csv`` carries in its ``item`` column and what a survey submission must
answer, every item required:

* ``competence`` (thesis Table B.1), 1-7: ``user_confidence``, ``task_completion``,
  ``robot_navigation``, ``user_autonomy``. Scored as their mean.
* ``likert`` (Table B.2), 1-7: ``accuracy``, ``predictability``, ``recoverability``,
  ``adaptability``, ``control``, ``intuitiveness``, ``reliability``, ``mapping``, ``precision``,
  ``naturalness``.
* ``likert5`` (§4.1.2 and §4.1.3), 1-7: ``intuitive``, ``precise``, ``smoothness``, ``undo``,
  ``control``. The thesis gives only these keywords; the question texts are ours.
* ``nasa_tlx`` 0-100 in steps of 5: ``mental``, ``physical``, ``temporal``, ``performance``,
  ``effort``, ``frustration``. Raw TLX is their mean. When weighted, 15 more items
  ``pair:<a>|<b>`` (every pair of subscales in the order above, a before b) score 0 when the
  participant chose ``a`` as the bigger contributor to workload and 1 when they chose ``b``.

A protocol names ``nasa_tlx_raw`` or ``nasa_tlx_weighted``; both are exported as instrument
``nasa_tlx`` (the weighted one with its pair items).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from server.kernel.errors import TeleopStudyError
from server.kernel.registry import Registry


class SurveyAnswerError(TeleopStudyError, ValueError):
    """A survey submission is incomplete, has unknown items or out-of-range scores."""


@dataclass(frozen=True)
class Item:
    """One question.

    Attributes:
        name: Item name (the ``item`` column of the export).
        text: The question shown to the participant.
        low: Anchor of the lowest score.
        high: Anchor of the highest score.
        label: Short label (the slider's accessible name; the thesis's short item label).
        metric_label: The item's name in analysis tables and figures; defaults to ``label``.
        choice_label: How a weighted NASA-TLX pair choice names this subscale; defaults to ``label``.
    """

    name: str
    text: str
    low: str
    high: str
    label: str
    metric_label: str = ""
    choice_label: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "metric_label", self.metric_label or self.label)
        object.__setattr__(self, "choice_label", self.choice_label or self.label)


#: How a composite is computed from one response (implemented by :mod:`analysis.scoring`):
#: ``mean`` of every rated item (missing unless all were answered), or ``pair_weighted_mean``,
#: the weighted NASA-TLX ``Σ w_i r_i / 15`` with ``w_i`` counted from the pair choices (computed
#: only for responses that answered pairs).
CompositeRule = Literal["mean", "pair_weighted_mean"]


@dataclass(frozen=True)
class Composite:
    """A score computed from a whole response; the analysis names it ``<export_name>.<name>``.

    Attributes:
        name: ``score``, ``raw``, ``weighted``...
        rule: How it is computed (:data:`CompositeRule`).
        label: Its name in analysis tables and figures.
    """

    name: str
    rule: CompositeRule
    label: str


@dataclass(frozen=True)
class Instrument:
    """A questionnaire: its items, scale, page, scoring and labels.

    Attributes:
        name: The protocol's instrument name.
        export_name: The name in ``surveys.csv`` (two instruments may share one, as the raw and the
            weighted NASA-TLX do; they are then scored as one).
        title: Heading shown to the participant.
        items: Rated items, in display order.
        minimum: Lowest allowed score.
        maximum: Highest allowed score.
        step: Scores must be ``minimum + k * step``.
        page: The layout of ``survey.html`` that renders it: ``likert`` (a row of radio buttons per
            item) or ``tlx`` (a 0-100 slider per item, then the pair choices).
        section: Heading of its section in the analysis's summary tables.
        composites: Scores computed from a whole response, in table order after the items.
        item_noun: What its items are called in the analysis's notes ("items", "subscales").
        high_is_good: Whether a higher score means a better experience (false for workload); a
            simulated participant answers by it.
        pairs: For weighted NASA-TLX, the 15 subscale pairs ``(a, b)`` to choose between.
    """

    name: str
    export_name: str
    title: str
    items: tuple[Item, ...]
    minimum: int
    maximum: int
    step: int
    page: Literal["likert", "tlx"]
    section: str
    composites: tuple[Composite, ...] = ()
    item_noun: str = "items"
    high_is_good: bool = True
    pairs: tuple[tuple[str, str], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready definition an export carries (:func:`instruments_document`)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Instrument:
        """Rebuild an instrument from :meth:`to_dict` (lists become tuples)."""
        fields = dict(data)
        fields["items"] = tuple(Item(**item) for item in fields.get("items", ()))
        fields["composites"] = tuple(Composite(**c) for c in fields.get("composites", ()))
        fields["pairs"] = tuple(tuple(pair) for pair in fields.get("pairs", ()))
        return cls(**fields)

    @property
    def item_names(self) -> list[str]:
        """Every answer name a submission must contain, rated items first, then the pairs."""
        return [item.name for item in self.items] + [pair_item_name(a, b) for a, b in self.pairs]

    def validate_answers(self, answers: dict[str, float]) -> dict[str, float]:
        """Check a complete submission and return it as ``{item: score}`` in display order.

        Rated items must lie in ``[minimum, maximum]`` on the instrument's step; pair items must be
        0 (first subscale chosen) or 1 (second chosen). Every item is required.
        """
        expected = self.item_names
        missing = [name for name in expected if name not in answers]
        unknown = sorted(set(answers) - set(expected))
        if unknown:
            raise SurveyAnswerError(
                f"unknown item(s) {unknown} for instrument {self.name!r}; valid items: {expected}"
            )
        if missing:
            raise SurveyAnswerError(f"missing answer(s) for {missing} of instrument {self.name!r}")
        rated = {item.name for item in self.items}
        clean: dict[str, float] = {}
        for name in expected:
            value = answers[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SurveyAnswerError(f"answer to {name!r} must be a finite number, got {value!r}")
            if name in rated:
                on_step = (value - self.minimum) % self.step == 0
                if not (self.minimum <= value <= self.maximum) or not on_step:
                    raise SurveyAnswerError(
                        f"answer to {name!r} must be one of {self.minimum}..{self.maximum} in steps "
                        f"of {self.step}, got {value!r}"
                    )
            elif value not in (0, 1):
                raise SurveyAnswerError(
                    f"answer to {name!r} must be 0 (first subscale chosen) or 1 (second), got {value!r}"
                )
            clean[name] = float(value)
        return clean


def pair_item_name(first: str, second: str) -> str:
    """The item name of one weighted NASA-TLX pair choice: ``pair:<first>|<second>``."""
    return f"pair:{first}|{second}"


_AGREE = ("Strongly disagree", "Strongly agree")

INSTRUMENTS: Registry[Instrument] = Registry("instrument")

COMPETENCE = Instrument(
    name="competence",
    export_name="competence",
    title="Perceived competence",
    minimum=1,
    maximum=7,
    step=1,
    page="likert",
    section="Perceived competence",
    composites=(Composite("score", "mean", "Perceived Competence"),),
    items=(
        Item("user_confidence",
             "I feel confident in my ability to use this interface (the way the controls move the robot).",
             "Not at all true", "Very true", "User Confidence"),
        Item("task_completion", "I am capable of controlling the robot to complete the task.",
             "Not at all true", "Very true", "Task Completion"),
        Item("robot_navigation", "I am able to move the robot to desired locations.",
             "Not at all true", "Very true", "Robot Navigation"),
        Item("user_autonomy", "I am independently able to control the robot.",
             "Not at all true", "Very true", "User Autonomy"),
    ),
)

LIKERT = Instrument(
    name="likert",
    export_name="likert",
    title="Your experience with this interface",
    minimum=1,
    maximum=7,
    step=1,
    page="likert",
    section="Likert questionnaire",
    items=(
        Item("accuracy", "The robot went where I wanted it to go most of the time.", *_AGREE, "Accuracy"),
        Item("predictability", "I found the robot's behavior was predictable.", *_AGREE, "Predictability"),
        Item("recoverability", "How easy was it to undo mistakes with the system?",
             "Very difficult", "Very easy", "Recoverability"),
        Item("adaptability", "I was able to adapt to the robot's behavior during control.", *_AGREE,
             "Adaptability"),
        Item("control", "How in control of the system did you feel?", "Not at all", "Completely", "Control"),
        Item("intuitiveness", "How intuitive was the robot to control?", "Not at all", "Very", "Intuitiveness"),
        Item("reliability", "How reliable did you find the behavior of the robot while using it?",
             "Not at all", "Very", "Reliability"),
        Item("mapping", "The joystick mapping made controlling the robot easier.", *_AGREE, "Mapping"),
        Item("precision", "How precise were your commands with this interface (the way the controls move the robot)?",
             "Not at all", "Very", "Precision"),
        Item("naturalness", "How natural did you find controlling the robot?", "Not at all", "Very",
             "Naturalness"),
    ),
)

LIKERT5 = Instrument(
    name="likert5",
    export_name="likert5",
    title="Your experience with this interface",
    minimum=1,
    maximum=7,
    step=1,
    page="likert",
    section="Likert questionnaire (5 items)",
    items=(
        Item("intuitive", "How intuitive was the robot to control?", "Not at all", "Very", "Intuitive"),
        Item("precise", "How precise were the commands with this interface?", "Not at all", "Very", "Precise"),
        Item("smoothness", "How smoothly did the robot move?", "Not at all", "Very", "Smoothness"),
        Item("undo", "How easy was it to undo mistakes with the system?", "Very difficult", "Very easy", "Undo"),
        Item("control", "How in control of the system did you feel?", "Not at all", "Completely", "Control"),
    ),
)

_TLX_ITEMS = (
    Item("mental", "Mental demand: how mentally demanding was the task?", "Very low", "Very high", "Mental",
         metric_label="Mental Demand", choice_label="Mental demand"),
    Item("physical", "Physical demand: how physically demanding was the task?", "Very low", "Very high",
         "Physical", metric_label="Physical Demand", choice_label="Physical demand"),
    Item("temporal", "Temporal demand: how hurried or rushed was the pace of the task?", "Very low",
         "Very high", "Temporal", metric_label="Temporal Demand", choice_label="Temporal demand"),
    Item("performance", "Performance: how successful were you in accomplishing what you were asked to do?",
         "Perfect", "Failure", "Performance"),
    Item("effort", "Effort: how hard did you have to work to accomplish your level of performance?",
         "Very low", "Very high", "Effort"),
    Item("frustration", "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
         "Very low", "Very high", "Frustration"),
)
TLX_SUBSCALES: tuple[str, ...] = tuple(item.name for item in _TLX_ITEMS)
TLX_PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(TLX_SUBSCALES, 2))

_TLX = dict(
    export_name="nasa_tlx", title="Workload (NASA-TLX)", minimum=0, maximum=100, step=5, items=_TLX_ITEMS,
    page="tlx", section="NASA-TLX", item_noun="subscales", high_is_good=False,
)
_TLX_RAW_SCORE = Composite("raw", "mean", "NASA-TLX (raw)")
NASA_TLX_RAW = Instrument(name="nasa_tlx_raw", composites=(_TLX_RAW_SCORE,), **_TLX)
NASA_TLX_WEIGHTED = Instrument(
    name="nasa_tlx_weighted", pairs=TLX_PAIRS,
    composites=(_TLX_RAW_SCORE, Composite("weighted", "pair_weighted_mean", "NASA-TLX (weighted)")), **_TLX,
)

for _instrument in (COMPETENCE, LIKERT, LIKERT5, NASA_TLX_RAW, NASA_TLX_WEIGHTED):
    INSTRUMENTS.add(_instrument.name, _instrument)

#: What a protocol may schedule: the registered names (a ``Literal``, so pydantic lists them).
InstrumentName = Literal[tuple(INSTRUMENTS.names())]  # type: ignore[valid-type]


def get_instrument(name: str) -> Instrument:
    """The instrument called ``name``; an unknown name lists the known ones."""
    return INSTRUMENTS.get(name)


#: Format version of ``instruments.json``.
INSTRUMENTS_FORMAT = 1


def instruments_document(names: Iterable[str]) -> dict[str, Any]:
    """The ``instruments.json`` an export writes: the named instruments' definitions, by name.

    ``{"format": 1, "instruments": [<Instrument.to_dict()>, ...]}``, in registry (name) order.
    """
    wanted = set(names)
    return {
        "format": INSTRUMENTS_FORMAT,
        "instruments": [INSTRUMENTS.get(name).to_dict() for name in INSTRUMENTS.names() if name in wanted],
    }


def instruments_from_document(document: dict[str, Any]) -> list[Instrument]:
    """The instruments of an ``instruments.json`` (see :func:`instruments_document`)."""
    if not isinstance(document, dict) or document.get("format") != INSTRUMENTS_FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise TeleopStudyError(
            f"instruments.json must be a mapping with format {INSTRUMENTS_FORMAT}, got format {found!r}"
        )
    try:
        return [Instrument.from_dict(entry) for entry in document.get("instruments", [])]
    except TypeError as exc:
        raise TeleopStudyError(f"instruments.json holds a malformed instrument: {exc}") from None
