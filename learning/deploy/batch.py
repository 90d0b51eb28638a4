"""One learned agent driving B robots at once: the evaluation seeds of a suite's test.

:class:`LearnedBatch` is the batched twin of :class:`learning.deploy.controller.LearnedController`
for :func:`sim.runner.run_episodes`: each step it builds the B observations over arrays
(the observation table of :mod:`learning.env.observations` with
:class:`~learning.env.observations.CorrectionMemory` and
:class:`~learning.env.observations.ErrorMemory`, as the vector env builds them), then asks
the policy for each robot's action with that robot's own memory: an exported policy through
``OnnxPolicy.predict_rows`` (one session call per robot, since the graphs take one robot, and
a windowed agent's windows pushed for all at once), a torch one robot by robot. Robot k's
observation, memory and action are those of ``LearnedController`` in a run with seed k, to
rounding.

Only what the one-run controller does without a base controller or sampling is batched:
``LearnedController.batch`` returns None for a residual agent (its base NMPC solves per
robot) and for a stochastic one (its samples come from a torch stream per run).

Time per step: a robot's ``step_ms`` is its own policy call plus a 1/B share of the batched
observation (ms), what one robot's ``act()`` would spend on the same work.
"""

from __future__ import annotations

import time

import numpy as np

from learning.env.observations import (
    CorrectionMemory,
    ErrorMemory,
    Frame,
    layout,
    reference_sampler,
)
from plant import kernels


class LearnedBatch:
    """B robots driven by one learned policy, each with its own memory.

    Parameters
    ----------
    model : object
        The policy (``predict(obs, state, episode_start, deterministic)`` for one robot).
    observation : ObservationConfig
    builder : ObservationBuilder
        The one-run controller's builder: its input limits, nominal model and prediction
        sub-steps are the batch's.
    n : int
        Robots.
    dt : float
        Control period, s.
    """

    def __init__(self, model, observation, builder, n: int, dt: float):
        self.model, self.observation, self.n = model, observation, n
        limits = builder.limits
        self._layout = layout(observation, limits)
        self._u_scale = np.array([limits.v_max, limits.omega_max])
        preview = observation.layout == "robot_preview"
        self._times = (0.0, *(observation.preview_times if preview else ()))
        self._corrections = self._errors = None
        if observation.ekf_correction:
            kernel = kernels.resolve("auto")
            self._corrections = CorrectionMemory(
                n, dt, kernel, builder.nominal, builder.predict_substeps
            )
        if observation.error_memory:
            self._errors = ErrorMemory(observation.integral_time, n)
        self.reset()

    def reset(self) -> None:
        """Start every robot's episode: no previous action, estimate, errors or memory."""
        rows = np.arange(self.n)
        self._prev_action = np.zeros((self.n, 2))
        self._states = None  # an exported policy's memory of all robots
        self._memory = [None] * self.n  # a policy's memory, robot by robot
        self._started = False
        for memory in (self._corrections, self._errors):
            if memory is not None:
                memory.reset(rows)

    def act(self, t: float, estimates: np.ndarray, reference) -> tuple[np.ndarray, np.ndarray]:
        """Inputs u (B, 2; m/s, rad/s) for the estimates (B, 5) at time ``t`` (s) on the
        shared ``reference``, and each robot's compute time (B,; ms, module docstring)."""
        tic = time.perf_counter()
        observations = self._observations(t, np.asarray(estimates, dtype=float), reference)
        shared_ms = (time.perf_counter() - tic) * 1e3 / self.n
        if hasattr(self.model, "predict_rows"):  # an exported policy: B robots in one call
            tic = time.perf_counter()
            starts = np.full(self.n, not self._started)
            actions, self._states = self.model.predict_rows(observations, self._states, starts)
            step_ms = np.full(self.n, (time.perf_counter() - tic) * 1e3 / self.n + shared_ms)
        else:
            actions, step_ms = self._each_robot(observations, shared_ms)
        self._started = True
        self._prev_action = np.clip(
            np.asarray(actions, dtype=float).reshape(self.n, -1)[:, :2], -1, 1
        )
        return self._prev_action * self._u_scale, step_ms

    def _each_robot(self, observations: np.ndarray, shared_ms: float):
        """The actions (B, 2) of a policy that takes one robot a call, and each robot's
        time (ms): its call plus ``shared_ms``."""
        actions, step_ms = np.empty((self.n, 2)), np.empty(self.n)
        starts = np.array([not self._started])
        for k in range(self.n):
            tic = time.perf_counter()
            action, self._memory[k] = self.model.predict(
                observations[k : k + 1],
                state=self._memory[k],
                episode_start=starts,
                deterministic=True,
            )
            step_ms[k] = (time.perf_counter() - tic) * 1e3 + shared_ms
            actions[k] = np.asarray(action, dtype=float).reshape(-1)[:2]
        return actions, step_ms

    def _observations(self, t: float, estimates: np.ndarray, reference) -> np.ndarray:
        """(B, size) observations: the reference (and preview) sampled once, shared."""
        sample = reference_sampler(reference)
        n = self.n
        # every robot's rows of the shared samples, in one array: (times, 5, B)
        points = np.repeat(np.array([sample(t + tau) for tau in self._times])[:, :, None], n, 2)
        ref, preview = points[0], [p[:3] for p in points[1:]] or None
        estimate = estimates.T
        correction = None
        if self._corrections is not None:
            inputs = (self._prev_action * self._u_scale).T
            correction = self._corrections.observe(np.arange(n), estimate, inputs)
        frame = Frame(estimate, ref, preview, self._prev_action.T, correction)
        if self._errors is not None:
            self._errors.observe(frame, np.full(n, t), np.arange(n))
        return self._layout.values(frame)
