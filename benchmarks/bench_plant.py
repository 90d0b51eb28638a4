"""Plant throughput: control steps per second for one robot with sensors and EKF, and batched
dynamics for 1, 64 and 1024 robots.

    python benchmarks/bench_plant.py

Targets on the 2-core reference machine: >= 5,000 control steps/s for one robot with the
EKF (a 333-s square run, 3,330 steps, well under a second) and >= 1,000,000 robot-steps/s
batched at 1024 robots.
"""

from __future__ import annotations

import math
import time

import numpy as np

from plant.dynamics import rk4_step
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams


def best_of(fn, repeats: int = 5) -> float:
    """Smallest wall time (s) of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return min(times)


def single_robot(estimator: str, steps: int = 3330) -> float:
    """Control steps per second of Plant.step for one robot."""
    plant = Plant(PlantConfig(estimator=estimator))

    def run():
        plant.reset(0, np.zeros(5))
        for k in range(steps):
            plant.step((0.5, 0.4 * math.sin(0.02 * k)))

    return steps / best_of(run)


def batched(n_robots: int, steps: int = 200) -> float:
    """Robot-steps per second of the batched NumPy RK4 (4 sub-steps per 0.1 s)."""
    params = ModelParams()
    rng = np.random.default_rng(0)
    state0 = rng.normal(size=(n_robots, 5)) * 0.1
    u = rng.uniform(-0.5, 0.5, size=(n_robots, 2))

    def run():
        s = state0
        for _ in range(steps):
            s = rk4_step(s, u, params)

    return n_robots * steps / best_of(run)


def main() -> None:
    ekf = single_robot("ekf")
    oracle = single_robot("oracle")
    print(
        f"one robot, sensors + EKF   : {ekf:10,.0f} control steps/s "
        f"(333-s square: {3330 / ekf * 1e3:.0f} ms)"
    )
    print(f"one robot, oracle estimator: {oracle:10,.0f} control steps/s")
    for n in (1, 64, 1024):
        print(f"batched dynamics, {n:5d} robots: {batched(n):12,.0f} robot-steps/s")


if __name__ == "__main__":
    main()
