"""Per-episode training conditions: the ground, the true model and the sensor noise.

A :class:`RandomizationConfig` (the ``env.randomization`` section of a run config) holds
ranges; :func:`draw_episode_conditions` turns one random generator into one episode's
:class:`EpisodeConditions`. The function is pure (its only state is the generator it is
given), so the single environment and a vector environment draw the same conditions from
the same stream, robot by robot.

One draw, in this order (zero-width ranges and probabilities 0 or 1 consume nothing, so the
``"flat"`` distribution leaves the caller's stream exactly as it was):

1. the ground patch: each field of :class:`TerrainRanges` ~ U[low, high], drawn again while
   the patch lies within ``held_out_margin`` of a held-out preset (below);
2. with probability ``switch_probability``, a switch time ~ U[switch_time] (s after the
   reset) and a second patch drawn as in 1: the ground changes then (the paper's
   "transitory slip"), :class:`plant.terrain.Terrain` with a one-entry schedule;
3. the true b1, b2 each scaled by U[b12_scale] and b4, b6 each by U[b46_scale],
   independently (b3, b5, x_c stay nominal);
4. one sensor-noise factor s, log-uniform on [sensor_noise_scale] (log s ~ U[log low,
   log high], so 0.5 and 2 are equally likely around 1); every sensor's ``noise_std`` is
   multiplied by s (biases, outliers and rates unchanged). The EKF is built on the scaled
   sensor model, as a filter tuned for its sensors would be.

Held out. A preset named in ``held_out`` (default ``mud``) is a combination the agents are
not trained on: a drawn patch is rejected when *every* one of its five fields lies within
``held_out_margin`` x (that field's range width) of the preset's value (a box around the
preset, a few per mille of the range's volume for the default margin). Each field of
``mud`` on its own (slip ratio 0.30 among them) stays inside the ranges; only its
neighbourhood as a whole is never drawn.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.sensors import SensorConfig
from plant.terrain import PRESETS, SlipPatch, Terrain

PATCH_FIELDS = ("slip_ratio", "yaw_slip", "lateral_drift", "rolling_resistance", "unevenness")
"""The fields of :class:`plant.terrain.SlipPatch` that a draw sets, in draw order."""

MAX_REDRAWS = 1000
"""Draws of one patch before a config whose ranges lie inside a held-out box is an error."""

Range = tuple[float, float]


def _check_range(name: str, bounds) -> None:
    low, high = bounds
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise ValueError(f"{name} must be a range (low, high) with low <= high, got {bounds}")


@dataclass(frozen=True)
class TerrainRanges:
    """Ranges of the drawn ground (the randomized distribution's defaults) and of its switch.

    Attributes
    ----------
    slip_ratio, yaw_slip : (float, float)
        Longitudinal and yaw slip ratios, dimensionless, in [0, 1).
    lateral_drift : (float, float)
        Sideways ground velocity, m/s (body frame, + left).
    rolling_resistance : (float, float)
        Extra deceleration c_roll, m/s^2.
    unevenness : (float, float)
        Standard deviation of the band-limited disturbance on v', m/s^2 (twice that on
        omega', rad/s^2); its bandwidth stays the preset default, 1 Hz.
    switch_probability : float
        Share of episodes whose ground changes once, in [0, 1].
    switch_time : (float, float)
        Range of the change time, s after the reset.
    held_out : tuple of str
        Terrain presets (:data:`plant.terrain.PRESETS`) whose neighbourhood is never drawn.
    held_out_margin : float
        Half-width of that neighbourhood per field, as a fraction of the field's range width.
    """

    slip_ratio: Range = (0.0, 0.35)
    yaw_slip: Range = (0.0, 0.35)
    lateral_drift: Range = (-0.05, 0.05)
    rolling_resistance: Range = (0.0, 0.2)
    unevenness: Range = (0.0, 0.4)
    switch_probability: float = 0.5
    switch_time: Range = (5.0, 55.0)
    held_out: tuple[str, ...] = ("mud",)
    held_out_margin: float = 0.05

    def __post_init__(self) -> None:
        for name in (*PATCH_FIELDS, "switch_time"):
            _check_range(name, getattr(self, name))
        SlipPatch("low end", **{f: getattr(self, f)[0] for f in PATCH_FIELDS})
        SlipPatch("high end", **{f: getattr(self, f)[1] for f in PATCH_FIELDS})
        if not 0.0 <= self.switch_probability <= 1.0:
            raise ValueError(f"switch_probability must be in [0, 1], got {self.switch_probability}")
        if self.switch_time[0] < 0:
            raise ValueError(f"switch_time must be >= 0 s, got {self.switch_time}")
        unknown = [name for name in self.held_out if name not in PRESETS]
        if unknown:
            raise ValueError(f"held_out names unknown presets {unknown}; presets: {list(PRESETS)}")
        if not self.held_out_margin >= 0:
            raise ValueError(f"held_out_margin must be >= 0, got {self.held_out_margin}")

    def near_held_out(self, patch: SlipPatch) -> str | None:
        """The held-out preset whose box contains ``patch`` (module docstring), or None."""
        for name in self.held_out:
            preset = PRESETS[name]
            if all(
                abs(getattr(patch, f) - getattr(preset, f))
                <= self.held_out_margin * (getattr(self, f)[1] - getattr(self, f)[0])
                for f in PATCH_FIELDS
            ):
                return name
        return None


@dataclass(frozen=True)
class RandomizationConfig:
    """The per-episode distribution of training conditions (see the module docstring).

    Attributes
    ----------
    name : str
        A label for manifests and tables (:data:`DISTRIBUTIONS` names its presets).
    terrain : TerrainRanges or None
        Ranges of the drawn ground; None keeps the environment's ``terrain`` preset.
    b12_scale : (float, float)
        Range of the factors on the true b1 and on b2 (each drawn on its own), > 0.
    b46_scale : (float, float)
        Range of the factors on the true b4 and on b6, > 0.
    sensor_noise_scale : (float, float)
        Range of the factor on every sensor's noise standard deviation (log-uniform), > 0.
    """

    name: str = "custom"
    terrain: TerrainRanges | None = field(default_factory=TerrainRanges)
    b12_scale: Range = (0.75, 1.35)
    b46_scale: Range = (0.85, 1.15)
    sensor_noise_scale: Range = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name in ("b12_scale", "b46_scale", "sensor_noise_scale"):
            _check_range(name, getattr(self, name))
            if not getattr(self, name)[0] > 0:
                raise ValueError(f"{name} must hold positive factors, got {getattr(self, name)}")


DISTRIBUTIONS: dict[str, RandomizationConfig] = {
    "flat": RandomizationConfig(
        name="flat",
        terrain=None,
        b12_scale=(1.0, 1.0),
        b46_scale=(1.0, 1.0),
        sensor_noise_scale=(1.0, 1.0),
    ),
    "randomized": RandomizationConfig(name="randomized"),
}
"""Named distributions: ``flat`` is the paper's (the env's terrain preset, the nominal model
and sensors: what the ``_flat`` versions were trained on); ``randomized`` is ours (the
shipped agents')."""


def resolve(distribution: str | RandomizationConfig) -> RandomizationConfig:
    """A named distribution of :data:`DISTRIBUTIONS`, or the config itself."""
    if isinstance(distribution, RandomizationConfig):
        return distribution
    if distribution not in DISTRIBUTIONS:
        raise ValueError(
            f"unknown randomization {distribution!r}; named ones: {', '.join(DISTRIBUTIONS)} "
            "(or give a mapping of RandomizationConfig fields)"
        )
    return DISTRIBUTIONS[distribution]


class EpisodeConditions(NamedTuple):
    """What one episode's plant is built from.

    terrain : the ground (with its switch, if any). params : the TRUE model parameters.
    sensor_noise_scale : the factor on every sensor's noise standard deviation.
    """

    terrain: Terrain
    params: ModelParams
    sensor_noise_scale: float


def draw_episode_conditions(
    rng: np.random.Generator,
    config: RandomizationConfig,
    ground: Terrain | None = None,
    nominal: ModelParams | None = None,
) -> EpisodeConditions:
    """Draw one episode's conditions from ``config`` (order and rules: module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness; advanced by the draws that have width.
    config : RandomizationConfig
    ground : Terrain, optional
        The ground when ``config.terrain`` is None (default: flat).
    nominal : ModelParams, optional
        The parameters the scale factors apply to (default: the nominal Pioneer 3-DX).

    Returns
    -------
    EpisodeConditions
    """
    nominal = nominal or ModelParams()
    terrain = ground or Terrain()
    if config.terrain is not None:
        terrain = _draw_terrain(rng, config.terrain)
    b1, b2, b3, b4, b5, b6 = nominal.beta
    s1, s2 = (_uniform(rng, config.b12_scale) for _ in range(2))
    s4, s6 = (_uniform(rng, config.b46_scale) for _ in range(2))
    params = nominal
    if (s1, s2, s4, s6) != (1.0, 1.0, 1.0, 1.0):
        params = dataclasses.replace(
            nominal,
            beta=(b1 * s1, b2 * s2, b3, b4 * s4, b5, b6 * s6),
            name=f"{nominal.name}*b({s1:.3f},{s2:.3f},{s4:.3f},{s6:.3f})",
        )
    low, high = config.sensor_noise_scale
    noise = math.exp(_uniform(rng, (math.log(low), math.log(high))))
    return EpisodeConditions(terrain, params, noise)


def plant_config(conditions: EpisodeConditions, base: PlantConfig) -> PlantConfig:
    """``base`` with the episode's terrain, true parameters and scaled sensor noise."""
    return dataclasses.replace(
        base,
        params=conditions.params,
        terrain=conditions.terrain,
        sensors=scaled_sensors(base.sensors, conditions.sensor_noise_scale),
    )


def scaled_sensors(sensors: SensorConfig, scale: float) -> SensorConfig:
    """Every sensor's ``noise_std`` times ``scale`` (``sensors`` itself when scale is 1)."""
    if scale == 1.0:
        return sensors
    return SensorConfig(
        **{
            name: dataclasses.replace(spec, noise_std=spec.noise_std * scale)
            for name, spec in sensors.specs().items()
        }
    )


def _draw_terrain(rng: np.random.Generator, ranges: TerrainRanges) -> Terrain:
    base = _draw_patch(rng, ranges, "drawn")
    switches = ranges.switch_probability
    if switches == 1.0 or (switches > 0.0 and rng.random() < switches):
        t_switch = _uniform(rng, ranges.switch_time)
        return Terrain(base=base, schedule=((t_switch, _draw_patch(rng, ranges, "switched")),))
    return Terrain(base=base)


def _draw_patch(rng: np.random.Generator, ranges: TerrainRanges, name: str) -> SlipPatch:
    for _ in range(MAX_REDRAWS):
        patch = SlipPatch(name, **{f: _uniform(rng, getattr(ranges, f)) for f in PATCH_FIELDS})
        if ranges.near_held_out(patch) is None:
            return patch
    raise ValueError(
        f"{MAX_REDRAWS} terrain draws in a row fell next to a held-out preset "
        f"{ranges.held_out}: the ranges leave nothing else to draw"
    )


def _uniform(rng: np.random.Generator, bounds: Range) -> float:
    """U[low, high]; a zero-width range returns ``low`` without drawing."""
    low, high = bounds
    return float(low) if low == high else float(rng.uniform(low, high))
