"""EKF augmented with slip states: the estimator of the adaptive NMPC.

Filter state ``z = [x, y, psi, v, omega, b_g, i, i_yaw, v_d, d_v, d_omega]``: the robot
state, the gyro bias (rad/s), and five disturbance states, each a random walk,

    i       longitudinal slip ratio (chassis speed (1 - i) v)
    i_yaw   yaw slip (chassis yaw rate (1 - i_yaw) omega)
    v_d     lateral drift, m/s (body frame, + left)
    d_v     speed-loop disturbance, m/s^2 (rolling resistance, a changed b1 or b4)
    d_omega turning-loop disturbance, rad/s^2 (a changed b2 or b6)

that enter the plant's own slip-aware model (:func:`plant.dynamics.rhs_components`, with
``slip = (i, i_yaw, v_d, 0, d_v, d_omega)``; rolling resistance is a constant ``-d_v`` while
the robot drives forward). Prediction: RK4 of that model over the period with the applied
input; the covariance uses the fourth-order series of the transition matrix of the
continuous Jacobian (as :func:`plant.dynamics.jacobians` does for the nominal model).
Measurements are the raw sensor samples every controller's plant delivers (the estimator
never sees the true slip):

    position  z = [x, y]                    heading   z = psi (residual wrapped)
    gyro      z = (1 - i_yaw) omega + b_g   encoders  z = [v - c omega, v + c omega]

Why these states (offset-free estimation, Pannocchia and Rawlings 2003): with one
integrating disturbance per measured channel (six measured channels: x, y, psi, gyro and
the two encoders; six integrating states: b_g and the five above), a constant mismatch of
any measured output is absorbed by a disturbance estimate instead of a biased state
estimate, and an MPC predicting with the estimate removes the offset. The disturbances are
put where the plant's slip acts (the skid-steer slip and ICR view of Kozlowski and
Pazderski 2004 and Pentzer et al. 2014) rather than as additive output biases, so the
prediction model over the NMPC horizon is the plant's own model with slip. The slip ratios
are observable while the robot moves (i from the fix against the encoders' speed, i_yaw
from the heading against the encoders' turning speed, v_d from the sideways motion); when
it stands still they stop being observable and their variance grows by the random walk.

Gating is the base EKF's (:func:`plant.ekf.mahalanobis2`, chi-square 99 %, re-anchoring
after ``max_rejections`` consecutive rejections); accepted samples are fused in one
stacked update.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from plant import kernels
from plant.angles import wrap_scalar
from plant.dynamics import model_coefficients, scalar_stepper
from plant.ekf import CHI2_99, mahalanobis2, measurement_jacobians, wrap_angle
from plant.params import ModelParams
from plant.sensors import SENSOR_DIMS, Measurement, SensorConfig

#: Filter dimension: 5 robot states, the gyro bias and the 5 disturbance states.
DIM = 11
_BIAS = 5
_I_YAW = 7
_OMEGA = 4


@dataclass(frozen=True)
class SlipEKFConfig:
    """Noise model and limits of the slip EKF.

    Attributes
    ----------
    process_std : tuple of 11 floats
        Standard deviation per control period of the process noise of (x m, y m, psi rad,
        v m/s, omega rad/s, b_g rad/s, i, i_yaw, v_d m/s, d_v m/s^2, d_omega rad/s^2). The
        speeds' values cover ground unevenness; the disturbances' set how fast a change of
        ground is followed (a slip ratio drifts by about 0.003 sqrt(n) in n periods). The
        pose's are small on purpose: with the pose free to wander (0.02 m per period, the
        nominal EKF's value) the filter explained a slip's along-track deficit as pose noise,
        its slip-ratio estimate lagged by 0.1 for 30 s after a change of ground and sat
        0.02 low on constant ground; at 0.005 both went (measured on the lemniscate).
    initial_slip_std : tuple of 6 floats
        Initial standard deviation of (b_g, i, i_yaw, v_d, d_v, d_omega); the estimates
        start at zero (nominal ground).
    slip_ratio_bounds : (float, float)
        The slip ratios' estimates are clipped to this interval (a ratio of 1 would stop the
        model's chassis).
    min_initial_var : float
        Floor on the initial robot-state variances (an oracle estimate comes with zeros).
    gate, max_rejections, predict_substeps
        As in :class:`plant.ekf.EKFConfig`.
    """

    process_std: tuple = (0.005, 0.005, 0.005, 0.03, 0.06, 0.0002, 0.003, 0.003, 0.001, 0.01, 0.02)
    initial_slip_std: tuple = (0.01, 0.1, 0.1, 0.03, 0.1, 0.2)
    slip_ratio_bounds: tuple = (-0.3, 0.8)
    min_initial_var: float = 1e-6
    gate: bool = True
    max_rejections: int = 10
    predict_substeps: int = 2

    def __post_init__(self) -> None:
        for name, size in (("process_std", DIM), ("initial_slip_std", DIM - 5)):
            values = getattr(self, name)
            if len(values) != size or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"slip EKF {name} needs {size} finite values >= 0, got {values}")
        low, high = self.slip_ratio_bounds
        if not -1.0 < low < 0.0 < high < 1.0:
            raise ValueError(
                f"slip_ratio_bounds must satisfy -1 < low < 0 < high < 1, got {(low, high)}"
            )


class SlipEKF:
    """Slip-augmented EKF. Build, ``start(estimate, covariance)``, then each period
    ``predict(u)`` and ``update(measurements)``; read ``state`` and ``slip``.

    ``kernel`` ("auto", "numpy" or "numba", :func:`plant.kernels.resolve`) runs the filter's
    two steps, :func:`propagate_covariance` and :func:`fuse_samples`, interpreted or
    compiled by numba (the optional ``fast`` extra; "auto" takes it when installed). Both
    run the same functions; the compiled one takes about a tenth of the time and agrees to
    rounding (its matrix products sum in another order).
    """

    def __init__(
        self,
        params: ModelParams,
        sensors: SensorConfig | None = None,
        config: SlipEKFConfig | None = None,
        dt: float = 0.1,
        kernel: str = "auto",
    ) -> None:
        self.config = config or SlipEKFConfig()
        sensors = sensors or SensorConfig()
        self.kernel = kernels.resolve(kernel)
        self._propagate, self._fuse = filter_steps(self.kernel)
        self._rk4 = scalar_stepper(params, self.kernel)
        self._coefficients = tuple(float(c) for c in model_coefficients(params.beta))
        self._h, self._r = sensor_tables(params.geometry.half_track, sensors)
        self._q = np.diag(np.square(self.config.process_std))
        self.params = params
        self.dt = dt
        self.z = np.zeros(DIM)
        self.p = np.eye(DIM)
        self.rejected = 0
        self._streak = np.zeros(len(SENSORS), dtype=np.int64)

    def start(self, estimate, covariance) -> None:
        """Start from a robot-state estimate (5,) and its covariance (5, 5); no slip."""
        self.z = np.concatenate([np.asarray(estimate, float), np.zeros(DIM - 5)])
        self.z[2] = wrap_angle(float(self.z[2]))
        self.p = np.zeros((DIM, DIM))
        self.p[:5, :5] = np.asarray(covariance, float)
        diagonal = np.arange(5)
        self.p[diagonal, diagonal] = np.maximum(
            self.p[diagonal, diagonal], self.config.min_initial_var
        )
        self.p[5:, 5:] = np.diag(np.square(self.config.initial_slip_std))
        self.rejected = 0
        self._streak[:] = 0

    @property
    def state(self) -> np.ndarray:
        """Estimated robot state [x, y, psi, v, omega] (a copy)."""
        return self.z[:5].copy()

    @property
    def slip(self) -> np.ndarray:
        """Estimated slip in the order of ``plant.dynamics.SLIP_NAMES`` (c_roll is 0)."""
        i, i_yaw, v_d, d_v, d_omega = self.z[6:]
        return np.array([i, i_yaw, v_d, 0.0, d_v, d_omega])

    @property
    def covariance(self) -> np.ndarray:
        """Full filter covariance (11, 11), a copy."""
        return self.p.copy()

    def predict(self, u) -> None:
        """Propagate over one period with the applied input u = [u_v, u_omega].

        Mean: RK4 of the slip-aware model (``predict_substeps`` sub-steps), disturbances
        held. Covariance: :func:`propagate_covariance` at the current estimate.
        """
        z = self.z.tolist()  # Python floats: scalar arithmetic is much faster
        slip = (z[6], z[7], z[8], 0.0, z[9], z[10])
        u = (float(u[0]), float(u[1]))
        nxt = self._rk4(tuple(z[:5]), u, slip, self.dt, self.config.predict_substeps)
        x_c = self.params.x_c
        self.p = self._propagate(self.z, self.p, self._coefficients, x_c, self._q, self.dt)
        self.z[:5] = nxt
        self.z[2] = wrap_angle(float(self.z[2]))

    def update(self, measurements: list[Measurement]) -> int:
        """Gate each sample, fuse the accepted ones (:func:`fuse_samples`); returns how many
        were accepted."""
        if not measurements:
            return 0
        ids = np.array([_SENSOR_INDEX[m.sensor] for m in measurements], dtype=np.int64)
        values = np.array([(*m.z.tolist(), 0.0)[:2] for m in measurements])
        low, high = self.config.slip_ratio_bounds
        accepted, rejected, self.z, self.p = self._fuse(
            self.z, self.p, ids, values, self._h, self._r, self._streak,
            self.config.gate, self.config.max_rejections, low, high,
        )  # fmt: skip
        self.rejected += rejected
        return accepted


#: The sensors in the order of the filter's tables (:func:`sensor_tables`).
SENSORS = tuple(SENSOR_DIMS)
_SENSOR_INDEX = {name: k for k, name in enumerate(SENSORS)}
#: The number of axes of each sensor of :data:`SENSORS`.
SENSOR_ROWS = np.array([SENSOR_DIMS[name] for name in SENSORS], dtype=np.int64)
_GYRO, _HEADING = SENSORS.index("gyro"), SENSORS.index("heading")
#: Chi-square 99 % gate by the number of axes of a sample (index 0 unused).
_CHI2 = np.array([0.0, CHI2_99[1], CHI2_99[2]])


def sensor_tables(half_track: float, sensors: SensorConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(H, R)``, one slab per sensor of :data:`SENSORS`: H (4, 2, 11) the Jacobian of its
    axes over the filter state (the gyro's row at zero slip; :func:`fuse_samples` sets its
    bilinear entries), R (4, 2, 2) its noise covariance; a one-axis sensor fills row 0."""
    h = np.zeros((len(SENSORS), 2, DIM))
    r = np.zeros((len(SENSORS), 2, 2))
    jacobians, specs = measurement_jacobians(half_track), sensors.specs()
    for k, name in enumerate(SENSORS):
        dim = SENSOR_DIMS[name]
        h[k, :dim, :6] = jacobians[name]
        r[k, :dim, :dim] = np.eye(dim) * specs[name].noise_std ** 2
    return h, r


