"""Closed-loop runs: any registered controller on any reference under identical conditions.

``run_episode`` is the one loop every number in this toolkit comes from: the scenario
scripts, the experiment suite and the learned agents' evaluation during training all call
it. Row k of the trace holds the time t_k, the true state, the estimate and the reference
at t_k, and the input applied over [t_k, t_k + dt) with the wall time the controller's
``act()`` took to compute it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from analysis.trace import Trace, TraceRecorder
from controllers.base import Controller, ControllerInput
from plant.interface import Plant, PlantConfig
from sim.references import initial_state


def run_episode(
    controller: Controller,
    reference,
    plant_config: PlantConfig,
    seed: int,
    duration: float | None = None,
    start_state=None,
    scenario: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Trace:
    """Run ``controller`` on ``reference`` for ``duration`` s (default: the reference's).

    Parameters
    ----------
    controller : Controller
        Reset with ``seed`` before the run.
    reference : ReferenceLike
        Has ``state(t)``, ``duration`` and ``start_pose()``.
    plant_config : PlantConfig
        True parameters, terrain, sensors and estimator.
    seed : int
        Seeds the plant's sensor noise, outliers and dropouts, the terrain's unevenness and
        the EKF's initial estimate error, and the controller (``reset(seed)``); it does not
        move the start state.
    start_state : array (5,), optional
        Default: the reference's start pose offset 0.3 m sideways and 0.2 rad.
    progress : callable, optional
        ``progress(k, n)`` is called before steps k = 0, n/10, 2n/10, ... of the n steps.
    """
    duration = float(reference.duration if duration is None else duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    plant = Plant(plant_config)
    dt = plant_config.dt
    out = plant.reset(seed, initial_state(reference) if start_state is None else start_state)
    controller.reset(seed)
    recorder = TraceRecorder(controller.name, scenario or reference.name, seed)
    n_steps = int(round(duration / dt))
    stride = max(n_steps // 10, 1)
    for k in range(n_steps):
        if progress is not None and k % stride == 0:
            progress(k, n_steps)
        t = k * dt
        ref = reference.state(t)
        obs = ControllerInput(
            t, out.estimate, out.covariance, reference, dt, tuple(out.measurements)
        )
        tic = time.perf_counter()
        u = np.asarray(controller.act(obs), dtype=float)
        step_ms = (time.perf_counter() - tic) * 1e3
        nxt = plant.step(u)
        _record(recorder, t, out, ref, nxt.u, step_ms)
        out = nxt
    return recorder.build(solver_failures=int(getattr(controller, "solver_failures", 0)))


def _record(recorder: TraceRecorder, t, out, ref, u, step_ms) -> None:
    """One trace row, every column named (faster than zipping the column names: 4 us less
    per step)."""
    s, e = out.state, out.estimate
    recorder.append(
        t=t,
        x=s[0],
        y=s[1],
        psi=s[2],
        v=s[3],
        omega=s[4],
        x_hat=e[0],
        y_hat=e[1],
        psi_hat=e[2],
        v_hat=e[3],
        omega_hat=e[4],
        x_ref=ref[0],
        y_ref=ref[1],
        psi_ref=ref[2],
        v_ref=ref[3],
        omega_ref=ref[4],
        u_v=u[0],
        u_omega=u[1],
        step_ms=step_ms,
        slip_ratio=float(np.mean(np.abs(out.wheels.slip_ratio))),
    )
