"""The safety and constraint metrics, each against an independent computation: explicit
loops over the samples, constructed traces with closed-form answers, and the
Rockafellar-Uryasev form of the CVaR."""

import math

import numpy as np
import pytest

from analysis.metrics import (
    INPUT_LIMIT_TOLERANCE,
    METRIC_COLUMNS,
    SAFETY_METRICS,
    compute_metrics,
    cvar,
    failure,
    input_limit_fraction,
    lateral_error,
    safety_metrics,
    time_fraction,
)
from analysis.trace import TRACE_COLUMNS, Trace
from plant.params import InputLimits
from scenarios.mine_map import MineMap, Tunnel, clearance_margin_fraction, clearance_scorer


def make_trace(t, **overrides) -> Trace:
    """A trace at rest on the origin with a zero reference, columns overridden."""
    columns = {name: np.zeros(len(t)) for name in TRACE_COLUMNS}
    columns.update(t=np.asarray(t, dtype=float), **overrides)
    return Trace(**columns, controller="pi", scenario="line", seed=0)


def interval(t, k) -> float:
    """Sample k's interval by hand: until the next sample, the last one repeating."""
    return t[k + 1] - t[k] if k + 1 < len(t) else t[-1] - t[-2]


def fraction_by_loop(t, holds, window) -> float:
    inside = sum(interval(t, k) for k in range(len(t)) if window[k])
    return sum(interval(t, k) for k in range(len(t)) if window[k] and holds[k]) / inside


@pytest.fixture
def uneven_times():
    """40 s of samples at irregular intervals, 0.05 to 0.25 s."""
    return np.cumsum(np.random.default_rng(4).uniform(0.05, 0.25, size=300))


# --- input limits -----------------------------------------------------------------


def test_input_limit_fraction_against_a_loop(uneven_times):
    t = uneven_times
    rng = np.random.default_rng(5)
    limits = InputLimits()
    u_v = rng.uniform(-1.0, 1.0, t.size) * limits.v_max
    u_omega = rng.uniform(-1.0, 1.0, t.size) * limits.omega_max
    u_v[::7] = limits.v_max  # saturated
    u_omega[::11] = -limits.omega_max  # saturated the other way
    u_v[3::13] = -(limits.v_max - 0.5 * INPUT_LIMIT_TOLERANCE)  # a solver hair inside
    u_omega[5::17] = limits.omega_max - 2 * INPUT_LIMIT_TOLERANCE  # clearly inside
    pinned = [
        abs(u_v[k]) >= limits.v_max - INPUT_LIMIT_TOLERANCE
        or abs(u_omega[k]) >= limits.omega_max - INPUT_LIMIT_TOLERANCE
        for k in range(t.size)
    ]
    want = fraction_by_loop(t, pinned, [True] * t.size)
    assert 0.1 < want < 0.5
    assert input_limit_fraction(t, u_v, u_omega) == pytest.approx(want, rel=1e-12)
    trace = make_trace(t, u_v=u_v, u_omega=u_omega)
    assert compute_metrics(trace)["input_limit_frac"] == pytest.approx(want, rel=1e-12)


def test_input_limit_fraction_uses_the_limits_given():
    t = np.arange(100) * 0.1
    u_v = np.where(t < 4.0, 0.5, 0.2)  # at a 0.5-m/s limit for 4 of the 10 s
    assert input_limit_fraction(t, u_v, np.zeros(100)) == 0.0  # default limit 1 m/s
    slow = InputLimits(v_max=0.5)
    assert input_limit_fraction(t, u_v, np.zeros(100), slow) == pytest.approx(0.4)
    row = compute_metrics(make_trace(t, u_v=u_v), settle_time=0.0, limits=slow)
    assert row["input_limit_frac"] == pytest.approx(0.4)


# --- lateral error and corridor -----------------------------------------------------


