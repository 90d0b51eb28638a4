"""B extended Kalman filters in NumPy arrays: :class:`plant.ekf.SSMREKF` for many robots.

The filter of each robot is the single-robot one (same state, models, noise, gating and
re-anchoring), held in a structure of arrays: the estimates ``x`` (6, B) and covariances
``P`` (6, 6, B), robots along the last axis so that every entry is one contiguous row.

Prediction: the mean by RK4 of the nominal model (:func:`plant.dynamics.rk4_step_rows`),
the covariance ``P <- F P F^T + Q`` with F of :func:`plant.dynamics.transition_matrices`.

Update: every sample is gated at the prior, as in the single filter (squared Mahalanobis
distance ``y^T S^-1 y``, S = H P H^T + R, against the chi-square 99 % bound, with the same
per-sensor streak that re-anchors after ``max_rejections``). The accepted rows are then
fused one scalar row at a time: with R diagonal and the models linear in the filter state,
this is algebraically the stacked update of the single filter,

    e = y - h (x - x_prior),  s = h P h^T + r,  x <- x + P h^T e / s,
    P <- P - (P h^T)(P h^T / s)^T,

and the sum of e^2 / s over the rows is the stacked NIS y^T S^-1 y. No matrix inverse.
"""

from __future__ import annotations

import numpy as np

from plant.angles import wrap_angle
from plant.batch_sensors import SENSORS, SampleSlot
from plant.dynamics import rk4_step_rows, transition_matrices
from plant.ekf import CHI2_99, EKFConfig, mahalanobis2, measurement_rows

_HEADING = "heading"
_EYE6 = np.eye(6)
_DIAG = np.arange(6)


