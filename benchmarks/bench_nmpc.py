"""Benchmark the NMPC solvers side by side, and the adaptive NMPC's cost per control step.

Every variant runs in the same process, one after the other, on the same problems:

1. noise-free: the 333-s square closed loop on the true nominal state (3333 solves); prints
   the solve-time distribution (median, p95, p99, max) and the failures, and the wall time
   of the whole run for pi, smc and each NMPC variant;
2. in the loop with the EKF (the figure users see, ``step_ms`` of ``metrics.csv``): the
   nominal lemniscate and square through the plant, sensors and EKF; prints the distribution
   of the controller's whole ``act()`` (parameters, solve, unpacking; for ``nmpc_adaptive``
   its slip EKF too), as wall time and as the thread's CPU time (free of the time a shared
   machine's scheduler gives to other processes).

Variants: ``nmpc`` by default (compiled real-time iteration on the condensed QP, DAQP),
its real-time iteration on the sparse QP (``qpsol="qrqp"``), interpreted (CasADi's virtual
machine), the converged SQP compiled and interpreted; ``nmpc_adaptive`` by default (the
same real-time iteration with the slip EKF). Targets: nmpc ``step_ms`` median <= 0.3 ms and
p99 thread CPU <= 1 ms in the loop with the EKF; nmpc_adaptive <= 0.4 ms median. The first
run compiles each problem (one to three minutes each); later runs load the cached
libraries. Timings on a shared machine are noisy: compare variants of the same run only.
``--quick`` runs the two defaults only, on short runs (a smoke test).

Run from the repository root::

    python -m benchmarks.bench_nmpc [--horizon 20] [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy: no spinning BLAS threads

import numpy as np  # noqa: E402

from controllers.base import ControllerInput  # noqa: E402
from controllers.registry import make  # noqa: E402
from plant.dynamics import rk4_step_scalar  # noqa: E402
from plant.interface import PlantConfig  # noqa: E402
from plant.params import ModelParams  # noqa: E402
from sim.references import Lemniscate, Square, initial_state  # noqa: E402
from sim.runner import run_episode  # noqa: E402

DT = 0.1
#: (label, registered name, keyword arguments), in the order they are run.
VARIANTS = (
    ("nmpc (default)", "nmpc", {}),
    ("nmpc rti sparse qrqp", "nmpc", {"qpsol": "qrqp"}),
    ("nmpc rti interpreted", "nmpc", {"execution": "interpreted"}),
    ("nmpc sqp compiled", "nmpc", {"scheme": "sqp"}),
    ("nmpc sqp interpreted", "nmpc", {"scheme": "sqp", "execution": "interpreted"}),
    ("nmpc_adaptive (default)", "nmpc_adaptive", {}),
)
#: The variants of ``--quick``: the registered defaults (compiled by the tests already).
QUICK_VARIANTS = ("nmpc (default)", "nmpc_adaptive (default)")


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


def distribution(times_ms) -> str:
    """``median, p95, p99, max`` of times in ms, as one line."""
    times = np.asarray(times_ms, dtype=float)
    median, p95, p99 = np.percentile(times, [50, 95, 99])
    return f"median {median:.3f} ms, p95 {p95:.3f}, p99 {p99:.3f}, max {times.max():.2f}"


def noise_free(controllers: dict, params: ModelParams, quick: bool) -> None:
    reference = Square(laps=1 if quick else 10)
    print(f"1. noise-free square ({reference.duration:.0f} s, true state), solve times:")
    for name in ("pi", "smc"):
        wall = square_run(make(name, params), params, reference)
        print(f"   {name:24s} full run {wall:6.2f} s wall")
    for label, controller in controllers.items():
        wall = square_run(controller, params, reference)
        print(
            f"   {label:24s} full run {wall:6.2f} s wall; {len(controller.solve_times)} solves: "
            f"{distribution(1e3 * np.asarray(controller.solve_times))}; "
            f"failures {controller.solver_failures}, osqp rescues {controller.qp_fallbacks}"
        )


class ThreadTimed:
    """A controller whose every ``act()`` is also timed in the thread's CPU time.

    On a shared machine the wall time of a step includes the time the scheduler gave other
    processes; the thread's CPU time (``time.thread_time``) does not.
    """

    def __init__(self, controller) -> None:
        self.controller = controller
        self.name = controller.name
        self.cpu_ms: list[float] = []

    @property
    def solver_failures(self) -> int:
        return self.controller.solver_failures

    def reset(self, seed=None) -> None:
        self.cpu_ms = []
        self.controller.reset(seed)

    def act(self, obs):
        started = time.thread_time()
        u = self.controller.act(obs)
        self.cpu_ms.append(1e3 * (time.thread_time() - started))
        return u


def ekf_loop(controllers: dict, quick: bool) -> None:
    print("2. in the loop with the EKF (step_ms: the whole act()), nominal ground:")
    for reference in (Lemniscate(), Square(laps=1 if quick else 10)):
        duration = 10.0 if quick else reference.duration
        medians = {}
        for label, controller in controllers.items():
            timed = ThreadTimed(controller)
            trace = run_episode(timed, reference, PlantConfig(), 0, duration)
            medians[label] = float(np.median(trace.step_ms))
            print(
                f"   {reference.name:10s} {label:24s} {len(trace.step_ms)} steps, wall: "
                f"{distribution(trace.step_ms)}; failures {trace.solver_failures}\n"
                f"   {'':10s} {'':24s} thread CPU: {distribution(timed.cpu_ms)}"
            )
        base = medians[VARIANTS[0][0]]
        ratios = ", ".join(f"{label} {median / base:.2f}" for label, median in medians.items())
        print(f"   {reference.name:10s} median step / the default's: {ratios}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=20, help="NMPC horizon N")
    parser.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    args = parser.parse_args(argv)
    params = ModelParams()
    controllers = {}
    for label, name, kwargs in VARIANTS:
        if args.quick and label not in QUICK_VARIANTS:
            continue
        started = time.perf_counter()
        controller = make(name, params, horizon=args.horizon, **kwargs)
        controllers[label] = controller
        print(
            f"built {label:24s} {controller.execution:11s} "
            f"in {time.perf_counter() - started:6.1f} s"
        )
    noise_free(controllers, params, args.quick)
    ekf_loop(controllers, args.quick)


if __name__ == "__main__":
    main()