def test_lateral_error_of_a_straight_reference_with_a_known_offset():
    """A straight reference at heading psi_r; the robot 0.4 m behind it and 0.15 m to its
    right: the cross-track error is 0.15 m exactly, whatever the along-track lag."""
    psi_r, lag, right = 0.7, 0.4, 0.15
    t = np.arange(300) * 0.1
    s = 0.3 * t  # distance along the line
    tangent, left = (
        np.array([np.cos(psi_r), np.sin(psi_r)]),
        np.array([-np.sin(psi_r), np.cos(psi_r)]),
    )
    ref = np.outer(s, tangent)
    robot = ref - lag * tangent - right * left
    e_n = lateral_error(robot[:, 0], robot[:, 1], ref[:, 0], ref[:, 1], np.full(t.size, psi_r))
    np.testing.assert_allclose(e_n, right, atol=1e-12)  # reference to the robot's left: > 0
    (x, y), (x_ref, y_ref) = robot.T, ref.T
    trace = make_trace(t, x=x, y=y, x_ref=x_ref, y_ref=y_ref, psi_ref=np.full(t.size, psi_r))
    row = compute_metrics(trace)
    assert row["lat_max"] == pytest.approx(right, rel=1e-12)
    assert row["pos_max"] == pytest.approx(math.hypot(lag, right), rel=1e-12)
    # 0.427 m of position error, all the time: outside the 0.2-m corridor throughout
    assert row["corridor_frac"] == 1.0


def test_lat_max_ignores_the_transient():
    t = np.arange(300) * 0.1
    y = np.where(t < 10.0, 2.0, 0.05)  # 2 m to the side before the settle time
    y[t >= 20.0] = -0.08
    row = compute_metrics(make_trace(t, y=y))
    assert row["lat_max"] == pytest.approx(0.08)


def test_corridor_fraction_of_an_error_ramp_against_a_loop(uneven_times):
    t = uneven_times
    x = 0.01 * t  # error ramp 0.01 m/s: above 0.2 m from 20 s on
    got = compute_metrics(make_trace(t, x=x), settle_time=10.0)["corridor_frac"]
    want = fraction_by_loop(t, x > 0.2, t >= 10.0)
    assert got == pytest.approx(want, rel=1e-12)
    # the closed form to within one sample interval: (T - 20) / (T - 10), T the run's end
    T = t[-1] + interval(t, t.size - 1)
    assert got == pytest.approx((T - 20.0) / (T - 10.0), abs=0.25 / (T - 10.0))


def test_time_fraction_is_weighted_by_intervals():
    t = np.array([0.0, 1.0, 4.0, 5.0])  # intervals 1, 3, 1, 1 (the last repeated)
    assert time_fraction(t, [False, True, False, False]) == pytest.approx(3.0 / 6.0)
    assert time_fraction(t, [True, True, False, True], [False, True, True, True]) == (
        pytest.approx(4.0 / 5.0)
    )


# --- failure ------------------------------------------------------------------------


def test_a_ramp_crossing_half_a_metre_fails_at_the_first_sample_above():
    t = np.arange(200) * 0.1
    e = 0.5 + 0.2 * (t - 4.95)  # crosses 0.5 m at 4.95 s, between samples, and stays
    assert failure(t, e) == {"failed": 1, "failure_time": pytest.approx(5.0)}
    row = compute_metrics(make_trace(t, x=e))
    assert (row["failed"], row["failure_time"]) == (1, pytest.approx(5.0))


def test_no_failure_gives_nan_time():
    t = np.arange(200) * 0.1
    got = failure(t, np.full(200, 0.49))
    assert got["failed"] == 0 and math.isnan(got["failure_time"])


@pytest.mark.parametrize("samples, failed", [(20, 1), (19, 0)])
def test_an_excursion_of_exactly_two_seconds_fails(samples, failed):
    t = np.arange(200) * 0.1
    e = np.zeros(200)
    e[30 : 30 + samples] = 0.8  # from 3 s for samples * 0.1 s
    got = failure(t, e)
    assert got["failed"] == failed
    assert got["failure_time"] == pytest.approx(3.0) if failed else math.isnan(got["failure_time"])


def excursions_by_loop(t, e, threshold=0.5, duration=2.0):
    """Start and length of every excursion above ``threshold``, walking the samples."""
    found, start, length = [], None, 0.0
    for k in range(len(t)):
        if e[k] > threshold:
            start, length = (t[k], 0.0) if start is None else (start, length)
            length += interval(t, k)
        elif start is not None:
            found.append((start, length))
            start = None
    if start is not None:
        found.append((start, length))
    return [s for s, n in found if n >= duration - 1e-9]


def test_failure_against_a_loop_on_uneven_samples(uneven_times):
    t = uneven_times
    rng = np.random.default_rng(6)
    for _ in range(30):
        e = np.repeat(rng.uniform(0.0, 1.0, 30), 10)  # ten-sample plateaus, ~1.5 s each
        lasting = excursions_by_loop(t, e)
        got = failure(t, e)
        assert got["failed"] == int(bool(lasting))
        if lasting:
            assert got["failure_time"] == lasting[0]
        else:
            assert math.isnan(got["failure_time"])


