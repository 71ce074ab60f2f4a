"""Options of the analysis, kept free of heavy imports so the CLI starts quickly."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from analysis.errors import AnalysisError
from analysis.stat_settings import StatSettings
from server.kernel.errors import validation_problems

AdjustMethod = Literal["holm", "bonferroni", "sidak", "holm-sidak", "simes-hochberg", "hommel", "fdr_bh", "fdr_by", "none"]
#: The p-value adjustments ``statsmodels.stats.multitest.multipletests`` offers, plus "none".
ADJUST_METHODS: tuple[str, ...] = AdjustMethod.__args__  # type: ignore[attr-defined]
ADJUST_LABELS: dict[str, str] = {
    "holm": "Holm",
    "bonferroni": "Bonferroni",
    "sidak": "Šidák",
    "holm-sidak": "Holm-Šidák",
    "simes-hochberg": "Simes-Hochberg",
    "hommel": "Hommel",
    "fdr_bh": "Benjamini-Hochberg FDR",
    "fdr_by": "Benjamini-Yekutieli FDR",
    "none": "no adjustment",
}


Conventions = Literal["default", "thesis"]
#: What each ``--conventions`` preset sets; an option given explicitly overrides its preset.
#: ``thesis`` reproduces how the thesis computed its figures: population standard deviations (its
#: StdDev column: nine 7s and one 5 give 0.600), no multiple-comparison correction, and the
#: asymptotic (t-approximation) Brunner-Munzel at every sample size; every test is two-sided.
CONVENTIONS: dict[str, dict[str, object]] = {
    "default": {"ddof": 1, "adjust": "holm", "permutation_below": 10},
    "thesis": {"ddof": 0, "adjust": "none", "permutation_below": 0},
}


class AnalysisOptions(BaseModel):
    """Options of ``teleop-study analyze``.

    Attributes:
        conventions: The preset the other options started from (see :data:`CONVENTIONS`).
        ddof: Delta degrees of freedom of ``std`` in the summary and the tables: 1 (sample std, the
            default) or 0 (population std, which reproduces the thesis's tables).
        adjust: p-value adjustment over the pairs of a metric (and inside Dunn's test).
        permutation_below: Brunner-Munzel uses its studentized permutation version when a group has
            fewer observations than this (0: the t approximation always, as the thesis did).
        alpha: Significance level for the marks and the report, and the Shapiro-Wilk level.
        seed: Seed of the Monte Carlo permutation tests.
        resamples: Monte Carlo resamples of a permutation test too large to enumerate.
        figures: Whether to draw the figures.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    conventions: Conventions = "default"
    ddof: Literal[0, 1] = 1
    adjust: AdjustMethod = "holm"
    permutation_below: int = Field(default=10, ge=0)
    alpha: float = Field(default=0.05, gt=0.0, lt=1.0)
    seed: int = 0
    resamples: int = Field(default=9_999, ge=99)
    figures: bool = True

    def settings(self) -> StatSettings:
        return StatSettings(
            alpha=self.alpha, adjust=self.adjust, permutation_below=self.permutation_below,
            resamples=self.resamples, seed=self.seed,
        )


def make_options(*, conventions: str = "default", **values: object) -> AnalysisOptions:
    """:class:`AnalysisOptions` from a conventions preset and keyword values (None values leave the
    preset's); invalid values raise :class:`AnalysisError`."""
    if conventions not in CONVENTIONS:
        raise AnalysisError(f"unknown conventions {conventions!r}; known: {', '.join(CONVENTIONS)}")
    chosen = {**CONVENTIONS[conventions], **{k: v for k, v in values.items() if v is not None}}
    try:
        return AnalysisOptions(conventions=conventions, **chosen)
    except ValidationError as exc:
        raise AnalysisError(f"invalid analysis option(s): {validation_problems(exc)}") from None
