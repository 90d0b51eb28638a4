"""``SSMRTracking-v0`` for N robots at once: a Gymnasium ``VectorEnv`` over the batched plant.

::

    import gymnasium, learning
    envs = gymnasium.make_vec(
        "SSMRTracking-v0", num_envs=64, vectorization_mode="vector_entry_point"
    )
    obs, info = envs.reset(seed=0)                  # env k: the single env's reset(seed=0 + k)
    obs, reward, terminated, truncated, info = envs.step(actions)   # actions (64, 2)

Env k is :class:`learning.env.single.SSMRTrackingEnv` with its own random stream (seed ``s + k``
for ``reset(seed=s)``) and its own heading curriculum; the N robots are one
:class:`plant.batch.BatchPlant` (robot k reproduces ``Plant`` to rounding, about 1e-12 per
step). A step runs the episode definition of :mod:`learning.env.episode` and the observation
table of :mod:`learning.env.observations` on arrays of all N robots: the references
(:class:`learning.env.episode.ReferenceTable`, preview included), the EKF correction (the
nominal one-period prediction of every robot in one batched RK4), the error tails (one
:class:`learning.env.observations.ErrorMemory` of all N robots), the privileged truth, the
reward, termination and truncation, with no loop over robots. Only the resets of the robots
whose episodes ended loop over those robots: each draws its next episode from its own
generator by :func:`learning.env.episode.draw_episode`, so that env k's draws are the single
env's, number for number. With ``EnvConfig.residual`` the action corrects the base NMPC's
command (:mod:`learning.env.residual`): one NMPC per robot, solved in a loop over the robots.

Autoreset is Gymnasium's ``AutoresetMode.SAME_STEP`` (as SB3's VecEnv): the step that ends
env k's episode returns the first observation of its next episode, with the last one in
``info["final_obs"][k]`` and that step's info in ``info["final_info"]`` (masks
``"_final_obs"``, ``"_final_info"``). ``info["episode"]`` holds ``r`` (return), ``l``
(length, steps) and ``t`` (wall time, s) of the episodes that ended, mask ``"_episode"``, as
Gymnasium's ``RecordEpisodeStatistics`` reports them.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from learning.env.episode import (
    EnvConfig,
    ReferenceTable,
    draw_episode,
    model_terms,
    outcome,
    patch_fields,
)
from learning.env.observations import CorrectionMemory, ErrorMemory, Frame, Truth, layout
from learning.env.randomization import EpisodeConditions
from learning.env.residual import BaseCommands, with_correction_penalty
from learning.env.reward import TERMS, potential, reward_terms
from plant.batch import BatchPlant
from plant.params import ModelParams
from plant.terrain import WheelSlip

#: Per-env arrays of ``info`` after a step: the reward terms, the distance (m) and time (s).
INFO_KEYS = (*TERMS, "potential", "reward", "distance", "t")


class SSMRTrackingVectorEnv(gym.vector.VectorEnv):
    """N copies of ``SSMRTracking-v0`` on one batched plant; see the module docstring.

    Parameters
    ----------
    num_envs : int
    config : EnvConfig, optional
        Shared by every copy (each draws its own episodes from it).
    kernel : {"auto", "numpy", "numba"}
        RK4 of the batched plant and of the EKF correction's prediction.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self, num_envs: int, config: EnvConfig | None = None, kernel: str = "auto", **_ignored
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = n = num_envs
        self.config = config or EnvConfig()
        self.render_mode = None
        self._base_plant = self.config.plant_config()
        self._plants = BatchPlant(self._base_plant, n_robots=n, kernel=kernel)
        nominal = ModelParams()
        self._limits = nominal.limits
        self._u_scale = np.array([self._limits.v_max, self._limits.omega_max])
        residual = self.config.residual
        self._base = None if residual is None else BaseCommands(residual, n, nominal)
        observation = self.config.observation
        self._layout = layout(observation, self._limits)
        self._preview = observation.layout == "robot_preview"
        # the step's time (offset 0) and, for the robot_preview layout, the preview times
        self._offsets = np.array([0.0, *(observation.preview_times if self._preview else ())])
        size = observation.size
        self.single_observation_space = gym.spaces.Box(-1.0, 1.0, shape=(size,), dtype=np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        # the EKF correction's prediction: the nominal model, as ObservationBuilder's
        self._corrections = CorrectionMemory(n, self._plants.dt, self._plants.kernel, nominal)
        start = self.config.distribution.curriculum_start_episode
        self.episode_index = np.full(n, start, dtype=np.int64)
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]
        self.conditions = [EpisodeConditions(self._base_plant.terrain, nominal, 1.0)] * n
        self._references = ReferenceTable(n)
        self._t0 = np.zeros(n)
        self._potential = np.zeros(n)
        self._prev_action = np.zeros((n, 2))
        self._prev_input = np.zeros((n, 2))  # the inputs applied, m/s and rad/s
        self._errors = None  # the memory of the error tails, if the layout has them
        if observation.error_memory:
            self._errors = ErrorMemory(observation.integral_time, n)
        self._beta_ratio = np.zeros((n, 4))
        self._noise_octaves = np.zeros(n)
        self._patch_table = (None, None)  # (BatchPlant.patches, their fields)
        self._return = np.zeros(n)
        self._length = np.zeros(n, dtype=np.int64)
        self._start_time = np.zeros(n)
        self.plant_step = None  # the last BatchStep

    @property
    def references(self) -> list:
        """Each env's reference object (:class:`sim.references.Lemniscate` or ``Square``)."""
        return self._references.references

    def reset(self, *, seed=None, options=None):
        """Restart every env (``seed`` s gives env k the seed s + k, or give N seeds)."""
        every = np.ones(self.num_envs, dtype=bool)
        if seed is not None:
            seeds = [seed + k for k in range(self.num_envs)] if np.isscalar(seed) else seed
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset needs one seed or {self.num_envs}, got {len(seeds)}")
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
            self.episode_index[:] = self.config.distribution.curriculum_start_episode
        out, rows, ref, preview = self._reset_envs(every)
        self.plant_step = out
        return self._observe(out, rows, ref, preview), {}

    def step(self, actions):
        """Apply actions (N, 2) in [-1, 1] for 0.1 s; SAME_STEP autoreset (module docstring)."""
        actions = np.asarray(actions, dtype=float)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2), one row per env; "
                f"got shape {actions.shape}"
            )
        actions = np.clip(actions, -1.0, 1.0)
        inputs = actions * self._u_scale if self._base is None else self._base.applied(actions)
        out = self._plants.step(inputs)
        every = np.arange(self.num_envs)
        ref, preview = self._reference(every, self._t0 + out.t)
        state = out.state.T
        wheels = WheelSlip(*(field.T for field in out.wheels))
        terms = reward_terms(self.config.reward, state, ref, out.u.T, wheels, self._potential)
        if self._base is not None:
            terms = with_correction_penalty(terms, self.config.residual, self._base.held)
        self._potential = terms["potential"]
        distance, terminated, truncated, reward = outcome(
            self.config, state, ref, out.t, terms["reward"]
        )
        info = {**terms, "distance": distance, "t": out.t}
        self._prev_action, self._prev_input = actions, inputs
        self.plant_step = out
        obs = self._observe(out, every, ref, preview)
        self._return += reward
        self._length += 1
        done = terminated | truncated
        if done.any():
            info = self._finish(info, obs, done)
            new, rows, ref, preview = self._reset_envs(done)
            self.plant_step = new
            obs[rows] = self._observe(new, rows, ref, preview)
        return obs, reward, terminated, truncated, info

    def _finish(self, info: dict, obs: np.ndarray, done: np.ndarray) -> dict:
        """Add the final observations, final infos and episode statistics of ``done``."""
        final_obs = np.empty(self.num_envs, dtype=object)
        for k in np.flatnonzero(done):  # Gymnasium's format: an object array of rows
            final_obs[k] = obs[k].copy()
        now = time.perf_counter()
        episode = {
            "r": np.where(done, self._return, 0.0),
            "l": np.where(done, self._length, 0),
            "t": np.where(done, np.round(now - self._start_time, 6), 0.0),
        }
        final_info = {**{k: v.copy() for k, v in info.items()}, "episode": episode}
        final_info.update({f"_{k}": done.copy() for k in info}, _episode=done.copy())
        self._return[done], self._length[done] = 0.0, 0
        return {
            **info,
            "final_obs": final_obs,
            "_final_obs": done.copy(),
            "final_info": final_info,
            "_final_info": done.copy(),
            "episode": episode,
            "_episode": done.copy(),
        }

    def _reset_envs(self, mask: np.ndarray):
        """Draw new episodes for the envs in ``mask``: a loop over those envs, each drawing
        from its own generator in the single env's order (:func:`draw_episode`). Returns
        the plant's output, the reset envs (indices) and their references
        (:meth:`_reference`) at the start."""
        n = self.num_envs
        seeds, states = np.zeros(n, dtype=np.int64), np.zeros((n, 5))
        configs: list = [None] * n
        nominal = self._base_plant.params
        rows = np.flatnonzero(mask)
        for k in rows:
            draw = draw_episode(self._rngs[k], self.config, self._base_plant, self.episode_index[k])
            self._references.assign(k, draw.reference)
            self._t0[k], self.conditions[k] = draw.t0, draw.conditions
            configs[k], seeds[k], states[k] = draw.plant, draw.plant_seed, draw.start
            self._beta_ratio[k], self._noise_octaves[k] = model_terms(draw.conditions, nominal)
        self.episode_index[mask] += 1
        self._prev_action[mask] = 0.0
        self._prev_input[mask] = 0.0
        self._corrections.reset(mask)
        if self._errors is not None:
            self._errors.reset(mask)
        if self._base is not None:
            self._base.reset(rows)
        self._start_time[mask] = time.perf_counter()
        out = self._plants.reset(seeds, states, mask=mask, configs=configs)
        ref, preview = self._reference(rows, self._t0[rows])
        start = out.state[rows]
        self._potential[rows] = potential(
            self.config.reward, ref[0] - start[:, 0], ref[1] - start[:, 1]
        )
        return out, rows, ref, preview

    def _reference(self, rows: np.ndarray, t: np.ndarray) -> tuple:
        """The references of the envs ``rows`` at their times ``t`` (s), and at the preview
        times after them (robot_preview layout, else None), as components, in one call."""
        states = self._references.state(t[:, None] + self._offsets, rows)
        ref = states[:, 0].T
        if not self._preview:
            return ref, None
        return ref, [states[:, k, :3].T for k in range(1, len(self._offsets))]

    def _observe(self, out, rows: np.ndarray, ref, preview) -> np.ndarray:
        """Observations (len(rows), size) of the envs ``rows`` (indices) after ``out``, with
        their references ``ref`` and ``preview`` (:meth:`_reference`)."""
        config = self.config.observation
        estimate = out.estimate[rows].T
        correction = None
        if config.ekf_correction:
            correction = self._corrections.observe(rows, estimate, self._prev_input[rows].T)
        truth = None
        if config.privileged_critic:
            truth = Truth(
                out.state[rows].T,
                self._ground(out.patch[rows]).T,
                self._beta_ratio[rows].T,
                self._noise_octaves[rows],
            )
        prev_action = self._prev_action[rows].T
        command = None
        if self._base is not None:
            t = self._t0[rows] + out.t[rows]
            estimate_rows, covariance_rows = out.estimate[rows], out.covariance[rows]
            solved = self._base.solve(rows, t, estimate_rows, covariance_rows, self.references)
            command = solved.T
        frame = Frame(estimate, ref, preview, prev_action, correction, truth, command)
        if config.held_correction:
            frame.held = self._base.held[rows].T
        if self._errors is not None:
            self._errors.observe(frame, self._t0[rows] + out.t[rows], rows)
        return self._layout.values(frame)

    def _ground(self, patch: np.ndarray) -> np.ndarray:
        """The fields of the patches ``patch`` (indices into the plant's patches), (M, 5)."""
        patches = self._plants.patches
        if self._patch_table[0] is not patches:
            self._patch_table = (patches, patch_fields(patches))
        return self._patch_table[1][patch]