def test_an_excursion_at_the_end_counts_the_last_interval():
    t = np.arange(100) * 0.1
    e = np.where(t >= 8.0, 1.0, 0.0)  # 20 samples above: 8.0 .. 9.9 s, the last for 0.1 s
    assert failure(t, e)["failed"] == 1


# --- CVaR ---------------------------------------------------------------------------


def cvar_rockafellar_uryasev(x, w, level=0.95):
    """min_z z + E[(x - z)+] / (1 - level), the minimum taken over the samples' values
    (where a piecewise-linear convex function of z has its minimum)."""
    w = np.asarray(w) / np.sum(w)
    return min(z + np.sum(w * np.maximum(x - z, 0.0)) / (1.0 - level) for z in x)


def test_cvar_of_equal_weights_is_the_mean_of_the_worst_five_percent():
    x = np.random.default_rng(7).permutation(np.arange(1.0, 101.0))  # 1..100
    assert cvar(x, np.ones(100)) == pytest.approx(np.mean([96, 97, 98, 99, 100]))


def test_cvar_against_rockafellar_uryasev(uneven_times):
    rng = np.random.default_rng(8)
    for _ in range(20):
        x = rng.lognormal(size=uneven_times.size)
        w = np.append(np.diff(uneven_times), uneven_times[-1] - uneven_times[-2])
        assert cvar(x, w) == pytest.approx(cvar_rockafellar_uryasev(x, w), rel=1e-12)


def test_pos_cvar95_is_time_weighted_after_the_settle_time(uneven_times):
    t = uneven_times
    rng = np.random.default_rng(9)
    x = rng.uniform(0.0, 0.3, t.size)
    x[t < 10.0] = 5.0  # the transient is left out
    row = compute_metrics(make_trace(t, x=x))
    kept = t >= 10.0
    w = np.array([interval(t, k) for k in range(t.size)])[kept]
    assert row["pos_cvar95"] == pytest.approx(cvar_rockafellar_uryasev(x[kept], w), rel=1e-12)
    assert row["pos_rmse"] < row["pos_cvar95"] <= row["pos_max"]


# --- the row, edge cases -------------------------------------------------------------


def test_the_safety_metrics_follow_the_standard_ones_in_every_row():
    t = np.arange(201) * 0.1
    row = compute_metrics(make_trace(t, x_ref=np.full(201, 0.3)))
    assert METRIC_COLUMNS[-len(SAFETY_METRICS) :] == SAFETY_METRICS
    assert tuple(row) == METRIC_COLUMNS
    assert row["corridor_frac"] == 1.0 and row["pos_cvar95"] == pytest.approx(0.3)
    assert row["failed"] == 0 and row["input_limit_frac"] == 0.0


def test_nothing_after_the_settle_time_is_an_error_naming_it():
    trace = make_trace(np.arange(50) * 0.1)  # ends at 4.9 s
    with pytest.raises(ValueError, match="settle_time=10.0"):
        safety_metrics(trace)
    with pytest.raises(ValueError, match="lower settle_time"):
        compute_metrics(trace)


# --- the mine's clearance margin -----------------------------------------------------


def test_clearance_margin_fraction_in_a_straight_tunnel(uneven_times):
    """A 4-m-wide tunnel along y = 0: the centre's clearance is 2 - |y|, below 0.3 m where
    |y| > 1.7 m."""
    mine = MineMap([Tunnel("drive", 4.0, np.array([[-100.0, 0.0], [100.0, 0.0]]))], {}, [])
    t = uneven_times
    y = 1.9 * np.sin(0.5 * t)
    xy = np.column_stack([np.zeros_like(y), y])
    want = fraction_by_loop(t, 2.0 - np.abs(y) < 0.3, [True] * t.size)
    assert 0.1 < want < 0.6
    assert clearance_margin_fraction(t, xy, mine) == pytest.approx(want, rel=1e-12)
    extra = clearance_scorer(mine)(make_trace(t, y=y))
    assert list(extra) == ["min_clearance", "wall_contacts", "clearance_margin_frac"]
    assert extra["clearance_margin_frac"] == pytest.approx(want, rel=1e-12)
