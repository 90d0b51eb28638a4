"""Metrics on signals with closed-form answers, and the Trace contract."""

import numpy as np
import pytest

from analysis.metrics import (
    METRIC_COLUMNS,
    compute_metrics,
    integral_errors,
    orientation_error,
    position_error,
    sample_intervals,
    settled_position_error,
    step_time_stats,
    total_variation,
)
from analysis.trace import TRACE_COLUMNS, Trace, TraceRecorder


def make_trace(n=201, dt=0.1, **overrides):
    """A trace at rest on the origin with a zero reference, with columns overridden."""
    t = np.arange(n) * dt
    columns = {name: np.zeros(n) for name in TRACE_COLUMNS}
    columns["t"] = t
    columns.update(overrides)
    return Trace(**columns, controller="pi", scenario="circle", seed=3)


# --- errors ---------------------------------------------------------------------------


def test_orientation_error_wraps_across_pi():
    # reference just past +pi, robot just below -pi: the true gap is 0.2 rad, not 2pi - 0.2
    e = orientation_error(psi=-np.pi + 0.1, psi_ref=np.pi - 0.1)
    assert e == pytest.approx(-0.2)
    e = orientation_error(psi=np.pi - 0.1, psi_ref=-np.pi + 0.1)
    assert e == pytest.approx(0.2)


def test_position_error_is_euclidean():
    assert position_error(1.0, 2.0, 4.0, 6.0) == pytest.approx(5.0)


def test_errors_use_true_state_not_estimate():
    n = 201
    trace = make_trace(n, x_hat=np.full(n, 9.0), psi_hat=np.full(n, 1.0), v_hat=np.ones(n))
    row = compute_metrics(trace)
    assert row["pos_iae"] == 0.0 and row["psi_iae"] == 0.0 and row["v_iae"] == 0.0


# --- integral criteria ----------------------------------------------------------------


@pytest.mark.parametrize("c", [0.5, -2.0])
def test_constant_error_exact_discrete_sums(c):
    dt, n = 0.1, 100  # T = n dt = 10 s
    t = np.arange(n) * dt
    T = n * dt
    got = integral_errors(t, np.full(n, c))
    assert got["iae"] == pytest.approx(abs(c) * T, rel=1e-12)
    assert got["ise"] == pytest.approx(c**2 * T, rel=1e-12)
    # left Riemann: sum_k k dt * dt = dt^2 n(n-1)/2 = T^2/2 - T dt/2
    assert got["itae"] == pytest.approx(abs(c) * dt**2 * n * (n - 1) / 2, rel=1e-12)
    assert got["itse"] == pytest.approx(c**2 * dt**2 * n * (n - 1) / 2, rel=1e-12)


def test_constant_error_itae_converges_to_integral():
    c, T = 1.5, 10.0
    gaps = []
    for n in (100, 1000, 10000):
        t = np.arange(n) * (T / n)
        gaps.append(abs(integral_errors(t, np.full(n, c))["itae"] - c * T**2 / 2))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] == pytest.approx(c * T * (T / 10000) / 2, rel=1e-9)  # error = c T dt / 2


def test_ramp_error_against_closed_form():
    # e = a t on [0, T): IAE -> a T^2/2, ISE -> a^2 T^3/3, ITAE -> a T^3/3, ITSE -> a^2 T^4/4
    a, T, n = 0.3, 5.0, 20000
    t = np.arange(n) * (T / n)
    got = integral_errors(t, a * t)
    assert got["iae"] == pytest.approx(a * T**2 / 2, rel=1e-3)
    assert got["ise"] == pytest.approx(a**2 * T**3 / 3, rel=1e-3)
    assert got["itae"] == pytest.approx(a * T**3 / 3, rel=1e-3)
    assert got["itse"] == pytest.approx(a**2 * T**4 / 4, rel=1e-3)
    k = np.arange(n)
    dt = T / n
    assert got["iae"] == pytest.approx(a * dt**2 * np.sum(k), rel=1e-12)


def test_nonuniform_sampling_uses_left_intervals():
    t = np.array([0.0, 1.0, 3.0])
    e = np.array([1.0, 2.0, 4.0])
    np.testing.assert_array_equal(sample_intervals(t), [1.0, 2.0, 2.0])
    got = integral_errors(t, e)
    assert got["iae"] == pytest.approx(1 * 1 + 2 * 2 + 4 * 2)
    assert got["itae"] == pytest.approx(0 + 1 * 2 * 2 + 3 * 4 * 2)


