"""Sensors: a position fix, a gyro, a heading source and wheel encoders, all seeded.

Each sensor samples at its own rate; the samples that fall inside a control period are
delivered at its end. Defaults (ours, datasheet-like): position fix 10 Hz, 0.05 m per
axis, 1 % outliers of about 1 m; gyro 10 Hz, 0.02 rad/s noise, 0.01 rad/s bias; heading
10 Hz, 0.03 rad; encoders 10 Hz, 0.02 m/s per track. Encoders see the wheels, not the
ground, so on slippery ground they over-report motion by the slip ratio.

Every sensor draws the same random numbers every period whether or not it delivers, so the
same seed gives every controller the same noise, outliers and dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri

from plant.params import require_real
from plant.streams import DrawAhead

#: Highest sensor rate, Hz: 100 samples per 0.1-s control period, each one EKF update.
MAX_RATE_HZ = 1000.0


@dataclass(frozen=True)
class SensorSpec:
    """One sensor's rate, noise, bias, dropouts and outliers.

    Attributes
    ----------
    rate_hz : float
        Sample rate, Hz, in (0, MAX_RATE_HZ].
    noise_std : float
        Standard deviation of white noise per axis, in the measurement's unit.
    bias : float
        Constant bias added to every axis.
    outlier_prob : float
        Probability in [0, 1] that a sample is an outlier.
    outlier_std : float
        Standard deviation of the extra error of an outlier.
    dropout_windows : tuple of (t_start, t_end)
        Times (s) when the sensor delivers nothing.
    dropout_zones : tuple of (x_min, x_max, y_min, y_max)
        Places (m) where the sensor delivers nothing (e.g. no localisation in a dusty drift).
    enabled : bool
    """

    rate_hz: float = 10.0
    noise_std: float = 0.0
    bias: float = 0.0
    outlier_prob: float = 0.0
    outlier_std: float = 0.0
    dropout_windows: tuple[tuple[float, float], ...] = ()
    dropout_zones: tuple[tuple[float, float, float, float], ...] = ()
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("rate_hz", "noise_std", "bias", "outlier_prob", "outlier_std"):
            require_real(f"sensor {name}", getattr(self, name))
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"sensor rate must be in (0, {MAX_RATE_HZ:g}] Hz, got {self.rate_hz}")
        for name in ("noise_std", "outlier_std"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"sensor {name} must be >= 0, got {value}")
        if not 0.0 <= self.outlier_prob <= 1.0:
            raise ValueError(f"outlier_prob must be in [0, 1], got {self.outlier_prob}")
        for window in self.dropout_windows:
            if len(window) != 2 or not window[0] < window[1]:
                raise ValueError(f"dropout window must be (t_start, t_end), got {window}")
        for zone in self.dropout_zones:
            if len(zone) != 4 or not (zone[0] < zone[1] and zone[2] < zone[3]):
                raise ValueError(f"dropout zone must be (x_min, x_max, y_min, y_max), got {zone}")

    def available(self, t: float, x: float, y: float) -> bool:
        """Whether the sensor delivers at time t (s) and position (x, y) (m)."""
        if not self.enabled:
            return False
        if self.dropout_windows and any(t0 <= t < t1 for t0, t1 in self.dropout_windows):
            return False
        return not (
            self.dropout_zones
            and any(x0 <= x <= x1 and y0 <= y <= y1 for x0, x1, y0, y1 in self.dropout_zones)
        )


@dataclass(frozen=True)
class SensorConfig:
    """The four sensors, with the defaults of the module docstring."""

    position: SensorSpec = field(
        default_factory=lambda: SensorSpec(10.0, 0.05, outlier_prob=0.01, outlier_std=1.0)
    )
    gyro: SensorSpec = field(default_factory=lambda: SensorSpec(10.0, 0.02, bias=0.01))
    heading: SensorSpec = field(default_factory=lambda: SensorSpec(10.0, 0.03))
    encoders: SensorSpec = field(default_factory=lambda: SensorSpec(10.0, 0.02))

    def specs(self) -> dict[str, SensorSpec]:
        return {
            "position": self.position,
            "gyro": self.gyro,
            "heading": self.heading,
            "encoders": self.encoders,
        }


class Measurement(NamedTuple):
    """One sample: which sensor, its time (s) and its value (array)."""

    sensor: str
    t: float
    z: np.ndarray


#: Number of axes each sensor measures.
SENSOR_DIMS = {"position": 2, "gyro": 1, "heading": 1, "encoders": 2}


def true_measurement(sensor: str, state, ground_yaw_rate, half_track) -> tuple:
    """Noise-free value of ``sensor`` for true state [x, y, psi, v, omega], one entry per axis.

    position: (x, y) m; gyro: the chassis' ground yaw rate (rad/s); heading: psi (rad);
    encoders: left and right track surface speeds (v - c omega, v + c omega) (m/s). The
    arguments are floats for one robot, or arrays (B,) (``state`` rows (5, B)) for a batch.
    """
    x, y, psi, v, omega = state
    if sensor == "position":
        return (x, y)
    if sensor == "gyro":
        return (ground_yaw_rate,)
    if sensor == "heading":
        return (psi,)
    return (v - half_track * omega, v + half_track * omega)


class SensorSuite:
    """Samples every sensor over each control period, with seeded noise."""

    def __init__(self, config: SensorConfig, half_track: float, rng: np.random.Generator):
        self.config = config
        self.half_track = half_track
        self._draws = {
            name: DrawAhead(child, 2 * SENSOR_DIMS[name] + 1)
            for name, child in zip(SENSOR_DIMS, rng.spawn(len(SENSOR_DIMS)), strict=True)
        }
        self._specs = config.specs()
        self._outlier_quantile = {
            name: float(ndtri(spec.outlier_prob)) for name, spec in self._specs.items()
        }
        self._sample_index = dict.fromkeys(SENSOR_DIMS, 0)

    def sample(self, t0: float, t1: float, state, ground_yaw_rate: float) -> list[Measurement]:
        """Measurements of every sensor whose sample times fall in (t0, t1] (t1 at t0 == 0)."""
        out = []
        end, start = t1 + 1e-9, t0 - 1e-9
        for name, spec in self._specs.items():
            index = self._sample_index[name]
            while (t_s := index / spec.rate_hz) <= end:
                index += 1
                z = self._draw(name, spec, state, ground_yaw_rate)
                if t_s > start and spec.available(t_s, state[0], state[1]):
                    out.append(Measurement(name, t_s, np.array(z)))
            self._sample_index[name] = index
        return out

    def _draw(self, name, spec: SensorSpec, state, ground_yaw_rate) -> list[float]:
        """One sample: truth + bias + N(0, noise_std^2), plus N(0, outlier_std^2) with
        probability outlier_prob (decided by a third standard normal below its quantile)."""
        draws = self._draws[name].next()
        z = true_measurement(name, state, ground_yaw_rate, self.half_track)
        std, bias = spec.noise_std, spec.bias
        z = [zi + (d * std + bias) for zi, d in zip(z, draws)]
        if draws[-1] < self._outlier_quantile[name]:
            dim = len(z)
            z = [zi + d * spec.outlier_std for zi, d in zip(z, draws[dim:-1])]
        return z
