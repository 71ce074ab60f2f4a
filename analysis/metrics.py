"""Per-trial metrics computed from tick logs: smoothness, mode switches and time per mode.

The exporter calls these functions when it writes ``trials.csv``; the analysis calls them again when
an export directory also holds the tick logs. Their signatures are stable.

Smoothness
----------
Two published measures of movement smoothness (Balasubramanian, Melendez-Calderon, Roby-Brami and
Burdet, "On the analysis of movement smoothness", J. NeuroEng. Rehabil. 12:112, 2015) are computed
on two speed profiles:

* **joystick**: the speed of the stick's deflection, ``‖d a(t) / dt‖`` in [1/s], where ``a(t)`` is the
  2-axis deflection in [-1, 1]² (columns ``axis_0``, ``axis_1``). This is the speed of the stick
  trajectory the participant's thumb draws.
* **robot**: the end-effector speed ``‖d p(t) / dt‖`` in [m/s], where ``p(t)`` is the TCP position
  (columns ``ee_x``, ``ee_y``, ``ee_z``).

Derivatives are central finite differences (:func:`numpy.gradient`) at the tick rate.

Both :func:`sparc` and :func:`log_dimensionless_jerk` are dimensionless and negative; closer to zero
is smoother. ``trials.csv`` carries both (``joystick_sparc``, ``joystick_ldlj``, ``robot_sparc``,
``robot_ldlj``), and **the columns ``joystick_smoothness`` and ``robot_smoothness`` hold SPARC**.

A measure that is undefined for the signal (too few samples, a speed that is zero throughout, a
speed with zero jerk, non-finite samples) is NaN; nothing raises on degenerate data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from analysis.errors import AnalysisError

#: Tick-log columns that :func:`trial_metrics_from_ticks` reads.
TICK_COLUMNS: tuple[str, ...] = ("t", "mode", "axis_0", "axis_1", "ee_x", "ee_y", "ee_z")

#: Columns that identify one trial in a tick log (as in ``trials.csv``).
TRIAL_KEYS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition", "trial")

#: Mode-time columns always written, even for maps with fewer modes (``mode_1_time_s`` ...).
MIN_MODE_COLUMNS = 3


def _speed_profile(speed: Sequence[float] | np.ndarray, fs: float) -> np.ndarray | None:
    """The speed as a finite 1-D float array, or None when no smoothness measure is defined."""
    values = np.asarray(speed, dtype=float)
    if values.ndim != 1:
        raise AnalysisError(f"a speed profile must be 1-D (shape (T,)), got shape {values.shape}")
    if not (math.isfinite(fs) and fs > 0):
        raise AnalysisError(f"the sampling rate fs must be a positive number in [Hz], got {fs!r}")
    if values.size < 3 or not np.all(np.isfinite(values)):
        return None
    return values


def sparc(
    speed: Sequence[float] | np.ndarray,
    fs: float,
    padlevel: int = 4,
    fc: float = 10.0,
    amp_th: float = 0.05,
) -> float:
    """Spectral arc length (SPARC) of a speed profile.

    The magnitude spectrum of the zero-padded speed is normalised by its peak. The arc length of that
    curve is taken over the band from the first to the last frequency, at or below ``fc``, whose
    magnitude reaches ``amp_th``, with the frequency axis normalised to that band. SPARC is the
    negative arc length.

    Args:
        speed: Speed profile, shape (T,), any unit (SPARC is dimensionless).
        fs: Sampling rate in [Hz].
        padlevel: The FFT length is ``2 ** (ceil(log2(T)) + padlevel)``.
        fc: Upper cut-off frequency of the band in [Hz].
        amp_th: Amplitude threshold on the normalised magnitude spectrum, in (0, 1).

    Returns:
        SPARC (≤ -1 for a defined value), or NaN when the speed has fewer than 3 samples, a
        non-finite sample, or is zero throughout.
    """
    values = _speed_profile(speed, fs)
    if values is None:
        return math.nan
    n_fft = int(2 ** (math.ceil(math.log2(values.size)) + padlevel))
    magnitude = np.abs(np.fft.rfft(values, n_fft))  # (n_fft // 2 + 1,), 0 .. fs/2
    peak = magnitude.max()
    if not peak > 0:
        return math.nan
    magnitude = magnitude / peak
    frequency = np.arange(magnitude.size) * (fs / n_fft)  # [Hz]
    in_band = frequency <= fc
    frequency, magnitude = frequency[in_band], magnitude[in_band]
    above = np.flatnonzero(magnitude >= amp_th)
    if above.size == 0:
        return math.nan
    first, last = above[0], above[-1] + 1
    frequency, magnitude = frequency[first:last], magnitude[first:last]
    if frequency.size < 2:
        return math.nan
    band = frequency[-1] - frequency[0]
    arc = np.sqrt((np.diff(frequency) / band) ** 2 + np.diff(magnitude) ** 2)
    return float(-arc.sum())


def log_dimensionless_jerk(speed: Sequence[float] | np.ndarray, fs: float) -> float:
    """Log dimensionless jerk (LDLJ) of a speed profile.

    ``LDLJ = -ln( D³ / v_peak² · ∫ (d²v/dt²)² dt )`` with the movement duration ``D = T / fs``, the
    peak speed ``v_peak = max |v|``, the jerk from second differences of the speed, and the integral
    as a sum times ``1 / fs``.

    Args:
        speed: Speed profile, shape (T,), any unit (LDLJ is dimensionless).
        fs: Sampling rate in [Hz].

    Returns:
        LDLJ, or NaN when the speed has fewer than 3 samples, a non-finite sample, a zero peak, or
        zero jerk throughout (a constant or linearly changing speed).
    """
    values = _speed_profile(speed, fs)
    if values is None:
        return math.nan
    dt = 1.0 / fs  # [s]
    peak = np.abs(values).max()
    if not peak > 0:
        return math.nan
    duration = values.size * dt  # [s]
    second_difference = np.diff(values, 2)  # (T - 2,)
    if np.abs(second_difference).max() <= 1e-12 * peak:  # zero jerk up to round-off
        return math.nan
    jerk = second_difference / dt**2
    jerk_integral = float(np.sum(jerk**2) * dt)
    return float(-math.log(duration**3 / peak**2 * jerk_integral))


def _speed(positions: np.ndarray, fs: float) -> np.ndarray:
    """Speed ``‖dx/dt‖`` of a (T, d) trajectory by central differences, shape (T,)."""
    if positions.shape[0] < 2:
        return np.full(positions.shape[0], np.nan)
    velocity = np.gradient(positions, 1.0 / fs, axis=0)  # (T, d)
    return np.linalg.norm(velocity, axis=1)


def trial_smoothness(axes: np.ndarray, ee_pos: np.ndarray, fs: float) -> dict[str, float]:
    """SPARC and LDLJ of one trial's joystick and end-effector trajectories.

    Args:
        axes: Joystick deflection per tick, shape (T, 2), in [-1, 1].
        ee_pos: End-effector (TCP) position per tick, shape (T, 3), in [m].
        fs: Tick rate in [Hz].

    Returns:
        ``joystick_sparc``, ``joystick_ldlj``, ``robot_sparc``, ``robot_ldlj``, and
        ``joystick_smoothness`` / ``robot_smoothness``, which repeat the SPARC values (the
        definition of those ``trials.csv`` columns). Undefined values are NaN.
    """
    axes = np.asarray(axes, dtype=float)
    ee_pos = np.asarray(ee_pos, dtype=float)
    if axes.ndim != 2 or axes.shape[1] != 2:
        raise AnalysisError(f"axes must have shape (T, 2), got {axes.shape}")
    if ee_pos.ndim != 2 or ee_pos.shape[1] != 3:
        raise AnalysisError(f"ee_pos must have shape (T, 3), got {ee_pos.shape}")
    if axes.shape[0] != ee_pos.shape[0]:
        raise AnalysisError(
            f"axes and ee_pos must have one row per tick, got {axes.shape[0]} and {ee_pos.shape[0]} rows"
        )
    joystick_speed = _speed(axes, fs)  # [1/s]
    robot_speed = _speed(ee_pos, fs)  # [m/s]
    result = {
        "joystick_sparc": sparc(joystick_speed, fs),
        "joystick_ldlj": log_dimensionless_jerk(joystick_speed, fs),
        "robot_sparc": sparc(robot_speed, fs),
        "robot_ldlj": log_dimensionless_jerk(robot_speed, fs),
    }
    result["joystick_smoothness"] = result["joystick_sparc"]
    result["robot_smoothness"] = result["robot_sparc"]
    return result


def mode_time_columns(n: int) -> list[str]:
    """``["mode_1_time_s", ..., "mode_<n>_time_s"]``: tick mode ``k`` (0-based) is column ``k + 1``."""
    return [f"mode_{k + 1}_time_s" for k in range(n)]


def trial_metrics_from_ticks(
    ticks: pd.DataFrame, fs: float, *, n_modes: int | None = None
) -> dict[str, float]:
    """Every tick-derived metric of one trial.

    Args:
        ticks: One trial's tick records (the control loop's columns; see :data:`TICK_COLUMNS` for
            the ones read), one row per tick, in any order (sorted by ``t`` here).
        fs: Tick rate in [Hz]; used for the smoothness measures and as the duration of the last tick.
        n_modes: Number of modes the condition's action map offers. Columns of modes the map does
            not have are NaN (shown as "-" in the tables); when None, unvisited modes count 0 s.

    Returns:
        ``mode_switches`` (the number of ticks whose ``mode`` differs from the previous tick's),
        ``mode_1_time_s`` ... ``mode_<K>_time_s`` with ``K = max(3, n_modes, highest mode + 1)``
        (each tick lasts until the next one; the last lasts ``1 / fs``; tick ``mode`` is 0-based, so
        ``mode == 0`` is ``mode_1_time_s``), and the keys of :func:`trial_smoothness`.
    """
    missing = [column for column in TICK_COLUMNS if column not in ticks.columns]
    if missing:
        raise AnalysisError(
            f"tick log lacks column(s) {', '.join(missing)}; expected at least {', '.join(TICK_COLUMNS)}"
        )
    ordered = ticks.sort_values("t", kind="stable")
    t = ordered["t"].to_numpy(dtype=float)  # (T,) [s]
    mode = ordered["mode"].to_numpy(dtype=float)
    result: dict[str, float] = {}
    if t.size == 0:
        result["mode_switches"] = math.nan
        for column in mode_time_columns(max(MIN_MODE_COLUMNS, n_modes or 0)):
            result[column] = math.nan
    else:
        finite_mode = mode[np.isfinite(mode)].astype(int)
        result["mode_switches"] = float(np.count_nonzero(np.diff(finite_mode) != 0))
        highest = int(finite_mode.max()) + 1 if finite_mode.size else 0
        n_columns = max(MIN_MODE_COLUMNS, n_modes or 0, highest)
        tick_duration = np.append(np.diff(t), 1.0 / fs)  # (T,) [s]
        for k, column in enumerate(mode_time_columns(n_columns)):
            if n_modes is not None and k >= n_modes:
                result[column] = math.nan
            else:
                result[column] = float(tick_duration[mode == k].sum())
    axes = ordered[["axis_0", "axis_1"]].to_numpy(dtype=float)
    ee_pos = ordered[["ee_x", "ee_y", "ee_z"]].to_numpy(dtype=float)
    result.update(trial_smoothness(axes, ee_pos, fs))
    return result


def estimate_tick_rate(t: np.ndarray) -> float:
    """Tick rate in [Hz] from tick times in [s]: one over the median interval (NaN if undefined)."""
    intervals = np.diff(np.sort(np.asarray(t, dtype=float)))
    intervals = intervals[np.isfinite(intervals) & (intervals > 0)]
    if intervals.size == 0:
        return math.nan
    return float(1.0 / np.median(intervals))


def tick_metrics_by_trial(
    ticks: pd.DataFrame, *, fs: float | None = None, keys: Sequence[str] = TRIAL_KEYS
) -> pd.DataFrame:
    """:func:`trial_metrics_from_ticks` for every trial of a tick log.

    Args:
        ticks: Tick records of many trials, with the trial-key columns ``keys``.
        fs: Tick rate in [Hz]; None estimates it per trial from ``t`` (see :func:`estimate_tick_rate`).
        keys: Columns that identify a trial.

    Returns:
        One row per trial: the key columns, then the metric columns.
    """
    missing = [key for key in keys if key not in ticks.columns]
    if missing:
        raise AnalysisError(
            f"tick log lacks trial key column(s) {', '.join(missing)}; expected {', '.join(keys)}"
        )
    rows = []
    for key_values, trial_ticks in ticks.groupby(list(keys), sort=False, dropna=False, observed=True):
        rate = fs if fs is not None else estimate_tick_rate(trial_ticks["t"].to_numpy())
        if not (math.isfinite(rate) and rate > 0):
            continue
        row = dict(zip(keys, key_values if isinstance(key_values, tuple) else (key_values,)))
        row.update(trial_metrics_from_ticks(trial_ticks, rate))
        rows.append(row)
    return pd.DataFrame(rows)