def test_paper_units_factors():
    dt, n = 0.1, 300
    t = np.arange(n) * dt
    e = np.random.default_rng(0).normal(size=n)
    si = integral_errors(t, e)
    paper = integral_errors(t, e, paper_units=True)
    assert paper["iae"] == pytest.approx(si["iae"] / dt, rel=1e-12)
    assert paper["ise"] == pytest.approx(si["ise"] / dt, rel=1e-12)
    assert paper["itae"] == pytest.approx(si["itae"] / dt**2, rel=1e-12)
    assert paper["itse"] == pytest.approx(si["itse"] / dt**2, rel=1e-12)


def test_signed_iae_is_abs_of_signed_sum():
    e = np.array([1.0, -3.0, 0.5])
    got = integral_errors(np.arange(3.0), e, paper_units=True, signed_iae=True)
    assert got["iae"] == pytest.approx(1.5)
    assert got["ise"] == pytest.approx(1 + 9 + 0.25)


def test_compute_metrics_paper_units_signs_only_psi_and_v_iae():
    n = 200
    alternating = np.where(np.arange(n) % 2 == 0, 0.1, -0.1)
    trace = make_trace(n, x_ref=alternating, psi_ref=alternating, v_ref=alternating)
    paper = compute_metrics(trace, paper_units=True)
    assert paper["pos_iae"] == pytest.approx(0.1 * n)  # |x_ref| summed, not signed
    assert paper["psi_iae"] == pytest.approx(0.0, abs=1e-12)
    assert paper["v_iae"] == pytest.approx(0.0, abs=1e-12)
    si = compute_metrics(trace)
    assert si["psi_iae"] == pytest.approx(0.1 * n * 0.1)


def test_integral_errors_length_mismatch():
    with pytest.raises(ValueError, match="samples"):
        integral_errors(np.arange(5.0), np.zeros(4))


# --- control effort -------------------------------------------------------------------


def test_total_variation_of_staircase():
    u_v = np.array([0.0, 0.5, 0.5, 1.0, 0.2])  # steps 0.5, 0, 0.5, -0.8
    u_omega = np.array([0.0, 0.0, -1.0, -1.0, 0.0])  # steps 0, -1, 0, 1
    got = total_variation(u_v, u_omega)
    assert got["tv_v"] == pytest.approx(1.8)
    assert got["tv_omega"] == pytest.approx(2.0)
    assert got["tvu"] == pytest.approx(0.5 + 1.0 + 0.5 + np.hypot(0.8, 1.0))


def test_tvu_bounds_on_random_signals():
    rng = np.random.default_rng(1)
    for _ in range(20):
        u_v, u_omega = rng.normal(size=(2, 50))
        got = total_variation(u_v, u_omega)
        lower = np.hypot(got["tv_v"], got["tv_omega"])
        assert lower - 1e-12 <= got["tvu"] <= got["tv_v"] + got["tv_omega"] + 1e-12


# --- settled error, timing ------------------------------------------------------------


def test_pos_rmse_excludes_transient():
    t = np.arange(200) * 0.1
    e = np.where(t < 10.0, 100.0, 0.0)
    e[t >= 15.0] = 2.0
    got = settled_position_error(t, e, settle_time=10.0)
    n_after = np.sum(t >= 10.0)
    assert got["pos_rmse"] == pytest.approx(np.sqrt(np.sum(t >= 15.0) * 4.0 / n_after))
    assert got["pos_max"] == pytest.approx(2.0)


def test_pos_rmse_without_samples_after_settle_raises():
    with pytest.raises(ValueError, match="settle_time"):
        settled_position_error(np.arange(10) * 0.1, np.zeros(10), settle_time=10.0)


def test_step_time_stats():
    got = step_time_stats(np.arange(1.0, 102.0))  # 1..101
    assert got["step_ms_median"] == pytest.approx(51.0)
    assert got["step_ms_p95"] == pytest.approx(96.0)


# --- compute_metrics ------------------------------------------------------------------


