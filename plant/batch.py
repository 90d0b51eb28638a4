"""Many robots at once: B plants, each with its own parameters, terrain, sensors and EKF.

Usage::

    import numpy as np

    from plant.batch import BatchPlant
    from plant.interface import PlantConfig
    from plant.terrain import Terrain

    plants = BatchPlant([PlantConfig(terrain=Terrain.from_preset("mud"))] * 256)
    out = plants.reset(seeds=0, initial_states=np.zeros(5))    # robot k: seed 0 + k
    while out.t[0] < 10.0:
        out = plants.step(np.tile([0.3, 0.1], (256, 1)))        # u: (256, 2), m/s and rad/s
        out.state, out.estimate, out.covariance, out.wheels, out.innovation

Robot k behaves exactly as ``Plant(configs[k])`` reset with ``seeds[k]``: the same random
streams (terrain, each sensor, the estimator's initial draw), sample clocks, dropouts,
outliers, gating and re-anchoring; the dynamics come from the one model of
:mod:`plant.dynamics` and the filters are :class:`plant.batch_ekf.BatchEKF`. The numbers
agree to rounding (NumPy's vectorised cos and sin are not libm's), tested to 1e-9 over a
full 333-s square run.

Resetting a subset (``mask``), with new seeds and new configurations, and stepping a subset
(``active``) are what a vector environment's autoreset needs. All robots share the control
period ``dt``, the RK4 sub-steps and the EKF's prediction sub-steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from plant import kernels
from plant.batch_ekf import BatchEKF
from plant.batch_sensors import SENSORS, BatchSensors, SampleSlot
from plant.dynamics import model_coefficients, rk4_step_rows
from plant.interface import PlantConfig
from plant.sensors import SENSOR_DIMS
from plant.streams import NormalStreams
from plant.terrain import (
    SlipPatch,
    Terrain,
    Unevenness,
    WheelSlip,
    wheel_positions,
    wheel_slip_arrays,
)

#: Columns of :attr:`BatchStep.innovation` and :attr:`BatchStep.z`: the measurement axes.
MEASUREMENT_AXES = tuple(
    f"{name}[{axis}]" if dim > 1 else name
    for name, dim in SENSOR_DIMS.items()
    for axis in range(dim)
)


def _axis_slices() -> dict[str, slice]:
    """Each sensor's columns among :data:`MEASUREMENT_AXES`."""
    out, start = {}, 0
    for name, dim in SENSOR_DIMS.items():
        out[name] = slice(start, start + dim)
        start += dim
    return out


_AXIS_SLICES = _axis_slices()


class BatchStep(NamedTuple):
    """All robots after a reset or a step; arrays with the robots along the first axis.

    t : (B,) s. state : (B, 5) true [x, y, psi, v, omega]. estimate : (B, 5).
    covariance : (B, 5, 5). u : (B, 2) the inputs applied over the period that ended (zeros
    after a reset). wheels : WheelSlip with fields (B, 4). patch : (B,) index into
    :attr:`BatchPlant.patches`, the ground under each robot. delivered, accepted : (B, 4)
    samples of each sensor (order of ``plant.batch_sensors.SENSORS``) delivered and fused in
    this call. z, innovation : (B, 6) the last delivered sample of each measurement axis
    (:data:`MEASUREMENT_AXES`) and its prior residual z - h(x) (heading wrapped), NaN where
    none. nis : (B,) NIS of the update (NaN where nothing was fused), nis_dof : (B,) its
    degrees of freedom. rejected : (B,) samples gated out since the reset. Robots under the
    oracle estimator have no filter: nothing accepted, no innovation, NIS or rejection.

    Robots that a call neither resets nor steps report their current state, estimate and
    covariance, with nothing delivered.
    """

    t: np.ndarray
    state: np.ndarray
    estimate: np.ndarray
    covariance: np.ndarray
    u: np.ndarray
    wheels: WheelSlip
    patch: np.ndarray
    delivered: np.ndarray
    accepted: np.ndarray
    z: np.ndarray
    innovation: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    rejected: np.ndarray


