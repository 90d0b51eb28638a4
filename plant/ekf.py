"""Extended Kalman filter (filterpy) fusing the position fix, gyro, heading and encoders.

Filter state ``[x, y, psi, v, omega, b_g]``: the robot state of paper Eq. 10 and the gyro
bias (rad/s, random walk). Prediction runs the nominal model (RK4, no slip) with the applied
input; its covariance uses the Jacobian of one Euler period. Measurement models:

    position  z = [x, y]                    heading   z = psi (residual wrapped)
    gyro      z = omega + b_g               encoders  z = [v - c omega, v + c omega]

Every measurement is gated before the update with its squared Mahalanobis distance
``y^T S^-1 y`` against the chi-square 99 % bound (6.63 for 1-D, 9.21 for 2-D); the accepted
ones are fused in one stacked update. Through dropouts the filter only predicts, so its
covariance grows. The heading is wrapped to (-pi, pi] in the residual and in the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from plant.dynamics import jacobians, rk4_step_scalar
from plant.params import ModelParams
from plant.sensors import SENSOR_DIMS, Measurement, SensorConfig

#: chi-square 99 % quantiles for 1 and 2 degrees of freedom.
CHI2_99 = {1: 6.635, 2: 9.210}
_HEADING_ROWS = {"heading"}


def wrap_angle(a):
    """Wrap angles to (-pi, pi] (works on floats and arrays)."""
    if isinstance(a, float):
        return math.pi - (math.pi - a) % (2.0 * math.pi)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


@dataclass(frozen=True)
class EKFConfig:
    """Noise model of the filter.

    Attributes
    ----------
    process_std : tuple of 6 floats
        Process noise standard deviation per control period for (x m, y m, psi rad, v m/s,
        omega rad/s, b_g rad/s). Small on purpose: on flat ground the nominal model is exact;
        on slippery ground the mismatch is what the controllers must cope with.
    initial_std : tuple of 6 floats
        Initial estimate standard deviation; the initial estimate is drawn from it.
    gate : bool
        Reject measurements outside the chi-square 99 % gate.
    max_rejections : int
        After this many consecutive rejections of one sensor its next sample is accepted
        anyway, so that a filter that has drifted (e.g. on slippery ground) re-anchors
        instead of rejecting every later fix.
    predict_substeps : int
        RK4 sub-steps of the mean prediction (2 of 0.05 s: the speed loops' time constant
        is about 0.25 s, so the one-period error is below 1e-5 of the state).
    """

    process_std: tuple = (0.02, 0.02, 0.01, 0.02, 0.03, 0.0002)
    initial_std: tuple = (0.05, 0.05, 0.03, 0.02, 0.02, 0.01)
    gate: bool = True
    max_rejections: int = 10
    predict_substeps: int = 2

    def __post_init__(self) -> None:
        for name in ("process_std", "initial_std"):
            values = getattr(self, name)
            if len(values) != 6 or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"EKF {name} needs 6 finite values >= 0, got {values}")


class SSMREKF:
    """The estimator every controller sees. Build, ``reset(x0_true, rng)``, then each period
    ``predict(u)`` and ``update(measurements)``."""

    def __init__(self, params: ModelParams, sensors: SensorConfig, config: EKFConfig, dt: float):
        self.params = params
        self.config = config
        self.dt = dt
        self.half_track = params.geometry.half_track
        self._h = _measurement_jacobians(self.half_track)
        self._r = {
            name: np.eye(SENSOR_DIMS[name]) * spec.noise_std**2
            for name, spec in sensors.specs().items()
        }
        self._q = np.diag(np.square(config.process_std))
        self.filter = ExtendedKalmanFilter(dim_x=6, dim_z=2)
        self.rejected = 0

    def reset(self, true_state, rng: np.random.Generator) -> None:
        """Start from the true state perturbed by a draw of the initial covariance."""
        std = np.asarray(self.config.initial_std)
        x0 = np.append(np.asarray(true_state, float), 0.0)
        x0[:5] += std[:5] * rng.standard_normal(5)
        x0[2] = wrap_angle(x0[2])
        self.filter.x = x0.reshape(6, 1)
        self.filter.P = np.diag(std**2)
        self.filter.Q = self._q
        self.rejected = 0
        self.last_nis: tuple[float, int] | None = None
        self._streak = dict.fromkeys(SENSOR_DIMS, 0)

    @property
    def estimate(self) -> np.ndarray:
        """Estimated robot state [x, y, psi, v, omega] (a copy)."""
        return self.filter.x[:5, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of the robot state (5 x 5, a copy)."""
        return self.filter.P[:5, :5].copy()

    def predict(self, u) -> None:
        """Propagate over one period with the applied input u = [u_v, u_omega]."""
        x = self.filter.x[:, 0].tolist()  # Python floats: scalar arithmetic is much faster
        f5, _ = jacobians(x[:5], u, self.params, self.dt)
        f = np.eye(6)
        f[:5, :5] = f5
        nxt = rk4_step_scalar(
            x[:5],
            (float(u[0]), float(u[1])),
            self.params,
            dt=self.dt,
            substeps=self.config.predict_substeps,
        )
        self.filter.F = f
        self.filter.x = np.array([*nxt[:2], wrap_angle(nxt[2]), *nxt[3:], x[5]]).reshape(6, 1)
        self.filter.P = f @ self.filter.P @ f.T + self._q

    def update(self, measurements: list[Measurement]) -> int:
        """Gate each measurement, fuse the accepted ones; returns how many were accepted."""
        rows, zs, hs, rs = [], [], [], []
        for m in measurements:
            h, r = self._h[m.sensor], self._r[m.sensor]
            resid = self._residual(m.sensor, m.z, h)
            if self.config.gate and not self._inside_gate(resid, h, r):
                if self._streak[m.sensor] < self.config.max_rejections:
                    self._streak[m.sensor] += 1
                    self.rejected += 1
                    continue
            self._streak[m.sensor] = 0
            rows.append(m.sensor)
            zs.append(resid)
            hs.append(h)
            rs.append(r)
        if not rows:
            self.last_nis = None
            return 0
        h_all = np.vstack(hs)
        y_all = np.concatenate(zs).reshape(-1, 1)
        r_all = _block_diag(rs)
        # The residual is computed here (with heading wrap), so hand filterpy z = y + Hx.
        self.filter.update(
            y_all,
            lambda _x: h_all,
            lambda x: h_all @ x,
            R=r_all,
            residual=lambda z, _hx: z,
        )
        self.filter.x[2, 0] = wrap_angle(float(self.filter.x[2, 0]))
        nis = (self.filter.y.T @ self.filter.SI @ self.filter.y).item()
        self.last_nis = (nis, len(y_all))
        return len(rows)

    def _residual(self, sensor: str, z: np.ndarray, h: np.ndarray) -> np.ndarray:
        """z - h(x); all models are linear in the filter state, h(x) = H x."""
        resid = np.asarray(z, float) - h @ self.filter.x[:, 0]
        if sensor in _HEADING_ROWS:
            resid = wrap_angle(resid)
        return resid

    def _inside_gate(self, resid: np.ndarray, h: np.ndarray, r: np.ndarray) -> bool:
        """Squared Mahalanobis distance y^T S^-1 y <= chi-square 99 %, S = H P H^T + R."""
        s = h @ self.filter.P @ h.T + r
        if len(resid) == 1:
            d2 = resid[0] ** 2 / s[0, 0]
        else:  # closed-form 2 x 2 inverse
            det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
            d2 = (
                s[1, 1] * resid[0] ** 2
                - 2.0 * s[0, 1] * resid[0] * resid[1]
                + s[0, 0] * resid[1] ** 2
            ) / det
        return d2 <= CHI2_99[len(resid)]


def measurement_rows(c) -> dict[str, tuple]:
    """The measurement models, sparse: per sensor, per axis, the (state index, coefficient)
    pairs of its row of H over [x, y, psi, v, omega, b_g]; c is the half track (m, a float
    or an array of one per robot)."""
    return {
        "position": (((0, 1.0),), ((1, 1.0),)),
        "gyro": (((4, 1.0), (5, 1.0)),),
        "heading": (((2, 1.0),),),
        "encoders": (((3, 1.0), (4, -c)), ((3, 1.0), (4, c))),
    }


def _measurement_jacobians(c: float) -> dict[str, np.ndarray]:
    """H of each sensor with respect to [x, y, psi, v, omega, b_g]; c is the half track (m)."""
    out = {}
    for sensor, rows in measurement_rows(c).items():
        h = np.zeros((len(rows), 6))
        for axis, row in enumerate(rows):
            for index, coefficient in row:
                h[axis, index] = coefficient
        out[sensor] = h
    return out


def _block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i : i + k, i : i + k] = b
        i += k
    return out