def test_compute_metrics_keys_order_and_extra():
    trace = make_trace(x_ref=np.full(201, 0.3))
    row = compute_metrics(trace, extra={"min_clearance": 0.4, "wall_contacts": 2})
    assert tuple(row)[: len(METRIC_COLUMNS)] == METRIC_COLUMNS
    assert list(row)[len(METRIC_COLUMNS) :] == ["min_clearance", "wall_contacts"]
    assert (row["controller"], row["scenario"], row["seed"]) == ("pi", "circle", 3)
    assert row["pos_iae"] == pytest.approx(0.3 * 20.1)
    assert row["pos_rmse"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="pos_iae"):
        compute_metrics(trace, extra={"pos_iae": 1.0})


# --- Trace ----------------------------------------------------------------------------


def test_trace_columns_order():
    assert TRACE_COLUMNS[:6] == ("t", "x", "y", "psi", "v", "omega")
    assert TRACE_COLUMNS[-3:] == ("u_v", "u_omega", "step_ms")
    assert len(TRACE_COLUMNS) == 19


def test_trace_mismatched_length_names_column():
    with pytest.raises(ValueError, match="'psi_ref'"):
        make_trace(psi_ref=np.zeros(7))
    with pytest.raises(ValueError, match="'slip'"):
        Trace(
            **{n: np.zeros(3) for n in TRACE_COLUMNS[1:]},
            t=np.arange(3.0),
            extra={"slip": np.zeros(2)},
        )


def test_trace_time_validation():
    with pytest.raises(ValueError, match="strictly increasing"):
        make_trace(3, t=np.array([0.0, 0.1, 0.1]))
    with pytest.raises(ValueError, match="finite"):
        make_trace(3, t=np.array([0.0, np.nan, 0.2]))


def test_trace_is_frozen_and_read_only():
    trace = make_trace(5)
    with pytest.raises(AttributeError):
        trace.x = np.ones(5)
    with pytest.raises(ValueError):
        trace.x[0] = 1.0


def test_trace_csv_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(2)
    n = 57
    columns = {name: rng.normal(size=n) * 10.0 ** rng.integers(-8, 8) for name in TRACE_COLUMNS}
    columns["t"] = np.cumsum(rng.uniform(0.01, 0.2, size=n))
    columns["step_ms"][3] = np.nan
    trace = Trace(
        **columns,
        controller="td3_lstm",
        scenario="mine, tunnel",
        seed=7,
        solver_failures=2,
        extra={"clearance": rng.uniform(size=n)},
    )
    back = Trace.from_csv(trace.to_csv(tmp_path / "run.csv"))
    header = [
        line for line in (tmp_path / "run.csv").read_text().splitlines() if not line.startswith("#")
    ][0]
    assert header.split(",") == [*TRACE_COLUMNS, "clearance"]
    for name in trace.column_names:
        np.testing.assert_array_equal(back.column(name), trace.column(name), err_msg=name)
        assert back.column(name).tobytes() == trace.column(name).tobytes(), name
    assert back.metadata() == trace.metadata()
    assert list(back.extra) == ["clearance"]


def test_recorder_builds_trace_with_extra_columns():
    rec = TraceRecorder(controller="smc", scenario="lemniscate", seed=1)
    for k in range(4):
        rec.append(**{name: float(k) for name in TRACE_COLUMNS}, slip=0.1 * k)
    trace = rec.build(solver_failures=1)
    assert len(trace) == len(rec) == 4
    np.testing.assert_array_equal(trace.u_omega, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(trace.extra["slip"], [0.0, 0.1, 0.2, 0.3])
    assert trace.metadata() == {
        "controller": "smc",
        "scenario": "lemniscate",
        "seed": 1,
        "solver_failures": 1,
    }


def test_recorder_rejects_missing_and_inconsistent_columns():
    rec = TraceRecorder()
    row = {name: 0.0 for name in TRACE_COLUMNS}
    with pytest.raises(ValueError, match="step_ms"):
        rec.append(**{k: v for k, v in row.items() if k != "step_ms"})
    rec.append(**row)
    with pytest.raises(ValueError, match="first step"):
        rec.append(**row, slip=0.0)
    with pytest.raises(ValueError, match="no steps"):
        TraceRecorder().build()
