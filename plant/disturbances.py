"""Disturbances that real robots meet: late, biased, noisy or weak actuation, sensor
outages and drift, and sudden slip.

A :class:`Disturbances` is one field of :class:`plant.interface.PlantConfig`; its default
(``Disturbances()``, every level zero) leaves the plant exactly as it is, bit for bit. The
scenario plant :class:`plant.interface.Plant` applies it; the batched training plant
refuses it. What the plant does each control period with the controller's command u_cmd
(saturated at the input limits, m/s and rad/s):

1. latency L (s): the command in force at time t is the one issued at t - L (zero before
   the first one). L is a multiple of the RK4 sub-step dt / substeps (0.025 s by default):
   with L = n dt + r, 0 <= r < dt, the first r of each period runs command u[k-n-1] and the
   rest u[k-n] (the switch falls on a sub-step).
2. input bias b and input noise s (v m/s, omega rad/s): u = u_delayed + b + s * w,
   w ~ N(0, I) drawn once per period from the plant's own seeded stream; then saturated
   again at the input limits (the motor driver's).
3. track fault g on one track: the skid-steer's track speeds are v_l = v - c omega and
   v_r = v + c omega (c the half track, m, of the true model's geometry, 0.2 m by
   default); the faulty one is multiplied by g and (v, omega) = ((v_l + v_r) / 2,
   (v_r - v_l) / (2 c)).

The estimator predicts with u_cmd, the command the robot's software knows; the robot moves
by the applied input. On the sensors:

- fix outage (start s, length s): the position fix delivers nothing over
  [start, start + length) (the EKF predicts through it on the other sensors);
- heading drift d (rad/s): the heading sensor reads psi + d t at time t (s);
- sensor scale f: every sensor's noise standard deviation times f (the EKF keeps its
  nominal noise model, as a filter tuned for better sensors would).

A slip step (a sudden switch of the ground to a slip level at a given time) is a terrain,
not a field here: :func:`slip_step_terrain` adds it to a terrain's schedule.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from plant.params import require_real
from plant.sensors import Measurement, SensorConfig
from plant.terrain import PRESETS, SlipPatch, Terrain

#: Allowed ranges: latency (s), track gain, fix outage length (s; 0 is none), sensor scale.
LATENCY_RANGE = (0.0, 0.5)
TRACK_GAIN_RANGE = (0.5, 1.0)
OUTAGE_LENGTH_RANGE = (5.0, 30.0)
SENSOR_SCALE_RANGE = (0.1, 10.0)
#: Bounds on |bias| and on the noise std, per axis (v m/s, omega rad/s): the input limits.
INPUT_BOUND = (1.0, 2.0)
#: Bound on |heading drift|, rad/s: 0.1 rad/s is 5.7 degrees a second, far past any compass.
HEADING_DRIFT_MAX = 0.1
TRACKS = ("left", "right")
#: Slip level bounds: a slip ratio below 1 (the chassis still moves).
SLIP_LEVEL_RANGE = (0.0, 0.95)
#: Tolerance of "a multiple of the sub-step" on latency / sub-step, a count.
_MULTIPLE_TOL = 1e-6


@dataclass(frozen=True)
class Disturbances:
    """The levels of every disturbance; the defaults are the nominal plant.

    Attributes
    ----------
    latency : float
        Actuation latency, s, in [0, 0.5].
    track_gain : float
        Speed factor of the faulty track, in [0.5, 1] (1: no fault).
    fault_track : {"left", "right"}
    input_bias : (float, float)
        Added to the applied (v m/s, omega rad/s).
    input_noise : (float, float)
        Standard deviation of white noise on the applied (v m/s, omega rad/s), per period.
    fix_outage : (float, float)
        (start s, length s) of the position-fix outage; length 0 is none, else 5 to 30 s.
    heading_drift : float
        Heading sensor drift, rad/s.
    sensor_scale : float
        Factor on every sensor's noise standard deviation, in [0.1, 10].
    """

    latency: float = 0.0
    track_gain: float = 1.0
    fault_track: str = "left"
    input_bias: tuple[float, float] = (0.0, 0.0)
    input_noise: tuple[float, float] = (0.0, 0.0)
    fix_outage: tuple[float, float] = (0.0, 0.0)
    heading_drift: float = 0.0
    sensor_scale: float = 1.0

    def __post_init__(self) -> None:
        _check_range("latency", self.latency, LATENCY_RANGE, " s")
        _check_range("track_gain", self.track_gain, TRACK_GAIN_RANGE, "")
        if self.fault_track not in TRACKS:
            raise ValueError(f"fault_track must be left or right, got {self.fault_track!r}")
        for name in ("input_bias", "input_noise"):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        for axis, (bias, std, bound) in enumerate(
            zip(self.input_bias, self.input_noise, INPUT_BOUND, strict=True)
        ):
            unit = ("m/s", "rad/s")[axis]
            if abs(bias) > bound:
                raise ValueError(f"input_bias must be within +-{bound:g} {unit}, got {bias}")
            if not 0 <= std <= bound:
                raise ValueError(f"input_noise std must be in [0, {bound:g}] {unit}, got {std}")
        object.__setattr__(self, "fix_outage", _pair("fix_outage", self.fix_outage))
        start, length = self.fix_outage
        if start < 0:
            raise ValueError(f"fix_outage start must be >= 0 s, got {start}")
        low, high = OUTAGE_LENGTH_RANGE
        if length != 0 and not low <= length <= high:
            raise ValueError(
                f"fix_outage length must be 0 (none) or in [{low:g}, {high:g}] s, got {length}"
            )
        require_real("heading_drift", self.heading_drift)
        if abs(self.heading_drift) > HEADING_DRIFT_MAX:
            raise ValueError(
                f"heading_drift must be within +-{HEADING_DRIFT_MAX:g} rad/s, "
                f"got {self.heading_drift}"
            )
        _check_range("sensor_scale", self.sensor_scale, SENSOR_SCALE_RANGE, "")

    @property
    def acts_on_input(self) -> bool:
        """Whether the applied input differs from the command."""
        return (
            self.latency > 0
            or self.track_gain != 1.0
            or any(self.input_bias)
            or any(self.input_noise)
        )

    @property
    def active(self) -> bool:
        """Whether any disturbance acts (False: the nominal plant, whatever the fault track
        or the start of an outage of length 0)."""
        return (
            self.acts_on_input
            or self.fix_outage[1] > 0
            or self.heading_drift != 0.0
            or self.sensor_scale != 1.0
        )

    def as_dict(self) -> dict:
        """The levels as plain JSON values."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def describe(self) -> str:
        """The non-nominal levels, e.g. ``latency=0.2,track_gain=0.7@left``, or ``none``."""
        parts = []
        nominal = Disturbances().as_dict()
        for name, value in self.as_dict().items():
            if name == "fault_track" or value == nominal[name]:
                continue
            if name == "fix_outage" and value[1] == 0:
                continue
            text = ",".join(f"{x:g}" for x in value) if isinstance(value, list) else f"{value:g}"
            if name == "track_gain":
                text += f"@{self.fault_track}"
            parts.append(f"{name}={text}")
        return ";".join(parts) or "none"

    def sensor_config(self, sensors: SensorConfig) -> SensorConfig:
        """``sensors`` as they measure under these disturbances: noise std times
        ``sensor_scale``, the fix's outage added to its dropout windows."""
        specs = sensors.specs()
        if self.sensor_scale != 1.0:
            specs = {
                name: replace(spec, noise_std=spec.noise_std * self.sensor_scale)
                for name, spec in specs.items()
            }
        start, length = self.fix_outage
        if length > 0:
            fix = specs["position"]
            window = (start, start + length)
            specs["position"] = replace(fix, dropout_windows=(*fix.dropout_windows, window))
        return SensorConfig(**specs)

    def drift_headings(self, measurements: list[Measurement]) -> list[Measurement]:
        """The measurements with heading samples read as psi + heading_drift * t."""
        if self.heading_drift == 0.0:
            return measurements
        return [
            Measurement(m.sensor, m.t, m.z + self.heading_drift * m.t)
            if m.sensor == "heading"
            else m
            for m in measurements
        ]


