"""Plant: the model against CasADi and scipy, closed-form facts, terrain, sensors, EKF."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from plant import dynamics
from plant.angles import wrap_angle
from plant.ekf import EKFConfig
from plant.interface import Plant, PlantConfig
from plant.params import PARAMETER_SETS, ModelParams, parameter_set
from plant.sensors import SensorConfig, SensorSpec
from plant.terrain import PRESETS, Region, SlipPatch, Terrain, preset, wheel_slip

P = ModelParams()
RNG = np.random.default_rng(1234)


def random_states(n):
    lo = np.array([-5, -5, -np.pi, -1.0, -2.0])
    return lo + RNG.random((n, 5)) * (-2 * lo)


def random_inputs(n):
    return (RNG.random((n, 2)) - 0.5) * np.array([2.0, 4.0])


def random_slips(n):
    return RNG.random((n, 6)) * np.array([0.5, 0.5, 0.1, 0.3, 0.5, 0.5])


# --- the model from one definition -------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PARAMETER_SETS))
def test_numpy_and_casadi_rhs_agree(name):
    params = parameter_set(name)
    f = dynamics.casadi_rhs(params, with_slip=True)
    s, u, slip = random_states(50), random_inputs(50), random_slips(50)
    numeric = dynamics.rhs(s, u, params, slip)
    symbolic = np.array([np.asarray(f(s[i], u[i], slip[i])).ravel() for i in range(50)])
    np.testing.assert_allclose(numeric, symbolic, rtol=1e-12, atol=1e-12)


def test_numpy_and_casadi_rk4_agree():
    step = dynamics.casadi_rk4(P, dt=0.1, substeps=4)
    s, u = random_states(30), random_inputs(30)
    numeric = dynamics.rk4_step(s, u, P, dt=0.1, substeps=4)
    symbolic = np.array([np.asarray(step(s[i], u[i])).ravel() for i in range(30)])
    np.testing.assert_allclose(numeric, symbolic, rtol=1e-12, atol=1e-12)


def test_scalar_fast_path_matches_batched():
    s, u, slip = random_states(10), random_inputs(10), random_slips(10)
    batched = dynamics.rk4_step(s, u, P, slip)
    for i in range(10):
        scalar = dynamics.rk4_step_scalar(tuple(s[i]), tuple(u[i]), P, tuple(slip[i]))
        np.testing.assert_allclose(scalar, batched[i], rtol=1e-13, atol=1e-13)


def test_batched_shapes():
    s = random_states(24).reshape(2, 3, 4, 5)
    u = random_inputs(24).reshape(2, 3, 4, 2)
    assert dynamics.rk4_step(s, u, P).shape == (2, 3, 4, 5)
    assert dynamics.rhs(s[0, 0, 0], u[0, 0, 0], P).shape == (5,)


def test_rk4_matches_solve_ivp():
    s0, u, slip = random_states(1)[0], random_inputs(1)[0], random_slips(1)[0]
    sol = solve_ivp(
        lambda _t, s: dynamics.rhs(s, u, P, slip),
        (0.0, 0.1),
        s0,
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
    )
    fine = dynamics.rk4_step(s0, u, P, slip, dt=0.1, substeps=20)
    np.testing.assert_allclose(fine, sol.y[:, -1], rtol=0, atol=1e-8)
    default = dynamics.rk4_step(s0, u, P, slip, dt=0.1)
    np.testing.assert_allclose(default, sol.y[:, -1], rtol=0, atol=1e-5)


def test_lateral_constraint_holds_without_drift():
    s, u, slip = random_states(40), random_inputs(40), random_slips(40)
    slip[:, 2] = 0.0  # no lateral drift
    ds = dynamics.rhs(s, u, P, slip)
    psi = s[:, 2]
    residual = -ds[:, 0] * np.sin(psi) + ds[:, 1] * np.cos(psi) - P.x_c * ds[:, 2]
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)
    slip[:, 2] = 0.07
    ds = dynamics.rhs(s, u, P, slip)
    residual = -ds[:, 0] * np.sin(psi) + ds[:, 1] * np.cos(psi) - P.x_c * ds[:, 2]
    np.testing.assert_allclose(residual, 0.07, atol=1e-12)


def _settle(u, seconds=20.0, params=P):
    s = np.zeros(5)
    for _ in range(int(seconds / 0.1)):
        s = dynamics.rk4_step(s, u, params)
    return s


def test_steady_state_straight_line_closed_form():
    b1, b2, b3, b4, b5, b6 = P.beta
    s = _settle([0.5, 0.0])
    assert s[3] == pytest.approx(0.5 / b4, rel=1e-9)
    assert s[4] == pytest.approx(0.0, abs=1e-12)
    assert s[1] == pytest.approx(0.0, abs=1e-12)


def test_steady_state_turning_closed_form():
    """For constant u: v = (b3 w^2 + u_v)/b4 and w (b5 v + b6) = u_w; the robot circles with
    radius sqrt(v^2 + (x_c w)^2) / |w|."""
    b1, b2, b3, b4, b5, b6 = P.beta
    u_v, u_w = 0.4, 0.5
    s = _settle([u_v, u_w], seconds=30.0)
    v, w = s[3], s[4]
    assert v == pytest.approx((b3 * w**2 + u_v) / b4, rel=1e-9)
    assert w * (b5 * v + b6) == pytest.approx(u_w, rel=1e-9)
    # positions over one more lap lie on a circle of the predicted radius
    radius = math.hypot(v, P.x_c * w) / abs(w)
    pts = []
    for _ in range(200):
        s = dynamics.rk4_step(s, [u_v, u_w], P)
        pts.append(s[:2])
    pts = np.array(pts)
    # algebraic least-squares circle fit: x^2 + y^2 = 2 c_x x + 2 c_y y + k
    lhs = np.column_stack([2 * pts, np.ones(len(pts))])
    cx, cy, k = np.linalg.lstsq(lhs, (pts**2).sum(axis=1), rcond=None)[0]
    assert math.sqrt(k + cx**2 + cy**2) == pytest.approx(radius, rel=1e-6)


def _central_difference(fun, x, eps=1e-6):
    return np.column_stack(
        [(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(len(x))]
    )


def test_continuous_jacobians_match_finite_differences():
    for _ in range(10):
        s, u = random_states(1)[0], random_inputs(1)[0]
        a, b = dynamics.continuous_jacobians(s, P)
        np.testing.assert_allclose(
            a, _central_difference(lambda x, u=u: dynamics.rhs(x, u, P), s), atol=1e-8
        )
        np.testing.assert_allclose(
            b, _central_difference(lambda x, s=s: dynamics.rhs(s, x, P), u), atol=1e-8
        )


def test_discrete_jacobians_match_finite_differences_of_the_rk4_period():
    for _ in range(10):
        s, u = random_states(1)[0], random_inputs(1)[0]
        f_mat, g_mat = dynamics.jacobians(s, u, P, dt=0.1)
        fd_f = _central_difference(lambda x, u=u: dynamics.rk4_step(x, u, P), s)
        fd_g = _central_difference(lambda x, s=s: dynamics.rk4_step(s, x, P), u)
        # the series ignores the variation of A over the period: O(dt^2) terms remain
        np.testing.assert_allclose(f_mat, fd_f, atol=3e-2)
        np.testing.assert_allclose(g_mat, fd_g, atol=3e-3)
        euler_error = np.abs(np.eye(5) + 0.1 * dynamics.continuous_jacobians(s, P)[0] - fd_f)
        assert np.abs(f_mat - fd_f).max() < euler_error.max()


# --- parameters and bad input -------------------------------------------------------------


def test_beta_scale_scales_b1_b2_only():
    scaled = P.scaled(1.25)
    assert scaled.beta[:2] == pytest.approx((P.beta[0] * 1.25, P.beta[1] * 1.25))
    assert scaled.beta[2:] == P.beta[2:]
    tau_v, tau_w = P.time_constants
    assert scaled.time_constants == pytest.approx((1.25 * tau_v, 1.25 * tau_w))


def test_estimator_predicts_with_the_nominal_model_not_the_true_one():
    """A hidden model change stays hidden: the EKF predicts with nominal parameters unless
    an ablation hands it the truth."""
    true = P.scaled(1.5)
    assert Plant(PlantConfig(params=true)).estimator.params == P
    assert Plant(PlantConfig(params=true, estimator_params=true)).estimator.params == true


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"beta": (0.26, 0.25, 0.0, -0.9, 0.0, 1.0)}, "b4 and b6"),
        ({"beta": (-0.26, 0.25, 0.0, 0.9, 0.0, 1.0)}, "b1 and b2"),
        ({"beta": (0.26, 0.25, 0.0, 0.9)}, "6 values"),
        ({"beta": (0.26, 0.25, float("nan"), 0.9, 0.0, 1.0)}, "finite"),
    ],
)
def test_unstable_or_malformed_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ModelParams(**kwargs)


def test_bad_input_messages():
    plant = Plant()
    with pytest.raises(RuntimeError, match="reset"):
        plant.step([0.1, 0.0])
    plant.reset(0, np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        plant.step([float("nan"), 0.0])
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        plant.step([0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match="initial_state"):
        plant.reset(0, np.zeros(4))
    with pytest.raises(ValueError, match="seed"):
        plant.reset(-1, np.zeros(5))
    with pytest.raises(ValueError, match="unknown terrain preset 'ice'.*flat"):
        preset("ice")
    with pytest.raises(ValueError, match="noise_std"):
        SensorSpec(noise_std=-0.1)
    with pytest.raises(ValueError, match="rate"):
        SensorSpec(rate_hz=0.0)
    with pytest.raises(ValueError, match="slip_ratio"):
        SlipPatch("bad", slip_ratio=1.2)
    with pytest.raises(ValueError, match="estimator"):
        PlantConfig(estimator="perfect")
    with pytest.raises(ValueError, match="unknown parameter set"):
        parameter_set("pioneer9")
    with pytest.raises(ValueError, match="beta scale"):
        P.scaled(-1.0)
    with pytest.raises(ValueError, match="state"):
        dynamics.rhs(np.zeros(4), np.zeros(2), P)


# --- terrain and wheels ---------------------------------------------------------------------


def test_terrain_patch_resolution_order():
    mud, gravel = preset("mud"), preset("gravel")
    terrain = Terrain(
        base=preset("flat"),
        schedule=((10.0, gravel),),
        regions=(Region(0.0, 1.0, 0.0, 1.0, mud),),
    )
    assert terrain.patch_at(5.0, 5.0, 5.0).name == "flat"
    assert terrain.patch_at(10.0, 5.0, 5.0).name == "gravel"
    assert terrain.patch_at(5.0, 0.5, 0.5).name == "mud"
    assert Terrain.transitions([12.6], ["slippery_uneven"]).patch_at(12.7, 0, 0).name == (
        "slippery_uneven"
    )


def test_wheel_slip_on_flat_and_slippery_ground():
    g = P.geometry
    flat = wheel_slip(0.5, 0.0, preset("flat"), g, P.x_c)
    np.testing.assert_allclose(flat.slip_ratio, 0.0, atol=1e-12)
    np.testing.assert_allclose(flat.lateral_slip, 0.0, atol=1e-12)
    slippy = SlipPatch("slippy", slip_ratio=0.2)
    straight = wheel_slip(0.5, 0.0, slippy, g, P.x_c)
    np.testing.assert_allclose(straight.slip_ratio, 0.2, rtol=1e-12)
    np.testing.assert_allclose(straight.wheel_speed, 0.5)
    turning = wheel_slip(0.5, 1.0, preset("flat"), g, P.x_c)
    # left wheels (FL, RL) run slower than right ones when turning left
    assert turning.wheel_speed[0] < turning.wheel_speed[1]
    # skid-steer skids sideways at the front wheels when turning: (x_c + a) omega
    assert turning.lateral_slip[0] == pytest.approx(P.x_c + g.axle_offset)


@pytest.mark.parametrize("slip_ratio", [0.1, 0.3])
def test_wheel_odometry_over_reports_by_the_slip_ratio(slip_ratio):
    patch = SlipPatch("slippy", slip_ratio=slip_ratio)
    plant = Plant(PlantConfig(terrain=Terrain(base=patch), estimator="oracle"))
    out = plant.reset(3, np.zeros(5))
    odometry, ground = 0.0, 0.0
    for _ in range(300):
        nxt = plant.step([0.5, 0.0])
        enc = [m.z for m in nxt.measurements if m.sensor == "encoders"][0]
        odometry += 0.1 * enc.mean()
        ground += float(np.hypot(*(nxt.state[:2] - out.state[:2])))
        out = nxt
    assert (odometry - ground) / odometry == pytest.approx(slip_ratio, abs=0.01)


def test_every_preset_runs_and_stays_finite():
    for name in PRESETS:
        plant = Plant(PlantConfig(terrain=Terrain.from_preset(name)))
        plant.reset(0, np.zeros(5))
        for _ in range(100):
            out = plant.step([0.5, 0.3])
        assert np.all(np.isfinite(out.state)) and np.all(np.isfinite(out.estimate))


# --- sensors ---------------------------------------------------------------------------------


def test_sensor_rates_dropouts_and_zones():
    sensors = SensorConfig(
        position=SensorSpec(5.0, 0.05, dropout_windows=((2.0, 3.0),)),
        heading=SensorSpec(10.0, 0.03, dropout_zones=((0.5, 100.0, -100.0, 100.0),)),
    )
    plant = Plant(PlantConfig(sensors=sensors))
    plant.reset(0, np.zeros(5))
    counts = {"position": 0, "heading": 0}
    for _ in range(40):
        out = plant.step([0.5, 0.0])
        for m in out.measurements:
            if m.sensor in counts:
                counts[m.sensor] += 1
                if m.sensor == "position":
                    assert not 2.0 <= m.t < 3.0
                if m.sensor == "heading":
                    assert out.state[0] < 0.5
    assert counts["position"] == 20 - 5  # 5 Hz over 4 s, minus the 1-s window
    assert 0 < counts["heading"] < 40


def test_same_seed_same_results_and_different_seed_differs():
    def run(seed):
        plant = Plant(PlantConfig(terrain=Terrain.from_preset("mud")))
        plant.reset(seed, np.zeros(5))
        return np.array([np.r_[plant.step([0.4, 0.2]).estimate] for _ in range(100)])

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.allclose(run(7), run(8))


# --- EKF -----------------------------------------------------------------------------------


#: Near-white speed disturbance (20 Hz band-limited, 0.2 m/s^2) and the EKF process noise
#: that matches it per 0.1-s period: the speed change sigma dt (1 - b4/b1 dt / 2) and its
#: effect on heading and position, about sigma dt^2 / 2.
WHITE_GROUND = SlipPatch("white", unevenness=0.2, unevenness_bandwidth=20.0)
MATCHED_Q = (8e-4, 8e-4, 1.5e-3, 0.0162, 0.0314, 1e-6)


def _consistency_run(seed, steps=200):
    """A run whose EKF noise model matches the truth: no outliers, no slip."""
    config = PlantConfig(
        sensors=SensorConfig(position=SensorSpec(10.0, 0.05)),
        terrain=Terrain(base=WHITE_GROUND),
        ekf=EKFConfig(process_std=MATCHED_Q),
    )
    plant = Plant(config)
    plant.reset(seed, np.zeros(5))
    nees, nis = [], []
    for k in range(steps):
        out = plant.step([0.4 + 0.2 * math.sin(0.05 * k), 0.5 * math.sin(0.03 * k)])
        err = out.state - out.estimate
        err[2] = wrap_angle(err[2])
        nees.append(err @ np.linalg.solve(out.covariance, err))
        nis.append(plant.estimator.last_nis)
    return np.array(nees), nis


def test_ekf_nees_and_nis_inside_chi_square_bounds():
    runs = 30
    results = [_consistency_run(seed) for seed in range(runs)]
    nees = np.array([r[0] for r in results])  # (runs, steps)
    mean_nees = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 5 * runs) / runs
    inside = np.mean((mean_nees >= lo) & (mean_nees <= hi))
    # 95 % expected for a perfectly matched filter; the matched Q is an approximation
    assert inside >= 0.85, f"only {inside:.0%} of the time steps inside [{lo:.2f}, {hi:.2f}]"
    assert 4.5 < nees.mean() < 5.75, f"average NEES {nees.mean():.2f}, expected about 5"
    # NIS: per step, the sum over runs against chi-square with the summed dimensions
    # (a gated measurement drops out of both)
    nis = np.array([[value for value, _ in r[1]] for r in results])
    dims = np.array([[dim for _, dim in r[1]] for r in results])
    total, dof = nis.sum(axis=0), dims.sum(axis=0)
    inside = np.mean((total >= chi2.ppf(0.025, dof)) & (total <= chi2.ppf(0.975, dof)))
    assert inside >= 0.85, f"NIS: only {inside:.0%} of the time steps inside the bounds"
    assert 0.9 < nis.sum() / dims.sum() < 1.15, "NIS per dimension should be about 1"


def test_default_ekf_is_not_overconfident_on_flat_ground():
    nees = []
    for seed in range(10):
        plant = Plant()
        plant.reset(seed, np.zeros(5))
        for k in range(300):
            out = plant.step([0.5, 0.4 * math.sin(0.02 * k)])
            err = out.state - out.estimate
            err[2] = wrap_angle(err[2])
            nees.append(err @ np.linalg.solve(out.covariance, err))
    assert np.mean(nees) < chi2.ppf(0.99, 5 * len(nees)) / len(nees)


def test_dropout_grows_covariance_and_estimate_recovers():
    window = (5.0, 15.0)
    sensors = SensorConfig(position=SensorSpec(10.0, 0.05, dropout_windows=(window,)))
    plant = Plant(PlantConfig(sensors=sensors, terrain=Terrain.from_preset("loose_soil")))
    plant.reset(0, np.zeros(5))
    trace_p, err = [], []
    for _ in range(250):
        out = plant.step([0.5, 0.2])
        trace_p.append(out.covariance[0, 0] + out.covariance[1, 1])
        err.append(np.hypot(*(out.state[:2] - out.estimate[:2])))
    trace_p, err = np.array(trace_p), np.array(err)
    t = 0.1 * np.arange(1, 251)
    before = trace_p[(t > 4.0) & (t < 5.0)].mean()
    end_of_dropout = trace_p[(t > 14.5) & (t < 15.0)].mean()
    assert end_of_dropout > 10 * before
    assert np.all(np.diff(trace_p[(t > 5.1) & (t < 15.0)]) > 0)
    assert err[(t > 14.0) & (t < 15.0)].mean() > 0.2  # odometry drifted on slippery ground
    assert err[(t > 18.0)].max() < 0.12  # and the fix pulled it back


def test_outlier_is_gated():
    sensors = SensorConfig(position=SensorSpec(10.0, 0.05, outlier_prob=1.0, outlier_std=5.0))
    plant = Plant(PlantConfig(sensors=sensors))
    plant.reset(0, np.zeros(5))
    for _ in range(5):
        out = plant.step([0.3, 0.0])
    assert plant.estimator.rejected == 6  # the fix at reset and one per step
    assert np.hypot(*(out.state[:2] - out.estimate[:2])) < 0.2


def test_heading_wrap_in_state_and_residual():
    plant = Plant()
    plant.reset(0, np.array([0.0, 0.0, math.pi - 0.01, 0.0, 0.0]))
    for _ in range(30):
        out = plant.step([0.2, 1.0])
    assert -math.pi < out.estimate[2] <= math.pi
    assert abs(wrap_angle(out.state[2] - out.estimate[2])) < 0.1


def test_plant_reports_every_wheel():
    plant = Plant(PlantConfig(terrain=Terrain.from_preset("mud")))
    plant.reset(0, np.zeros(5))
    out = plant.step([0.5, 0.8])
    expected = wheel_slip(out.state[3], out.state[4], out.patch, P.geometry, P.x_c)
    for field, want in zip(out.wheels, expected, strict=True):
        assert field.shape == (4,)
        np.testing.assert_allclose(field, want, rtol=0, atol=1e-15)


def test_oracle_passes_the_truth():
    plant = Plant(PlantConfig(estimator="oracle"))
    plant.reset(0, np.zeros(5))
    out = plant.step([0.5, 0.1])
    np.testing.assert_array_equal(out.state, out.estimate)
    assert not out.covariance.any()


def test_plant_step_matches_the_model():
    plant = Plant(PlantConfig(estimator="oracle", params=replace(P, x_c=0.2)))
    out = plant.reset(0, np.zeros(5))
    nxt = plant.step([0.5, 0.3])
    expected = dynamics.rk4_step(out.state, [0.5, 0.3], replace(P, x_c=0.2))
    np.testing.assert_allclose(nxt.state, expected, rtol=1e-12)
    assert nxt.t == pytest.approx(0.1)


# --- angles -------------------------------------------------------------------------------


def test_wrap_angle_range_and_endpoints():
    a = np.linspace(-20.0, 20.0, 4001)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi


def test_wrap_angle_moves_angles_in_range_by_at_most_an_ulp_of_pi_and_floats_match_arrays():
    rng = np.random.default_rng(0)
    inside = np.concatenate([rng.uniform(-np.pi, np.pi, 1000), [1e-300, -1e-20, 0.0, np.pi]])
    np.testing.assert_allclose(wrap_angle(inside), inside, rtol=0, atol=np.spacing(np.pi))
    outside = rng.uniform(-50.0, 50.0, 1000)
    scalar = np.array([wrap_angle(float(a)) for a in outside])
    np.testing.assert_array_equal(scalar, wrap_angle(outside))
    assert isinstance(wrap_angle(0.5), float)
    np.testing.assert_allclose(wrap_angle(outside + 2.0 * np.pi), wrap_angle(outside), atol=1e-13)


# --- input limits and inverse speed dynamics ----------------------------------------------


def test_input_limits_clip_saturates_each_channel_and_keeps_shapes():
    limits = ModelParams().limits
    u = np.array([[2.0, -5.0], [-0.3, 0.7], [-9.0, 9.0]])
    np.testing.assert_array_equal(
        limits.clip(u), [[limits.v_max, -limits.omega_max], [-0.3, 0.7], [-1.0, 2.0]]
    )
    assert limits.clip([0.1, 0.2]).shape == (2,)


def test_speed_input_inverts_the_speed_equations():
    """rhs of the nominal model at u = speed_input(v, omega, v', omega') gives back the rates
    (no slip; the rolling-resistance term is zero on the nominal model)."""
    params = ModelParams()
    rng = np.random.default_rng(1)
    for _ in range(20):
        v, omega, dv, domega = rng.uniform(-1.0, 1.0, 4)
        u = dynamics.speed_input(params.beta, v, omega, dv, domega)
        rates = dynamics.rhs(np.array([0.0, 0.0, 0.3, v, omega]), np.array(u), params)[3:]
        np.testing.assert_allclose(rates, [dv, domega], atol=1e-12)


def test_ekf_block_diagonal_matches_scipy():
    from scipy.linalg import block_diag

    from plant.ekf import block_diagonal as _block_diag

    rng = np.random.default_rng(2)
    blocks = [rng.normal(size=(k, k)) for k in (2, 1, 1, 2)]
    np.testing.assert_array_equal(_block_diag(blocks), block_diag(*blocks))


# --- EKF algebras and kernels ----------------------------------------------------------


def _algebra_run(algebra, kernel, steps):
    """A mud run with frequent position outliers, a dropout and a short re-anchoring limit."""
    sensors = SensorConfig(
        position=SensorSpec(
            10.0, 0.05, outlier_prob=0.05, outlier_std=1.0, dropout_windows=((20.0, 40.0),)
        ),
        gyro=SensorSpec(20.0, 0.02, bias=0.01),
    )
    config = PlantConfig(
        terrain=Terrain.from_preset("mud"),
        sensors=sensors,
        ekf=EKFConfig(algebra=algebra, max_rejections=5),
    )
    plant = Plant(config, kernel=kernel)
    out = plant.reset(4, np.zeros(5))
    trace, nis = [], []
    for k in range(steps):
        out = plant.step([0.5, 0.4 * math.sin(0.02 * k)])
        correction = np.zeros(6)
        if plant.estimator.last_nis is not None:
            correction = (plant.estimator.filter.K @ plant.estimator.filter.y)[:, 0]
        trace.append(np.concatenate([out.state, out.estimate, out.covariance.ravel(), correction]))
        nis.append(plant.estimator.last_nis)
    return np.array(trace), nis, plant.estimator


def test_fast_ekf_algebra_reproduces_filterpy_over_a_square_run():
    fast, fast_nis, fast_ekf = _algebra_run("fast", "numpy", 3330)
    ref, ref_nis, ref_ekf = _algebra_run("filterpy", "numpy", 3330)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)
    assert fast_ekf.rejected == ref_ekf.rejected > 100  # outliers and re-anchoring
    assert [n is None for n in fast_nis] == [n is None for n in ref_nis]
    both = [(a, b) for a, b in zip(fast_nis, ref_nis, strict=True) if a is not None]
    assert all(a[1] == b[1] and a[0] == pytest.approx(b[0], rel=1e-9) for a, b in both)
    p = fast_ekf._p  # rounding's asymmetric part must not grow (it did through an LU of S)
    assert np.abs(p - p.T).max() < 1e-12 * np.abs(p).max()


def test_numba_kernel_plant_is_bit_identical():
    pytest.importorskip("numba")
    numba_run, _, _ = _algebra_run("fast", "numba", 300)
    numpy_run, _, _ = _algebra_run("fast", "numpy", 300)
    np.testing.assert_array_equal(numba_run, numpy_run)


def test_bad_algebra_and_kernel_names():
    with pytest.raises(ValueError, match="unknown EKF algebra"):
        EKFConfig(algebra="ukf")
    with pytest.raises(ValueError, match="unknown kernel"):
        Plant(kernel="gpu")
