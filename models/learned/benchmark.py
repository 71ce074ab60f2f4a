"""Benchmark of the learned maps: per-call cost at batch 1 and training time on ~5,000 tuples.

Run ``python -m models.learned.benchmark`` (``--json`` for machine-readable output). The maps have
the thesis's default sizes (2 x 256 tanh layers; NOAH 48/32). Per-call cost is the wall time of one
``velocity()`` call, median and 99th percentile over ``--calls`` calls after a warm-up, for the
numpy backend and for the torch backend (float64, ``torch.inference_mode``) with 1 torch thread
and with torch's default thread count. Training time is measured over ``--epochs`` epochs of one
seed on the synthetic two-phase demonstrations (:mod:`models.learned.synthetic`) and projected to
the map's default epoch count and to ten seeds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from models import make_action_map
from models.base import trained_map_names
from models.learned.synthetic import synthetic_demo_set

MAPS = tuple(trained_map_names())


def per_call_cost(name: str, backend: str, *, calls: int, threads: int | None = None) -> dict:
    """Median and p99 seconds of one velocity() call of an untrained default-size map."""
    import torch

    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        action_map = make_action_map(name, "panda").with_backend(backend)
        rng = np.random.default_rng(0)
        states = action_map.normalisation.state_mean + rng.normal(0, 0.3, size=(64, action_map.state_dim))
        action = np.array([0.3, -0.4])
        for i in range(50):
            action_map.velocity(states[i % 64], action, 0)
        times = np.empty(calls)
        for i in range(calls):
            start = time.perf_counter()
            action_map.velocity(states[i % 64], action, 0)
            times[i] = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous)
    return {
        "map": name,
        "backend": backend,
        "torch_threads": threads if backend == "torch" else None,
        "median_us": float(np.median(times) * 1e6),
        "p99_us": float(np.percentile(times, 99) * 1e6),
    }


def training_time(name: str, *, epochs: int, episodes: int) -> dict:
    """Seconds per epoch of one seed with default hyper-parameters, and projections."""
    from models.base import ACTION_MAPS
    from models.training import train_action_map

    import torch

    # Creating the first optimiser imports torch._dynamo (seconds); keep that out of the timing.
    torch.optim.Adam([torch.zeros(1, requires_grad=True)], fused=True)
    demos = synthetic_demo_set(n_episodes=episodes, ticks_per_phase=160, seed=7)
    default_epochs = ACTION_MAPS.get(name).config_class().epochs
    start = time.perf_counter()
    result = train_action_map(name, demos, seeds=1, epochs=epochs if name != "pca" else None)
    seconds = time.perf_counter() - start
    per_epoch = result.seeds[0].seconds / (epochs if name != "pca" else 1)
    return {
        "map": name,
        "train_tuples": result.n_train_tuples,
        "epochs_measured": epochs if name != "pca" else 1,
        "seconds_per_epoch": per_epoch,
        "default_epochs": default_epochs if name != "pca" else 1,
        "projected_seconds_one_seed": per_epoch * (default_epochs if name != "pca" else 1),
        "projected_seconds_ten_seeds": per_epoch * (default_epochs if name != "pca" else 1) * (10 if name != "pca" else 1),
        "wall_seconds_including_evaluation": seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.learned.benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="velocity() calls per measurement")
    parser.add_argument("--epochs", type=int, default=5, help="epochs measured per map for the training time")
    parser.add_argument("--episodes", type=int, default=20, help="synthetic episodes (320 ticks each; 80%% train)")
    parser.add_argument("--skip-training", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import torch

    calls = []
    for name in MAPS:
        calls.append(per_call_cost(name, "numpy", calls=args.calls))
        calls.append(per_call_cost(name, "torch", calls=args.calls, threads=1))
        calls.append(per_call_cost(name, "torch", calls=args.calls, threads=torch.get_num_threads()))
    training = [] if args.skip_training else [training_time(n, epochs=args.epochs, episodes=args.episodes) for n in MAPS]
    if args.json:
        print(json.dumps({"per_call": calls, "training": training}, indent=2))
        return 0
    print("per-call cost at batch 1 (velocity(), default sizes)")
    for row in calls:
        backend = row["backend"] + (f" ({row['torch_threads']} thr)" if row["torch_threads"] else "")
        print(f"  {row['map']:<8} {backend:<16} median {row['median_us']:8.1f} us   p99 {row['p99_us']:8.1f} us")
    if training:
        print(f"training time, one seed, {training[0]['train_tuples']} training tuples, default hyper-parameters")
        for row in training:
            print(
                f"  {row['map']:<8} {row['seconds_per_epoch']:7.2f} s/epoch -> {row['default_epochs']} epochs "
                f"{row['projected_seconds_one_seed'] / 60:6.1f} min/seed, "
                f"{row['projected_seconds_ten_seeds'] / 60:6.1f} min for 10 seeds"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
