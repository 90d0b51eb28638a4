"""Tracking metrics of Tables 4-6 of Alcayaga et al. 2025 as pure functions of sampled signals.

Errors are taken on the *true* state (not the EKF estimate), reference minus actual:

* position error  e_p = ||(x_ref - x, y_ref - y)||_2  (m)
* orientation error e_psi = wrap(psi_ref - psi) in (-pi, pi]  (rad)
* speed error     e_v = v_ref - v  (m/s)

Integral criteria (IAE, ISE, ITAE, ITSE) are left Riemann sums over the control samples;
see :func:`integral_errors` for the SI definition (canonical) and the "paper units" that
the paper's published numbers fit.

Safety and constraint metrics (:func:`safety_metrics`) say how close a run came to what a
user cannot accept: inputs pinned at their limits, a lateral or corridor excursion, a
lasting loss of the path, the mean of the worst errors.
"""

from __future__ import annotations

import numpy as np

from analysis.trace import Trace
from plant.angles import wrap_angle
from plant.params import InputLimits

INTEGRAL_CRITERIA = ("iae", "ise", "itae", "itse")
TRACKING_METRICS: tuple[str, ...] = (
    *(f"{error}_{criterion}" for error in ("pos", "psi", "v") for criterion in INTEGRAL_CRITERIA),
    *("tv_v", "tv_omega", "tvu", "pos_rmse", "pos_max"),
)
"""The tracking criteria: the columns of Alcayaga et al. 2025, Tables 4-6 (IAE, ISE, ITAE,
ITSE of the position, heading and speed errors; total variation of the inputs) plus our
settled position RMSE and maximum. Deterministic for a seed, so they are what regression
tests compare."""
SAFETY_METRICS: tuple[str, ...] = (
    *("input_limit_frac", "lat_max", "corridor_frac", "failed", "failure_time", "pos_cvar95"),
)
"""The safety and constraint metrics of :func:`safety_metrics`."""
METRIC_COLUMNS: tuple[str, ...] = (
    *("controller", "scenario", "seed"),
    *TRACKING_METRICS,
    *("step_ms_median", "step_ms_p95", "solver_failures"),
    *SAFETY_METRICS,
)
"""Keys of :func:`compute_metrics`, in order; callers may append extra metrics after them."""

DEFAULT_SETTLE_TIME = 10.0
"""Start (s) of the window of the settled metrics (pos_rmse, pos_max, lat_max,
corridor_frac, pos_cvar95); our default, the paper gives none."""
INPUT_LIMIT_TOLERANCE = 1e-3
"""eps (m/s for u_v, rad/s for u_omega): an input within eps of its bound counts as at the
limit, since an optimiser leaves an active bound a solver tolerance inside it."""
CORRIDOR_HALF_WIDTH = 0.2
"""Half-width (m) of the corridor around the reference of ``corridor_frac``."""
FAILURE_ERROR = 0.5
"""Position error (m) above which a lasting excursion counts as a failure."""
FAILURE_DURATION = 2.0
"""How long (s) the error must stay above :data:`FAILURE_ERROR` to count as a failure."""
CVAR_LEVEL = 0.95
"""Level alpha of ``pos_cvar95``: the mean of the worst 1 - alpha = 5 % of the error."""
_TIME_ROUNDING = 1e-9
"""Slack (s) on the failure duration: sample times are sums of float periods, so an
excursion of exactly 2 s may add up to 2 s - 1e-15."""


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


def settled(t, settle_time: float = DEFAULT_SETTLE_TIME) -> np.ndarray:
    """Boolean mask of the samples at t_k >= ``settle_time`` (s), the window of the settled
    metrics.

    Raises
    ------
    ValueError
        If no sample has t >= settle_time.
    """
    t = np.asarray(t, dtype=float)
    mask = t >= settle_time
    if not np.any(mask):
        raise ValueError(
            f"no samples at t >= settle_time={settle_time} s (run ends at t={t.max()} s); "
            "lower settle_time"
        )
    return mask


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
    kept = np.asarray(e_p, dtype=float)[settled(t, settle_time)]
    return {"pos_rmse": float(np.sqrt(np.mean(kept**2))), "pos_max": float(np.max(kept))}


