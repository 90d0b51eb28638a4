"""Tracking metrics of Tables 4-6 of Alcayaga et al. 2025 as pure functions of sampled signals.

Errors are taken on the *true* state (not the EKF estimate), reference minus actual:

* position error  e_p = ||(x_ref - x, y_ref - y)||_2  (m)
* orientation error e_psi = wrap(psi_ref - psi) in (-pi, pi]  (rad)
* speed error     e_v = v_ref - v  (m/s)

Integral criteria (IAE, ISE, ITAE, ITSE) are left Riemann sums over the control samples;
see :func:`integral_errors` for the SI definition (canonical) and the "paper units" that
the paper's published numbers fit.
"""

from __future__ import annotations

import numpy as np

from analysis.trace import Trace
from plant.angles import wrap_angle

INTEGRAL_CRITERIA = ("iae", "ise", "itae", "itse")
TRACKING_METRICS: tuple[str, ...] = (
    *(f"{error}_{criterion}" for error in ("pos", "psi", "v") for criterion in INTEGRAL_CRITERIA),
    *("tv_v", "tv_omega", "tvu", "pos_rmse", "pos_max"),
)
"""The tracking criteria: the columns of Alcayaga et al. 2025, Tables 4-6 (IAE, ISE, ITAE,
ITSE of the position, heading and speed errors; total variation of the inputs) plus our
settled position RMSE and maximum. Deterministic for a seed, so they are what regression
tests compare."""
METRIC_COLUMNS: tuple[str, ...] = (
    *("controller", "scenario", "seed"),
    *TRACKING_METRICS,
    *("step_ms_median", "step_ms_p95", "solver_failures"),
)
"""Keys of :func:`compute_metrics`, in order; callers may append extra metrics after them."""

DEFAULT_SETTLE_TIME = 10.0
"""Start (s) of the window for pos_rmse and pos_max; our default, the paper gives none."""


def position_error(x, y, x_ref, y_ref) -> np.ndarray:
    """Euclidean position error e_p = sqrt((x_ref - x)^2 + (y_ref - y)^2) (m)."""
    return np.hypot(np.subtract(x_ref, x), np.subtract(y_ref, y))


def orientation_error(psi, psi_ref) -> np.ndarray:
    """Wrapped heading error e_psi = wrap(psi_ref - psi) in (-pi, pi] (rad)."""
    return wrap_angle(np.subtract(psi_ref, psi))


def speed_error(v, v_ref) -> np.ndarray:
    """Linear-speed error e_v = v_ref - v (m/s)."""
    return np.subtract(v_ref, v, dtype=float)


def tracking_errors(trace: Trace) -> dict[str, np.ndarray]:
    """Return the per-sample errors ``pos`` (m), ``psi`` (rad) and ``v`` (m/s) of a trace,
    computed from the true state."""
    return {
        "pos": position_error(trace.x, trace.y, trace.x_ref, trace.y_ref),
        "psi": orientation_error(trace.psi, trace.psi_ref),
        "v": speed_error(trace.v, trace.v_ref),
    }


