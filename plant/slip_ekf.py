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

Gating is the base EKF's (:func:`plant.ekf.inside_gate`, chi-square 99 %, re-anchoring
after ``max_rejections`` consecutive rejections); accepted samples are fused in one
stacked update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.dynamics import model_coefficients, rk4_step_scalar
from plant.ekf import block_diagonal, inside_gate, measurement_jacobians, wrap_angle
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
    ``predict(u)`` and ``update(measurements)``; read ``state`` and ``slip``."""

    def __init__(
        self,
        params: ModelParams,
        sensors: SensorConfig | None = None,
        config: SlipEKFConfig | None = None,
        dt: float = 0.1,
    ) -> None:
        self.config = config or SlipEKFConfig()
        sensors = sensors or SensorConfig()
        padding = {name: np.zeros((rows, DIM - 6)) for name, rows in SENSOR_DIMS.items()}
        self._h = {
            name: np.hstack([h, padding[name]])
            for name, h in measurement_jacobians(params.geometry.half_track).items()
        }
        self._r = {
            name: np.eye(SENSOR_DIMS[name]) * spec.noise_std**2
            for name, spec in sensors.specs().items()
        }
        self._q = np.diag(np.square(self.config.process_std))
        self.params = params
        self.dt = dt
        self.z = np.zeros(DIM)
        self.p = np.eye(DIM)
        self.rejected = 0
        self._streak = dict.fromkeys(SENSOR_DIMS, 0)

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
        self._streak = dict.fromkeys(SENSOR_DIMS, 0)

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
        held. Covariance: ``P <- F P F' + Q`` with ``F = sum_{n<=4} (A dt)^n / n!`` and A the
        continuous Jacobian (:func:`continuous_jacobian`) at the current estimate.
        """
        z = self.z.tolist()  # Python floats: scalar arithmetic is much faster
        slip = (z[6], z[7], z[8], 0.0, z[9], z[10])
        nxt = rk4_step_scalar(
            z[:5],
            (float(u[0]), float(u[1])),
            self.params,
            slip,
            self.dt,
            self.config.predict_substeps,
        )
        ad = continuous_jacobian(z, self.params) * self.dt
        ad2 = ad @ ad
        f = np.eye(DIM) + ad + ad2 @ (np.eye(DIM) / 2.0 + ad / 6.0 + ad2 / 24.0)
        self.z[:5] = nxt
        self.z[2] = wrap_angle(float(self.z[2]))
        self.p = f @ self.p @ f.T + self._q

    def update(self, measurements: list[Measurement]) -> int:
        """Gate each sample, fuse the accepted ones; returns how many were accepted.

        Every sample is gated against the prior (its block of ``S = H P H' + R``, stacked
        over all samples of the period), then the accepted rows are fused at once.
        """
        if not measurements:
            return 0
        linear = [self._linearised(m) for m in measurements]
        h = np.vstack([h for h, _ in linear])
        y = np.concatenate([resid for _, resid in linear])
        r = block_diagonal([self._r[m.sensor] for m in measurements])
        ph = self.p @ h.T
        s = h @ ph + r
        keep, row, accepted = [], 0, 0
        for m, (_, resid) in zip(measurements, linear):
            rows = range(row, row + len(resid))
            row += len(resid)
            block = s[rows.start : rows.stop, rows.start : rows.stop]
            if self.config.gate and not inside_gate(resid, block):
                if self._streak[m.sensor] < self.config.max_rejections:
                    self._streak[m.sensor] += 1
                    self.rejected += 1
                    continue
            self._streak[m.sensor] = 0
            keep.extend(rows)
            accepted += 1
        if len(keep) < len(y):
            if not keep:
                return 0
            ph, s, y = ph[:, keep], s[np.ix_(keep, keep)], y[keep]
        self._fuse(ph, s, y)
        return accepted

    def _linearised(self, m: Measurement) -> tuple[np.ndarray, np.ndarray]:
        """Jacobian H and residual z - h(z_hat) of one sample (the gyro's h is bilinear)."""
        h = self._h[m.sensor]
        if m.sensor == "gyro":
            omega, i_yaw = self.z[_OMEGA], self.z[_I_YAW]
            h = h.copy()
            h[0, _OMEGA] = 1.0 - i_yaw
            h[0, _I_YAW] = -omega
            predicted = np.array([(1.0 - i_yaw) * omega + self.z[_BIAS]])
        else:
            predicted = h @ self.z
        resid = np.asarray(m.z, float) - predicted
        if m.sensor == "heading":
            resid = wrap_angle(resid)
        return h, resid

    def _fuse(self, ph: np.ndarray, s: np.ndarray, y: np.ndarray) -> None:
        """``K = P H' S^-1``, ``z += K y``, ``P -= K H P`` (symmetrised); wraps psi and clips
        the slip ratios. ``ph`` is ``P H'`` and ``s`` is ``H P H' + R`` of the fused rows."""
        gain = np.linalg.solve(s, ph.T).T
        self.z = self.z + gain @ y
        self.z[2] = wrap_angle(float(self.z[2]))
        self.z[6:8] = np.clip(self.z[6:8], *self.config.slip_ratio_bounds)
        p = self.p - gain @ ph.T
        self.p = 0.5 * (p + p.T)


def continuous_jacobian(z, params: ModelParams) -> np.ndarray:
    """``A = df/dz`` (11 x 11) of the filter's model at ``z`` (the disturbances are constant).

    With ``u_g = (1 - i) v``, ``r_g = (1 - i_yaw) omega``, ``w_g = x_c r_g + v_d``:
    ``x' = u_g cos psi - w_g sin psi``, ``y' = u_g sin psi + w_g cos psi``, ``psi' = r_g``,
    ``v' = a3 omega^2 - a4 v + a_u u_v + d_v``,
    ``omega' = -a5 v omega - a6 omega + a_w u_omega + d_omega`` (Alcayaga et al. 2025, Eq. 10,
    with slip).
    """
    _, _, psi, v, omega, _, i_long, i_yaw, v_d, _, _ = z
    a3, a4, _, a5, a6, _ = model_coefficients(params.beta)
    x_c = params.x_c
    c, s = math.cos(psi), math.sin(psi)
    u_g, w_g = (1.0 - i_long) * v, x_c * (1.0 - i_yaw) * omega + v_d
    a = np.zeros((DIM, DIM))
    a[0, 2:5] = (-u_g * s - w_g * c, (1.0 - i_long) * c, -x_c * (1.0 - i_yaw) * s)
    a[0, 6:9] = (-v * c, x_c * omega * s, -s)
    a[1, 2:5] = (u_g * c - w_g * s, (1.0 - i_long) * s, x_c * (1.0 - i_yaw) * c)
    a[1, 6:9] = (-v * s, -x_c * omega * c, c)
    a[2, 4], a[2, 7] = 1.0 - i_yaw, -omega
    a[3, 3:5], a[3, 9] = (-a4, 2.0 * a3 * omega), 1.0
    a[4, 3:5], a[4, 10] = (-a5 * omega, -a5 * v - a6), 1.0
    return a