def step_time_stats(step_ms) -> dict:
    """Median and 95th percentile (linear interpolation) of the controller's per-step
    compute time (ms): ``{"step_ms_median", "step_ms_p95"}``."""
    step_ms = np.asarray(step_ms, dtype=float)
    return {
        "step_ms_median": float(np.median(step_ms)),
        "step_ms_p95": float(np.percentile(step_ms, 95.0)),
    }


def time_fraction(t, condition, window=None) -> float:
    """Fraction of the time a condition holds, weighted by the sample intervals::

        frac = sum_{k in W} dt_k [condition_k] / sum_{k in W} dt_k      (dimensionless)

    with dt_k from :func:`sample_intervals` (sample k holds until t_{k+1}, as in the
    integral criteria) and W the samples of the boolean ``window`` (default: all)."""
    dt = sample_intervals(t)
    condition = np.asarray(condition, dtype=bool)
    window = np.ones_like(condition) if window is None else np.asarray(window, dtype=bool)
    return float(np.sum(dt[window & condition]) / np.sum(dt[window]))


def input_limit_fraction(
    t, u_v, u_omega, limits: InputLimits | None = None, eps: float = INPUT_LIMIT_TOLERANCE
) -> float:
    """``input_limit_frac``: time fraction of the whole run with either input at its limit,
    ``|u_v| >= v_max - eps`` or ``|u_omega| >= omega_max - eps`` (:func:`time_fraction`;
    eps in m/s and rad/s, :data:`INPUT_LIMIT_TOLERANCE`; limits default to the plant's)."""
    limits = limits or InputLimits()
    pinned = (np.abs(u_v) >= limits.v_max - eps) | (np.abs(u_omega) >= limits.omega_max - eps)
    return time_fraction(t, pinned)


def lateral_error(x, y, x_ref, y_ref, psi_ref) -> np.ndarray:
    """Cross-track error (m): the position error projected on the reference's left normal
    n = (-sin psi_r, cos psi_r)::

        e_n = -(x_ref - x) sin psi_r + (y_ref - y) cos psi_r

    positive when the reference lies to the left of the robot, seen along psi_r."""
    return -np.subtract(x_ref, x) * np.sin(psi_ref) + np.subtract(y_ref, y) * np.cos(psi_ref)


def failure(t, e_p, threshold: float = FAILURE_ERROR, duration: float = FAILURE_DURATION) -> dict:
    """Whether the position error ever stays above ``threshold`` (m) for ``duration`` (s).

    An excursion is a maximal run of consecutive samples with e_p,k > threshold; it lasts
    the sum of its samples' intervals dt_k (:func:`sample_intervals`). ``failed`` is 1 if
    some excursion lasts at least ``duration`` (1e-9 s of slack for float time stamps), else
    0; ``failure_time`` (s) is the start t_k of the first such excursion, NaN if none.
    """
    above = np.concatenate([[False], np.asarray(e_p, dtype=float) > threshold, [False]])
    starts = np.flatnonzero(above[1:] & ~above[:-1])  # first sample of each excursion
    ends = np.flatnonzero(above[:-1] & ~above[1:])  # one past its last sample
    elapsed = np.concatenate([[0.0], np.cumsum(sample_intervals(t))])
    lasting = starts[elapsed[ends] - elapsed[starts] >= duration - _TIME_ROUNDING]
    if lasting.size == 0:
        return {"failed": 0, "failure_time": float("nan")}
    return {"failed": 1, "failure_time": float(np.asarray(t, dtype=float)[lasting[0]])}


def cvar(values, weights, level: float = CVAR_LEVEL) -> float:
    """Conditional value at risk: the mean of the worst (largest) 1 - alpha of ``values``
    under the sample weights ``weights`` (any positive scale, normalised here).

    The values are sorted from the largest down and taken with their weights w_k until the
    tail mass 1 - alpha is filled, the sample at the boundary with the fraction that fills
    it::

        CVaR_alpha = (1 / (1 - alpha)) sum_k min(w_k, max(0, (1 - alpha) - W_{k-1})) x_(k)

    with x_(1) >= x_(2) >= ... and W_k the weights summed up to x_(k): the exact upper-tail
    mean of the weighted empirical distribution (equal to Rockafellar and Uryasev's
    min_z z + E[(x - z)+] / (1 - alpha)). With equal weights and N (1 - alpha) whole, the
    plain mean of the N (1 - alpha) largest values."""
    x, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    order = np.argsort(x)[::-1]
    x, w = x[order], w[order] / np.sum(w)
    tail = 1.0 - level
    before = np.cumsum(w) - w
    taken = np.minimum(w, np.clip(tail - before, 0.0, None))
    return float(np.sum(taken * x) / tail)


