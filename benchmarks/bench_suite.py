"""The suite's learned runs batched against one at a time.

Usage::

    python -m benchmarks.bench_suite [--agents td3_paths ppo_lstm_paths ...] [--seeds 5]
                                     [--duration 100] [--rounds 2]

For each of ``--agents`` (shipped versions: each runs with its training seeds, as the suite
runs them) and ``--seeds`` evaluation seeds, the runs of the suite's nominal square and
hidden-slip (memory) square variants for ``--duration`` s, once as the suite's worker runs
them by default (:func:`scenarios.experiment.run_together`: one batched episode for all) and
once one after another (:func:`scenarios.experiment.run_one`, ``--unbatched``), the two
alternating for ``--rounds`` rounds so that both see the same machine load, after a second of
each controller in both modes (policies loaded, kernels compiled). Prints the runs,
each mode's median wall time (s) and the speed-up, and the largest relative difference of
pos_rmse between the modes.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np
import torch

from controllers import registry
from controllers.agents import line_seeds
from learning.deploy.integrity import AGENT_DIR
from scenarios.experiment import run_one, run_together
from scenarios.suite_plan import build_tests
from sim.runner import run_episode, run_episodes

DEFAULT_AGENTS = ("td3_paths", "ppo_lstm_paths", "td3_lstm_paths", "nmpc_distilled")


def suite_runs(agents, seeds: int, duration: float) -> list[tuple]:
    """``(controller, experiment, seed)`` of every agent's training seeds on the nominal and
    memory squares, ``duration`` s each."""
    tests = build_tests()
    variants = [v for v in tests["square"] if v.name == "nominal"]
    variants += [v for v in tests["memory"] if v.reference == "square"]
    experiments = [replace(v, duration=duration).experiment(0) for v in variants]
    names = [n for agent in agents for n in line_seeds(agent) if (AGENT_DIR / n).is_dir()]
    controllers = [registry.make(name) for name in names]
    return [(c, e, s) for c in controllers for e in experiments for s in range(seeds)]


def warm_up(runs: list[tuple]) -> None:
    """One second of each controller in both modes: sessions, kernels and caches loaded."""
    reference, plant = runs[0][1].reference, runs[0][1].plant
    for controller in {id(run[0]): run[0] for run in runs}.values():
        run_episode(controller, reference, plant, 0, duration=1.0)
        run_episodes(controller, reference, plant, [0, 1], duration=1.0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=list(DEFAULT_AGENTS))
    parser.add_argument("--seeds", type=int, default=5, help="evaluation seeds per variant")
    parser.add_argument("--duration", type=float, default=100.0, help="s of square per run")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of both modes")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    runs = suite_runs(args.agents, args.seeds, args.duration)
    warm_up(runs)
    print(
        f"{len(runs)} suite runs ({', '.join(args.agents)} with their training seeds; nominal "
        f"and hidden-slip square, {args.duration:g} s, {args.seeds} seeds); {os.cpu_count()} "
        f"cores, load average {os.getloadavg()[0]:.2f}"
    )
    walls: dict[str, list[float]] = {"batched": [], "one by one": []}
    rows = {}
    for _ in range(args.rounds):
        tic = time.perf_counter()
        rows["batched"] = [row for row, _ in run_together(runs)]
        walls["batched"].append(time.perf_counter() - tic)
        tic = time.perf_counter()
        rows["one by one"] = [run_one(*run)[0] for run in runs]
        walls["one by one"].append(time.perf_counter() - tic)
    medians = {mode: float(np.median(w)) for mode, w in walls.items()}
    for mode, wall in medians.items():
        print(f"{mode:10s}: median {wall:.2f} s wall, {len(runs) / wall:.1f} runs/s")
    print(f"speed-up of the batched runs: {medians['one by one'] / medians['batched']:.2f}x")
    gap = max(
        abs(a["pos_rmse"] - b["pos_rmse"]) / b["pos_rmse"]
        for a, b in zip(rows["batched"], rows["one by one"], strict=True)
    )
    print(f"largest relative pos_rmse difference between the modes: {gap:.1e}")
    print(f"finished; load average now {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
