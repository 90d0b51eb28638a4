"""Extended Kalman filter (filterpy) fusing the position fix, gyro, heading and encoders.

Filter state ``[x, y, psi, v, omega, b_g]``: the robot state of Eq. 10 (Alcayaga et al.
2025) and the gyro bias (rad/s, random walk). Prediction runs the nominal model (RK4, no
slip) with the applied input; its covariance uses the transition Jacobian of one period
from the fourth-order series of the matrix exponential (:func:`plant.dynamics.jacobians`).
Measurement models:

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
from typing import NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg import lapack

from plant.angles import wrap_angle
from plant.dynamics import NO_SLIP, model_coefficients, scalar_stepper, transition_matrices
from plant.params import ModelParams
from plant.sensors import SENSOR_DIMS, Measurement, SensorConfig

#: Linear algebra of the update (``EKFConfig.algebra``).
EKF_ALGEBRAS = ("filterpy", "fast")
#: chi-square 99 % quantiles for 1 and 2 degrees of freedom.
CHI2_99 = {1: 6.635, 2: 9.210}
_HEADING_ROWS = {"heading"}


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
    algebra : {"fast", "filterpy"}
        Linear algebra of the update. "fast" (default) is the update through one small
        Cholesky factor, in about half the time per update (a 100-s PI run in the loop:
        0.65 s against 0.81 s) and equal to filterpy to about 1e-15 over a 333-s run;
        "filterpy" is the reference it is tested against. The classical goldens hold
        with either; the quick suite's golden was regenerated on the switch (one NMPC
        solve on the reference's last bits fails where the fast path's does not).
    """

    process_std: tuple = (0.02, 0.02, 0.01, 0.02, 0.03, 0.0002)
    initial_std: tuple = (0.05, 0.05, 0.03, 0.02, 0.02, 0.01)
    gate: bool = True
    max_rejections: int = 10
    predict_substeps: int = 2
    algebra: str = "fast"

    def __post_init__(self) -> None:
        if self.algebra not in EKF_ALGEBRAS:
            raise ValueError(f"unknown EKF algebra {self.algebra!r}; choose one of {EKF_ALGEBRAS}")
        for name in ("process_std", "initial_std"):
            values = getattr(self, name)
            if len(values) != 6 or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"EKF {name} needs 6 finite values >= 0, got {values}")


class LastUpdate(NamedTuple):
    """The gain and innovation of the fast algebra's last update, under filterpy's names.

    K : (6, m) Kalman gain P H^T S^-1. y : (m, 1) innovation z - H x of the fused axes.
    """

    K: np.ndarray
    y: np.ndarray