class BatchEKF:
    """The EKFs of B robots. :meth:`configure`, :meth:`reset` by mask, then each period
    :meth:`predict` and :meth:`update`.

    Attributes
    ----------
    x : array (6, B)
        Estimates [x, y, psi, v, omega, b_g].
    P : array (6, 6, B)
        Covariances.
    rejected : array (B,) of int
        Samples gated out since each robot's reset.
    nis : array (B,)
        NIS of the last update (NaN where nothing was fused), with ``nis_dof`` its
        degrees of freedom (the number of fused rows).
    last_gating : list of (residuals (dim, B), accepted (B,))
        Per sample slot of the last update: prior residuals z - h(x) and who fused it.
    """

    def __init__(self, n_robots: int, dt: float, predict_substeps: int, kernel: str = "numpy"):
        self.dt = dt
        self.predict_substeps = predict_substeps
        self.kernel = kernel
        self.x = np.zeros((6, n_robots))
        self.P = np.zeros((6, 6, n_robots))
        self.rejected = np.zeros(n_robots, dtype=np.int64)
        self.nis = np.full(n_robots, np.nan)
        self.nis_dof = np.zeros(n_robots, dtype=np.int64)
        self._streak = {name: np.zeros(n_robots, dtype=np.int64) for name in SENSORS}
        self._no_slip = np.zeros((6, n_robots))
        self._f = np.tile(_EYE6, (n_robots, 1, 1))  # F, (B, 6, 6); its bias rows stay I's
        self._outer = np.zeros((6, 6, n_robots))
        self.last_gating: list[tuple[np.ndarray, np.ndarray]] = []

    def configure(self, coefficient_rows, x_c, half_track, configs: list[EKFConfig], noise_var):
        """Per-robot model (:func:`model_coefficients` rows (6, B), x_c (B,), half track
        (B,)), filter settings (one EKFConfig each) and sensor noise variances (sensor ->
        (B,))."""
        self._coefficients = coefficient_rows
        self._x_c = x_c
        self._rows = {
            sensor: tuple(
                tuple((i, None if np.isscalar(c) and c == 1.0 else c) for i, c in row)
                for row in rows
            )
            for sensor, rows in measurement_rows(half_track).items()
        }
        self._noise_var = noise_var
        self._q = np.array([np.square(c.process_std) for c in configs]).T
        self._initial_std = np.array([c.initial_std for c in configs]).T
        self._gate = np.array([c.gate for c in configs])
        self._all_gated = bool(self._gate.all())
        self._max_rejections = np.array([c.max_rejections for c in configs])

    def reset(self, mask, true_rows, draws) -> None:
        """Restart the robots in ``mask`` at the truth (5, B) perturbed by the initial
        covariance: x = [s + std * draws, 0], draws (5, B) standard normals."""
        std = self._initial_std
        x0 = np.vstack([true_rows + std[:5] * draws, np.zeros(true_rows.shape[1])])
        x0[2] = wrap_angle(x0[2])
        p0 = np.zeros_like(self.P)
        p0[np.arange(6), np.arange(6)] = std**2
        self.x = np.where(mask, x0, self.x)
        self.P = np.where(mask, p0, self.P)
        self.rejected[mask] = 0
        self.nis[mask] = np.nan
        self.nis_dof[mask] = 0
        for streak in self._streak.values():
            streak[mask] = 0

    @property
    def estimate(self) -> np.ndarray:
        """Estimated robot states (B, 5) (a copy)."""
        return self.x[:5].T.copy()

    @property
    def covariance(self) -> np.ndarray:
        """Covariances of the robot states (B, 5, 5) (a copy)."""
        return self.P[:5, :5].transpose(2, 0, 1).copy()

    def predict(self, u_rows, mask=None) -> None:
        """Propagate the robots in ``mask`` (default all) over one period with the applied
        inputs ``u_rows`` (2, B)."""
        rows = self.x[:5]
        f5 = transition_matrices(rows[2], rows[3], rows[4], self._coefficients, self._x_c, self.dt)
        mean = rk4_step_rows(
            rows,
            u_rows,
            self._coefficients,
            self._x_c,
            self._no_slip,
            self.dt,
            self.predict_substeps,
            self.kernel,
        )
        mean[2] = wrap_angle(mean[2])
        f = self._f
        f[:, :5, :5] = f5
        p = np.ascontiguousarray(self.P.transpose(2, 0, 1))
        p = np.ascontiguousarray((f @ p @ f.transpose(0, 2, 1)).transpose(1, 2, 0))
        p[_DIAG, _DIAG] += self._q
        if mask is None:
            self.x[:5] = mean
            self.P = p
        else:
            self.x[:5] = np.where(mask, mean, rows)
            self.P = np.where(mask, p, self.P)

    def update(self, slots: list[SampleSlot]) -> None:
        """Gate every delivered sample at the prior, then fuse the accepted ones."""
        x_prior = self.x  # x stays the prior until the end: the rows update dx
        gated = [self._gate_slot(slot, x_prior) for slot in slots]
        self.last_gating = gated
        nis = np.zeros(self.x.shape[1])
        dof = np.zeros(self.x.shape[1], dtype=np.int64)
        dx = np.zeros_like(x_prior)
        for slot, (resid, accepted) in zip(slots, gated, strict=True):
            if not accepted.any():
                continue
            weight = accepted.astype(float)
            for axis, row in enumerate(self._rows[slot.sensor]):
                e = resid[axis] - _apply(row, dx)
                nis += self._fuse(row, e, self._noise_var[slot.sensor], weight, dx)
            dof += len(resid) * accepted
        fused = dof > 0
        self.x = x_prior + dx
        self.x[2] = np.where(fused, wrap_angle(self.x[2]), self.x[2])
        self.nis = np.where(fused, nis, np.nan)
        self.nis_dof = dof

    def _gate_slot(self, slot: SampleSlot, x_prior) -> tuple[np.ndarray, np.ndarray]:
        """Prior residuals (dim, B) of one slot and which robots accept it; counts the
        rejections and keeps each sensor's streak (as ``SSMREKF.update``)."""
        rows = self._rows[slot.sensor]
        resid = np.array([z - _apply(row, x_prior) for z, row in zip(slot.z, rows, strict=True)])
        if slot.sensor == _HEADING:
            resid = wrap_angle(resid)
        d2 = _mahalanobis2(rows, resid, self.P, self._noise_var[slot.sensor])
        outside = slot.delivered & (d2 > CHI2_99[len(rows)])
        if not self._all_gated:
            outside &= self._gate
        streak = self._streak[slot.sensor]
        tolerated = outside & (streak < self._max_rejections)
        accepted = slot.delivered ^ tolerated
        self._streak[slot.sensor] = np.where(accepted, 0, streak + tolerated)
        self.rejected += tolerated
        return resid, accepted

    def _fuse(self, row, e, r, weight, dx) -> np.ndarray:
        """One scalar row into dx (the update of x) and P for the robots of weight 1 (0 for
        the others); returns e^2 / s (0 where the weight is 0). e is finite everywhere."""
        ph = _apply(row, self.P)  # P h^T, (6, B)
        inv_s = weight / (_apply(row, ph) + r)
        gain = ph * inv_s
        dx += gain * e
        np.multiply(ph[:, None, :], gain[None, :, :], out=self._outer)
        self.P -= self._outer
        return e * e * inv_s


def _apply(row, rows):
    """h . v along the first axis of ``rows`` for a sparse row h: (index, coefficient)
    pairs, a coefficient of None standing for 1."""
    out = None
    for index, coefficient in row:
        term = rows[index] if coefficient is None else coefficient * rows[index]
        out = term if out is None else out + term
    return out


def _mahalanobis2(rows, resid, p, r) -> np.ndarray:
    """y^T S^-1 y per robot, S = H P H^T + R of a 1- or 2-row sensor (:func:`mahalanobis2`)."""
    ph = [_apply(row, p) for row in rows]
    s = [[_apply(row_b, ph_a) for row_b in rows] for ph_a in ph]
    for axis in range(len(rows)):
        s[axis][axis] = s[axis][axis] + r
    return mahalanobis2(resid, s)
