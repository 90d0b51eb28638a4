"""One definition of an episode of ``SSMRTracking-v0``, over arrays of robots.

The single env (:mod:`learning.env.single`, a batch of one) and the vector env
(:mod:`learning.env.vector`) both run their episodes by what is defined here:

- the configuration, :class:`EnvConfig` and its :class:`TrainingDistribution`;
- the per-episode draws (:func:`draw_episode`: reference, conditions, plant seed, start
  state, in this order from the episode's random stream, so that env k of a vector env
  draws what a single env seeded alike draws);
- the references of N robots as arrays (:class:`ReferenceTable`), sampled at N times (or
  N x K preview times) in one call;
- the outcome rules (:func:`outcome`: termination, truncation, the penalised reward);
- the privileged critic's model terms and ground (:func:`model_terms`, :func:`patch_fields`).

Episodes (Alcayaga et al. 2025, Sec. 7.3; :class:`TrainingDistribution`): a lemniscate scaled by
U[0.75, 1.25] and shifted by up to 25 % of its amplitude per axis, entered at a random phase; the
robot starts at rest at the reference pose, shifted sideways by U[-0.3, 0.3] m and turned by
``+-h_n``, a random-sign heading offset ``h_n = min(n * heading_offset_step, heading_offset_max)``
growing with the episode index ``n`` of this environment copy (paper: pi/3600 rad per episode up to
2 pi/3). With ``rectangle_fraction > 0`` that share of episodes runs a random square instead (side
and speed drawn from the given ranges; ours, for the corners the paper's square test has and its
lemniscates lack). With ``paths`` set (a :class:`learning.env.paths.PathFamily`), every episode
draws its reference from that family instead: lemniscates, polygons and closed splines with
speed profiles, as a :class:`sim.references.SampledPath` entered at its start (the family draws
the start point along the lap), never near a held-out evaluation reference.

An episode is truncated after ``episode_length`` s and terminated when the true position is
farther than ``max_distance`` (2 m) from the reference point, with the reward's
termination penalty.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from learning.env.observations import ObservationConfig, reference_sampler
from learning.env.ops import ops_of
from learning.env.paths import PathFamily, draw_path
from learning.env.randomization import (
    PATCH_FIELDS,
    EpisodeConditions,
    RandomizationConfig,
    draw_episode_conditions,
    plant_config,
    resolve,
)
from learning.env.residual import ResidualConfig
from learning.env.reward import RewardConfig
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, SampledPath, Square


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
    paths : PathFamily or None
        The family of drawn paths (ours; :mod:`learning.env.paths`); None (the default)
        draws the lemniscates and squares above, the random stream exactly as before.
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
    paths: PathFamily | None = None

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
        if self.paths is not None and self.rectangle_fraction > 0:
            raise ValueError(
                "paths and rectangle_fraction exclude each other: the path family draws its "
                "own polygons (set rectangle_fraction to 0)"
            )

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
    residual : ResidualConfig, optional
        A residual agent's env (:mod:`learning.env.residual`): the action corrects the base
        NMPC's command, within a bound, and the observation gains that command
        (``observation.nmpc_command``, set here) and, in the integrated mode, the held
        correction (``observation.held_correction``, set here). None (the default): the
        action is the input.
    """

    observation: ObservationConfig = field(default_factory=ObservationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    distribution: TrainingDistribution = field(default_factory=TrainingDistribution)
    episode_length: float = 60.0
    max_distance: float = 2.0
    terrain: str = "flat"
    estimator: str = "ekf"
    randomization: str | RandomizationConfig = "flat"
    residual: ResidualConfig | None = None

    def __post_init__(self) -> None:
        if not (self.episode_length > 0 and self.max_distance > 0):
            raise ValueError("episode_length (s) and max_distance (m) must be > 0")
        integrated = self.residual is not None and self.residual.integrated
        if self.observation.held_correction and not integrated:
            raise ValueError(
                "observation.held_correction is the integrated residual env's tail: set "
                "residual.mode to integrated too, or leave held_correction false"
            )
        if self.residual is not None:
            with_tails = dataclasses.replace(
                self.observation, nmpc_command=True, held_correction=integrated
            )
            object.__setattr__(self, "observation", with_tails)
        if self.observation.nmpc_command and self.residual is None:
            raise ValueError(
                "observation.nmpc_command is the residual env's tail: set residual "
                "(base and bound) too, or leave nmpc_command false"
            )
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


def draw_reference(rng: np.random.Generator, config: EnvConfig):
    """A training reference and the phase ``t0`` (s) it is entered at (module docstring).

    Pure in ``rng``: the single and the vector environment draw through it alike.
    """
    d = config.distribution
    horizon = config.episode_length + max(config.observation.preview_times) + 1.0
    if d.paths is not None:
        return draw_path(rng, d.paths, horizon, d.random_phase), 0.0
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


class EpisodeDraw(NamedTuple):
    """One episode's draws: the reference and its entry phase ``t0`` (s), the conditions,
    the plant they build, the plant's seed and the start state (5,)."""

    reference: object
    t0: float
    conditions: EpisodeConditions
    plant: PlantConfig
    plant_seed: int
    start: np.ndarray


def draw_episode(
    rng: np.random.Generator, config: EnvConfig, base: PlantConfig, episode: int
) -> EpisodeDraw:
    """Every draw of episode ``episode`` of one env copy from its stream ``rng``, in order:
    reference, conditions, plant seed, start state. ``base``: the plant before
    randomization (:meth:`EnvConfig.plant_config`)."""
    reference, t0 = draw_reference(rng, config)
    conditions = draw_episode_conditions(rng, config.randomization, base.terrain, base.params)
    plant_seed = int(rng.integers(2**31 - 1))
    ref = reference_sampler(reference)(t0)
    start = start_state(rng, config.distribution, ref, episode)
    return EpisodeDraw(reference, t0, conditions, plant_config(conditions, base), plant_seed, start)


class ReferenceTable:
    """The training references of N robots (:class:`sim.references.Lemniscate`,
    :class:`sim.references.Square` or :class:`sim.references.SampledPath`, what
    :func:`draw_reference` draws) as arrays.

    ``state(t)`` evaluates robot k's reference at ``t[k]`` by the classes' own formulas
    (their ``state``), all robots in one call; ``references[k]`` is robot k's object.
    Sampled paths are rows of one table (N, L, 5), padded to the longest one assigned.
    """

    _KINDS = (Lemniscate, Square, SampledPath)

    def __init__(self, n: int):
        self.references: list = [None] * n
        self.kind = np.zeros(n, dtype=int)  # index into _KINDS
        # lemniscate: a = A scale (m), f (rad/s), centre (m); square: side (m), speed (m/s),
        # edge time (s), edges run (4 laps), first corner (m); sampled: grid step dt (s),
        # last row index; all: duration (s)
        self._params = {
            name: np.zeros(n)
            for name in ("a", "f", "cx", "cy", "side", "speed", "edge_time", "edges", "x0", "y0")
        }
        self._params.update(duration=np.ones(n), dt=np.ones(n), last=np.ones(n, dtype=int))
        self._samples = np.zeros((n, 2, 5))

    def assign(self, k: int, reference) -> None:
        """Make ``reference`` robot k's."""
        if isinstance(reference, Lemniscate):
            values = {
                "a": reference.amplitude * reference.scale,
                "f": reference.frequency,
                "cx": reference.center[0],
                "cy": reference.center[1],
            }
        elif isinstance(reference, Square):
            values = {
                "side": reference.side,
                "speed": reference.speed,
                "edge_time": reference.edge_time,
                "edges": 4 * reference.laps,
                "x0": reference.start[0],
                "y0": reference.start[1],
            }
        elif isinstance(reference, SampledPath):
            values = {"dt": reference.dt, "last": len(reference.table) - 1}
            self._store_rows(k, reference.table)
        else:
            raise ValueError(
                "a training reference is a Lemniscate or a Square or a SampledPath, got "
                f"{type(reference).__name__}"
            )
        for name, value in values.items():
            self._params[name][k] = value
        self._params["duration"][k] = reference.duration
        self.kind[k] = next(i for i, cls in enumerate(self._KINDS) if isinstance(reference, cls))
        self.references[k] = reference

    def _store_rows(self, k: int, table: np.ndarray) -> None:
        """Robot k's sampled rows into the padded table, widening it when they are longer."""
        if len(table) > self._samples.shape[1]:
            wider = np.zeros((len(self._samples), len(table), 5))
            wider[:, : self._samples.shape[1]] = self._samples
            self._samples = wider
        self._samples[k, : len(table)] = table

    def state(self, t: np.ndarray, rows=None) -> np.ndarray:
        """``[x_r, y_r, psi_r, v_r, omega_r]`` of the robots ``rows`` (indices, default
        all) at their times ``t``, (M,) or (M, K) (s); returns ``t.shape + (5,)``."""
        t = np.asarray(t, dtype=float)
        rows = np.arange(len(self.kind)) if rows is None else np.asarray(rows)
        kind = self.kind[rows]
        formulas = (self._lemniscate, self._square, self._sampled)
        first = kind[0] if kind.size else 0
        if np.all(kind == first):
            return formulas[first](t, rows)
        out = np.empty(t.shape + (5,))
        for index, formula in enumerate(formulas):
            subset = kind == index
            if subset.any():
                out[subset] = formula(t[subset], rows[subset])
        return out

    def _column(self, name: str, rows, t: np.ndarray) -> np.ndarray:
        """Parameter ``name`` of ``rows``, shaped to broadcast against ``t``."""
        return self._params[name][rows].reshape((-1,) + (1,) * (t.ndim - 1))

    def _lemniscate(self, t: np.ndarray, rows) -> np.ndarray:
        """:meth:`sim.references.Lemniscate.state_scalar` with per-robot a, f, centre and
        duration (its formulas, written with sin s and cos s only)."""
        a, f, duration = (self._column(name, rows, t) for name in ("a", "f", "duration"))
        s = f * np.minimum(t, duration)
        sin_s, cos_s = np.sin(s), np.cos(s)
        dx, dy = -a * f * sin_s, a * f * (1.0 - 2.0 * sin_s * sin_s)
        ddx, ddy = -a * f * f * cos_s, -4.0 * a * f * f * sin_s * cos_s
        v2 = dx * dx + dy * dy
        moving = t <= duration
        return np.stack(
            [
                self._column("cx", rows, t) + a * cos_s,
                self._column("cy", rows, t) + a * sin_s * cos_s,
                0.5 * np.pi + np.arctan2(-dx, dy),
                np.where(moving, np.sqrt(v2), 0.0),
                np.where(moving, (dx * ddy - dy * ddx) / v2, 0.0),
            ],
            axis=-1,
        )

    def _square(self, t: np.ndarray, rows) -> np.ndarray:
        """:meth:`sim.references.Square.state` with per-robot side, speed, laps, start."""
        side, speed, duration = (self._column(n, rows, t) for n in ("side", "speed", "duration"))
        edge_time, edges = self._column("edge_time", rows, t), self._column("edges", rows, t)
        phase = np.clip(t, 0.0, duration) / edge_time
        k = np.minimum(np.floor(phase), edges - 1)
        along = (phase - k) * side
        corner = (k % 4).astype(int)
        unit = np.array(Square._UNIT_CORNERS)[corner]
        direction = np.array(Square._DIRECTIONS)[corner]
        x0, y0 = self._column("x0", rows, t), self._column("y0", rows, t)
        return np.stack(
            [
                x0 + side * unit[..., 0] + along * direction[..., 0],
                y0 + side * unit[..., 1] + along * direction[..., 1],
                0.5 * np.pi * k,
                np.where(t <= duration, speed, 0.0),
                np.zeros_like(t),
            ],
            axis=-1,
        )

    def _sampled(self, t: np.ndarray, rows) -> np.ndarray:
        """:meth:`sim.references.SampledPath.state` with per-robot rows, dt and duration."""
        dt, duration = self._column("dt", rows, t), self._column("duration", rows, t)
        position = np.clip(t, 0.0, duration) / dt
        i = np.minimum(np.floor(position).astype(int), self._column("last", rows, t) - 1)
        f = (position - i)[..., None]
        robot = np.asarray(rows).reshape((-1,) + (1,) * (t.ndim - 1))
        a, b = self._samples[robot, i], self._samples[robot, i + 1]
        out = a + f * (b - a)
        out[..., 3:] *= (t <= duration)[..., None]
        return out


def outcome(config: EnvConfig, state, ref, t, reward):
    """The outcome rules after a step: ``(distance, terminated, truncated, penalised
    reward)`` of one robot (floats) or of N (components: arrays (N,)).

    ``distance = ||(x_r - x, y_r - y)||`` (m, the true ``state`` against ``ref``);
    terminated where ``distance > max_distance``, which costs the reward's
    ``termination_penalty``; truncated where the episode time ``t`` (s) reached
    ``episode_length`` and not terminated.
    """
    ops = ops_of(state[0])
    distance = ops.hypot(ref[0] - state[0], ref[1] - state[1])
    terminated = distance > config.max_distance
    truncated = ops.and_not(t >= config.episode_length - 1e-9, terminated)
    return distance, terminated, truncated, reward - config.reward.termination_penalty * terminated


def model_terms(conditions: EpisodeConditions, nominal: ModelParams) -> tuple[np.ndarray, float]:
    """The episode's privileged model terms: ``[b1/b1n - 1, b2/b2n - 1, b4/b4n - 1,
    b6/b6n - 1]`` of the true model against ``nominal``, and log2(sensor_noise_scale)."""
    beta, beta_n = conditions.params.beta, nominal.beta
    ratios = np.array([beta[i] / beta_n[i] - 1.0 for i in (0, 1, 3, 5)])
    return ratios, math.log2(conditions.sensor_noise_scale)


def patch_fields(patches) -> np.ndarray:
    """The :data:`learning.env.randomization.PATCH_FIELDS` of ``patches`` (SlipPatch), (P, 5)."""
    return np.array([[getattr(patch, f) for f in PATCH_FIELDS] for patch in patches])
