"""Gymnasium environment ``SSMRTracking-v0``: track a reference with the EKF in the loop.

One step is one 0.1-s control period of :class:`plant.interface.Plant` with the EKF in the loop.
Each reset draws the episode (:func:`learning.env.episode.draw_episode`: reference, ground, true
model parameters, sensor noise and start state; the default randomization ``"flat"`` (Alcayaga et
al. 2025, Sec. 7.3) is the ``terrain`` preset with the nominal model and sensors every episode,
``"randomized"`` draws them, :mod:`learning.env.randomization`) and rebuilds the plant when its
conditions changed. The action ``a`` in [-1, 1]^2 becomes the input ``u = (a_0 v_max, a_1
omega_max)`` (m/s, rad/s) of the nominal input limits. The observation is built from the EKF
estimate by :class:`learning.env.observations.ObservationBuilder` (the privileged critic's entries,
if any, from the simulator's truth); the reward is :func:`learning.env.reward.reward_terms` of the
true state, every term in ``info``; the episode ends by :func:`learning.env.episode.outcome`. These
are the functions the vector env (:mod:`learning.env.vector`) applies to all its robots at once;
here they run on one. With ``EnvConfig.residual`` the action corrects the base NMPC's command
instead (:mod:`learning.env.residual`).

``reset(seed=...)`` restarts the random stream AND the curriculum at
``curriculum_start_episode``, so the same seed gives the same trajectory.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from learning.env.episode import (
    EnvConfig,
    TrainingDistribution,
    draw_episode,
    model_terms,
    outcome,
    patch_fields,
)
from learning.env.observations import ObservationBuilder, Truth, reference_sampler
from learning.env.randomization import EpisodeConditions
from learning.env.residual import BaseCommands, with_correction_penalty
from learning.env.reward import potential, reward_terms
from plant.interface import Plant
from plant.params import ModelParams
from plant.terrain import WheelSlip

__all__ = ["EnvConfig", "SSMRTrackingEnv", "TrainingDistribution"]


class SSMRTrackingEnv(gym.Env):
    """Reference tracking for the skid-steer robot; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None):
        self.config = config or EnvConfig()
        self.render_mode = render_mode
        self._base_plant = self.config.plant_config()
        self._plant = Plant(self._base_plant)
        self.conditions = EpisodeConditions(self._base_plant.terrain, ModelParams(), 1.0)
        self._limits = ModelParams().limits
        self._observation = ObservationBuilder(self.config.observation, self._limits)
        self._u_scale = np.array([self._limits.v_max, self._limits.omega_max])
        residual = self.config.residual
        self._base = None if residual is None else BaseCommands(residual, 1, ModelParams())
        n = self.config.observation.size
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.episode_index = self.config.distribution.curriculum_start_episode
        self.reference = None
        self.plant_step = None  # the last PlantStep (true state, estimate, wheels)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw the episode (module docstring); returns ``(obs, {})``."""
        super().reset(seed=seed)
        if seed is not None:
            self.episode_index = self.config.distribution.curriculum_start_episode
        draw = draw_episode(self.np_random, self.config, self._base_plant, self.episode_index)
        self.reference, self._t0, self.conditions = draw.reference, draw.t0, draw.conditions
        self._sample = reference_sampler(self.reference)
        if draw.plant != self._plant.config:
            self._plant = Plant(draw.plant)
        self._observation.reset()
        if self._base is not None:
            self._base.reset([0])
        out = self._plant.reset(draw.plant_seed, draw.start)
        self.episode_index += 1
        self._model_terms = model_terms(self.conditions, self._base_plant.params)
        ref = self._sample(self._t0)
        self._potential = potential(
            self.config.reward, ref[0] - out.state[0], ref[1] - out.state[1]
        )
        self._prev_action = np.zeros(2)
        return self._observe(out), {}

    def step(self, action):
        """Apply one normalised action for 0.1 s; returns the Gymnasium 5-tuple."""
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if self._base is None:
            out = self._plant.step(action * self._u_scale)
        else:
            out = self._plant.step(self._base.applied(action[None])[0])
        ref = self._sample(self._t0 + out.t)
        state = out.state.tolist()
        wheels = WheelSlip(*(field.tolist() for field in out.wheels))
        info = reward_terms(self.config.reward, state, ref, out.u.tolist(), wheels, self._potential)
        if self._base is not None:
            info = with_correction_penalty(info, self.config.residual, self._base.held[0])
        self._potential = info["potential"]
        distance, terminated, truncated, reward = outcome(
            self.config, state, ref, out.t, info["reward"]
        )
        self._prev_action = action
        info.update(distance=distance, t=out.t)
        return self._observe(out), float(reward), bool(terminated), bool(truncated), info

    @property
    def reference_time(self) -> float:
        """Time (s) on the reference of the current step: entry phase plus elapsed time."""
        return self._t0 + self.plant_step.t

    def _observe(self, out) -> np.ndarray:
        self.plant_step = out
        truth = None
        if self.config.observation.privileged_critic:
            ratios, octaves = self._model_terms
            ground = patch_fields([out.patch])[0]
            truth = Truth(out.state.tolist(), ground.tolist(), ratios.tolist(), octaves)
        t = self._t0 + out.t
        if self._base is None:
            return self._observation(t, out.estimate, self._sample, self._prev_action, truth)
        command = self._base.solve([0], [t], [out.estimate], [out.covariance], [self.reference])
        held = self._base.held[0] if self.config.observation.held_correction else None
        return self._observation(
            t, out.estimate, self._sample, self._prev_action, truth, command[0], out.u, held
        )
