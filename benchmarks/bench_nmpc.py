"""Benchmark the classical controllers on a full 333-s square run on the nominal model.

Prints the NMPC's solve-time distribution over the run (3333 solves at N = 20) and the wall
time of the whole closed loop (controller + RK4 plant on the true state) for pi, smc and
nmpc. Targets on a 2-core machine: NMPC median <= 1.5 ms and p99 <= 10 ms per solve; a full
run under 1 s for pi and smc and under 10 s for nmpc.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_nmpc [--horizon 20] [--qpsol qrqp]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers.base import ControllerInput
from controllers.registry import make
from plant.dynamics import rk4_step_scalar
from plant.params import ModelParams
from sim.references import Square, initial_state

DT = 0.1


def square_run(controller, params: ModelParams, reference: Square) -> float:
    """Run the whole square closed loop on the true nominal state; returns the wall time, s."""
    controller.reset(0)
    state = tuple(initial_state(reference))
    covariance = np.zeros((5, 5))
    started = time.perf_counter()
    for k in range(int(round(reference.duration / DT))):
        obs = ControllerInput(k * DT, np.array(state), covariance, reference, DT)
        u = controller.act(obs)
        state = rk4_step_scalar(state, (float(u[0]), float(u[1])), params, dt=DT)
    return time.perf_counter() - started


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=20, help="NMPC horizon N")
    parser.add_argument("--qpsol", default="qrqp", help="QP solver of the NMPC's SQP")
    args = parser.parse_args(argv)
    params, reference = ModelParams(), Square()
    for name, kwargs in (
        ("pi", {}),
        ("smc", {}),
        ("nmpc", {"horizon": args.horizon, "qpsol": args.qpsol}),
    ):
        controller = make(name, params, **kwargs)
        wall = square_run(controller, params, reference)
        print(f"{name:5s} full square run ({reference.duration:.0f} s): {wall:6.2f} s wall")
        if name == "nmpc":
            print(_solve_time_line(controller, args))


def _solve_time_line(nmpc, args) -> str:
    times = 1e3 * np.asarray(nmpc.solve_times)
    median, p95, p99 = np.percentile(times, [50, 95, 99])
    return (
        f"nmpc  N={args.horizon} {args.qpsol}: {times.size} solves, median {median:.2f} ms, "
        f"p95 {p95:.2f} ms, p99 {p99:.2f} ms, max {times.max():.2f} ms, "
        f"failures {nmpc.solver_failures}"
    )


if __name__ == "__main__":
    main()