class Actuator:
    """The path from the controller's command to the input the robot moves by
    (latency, bias, noise, saturation, track fault; see the module docstring).

    ``step(u_cmd)`` returns the segments of one control period: ``[(u, n_substeps), ...]``,
    the input in force over each run of RK4 sub-steps, in order.
    """

    def __init__(
        self,
        disturbances: Disturbances,
        dt: float,
        substeps: int,
        half_track: float,
        limits: tuple[float, float],
        rng: np.random.Generator,
    ):
        self.d = disturbances
        self.substeps = substeps
        self.half_track = half_track
        self.limits = limits
        self._rng = rng
        delay = latency_substeps(disturbances.latency, dt, substeps)
        self._periods, self._first = divmod(delay, substeps)
        # commands issued, oldest first: u[k-n-1], ..., u[k] (zeros before the first one)
        self._queue = [(0.0, 0.0)] * (self._periods + 2)

    def step(self, command: tuple[float, float]) -> list[tuple[tuple[float, float], int]]:
        """The applied input's segments over the period that starts with ``command`` issued."""
        self._queue = [*self._queue[1:], command]
        late, current = self._queue[0], self._queue[1]
        noise = self._noise()
        segments = [(late, self._first), (current, self.substeps - self._first)]
        return [(self._apply(u, noise), n) for u, n in segments if n > 0]

    def _noise(self) -> tuple[float, float]:
        if not any(self.d.input_noise):
            return (0.0, 0.0)
        w = self._rng.standard_normal(2)
        return (self.d.input_noise[0] * w[0], self.d.input_noise[1] * w[1])

    def _apply(self, u, noise) -> tuple[float, float]:
        """Bias and noise, saturation, then the track fault."""
        v_max, omega_max = self.limits
        v = min(max(u[0] + self.d.input_bias[0] + noise[0], -v_max), v_max)
        omega = min(max(u[1] + self.d.input_bias[1] + noise[1], -omega_max), omega_max)
        return faulty_track(v, omega, self.d.track_gain, self.d.fault_track, self.half_track)


