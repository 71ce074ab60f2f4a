"""Checks before deployment (thesis §7.1): does a map keep the properties its design claims?

:func:`verify_action_map` evaluates a map on held-out demonstration states ("visited" states) and
on states perturbed around them, and reports:

* **zero drift** — ``max ‖f(x, 0)‖`` [rad/s];
* **oddness** — ``max ‖f(x, a) + f(x, -a)‖`` [rad/s] and its size relative to ``‖f(x, a)‖``;
* **linearity** — ``max ‖f(x, αa₁ + βa₂) - αf(x, a₁) - βf(x, a₂)‖`` [rad/s];
* **monotonicity in input scale** (§3.1) — whether ``‖f(x, αa)‖`` is non-decreasing for α in [0, 1];
* **Lipschitz in x** (consistency) — an empirical estimate of L [1/s]: the largest spectral norm
  of the finite-difference Jacobian ``∂f/∂x`` and the largest secant ratio
  ``‖f(x, a) - f(x', a)‖ / ‖x - x'‖`` between visited and perturbed states;
* **controllability** (Theorem 5) — rank and condition number of the stacked mode matrix
  ``B(x) = [∂f/∂a(x, 0, mode 0), ..., ∂f/∂a(x, 0, mode K-1)]`` (n × 2K) at the visited states.
  Theorem 5 makes x small-time locally controllable when B(x) has rank n; a map with 2K < n
  columns can at best reach rank 2K (Corollary 5.1's Lie brackets are not checked);
* **reversibility** (Theorem 7) — from visited states, T Euler steps of size ν with a constant
  unit action a, then T steps with ``-a`` (the mirrored sequence ``a(T + k) = -a(T - 1 - k)``).
  The measured ``‖x(0) - x(2T)‖`` [rad] is compared with the bound ``ν M (exp(T L ν) - 1)``, where
  ν [s] is the tick period of the demonstrations, T the number of steps in each half, M [rad/s] the
  largest speed ``‖f‖`` met along that trajectory and L [1/s] the largest Jacobian spectral norm
  ``‖∂f/∂x‖`` along it (the local Lipschitz constant the proof uses between consecutive and mirrored
  states). For maps that do not claim oddness, Corollary 7.1's bound
  ``(ν M + E / L)(exp(T L ν) - 1)`` with E the largest residual ``‖f(x, a) + f(x, -a)‖`` on the
  trajectory is reported instead.

A check *fails* only when the map's design claims the property (``claims``: "zero_drift", "odd",
"linear"; a linear map must also be monotone) and the measurement violates it beyond
``tolerance`` (absolute, in the check's units, scaled by ``max(1, M)`` for velocities). Non-finite
velocities always fail. Lipschitz and controllability results are reported, with a warning when the
mode matrix loses rank at some visited state; they do not fail a map. So the CAE's drift is
reported but does not fail, while the same drift in a map that claims zero drift does.

The DPC sign guard is stateful: the checks call ``reset()`` before each independent evaluation and
evaluate nearby states in sequence, as consecutive ticks would.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from models.base import ActionMap
from server.kernel.errors import DemonstrationError
from server.sim.demos import DemoSet

Status = str  # "PASS" | "FAIL" | "info" | "warn"


@dataclass
class Check:
    """One check's outcome.

    Attributes:
        name: Machine name ("finite", "zero_drift", "odd", "linear", "monotone", "lipschitz",
            "controllability", "reversibility").
        title: Human label.
        claimed: Whether the map's design claims the property (so a violation fails the map).
        status: "PASS", "FAIL" (a claimed property is violated), "info" or "warn" (not claimed).
        summary: One line for a person.
        values: The measured numbers (units in the key names).
        basis: Why the property is required, for the report ("claimed", "required", "implied by
            linear", "Theorem 7, claimed odd"); empty when it is not.
    """

    name: str
    title: str
    claimed: bool
    status: Status
    summary: str
    values: dict[str, Any] = field(default_factory=dict)
    basis: str = ""

    @property
    def failed(self) -> bool:
        return self.status == "FAIL"


@dataclass
class VerificationReport:
    """Everything :func:`verify_action_map` found; ``failed`` decides the command's exit status."""

    map_name: str
    robot: str
    task: str
    claims: list[str]
    source: str
    states: str
    n_visited: int
    n_perturbed: int
    checks: list[Check]

    @property
    def failed(self) -> bool:
        return any(c.failed for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; non-finite numbers (e.g. a vacuous bound) become None."""
        data = _finite_floats(asdict(self))
        data["failed"] = self.failed
        for check, raw in zip(self.checks, data["checks"]):
            raw["failed"] = check.failed
        return json.loads(json.dumps(data, default=_json_default))

    def format(self) -> str:
        lines = [
            f"verify {self.map_name} for robot {self.robot} (task {self.task}): {self.source}",
            f"  states: {self.states}",
            f"  claims: {', '.join(self.claims) or '(none)'}",
            "",
        ]
        width = max(len(c.title) for c in self.checks)
        for check in self.checks:
            tag = f"  [{check.basis}]" if check.claimed and check.basis else ""
            lines.append(f"  {check.status:<4}  {check.title:<{width}}  {check.summary}{tag}")
        lines.append("")
        if self.failed:
            names = ", ".join(c.title for c in self.checks if c.failed)
            lines.append(f"result: FAIL — the map violates what its design claims: {names}")
        else:
            lines.append("result: PASS — every property the map claims holds on these states")
        return "\n".join(lines)


def _finite_floats(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite_floats(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_floats(v) for v in value]
    if isinstance(value, (float, np.floating)) and not np.isfinite(value):
        return None
    return value


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


class _Evaluator:
    """Calls the map and remembers whether any output was non-finite."""

    def __init__(self, action_map: ActionMap) -> None:
        self.map = action_map
        self.calls = 0
        self.non_finite = 0

    def __call__(self, x: np.ndarray, a: np.ndarray, mode: int, *, on: ActionMap | None = None) -> np.ndarray:
        target = self.map if on is None else on
        v = np.asarray(target.velocity(np.array(x, dtype=np.float64), np.array(a, dtype=np.float64), mode), dtype=np.float64)
        self.calls += 1
        if not np.all(np.isfinite(v)):
            self.non_finite += 1
            v = np.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0)
        return v

    def reset(self, on: ActionMap | None = None) -> None:
        (self.map if on is None else on).reset()


def state_jacobian(
    evaluate: _Evaluator, x: np.ndarray, a: np.ndarray, mode: int, *, step: float = 1e-5, on: ActionMap | None = None
) -> np.ndarray:
    """Central-difference ``∂f/∂x`` (n, n) at (x, a); neighbours are evaluated in sequence."""
    n = x.shape[0]
    jacobian = np.zeros((n, n))
    for j in range(n):
        dx = np.zeros(n)
        dx[j] = step
        jacobian[:, j] = (evaluate(x + dx, a, mode, on=on) - evaluate(x - dx, a, mode, on=on)) / (2 * step)
    return jacobian


def action_jacobian(evaluate: _Evaluator, x: np.ndarray, mode: int, *, step: float = 1e-3) -> np.ndarray:
    """Central-difference ``∂f/∂a`` at a = 0, shape (n, 2) (exact for linear maps)."""
    columns = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = step
        columns.append((evaluate(x, e, mode) - evaluate(x, -e, mode)) / (2 * step))
    return np.stack(columns, axis=1)


def _spectral(matrix: np.ndarray) -> float:
    return float(np.linalg.norm(matrix, ord=2))


def verify_action_map(
    action_map: ActionMap,
    demos: DemoSet,
    *,
    held_out_episodes: list[int] | None = None,
    max_states: int = 100,
    perturbation: float = 0.05,
    n_actions: int = 8,
    reversal_steps: int | None = None,
    n_reversals: int = 12,
    tolerance: float = 1e-9,
    seed: int = 0,
    source: str = "(in memory)",
) -> VerificationReport:
    """Run every check on ``action_map``; see the module docstring.

    Args:
        action_map: The map under test.
        demos: Demonstrations of the map's robot; their states are the "visited" states.
        held_out_episodes: Episode indices to draw states from (e.g. the validation episodes of the
            training run); None for every episode.
        max_states: At most this many visited states (evenly spaced over the episodes), and as many
            perturbed ones.
        perturbation: Standard deviation of the Gaussian perturbation of visited states, in [rad]
            (clipped to the robot's joint limits when the robot is registered).
        n_actions: Actions per state for the oddness and linearity checks.
        reversal_steps: T, the Euler steps in each half of a reversal sequence; None for 0.5 s of
            ticks at the demonstrations' rate.
        n_reversals: Number of reversal sequences (start states and actions).
        tolerance: Absolute tolerance for the claimed properties, scaled by max(1, M) for
            velocities [rad/s] and used as is for states [rad].
        seed: Seed of the perturbations and the random actions.
        source: Where the map came from, for the report.
    """
    if demos.robot != action_map.robot:
        raise DemonstrationError(
            f"the demonstrations are for robot {demos.robot!r} but the {action_map.name!r} map is for "
            f"robot {action_map.robot!r}"
        )
    n = action_map.state_dim
    if len(demos.joint_names) != n:
        raise DemonstrationError(
            f"the demonstrations have {len(demos.joint_names)} joints but the map has state_dim {n}"
        )
    rng = np.random.default_rng(seed)
    episodes = list(range(len(demos.episodes))) if held_out_episodes is None else list(held_out_episodes)
    if not episodes:
        raise DemonstrationError("no demonstration episodes to draw states from")
    q = np.concatenate([demos.episodes[i].q for i in episodes]).astype(np.float64)
    visited = q[np.unique(np.linspace(0, len(q) - 1, min(max_states, len(q))).round().astype(int))]
    perturbed = visited + rng.normal(0.0, perturbation, size=visited.shape)
    limits = _joint_limits(action_map.robot, n)
    if limits is not None:
        perturbed = np.clip(perturbed, limits[0], limits[1])
    states = np.concatenate([visited, perturbed])
    tick_s = 1.0 / float(demos.tick_rate_hz)
    steps = reversal_steps if reversal_steps is not None else max(1, int(round(0.5 / tick_s)))

    angles = rng.uniform(0, 2 * np.pi, size=n_actions)
    norms = rng.uniform(0.2, 1.0, size=n_actions)
    actions = np.stack([np.cos(angles), np.sin(angles)], axis=1) * norms[:, None]  # (A, 2), ‖a‖ <= 1
    modes = list(range(action_map.n_modes))
    evaluate = _Evaluator(action_map)
    claims = set(action_map.claims)

    checks = [
        _check_drift(evaluate, states, modes, claims, tolerance),
        _check_odd(evaluate, states, modes, actions, claims, tolerance),
        _check_linear(evaluate, states, modes, actions, claims, tolerance, rng),
        _check_monotone(evaluate, visited, perturbed, modes, claims, tolerance, rng),
        _check_lipschitz(evaluate, visited, perturbed, modes, rng),
        _check_controllability(evaluate, visited, modes, n),
        _check_reversibility(evaluate, visited, modes, claims, tolerance, tick_s, steps, n_reversals, rng),
    ]
    finite = Check(
        "finite",
        "finite output",
        True,
        "PASS" if evaluate.non_finite == 0 else "FAIL",
        f"{evaluate.non_finite} of {evaluate.calls} evaluations returned NaN or inf",
        {"non_finite": evaluate.non_finite, "evaluations": evaluate.calls},
        basis="required",
    )
    held = "every episode" if held_out_episodes is None else f"episodes {', '.join(map(str, episodes))}"
    return VerificationReport(
        map_name=action_map.name,
        robot=action_map.robot,
        task=demos.task,
        claims=sorted(claims),
        source=source,
        states=(
            f"{len(visited)} demonstration states from {held} and {len(perturbed)} perturbed around them "
            f"(σ = {perturbation:g} rad)"
        ),
        n_visited=len(visited),
        n_perturbed=len(perturbed),
        checks=[finite, *checks],
    )


def _joint_limits(robot: str, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    from server.sim.robots import ROBOTS

    if robot not in ROBOTS:
        return None
    from server.sim.kinematics import robot_info

    info = robot_info(robot)
    if info.n_joints != n:
        return None
    return np.asarray(info.q_lower, dtype=np.float64), np.asarray(info.q_upper, dtype=np.float64)


def _status(claimed: bool, ok: bool) -> Status:
    if claimed:
        return "PASS" if ok else "FAIL"
    return "info"


def _check_drift(evaluate, states, modes, claims, tolerance) -> Check:
    drift = []
    for x in states:
        evaluate.reset()
        for mode in modes:
            drift.append(np.linalg.norm(evaluate(x, np.zeros(2), mode)))
    drift = np.asarray(drift)
    claimed = "zero_drift" in claims
    worst = float(drift.max())
    ok = worst <= tolerance
    return Check(
        "zero_drift",
        "zero drift",
        claimed,
        _status(claimed, ok),
        f"max ‖f(x, 0)‖ = {worst:.3g} rad/s, mean {drift.mean():.3g} rad/s over {len(states)} states × {len(modes)} modes",
        {"max_drift_rad_s": worst, "mean_drift_rad_s": float(drift.mean()), "tolerance_rad_s": tolerance},
        basis="claimed",
    )


def _check_odd(evaluate, states, modes, actions, claims, tolerance) -> Check:
    residual, magnitude = [], []
    for x in states:
        evaluate.reset()
        for mode in modes:
            for a in actions:
                forward = evaluate(x, a, mode)
                backward = evaluate(x, -a, mode)
                residual.append(np.linalg.norm(forward + backward))
                magnitude.append(np.linalg.norm(forward))
    residual, magnitude = np.asarray(residual), np.asarray(magnitude)
    scale = max(1.0, float(magnitude.max()))
    worst = float(residual.max())
    relative = float(residual.sum() / max(magnitude.sum(), 1e-300))
    claimed = "odd" in claims
    ok = worst <= tolerance * scale
    return Check(
        "odd",
        "oddness",
        claimed,
        _status(claimed, ok),
        f"max ‖f(x, a) + f(x, -a)‖ = {worst:.3g} rad/s; relative to ‖f(x, a)‖: {relative:.3g}",
        {
            "max_residual_rad_s": worst,
            "relative_residual": relative,
            "max_speed_rad_s": float(magnitude.max()),
            "tolerance_rad_s": tolerance * scale,
        },
        basis="claimed",
    )


def _check_linear(evaluate, states, modes, actions, claims, tolerance, rng) -> Check:
    errors, magnitude = [], [1.0]
    for x in states:
        evaluate.reset()
        for mode in modes:
            for _ in range(max(1, len(actions) // 2)):
                i, j = rng.integers(len(actions), size=2)
                alpha, beta = rng.uniform(-0.5, 0.5, size=2)
                combined = evaluate(x, alpha * actions[i] + beta * actions[j], mode)
                fi, fj = evaluate(x, actions[i], mode), evaluate(x, actions[j], mode)
                errors.append(np.linalg.norm(combined - alpha * fi - beta * fj))
                magnitude.append(max(np.linalg.norm(fi), np.linalg.norm(fj)))
    worst = float(np.max(errors))
    scale = float(np.max(magnitude))
    claimed = "linear" in claims
    return Check(
        "linear",
        "linearity",
        claimed,
        _status(claimed, worst <= tolerance * scale),
        f"max ‖f(x, αa₁ + βa₂) - αf(x, a₁) - βf(x, a₂)‖ = {worst:.3g} rad/s",
        {"max_error_rad_s": worst, "tolerance_rad_s": tolerance * scale},
        basis="claimed",
    )


def _check_monotone(evaluate, visited, perturbed, modes, claims, tolerance, rng) -> Check:
    alphas = np.linspace(0.0, 1.0, 11)
    states = np.concatenate([visited[::2], perturbed[::2]])
    rays, violating, worst_drop, scale = 0, 0, 0.0, 1.0
    for x in states:
        evaluate.reset()
        for mode in modes:
            for _ in range(4):
                angle = rng.uniform(0, 2 * np.pi)
                a = np.array([np.cos(angle), np.sin(angle)])
                speeds = np.array([np.linalg.norm(evaluate(x, alpha * a, mode)) for alpha in alphas])
                scale = max(scale, float(speeds.max()))
                drop = float(np.max(speeds[:-1] - speeds[1:]))
                rays += 1
                if drop > 0:
                    worst_drop = max(worst_drop, drop)
                if drop > tolerance * max(1.0, float(speeds.max())):
                    violating += 1
    claimed = "linear" in claims  # Theorem 2: a local linear map is monotone in the input scale
    status = _status(claimed, violating == 0)
    if not claimed and violating:
        status = "warn"
    return Check(
        "monotone",
        "monotonicity",
        claimed,
        status,
        f"‖f(x, αa)‖ non-decreasing in α ∈ [0, 1] on {rays - violating}/{rays} rays"
        + (f"; largest decrease {worst_drop:.3g} rad/s" if violating else ""),
        {"rays": rays, "violating_rays": violating, "largest_decrease_rad_s": worst_drop},
        basis="implied by linear (Theorem 2)",
    )


def _check_lipschitz(evaluate, visited, perturbed, modes, rng) -> Check:
    per_mode = {mode: {"jacobian": 0.0, "secant": 0.0} for mode in modes}
    unit = np.array([[1.0, 0.0], [0.0, 1.0], [-0.6, 0.8], [0.8, 0.6]])
    subset = np.unique(np.linspace(0, len(visited) - 1, min(len(visited), 40)).round().astype(int))
    for k in subset:
        for x in (visited[k], perturbed[k]):
            for mode in modes:
                for a in unit[:2]:
                    evaluate.reset()
                    evaluate(x, a, mode)
                    norm = _spectral(state_jacobian(evaluate, x, a, mode))
                    per_mode[mode]["jacobian"] = max(per_mode[mode]["jacobian"], norm)
    for x, x2 in zip(visited, perturbed):
        distance = np.linalg.norm(x2 - x)
        if distance < 1e-12:
            continue
        for mode in modes:
            for a in unit:
                evaluate.reset()
                v = evaluate(x, a, mode)
                ratio = float(np.linalg.norm(evaluate(x2, a, mode) - v) / distance)
                per_mode[mode]["secant"] = max(per_mode[mode]["secant"], ratio)
    jacobian_max = max(m["jacobian"] for m in per_mode.values())
    secant_max = max(m["secant"] for m in per_mode.values())
    estimate = max(jacobian_max, secant_max)
    by_mode = [max(per_mode[mode].values()) for mode in modes]
    summary = (
        f"empirical L ≈ {estimate:.3g} 1/s (max ‖∂f/∂x‖ {jacobian_max:.3g}, max secant {secant_max:.3g}) for ‖a‖ = 1"
    )
    if len(modes) > 1:
        summary += "; per mode " + ", ".join(f"{value:.3g}" for value in by_mode)
    return Check(
        "lipschitz",
        "Lipschitz in x",
        False,
        "info",
        summary,
        {
            "lipschitz_estimate_per_s": estimate,
            "jacobian_max_per_s": jacobian_max,
            "secant_max_per_s": secant_max,
            "per_mode_per_s": by_mode,
        },
    )


def _check_controllability(evaluate, visited, modes, n) -> Check:
    ranks, spectra, weakest = [], [], np.inf
    for x in visited:
        evaluate.reset()
        blocks = [action_jacobian(evaluate, x, mode) for mode in modes]
        stacked = np.concatenate(blocks, axis=1)  # (n, 2K)
        singular = np.linalg.svd(stacked, compute_uv=False)
        top = singular[0] if singular.size else 0.0
        ranks.append(int(np.sum(singular > max(top * 1e-6, 1e-12))))
        spectra.append(singular)
        for block in blocks:
            weakest = min(weakest, float(np.linalg.svd(block, compute_uv=False)[-1]))
    ranks = np.asarray(ranks)
    reached = int(ranks.max())
    # Condition number over the rank the map reaches at its best state (inf where it drops below).
    conditions = np.array(
        [s[0] / s[reached - 1] if reached and s[reached - 1] > max(s[0] * 1e-6, 1e-12) else np.inf for s in spectra]
    )
    spans = float(np.mean(ranks == n))
    drops = int(np.sum(ranks < reached))
    status = "warn" if drops else "info"
    summary = (
        f"stacked mode matrix ({n} × {2 * len(modes)}): rank {ranks.min()}-{reached} "
        f"(rank {n} at {spans:.0%} of states: Theorem 5's STLC condition"
        + ("" if 2 * len(modes) >= n else f"; {2 * len(modes)} columns cannot reach it")
        + f"); condition number over rank {reached}: median {np.median(conditions):.3g}, max {np.max(conditions):.3g}"
        + (f"; rank drops at {drops} state(s)" if drops else "")
    )
    return Check(
        "controllability",
        "controllability",
        False,
        status,
        summary,
        {
            "columns": 2 * len(modes),
            "min_rank": int(ranks.min()),
            "max_rank": reached,
            "fraction_rank_n": spans,
            "states_with_rank_drop": drops,
            "condition_median": _finite_or_none(float(np.median(conditions))),
            "condition_max": _finite_or_none(float(np.max(conditions))),
            "smallest_mode_singular_value_rad_s": weakest,
        },
    )


def _check_reversibility(evaluate, visited, modes, claims, tolerance, tick_s, steps, n_sequences, rng) -> Check:
    claimed = "odd" in claims
    starts = visited[np.unique(np.linspace(0, len(visited) - 1, min(n_sequences, len(visited))).round().astype(int))]
    sequences = []
    for index, x0 in enumerate(starts):
        mode = modes[index % len(modes)]
        angle = rng.uniform(0, 2 * np.pi)
        a = np.array([np.cos(angle), np.sin(angle)])
        action_sequence = [a] * steps + [-a] * steps  # a(T + k) = -a(T - 1 - k), constant a
        evaluate.reset()
        trajectory = [np.array(x0)]
        for b in action_sequence:
            trajectory.append(trajectory[-1] + tick_s * evaluate(trajectory[-1], b, mode))
        error = float(np.linalg.norm(trajectory[0] - trajectory[-1]))
        # M and L along the visited trajectory, on a copy so the map's own history is untouched.
        probe = copy.deepcopy(evaluate.map)
        probe.reset()
        speed, lipschitz, residual = 0.0, 0.0, 0.0
        for x, b in zip(trajectory[:-1], action_sequence):
            v = evaluate(x, b, mode, on=probe)
            speed = max(speed, float(np.linalg.norm(v)))
            lipschitz = max(lipschitz, _spectral(state_jacobian(evaluate, x, b, mode, on=probe)))
            if not claimed:
                residual = max(residual, float(np.linalg.norm(v + evaluate(x, -b, mode, on=probe))))
                evaluate(x, b, mode, on=probe)  # keep a stateful map's history on the trajectory
        with np.errstate(over="ignore"):
            growth = float(np.expm1(steps * lipschitz * tick_s))  # inf when the bound is vacuous
        bound = tick_s * speed * growth if speed > 0 else 0.0
        if lipschitz > 0:
            corollary = (tick_s * speed + residual / lipschitz) * growth
        else:
            corollary = residual * steps * tick_s  # the limit L -> 0 of Corollary 7.1
        sequences.append(
            {
                "mode": mode,
                "error_rad": error,
                "bound_rad": bound,
                "corollary_bound_rad": corollary,
                "M_rad_s": speed,
                "L_per_s": lipschitz,
                "E_rad_s": residual,
            }
        )
    worst = max(sequences, key=lambda s: (s["error_rad"] > s["bound_rad"] + tolerance, s["error_rad"]))
    violations = [s for s in sequences if s["error_rad"] > s["bound_rad"] + tolerance]
    max_error = max(s["error_rad"] for s in sequences)
    per_mode = [max(s["error_rad"] for s in sequences if s["mode"] == mode) for mode in sorted({s["mode"] for s in sequences})]
    values = {
        "nu_s": tick_s,
        "T_steps": steps,
        "max_error_rad": max_error,
        "per_mode_max_error_rad": per_mode,
        "sequences": sequences,
        "violations": len(violations),
    }
    if claimed:
        summary = (
            f"{len(sequences) - len(violations)}/{len(sequences)} sequences within the bound; "
            f"{'worst violation' if violations else 'largest error'} ‖x(0) - x(2T)‖ = {worst['error_rad']:.3g} rad "
            f"vs νM(exp(TLν) - 1) = {worst['bound_rad']:.3g} rad (ν = {tick_s:g} s, T = {steps}, "
            f"M = {worst['M_rad_s']:.3g} rad/s, L = {worst['L_per_s']:.3g} 1/s)"
            + ("; largest error per mode " + ", ".join(f"{e:.3g}" for e in per_mode) + " rad" if len(per_mode) > 1 else "")
        )
        status = _status(True, not violations)
    else:
        corollary_ok = all(s["error_rad"] <= s["corollary_bound_rad"] + tolerance for s in sequences)
        worst_c = max(sequences, key=lambda s: s["error_rad"])
        summary = (
            f"max ‖x(0) - x(2T)‖ = {max_error:.3g} rad (ν = {tick_s:g} s, T = {steps}); not odd, so Theorem 7 "
            f"does not apply; Corollary 7.1 bound (νM + E/L)(exp(TLν) - 1) = {worst_c['corollary_bound_rad']:.3g} rad "
            f"with E = {worst_c['E_rad_s']:.3g} rad/s" + ("" if corollary_ok else " (exceeded)")
        )
        status = "info" if corollary_ok else "warn"
    return Check(
        "reversibility", "reversibility", claimed, status, summary, values, basis="Theorem 7, claimed odd"
    )
