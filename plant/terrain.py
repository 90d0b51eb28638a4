"""Terrain: where and when the ground slips, and the per-wheel slip it causes.

A :class:`Terrain` is a base :class:`SlipPatch` plus an optional time schedule and optional
rectangular regions, each with its own patch. The patch in force at time t and position
(x, y) is the last region that contains (x, y); else the last schedule entry whose start
time is <= t; else the base. Unevenness is band-limited noise: two unit-variance
first-order Gauss-Markov processes with bandwidth ``unevenness_bandwidth``, scaled by the
patch's ``unevenness`` and added to the speed dynamics (d_v, d_omega of Eq. 10 of
Alcayaga et al. 2025).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from plant.params import Geometry, require_real
from plant.streams import DrawAhead

#: Allowed range (low, high, unit) of each SlipPatch field. Slip ratios below 1 (the chassis
#: still moves); drift, rolling resistance and unevenness well beyond the muddiest preset
#: (0.05 m/s, 0.2 m/s^2, 0.3 m/s^2) but short of reversing the robot at full thrust; a
#: bandwidth up to 50 Hz (beyond the 5-Hz Nyquist rate of the 0.1-s control period the
#: disturbance is white anyway).
PATCH_BOUNDS: dict[str, tuple[float, float, str]] = {
    "slip_ratio": (0.0, 1.0, ""),
    "yaw_slip": (0.0, 1.0, ""),
    "lateral_drift": (-1.0, 1.0, " m/s"),
    "rolling_resistance": (0.0, 2.0, " m/s^2"),
    "unevenness": (0.0, 2.0, " m/s^2"),
    "unevenness_bandwidth": (0.0, 50.0, " Hz"),
}
_OPEN_ABOVE = ("slip_ratio", "yaw_slip")


@dataclass(frozen=True)
class SlipPatch:
    """Slip parameters of one kind of ground.

    Attributes
    ----------
    name : str
    slip_ratio : float
        Longitudinal slip ratio i in [0, 1): the chassis moves at (1 - i) of the track speed.
    yaw_slip : float
        Yaw slip in [0, 1): the chassis turns at (1 - i_yaw) of the commanded turning speed.
    lateral_drift : float
        Constant sideways ground velocity (side slope, loose soil), m/s, body frame, + left.
    rolling_resistance : float
        Extra deceleration c_roll (m/s^2) opposing the forward speed.

    Each field's allowed range is in :data:`PATCH_BOUNDS`.
    unevenness : float
        Standard deviation of the band-limited disturbance on v' (m/s^2); the one on
        omega' is twice that (rad/s^2), since short wheelbases turn rough ground into yaw.
    unevenness_bandwidth : float
        Bandwidth of that disturbance, Hz.
    """

    name: str = "flat"
    slip_ratio: float = 0.0
    yaw_slip: float = 0.0
    lateral_drift: float = 0.0
    rolling_resistance: float = 0.0
    unevenness: float = 0.0
    unevenness_bandwidth: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"terrain name must be a string, got {self.name!r}")
        for name, (low, high, unit) in PATCH_BOUNDS.items():
            value = getattr(self, name)
            require_real(f"{name} of terrain {self.name!r}", value)
            if not low <= value <= high or (name in _OPEN_ABOVE and value == high):
                bracket = ")" if name in _OPEN_ABOVE else "]"
                raise ValueError(
                    f"{name} of terrain {self.name!r} must be in [{low:g}, {high:g}{bracket}"
                    f"{unit}, got {value}"
                )
        if not self.unevenness_bandwidth > 0:
            raise ValueError(
                f"unevenness_bandwidth of terrain {self.name!r} must be > 0 Hz, "
                f"got {self.unevenness_bandwidth}"
            )

    def slip_vector(self, noise_v: float = 0.0, noise_omega: float = 0.0) -> tuple:
        """Slip parameters in the order of ``plant.dynamics.SLIP_NAMES``."""
        return (
            self.slip_ratio,
            self.yaw_slip,
            self.lateral_drift,
            self.rolling_resistance,
            self.unevenness * noise_v,
            2.0 * self.unevenness * noise_omega,
        )


#: Terrain presets (ours; slip ratios of this order are reported for tracked and skid-steer
#: vehicles on gravel, loose soil and mud). ``slippery_uneven`` is the robustness tests'
#: "low-friction uneven" ground (Alcayaga et al. 2025, Sec. 7.7).
PRESETS: dict[str, SlipPatch] = {
    p.name: p
    for p in (
        SlipPatch("flat"),
        SlipPatch("gravel", 0.05, 0.05, 0.0, 0.05, 0.10),
        SlipPatch("loose_soil", 0.15, 0.15, 0.02, 0.10, 0.20),
        SlipPatch("mud", 0.30, 0.30, 0.05, 0.20, 0.30),
        SlipPatch("slippery_uneven", 0.20, 0.25, 0.03, 0.10, 0.40),
    )
}


def preset(name: str) -> SlipPatch:
    """Return the terrain preset ``name``; raises with the list of presets if unknown."""
    if name not in PRESETS:
        raise ValueError(f"unknown terrain preset {name!r}; presets: {', '.join(PRESETS)}")
    return PRESETS[name]


@dataclass(frozen=True)
class Region:
    """An axis-aligned rectangle of ground [x_min, x_max] x [y_min, y_max] (m) with a patch."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    patch: SlipPatch

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max"):
            require_real(f"region {name}", getattr(self, name))
        if not isinstance(self.patch, SlipPatch):
            raise ValueError(f"region patch must be a SlipPatch, got {self.patch!r}")
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(f"region needs x_min < x_max and y_min < y_max, got {self}")

    def contains(self, x: float, y: float) -> bool:
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max


