"""Smoothness and tick-derived trial metrics (analysis.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import special

from analysis.errors import AnalysisError
from analysis.metrics import (
    log_dimensionless_jerk,
    sparc,
    tick_metrics_by_trial,
    trial_metrics_from_ticks,
    trial_smoothness,
)

# The reference profile of Balasubramanian et al.'s SPARC code (github.com/siva82kb/SPARC,
# scripts/smoothness.py docstrings):
#   >>> t = np.arange(-1, 1, 0.01); move = np.exp(-5*pow(t, 2))
#   >>> sal, _, _ = sparc(move, fs=100.)            -> '-1.41403'
#   >>> ldl = log_dimensionless_jerk(move, fs=100.)  -> '-5.81636'
T_REF = np.arange(-1, 1, 0.01)
V_REF = np.exp(-5 * T_REF**2)


def test_sparc_matches_published_reference_value():
    assert f"{sparc(V_REF, fs=100.0):.5f}" == "-1.41403"


def test_ldlj_matches_published_reference_value():
    assert f"{log_dimensionless_jerk(V_REF, fs=100.0):.5f}" == "-5.81636"


def test_smoothness_is_scale_invariant_and_penalises_submovements():
    assert sparc(7.5 * V_REF, 100.0) == pytest.approx(sparc(V_REF, 100.0))
    assert log_dimensionless_jerk(7.5 * V_REF, 100.0) == pytest.approx(log_dimensionless_jerk(V_REF, 100.0))
    two_bumps = np.exp(-40 * (T_REF + 0.4) ** 2) + np.exp(-40 * (T_REF - 0.4) ** 2)
    assert sparc(two_bumps, 100.0) < sparc(V_REF, 100.0)
    assert log_dimensionless_jerk(two_bumps, 100.0) < log_dimensionless_jerk(V_REF, 100.0)


@pytest.mark.parametrize(
    "speed",
    [np.zeros(200), np.array([1.0, 2.0]), np.array([]), np.r_[V_REF[:50], np.nan, V_REF[51:]]],
    ids=["zero", "two-samples", "empty", "nan-sample"],
)
def test_degenerate_speed_profiles_give_nan(speed):
    assert math.isnan(sparc(speed, 100.0))
    assert math.isnan(log_dimensionless_jerk(speed, 100.0))


def test_constant_speed_has_no_jerk_so_ldlj_is_nan():
    assert math.isnan(log_dimensionless_jerk(np.full(100, 0.3), 100.0))
    assert math.isnan(log_dimensionless_jerk(np.linspace(0, 1, 100), 100.0))
    assert sparc(np.full(100, 0.3), 100.0) < -1  # a rectangular pulse still has a spectrum


def test_bad_shapes_and_rates_are_rejected_with_the_expected_shape():
    with pytest.raises(AnalysisError, match=r"must be 1-D \(shape \(T,\)\), got shape \(10, 2\)"):
        sparc(np.zeros((10, 2)), 100.0)
    with pytest.raises(AnalysisError, match="fs must be a positive number"):
        log_dimensionless_jerk(V_REF, 0.0)
    with pytest.raises(AnalysisError, match=r"axes must have shape \(T, 2\), got \(5, 3\)"):
        trial_smoothness(np.zeros((5, 3)), np.zeros((5, 3)), 100.0)
    with pytest.raises(AnalysisError, match="one row per tick, got 5 and 4 rows"):
        trial_smoothness(np.zeros((5, 2)), np.zeros((4, 3)), 100.0)


def _gaussian_trajectory() -> np.ndarray:
    """Positions whose speed is exp(-5 t²) (the reference profile), moving along x."""
    x = np.sqrt(np.pi / 5) / 2 * special.erf(np.sqrt(5) * T_REF)
    return np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])


def test_trial_smoothness_uses_the_speed_of_the_trajectories():
    ee = _gaussian_trajectory()  # [m]
    axes = ee[:, :2] / np.abs(ee[:, :2]).max()  # stick deflection with the same speed profile, scaled
    result = trial_smoothness(axes, ee, 100.0)
    assert set(result) == {"joystick_sparc", "joystick_ldlj", "robot_sparc", "robot_ldlj", "joystick_smoothness", "robot_smoothness"}
    assert result["robot_sparc"] == pytest.approx(-1.41403, abs=2e-3)
    assert result["joystick_sparc"] == pytest.approx(result["robot_sparc"])
    assert result["joystick_smoothness"] == result["joystick_sparc"]
    assert result["robot_smoothness"] == result["robot_sparc"]
    assert result["robot_ldlj"] == pytest.approx(-5.81636, abs=0.05)


def test_trial_smoothness_of_a_motionless_trial_is_nan():
    result = trial_smoothness(np.zeros((300, 2)), np.ones((300, 3)), 100.0)
    assert all(math.isnan(value) for value in result.values())


def _ticks(modes: list[int], fs: float = 10.0) -> pd.DataFrame:
    n = len(modes)
    t = np.arange(n) / fs
    return pd.DataFrame(
        {"t": t, "mode": modes, "axis_0": np.sin(t), "axis_1": 0.0, "ee_x": np.cos(t), "ee_y": 0.0, "ee_z": 0.1}
    )


def test_mode_switches_and_time_per_mode():
    ticks = _ticks([0, 0, 1, 1, 1, 0, 2, 2, 2, 2]).sample(frac=1.0, random_state=1)  # order must not matter
    result = trial_metrics_from_ticks(ticks, fs=10.0)
    assert result["mode_switches"] == 3
    # each tick lasts until the next; the last one lasts 1/fs
    assert result["mode_1_time_s"] == pytest.approx(0.3)
    assert result["mode_2_time_s"] == pytest.approx(0.3)
    assert result["mode_3_time_s"] == pytest.approx(0.4)
    assert "joystick_sparc" in result and "robot_ldlj" in result


def test_modes_the_map_does_not_offer_are_nan_and_higher_modes_get_columns():
    single = trial_metrics_from_ticks(_ticks([0] * 8), fs=10.0, n_modes=1)
    assert single["mode_switches"] == 0
    assert single["mode_1_time_s"] == pytest.approx(0.8)
    assert math.isnan(single["mode_2_time_s"]) and math.isnan(single["mode_3_time_s"])
    unknown = trial_metrics_from_ticks(_ticks([0] * 8), fs=10.0)
    assert unknown["mode_2_time_s"] == 0.0 and unknown["mode_3_time_s"] == 0.0
    six = trial_metrics_from_ticks(_ticks([0, 5, 5, 4]), fs=10.0)
    assert six["mode_6_time_s"] == pytest.approx(0.2) and six["mode_5_time_s"] == pytest.approx(0.1)


def test_missing_tick_columns_are_named():
    with pytest.raises(AnalysisError, match="tick log lacks column\\(s\\) ee_z; expected at least t, mode, axis_0"):
        trial_metrics_from_ticks(_ticks([0, 0, 0]).drop(columns="ee_z"), fs=10.0)


def test_tick_metrics_by_trial_groups_by_trial_and_estimates_the_rate():
    keys = {"study": "s", "participant": "P01", "cohort": "main", "task": "shelf", "condition": "dpc"}
    first = _ticks([0, 0, 1, 1]).assign(trial=1, **keys)
    second = _ticks([0, 1, 0, 1, 0, 1], fs=20.0).assign(trial=2, **keys)
    table = tick_metrics_by_trial(pd.concat([first, second]))
    assert table["trial"].tolist() == [1, 2]
    assert table["mode_switches"].tolist() == [1, 5]
    assert table["mode_1_time_s"].tolist() == pytest.approx([0.2, 0.15])  # 20 Hz estimated from t
    with pytest.raises(AnalysisError, match="lacks trial key column\\(s\\) study"):
        tick_metrics_by_trial(first.drop(columns="study"))
