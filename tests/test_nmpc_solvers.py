"""The fast NMPC: compiled solver, its cache, the no-compiler fallback, RTI and the osqp fallback.

The compiled solver must return the interpreted solver's iterates (same algorithm in C), so
its closed loop is compared input by input; the condensed QP of the default real-time
iteration must give the sparse QP's step; the cache is checked on a small function so that
the test compiles in a second. Compiling the NMPC itself happens once per machine (one to
three minutes) and is then loaded from the cache by every test that builds ``nmpc``.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from analysis.metrics import compute_metrics
from controllers import compiled
from controllers.base import ControllerInput
from controllers.nmpc import NMPCController, _checked_solver, _ReferenceWindow
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, Square, initial_state
from sim.runner import run_episode

NOMINAL = ModelParams()
MUD = PlantConfig(params=NOMINAL.scaled(1.25), terrain=Terrain.from_preset("mud"))


def _small_function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("small_test_fn", [x], [ca.sin(x) * ca.sumsqr(x)], ["x"], ["y"])


def test_compiled_function_matches_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SSMR_CACHE_DIR", str(tmp_path))
    f = _small_function()
    g = compiled.compile_function(f)
    assert g is not None and g.is_a("External")
    x = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(np.asarray(g(x)).ravel(), np.asarray(f(x)).ravel(), rtol=1e-14)
    libraries = sorted(tmp_path.glob("*.so"))
    assert len(libraries) == 1
    stamp = libraries[0].stat().st_mtime_ns
    assert compiled.compile_function(_small_function()) is not None  # loads, no recompile
    assert [p.stat().st_mtime_ns for p in tmp_path.glob("*.so")] == [stamp]
    y = ca.SX.sym("x", 3)
    other = ca.Function("small_test_fn", [y], [ca.cos(y)], ["x"], ["y"])
    compiled.compile_function(other)  # another problem under the same name: a new hash
    assert len(list(tmp_path.glob("*.so"))) == 2


def test_no_c_compiler_warns_and_runs_interpreted(monkeypatch, tmp_path):
    monkeypatch.setenv("SSMR_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-anywhere")
    assert compiled.find_c_compiler() is None
    with pytest.warns(compiled.CompilationWarning, match="no C compiler found"):
        nmpc = NMPCController(NOMINAL, execution="compiled")
    assert nmpc.execution == "interpreted"
    reference = Lemniscate()
    obs = ControllerInput(0.0, initial_state(reference), np.zeros((5, 5)), reference)
    assert np.all(np.isfinite(nmpc.act(obs))) and nmpc.solver_failures == 0
    assert not list(tmp_path.glob("*.so"))


def test_failing_compiler_warns_and_returns_none(monkeypatch, tmp_path):
    monkeypatch.setenv("SSMR_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # exists, always exits 1
    with pytest.warns(compiled.CompilationWarning, match="compiling failed.*exit status 1"):
        assert compiled.compile_function(_small_function()) is None


def test_unwritable_cache_folder_warns_and_returns_none(monkeypatch, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("SSMR_CACHE_DIR", str(blocker / "cache"))  # under a plain file
    with pytest.warns(compiled.CompilationWarning, match="cache folder"):
        assert compiled.compile_function(_small_function()) is None


@pytest.mark.skipif(compiled.find_c_compiler() is None, reason="needs a C compiler")
@pytest.mark.parametrize("scheme", ["rti", "sqp"])
def test_compiled_nmpc_gives_the_interpreted_inputs(scheme):
    """Same algorithm in C: the closed loops agree to round-off (EKF, mud, beta +25 %)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompilationWarning)
        fast = NMPCController(NOMINAL, execution="compiled", scheme=scheme)
    reference = Lemniscate()
    slow = NMPCController(NOMINAL, execution="interpreted", scheme=scheme)
    a = run_episode(fast, reference, MUD, seed=1, duration=15.0)
    b = run_episode(slow, reference, MUD, seed=1, duration=15.0)
    assert fast.execution == "compiled"
    np.testing.assert_allclose(a.u_v, b.u_v, atol=1e-9)
    np.testing.assert_allclose(a.u_omega, b.u_omega, atol=1e-9)
    assert fast.solver_failures == slow.solver_failures


def test_convergence_test_of_compiled_code_agrees_with_the_solver_status():
    """``_checked_solver``'s flag (what compiled code reports) against sqpmethod's status,
    on converging solves and on solves cut at one iteration."""
    reference, state = Square(), initial_state(Square())
    for max_iter in (10, 1):
        nmpc = NMPCController(
            NOMINAL, max_iter=max_iter, execution="interpreted", scheme="sqp", fallback_qpsol=None
        )
        checked = _checked_solver(nmpc._solver)
        captured = []

        def capture(args, nmpc=nmpc, checked=checked, captured=captured):
            sol = nmpc._solver(**args)
            captured.append((nmpc._solver.stats()["success"], checked(**args)["converged"]))
            return sol if captured[-1][0] else None

        nmpc._solve_primary = capture
        for k in range(5):
            nmpc.act(ControllerInput(k * 0.1, state, np.zeros((5, 5)), reference))
        statuses = [(bool(s), bool(c)) for s, c in captured]
        assert all(s == c for s, c in statuses), statuses
        assert any(s for s, _ in statuses) == (max_iter == 10)