@dataclass(frozen=True)
class Terrain:
    """Ground model: a base patch, a time schedule ((t_start, patch), ...) and regions."""

    base: SlipPatch = field(default_factory=SlipPatch)
    schedule: tuple[tuple[float, SlipPatch], ...] = ()
    regions: tuple[Region, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.base, SlipPatch):
            raise ValueError(f"terrain base must be a SlipPatch, got {self.base!r}")
        for entry in self.schedule:
            if len(entry) != 2 or not isinstance(entry[1], SlipPatch):
                raise ValueError(f"schedule entries must be (t_start, SlipPatch), got {entry!r}")
            require_real("schedule start time", entry[0])
        if not all(isinstance(r, Region) for r in self.regions):
            raise ValueError(f"regions must be Region objects, got {self.regions!r}")
        starts = [t for t, _ in self.schedule]
        if any(not math.isfinite(t) or t < 0 for t in starts) or starts != sorted(starts):
            raise ValueError(f"schedule start times must be >= 0 and increasing, got {starts}")

    @classmethod
    def from_preset(cls, name: str) -> Terrain:
        """Uniform ground of one preset."""
        return cls(base=preset(name))

    @classmethod
    def transitions(cls, times, names, base: str = "flat") -> Terrain:
        """Ground that changes at the given times (s) to the given presets
        (Alcayaga et al. 2025, Sec. 7.7)."""
        times, names = list(times), list(names)
        if len(times) != len(names):
            raise ValueError(f"{len(times)} transition times but {len(names)} presets")
        return cls(base=preset(base), schedule=tuple(zip(times, map(preset, names), strict=True)))

    def patch_at(self, t: float, x: float, y: float) -> SlipPatch:
        """The patch in force at time t (s) and position (x, y) (m)."""
        for region in reversed(self.regions):
            if region.contains(x, y):
                return region.patch
        for start, patch in reversed(self.schedule):
            if t >= start:
                return patch
        return self.base

    @property
    def name(self) -> str:
        if not self.schedule and not self.regions:
            return self.base.name
        parts = [self.base.name] + [f"{p.name}@{t:g}s" for t, p in self.schedule]
        return "->".join(parts) + (f"+{len(self.regions)}regions" if self.regions else "")


