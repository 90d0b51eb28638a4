"""The one plant interface that the scenario runner and the Gymnasium environment both drive.

Usage::

    from plant.interface import Plant, PlantConfig
    from plant.terrain import Terrain

    plant = Plant(PlantConfig(terrain=Terrain.from_preset("mud")))
    out = plant.reset(seed=0, initial_state=[0, 0, 0, 0, 0])
    while out.t < 10.0:
        out = plant.step(controller_output)   # u = [u_v, u_omega]
        out.state, out.estimate, out.covariance, out.measurements, out.wheels

One :class:`numpy.random.SeedSequence` per reset feeds independent streams for the terrain,
each sensor and the estimator's initial draw, so the same seed gives every controller the
same noise, outliers, dropouts and terrain realisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from plant import kernels
from plant.disturbances import Actuator, Disturbances, latency_substeps
from plant.dynamics import scalar_stepper
from plant.ekf import SSMREKF, EKFConfig
from plant.params import ModelParams, require_real
from plant.sensors import Measurement, SensorConfig, SensorSuite
from plant.terrain import (
    SlipPatch,
    Terrain,
    Unevenness,
    WheelSlip,
    wheel_positions,
    wheel_slip_arrays,
)

ESTIMATORS = ("ekf", "oracle")


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines a simulated robot.

    Attributes
    ----------
    params : ModelParams
        The TRUE model parameters: the simulated robot moves by these.
    estimator_params : ModelParams
        The model the EKF predicts with: nominal by default, since a robot does not know
        its true parameters (a controller is built on nominal ones too). Set it to
        ``params`` only for an ablation in which the estimator is told the truth.
    terrain : Terrain
    sensors : SensorConfig
    estimator : {"ekf", "oracle"}
        "oracle" passes the true state (zero covariance): an ablation only.
    ekf : EKFConfig
    dt : float
        Control period, s (paper: 0.1 s).
    substeps : int
        RK4 sub-steps per control period.
    disturbances : Disturbances
        Actuation latency, bias, noise and track fault, sensor outage, drift and noise
        scale (:mod:`plant.disturbances`); the default is none of them.
    """

    params: ModelParams = field(default_factory=ModelParams)
    estimator_params: ModelParams = field(default_factory=ModelParams)
    terrain: Terrain = field(default_factory=Terrain)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    estimator: str = "ekf"
    ekf: EKFConfig = field(default_factory=EKFConfig)
    dt: float = 0.1
    substeps: int = 4
    disturbances: Disturbances = field(default_factory=Disturbances)

    def __post_init__(self) -> None:
        for name, kind in (
            ("params", ModelParams),
            ("estimator_params", ModelParams),
            ("terrain", Terrain),
            ("sensors", SensorConfig),
            ("ekf", EKFConfig),
            ("disturbances", Disturbances),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.estimator!r}; choose one of {ESTIMATORS}")
        require_real("control period dt", self.dt)
        if not 0 < self.dt <= 1.0:
            raise ValueError(f"control period dt must be in (0, 1] s, got {self.dt}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer)):
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps}")
        latency_substeps(self.disturbances.latency, self.dt, self.substeps)


class PlantStep(NamedTuple):
    """All that a trace needs after a reset or a step.

    t : float, s. state : true [x, y, psi, v, omega]. estimate : the estimator's state.
    covariance : (5, 5). measurements : list of Measurement delivered this period.
    wheels : per-wheel slip (WheelSlip). patch : the ground under the robot (SlipPatch).
    u : the input applied over the period that ended (zeros after reset); under an
    actuation latency that switches within the period, the one in force at its end.
    command : the controller's command of that period, saturated: what the estimator
    predicts with (equal to ``u`` without actuation disturbances).
    """

    t: float
    state: np.ndarray
    estimate: np.ndarray
    covariance: np.ndarray
    measurements: list[Measurement]
    wheels: WheelSlip
    patch: SlipPatch
    u: np.ndarray
    command: np.ndarray


