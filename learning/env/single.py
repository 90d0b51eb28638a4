"""Gymnasium environment ``SSMRTracking-v0``: track a reference with the EKF in the loop.

One step is one 0.1-s control period of :class:`plant.interface.Plant` with the EKF in the
loop. Each reset draws the episode's ground, true model parameters and sensor noise from
``EnvConfig.randomization`` (:func:`learning.env.randomization.draw_episode_conditions`; the
default ``"flat"``, Alcayaga et al. 2025, Sec. 7.3, is the ``terrain`` preset with the
nominal model and sensors every episode, ``"randomized"`` is ours,
:data:`learning.env.randomization.DISTRIBUTIONS`) and rebuilds the plant when they changed.
The action ``a`` in [-1, 1]^2 becomes the input ``u = (a_0 v_max, a_1 omega_max)`` (m/s,
rad/s) of the nominal input limits. The observation is built from the EKF estimate by
:class:`learning.env.observations.ObservationBuilder` (the privileged critic's slots, if any,
filled by :func:`learning.env.observations.privileged_terms`); the reward is
:func:`learning.env.reward.reward_terms` of the true state, every term in ``info``.

Episodes (Alcayaga et al. 2025, Sec. 7.3, :class:`TrainingDistribution`): a lemniscate
scaled by U[0.75, 1.25] and shifted by up to 25 % of its amplitude per axis, entered at a
random phase; the robot starts at rest at the reference pose, shifted sideways by
U[-0.3, 0.3] m and turned by ``+-h_n``, a random-sign heading offset ``h_n = min(n *
heading_offset_step, heading_offset_max)`` growing with the episode index ``n`` of this
environment copy (paper: pi/3600 rad per episode up to 2 pi/3). With ``rectangle_fraction >
0`` that share of episodes runs a random square instead (side and speed drawn from the
given ranges; ours, for the corners the paper's square test has and its lemniscates lack).

An episode is truncated after ``episode_length`` s and terminated when the true position is
farther than ``max_distance`` (2 m) from the reference point, with the reward's
termination penalty. ``reset(seed=...)`` restarts the random stream AND the curriculum at
``curriculum_start_episode``, so the same seed gives the same trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from learning.env.observations import (
    ObservationBuilder,
    ObservationConfig,
    privileged_terms,
    reference_sampler,
)
from learning.env.randomization import (
    EpisodeConditions,
    RandomizationConfig,
    draw_episode_conditions,
    plant_config,
    resolve,
)
from learning.env.reward import RewardConfig, potential, reward_terms
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, Square


@dataclass(frozen=True)
class TrainingDistribution:
    """How training episodes are drawn (Alcayaga et al. 2025, Sec. 7.3, unless stated).

    Attributes
    ----------
    spread : float
        Lemniscate scale in U[1 - spread, 1 + spread], centre shift U[-spread, spread] * A.
    heading_offset_step : float
        Growth of the initial heading offset per episode, rad (paper: pi/3600).
    heading_offset_max : float
        Its ceiling, rad (paper: 2 pi/3).
    lateral_offset : float
        Initial sideways offset drawn from U[-lateral_offset, lateral_offset], m (ours).
    random_phase : bool
        Enter the reference at a random time of its first lap (ours).
    rectangle_fraction : float
        Share of episodes on a random square instead of a lemniscate (ours; 0 = paper).
    rectangle_side : (float, float)
        Range of the square's side, m.
    rectangle_speed : (float, float)
        Range of its speed, m/s.
    curriculum_start_episode : int
        Episode index a seeded reset restarts the heading curriculum at (for resuming).
    """

    spread: float = 0.25
    heading_offset_step: float = math.pi / 3600.0
    heading_offset_max: float = 2.0 * math.pi / 3.0
    lateral_offset: float = 0.3
    random_phase: bool = True
    rectangle_fraction: float = 0.0
    rectangle_side: tuple[float, float] = (3.0, 7.0)
    rectangle_speed: tuple[float, float] = (0.3, 0.7)
    curriculum_start_episode: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.spread < 1 or not 0 <= self.rectangle_fraction <= 1:
            raise ValueError("spread must be in [0, 1) and rectangle_fraction in [0, 1]")
        if self.heading_offset_step < 0 or not 0 <= self.heading_offset_max <= math.pi:
            raise ValueError("heading_offset_step must be >= 0, heading_offset_max in [0, pi]")
        for name in ("rectangle_side", "rectangle_speed"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name} must be a range 0 < low <= high, got {(low, high)}")
        if self.lateral_offset < 0 or self.curriculum_start_episode < 0:
            raise ValueError("lateral_offset and curriculum_start_episode must be >= 0")

    def heading_offset(self, episode: int) -> float:
        """h_n = min(n * heading_offset_step, heading_offset_max), rad."""
        return min(episode * self.heading_offset_step, self.heading_offset_max)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines the learning problem.

    Attributes
    ----------
    observation : ObservationConfig
    reward : RewardConfig
    distribution : TrainingDistribution
    episode_length : float
        Truncation time, s.
    max_distance : float
        Termination distance from the reference point, m.
    terrain : str
        Terrain preset of the training ground when ``randomization`` draws none (paper: no
        disturbances, "flat").
    estimator : {"ekf", "oracle"}
        What the observation is built from ("oracle" only as an ablation).
    randomization : str or RandomizationConfig
        Per-episode conditions: a name of :data:`learning.env.randomization.DISTRIBUTIONS`
        ("flat", the default and the paper's, or "randomized") or the ranges themselves
        (a mapping in YAML); stored resolved, so a saved config holds the ranges.
    """

    observation: ObservationConfig = field(default_factory=ObservationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    distribution: TrainingDistribution = field(default_factory=TrainingDistribution)
    episode_length: float = 60.0
    max_distance: float = 2.0
    terrain: str = "flat"
    estimator: str = "ekf"
    randomization: str | RandomizationConfig = "flat"

    def __post_init__(self) -> None:
        if not (self.episode_length > 0 and self.max_distance > 0):
            raise ValueError("episode_length (s) and max_distance (m) must be > 0")
        ranges = resolve(self.randomization)
        object.__setattr__(self, "randomization", ranges)
        if ranges.terrain is not None and self.terrain != "flat":
            raise ValueError(
                f"terrain {self.terrain!r} and a randomization that draws the ground exclude "
                "each other: keep terrain 'flat' or set randomization.terrain to null"
            )
        if ranges.terrain is not None and ranges.terrain.switch_time[1] > self.episode_length:
            raise ValueError(
                f"randomization.terrain.switch_time {ranges.terrain.switch_time} s ends after "
                f"the episode ({self.episode_length} s)"
            )

    def plant_config(self) -> PlantConfig:
        """The plant before randomization: nominal parameters, ``terrain``, the EKF."""
        return PlantConfig(terrain=Terrain.from_preset(self.terrain), estimator=self.estimator)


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
        n = self.config.observation.size
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.episode_index = self.config.distribution.curriculum_start_episode
        self.reference = None
        self.plant_step = None  # the last PlantStep (true state, estimate, wheels)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a reference and a start state (module docstring); returns ``(obs, {})``."""
        super().reset(seed=seed)
        if seed is not None:
            self.episode_index = self.config.distribution.curriculum_start_episode
        rng = self.np_random
        self.reference, self._t0 = draw_reference(rng, self.config)
        self._sample = reference_sampler(self.reference)
        self.conditions = draw_episode_conditions(
            rng, self.config.randomization, self._base_plant.terrain, self._base_plant.params
        )
        episode_plant = plant_config(self.conditions, self._base_plant)
        if episode_plant != self._plant.config:
            self._plant = Plant(episode_plant)
        self._observation.reset()
        plant_seed = int(rng.integers(2**31 - 1))
        start = start_state(
            rng, self.config.distribution, self._sample(self._t0), self.episode_index
        )
        out = self._plant.reset(plant_seed, start)
        self.episode_index += 1
        ref = self._sample(self._t0)
        e_x, e_y = ref[0] - out.state[0], ref[1] - out.state[1]
        self._potential = potential(self.config.reward, e_x, e_y)
        self._prev_action = np.zeros(2)
        return self._observe(out), {}

    def step(self, action):
        """Apply one normalised action for 0.1 s; returns the Gymnasium 5-tuple."""
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        out = self._plant.step(action * self._u_scale)
        ref = self._sample(self._t0 + out.t)
        state = out.state.tolist()
        info = reward_terms(self.config.reward, state, ref, out.u, out.wheels, self._potential)
        self._potential = info["potential"]
        distance = math.hypot(ref[0] - state[0], ref[1] - state[1])
        terminated = distance > self.config.max_distance
        reward = info["reward"] - (self.config.reward.termination_penalty if terminated else 0.0)
        truncated = out.t >= self.config.episode_length - 1e-9 and not terminated
        self._prev_action = action
        info.update(distance=distance, t=out.t)
        return self._observe(out), float(reward), terminated, truncated, info

    @property
    def reference_time(self) -> float:
        """Time (s) on the reference of the current step: entry phase plus elapsed time."""
        return self._t0 + self.plant_step.t

    def _observe(self, out) -> np.ndarray:
        self.plant_step = out
        t, config = self._t0 + out.t, self.config.observation
        obs = self._observation(t, out.estimate, self._sample, self._prev_action)
        if config.privileged_critic:
            obs[config.actor_size :] = privileged_terms(
                config,
                self._limits,
                t,
                out.state,
                self._sample,
                out.patch,
                self.conditions.params,
                self.conditions.sensor_noise_scale,
                nominal=self._base_plant.params,
            )
        return obs


def draw_reference(rng: np.random.Generator, config: EnvConfig):
    """A training reference and the phase ``t0`` (s) it is entered at (module docstring).

    Pure in ``rng``: the single and the vector environment draw through it alike.
    """
    d = config.distribution
    horizon = config.episode_length + max(config.observation.preview_times) + 1.0
    if rng.random() < d.rectangle_fraction:
        side, speed = rng.uniform(*d.rectangle_side), rng.uniform(*d.rectangle_speed)
        lap = 4.0 * side / speed
        t0 = rng.uniform(0.0, lap) if d.random_phase else 0.0
        start = tuple(rng.uniform(-0.5 * side, 0.0, size=2))
        return Square(side, speed, laps=int((t0 + horizon) // lap) + 1, start=start), t0
    period = 2.0 * math.pi / Lemniscate().frequency
    t0 = rng.uniform(0.0, period) if d.random_phase else 0.0
    return Lemniscate.randomised(rng, spread=d.spread, duration=t0 + horizon), t0


def start_state(
    rng: np.random.Generator, distribution: TrainingDistribution, ref_pose, episode: int
) -> np.ndarray:
    """The robot at rest at ``ref_pose`` = (x_r, y_r, psi_r, ...), shifted sideways by
    U[-lateral_offset, lateral_offset] m and turned by +-h_n (episode ``n``); (5,)."""
    d = distribution
    x0, y0, psi0 = ref_pose[:3]
    lateral = rng.uniform(-d.lateral_offset, d.lateral_offset)
    heading = rng.choice([-1.0, 1.0]) * d.heading_offset(episode)
    return np.array(
        [x0 - lateral * math.sin(psi0), y0 + lateral * math.cos(psi0), psi0 + heading, 0, 0]
    )