def safety_metrics(
    trace: Trace,
    settle_time: float = DEFAULT_SETTLE_TIME,
    limits: InputLimits | None = None,
) -> dict:
    """Safety and constraint metrics of one run (:data:`SAFETY_METRICS`), on the true state.

    ::

        input_limit_frac = time fraction at an input limit, whole run
        lat_max          = max_{t_k >= T_s} |e_n,k|                    (m)
        corridor_frac    = time fraction with e_p > 0.2 m, t >= T_s
        failed           = 1 if e_p > 0.5 m for >= 2 s in a row, else 0
        failure_time     = start of that first excursion (s; NaN if none)
        pos_cvar95       = mean of the worst 5 % of e_p, t >= T_s       (m)

    (:func:`input_limit_fraction`, :func:`lateral_error`, :func:`time_fraction`,
    :func:`failure`, :func:`cvar`.)
    The time fractions and the CVaR weigh each sample by its interval dt_k
    (:func:`sample_intervals`), as the integral criteria do; the thresholds are
    :data:`CORRIDOR_HALF_WIDTH`, :data:`FAILURE_ERROR`, :data:`FAILURE_DURATION` and
    :data:`CVAR_LEVEL`. Raises ValueError if no sample has t >= settle_time.
    """
    e_p = tracking_errors(trace)["pos"]
    window = settled(trace.t, settle_time)
    e_n = lateral_error(trace.x, trace.y, trace.x_ref, trace.y_ref, trace.psi_ref)
    return {
        "input_limit_frac": input_limit_fraction(trace.t, trace.u_v, trace.u_omega, limits),
        "lat_max": float(np.max(np.abs(e_n[window]))),
        "corridor_frac": time_fraction(trace.t, e_p > CORRIDOR_HALF_WIDTH, window),
        **failure(trace.t, e_p),
        "pos_cvar95": cvar(e_p[window], sample_intervals(trace.t)[window]),
    }


def compute_metrics(
    trace: Trace,
    settle_time: float = DEFAULT_SETTLE_TIME,
    paper_units: bool = False,
    extra: dict | None = None,
    limits: InputLimits | None = None,
) -> dict:
    """All metrics of one run, keyed by :data:`METRIC_COLUMNS` in that order.

    Parameters
    ----------
    trace : Trace
        The run; errors use its true state.
    settle_time : float
        Start (s) of the window of the settled metrics (pos_rmse, pos_max, lat_max,
        corridor_frac, pos_cvar95).
    paper_units : bool
        Report the integral criteria in the paper's units (see :func:`integral_errors`),
        with the orientation and speed IAE as |sum of signed errors|, as the paper's
        tables suggest. Position IAE stays a sum of magnitudes.
    extra : dict, optional
        Further metrics (e.g. ``min_clearance`` in m, ``wall_contacts``) appended after the
        standard keys; they may not reuse a standard key.
    limits : InputLimits, optional
        The plant's input limits, for ``input_limit_frac`` (default: the plant's default).

    Returns
    -------
    dict
        ``controller, scenario, seed``, the integral criteria ``{pos,psi,v}_{iae,ise,itae,
        itse}``, ``tv_v, tv_omega, tvu``, ``pos_rmse, pos_max`` (m), ``step_ms_median,
        step_ms_p95`` (ms), ``solver_failures``, the safety metrics of
        :func:`safety_metrics`, then ``extra``.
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
    row.update(safety_metrics(trace, settle_time, limits))
    return merge_extra(row, extra or {})


def merge_extra(row: dict, extra: dict) -> dict:
    """Return ``row`` followed by ``extra``; raises if an extra key is already in ``row``."""
    clash = sorted(set(row) & set(extra))
    if clash:
        raise ValueError(f"extra metrics reuse existing keys: {clash}")
    return {**row, **extra}
