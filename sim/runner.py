"""Closed-loop runs: any registered controller on any reference under identical conditions.

``run_episode`` is the one loop every number in this toolkit comes from: the scenario
scripts, the experiment suite and the learned agents' evaluation during training all call
it. Row k of the trace holds the time t_k, the true state, the estimate and the reference
at t_k, and the input applied over [t_k, t_k + dt) with the wall time the controller's
``act()`` took to compute it.

``run_batch`` runs many robots at once where their controllers can each drive a batch (a
``batch(n, dt)`` method that returns one, as a learned agent's does): one
:class:`plant.batch.BatchPlant` for all, each robot with its own controller, plant and seed
on one shared reference, and trace k equals ``run_episode`` of robot k to rounding
(tested); ``run_episodes`` is one controller on several seeds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from analysis.trace import TRACE_COLUMNS, Trace, TraceRecorder
from controllers.base import Controller, ControllerInput
from plant.batch import BatchPlant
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


def batch_of(controller: Controller, n: int, dt: float):
    """``controller`` driving ``n`` robots at once (its ``batch(n, dt)``), or None where it
    has no batched form."""
    batch = getattr(controller, "batch", None)
    return None if batch is None else batch(n, dt)


def can_batch(controller: Controller, plant_config: PlantConfig) -> bool:
    """Whether :func:`run_episodes` can run ``controller`` under ``plant_config``: it has a
    batched form and the plant has no disturbances (the batched plant models none)."""
    if plant_config.disturbances.active:
        return False
    return batch_of(controller, 1, plant_config.dt) is not None


@dataclass(frozen=True)
class Robot:
    """One robot of a batched episode (:func:`run_batch`): the controller that drives it,
    its plant, its seed and the scenario its trace is named by (default the reference's)."""

    controller: Controller
    plant: PlantConfig
    seed: int
    scenario: str | None = None


def run_episodes(
    controller: Controller,
    reference,
    plant_config: PlantConfig,
    seeds,
    duration: float | None = None,
    start_state=None,
    scenario: str | None = None,
) -> list[Trace]:
    """:func:`run_episode` of ``controller`` for each of ``seeds``, all robots at once
    (:func:`run_batch`); trace k is ``run_episode(..., seeds[k])``'s to rounding."""
    robots = [Robot(controller, plant_config, int(seed), scenario) for seed in seeds]
    return run_batch(robots, reference, duration, start_state)


def run_batch(robots, reference, duration: float | None = None, start_state=None) -> list[Trace]:
    """Every robot of ``robots`` (:class:`Robot`) on ``reference`` for ``duration`` s, one
    :class:`plant.batch.BatchPlant` for all, each controller driving its robots at once.

    Robot k starts where :func:`run_episode` starts (the same ``start_state``) and gives
    trace k, equal to ``run_episode(robot.controller, reference, robot.plant, robot.seed)``
    to rounding (tested). Every controller must have a batched form and every plant no
    disturbances (:func:`can_batch`), and the plants one control period; ValueError
    otherwise. Each trace's ``step_ms`` is the batch's estimate of one robot's compute time
    (see the controller's ``batch``).
    """
    duration = float(reference.duration if duration is None else duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    robots = list(robots)
    plants = BatchPlant([robot.plant for robot in robots])
    drivers = _drivers(robots, plants.dt)
    start = initial_state(reference) if start_state is None else start_state
    out = plants.reset(np.array([robot.seed for robot in robots]), start)
    n_steps = int(round(duration / plants.dt))
    rows = np.empty((n_steps, len(robots), len(TRACE_COLUMNS) + 1))  # + slip_ratio
    u, step_ms = np.empty((len(robots), 2)), np.empty(len(robots))
    for k in range(n_steps):
        t = k * plants.dt
        for index, batch in drivers:
            u[index], step_ms[index] = batch.act(t, out.estimate[index], reference)
        nxt = plants.step(u)
        rows[k] = _batch_row(t, out, reference.state(t), nxt.u, step_ms)
        out = nxt
    return [_batch_trace(rows[:, i], robot, reference.name) for i, robot in enumerate(robots)]


def _drivers(robots: list[Robot], dt: float) -> list[tuple[np.ndarray, object]]:
    """``(rows, batch)`` of each distinct controller: the robots it drives and its batched
    form for them; ValueError for a robot that cannot run in a batch."""
    rows: dict[int, list[int]] = {}
    for i, robot in enumerate(robots):
        if not can_batch(robot.controller, robot.plant):
            raise ValueError(f"{robot.controller.name} cannot run as a batch under this plant")
        rows.setdefault(id(robot.controller), []).append(i)
    return [
        (np.array(index), batch_of(robots[index[0]].controller, len(index), dt))
        for index in rows.values()
    ]


def _batch_row(t, out, ref, u, step_ms) -> np.ndarray:
    """One step of every robot as (B, columns): :data:`TRACE_COLUMNS`, then slip_ratio."""
    n = len(step_ms)
    return np.column_stack(
        [
            np.full(n, t),
            out.state,
            out.estimate,
            np.broadcast_to(ref, (n, 5)),
            u,
            step_ms,
            np.mean(np.abs(out.wheels.slip_ratio), axis=1),
        ]
    )


def _batch_trace(rows: np.ndarray, robot: Robot, reference_name: str) -> Trace:
    """The :class:`Trace` of one robot's (steps, columns) rows from :func:`_batch_row`."""
    columns = dict(zip(TRACE_COLUMNS, rows.T[: len(TRACE_COLUMNS)]))
    extra = {"slip_ratio": rows[:, -1].copy()}
    return Trace(
        **columns,
        controller=robot.controller.name,
        scenario=robot.scenario or reference_name,
        seed=robot.seed,
        extra=extra,
    )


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