def sample_intervals(t) -> np.ndarray:
    """Interval of each sample, dt_k = t_{k+1} - t_k, with the last interval repeated (s).

    Raises
    ------
    ValueError
        If fewer than two samples are given (no interval can be formed).
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        raise ValueError(f"need at least 2 samples to form intervals, got {t.size}")
    dt = np.diff(t)
    return np.append(dt, dt[-1])


def integral_errors(t, e, paper_units: bool = False, signed_iae: bool = False) -> dict:
    """Integral error criteria IAE, ISE, ITAE, ITSE of a sampled error signal.

    SI units (canonical, ``paper_units=False``), left Riemann sums over the control samples
    with dt_k = t_{k+1} - t_k and the last interval repeated::

        IAE  = sum_k |e_k| dt_k          [e]   s
        ISE  = sum_k e_k^2 dt_k          [e]^2 s
        ITAE = sum_k t_k |e_k| dt_k      [e]   s^2
        ITSE = sum_k t_k e_k^2 dt_k      [e]^2 s^2

    These converge to the integrals int |e| dt, ... as dt -> 0.

    Paper units (``paper_units=True``): the paper's Tables 4-6 fit plain sums over its
    0.1-s samples with time counted in samples, k = 0, 1, ..., N-1::

        IAE = sum_k |e_k|,  ISE = sum_k e_k^2,  ITAE = sum_k k |e_k|,  ITSE = sum_k k e_k^2

    so for uniform t_k = k dt, IAE_paper = IAE / dt and ITAE_paper = ITAE / dt^2. These
    sums are over the samples given, so pass a trace sampled at the paper's 0.1 s.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times (s), strictly increasing; only used in SI units.
    e : array_like, shape (N,)
        Error samples, in the error's unit [e].
    paper_units : bool
        Use the paper's sample-count sums instead of the SI Riemann sums.
    signed_iae : bool
        Replace IAE by |sum_k e_k w_k| (w_k = dt_k in SI, 1 in paper units): the absolute
        value of the signed sum, which the paper's orientation and speed IAE look like.

    Returns
    -------
    dict
        ``{"iae", "ise", "itae", "itse"}`` as floats.
    """
    e = np.asarray(e, dtype=float)
    if paper_units:
        weight, time = np.ones_like(e), np.arange(e.size, dtype=float)
    else:
        weight, time = sample_intervals(t), np.asarray(t, dtype=float)
    if weight.shape != e.shape:
        raise ValueError(f"t has {weight.size} samples but e has {e.size}")
    iae = abs(np.sum(e * weight)) if signed_iae else np.sum(np.abs(e) * weight)
    return {
        "iae": float(iae),
        "ise": float(np.sum(e**2 * weight)),
        "itae": float(np.sum(time * np.abs(e) * weight)),
        "itse": float(np.sum(time * e**2 * weight)),
    }


def total_variation(u_v, u_omega) -> dict:
    """Total variation of the applied commands (control effort).

    ::

        TV_v     = sum_k |u_v,k - u_v,k-1|                      (m/s)
        TV_omega = sum_k |u_omega,k - u_omega,k-1|              (rad/s)
        TVu      = sum_k ||(u_v,k - u_v,k-1, u_omega,k - u_omega,k-1)||_2

    TVu mixes m/s and rad/s as the paper does (physical units, no scaling); it always lies
    between sqrt(TV_v^2 + TV_omega^2) and TV_v + TV_omega.

    Returns
    -------
    dict
        ``{"tv_v", "tv_omega", "tvu"}`` as floats.
    """
    du_v = np.diff(np.asarray(u_v, dtype=float))
    du_omega = np.diff(np.asarray(u_omega, dtype=float))
    return {
        "tv_v": float(np.sum(np.abs(du_v))),
        "tv_omega": float(np.sum(np.abs(du_omega))),
        "tvu": float(np.sum(np.hypot(du_v, du_omega))),
    }


def settled_position_error(t, e_p, settle_time: float = DEFAULT_SETTLE_TIME) -> dict:
    """RMS and maximum position error after the transient.

    ::

        pos_rmse = sqrt(mean_{k: t_k >= T_s} e_p,k^2)   (m)
        pos_max  = max_{k: t_k >= T_s} e_p,k            (m)

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times (s).
    e_p : array_like, shape (N,)
        Position error (m).
    settle_time : float
        T_s (s); samples before it are ignored.

    Raises
    ------
    ValueError
        If no sample has t >= settle_time.
    """
    t = np.asarray(t, dtype=float)
    kept = np.asarray(e_p, dtype=float)[t >= settle_time]
    if kept.size == 0:
        raise ValueError(
            f"no samples at t >= settle_time={settle_time} s (run ends at t={t.max()} s); "
            "lower settle_time"
        )
    return {"pos_rmse": float(np.sqrt(np.mean(kept**2))), "pos_max": float(np.max(kept))}


def step_time_stats(step_ms) -> dict:
    """Median and 95th percentile (linear interpolation) of the controller's per-step
    compute time (ms): ``{"step_ms_median", "step_ms_p95"}``."""
    step_ms = np.asarray(step_ms, dtype=float)
    return {
        "step_ms_median": float(np.median(step_ms)),
        "step_ms_p95": float(np.percentile(step_ms, 95.0)),
    }


def compute_metrics(
    trace: Trace,
    settle_time: float = DEFAULT_SETTLE_TIME,
    paper_units: bool = False,
    extra: dict | None = None,
) -> dict:
    """All metrics of one run, keyed by :data:`METRIC_COLUMNS` in that order.

    Parameters
    ----------
    trace : Trace
        The run; errors use its true state.
    settle_time : float
        Start (s) of the pos_rmse / pos_max window.
    paper_units : bool
        Report the integral criteria in the paper's units (see :func:`integral_errors`),
        with the orientation and speed IAE as |sum of signed errors|, as the paper's
        tables suggest. Position IAE stays a sum of magnitudes.
    extra : dict, optional
        Further metrics (e.g. ``min_clearance`` in m, ``wall_contacts``) appended after the
        standard keys; they may not reuse a standard key.

    Returns
    -------
    dict
        ``controller, scenario, seed``, the integral criteria ``{pos,psi,v}_{iae,ise,itae,
        itse}``, ``tv_v, tv_omega, tvu``, ``pos_rmse, pos_max`` (m), ``step_ms_median,
        step_ms_p95`` (ms), ``solver_failures``, then ``extra``.
    """
    errors = tracking_errors(trace)
    row = {"controller": trace.controller, "scenario": trace.scenario, "seed": trace.seed}
    for name, e in errors.items():
        signed = paper_units and name in ("psi", "v")
        criteria = integral_errors(trace.t, e, paper_units=paper_units, signed_iae=signed)
        row.update({f"{name}_{key}": value for key, value in criteria.items()})
    row.update(total_variation(trace.u_v, trace.u_omega))
    row.update(settled_position_error(trace.t, errors["pos"], settle_time))
    row.update(step_time_stats(trace.step_ms))
    row["solver_failures"] = trace.solver_failures
    return merge_extra(row, extra or {})


def merge_extra(row: dict, extra: dict) -> dict:
    """Return ``row`` followed by ``extra``; raises if an extra key is already in ``row``."""
    clash = sorted(set(row) & set(extra))
    if clash:
        raise ValueError(f"extra metrics reuse existing keys: {clash}")
    return {**row, **extra}