def propagate_covariance(z, p, coefficients, x_c, q, dt):
    """``P <- F P F' + Q`` over one period, with ``F = sum_{n<=4} (A dt)^n / n!`` and A the
    continuous Jacobian (:func:`jacobian_into`) at the filter state ``z``."""
    a = np.zeros((DIM, DIM))
    jacobian_into(a, z, coefficients, x_c)
    ad = a * dt
    ad2 = ad @ ad
    eye = np.eye(DIM)
    f = eye + ad + ad2 @ (eye / 2.0 + ad / 6.0 + ad2 / 24.0)
    return f @ p @ f.T + q


def fuse_samples(z, p, ids, values, h_table, r_table, streak, gate, max_rejections, low, high):
    """One stacked update with the period's samples; returns ``(accepted, rejected, z, p)``.

    Sample k is sensor ``ids[k]`` of :data:`SENSORS` with value ``values[k, :dim]``. Its
    residual is ``y = z_k - h(z_hat)`` (the gyro's ``h = (1 - i_yaw) omega + b_g`` is
    bilinear, its H row ``[.., 1 - i_yaw (omega), .., -omega (i_yaw), ..]``; the heading's
    residual is wrapped), gated against its block of ``S = H P H' + R``: the squared
    Mahalanobis distance :func:`plant.ekf.mahalanobis2` at most the chi-square 99 % value,
    unless its sensor's ``streak`` of rejections (updated in place) has reached
    ``max_rejections``. The accepted rows are fused at once, ``K = P H' S^-1``,
    ``z += K y``, ``P -= K H P`` (symmetrised); psi is wrapped and the slip ratios clipped
    to ``[low, high]``.
    """
    n = 0
    for k in range(ids.shape[0]):
        n += SENSOR_ROWS[ids[k]]
    h, y, r = np.zeros((n, DIM)), np.zeros(n), np.zeros((n, n))
    first = np.zeros(ids.shape[0] + 1, dtype=np.int64)
    for k in range(ids.shape[0]):
        sensor, row = ids[k], first[k]
        dim = SENSOR_ROWS[sensor]
        first[k + 1] = row + dim
        h[row : row + dim] = h_table[sensor, :dim]
        r[row : row + dim, row : row + dim] = r_table[sensor, :dim, :dim]
        if sensor == _GYRO:
            h[row, _OMEGA], h[row, _I_YAW] = 1.0 - z[_I_YAW], -z[_OMEGA]
            y[row] = values[k, 0] - ((1.0 - z[_I_YAW]) * z[_OMEGA] + z[_BIAS])
        else:
            for axis in range(dim):
                y[row + axis] = values[k, axis] - h[row + axis] @ z
        if sensor == _HEADING:
            y[row] = wrap_scalar(y[row])
    ph = p @ h.T
    s = h @ ph + r
    keep = np.zeros(n, dtype=np.bool_)
    accepted = rejected = 0
    for k in range(ids.shape[0]):
        sensor, a, b = ids[k], first[k], first[k + 1]
        outside = gate and mahalanobis2(y[a:b], s[a:b, a:b]) > _CHI2[b - a]
        if outside and streak[sensor] < max_rejections:
            streak[sensor] += 1
            rejected += 1
            continue
        streak[sensor] = 0
        keep[a:b] = True
        accepted += 1
    if accepted == 0:
        return 0, rejected, z, p
    if accepted < ids.shape[0]:
        rows = np.flatnonzero(keep)
        ph, s, y = ph[:, rows], s[rows][:, rows], y[rows]
    gain = np.linalg.solve(s, ph.T).T
    z = z + gain @ y
    z[2] = wrap_scalar(z[2])
    for k in (6, 7):
        z[k] = min(max(z[k], low), high)
    p = p - gain @ ph.T
    return accepted, rejected, z, 0.5 * (p + p.T)