class Plant:
    """Simulated SSMR with terrain, sensors and estimator.

    ``kernel`` picks the RK4 of the plant and of the EKF's prediction: "numpy" (plain
    Python floats) or "numba" (:func:`plant.kernels.rk4_scalar`, the optional ``fast``
    extra); both give the same numbers bit for bit, "auto" takes numba when installed.
    """

    def __init__(self, config: PlantConfig | None = None, kernel: str = "auto"):
        if config is not None and not isinstance(config, PlantConfig):
            raise TypeError(
                f"Plant takes a PlantConfig (e.g. PlantConfig(estimator='ekf')), got {config!r}"
            )
        self.config = config or PlantConfig()
        p = self.config
        self.kernel = kernels.resolve(kernel)
        self._ekf = (
            SSMREKF(p.estimator_params, p.sensors, p.ekf, p.dt, self.kernel)
            if p.estimator == "ekf"
            else None
        )
        self._rk4 = scalar_stepper(p.params, self.kernel)
        self._state: tuple | None = None
        self._step_index = 0
        self._actuator: Actuator | None = None
        self._wheel_pos = wheel_positions(
            p.params.geometry.axle_offset, p.params.geometry.half_track
        )

    @property
    def estimator(self) -> SSMREKF | None:
        """The EKF (None under the oracle estimator), for diagnostics such as NIS."""
        return self._ekf

    @property
    def t(self) -> float:
        return self._step_index * self.config.dt

    def reset(self, seed: int, initial_state) -> PlantStep:
        """Start at ``initial_state`` [x, y, psi, v, omega], random streams from ``seed``."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        state = _checked_vector(initial_state, 5, "initial_state")
        # a fourth child leaves the first three as they were without it
        terrain_rng, sensor_rng, ekf_rng, input_rng = np.random.default_rng(int(seed)).spawn(4)
        self._unevenness = Unevenness(terrain_rng)
        disturbances = self.config.disturbances
        self._sensors = SensorSuite(
            disturbances.sensor_config(self.config.sensors),
            self.config.params.geometry.half_track,
            sensor_rng,
        )
        self._actuator = self._make_actuator(input_rng)
        self._state = tuple(float(s) for s in state)
        self._step_index = 0
        if self._ekf is not None:
            self._ekf.reset(state, ekf_rng)
        patch = self._patch()
        measurements = self._measure(0.0, 0.0, patch)
        if self._ekf is not None:
            self._ekf.update(measurements)
        return self._output(measurements, patch, np.zeros(2), np.zeros(2))

    def step(self, u) -> PlantStep:
        """Apply u = [u_v, u_omega] (saturated at the input limits) for one control period."""
        if self._state is None:
            raise RuntimeError("call reset(seed, initial_state) before step()")
        command = self._saturate(u)
        p = self.config
        patch = self._patch()
        noise = self._unevenness.step(patch.unevenness_bandwidth, p.dt)
        slip = patch.slip_vector(noise[0], noise[1])
        t0 = self.t
        if self._actuator is None:
            applied = command
            self._state = self._rk4(self._state, command, slip, p.dt, p.substeps)
        else:
            applied = self._actuate(command, slip)
        self._step_index += 1
        if not all(math.isfinite(s) for s in self._state):
            raise FloatingPointError(f"plant state diverged at t={self.t:.1f} s: {self._state}")
        patch = self._patch()
        measurements = self._measure(t0, self.t, patch)
        if self._ekf is not None:
            self._ekf.predict(command)
            self._ekf.update(measurements)
        return self._output(measurements, patch, np.array(applied), np.array(command))

    def _make_actuator(self, rng: np.random.Generator) -> Actuator | None:
        """The disturbed actuation, or None when the command is applied as it is."""
        p = self.config
        if not p.disturbances.acts_on_input:
            return None
        limits = (p.params.limits.v_max, p.params.limits.omega_max)
        half_track = p.params.geometry.half_track
        return Actuator(p.disturbances, p.dt, p.substeps, half_track, limits, rng)

    def _actuate(self, command, slip) -> tuple[float, float]:
        """Integrate one period under the actuator's segments; the last segment's input."""
        h = self.config.dt / self.config.substeps
        for applied, n in self._actuator.step(command):
            self._state = self._rk4(self._state, applied, slip, n * h, n)
        return applied

    def _measure(self, t0: float, t1: float, patch: SlipPatch) -> list[Measurement]:
        """The sensors' samples in (t0, t1], heading drift added."""
        samples = self._sensors.sample(t0, t1, self._state, self._ground_yaw(patch))
        return self.config.disturbances.drift_headings(samples)

    def _patch(self) -> SlipPatch:
        x, y = self._state[0], self._state[1]
        return self.config.terrain.patch_at(self.t, x, y)

    def _ground_yaw(self, patch: SlipPatch) -> float:
        """The chassis' yaw rate over the ground, (1 - i_yaw) omega, what a gyro measures."""
        return (1.0 - patch.yaw_slip) * self._state[4]

    def _saturate(self, u) -> tuple[float, float]:
        """The checked input clipped to +-v_max, +-omega_max (floats)."""
        if isinstance(u, (tuple, list)) and len(u) == 2:  # the common case, checked cheaply
            try:
                u_v, u_omega = float(u[0]), float(u[1])
            except (TypeError, ValueError):
                u_v = u_omega = math.nan  # _checked_vector names the problem
            if not (math.isfinite(u_v) and math.isfinite(u_omega)):
                _checked_vector(u, 2, "control input u")
        else:
            u_v, u_omega = _checked_vector(u, 2, "control input u").tolist()
        lim = self.config.params.limits
        return (
            min(max(u_v, -lim.v_max), lim.v_max),
            min(max(u_omega, -lim.omega_max), lim.omega_max),
        )

    def _output(self, measurements, patch: SlipPatch, u, command) -> PlantStep:
        state = np.array(self._state)
        if self._ekf is None:
            estimate, cov = state.copy(), np.zeros((5, 5))
        else:
            estimate, cov = self._ekf.estimate, self._ekf.covariance
        ground = (patch.slip_ratio, patch.yaw_slip, patch.lateral_drift)
        wheels = wheel_slip_arrays(
            self._state[3], self._state[4], ground, *self._wheel_pos, self.config.params.x_c
        )
        return PlantStep(self.t, state, estimate, cov, measurements, wheels, patch, u, command)


def _checked_vector(value, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {n} real numbers, got {value!r:.80}") from None
    if arr.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr
