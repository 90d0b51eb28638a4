"""Vector environment against the single env: env steps/s with observations and rewards.

Usage::

    python benchmarks/bench_vec_env.py [--sizes 16 64 256] [--steps 300]

Measured in one run, one thread, random actions, episodes autoreset (default EnvConfig):

* the single env ``SSMRTrackingEnv.step`` (plant + EKF + observation + reward) and its
  ``Plant.step`` alone, so that the env's own share of a single step is visible;
* the vector env ``SSMRTrackingVectorEnv.step`` at each N: env steps/s = N x calls/s, and
  its ratio to the single env;
* the batched plant alone (``BatchPlant.step``, same N, no resets);
* how many episodes end per vector step (random actions leave the path within about
  8 s) and the share of the vector env's time spent in ``BatchPlant.reset`` of those
  robots, which costs about one batched step per call whatever the number reset.

Each figure is the best of seven repeats after a warm-up (numba compiles on first use): on a
shared machine the fastest repeat is the one least disturbed, and the ratios, measured side
by side, mean more than the rates.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from learning.env.single import SSMRTrackingEnv
from learning.env.vector import SSMRTrackingVectorEnv


def _best_rate(run, work: int, repeats: int = 7) -> float:
    """Best of ``repeats`` of work / seconds of ``run()``."""
    best = 0.0
    for _ in range(repeats):
        tic = time.perf_counter()
        run()
        best = max(best, work / (time.perf_counter() - tic))
    return best


def single_rates(steps: int) -> tuple[float, float]:
    """(env steps/s of one ``SSMRTrackingEnv``, steps/s of its ``Plant.step`` alone)."""
    env = SSMRTrackingEnv()
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2)).astype(np.float32)

    def run():
        for action in actions:
            if any(env.step(action)[2:4]):
                env.reset()

    def run_plant():
        env.reset(seed=0)
        for u in actions * env._u_scale:
            env._plant.step(u)

    run()
    return _best_rate(run, steps), _best_rate(run_plant, steps)


def vector_rates(n: int, steps: int) -> dict:
    """At N = n: env steps/s of the vector env, robot-steps/s of its batched plant alone,
    episodes ended per step and the share of the env's time in the plant's resets."""
    envs = SSMRTrackingVectorEnv(n)
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
    u = actions * envs._u_scale
    plant_reset = envs._plants.reset
    spent = {"reset": 0.0, "ended": 0}

    def timed_reset(*args, **kwargs):
        tic = time.perf_counter()
        out = plant_reset(*args, **kwargs)
        spent["reset"] += time.perf_counter() - tic
        return out

    def run_env():
        for action in actions:
            _, _, terminated, truncated, _ = envs.step(action)
            spent["ended"] += int((terminated | truncated).sum())

    def run_plant():
        for inputs in u:
            envs._plants.step(inputs)

    run_env()
    rate = _best_rate(run_env, steps * n)
    envs._plants.reset = timed_reset
    spent.update(reset=0.0, ended=0)
    tic = time.perf_counter()
    run_env()
    total = time.perf_counter() - tic
    envs._plants.reset = plant_reset
    return {
        "rate": rate,
        "plant": _best_rate(run_plant, steps * n),
        "ended": spent["ended"] / steps,
        "reset_share": spent["reset"] / total,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--steps", type=int, default=300, help="calls timed per repeat")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    single, plant = single_rates(args.steps)
    print(f"single env: {single:10.0f} env steps/s (its Plant.step alone: {plant:.0f} steps/s)")
    header = ("N", "env st/s", "x single", "plant st/s", "x single", "ended/st", "resets")
    print("{:>4} {:>10} {:>9} {:>11} {:>9} {:>9} {:>7}".format(*header))
    for n in args.sizes:
        r = vector_rates(n, args.steps)
        print(
            f"{n:4d} {r['rate']:10.0f} {r['rate'] / single:9.1f} {r['plant']:11.0f} "
            f"{r['plant'] / single:9.1f} {r['ended']:9.2f} {r['reset_share']:7.0%}"
        )


if __name__ == "__main__":
    main()