def jacobian_into(a, z, coefficients, x_c) -> None:
    """Write ``A = df/dz`` (11 x 11) of the filter's model at ``z`` into the zero matrix
    ``a`` (the disturbances are constant); ``coefficients`` of :func:`model_coefficients`.

    With ``u_g = (1 - i) v``, ``r_g = (1 - i_yaw) omega``, ``w_g = x_c r_g + v_d``:
    ``x' = u_g cos psi - w_g sin psi``, ``y' = u_g sin psi + w_g cos psi``, ``psi' = r_g``,
    ``v' = a3 omega^2 - a4 v + a_u u_v + d_v``,
    ``omega' = -a5 v omega - a6 omega + a_w u_omega + d_omega`` (Alcayaga et al. 2025, Eq. 10,
    with slip).
    """
    psi, v, omega, i_long, i_yaw, v_d = z[2], z[3], z[4], z[6], z[7], z[8]
    a3, a4, a5, a6 = coefficients[0], coefficients[1], coefficients[3], coefficients[4]
    c, s = math.cos(psi), math.sin(psi)
    u_g, w_g = (1.0 - i_long) * v, x_c * (1.0 - i_yaw) * omega + v_d
    a[0, 2], a[0, 3], a[0, 4] = -u_g * s - w_g * c, (1.0 - i_long) * c, -x_c * (1.0 - i_yaw) * s
    a[0, 6], a[0, 7], a[0, 8] = -v * c, x_c * omega * s, -s
    a[1, 2], a[1, 3], a[1, 4] = u_g * c - w_g * s, (1.0 - i_long) * s, x_c * (1.0 - i_yaw) * c
    a[1, 6], a[1, 7], a[1, 8] = -v * s, -x_c * omega * c, c
    a[2, 4], a[2, 7] = 1.0 - i_yaw, -omega
    a[3, 3], a[3, 4], a[3, 9] = -a4, 2.0 * a3 * omega, 1.0
    a[4, 3], a[4, 4], a[4, 10] = -a5 * omega, -a5 * v - a6, 1.0


def continuous_jacobian(z, params: ModelParams) -> np.ndarray:
    """``A = df/dz`` (11 x 11) of the filter's model at ``z`` (:func:`jacobian_into`)."""
    a = np.zeros((DIM, DIM))
    jacobian_into(a, np.asarray(z, float), model_coefficients(params.beta), params.x_c)
    return a


@functools.cache
def filter_steps(kernel: str) -> tuple:
    """``(propagate_covariance, fuse_samples)`` as they run under ``kernel``: the functions
    themselves for "numpy", compiled by numba (cached on disk) for "numba"."""
    if kernel != "numba":
        return propagate_covariance, fuse_samples
    helpers = (jacobian_into, wrap_scalar, mahalanobis2)
    return (
        kernels.compile_function(propagate_covariance, helpers),
        kernels.compile_function(fuse_samples, helpers),
    )
