"""How the statistical tests are run (:class:`StatSettings`), apart from the tests themselves.

Its own small module so that :mod:`analysis.options` can build it without importing
:mod:`analysis.stats` (which imports the options' labels): the two would otherwise import each other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StatSettings:
    """How the tests are run.

    Attributes:
        alpha: Significance level, also the Shapiro-Wilk level that gates Welch's t-test.
        adjust: p-value adjustment over the pairs of a family.
        permutation_below: Brunner-Munzel uses its permutation version when a group has fewer
            observations than this.
        exact_limit: The permutation distribution is enumerated exactly when it has at most this
            many splits of the pooled sample; otherwise it is sampled.
        resamples: Number of Monte Carlo resamples when the distribution is sampled.
        seed: Seed of the Monte Carlo resampling.
    """

    alpha: float = 0.05
    adjust: str = "holm"
    permutation_below: int = 10
    exact_limit: int = 50_000
    resamples: int = 9_999
    seed: int = 0
