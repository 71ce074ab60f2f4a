"""Options of the analysis, kept free of heavy imports so the CLI starts quickly."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from analysis.errors import AnalysisError

if TYPE_CHECKING:
    from analysis.stats import StatSettings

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


class AnalysisOptions(BaseModel):
    """Options of ``teleop-study analyze``.

    Attributes:
        ddof: Delta degrees of freedom of ``std`` in the summary and the tables: 1 (sample std, the
            default) or 0 (population std, which reproduces the thesis's tables).
        adjust: p-value adjustment over the pairs of a metric (and inside Dunn's test).
        alpha: Significance level for the marks and the report, and the Shapiro-Wilk level.
        seed: Seed of the Monte Carlo permutation tests.
        resamples: Monte Carlo resamples of a permutation test too large to enumerate.
        figures: Whether to draw the figures.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    ddof: Literal[0, 1] = 1
    adjust: AdjustMethod = "holm"
    alpha: float = Field(default=0.05, gt=0.0, lt=1.0)
    seed: int = 0
    resamples: int = Field(default=9_999, ge=99)
    figures: bool = True

    def settings(self) -> StatSettings:
        from analysis.stats import StatSettings

        return StatSettings(alpha=self.alpha, adjust=self.adjust, resamples=self.resamples, seed=self.seed)


def make_options(**values: object) -> AnalysisOptions:
    """:class:`AnalysisOptions` from keyword values; invalid values raise :class:`AnalysisError`."""
    try:
        return AnalysisOptions(**values)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise AnalysisError(f"invalid analysis option(s): {problems}") from None
