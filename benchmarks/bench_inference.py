"""Compute time of a learned controller's control step, torch against onnxruntime.

Usage::

    python benchmarks/bench_inference.py [--agents td3 td3_lstm ...] [--duration 100] [--rounds 2]

For each agent, the shipped checkpoint runs the closed loop on the nominal square (EKF in
the loop) once per runtime per round, the runtimes alternating (torch, onnx, torch, onnx,
...) so that both see the same machine load. A control step is one ``act()`` of
:class:`learning.deploy.controller.LearnedController` as the runner times it (``step_ms`` of the
trace): building the observation, the policy (``predict``, carrying the recurrent memory)
and scaling the action. The ``predict`` share is timed on its own as well. torch runs with
one thread, onnxruntime with one intra-op and one inter-op thread (what the CLIs use).

Prints per agent and runtime the median and p99 step time (ms) and the median of
``predict`` alone, then whether the targets (median <= 1 ms torch, <= 0.15 ms onnxruntime)
hold. Needs the optional extra ``[deploy]`` and the shipped exports
(``python -m learning.export --agent NAME``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from controllers.agents import DISTILLED_AGENTS
from learning.algos.table import AGENTS
from learning.deploy.controller import AGENT_DIR, LearnedController
from plant.interface import PlantConfig
from sim.references import Square
from sim.runner import run_episode

RUNTIMES = ("torch", "onnx")
#: The pipeline issue's targets: every learned agent at most 0.15 ms through onnxruntime,
#: observation included (the paper-era target of 1 ms with torch beside it).
TARGET_MS = {"torch": 1.0, "onnx": 0.15}
#: The eight paper agents, their fair-fight versions and the distilled policies.
DEFAULT_AGENTS = (*AGENTS, *(f"{a}_paths" for a in AGENTS), *DISTILLED_AGENTS)


class TimedModel:
    """Wraps a model and records the wall time (ms) of each ``predict`` call."""

    def __init__(self, model):
        self.model = model
        self.observation_space, self.action_space = model.observation_space, model.action_space
        self.times_ms: list[float] = []

    def predict(self, *args, **kwargs):
        tic = time.perf_counter()
        out = self.model.predict(*args, **kwargs)
        self.times_ms.append((time.perf_counter() - tic) * 1e3)
        return out


def measure(agent: str, duration: float, rounds: int) -> dict[str, dict[str, float]]:
    """Median and p99 step time and median predict time (ms) per runtime."""
    controllers = {}
    for runtime in RUNTIMES:
        controller = LearnedController.from_checkpoint(AGENT_DIR / agent, runtime=runtime)
        controller.model = TimedModel(controller.model)
        controllers[runtime] = controller
    steps: dict[str, list[np.ndarray]] = {runtime: [] for runtime in RUNTIMES}
    for seed in range(rounds):
        for runtime, controller in controllers.items():
            trace = run_episode(controller, Square(), PlantConfig(), seed, duration=duration)
            steps[runtime].append(trace.step_ms[1:])  # the first step warms caches up
    return {
        runtime: {
            "median": float(np.median(np.concatenate(steps[runtime]))),
            "p99": float(np.percentile(np.concatenate(steps[runtime]), 99)),
            "predict": float(np.median(controllers[runtime].model.times_ms[1:])),
        }
        for runtime in RUNTIMES
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--agents", nargs="+", default=list(DEFAULT_AGENTS), help="shipped versions to time"
    )
    parser.add_argument("--duration", type=float, default=100.0, help="s of square per run")
    parser.add_argument("--rounds", type=int, default=2, help="runs per agent and runtime")
    args = parser.parse_args(argv)
    missing = [a for a in args.agents if not (AGENT_DIR / a / "manifest.json").is_file()]
    if missing:
        parser.error(f"not shipped in {AGENT_DIR}: {', '.join(missing)}")
    torch.set_num_threads(1)
    print(
        f"control step of each learned controller on the square: {args.rounds} x "
        f"{args.duration:g} s per runtime ({args.rounds * round(args.duration / 0.1)} steps); "
        f"torch {torch.__version__}, 1 thread; onnxruntime 1 thread; "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}"
    )
    header = (
        f"{'agent':22s} | {'torch median':>12s} {'p99':>7s} {'predict':>8s} | "
        f"{'onnx median':>11s} {'p99':>7s} {'predict':>8s} |  (ms)"
    )
    print(header)
    print("-" * len(header))
    worst = dict.fromkeys(RUNTIMES, 0.0)
    for agent in args.agents:
        r = measure(agent, args.duration, args.rounds)
        t, o = r["torch"], r["onnx"]
        print(
            f"{agent:22s} | {t['median']:12.3f} {t['p99']:7.3f} {t['predict']:8.3f} | "
            f"{o['median']:11.3f} {o['p99']:7.3f} {o['predict']:8.3f} |"
        )
        for runtime in RUNTIMES:
            worst[runtime] = max(worst[runtime], r[runtime]["median"])
    for runtime in RUNTIMES:
        met = "met" if worst[runtime] <= TARGET_MS[runtime] else "NOT met"
        print(
            f"target median <= {TARGET_MS[runtime]:g} ms with {runtime}: {met} "
            f"(largest median {worst[runtime]:.3f} ms)"
        )
    print(f"finished; load average now {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
