"""Synthetic two-phase demonstrations with a state-dependent 2-D velocity subspace.

Used by the tests and the benchmark where scripted-expert demonstrations are not wanted. Each
episode starts near a fixed home pose and has two phases, like a pick and a place:

* phase 1 ("reach"): the velocity lies in ``span(P1)``, the state moves from ``q_start`` along a
  curved minimum-jerk path to ``q_mid``;
* phase 2 ("place"): the velocity lies in ``span(P2)``, orthogonal to ``P1``, up to ``q_end``.

``P1`` and ``P2`` are fixed orthonormal (n, 2) bases, so the velocity subspace depends on where the
arm is: a state-conditioned map (SCL, DPC) can reproduce both phases with one mode, while global PCA
needs two modes (four components) for what one state-conditioned mode does. ``q̇`` is the commanded
velocity and ``q`` its Euler integral (``q[t+1] = q[t] + τ q̇[t]``), as in scripted demonstrations;
small isotropic noise is added to ``q̇``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.sim.demos import Episode, save_demos

#: A Panda-like home pose in [rad] (7 joints); other joint counts use its first n entries or zeros.
HOME = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8])


def phase_bases(n_joints: int, *, seed: int = 1234) -> tuple[np.ndarray, np.ndarray]:
    """The two orthonormal (n, 2) phase bases P1, P2 (P1 ⟂ P2), fixed by ``seed``."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(n_joints, n_joints)))
    return q[:, 0:2].copy(), q[:, 2:4].copy()


def _minimum_jerk(n_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """s(t) in [0, 1] and ds/dt·T over n_ticks samples (T is the phase duration)."""
    u = np.arange(n_ticks) / n_ticks
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = 30 * u**2 - 60 * u**3 + 30 * u**4
    return s, ds


def _phase_path(
    rng: np.random.Generator, goal: np.ndarray, n_ticks: int, duration_s: float
) -> np.ndarray:
    """Velocities (n_ticks, 2) in the phase plane for a curved path from 0 to ``goal``."""
    s, ds = _minimum_jerk(n_ticks)
    normal = np.array([-goal[1], goal[0]]) / max(np.linalg.norm(goal), 1e-9)
    # A sideways S-bend as large as the path, so each phase's velocities fill their plane.
    bend = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.3) * np.linalg.norm(goal)
    # c(s) = s·goal + bend·sin(2πs)·normal; dc/dt = (goal + 2π·bend·cos(2πs)·normal) ds/dt
    dc_ds = goal[None, :] + 2 * np.pi * bend * np.cos(2 * np.pi * s)[:, None] * normal[None, :]
    return dc_ds * (ds / duration_s)[:, None]


def synthetic_episodes(
    *,
    n_episodes: int = 8,
    n_joints: int = 7,
    ticks_per_phase: int = 250,
    tick_rate_hz: float = 100.0,
    noise: float = 0.01,
    seed: int = 0,
) -> list[Episode]:
    """Two-phase episodes (see the module docstring); ``noise`` is the q̇ noise std in [rad/s]."""
    rng = np.random.default_rng(seed)
    p1, p2 = phase_bases(n_joints)
    home = np.zeros(n_joints)
    home[: min(n_joints, HOME.size)] = HOME[: min(n_joints, HOME.size)]
    tau = 1.0 / tick_rate_hz
    duration = ticks_per_phase * tau
    episodes = []
    for index in range(n_episodes):
        q0 = home + rng.normal(0.0, 0.03, size=n_joints)
        goal1 = np.array([0.55, 0.3]) + rng.normal(0.0, 0.08, size=2)
        goal2 = np.array([0.45, -0.4]) + rng.normal(0.0, 0.08, size=2)
        qdot = np.concatenate(
            [
                _phase_path(rng, goal1, ticks_per_phase, duration) @ p1.T,
                _phase_path(rng, goal2, ticks_per_phase, duration) @ p2.T,
            ]
        )
        qdot = qdot + rng.normal(0.0, noise, size=qdot.shape)
        q = q0 + tau * np.concatenate([np.zeros((1, n_joints)), np.cumsum(qdot, axis=0)[:-1]])
        n_ticks = q.shape[0]
        gripper = np.concatenate([np.zeros(ticks_per_phase), np.ones(n_ticks - ticks_per_phase)])
        episodes.append(
            Episode(
                t=np.arange(n_ticks) * tau,
                q=q,
                qdot=qdot,
                gripper=gripper,
                ee_pos=np.zeros((n_ticks, 3)),
                seed=seed * 1000 + index,
                success=True,
            )
        )
    return episodes


def save_synthetic_demos(
    out_dir: str | Path,
    *,
    robot: str = "panda",
    task: str = "synthetic_two_phase",
    n_joints: int = 7,
    tick_rate_hz: float = 100.0,
    **kwargs,
) -> Path:
    """Write :func:`synthetic_episodes` as a demonstration directory; returns the manifest path."""
    episodes = synthetic_episodes(n_joints=n_joints, tick_rate_hz=tick_rate_hz, **kwargs)
    return save_demos(
        out_dir,
        episodes,
        task=task,
        robot=robot,
        joint_names=[f"joint{i + 1}" for i in range(n_joints)],
        tick_rate_hz=tick_rate_hz,
        source="scripted_expert",
    )


def synthetic_demo_set(*, robot: str = "panda", task: str = "synthetic_two_phase", **kwargs):
    """:func:`synthetic_episodes` as an in-memory :class:`~server.sim.demos.DemoSet`."""
    from server.sim.demos import DemoSet

    episodes = synthetic_episodes(**kwargs)
    n = episodes[0].q.shape[1]
    return DemoSet(
        task=task,
        robot=robot,
        joint_names=[f"joint{i + 1}" for i in range(n)],
        tick_rate_hz=float(kwargs.get("tick_rate_hz", 100.0)),
        source="scripted_expert",
        episodes=episodes,
    )
