"""Figures in the styles of the thesis's Figures 4.2-4.13, as PNG and SVG.

Matplotlib is used through :class:`matplotlib.figure.Figure` with the Agg canvas, so nothing touches
the global pyplot state or needs a display. Each function draws one (task, cohort) and returns the
files it wrote.

* :func:`violins`: success rate per participant, time per trial and NASA-TLX per participant, with
  the mean (diamond) and the median (bar) of each condition (Figs. 4.3, 4.5, 4.7).
* :func:`likert_radar`: medians of each Likert item per condition; a star marks an item with a
  significant test (Figs. 4.4, 4.12c).
* :func:`bars_with_ci`: means with 99% confidence intervals, t-based for continuous metrics and
  Wilson score intervals for success rates (Figs. 4.11, 4.13).
* :func:`outcome_breakdown`: the share of trials per subtask outcome with the Bernoulli std on top of
  each bar (Fig. 4.9).

Panel titles carry the p-value of the omnibus comparison: Mann-Whitney U for two conditions,
Kruskal-Wallis for three or more (tests on the per-trial or per-participant observations).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from analysis.dataset import outcome_categories
from analysis.labels import metric_label
from analysis.scoring import REGISTERED

CONFIDENCE = 0.99
BAR_METRICS: tuple[str, ...] = ("duration_s", "success", "mode_switches", "competence.score", "nasa_tlx.raw", "nasa_tlx.weighted")
_OUTCOME_NAMES = {"complete": "Complete", "just_missed_pour": "Just Missed Pour", "partial": "Partial", "failed": "Failed"}


def _colors(n: int) -> list:
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _new_figure(n_panels: int, *, width: float = 4.2, height: float = 3.8, polar: bool = False) -> tuple[Figure, list]:
    fig = Figure(figsize=(width * n_panels, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, n_panels, i + 1, projection="polar" if polar else None) for i in range(n_panels)]
    return fig, axes


def _save(fig: Figure, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    with matplotlib.rc_context({"svg.hashsalt": "teleop-study", "svg.fonttype": "none"}):
        for suffix, kwargs in ((".png", {"dpi": 150}), (".svg", {"metadata": {"Date": None}})):
            path = stem.with_suffix(suffix)
            fig.savefig(path, bbox_inches="tight", pad_inches=0.15, **kwargs)  # polar labels overhang the axes
            written.append(path)
    return written


def _p_text(tests: pd.DataFrame, metric: str, n_conditions: int) -> str:
    """``"MW p = 0.016"`` / ``"KW p < 0.001"`` for the metric, or "" when there is no p-value."""
    test = "mann_whitney" if n_conditions == 2 else "kruskal"
    rows = tests[(tests["metric"] == metric) & (tests["test"] == test)]
    if rows.empty or not np.isfinite(rows["p_value"].astype(float)).any():
        return ""
    p = float(rows["p_value"].astype(float).min()) if n_conditions == 2 else float(rows["p_value"].iloc[0])
    name = "Mann-Whitney" if n_conditions == 2 else "Kruskal-Wallis"
    return f"{name} p {'< 0.001' if p < 0.001 else f'= {p:.3f}'}"


def _values(observations: pd.DataFrame, metric: str, condition: str) -> np.ndarray:
    rows = observations[(observations["metric"] == metric) & (observations["condition"] == condition)]
    values = rows["value"].to_numpy(dtype=float)
    return values[np.isfinite(values)]


def _per_participant(observations: pd.DataFrame, metric: str, condition: str) -> np.ndarray:
    rows = observations[(observations["metric"] == metric) & (observations["condition"] == condition)]
    values = rows.groupby("participant")["value"].mean().to_numpy(dtype=float)
    return values[np.isfinite(values)]


def _violin_panel(ax, data: Sequence[np.ndarray], conditions: Sequence[str], *, title: str, ylabel: str, seed: int) -> None:
    colors = _colors(len(conditions))
    rng = np.random.default_rng(seed)
    for i, values in enumerate(data):
        if values.size == 0:
            continue
        if np.unique(values).size >= 2:
            parts = ax.violinplot([values], positions=[i], showextrema=False, widths=0.8)
            for body in parts["bodies"]:
                body.set_facecolor(colors[i])
                body.set_edgecolor("black")
                body.set_alpha(0.45)
        jitter = rng.uniform(-0.12, 0.12, values.size)
        ax.scatter(i + jitter, values, s=10, color=colors[i], edgecolor="black", linewidth=0.3, zorder=3)
        ax.hlines(np.median(values), i - 0.25, i + 0.25, color="black", linewidth=1.6, zorder=4)
        ax.scatter([i], [values.mean()], marker="D", s=36, color="white", edgecolor="black", zorder=5)
    ax.set_xticks(range(len(conditions)), conditions, rotation=20 if len(conditions) > 3 else 0)
    ax.set_xlim(-0.6, len(conditions) - 0.4)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)


def violins(observations: pd.DataFrame, tests: pd.DataFrame, conditions: Sequence[str], *, title: str, stem: Path) -> list[Path]:
    """Violin plots of success rate, time and NASA-TLX for one (task, cohort)."""
    panels = []
    if (observations["metric"] == "success").any():
        panels.append(("success", "Success rate per participant", "success rate", True))
    if (observations["metric"] == "duration_s").any():
        panels.append(("duration_s", "Time per trial", "time [s]", False))
    for metric in ("nasa_tlx.raw", "nasa_tlx.weighted"):
        if (observations["metric"] == metric).any():
            panels.append((metric, metric_label(metric), "workload (0-100)", True))
    if not panels:
        return []
    fig, axes = _new_figure(len(panels))
    for k, (ax, (metric, label, ylabel, per_participant)) in enumerate(zip(axes, panels)):
        data = [(_per_participant if per_participant else _values)(observations, metric, c) for c in conditions]
        p = _p_text(tests, metric, len(conditions))
        test_basis = " (test on trials)" if metric == "success" and p else ""
        _violin_panel(ax, data, conditions, title=label + (f"\n{p}{test_basis}" if p else ""), ylabel=ylabel, seed=k)
        if metric == "success":
            ax.set_ylim(-0.05, 1.05)
    fig.suptitle(f"{title} (diamond: mean, bar: median, dots: observations)")
    return _save(fig, stem)


def likert_radar(observations: pd.DataFrame, tests: pd.DataFrame, conditions: Sequence[str], *, instrument: str, title: str, stem: Path) -> list[Path]:
    """Radar plot of the median answer to each item of ``instrument`` (``likert`` or ``likert5``)."""
    prefix = f"{instrument}."
    present = sorted({m[len(prefix):] for m in observations["metric"] if str(m).startswith(prefix)})
    if not present:
        return []
    canonical = REGISTERED[instrument].items
    items = [i for i in canonical if i in present] + [i for i in present if i not in canonical]
    significant = tests[tests["significant"]]
    starred = {m[len(prefix):] for m in significant["metric"] if str(m).startswith(prefix)}
    fig, (ax,) = _new_figure(1, width=6.5, height=6.0, polar=True)
    ax.set_theta_offset(np.pi / 2)  # first item at the top, then clockwise
    ax.set_theta_direction(-1)
    angles = np.linspace(0, 2 * np.pi, len(items), endpoint=False)
    closed = np.append(angles, angles[:1])
    for color, condition in zip(_colors(len(conditions)), conditions):
        medians = np.array([np.median(v) if (v := _values(observations, prefix + item, condition)).size else np.nan for item in items])
        if not np.isfinite(medians).any():
            continue
        ax.plot(closed, np.append(medians, medians[:1]), color=color, linewidth=1.8, label=condition)
        ax.fill(closed, np.append(medians, medians[:1]), color=color, alpha=0.12)
    ax.set_xticks(angles, [metric_label(prefix + item) + (" *" if item in starred else "") for item in items])
    ax.set_ylim(0, 7)
    ax.set_yticks(range(1, 8))
    ax.set_rlabel_position(180 / len(items))  # between the first two spokes
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncols=min(len(conditions), 4), fontsize=9)
    ax.set_title(title + ("\n* significant test (see tests.csv)" if starred else ""), fontsize=10, pad=24)
    return _save(fig, stem)


def _interval(values: np.ndarray, *, bernoulli: bool) -> tuple[float, float, float]:
    """(mean, lower, upper) with a 99% CI; NaN bounds when undefined."""
    n = values.size
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(values.mean())
    if bernoulli:
        ci = stats.binomtest(int(round(values.sum())), n).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
        return mean, float(ci.low), float(ci.high)
    if n < 2 or np.all(values == values[0]):
        return mean, mean, mean
    low, high = stats.t.interval(CONFIDENCE, n - 1, loc=mean, scale=stats.sem(values))
    return mean, float(low), float(high)


def bars_with_ci(observations: pd.DataFrame, tests: pd.DataFrame, conditions: Sequence[str], *, title: str, stem: Path) -> list[Path]:
    """Bars of the condition means with 99% confidence intervals for the headline metrics."""
    metrics = [m for m in BAR_METRICS if (observations["metric"] == m).any()]
    if not metrics:
        return []
    fig, axes = _new_figure(len(metrics), width=3.6)
    colors = _colors(len(conditions))
    for ax, metric in zip(axes, metrics):
        means, lows, highs = [], [], []
        for condition in conditions:
            values = _values(observations, metric, condition)
            mean, low, high = _interval(values, bernoulli=metric == "success")
            means.append(mean)
            lows.append(mean - low)
            highs.append(high - mean)
        x = np.arange(len(conditions))
        ax.bar(x, np.nan_to_num(means), color=colors, edgecolor="black", linewidth=0.6)
        ax.errorbar(x, means, yerr=[np.nan_to_num(lows), np.nan_to_num(highs)], fmt="none", ecolor="black", capsize=4, linewidth=1.2)
        ax.set_xticks(x, conditions, rotation=20 if len(conditions) > 3 else 0)
        p = _p_text(tests, metric, len(conditions))
        ax.set_title(metric_label(metric) + (f"\n{p}" if p else ""), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        if metric == "success":
            ax.set_ylim(0, 1.05)
    fig.suptitle(f"{title} (bars: mean, black: 99% CI)")
    return _save(fig, stem)


def outcome_breakdown(trials: pd.DataFrame, conditions: Sequence[str], *, title: str, stem: Path) -> list[Path]:
    """Share of non-practice trials per subtask outcome and condition, with Bernoulli std bars."""
    test_trials = trials[~trials["practice"]] if "practice" in trials.columns else trials
    if "outcome" not in test_trials.columns or test_trials["outcome"].isna().all():
        return []
    categories = outcome_categories(test_trials["outcome"])
    fig, (ax,) = _new_figure(1, width=1.6 + 1.4 * len(categories), height=4.2)
    width = 0.8 / max(len(conditions), 1)
    x = np.arange(len(categories))
    top = 100.0
    for i, (color, condition) in enumerate(zip(_colors(len(conditions)), conditions)):
        outcomes = test_trials.loc[(test_trials["condition"] == condition) & test_trials["outcome"].notna(), "outcome"]
        if outcomes.empty:
            continue
        share = np.array([(outcomes == c).mean() for c in categories])
        std = np.sqrt(share * (1 - share))
        offset = (i - (len(conditions) - 1) / 2) * width
        ax.bar(x + offset, 100 * share, width, color=color, edgecolor="black", linewidth=0.6, label=f"{condition} (n={outcomes.size})")
        # the bars stay inside [0, 100] %; the label states the full std
        below, above = np.minimum(std, share), np.minimum(std, 1 - share)
        ax.errorbar(x + offset, 100 * share, yerr=[100 * below, 100 * above], fmt="none", ecolor="black", capsize=3, linewidth=1)
        for xi, yi, ai, si in zip(x + offset, 100 * share, 100 * above, 100 * std):
            ax.text(xi, yi + ai + 1.5, f"±{si:.0f}", ha="center", va="bottom", fontsize=7)
            top = max(top, yi + ai)
    ax.set_xticks(x, [_OUTCOME_NAMES.get(c, c.replace("_", " ").title()) for c in categories])
    ax.set_ylabel("trials [%]")
    ax.set_ylim(0, top + 22)
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=8, loc="upper right", ncols=min(len(conditions), 3))
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(f"{title}\nerror bars and labels: Bernoulli std sqrt(p(1-p))", fontsize=10)
    return _save(fig, stem)