class Unevenness:
    """Two unit-variance Gauss-Markov processes, sampled exactly at the control period.

    n[k+1] = a n[k] + sqrt(1 - a^2) w[k], a = exp(-2 pi B dt), w ~ N(0, 1) (seeded).
    One draw per channel per step whatever the ground, so random streams stay aligned
    across controllers.
    """

    def __init__(self, rng: np.random.Generator):
        self._draws = DrawAhead(rng, 2)
        self.state = tuple(self._draws.next())

    @staticmethod
    def coefficients(bandwidth_hz: float, dt: float) -> tuple[float, float]:
        """(a, sqrt(1 - a^2)) with a = exp(-2 pi B dt) for bandwidth B (Hz) and period dt (s)."""
        a = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
        return a, math.sqrt(1.0 - a * a)

    def step(self, bandwidth_hz: float, dt: float) -> tuple[float, float]:
        """Advance one period; returns the two channels (n_v, n_omega)."""
        a, b = self.coefficients(bandwidth_hz, dt)
        w = self._draws.next()
        self.state = (a * self.state[0] + b * w[0], a * self.state[1] + b * w[1])
        return self.state


class WheelSlip(NamedTuple):
    """Per-wheel quantities, each an array (4,) ordered front-left, front-right, rear-left,
    rear-right.

    Attributes
    ----------
    wheel_speed : surface speed of the wheel, omega_wheel * r (m/s), what the encoders see.
    contact_vx, contact_vy : chassis velocity at the wheel's contact point, body frame (m/s).
    slip_ratio : (wheel_speed - contact_vx) / max(|wheel_speed|, |contact_vx|, eps).
    lateral_slip : contact_vy (m/s), the wheel's sideways skid.
    """

    wheel_speed: np.ndarray
    contact_vx: np.ndarray
    contact_vy: np.ndarray
    slip_ratio: np.ndarray
    lateral_slip: np.ndarray


#: Wheel contact positions relative to the reference point, in units of (axle_offset,
#: half_track): FL, FR, RL, RR.
_WHEEL_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
SLIP_EPS = 1e-3


def wheel_slip(v: float, omega: float, patch: SlipPatch, geometry: Geometry, x_c: float):
    """Per-wheel slip for traction speeds (v, omega) on ground ``patch``.

    Wheel surface speed: v -+ c omega (left/right, c = half track). Chassis ground velocity
    at the reference point: u_g = (1 - i) v, r_g = (1 - i_yaw) omega, w_g = x_c r_g + drift;
    at a contact point (p_x, p_y): (u_g - r_g p_y, w_g + r_g p_x). The reference point is
    taken at the centre of mass. Without slip the longitudinal slip ratio is 0 and only the
    skid-steer's inherent sideways skid remains.
    """
    pos = _WHEEL_SIGNS * np.array([geometry.axle_offset, geometry.half_track])
    ground = (patch.slip_ratio, patch.yaw_slip, patch.lateral_drift)
    return wheel_slip_arrays(v, omega, ground, pos[:, 0], pos[:, 1], x_c)


def wheel_slip_arrays(v, omega, ground, pos_x, pos_y, x_c) -> WheelSlip:
    """:func:`wheel_slip` on arrays: one robot (floats, positions (4,)) or B robots (v, omega,
    the ground's (slip_ratio, yaw_slip, lateral_drift) and x_c as (B, 1), positions (B, 4)).

    ``pos_x``, ``pos_y``: contact points relative to the reference point (m), ordered FL,
    FR, RL, RR.
    """
    slip_ratio, yaw_slip, drift = ground
    wheel = v - omega * pos_y
    u_g = (1.0 - slip_ratio) * v
    r_g = (1.0 - yaw_slip) * omega
    w_g = x_c * r_g + drift
    vx = u_g - r_g * pos_y
    vy = w_g + r_g * pos_x
    denom = np.maximum(np.maximum(np.abs(wheel), np.abs(vx)), SLIP_EPS)
    return WheelSlip(wheel, vx, vy, (wheel - vx) / denom, vy)


def wheel_positions(axle_offset, half_track) -> tuple[np.ndarray, np.ndarray]:
    """Contact points (pos_x, pos_y), m, of robots with these geometries: arrays (B, 4)."""
    pos_x = np.multiply.outer(np.asarray(axle_offset, float), _WHEEL_SIGNS[:, 0])
    pos_y = np.multiply.outer(np.asarray(half_track, float), _WHEEL_SIGNS[:, 1])
    return pos_x, pos_y