def test_osqp_fallback_rescues_a_failed_solve():
    reference, state = Lemniscate(), initial_state(Lemniscate())
    obs = ControllerInput(0.0, state, np.zeros((5, 5)), reference)
    plain = NMPCController(NOMINAL, execution="interpreted", scheme="sqp")
    rescued = NMPCController(NOMINAL, execution="interpreted", scheme="sqp")
    rescued._solve_primary = lambda args: None  # the first solver fails
    u_plain, u_rescued = plain.act(obs), rescued.act(obs)
    assert rescued.qp_fallbacks == 1 and rescued.solver_failures == 0
    np.testing.assert_allclose(u_rescued, u_plain, atol=1e-4)  # same NLP, another QP solver
    rescued.reset()
    assert rescued.qp_fallbacks == 0


def test_unknown_execution_scheme_or_qp_solver_is_a_clear_error():
    for spelling in ("execution", "backend"):  # backend: the switch's former name
        with pytest.raises(ValueError, match="unsupported NMPC execution 'gpu'"):
            NMPCController(NOMINAL, **{spelling: "gpu"})
    with pytest.raises(ValueError, match="unsupported NMPC scheme 'ipm'; supported: rti, sqp"):
        NMPCController(NOMINAL, scheme="ipm")
    with pytest.raises(ValueError, match="unsupported NMPC QP solver 'cplex'"):
        NMPCController(NOMINAL, qpsol="cplex")


def test_backend_is_still_accepted_for_execution():
    nmpc = NMPCController(NOMINAL, backend="interpreted")
    assert nmpc.execution == "interpreted" and nmpc.scheme == "rti" and nmpc.qpsol == "daqp"


def linearised_cost(nmpc: NMPCController):
    """``(x0, p, x) -> |r(x0) + J_r(x0) (x - x0)|^2``: the Gauss-Newton QP's objective at a
    real-time iteration's result ``x`` from the plan ``x0`` (both QPs minimise it)."""
    nlp, residuals = nmpc._build_nlp()
    w, p = nlp["x"], nlp["p"]
    terms = ca.Function("r", [w, p], [residuals, ca.jacobian(residuals, w)])

    def cost(x0, params, x) -> float:
        r, jac = (np.asarray(v) for v in terms(x0, params))
        return float(np.sum((r.ravel() + jac @ (np.ravel(x) - np.ravel(x0))) ** 2))

    return cost


def test_condensed_qp_gives_the_sparse_qp_step():
    """The default RTI eliminates the states and solves a dense QP (DAQP) over the inputs;
    the sparse QP over states and inputs (qrqp) must give the same step, plan for plan.

    Plans are taken from a closed loop with a noisy estimate (the EKF on mud), so that the
    steps are not the trivial ones of a converged plan; the two QP solvers' tolerances are
    of the order 1e-9, so 1e-6 is tight against any error of the elimination. Where the
    steps differ, qrqp has stopped at a feasible point that is not the optimum (it reports
    "converged" for a feasible step; on a few plans of some noise realisations it stalls on
    a degenerate active set): the dense step must then have the lower QP objective, never
    the higher one. Both steps satisfy the linearised constraints either way."""
    dense = NMPCController(NOMINAL, execution="interpreted")
    sparse = NMPCController(NOMINAL, execution="interpreted", qpsol="qrqp")
    cost = linearised_cost(dense)
    plans = []
    solve = dense._solve_primary

    def capture(args):
        plans.append({name: value.copy() for name, value in args.items()})
        return solve(args)

    dense._solve_primary = capture
    run_episode(dense, Lemniscate(), MUD, seed=2, duration=6.0)
    same = 0
    for args in plans[1:]:
        a, b = dense._solver(**args), sparse._solver(**args)
        assert int(a["converged"])
        if not int(b["converged"]):
            continue
        if np.allclose(np.ravel(a["x"]), np.ravel(b["x"]), rtol=0, atol=1e-6):
            same += 1
            continue
        cost_dense, cost_sparse = (cost(args["x0"], args["p"], r["x"]) for r in (a, b))
        assert cost_dense <= cost_sparse + 1e-9 * (1.0 + cost_sparse)
    assert same >= 0.9 * (len(plans) - 1)


@pytest.mark.parametrize(
    "reference",
    [pytest.param(Lemniscate(), marks=pytest.mark.slow), Square()],  # corners: the fast tier
    ids=lambda r: r.name,
)
def test_real_time_iteration_tracks_like_the_converged_sqp(reference):
    """One QP per period from the shifted plan: pos_rmse within 2 % of the SQP's (EKF)."""
    rows = {}
    for scheme in ("sqp", "rti"):
        nmpc = NMPCController(NOMINAL, execution="interpreted", scheme=scheme)
        trace = run_episode(nmpc, reference, PlantConfig(), seed=0, duration=30.0)
        rows[scheme] = compute_metrics(trace)
        assert nmpc.solver_failures == 0
    assert rows["rti"]["pos_rmse"] == pytest.approx(rows["sqp"]["pos_rmse"], rel=0.02)


def test_reference_window_serves_the_horizon_samples_on_and_off_the_grid():
    """Sampled in blocks, the horizon's reference equals a fresh sample at ``t + k dt``
    (to rounding of the times), for times on the window's grid, past its block, off the
    grid and for another reference."""
    window = _ReferenceWindow(dt=0.1, horizon=20)
    for reference in (Lemniscate(), Square()):
        for t in (0.0, 0.1, 0.2, 7.3, 17.3, 17.35, 3.0):
            states, channels = window.sample(reference, t)
            fresh = np.asarray(reference.state(t + 0.1 * np.arange(21)))
            np.testing.assert_allclose(states, fresh, atol=1e-9)
            np.testing.assert_allclose(channels[:, 2], np.cos(fresh[:, 2]), atol=1e-9)
            np.testing.assert_allclose(channels[:, 3], np.sin(fresh[:, 2]), atol=1e-9)
