"""``SSMRTracking-v0`` for N robots at once: a Gymnasium ``VectorEnv`` over the batched plant.

::

    import gymnasium, learning
    envs = gymnasium.make_vec(
        "SSMRTracking-v0", num_envs=64, vectorization_mode="vector_entry_point"
    )
    obs, info = envs.reset(seed=0)                  # env k: the single env's reset(seed=0 + k)
    obs, reward, terminated, truncated, info = envs.step(actions)   # actions (64, 2)

Env k is :class:`learning.env.single.SSMRTrackingEnv` with its own random stream (seed ``s + k``
for ``reset(seed=s)``), its own heading curriculum, episode conditions
(:func:`learning.env.randomization.draw_episode_conditions`), reference and start state
(:func:`learning.env.single.draw_reference`, :func:`learning.env.single.start_state`),
drawn in the single env's order; the N robots are one :class:`plant.batch.BatchPlant`
(robot k reproduces ``Plant`` to rounding, about 1e-12 per step: NumPy's vectorised
cos/sin are not libm's).
Observations and rewards are the single env's functions (:class:`ObservationBuilder`,
:func:`privileged_terms`, :func:`reward_terms`) applied per robot in a Python loop: each
robot has its own reference object, so the loop is what remains of the per-robot cost
(``benchmarks/bench_vec_env.py`` measures it).

Autoreset is Gymnasium's ``AutoresetMode.SAME_STEP`` (as SB3's VecEnv): the step that ends
env k's episode returns the first observation of its next episode, with the last one in
``info["final_obs"][k]`` and that step's info in ``info["final_info"]`` (masks
``"_final_obs"``, ``"_final_info"``). ``info["episode"]`` holds ``r`` (return), ``l``
(length, steps) and ``t`` (wall time, s) of the episodes that ended, mask ``"_episode"``, as
Gymnasium's ``RecordEpisodeStatistics`` reports them.
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from learning.env.observations import ObservationBuilder, privileged_terms, reference_sampler
from learning.env.randomization import EpisodeConditions, draw_episode_conditions, plant_config
from learning.env.reward import TERMS, potential, reward_terms
from learning.env.single import EnvConfig, draw_reference, start_state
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
        RK4 of the batched plant.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self, num_envs: int, config: EnvConfig | None = None, kernel: str = "auto", **_ignored
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = num_envs
        self.config = config or EnvConfig()
        self.render_mode = None
        self._base_plant = self.config.plant_config()
        self._plants = BatchPlant(self._base_plant, n_robots=num_envs, kernel=kernel)
        self._limits = ModelParams().limits
        self._u_scale = np.array([self._limits.v_max, self._limits.omega_max])
        n = self.config.observation.size
        self.single_observation_space = gym.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._builders = [
            ObservationBuilder(self.config.observation, self._limits) for _ in range(num_envs)
        ]
        start = self.config.distribution.curriculum_start_episode
        self.episode_index = np.full(num_envs, start, dtype=np.int64)
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self.conditions = [
            EpisodeConditions(self._base_plant.terrain, ModelParams(), 1.0)
        ] * num_envs
        self.references: list = [None] * num_envs
        self._samplers: list = [None] * num_envs
        self._t0 = np.zeros(num_envs)
        self._potential = np.zeros(num_envs)
        self._prev_action = np.zeros((num_envs, 2))
        self._return = np.zeros(num_envs)
        self._length = np.zeros(num_envs, dtype=np.int64)
        self._start_time = np.zeros(num_envs)
        self.plant_step = None  # the last BatchStep

    def reset(self, *, seed=None, options=None):
        """Restart every env (``seed`` s gives env k the seed s + k, or give N seeds)."""
        if seed is not None:
            seeds = [seed + k for k in range(self.num_envs)] if np.isscalar(seed) else seed
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset needs one seed or {self.num_envs}, got {len(seeds)}")
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
            self.episode_index[:] = self.config.distribution.curriculum_start_episode
        out = self._reset_envs(np.ones(self.num_envs, dtype=bool))
        return self._observe(out, np.ones(self.num_envs, dtype=bool)), {}

    def step(self, actions):
        """Apply actions (N, 2) in [-1, 1] for 0.1 s; SAME_STEP autoreset (module docstring)."""
        actions = np.clip(np.asarray(actions, dtype=float).reshape(self.num_envs, 2), -1.0, 1.0)
        out = self._plants.step(actions * self._u_scale)
        info = self._rewards(out)
        distance = info["distance"]
        terminated = distance > self.config.max_distance
        reward = info["reward"] - np.where(terminated, self.config.reward.termination_penalty, 0.0)
        truncated = (out.t >= self.config.episode_length - 1e-9) & ~terminated
        self._prev_action = actions
        obs = self._observe(out, np.ones(self.num_envs, dtype=bool))
        self._return += reward
        self._length += 1
        done = terminated | truncated
        if done.any():
            info = self._finish(info, obs, done)
            new = self._reset_envs(done)
            obs[done] = self._observe(new, done)[done]
        return obs, reward, terminated, truncated, info

    def _finish(self, info: dict, obs: np.ndarray, done: np.ndarray) -> dict:
        """Add the final observations, final infos and episode statistics of ``done``."""
        final_obs = np.empty(self.num_envs, dtype=object)
        for k in np.flatnonzero(done):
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
        """Draw new episodes for the envs in ``mask`` (the single env's draws, in its order)."""
        n = self.num_envs
        seeds, states = np.zeros(n, dtype=np.int64), np.zeros((n, 5))
        configs: list = [None] * n
        base = self._base_plant
        for k in np.flatnonzero(mask):
            rng = self._rngs[k]
            self.references[k], self._t0[k] = draw_reference(rng, self.config)
            self._samplers[k] = reference_sampler(self.references[k])
            self.conditions[k] = draw_episode_conditions(
                rng, self.config.randomization, base.terrain, base.params
            )
            configs[k] = plant_config(self.conditions[k], base)
            seeds[k] = int(rng.integers(2**31 - 1))
            ref = self._samplers[k](self._t0[k])
            states[k] = start_state(rng, self.config.distribution, ref, int(self.episode_index[k]))
            self._builders[k].reset()
            self._potential[k] = potential(
                self.config.reward, ref[0] - states[k, 0], ref[1] - states[k, 1]
            )
        self.episode_index[mask] += 1
        self._prev_action[mask] = 0.0
        self._start_time[mask] = time.perf_counter()
        return self._plants.reset(seeds, states, mask=mask, configs=configs)

    def _rewards(self, out) -> dict:
        """:func:`reward_terms` of each robot (a Python loop), as arrays of :data:`INFO_KEYS`."""
        columns = {key: np.zeros(self.num_envs) for key in INFO_KEYS}
        wheels = [np.asarray(f) for f in out.wheels]
        reward_config = self.config.reward
        for k in range(self.num_envs):
            t = self._t0[k] + out.t[k]
            ref = self._samplers[k](t)
            state = out.state[k].tolist()
            terms = reward_terms(
                reward_config,
                state,
                ref,
                out.u[k],
                WheelSlip(*(w[k] for w in wheels)),
                self._potential[k],
            )
            terms.update(distance=math.hypot(ref[0] - state[0], ref[1] - state[1]), t=out.t[k])
            for key in INFO_KEYS:
                columns[key][k] = terms[key]
        self._potential[:] = columns["potential"]
        return columns

    def _observe(self, out, mask: np.ndarray) -> np.ndarray:
        """Observations of the envs in ``mask`` (others zero): the single env's builders."""
        self.plant_step = out
        config = self.config.observation
        obs = np.zeros((self.num_envs, config.size), dtype=np.float32)
        for k in np.flatnonzero(mask):
            t, sample = self._t0[k] + out.t[k], self._samplers[k]
            obs[k] = self._builders[k](t, out.estimate[k], sample, self._prev_action[k])
            if config.privileged_critic:
                obs[k, config.actor_size :] = privileged_terms(
                    config,
                    self._limits,
                    t,
                    out.state[k],
                    sample,
                    self._plants.patches[out.patch[k]],
                    self.conditions[k].params,
                    self.conditions[k].sensor_noise_scale,
                    nominal=self._base_plant.params,
                )
        return obs