def faulty_track(v: float, omega: float, gain: float, track: str, half_track: float):
    """(v, omega) of a skid-steer whose ``track`` runs at ``gain`` of its commanded speed.

    v_l = v - c omega, v_r = v + c omega (c = ``half_track``, m); the faulty one times
    ``gain``; back: v = (v_l + v_r) / 2 (m/s), omega = (v_r - v_l) / (2 c) (rad/s).
    """
    if gain == 1.0:
        return (v, omega)
    left, right = v - half_track * omega, v + half_track * omega
    if track == "left":
        left *= gain
    else:
        right *= gain
    return ((left + right) / 2.0, (right - left) / (2.0 * half_track))


def latency_substeps(latency: float, dt: float, substeps: int) -> int:
    """The latency as a whole number of RK4 sub-steps of ``dt / substeps`` s; ValueError
    naming the sub-step if it is not a multiple of it."""
    h = dt / substeps
    count = latency / h
    if abs(count - round(count)) > _MULTIPLE_TOL:
        raise ValueError(
            f"latency {latency:g} s must be a multiple of the plant's sub-step "
            f"{h:g} s (control period {dt:g} s / {substeps} sub-steps)"
        )
    return int(round(count))


def slip_patch(level_or_preset: str | float) -> SlipPatch:
    """The ground of a slip step: a terrain preset by name, or a slip level s in
    [0, 0.95] (longitudinal and yaw slip ratio s, no drift, resistance or unevenness)."""
    if isinstance(level_or_preset, str) and level_or_preset in PRESETS:
        return PRESETS[level_or_preset]
    try:
        level = float(level_or_preset)
    except ValueError:
        raise ValueError(
            f"slip step needs a slip level in [{SLIP_LEVEL_RANGE[0]:g}, "
            f"{SLIP_LEVEL_RANGE[1]:g}] or a terrain preset ({', '.join(PRESETS)}), "
            f"got {level_or_preset!r}"
        ) from None
    _check_range("slip step level", level, SLIP_LEVEL_RANGE, "")
    return SlipPatch(f"slip{level:g}", slip_ratio=level, yaw_slip=level)


def slip_step_terrain(terrain: Terrain, time: float, level_or_preset: str | float) -> Terrain:
    """``terrain`` with the ground switching at ``time`` (s, >= 0) to
    :func:`slip_patch` ``(level_or_preset)``, in order among its own schedule's entries."""
    require_real("slip step time", time)
    if time < 0:
        raise ValueError(f"slip step time must be >= 0 s, got {time}")
    entry = (float(time), slip_patch(level_or_preset))
    schedule = sorted((*terrain.schedule, entry), key=lambda e: e[0])
    return replace(terrain, schedule=tuple(schedule))


def _check_range(name: str, value, bounds: tuple[float, float], unit: str) -> None:
    require_real(name, value)
    low, high = bounds
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low:g}, {high:g}]{unit}, got {value}")


def _pair(name: str, value) -> tuple[float, float]:
    """``value`` as two finite floats, or ValueError naming ``name``."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} needs two numbers, got {value!r}")
    for x in value:
        require_real(name, x)
    return (float(value[0]), float(value[1]))