class SSMREKF:
    """The estimator every controller sees. Build, ``reset(x0_true, rng)``, then each period
    ``predict(u)`` and ``update(measurements)``.

    ``filter`` is the filterpy filter (algebra "filterpy") or the :class:`LastUpdate` of the
    fast algebra; ``filter.K @ filter.y`` is the last update's correction either way.

    ``config.algebra`` picks the update's linear algebra: "filterpy" (the reference) or
    "fast" (the same stacked update through a Cholesky factor, no inverse or copies; equal
    to rounding). ``kernel`` picks the RK4 of the mean prediction (the same numbers either
    way).
    """

    def __init__(
        self,
        params: ModelParams,
        sensors: SensorConfig,
        config: EKFConfig,
        dt: float,
        kernel: str = "numpy",
    ):
        self.params = params
        self.config = config
        self.dt = dt
        self.kernel = kernel
        self.half_track = params.geometry.half_track
        self._coefficients = model_coefficients(params.beta)
        self._rk4 = scalar_stepper(params, kernel)
        self._h = measurement_jacobians(self.half_track)
        self._r = {
            name: np.eye(SENSOR_DIMS[name]) * spec.noise_std**2
            for name, spec in sensors.specs().items()
        }
        self._q = np.diag(np.square(config.process_std))
        self.filter = (
            ExtendedKalmanFilter(dim_x=6, dim_z=2)
            if config.algebra == "filterpy"
            else LastUpdate(np.zeros((6, 0)), np.zeros((0, 1)))
        )
        self._x = np.zeros(6)
        self._p = np.zeros((6, 6))
        self._stacks: dict[tuple[str, ...], tuple] = {}
        self._f = np.eye(6)  # the transition of the filter state
        self.rejected = 0

    def reset(self, true_state, rng: np.random.Generator) -> None:
        """Start from the true state perturbed by a draw of the initial covariance."""
        std = np.asarray(self.config.initial_std)
        x0 = np.append(np.asarray(true_state, float), 0.0)
        x0[:5] += std[:5] * rng.standard_normal(5)
        x0[2] = wrap_angle(x0[2])
        self._x = x0
        self._p = np.diag(std**2)
        self.rejected = 0
        self.last_nis: tuple[float, int] | None = None
        self._streak = dict.fromkeys(SENSOR_DIMS, 0)

    @property
    def estimate(self) -> np.ndarray:
        """Estimated robot state [x, y, psi, v, omega] (a copy)."""
        return self._x[:5].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of the robot state (5 x 5, a copy)."""
        return self._p[:5, :5].copy()

    def predict(self, u) -> None:
        """Propagate over one period with the applied input u = [u_v, u_omega]."""
        x = self._x.tolist()  # Python floats: scalar arithmetic is much faster
        f = self._f  # the bias row and column stay those of I
        f[:5, :5] = transition_matrices(
            x[2], x[3], x[4], self._coefficients, self.params.x_c, self.dt
        )
        u = (float(u[0]), float(u[1]))
        nxt = self._rk4(tuple(x[:5]), u, NO_SLIP, self.dt, self.config.predict_substeps)
        self._x = np.array([*nxt[:2], wrap_angle(nxt[2]), *nxt[3:], x[5]])
        self._p = f @ self._p @ f.T + self._q

    def update(self, measurements: list[Measurement]) -> int:
        """Gate each measurement, fuse the accepted ones; returns how many were accepted."""
        if self.config.algebra == "fast":
            return self._update_fast(measurements)
        rows, zs, hs, rs = [], [], [], []
        for m in measurements:
            h, r = self._h[m.sensor], self._r[m.sensor]
            resid = self._residual(m.sensor, m.z, h)
            inside = not self.config.gate or self._inside_gate(resid, h, r)
            if not self._accept(m.sensor, inside):
                continue
            rows.append(m.sensor)
            zs.append(resid)
            hs.append(h)
            rs.append(r)
        if not rows:
            self.last_nis = None
            return 0
        h_all = np.vstack(hs)
        y_all = np.concatenate(zs).reshape(-1, 1)
        r_all = block_diagonal(rs)
        # The residual is computed here (with heading wrap), so hand filterpy z = y + Hx.
        self.filter.x = self._x.reshape(6, 1)
        self.filter.P = self._p
        self.filter.update(
            y_all,
            lambda _x: h_all,
            lambda x: h_all @ x,
            R=r_all,
            residual=lambda z, _hx: z,
        )
        self._x = self.filter.x[:, 0].copy()
        self._p = self.filter.P
        self._x[2] = wrap_angle(float(self._x[2]))
        nis = (self.filter.y.T @ self.filter.SI @ self.filter.y).item()
        self.last_nis = (nis, len(y_all))
        return len(rows)

    def _update_fast(self, measurements: list[Measurement]) -> int:
        """The update of :meth:`update` with all priors in one product and one solve.

        Residuals y = z - H x and S = H P H^T + R of every delivered axis at once; the
        gate reads each measurement's block of S. For the accepted axes, with W = S^-1 H P
        and w = S^-1 y from one Cholesky factor of S: x <- x + P H^T w,
        P <- P - P H^T W, NIS = y^T w. (Solving with the factor of one triangle matters:
        an LU solve of S lets rounding's asymmetric part of P grow without bound.)
        """
        if not measurements:
            self.last_nis = None
            return 0
        h, r, axes = self._stacked(tuple(m.sensor for m in measurements))
        y = (np.concatenate([m.z for m in measurements]) - h @ self._x).tolist()
        ph = self._p @ h.T
        s = h @ ph + r
        s_list = s.tolist()
        gate = self.config.gate
        keep, accepted = [], 0
        for m, rows in zip(measurements, axes, strict=True):
            a = rows[0]
            if len(rows) == 1:
                if m.sensor in _HEADING_ROWS:
                    y[a] = wrap_angle(y[a])
                resid, block = (y[a],), ((s_list[a][a],),)
            else:  # two axes, a and a + 1
                s_a, s_b = s_list[a], s_list[a + 1]
                resid = (y[a], y[a + 1])
                block = ((s_a[a], s_a[a + 1]), (s_b[a], s_b[a + 1]))
            inside = not gate or mahalanobis2(resid, block) <= CHI2_99[len(rows)]
            if self._accept(m.sensor, inside):
                keep.extend(rows)
                accepted += 1
        if not keep:
            self.last_nis = None
            return 0
        if len(keep) < len(y):
            ph, s, y = ph[:, keep], s[np.ix_(keep, keep)], [y[k] for k in keep]
        rhs = np.empty((len(keep), 7), order="F")
        rhs[:, :6] = ph.T
        rhs[:, 6] = y
        w = _solve_spd(s, rhs)  # S^-1 [H P | y]
        s_inv_y = w[:, 6]
        x = (self._x + ph @ s_inv_y).tolist()
        x[2] = wrap_angle(x[2])
        self._x = np.array(x)
        self._p = self._p - ph @ w[:, :6]
        self.filter = LastUpdate(w[:, :6].T, rhs[:, 6:])  # K = P H^T S^-1, y
        self.last_nis = (float(rhs[:, 6] @ s_inv_y), len(keep))
        return accepted

    def _stacked(self, sensors: tuple[str, ...]):
        """H (m, 6), R (m, m) and each measurement's axes for this list of sensors (cached:
        the same few lists come every period)."""
        if sensors not in self._stacks:
            axes, start = [], 0
            for name in sensors:
                axes.append(tuple(range(start, start + SENSOR_DIMS[name])))
                start += SENSOR_DIMS[name]
            h = np.vstack([self._h[name] for name in sensors])
            self._stacks[sensors] = (h, block_diagonal([self._r[name] for name in sensors]), axes)
        return self._stacks[sensors]

    def _accept(self, sensor: str, inside: bool) -> bool:
        """Take a measurement inside the gate; outside, reject it unless the sensor's
        streak of rejections has reached ``max_rejections`` (then re-anchor)."""
        if not inside and self._streak[sensor] < self.config.max_rejections:
            self._streak[sensor] += 1
            self.rejected += 1
            return False
        self._streak[sensor] = 0
        return True

    def _residual(self, sensor: str, z: np.ndarray, h: np.ndarray) -> np.ndarray:
        """z - h(x); all models are linear in the filter state, h(x) = H x."""
        resid = np.asarray(z, float) - h @ self._x
        if sensor in _HEADING_ROWS:
            resid = wrap_angle(resid)
        return resid

    def _inside_gate(self, resid: np.ndarray, h: np.ndarray, r: np.ndarray) -> bool:
        """:func:`inside_gate` of the residual with S = H P H^T + R."""
        return inside_gate(resid, h @ self._p @ h.T + r)


def _solve_spd(s: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """S^-1 rhs for the innovation covariance S (symmetric positive definite) by LAPACK
    dposv: a Cholesky factor of one triangle of S, in one call of small overhead (and, for
    these sizes, on one thread)."""
    _, solution, info = lapack.dposv(s, rhs)
    if info != 0:
        raise FloatingPointError(
            "EKF innovation covariance S = H P H^T + R is not positive definite "
            "(a sensor with zero noise_std?)"
        )
    return solution


def mahalanobis2(resid, s):
    """y^T S^-1 y of a 1- or 2-axis measurement (closed-form 2 x 2 inverse).

    ``resid`` holds the axes' residuals and ``s[i][j]`` the entries of S; each a float, or
    an array (B,) for a batch.
    """
    if len(resid) == 1:
        return resid[0] ** 2 / s[0][0]
    det = s[0][0] * s[1][1] - s[0][1] * s[1][0]
    return (
        s[1][1] * resid[0] ** 2 - 2.0 * s[0][1] * resid[0] * resid[1] + s[0][0] * resid[1] ** 2
    ) / det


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


def inside_gate(resid: np.ndarray, s: np.ndarray) -> bool:
    """Squared Mahalanobis distance y^T S^-1 y <= chi-square 99 %, S = H P H^T + R.

    ``resid`` is a 1- or 2-axis residual y, ``s`` its innovation covariance S.
    """
    return mahalanobis2(resid, s) <= CHI2_99[len(resid)]


def measurement_jacobians(c: float) -> dict[str, np.ndarray]:
    """H of each sensor with respect to [x, y, psi, v, omega, b_g]; c is the half track (m)."""
    out = {}
    for sensor, rows in measurement_rows(c).items():
        h = np.zeros((len(rows), 6))
        for axis, row in enumerate(rows):
            for index, coefficient in row:
                h[axis, index] = coefficient
        out[sensor] = h
    return out


def block_diagonal(blocks: list[np.ndarray]) -> np.ndarray:
    """Square blocks on the diagonal of a zero matrix: ``scipy.linalg.block_diag`` without
    its generality, which costs about 100 us more per EKF update (shared 2-core machine:
    274 against 191 us of CPU per plant step), a third of the plant's step budget."""
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i : i + k, i : i + k] = b
        i += k
    return out
