"""Vector environment against the single env: env steps/s with observations and rewards.

Usage::

    python benchmarks/bench_vec_env.py [--sizes 1 16 64] [--steps 300]

Measured in one run, one thread, random actions, episodes autoreset (default EnvConfig):

* the single env ``SSMRTrackingEnv.step`` (plant + EKF + observation + reward);
* the vector env ``SSMRTrackingVectorEnv.step`` at each N: env steps/s = N x calls/s, and
  its ratio to the single env;
* the batched plant alone (``BatchPlant.step``, same N), so that the share of the per-robot
  Python loop of observations and rewards is (1/vector - 1/plant) / (1/vector).

Each figure is the best of three repeats after a warm-up (numba compiles on first use); the
machine is shared, so the ratios, measured side by side, mean more than the rates.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from learning.env.single import SSMRTrackingEnv
from learning.env.vector import SSMRTrackingVectorEnv


def _best_rate(run, work: int, repeats: int = 3) -> float:
    """Best of ``repeats`` of work / seconds of ``run()``."""
    best = 0.0
    for _ in range(repeats):
        tic = time.perf_counter()
        run()
        best = max(best, work / (time.perf_counter() - tic))
    return best


def single_rate(steps: int) -> float:
    """Env steps/s of one ``SSMRTrackingEnv``."""
    env = SSMRTrackingEnv()
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2)).astype(np.float32)

    def run():
        for action in actions:
            if any(env.step(action)[2:4]):
                env.reset()

    run()
    return _best_rate(run, steps)


def vector_rates(n: int, steps: int) -> tuple[float, float]:
    """(env steps/s of the vector env, robot-steps/s of its batched plant alone) at N = n."""
    envs = SSMRTrackingVectorEnv(n)
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
    u = actions * envs._u_scale

    def run_env():
        for action in actions:
            envs.step(action)

    def run_plant():
        for inputs in u:
            envs._plants.step(inputs)

    run_env()
    return _best_rate(run_env, steps * n), _best_rate(run_plant, steps * n)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--steps", type=int, default=300, help="calls timed per repeat")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    single = single_rate(args.steps)
    print(f"single env: {single:10.0f} env steps/s")
    print(f"{'N':>4} {'env st/s':>10} {'x single':>9} {'plant st/s':>11} {'loop share':>10}")
    for n in args.sizes:
        rate, plant = vector_rates(n, args.steps)
        share = (1.0 / rate - 1.0 / plant) * rate
        print(f"{n:4d} {rate:10.0f} {rate / single:9.1f} {plant:11.0f} {share:10.0%}")


if __name__ == "__main__":
    main()
