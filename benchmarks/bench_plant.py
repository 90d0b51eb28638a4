"""Plant throughput, all in one run so that the ratios are fair: one robot with sensors and
EKF (both EKF algebras, both RK4 kernels), the batched plant with sensors and EKF at 1, 64,
256 and 1024 robots, and the batched dynamics alone at 1024 robots.

    python benchmarks/bench_plant.py [--quick]

Each figure is the best of a few repeats, as wall-clock rate and as rate per CPU second of
this process (the second is steadier when other processes share the cores). Targets on the
2-core reference machine: >= 15,000 control steps/s for one robot with the EKF (the fast
algebra; filterpy, the default, is the reference), >= 300,000 robot-steps/s batched with
the EKF at 256 robots, >= 3,000,000 robot-steps/s for the dynamics alone at 1024 robots.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

import numpy as np

from plant import kernels
from plant.batch import BatchPlant
from plant.dynamics import model_coefficients, rk4_step_rows
from plant.ekf import EKF_ALGEBRAS, EKFConfig
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams


def best_of(fn, repeats: int) -> tuple[float, float]:
    """Smallest wall time and smallest CPU time (s) of ``repeats`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus)


def single_robot(config: PlantConfig, kernel: str, steps: int, repeats: int):
    """Control steps per second (wall, CPU) of Plant.step for one robot."""
    plant = Plant(config, kernel=kernel)

    def run():
        plant.reset(0, np.zeros(5))
        for k in range(steps):
            plant.step((0.5, 0.4 * math.sin(0.02 * k)))

    run()  # compile and warm up
    wall, cpu = best_of(run, repeats)
    return steps / wall, steps / cpu


def batched_plant(n_robots: int, kernel: str, steps: int, repeats: int):
    """Robot-steps per second (wall, CPU) of BatchPlant.step with sensors and EKF."""
    plants = BatchPlant(PlantConfig(), n_robots=n_robots, kernel=kernel)
    u = np.tile([0.5, 0.2], (n_robots, 1))

    def run():
        plants.reset(0, np.zeros(5))
        for k in range(steps):
            u[:, 1] = 0.4 * math.sin(0.02 * k)
            plants.step(u)

    run()
    wall, cpu = best_of(run, repeats)
    return n_robots * steps / wall, n_robots * steps / cpu


def dynamics_alone(n_robots: int, kernel: str, steps: int, repeats: int):
    """Robot-steps per second (wall, CPU) of the batched RK4 (4 sub-steps per 0.1 s)."""
    rng = np.random.default_rng(0)
    rows0 = rng.normal(size=(5, n_robots)) * 0.1
    u = rng.uniform(-0.5, 0.5, size=(2, n_robots))
    coefficients = np.tile(np.array(model_coefficients(ModelParams().beta))[:, None], n_robots)
    x_c = np.full(n_robots, ModelParams().x_c)
    slip = np.zeros((6, n_robots))

    def run():
        rows = rows0
        for _ in range(steps):
            rows = rk4_step_rows(rows, u, coefficients, x_c, slip, 0.1, 4, kernel)

    run()
    wall, cpu = best_of(run, repeats)
    return n_robots * steps / wall, n_robots * steps / cpu


def _line(label: str, rates: tuple[float, float], unit: str) -> str:
    return f"{label:44s} {rates[0]:12,.0f} {unit} wall  {rates[1]:12,.0f} per CPU s"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="fewer steps, repeats and batch sizes (a smoke test)"
    )
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else 5
    steps = 200 if args.quick else 3330
    sizes = (1, 64) if args.quick else (1, 64, 256, 1024)
    kernel_names = ("numpy", "numba") if kernels.AVAILABLE else ("numpy",)
    if not kernels.AVAILABLE:
        print("numba is not installed: only the NumPy kernel is measured")

    algebras = {name: PlantConfig(ekf=EKFConfig(algebra=name)) for name in EKF_ALGEBRAS}
    print(f"one robot, {steps} control steps (a 333-s square run is 3330):")
    for kernel in kernel_names:
        for name, config in algebras.items():
            rates = single_robot(config, kernel, steps, repeats)
            print(_line(f"  EKF {name:8s}, RK4 {kernel}", rates, "steps/s"))
        oracle = replace(PlantConfig(), estimator="oracle")
        rates = single_robot(oracle, kernel, steps, repeats)
        print(_line(f"  oracle estimator, RK4 {kernel}", rates, "steps/s"))

    print("batched plant with sensors and EKF:")
    for kernel in kernel_names:
        for n in sizes:
            batch_steps = max(20, min(steps // 10, 200_000 // n))
            rates = batched_plant(n, kernel, batch_steps, repeats)
            print(_line(f"  B = {n:4d}, RK4 {kernel}", rates, "robot-steps/s"))

    print("batched dynamics alone (RK4, 4 sub-steps):")
    for kernel in kernel_names:
        rates = dynamics_alone(1024, kernel, 10 if args.quick else 200, repeats)
        print(_line(f"  B = 1024, {kernel}", rates, "robot-steps/s"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