class BatchPlant:
    """B simulated SSMRs with terrain, sensors and estimators, stepped by one call.

    Parameters
    ----------
    configs : PlantConfig or sequence of PlantConfig
        One configuration per robot, or one for all (then give ``n_robots``).
    n_robots : int, optional
    kernel : {"auto", "numpy", "numba"}
        RK4 implementation (:func:`plant.dynamics.rk4_step_rows`); "auto" takes numba when
        it is installed.
    """

    def __init__(
        self,
        configs: PlantConfig | Sequence[PlantConfig] | None = None,
        n_robots: int | None = None,
        kernel: str = "auto",
    ):
        configs = _config_list(configs, n_robots)
        self.n_robots = len(configs)
        self.kernel = kernels.resolve(kernel)
        first = configs[0]
        self.dt, self.substeps = first.dt, first.substeps
        self._predict_substeps = first.ekf.predict_substeps
        n = self.n_robots
        self._ekf = BatchEKF(n, self.dt, self._predict_substeps, self.kernel)
        self._sensors = BatchSensors(n)
        self._unevenness_draws = NormalStreams(n, 2)
        self._rows = np.zeros((5, n))
        self._unevenness = np.zeros((2, n))
        self._step_index = np.zeros(n, dtype=np.int64)
        self._started = np.zeros(n, dtype=bool)
        self._configs: list[PlantConfig] = []
        self._configure(configs)

    @property
    def configs(self) -> tuple[PlantConfig, ...]:
        """The configuration of each robot."""
        return tuple(self._configs)

    @property
    def patches(self) -> tuple[SlipPatch, ...]:
        """The kinds of ground in the robots' terrains; ``BatchStep.patch`` indexes them."""
        return self._terrain.patches

    @property
    def t(self) -> np.ndarray:
        """Each robot's time since its reset, s (B,)."""
        return self._step_index * self.dt

    def reset(self, seeds, initial_states, mask=None, configs=None) -> BatchStep:
        """Restart the robots in ``mask`` (default all).

        Parameters
        ----------
        seeds : int or array (B,) of int
            An int s gives robot k the seed s + k; robot k then reproduces
            ``Plant(configs[k]).reset(seed_k, initial_states[k])``.
        initial_states : array (5,) or (B, 5)
            [x, y, psi, v, omega] (m, m, rad, m/s, rad/s).
        mask : array (B,) of bool, optional
        configs : PlantConfig or sequence of B (PlantConfig or None), optional
            New configurations of the reset robots (None keeps a robot's).
        """
        mask = self._mask(mask, "mask")
        seeds = _seed_array(seeds, self.n_robots)
        states = _state_array(initial_states, self.n_robots)
        if configs is not None:
            self._replace_configs(configs, mask)
        rows = states.T.copy()
        ekf_draws = np.zeros((5, self.n_robots))
        for k in np.flatnonzero(mask):
            terrain_rng, sensor_rng, ekf_rng = np.random.default_rng(int(seeds[k])).spawn(3)
            self._unevenness_draws.seed(k, terrain_rng)
            self._sensors.seed(k, sensor_rng)
            ekf_draws[:, k] = ekf_rng.standard_normal(5)
        self._unevenness = np.where(mask, self._unevenness_draws.take(mask), self._unevenness)
        self._rows = np.where(mask, rows, self._rows)
        self._step_index[mask] = 0
        self._started |= mask
        self._ekf.reset(mask, self._rows, ekf_draws)
        patch = self._terrain.lookup(self.t, self._rows[0], self._rows[1])
        t = self.t
        slots = self._sample(t, t, patch, mask)
        self._ekf.update(slots)
        return self._output(slots, patch, np.zeros((2, self.n_robots)))

    def step(self, u, active=None) -> BatchStep:
        """Apply u (B, 2) [u_v, u_omega] (saturated at each robot's limits) for one control
        period to the robots in ``active`` (default all); the others stand still."""
        active = self._mask(active, "active")
        if not self._started[active].all():
            raise RuntimeError("call reset(seeds, initial_states) before step() for every robot")
        u_rows = self._saturate(_input_array(u, self.n_robots))
        t0 = self.t
        patch = self._terrain.lookup(t0, self._rows[0], self._rows[1])
        a, b, slip_ratio, yaw_slip, drift, rolling, unevenness = self._terrain.columns(
            patch, ("a", "b", *TerrainTable.FIELDS)
        )
        w = self._unevenness_draws.take(active)
        noise = a * self._unevenness + b * w
        slip = np.stack(
            [
                slip_ratio,
                yaw_slip,
                drift,
                rolling,
                unevenness * noise[0],
                2.0 * unevenness * noise[1],
            ]
        )
        nxt = rk4_step_rows(
            self._rows,
            u_rows,
            self._coefficients,
            self._x_c,
            slip,
            self.dt,
            self.substeps,
            self.kernel,
        )
        if not np.isfinite(nxt[:, active]).all():
            bad = np.flatnonzero(~np.isfinite(nxt).all(axis=0) & active)
            raise FloatingPointError(f"plant state diverged for robots {bad.tolist()[:10]}")
        self._rows = np.where(active, nxt, self._rows)
        self._unevenness = np.where(active, noise, self._unevenness)
        self._step_index += active
        patch = self._terrain.lookup(self.t, self._rows[0], self._rows[1])
        slots = self._sample(t0, self.t, patch, active)
        self._ekf.predict(u_rows, None if active.all() else active)
        self._ekf.update(slots)
        return self._output(slots, patch, np.where(active, u_rows, 0.0))

    # --- configuration ---------------------------------------------------------------

    def _configure(self, configs: list[PlantConfig]) -> None:
        for c in configs:
            if c.disturbances.active:
                raise ValueError(
                    "the batched plant does not model disturbances (plant.disturbances); "
                    "run them on plant.interface.Plant"
                )
            if (c.dt, c.substeps, c.ekf.predict_substeps) != (
                self.dt,
                self.substeps,
                self._predict_substeps,
            ):
                raise ValueError(
                    "all robots of a batch need the same dt, substeps and ekf.predict_substeps"
                    f", got dt={c.dt}, substeps={c.substeps}, "
                    f"predict_substeps={c.ekf.predict_substeps}"
                )
        self._configs = list(configs)
        params = [c.params for c in configs]
        self._coefficients = np.array([model_coefficients(p.beta) for p in params]).T.copy()
        self._x_c = np.array([p.x_c for p in params])
        self._half_track = np.array([p.geometry.half_track for p in params])
        self._limits = np.array([[p.limits.v_max, p.limits.omega_max] for p in params]).T.copy()
        self._wheel_pos = wheel_positions(
            [p.geometry.axle_offset for p in params], self._half_track
        )
        self._oracle = np.array([c.estimator == "oracle" for c in configs])
        self._any_oracle = bool(self._oracle.any())
        self._terrain = TerrainTable([c.terrain for c in configs], self.dt)
        self._sensors.configure([c.sensors for c in configs])
        noise_var = {
            name: np.array([c.sensors.specs()[name].noise_std ** 2 for c in configs])
            for name in SENSORS
        }
        believed = [c.estimator_params for c in configs]
        self._ekf.configure(
            np.array([model_coefficients(p.beta) for p in believed]).T.copy(),
            np.array([p.x_c for p in believed]),
            np.array([p.geometry.half_track for p in believed]),
            [c.ekf for c in configs],
            noise_var,
        )

    def _replace_configs(self, configs, mask) -> None:
        if isinstance(configs, PlantConfig):
            configs = [configs] * self.n_robots
        configs = list(configs)
        if len(configs) != self.n_robots:
            raise ValueError(f"configs needs {self.n_robots} entries, got {len(configs)}")
        new = [
            c if (m and c is not None) else old
            for c, m, old in zip(configs, mask, self._configs, strict=True)
        ]
        for c in new:
            if not isinstance(c, PlantConfig):
                raise ValueError(f"configs must hold PlantConfig or None, got {type(c).__name__}")
        if new != self._configs:
            self._configure(new)

    # --- one period ------------------------------------------------------------------

    def _sample(self, t0, t1, patch, mask) -> list[SampleSlot]:
        (yaw_slip,) = self._terrain.columns(patch, ("yaw_slip",))
        ground_yaw = (1.0 - yaw_slip) * self._rows[4]
        return self._sensors.sample(t0, t1, self._rows, ground_yaw, self._half_track, mask)

    def _saturate(self, u: np.ndarray) -> np.ndarray:
        """Clip (2, B) inputs to +-v_max, +-omega_max of each robot."""
        return np.minimum(np.maximum(u.T, -self._limits), self._limits)

    def _output(self, slots, patch, u_rows) -> BatchStep:
        n = self.n_robots
        state = self._rows.T.copy()
        estimate = self._ekf.estimate
        covariance = self._ekf.covariance
        nis, nis_dof, rejected = self._ekf.nis, self._ekf.nis_dof, self._ekf.rejected
        filtered = ~self._oracle
        if self._any_oracle:
            estimate[self._oracle] = state[self._oracle]
            covariance[self._oracle] = 0.0
            nis, nis_dof = np.where(filtered, nis, np.nan), np.where(filtered, nis_dof, 0)
            rejected = np.where(filtered, rejected, 0)
        slip_ratio, yaw_slip, drift = self._terrain.columns(
            patch, ("slip_ratio", "yaw_slip", "lateral_drift")
        )
        wheels = wheel_slip_arrays(
            self._rows[3][:, None],
            self._rows[4][:, None],
            (slip_ratio[:, None], yaw_slip[:, None], drift[:, None]),
            *self._wheel_pos,
            self._x_c[:, None],
        )
        delivered = np.zeros((len(SENSORS), n), dtype=np.int64)
        accepted = np.zeros_like(delivered)
        z = np.full((len(MEASUREMENT_AXES), n), np.nan)
        innovation = np.full_like(z, np.nan)
        for slot, (resid, ok) in zip(slots, self._ekf.last_gating, strict=True):
            row = SENSORS.index(slot.sensor)
            delivered[row] += slot.delivered
            axes = _AXIS_SLICES[slot.sensor]
            z[axes] = np.where(slot.delivered, slot.z, z[axes])
            if self._any_oracle:
                ok = ok & filtered
                resid = np.where(filtered, resid, np.nan)
            accepted[row] += ok
            innovation[axes] = np.where(slot.delivered, resid, innovation[axes])
        return BatchStep(
            self.t,
            state,
            estimate,
            covariance,
            u_rows.T.copy(),
            wheels,
            patch,
            delivered.T,
            accepted.T,
            z.T,
            innovation.T,
            nis.copy(),
            nis_dof.copy(),
            rejected.copy(),
        )

    def _mask(self, mask, what: str) -> np.ndarray:
        if mask is None:
            return np.ones(self.n_robots, dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (self.n_robots,) or mask.dtype != bool:
            raise ValueError(f"{what} must be a bool array of shape ({self.n_robots},)")
        return mask


class TerrainTable:
    """The terrains of B robots as arrays: which patch is under each robot, and its slip.

    ``Terrain.patch_at``, vectorised: the last region that contains (x, y), else the last
    schedule entry whose start is <= t, else the base. Patches are numbered in
    :attr:`patches`; per patch it also holds the unevenness filter's a = exp(-2 pi B dt)
    and b = sqrt(1 - a^2) (:class:`plant.terrain.Unevenness`).
    """

    FIELDS = (
        "slip_ratio",
        "yaw_slip",
        "lateral_drift",
        "rolling_resistance",
        "unevenness",
    )

    def __init__(self, terrains: list[Terrain], dt: float):
        patches: dict[SlipPatch, int] = {}

        def number(patch: SlipPatch) -> int:
            return patches.setdefault(patch, len(patches))

        self.base = np.array([number(t.base) for t in terrains])
        n_sched = max(len(t.schedule) for t in terrains)
        n_regions = max(len(t.regions) for t in terrains)
        self.starts = np.full((len(terrains), n_sched), math.inf)
        self.scheduled = np.zeros((len(terrains), n_sched), dtype=np.int64)
        self.boxes = np.tile(
            [math.inf, -math.inf, math.inf, -math.inf], (len(terrains), n_regions, 1)
        )
        self.region_patch = np.zeros((len(terrains), n_regions), dtype=np.int64)
        for k, terrain in enumerate(terrains):
            for j, (start, patch) in enumerate(terrain.schedule):
                self.starts[k, j], self.scheduled[k, j] = start, number(patch)
            for j, region in enumerate(terrain.regions):
                self.boxes[k, j] = (region.x_min, region.x_max, region.y_min, region.y_max)
                self.region_patch[k, j] = number(region.patch)
        self.patches = tuple(patches)
        table = {f: np.array([getattr(p, f) for p in self.patches]) for f in self.FIELDS}
        a, b = zip(*(Unevenness.coefficients(p.unevenness_bandwidth, dt) for p in self.patches))
        table["a"], table["b"] = np.array(a), np.array(b)
        self._table = table

    def lookup(self, t, x, y) -> np.ndarray:
        """Patch index (B,) in force at times t and positions (x, y) (arrays (B,))."""
        patch = self.base
        if self.starts.shape[1]:
            started = (self.starts <= t[:, None]).sum(axis=1)
            last = self.scheduled[np.arange(len(t)), np.maximum(started - 1, 0)]
            patch = np.where(started > 0, last, patch)
        if self.boxes.shape[1]:
            b = self.boxes
            inside = (b[..., 0] <= x[:, None]) & (x[:, None] <= b[..., 1])
            inside &= (b[..., 2] <= y[:, None]) & (y[:, None] <= b[..., 3])
            last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
            region = self.region_patch[np.arange(len(t)), last]
            patch = np.where(inside.any(axis=1), region, patch)
        return patch

    def columns(self, patch: np.ndarray, names) -> list[np.ndarray]:
        """Per-robot values (B,) of the patches ``patch`` (B,) for the fields ``names``:
        SlipPatch fields, or "a" and "b" of the unevenness filter."""
        return [self._table[name][patch] for name in names]


def _config_list(configs, n_robots) -> list[PlantConfig]:
    if configs is None or isinstance(configs, PlantConfig):
        if n_robots is None or int(n_robots) != n_robots or n_robots < 1:
            raise ValueError(f"n_robots must be a positive integer, got {n_robots!r}")
        return [configs or PlantConfig()] * int(n_robots)
    configs = list(configs)
    if not configs or not all(isinstance(c, PlantConfig) for c in configs):
        raise ValueError("configs must be a PlantConfig or a non-empty sequence of them")
    if n_robots is not None and n_robots != len(configs):
        raise ValueError(f"n_robots={n_robots} but {len(configs)} configs")
    return configs


def _seed_array(seeds, n: int) -> np.ndarray:
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        seeds = int(seeds) + np.arange(n)
    seeds = np.asarray(seeds)
    if seeds.shape != (n,) or seeds.dtype.kind not in "iu" or (seeds < 0).any():
        raise ValueError(f"seeds must be a non-negative int or {n} non-negative ints")
    return seeds


def _state_array(states, n: int) -> np.ndarray:
    states = np.asarray(states, dtype=float)
    if states.shape == (5,):
        states = np.tile(states, (n, 1))
    if states.shape != (n, 5) or not np.isfinite(states).all():
        raise ValueError(f"initial_states must be finite, of shape (5,) or ({n}, 5)")
    return states


def _input_array(u, n: int) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    if u.shape != (n, 2):
        raise ValueError(f"control input u must have shape ({n}, 2), got shape {u.shape}")
    if not np.isfinite(u).all():
        raise ValueError("control input u must be finite")
    return u
