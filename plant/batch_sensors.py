"""The sensors of B robots sampled together, exactly as :class:`plant.sensors.SensorSuite`.

Each robot keeps its own seeded generator per sensor, its own sample clock and its own
:class:`plant.sensors.SensorSpec` (rate, noise, bias, outliers, dropout windows and zones),
held here as arrays (one entry per robot; windows and zones padded with boxes that contain
nothing). A robot's draws come from :class:`plant.streams.NormalStreams`, so robot k sees
the very numbers a single-robot suite seeded alike would.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri

from plant.sensors import SENSOR_DIMS, SensorConfig, true_measurement
from plant.streams import NormalStreams

#: Sensor order, as the single-robot suite draws and delivers them.
SENSORS = tuple(SENSOR_DIMS)


class SampleSlot(NamedTuple):
    """One sample of one sensor for every robot whose sample was due.

    sensor : name. delivered : (B,) bool, the robots that got a measurement.
    t : (B,) sample times, s. z : (dim, B) the measurements (finite everywhere).
    """

    sensor: str
    delivered: np.ndarray
    t: np.ndarray
    z: np.ndarray


class _SpecArrays(NamedTuple):
    rate: np.ndarray
    noise_std: np.ndarray
    bias: np.ndarray
    outlier_quantile: np.ndarray
    outlier_std: np.ndarray
    enabled: np.ndarray
    windows: np.ndarray  # (B, W, 2): t_start, t_end
    zones: np.ndarray  # (B, Z, 4): x_min, x_max, y_min, y_max
    always_available: bool  # every robot's sensor enabled, without windows or zones
    has_outliers: bool  # some robot's outlier_prob > 0


class BatchSensors:
    """The four sensors of B robots; configure with :meth:`configure`, seed per robot."""

    def __init__(self, n_robots: int, block: int = 256):
        self.n_robots = n_robots
        self._streams = {
            name: NormalStreams(n_robots, 2 * dim + 1, block) for name, dim in SENSOR_DIMS.items()
        }
        self._sample_index = {name: np.zeros(n_robots, dtype=np.int64) for name in SENSORS}
        self._specs: dict[str, _SpecArrays] = {}

    def configure(self, configs: list[SensorConfig]) -> None:
        """Per-robot sensor configurations (one :class:`SensorConfig` per robot)."""
        self._specs = {name: _spec_arrays([c.specs()[name] for c in configs]) for name in SENSORS}

    def seed(self, robot: int, generator: np.random.Generator) -> None:
        """Restart robot ``robot``'s clocks and streams as ``SensorSuite(..., generator)``."""
        for name, child in zip(SENSORS, generator.spawn(len(SENSORS)), strict=True):
            self._streams[name].seed(robot, child)
            self._sample_index[name][robot] = 0

    def sample(self, t0, t1, rows, ground_yaw_rate, half_track, mask=None) -> list[SampleSlot]:
        """Samples whose times fall in (t0, t1] (t1 at t0 == 0), in the single suite's order.

        Parameters
        ----------
        t0, t1 : arrays (B,)
            Start and end of each robot's period, s.
        rows : array (5, B)
            True states at t1.
        ground_yaw_rate : array (B,)
            (1 - i_yaw) omega, what the gyros measure, rad/s.
        half_track : array (B,)
            m, for the encoders' track speeds.
        mask : array (B,) of bool, optional
            Robots that sample now (default all); the others' clocks and streams stay.
        """
        slots = []
        end, start = t1 + 1e-9, t0 - 1e-9
        for name in SENSORS:
            spec, index = self._specs[name], self._sample_index[name]
            truth = None
            while True:
                t_s = index / spec.rate
                due = t_s <= end
                if mask is not None:
                    due &= mask
                if not due.any():
                    break
                draws = self._streams[name].take(due)
                index += due
                delivered = due & (t_s > start)
                if not spec.always_available:
                    delivered &= _available(spec, t_s, rows[0], rows[1])
                if truth is None:
                    truth = np.array(true_measurement(name, rows, ground_yaw_rate, half_track))
                z = _measure(truth, draws, spec, SENSOR_DIMS[name])
                slots.append(SampleSlot(name, delivered, t_s, z))
        return slots


def _measure(truth, draws, spec: _SpecArrays, dim: int) -> np.ndarray:
    """truth + bias + N(0, noise_std^2), plus N(0, outlier_std^2) where the last draw is
    below the outlier quantile (as ``SensorSuite._draw``); draws is (2 dim + 1, B)."""
    z = truth + (draws[:dim] * spec.noise_std + spec.bias)
    if not spec.has_outliers:
        return z
    outlier = draws[-1] < spec.outlier_quantile
    return np.where(outlier, z + draws[dim:-1] * spec.outlier_std, z)


def _available(spec: _SpecArrays, t, x, y) -> np.ndarray:
    """``SensorSpec.available`` for every robot: enabled, outside windows and zones."""
    ok = spec.enabled.copy()
    if spec.windows.shape[1]:
        start, end = spec.windows[..., 0], spec.windows[..., 1]
        ok &= ~((start <= t[:, None]) & (t[:, None] < end)).any(axis=1)
    if spec.zones.shape[1]:
        z = spec.zones
        inside = (z[..., 0] <= x[:, None]) & (x[:, None] <= z[..., 1])
        inside &= (z[..., 2] <= y[:, None]) & (y[:, None] <= z[..., 3])
        ok &= ~inside.any(axis=1)
    return ok


def _spec_arrays(specs) -> _SpecArrays:
    """One sensor's specs of every robot as arrays; windows and zones padded with empties."""
    n_windows = max(len(s.dropout_windows) for s in specs)
    n_zones = max(len(s.dropout_zones) for s in specs)
    windows = np.tile([math.inf, -math.inf], (len(specs), n_windows, 1))
    zones = np.tile([math.inf, -math.inf, math.inf, -math.inf], (len(specs), n_zones, 1))
    for k, s in enumerate(specs):
        windows[k, : len(s.dropout_windows)] = s.dropout_windows or np.empty((0, 2))
        zones[k, : len(s.dropout_zones)] = s.dropout_zones or np.empty((0, 4))
    enabled = np.array([s.enabled for s in specs])
    return _SpecArrays(
        rate=np.array([s.rate_hz for s in specs]),
        noise_std=np.array([s.noise_std for s in specs]),
        bias=np.array([s.bias for s in specs]),
        outlier_quantile=np.array([float(ndtri(s.outlier_prob)) for s in specs]),
        outlier_std=np.array([s.outlier_std for s in specs]),
        enabled=enabled,
        windows=windows,
        zones=zones,
        always_available=bool(enabled.all()) and not n_windows and not n_zones,
        has_outliers=any(s.outlier_prob > 0 for s in specs),
    )
