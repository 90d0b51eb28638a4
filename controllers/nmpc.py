"""Nonlinear MPC on the nominal model (CasADi, multiple shooting, RK4, SQP).

The NMPC knows only the nominal model: no slip and no parameter change. Every period it
solves, for the horizon ``k = 0..N-1`` with states ``s_k`` and inputs ``u_k``,

    min   sum_{k=1..N}  q_p |p_k - p_r,k|^2 + q_psi |h(psi_k) - h(psi_r,k)|^2 + q_v (v_k - v_r,k)^2
        + sum_{k=0..N-1} (u_k - u_ss,k)' R (u_k - u_ss,k) + (u_k - u_k-1)' R_d (u_k - u_k-1)

    s.t.  s_0 = s_hat,  s_k+1 = F(s_k, u_k)   (RK4 of paper Eq. 10 over dt, casadi_rk4)
          |u_k| <= (v_max, omega_max),  |u_k - u_k-1| <= (dv_max, domega_max),

with ``p = (x, y)``, ``h(psi) = (cos psi, sin psi)`` (so the heading error needs no
wrapping and heading steps of the square reference are harmless), ``u_-1`` the input
applied last period, and ``u_ss = (b4 v_r - b3 omega_r^2, b6 omega_r + b5 v_r omega_r)``
the input that holds the reference speeds in steady state (:func:`plant.dynamics.speed_input`,
so the effort term does not pull the robot off the reference). The reference is sampled at
``t + k dt``.

The NLP is built once over parameters (not Opti). By default every period takes one
real-time iteration (RTI, Diehl et al. 2005): one Gauss-Newton QP at the previous plan
shifted by one period, full step. Measured against the SQP run to convergence on the
suite's nominal, memory and terrain tests (3 seeds each), its pos_rmse is within 0.2 % (the
plan is warm-started one period on, so one step is nearly converged). If a step fails, the
controller applies the shifted previous plan instead (kept inside the input and rate
limits) and counts the failure in ``solver_failures``.

Switches, one word per kind (same NLP under every setting):

- ``scheme``: ``"rti"`` (default) or ``"sqp"``, ``sqpmethod`` to convergence with a
  Gauss-Newton Hessian (the cost is a sum of squares, so every QP is convex), warm-started
  from the shifted plan (the multipliers reused unshifted). Convergence of compiled code is
  checked on the returned point with the SQP's own test (``max |g - bounds|_+ < tol_pr``
  and ``|grad L|_inf < tol_du``), since generated code reports no status.
- ``qpsol``: the QP solver. Under ``rti`` the default ``"daqp"`` eliminates the states
  (condensing, :func:`_condensed_rti_step`) and solves the dense QP over the ``2N`` inputs
  with DAQP; any other (``"qrqp"``) solves the sparse QP over states and inputs: the same
  step, in about 1.9 times the time (0.31 against 0.17 ms per solve, measured side by side).
  Under ``sqp`` the default is ``"qrqp"``.
- ``execution``: ``"compiled"`` (default) generates the whole solver, QP included, as C,
  compiled once with the machine's C compiler and cached by a hash of the problem
  (:mod:`controllers.compiled`); ``"interpreted"`` runs it in CasADi's virtual machine.
  Without a C compiler it warns once and runs interpreted. (``backend``, the former name
  of this switch, is still accepted.)
- ``fallback_qpsol`` (default ``"osqp"``): when a solve fails, the SQP is run with OSQP as
  its QP solver (slower, does not cycle) before the shifted plan is applied;
  ``qp_fallbacks`` counts the rescues. OSQP keeps internal state between solves (its
  answers to the same QP differ in the last bits), so a reset after a run that used it
  builds it afresh (outside the timed steps): a run does not depend on the runs before it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.base import ControllerInput
from controllers.compiled import BufferedCall, compile_function, plugin_build
from plant.dynamics import casadi_rk4, speed_input
from plant.params import ModelParams

#: Reference channels per horizon step in the parameter vector: x, y, cos psi, sin psi, v, omega.
_REF_WIDTH = 6
#: Sizes of the robot's state ``(x, y, psi, v, omega)`` and input ``(u_v, u_omega)``.
_N_STATES, _N_INPUTS = 5, 2
#: Entries per shooting interval in the decision vector ``[s_0, u_0, s_1, u_1, ..., s_N]``.
_STRIDE = _N_STATES + _N_INPUTS
#: How the solver runs: generated C compiled by the machine's compiler, or interpreted.
EXECUTIONS = ("compiled", "interpreted")
#: One real-time iteration per period, or the SQP run to convergence.
SCHEMES = ("rti", "sqp")
#: QP solver per scheme when none is given: the condensed dense QP (DAQP) for a real-time
#: iteration, the sparse QP (``qrqp``) inside the SQP's loop.
DEFAULT_QPSOL = {"rti": "daqp", "sqp": "qrqp"}
#: Convergence tolerances of the SQP: shooting gaps in state units, and the Lagrangian's
#: gradient (Gauss-Newton converges linearly: 1e-6 costs iterations, not accuracy).
TOL_PR, TOL_DU = 1e-6, 1e-4


@dataclass(frozen=True)
class NMPCWeights:
    """Cost weights of the NMPC (see the module docstring).

    Attributes
    ----------
    position : float
        ``q_p``, per m^2.
    heading : float
        ``q_psi`` on the squared distance of unit heading vectors (``2 - 2 cos`` of the
        heading error), dimensionless. Small: the point's exact tracking heading differs
        from ``psi_r`` by about ``atan(x_c omega_r / v_r)``.
    speed : float
        ``q_v``, per (m/s)^2.
    effort : tuple of 2 floats
        Diagonal of ``R`` on ``u - u_ss``, per (m/s)^2 and per (rad/s)^2.
    rate : tuple of 2 floats
        Diagonal of ``R_d`` on ``u_k - u_k-1``, same units.
    """

    position: float = 20.0
    heading: float = 0.2
    speed: float = 0.5
    effort: tuple[float, float] = (0.05, 0.01)
    rate: tuple[float, float] = (0.5, 0.05)


class NMPCController:
    """CasADi NMPC tracking controller on the nominal model.

    Parameters
    ----------
    params : ModelParams
        Nominal model (beta, x_c, limits); the NMPC never sees slip.
    horizon : int
        Number of shooting intervals ``N``.
    dt : float
        Shooting interval and control period, s.
    weights : NMPCWeights
        Cost weights.
    max_iter : int
        SQP iteration limit per solve (bounds the solve time; a tiny value forces failures,
        which the tests use).
    qpsol : str
        QP solver, a key of :data:`QP_OPTIONS`; None picks the fastest for the scheme
        (:data:`DEFAULT_QPSOL`). Under ``rti``, ``daqp`` solves the condensed QP.
    execution : {"compiled", "interpreted"}
        Compiled C (falls back to interpreted, with a warning, without a C compiler).
        ``backend``, its former name, is still accepted.
    scheme : {"rti", "sqp"}
        One real-time iteration per period, or the SQP run to convergence.
    fallback_qpsol : str or None
        QP solver of a second SQP tried when the first fails (None: apply the shifted plan).

    Attributes
    ----------
    execution : str
        The execution in use ("interpreted" if compiling was impossible).
    solve_times : list of float
        Wall time of every solver call since the last reset (fallback solve included), s.
    solver_failures : int
        Solves that failed since the last reset (the shifted plan was applied instead).
    qp_fallbacks : int
        Failed solves since the last reset that the fallback QP solver rescued.
    """

    def __init__(
        self,
        params: ModelParams,
        horizon: int = 20,
        dt: float = 0.1,
        weights: NMPCWeights | None = None,
        max_iter: int = 10,
        qpsol: str | None = None,
        execution: str = "compiled",
        scheme: str = "rti",
        fallback_qpsol: str | None = "osqp",
        backend: str | None = None,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 shooting interval, got {horizon}")
        if backend is not None:  # the switch's former name
            execution = backend
        _check_choice("execution", execution, EXECUTIONS)
        _check_choice("scheme", scheme, SCHEMES)
        qpsol = qpsol or DEFAULT_QPSOL[scheme]
        _check_choice("QP solver", qpsol, tuple(QP_OPTIONS))
        self.name = "nmpc"
        self.params = params
        self.horizon = horizon
        self.dt = dt
        self.weights = weights or NMPCWeights()
        self.scheme = scheme
        nlp, residuals = self._build_nlp()
        self._lbg, self._ubg, self._lbw, self._ubw = self._constraint_bounds()
        self._rate_limit = np.array([params.limits.dv_max, params.limits.domega_max])
        self.qpsol = qpsol
        if scheme == "rti" and qpsol == "daqp":
            self._solver = _condensed_rti_step(nlp, residuals, _N_STATES)
        elif scheme == "rti":
            self._solver = _rti_step(nlp, residuals, qpsol)
        else:
            self._solver = _sqp_solver(nlp, residuals, max_iter, qpsol)
        self._fallback_spec = (nlp, residuals, max_iter, fallback_qpsol)
        self._fallback: ca.Function | None = None
        self._fallback_used = True  # (re)built by reset()
        compiled = self._compile() if execution == "compiled" else None
        self.execution = "compiled" if compiled is not None else "interpreted"
        self._primary = BufferedCall(self._solver if compiled is None else compiled)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Drop the warm start and the last input; clear the counters (``seed`` unused)."""
        self.solver_failures = 0
        self.qp_fallbacks = 0
        if self._fallback_used and self._fallback_spec[-1] is not None:
            self._fallback = _sqp_solver(*self._fallback_spec)  # OSQP keeps state: a fresh one
        self._fallback_used = False
        self.solve_times: list[float] = []
        self._u_last = np.zeros(_N_INPUTS)
        self._window = _ReferenceWindow(self.dt, self.horizon)
        self._planned = False  # no plan until the first solve
        args = self._primary.arguments  # the solver's own input arrays, filled in place
        args["lbg"][:], args["ubg"][:] = self._lbg, self._ubg
        args["lbx"][:], args["ubx"][:] = self._lbw, self._ubw
        args["lam_x0"][:], args["lam_g0"][:] = 0.0, 0.0

    def act(self, obs: ControllerInput) -> np.ndarray:
        """Solve the NLP from the estimate and return the first input ``[u_v, u_omega]``."""
        states, channels = self._window.sample(obs.reference, obs.t)
        args = self._primary.arguments
        plan = args["x0"]
        state = np.array(obs.estimate, dtype=float)
        if not self._planned:
            self._cold_start(state, states)
        state[2] = _same_branch(state[2], plan[2])
        plan[:_N_STATES] = state
        p = args["p"]
        p[:_N_STATES], p[_N_STATES : _N_STATES + _N_INPUTS] = state, self._u_last
        theta_at = p.size - self.n_model_parameters
        p[_N_STATES + _N_INPUTS : theta_at] = channels.ravel()
        p[theta_at:] = self._model_parameters()
        lbx, ubx = self._first_input_bounds()
        args["lbx"][_N_STATES:_STRIDE], args["ubx"][_N_STATES:_STRIDE] = lbx, ubx
        started = time.perf_counter()
        sol = self._solve()
        self.solve_times.append(time.perf_counter() - started)
        if sol is not None:
            self._store(sol)
        else:  # the warm start already is the previous plan shifted by one period
            self.solver_failures += 1
        u = np.clip(plan[_N_STATES:_STRIDE], lbx, ubx)
        self._u_last = u
        self._shift()
        return u

    def applied_input(self, u) -> None:
        """Record the input ``[u_v, u_omega]`` (m/s, rad/s) actually applied over the period
        just ended, when another controller chose it (a DAgger student driving while this
        controller labels): the next solve's rate limit then starts from it, and the adaptive
        controller's slip EKF predicts with it, as they would had this controller chosen it."""
        self._u_last = np.array(u, dtype=float).reshape(_N_INPUTS)

    # -- building the NLP (once) ------------------------------------------------------------

    #: Number of model parameters ``theta`` appended to the NLP's parameter vector (none for
    #: the nominal model; a subclass that predicts with estimated slip sets its own).
    n_model_parameters = 0

    def _build_nlp(self) -> tuple[dict, ca.SX]:
        """Symbolic NLP ``{x, p, f, g}`` and the residuals ``r`` of its cost ``f = |r|^2``."""
        n = self.horizon
        states = ca.SX.sym("s", 5, n + 1)
        inputs = ca.SX.sym("u", 2, n)
        s_hat, u_last = ca.SX.sym("s_hat", 5), ca.SX.sym("u_last", 2)
        ref = ca.SX.sym("ref", _REF_WIDTH, n + 1)
        theta = ca.SX.sym("theta", self.n_model_parameters)
        step = self._prediction_model()
        shooting = [states[:, 0] - s_hat]
        shooting += [states[:, k + 1] - step(states[:, k], inputs[:, k], theta) for k in range(n)]
        rates = ca.horzcat(inputs[:, 0] - u_last, ca.diff(inputs, 1, 1))
        residuals = self._residuals(states, inputs, rates, ref, theta)
        nlp = {
            "x": self._decision(states, inputs),
            "p": ca.vertcat(s_hat, u_last, ca.vec(ref), theta),
            "f": ca.sumsqr(residuals),
            "g": ca.vertcat(*shooting, ca.vec(rates[:, 1:])),
        }
        return nlp, residuals

    def _constraint_bounds(self) -> tuple[np.ndarray, ...]:
        """``lbg, ubg`` (shooting gaps 0, rate limits) and the input bounds ``lbw, ubw``."""
        n, limits = self.horizon, self.params.limits
        rate_bound = np.tile([limits.dv_max, limits.domega_max], n - 1)
        lbg = np.concatenate([np.zeros(5 * (n + 1)), -rate_bound])
        ubg = np.concatenate([np.zeros(5 * (n + 1)), rate_bound])
        u_bound = np.array([limits.v_max, limits.omega_max])
        big = np.full(5, np.inf)
        ubw = self._pack_arrays(np.tile(big, (n + 1, 1)), np.tile(u_bound, (n, 1)))
        return lbg, ubg, -ubw, ubw

    def _prediction_model(self):
        """``F(s_k, u_k, theta) -> s_k+1`` over one period: RK4 of the nominal model."""
        step = casadi_rk4(self.params, dt=self.dt)
        return lambda state, u, theta: step(state, u)

    def _tracked_speed(self, states, theta):
        """The speed compared with ``v_r`` in the cost: the traction speed ``v``."""
        del theta
        return states[3, :]

    def _steady_state(self, v_r, omega_r, theta):
        """``u_ss`` of the effort term for reference speeds (symbolic rows)."""
        del theta
        return ca.vertcat(*speed_input(self.params.beta, v_r, omega_r))

    def _model_parameters(self) -> np.ndarray:
        """Current value of ``theta`` (empty for the nominal model)."""
        return np.zeros(0)

    def _residuals(self, states, inputs, rates, ref, theta):
        """Weighted residuals ``r`` of the cost ``sum r^2`` (module docstring), symbolic."""
        w = self.weights
        tracked, r_next = states[:, 1:], ref[:, 1:]
        u_ss = self._steady_state(ref[4, :-1], ref[5, :-1], theta)
        speed = self._tracked_speed(tracked, theta)
        terms = [
            (w.position, tracked[0:2, :] - r_next[0:2, :]),
            (w.heading, ca.cos(tracked[2, :]) - r_next[2, :]),
            (w.heading, ca.sin(tracked[2, :]) - r_next[3, :]),
            (w.speed, speed - r_next[4, :]),
            (w.effort[0], inputs[0, :] - u_ss[0, :]),
            (w.effort[1], inputs[1, :] - u_ss[1, :]),
            (w.rate[0], rates[0, :]),
            (w.rate[1], rates[1, :]),
        ]
        return ca.vertcat(*(math.sqrt(weight) * ca.vec(term) for weight, term in terms))

    # -- solving ------------------------------------------------------------------------------

    def _compile(self) -> ca.Function | None:
        """The solver as compiled C; under ``sqp`` with its convergence test on the result."""
        if self.scheme == "rti":
            return compile_function(self._solver, link=plugin_build(self.qpsol))
        return compile_function(_checked_solver(self._solver), link=plugin_build(self.qpsol))

    def _solve(self) -> dict | None:
        """Solution ``{x, lam_x, lam_g}`` of the NLP, or None if every solver failed."""
        args = self._primary.arguments
        sol = self._solve_primary(args)
        if sol is None and self._fallback is not None:
            self._fallback_used = True
            sol = self._fallback(**{name: value.copy() for name, value in args.items()})
            if not self._fallback.stats()["success"]:
                return None
            self.qp_fallbacks += 1
        return sol

    def _solve_primary(self, args: dict) -> dict | None:
        """The primary solver on ``args`` (its own input arrays), or None if it failed."""
        del args  # already in the solver's input arrays
        sol = self._primary.call({})
        if sol is None:  # generated code reports a failed QP as a failed call
            return None
        if self.execution == "interpreted" and self.scheme == "sqp":
            converged = self._primary.stats()["success"]  # a large dict: read it once
        else:
            converged = bool(sol["converged"][0])
        return sol if converged and np.all(np.isfinite(sol["x"])) else None

    def _decision(self, states, inputs):
        """Interleave ``[s_0, u_0, s_1, u_1, ..., s_N]`` (keeps the KKT matrix banded)."""
        parts = []
        for k in range(self.horizon):
            parts += [states[:, k], inputs[:, k]]
        return ca.vertcat(*parts, states[:, self.horizon])

    def _pack_arrays(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """NumPy version of :meth:`_decision` for ``(N+1, 5)`` states and ``(N, 2)`` inputs."""
        body = np.hstack([states[:-1], inputs]).ravel()
        return np.concatenate([body, states[-1]])

    # -- per-period bookkeeping ---------------------------------------------------------------

    def _first_input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``u_0``: the input limits and the first rate limit, folded together.

        As a constraint ``|u_0 - u_-1| <= du`` would be parallel to the bound on ``u_0``;
        when both are active the QP's active set is degenerate and ``qrqp`` stalls.
        """
        lower = np.maximum(self._lbw[_N_STATES:_STRIDE], self._u_last - self._rate_limit)
        upper = np.minimum(self._ubw[_N_STATES:_STRIDE], self._u_last + self._rate_limit)
        return lower, upper

    def _cold_start(self, state: np.ndarray, ref: np.ndarray) -> None:
        """First guess after a reset: the reference itself, starting from the estimate."""
        state[2] = _same_branch(state[2], ref[0, 2])
        states = ref.copy()
        states[0] = state
        inputs = np.column_stack(speed_input(self.params.beta, ref[:-1, 3], ref[:-1, 4]))
        self._primary.arguments["x0"][:] = self._pack_arrays(
            states, self.params.limits.clip(inputs)
        )
        self._planned = True

    def _store(self, sol: dict) -> None:
        """Keep the optimal plan and multipliers as the next warm start."""
        args = self._primary.arguments
        for into, name in (("x0", "x"), ("lam_x0", "lam_x"), ("lam_g0", "lam_g")):
            args[into][:] = np.ravel(sol[name])  # the fallback returns DM columns

    def _shift(self) -> None:
        """Advance the plan by one period in place, repeating its last state and input."""
        w, end = self._primary.arguments["x0"], _STRIDE * self.horizon
        w[: end - _STRIDE] = w[_STRIDE:end]
        w[end - _STRIDE : end - _N_INPUTS] = w[end:]
        inputs = w[:end].reshape(self.horizon, _STRIDE)[:, _N_STATES:]
        np.clip(inputs, self._lbw[_N_STATES:_STRIDE], self._ubw[_N_STATES:_STRIDE], out=inputs)


class _ReferenceWindow:
    """The reference sampled at ``t0 + k dt`` for many periods at once.

    Sampling the reference costs about as much as a solve when done every period for the
    ``N + 1`` horizon points; consecutive horizons share ``N`` of them. The window samples
    ``BLOCK + N + 1`` points at once and serves every period whose time is ``t0 + j dt``
    (to 1e-9 s) with ``j <= BLOCK``; any other time (or another reference) resamples from
    it. The samples are those at ``t0 + (j + k) dt`` instead of ``t + k dt``: the same times
    to rounding.
    """

    BLOCK = 100

    def __init__(self, dt: float, horizon: int) -> None:
        self.dt, self.horizon = dt, horizon
        self._reference = None
        self._t0 = 0.0

    def sample(self, reference, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(N+1, 5)`` reference states at ``t + k dt`` and their ``(N+1, 6)`` channels
        ``x, y, cos psi, sin psi, v, omega`` (views: do not modify)."""
        j = round((t - self._t0) / self.dt)
        if reference is not self._reference or not (
            0 <= j <= self.BLOCK and abs(self._t0 + j * self.dt - t) < 1e-9
        ):
            self._fill(reference, t)
            j = 0
        window = slice(j, j + self.horizon + 1)
        return self._states[window], self._channels[window]

    def _fill(self, reference, t: float) -> None:
        times = t + self.dt * np.arange(self.BLOCK + self.horizon + 1)
        states = np.array(reference.state(times), dtype=float)
        psi = states[:, 2]
        self._channels = np.column_stack([states[:, :2], np.cos(psi), np.sin(psi), states[:, 3:5]])
        self._states, self._reference, self._t0 = states, reference, t


def _same_branch(angle: float, target: float) -> float:
    """``angle`` shifted by a multiple of 2 pi to lie within pi of ``target``, rad."""
    return angle + 2.0 * math.pi * round((target - angle) / (2.0 * math.pi))  # half to even


def _check_choice(what: str, value: str, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"unsupported NMPC {what} {value!r}; supported: {', '.join(choices)}")


def _sqp_solver(nlp: dict, residuals, max_iter: int, qpsol: str) -> ca.Function:
    """``sqpmethod`` with a Gauss-Newton Hessian and the QP solver ``qpsol``."""
    options = _solver_options(max_iter, qpsol)
    options["hess_lag"] = _gauss_newton_hessian(nlp, residuals)
    return ca.nlpsol("nmpc", "sqpmethod", nlp, options)


def _rti_step(nlp: dict, residuals, qpsol: str) -> ca.Function:
    """One real-time iteration: the SQP's Gauss-Newton QP at the warm start, full step.

    At ``w`` (the shifted plan) with ``J = dg/dw`` and ``H = 2 J_r' J_r``, solve

        min_dw  dw' H dw / 2 + grad f' dw   s.t.  lbg <= g + J dw <= ubg,  lbx <= w + dw <= ubx

    and return ``w + dw`` with the QP's multipliers (no line search: Diehl et al. 2005).
    Output ``converged`` is 1 when the step satisfies the linearised constraints to
    ``TOL_PR`` (a failed QP returns an infeasible step). Inputs and outputs are named as
    those of ``nlpsol``.
    """
    w, p = nlp["x"], nlp["p"]
    derivatives = ca.Function(
        "nlp_jac_fg", [w, p], [ca.gradient(nlp["f"], w), nlp["g"], ca.jacobian(nlp["g"], w)]
    )
    hessian = _gauss_newton_hessian(nlp, residuals)
    sizes = {"x0": w.shape[0], "p": p.shape[0], "lbx": w.shape[0], "ubx": w.shape[0]}
    sizes.update(lbg=nlp["g"].shape[0], ubg=nlp["g"].shape[0], lam_x0=w.shape[0])
    sizes["lam_g0"] = nlp["g"].shape[0]
    a = {name: ca.MX.sym(name, size) for name, size in sizes.items()}
    grad_f, g, jac_g = derivatives(a["x0"], a["p"])
    h = hessian(a["x0"], a["p"], 1.0, a["lam_g0"])
    qp = ca.conic(
        "nmpc_qp",
        qpsol,
        {"h": hessian.sparsity_out(0), "a": derivatives.sparsity_out(2)},
        QP_OPTIONS[qpsol],
    )
    step = qp(
        h=h,
        g=grad_f,
        a=jac_g,
        lba=a["lbg"] - g,
        uba=a["ubg"] - g,
        lbx=a["lbx"] - a["x0"],
        ubx=a["ubx"] - a["x0"],
        lam_x0=a["lam_x0"],
        lam_a0=a["lam_g0"],
    )
    dw, linear = step["x"], g + ca.mtimes(jac_g, step["x"])
    violation = ca.vertcat(
        a["lbg"] - linear, linear - a["ubg"], a["lbx"] - a["x0"] - dw, a["x0"] + dw - a["ubx"]
    )
    outputs = {
        "x": a["x0"] + dw,
        "lam_x": step["lam_x"],
        "lam_g": step["lam_a"],
        "converged": ca.mmax(violation) < TOL_PR,
    }
    return ca.Function("nmpc_rti", list(a.values()), list(outputs.values()), list(a), list(outputs))


def _condensed_rti_step(nlp: dict, residuals, n_states: int) -> ca.Function:
    """One real-time iteration with the states eliminated: the QP of :func:`_rti_step`
    over the ``2N`` input steps only, solved by DAQP (a dense active-set method).

    With ``A_k = dF/ds`` and ``B_k = dF/du`` read off ``J = dg/dw``, the shooting rows of
    the linearised constraints, ``ds_0 = -g_0`` and ``ds_k+1 = A_k ds_k + B_k du_k - g_k+1``,
    give every state step as an affine function of the input steps, so ``dw = T du + t``.
    With ``r_c = r + J_r t`` and ``J_c = J_r T`` the QP becomes

        min_du  |r_c + J_c du|^2   s.t.  the rate rows of  lbg <= g + J (T du + t) <= ubg,
                                         lbx <= u + du <= ubx,

    the same step as the sparse QP's, with ``2N`` variables (40 at N = 20) instead of
    ``7N + 5``. The condensing is generated as straight-line C (SX), the QP is solved in the
    same compiled function. Inputs and outputs are those of :func:`_rti_step`; the
    multipliers of the eliminated rows (shooting gaps, state bounds) are returned as zero.
    """
    w, p = nlp["x"], nlp["p"]
    n_w, n_g = w.shape[0], nlp["g"].shape[0]
    stride = n_states + _N_INPUTS
    horizon = (n_w - n_states) // stride
    n_shoot, n_du = n_states * (horizon + 1), _N_INPUTS * horizon
    inputs = [stride * k + n_states + i for k in range(horizon) for i in range(_N_INPUTS)]
    rate = list(range(n_shoot, n_g))
    g, jac_g = nlp["g"], ca.jacobian(nlp["g"], w)
    t_mat, t_vec = _state_elimination(g, jac_g, n_states, horizon)
    jac_r = ca.jacobian(residuals, w)
    j_c, r_c = ca.mtimes(jac_r, t_mat), residuals + ca.mtimes(jac_r, t_vec)
    g_rate = g[rate] + ca.mtimes(jac_g[rate, :], t_vec)
    bounds = {name: ca.SX.sym(name, size) for name, size in (("lbx", n_w), ("ubx", n_w))}
    bounds.update({name: ca.SX.sym(name, n_g) for name in ("lbg", "ubg")})
    condense = ca.Function(
        "nmpc_condense",
        [w, p, *bounds.values()],
        [
            ca.densify(2.0 * ca.mtimes(j_c.T, j_c)),
            2.0 * ca.mtimes(j_c.T, r_c),
            ca.densify(ca.mtimes(jac_g[rate, :], t_mat)),
            bounds["lbg"][rate] - g_rate,
            bounds["ubg"][rate] - g_rate,
            bounds["lbx"][inputs] - w[inputs],
            bounds["ubx"][inputs] - w[inputs],
            ca.densify(t_mat),
            t_vec,
            g,
            jac_g,
        ],
    )
    sizes = {"x0": n_w, "p": p.shape[0], "lbx": n_w, "ubx": n_w, "lbg": n_g, "ubg": n_g}
    sizes.update(lam_x0=n_w, lam_g0=n_g)
    a = {name: ca.MX.sym(name, size) for name, size in sizes.items()}
    h, q, a_c, lba, uba, lbdu, ubdu, t_num, t_off, g_0, jac_0 = condense(
        a["x0"], a["p"], a["lbx"], a["ubx"], a["lbg"], a["ubg"]
    )
    qp = ca.conic(
        "nmpc_qp_dense",
        "daqp",
        {"h": ca.Sparsity.dense(n_du, n_du), "a": ca.Sparsity.dense(len(rate), n_du)},
        QP_OPTIONS["daqp"],
    )
    step = qp(h=h, g=q, a=a_c, lba=lba, uba=uba, lbx=lbdu, ubx=ubdu)
    dw = ca.mtimes(t_num, step["x"]) + t_off
    linear = g_0 + ca.mtimes(jac_0, dw)
    violation = ca.vertcat(
        a["lbg"] - linear, linear - a["ubg"], a["lbx"] - a["x0"] - dw, a["x0"] + dw - a["ubx"]
    )
    lam_x = ca.MX(n_w, 1)
    lam_x[inputs] = step["lam_x"]
    outputs = {
        "x": a["x0"] + dw,
        "lam_x": ca.densify(lam_x),
        "lam_g": ca.vertcat(ca.MX.zeros(n_shoot, 1), step["lam_a"]),
        "converged": ca.mmax(violation) < TOL_PR,
    }
    return ca.Function(
        "nmpc_rti_dense", list(a.values()), list(outputs.values()), list(a), list(outputs)
    )


def _state_elimination(g, jac_g, n_states: int, horizon: int) -> tuple:
    """``T, t`` with ``dw = T du + t`` on the linearised shooting rows (symbolic, SX).

    Row block ``k + 1`` of the shooting gaps is ``s_k+1 - F(s_k, u_k)``, so its Jacobian
    holds ``-A_k`` at ``s_k`` and ``-B_k`` at ``u_k``; a state step is ``M_k du + m_k``.
    """
    stride, n_du = n_states + _N_INPUTS, _N_INPUTS * horizon
    sens, offset = ca.SX(n_states, n_du), -g[0:n_states]
    rows, offsets = [], []
    for k in range(horizon):
        select = ca.SX(_N_INPUTS, n_du)
        select[:, _N_INPUTS * k : _N_INPUTS * (k + 1)] = ca.SX.eye(_N_INPUTS)
        rows += [sens, select]
        offsets += [offset, ca.SX.zeros(_N_INPUTS)]
        gap = slice(n_states * (k + 1), n_states * (k + 2))
        a_k = -jac_g[gap, stride * k : stride * k + n_states]
        b_k = -jac_g[gap, stride * k + n_states : stride * (k + 1)]
        sens = ca.mtimes(a_k, sens)
        sens[:, _N_INPUTS * k : _N_INPUTS * (k + 1)] += b_k
        offset = ca.mtimes(a_k, offset) - g[gap]
    return ca.vertcat(*rows, sens), ca.vertcat(*offsets, offset)


def _checked_solver(solver: ca.Function) -> ca.Function:
    """``solver`` followed by the SQP's convergence test on its result, as one function.

    Output ``converged`` is 1 when ``max(lbz - z, z - ubz, 0) < TOL_PR`` over variables and
    constraints and ``|grad f + J_g' lam_g + lam_x|_inf < TOL_DU`` at the returned point:
    the test that ends the SQP loop, which generated code does not report.
    """
    names = ca.nlpsol_in()
    args = {name: ca.MX.sym(name, solver.sparsity_in(name)) for name in names}
    sol = solver(**args)
    _, grad_f, g, jac_g = solver.get_function("nlp_jac_fg")(sol["x"], args["p"])
    grad_lagrangian = grad_f + ca.mtimes(jac_g.T, sol["lam_g"]) + sol["lam_x"]
    violation = ca.vertcat(
        args["lbx"] - sol["x"], sol["x"] - args["ubx"], args["lbg"] - g, g - args["ubg"]
    )
    converged = ca.logic_and(ca.mmax(violation) < TOL_PR, ca.norm_inf(grad_lagrangian) < TOL_DU)
    outputs = {"x": sol["x"], "lam_x": sol["lam_x"], "lam_g": sol["lam_g"], "converged": converged}
    return ca.Function(
        "nmpc_checked", [args[n] for n in names], list(outputs.values()), names, list(outputs)
    )


def _gauss_newton_hessian(nlp: dict, residuals) -> ca.Function:
    """``H = 2 lam_f J_r' J_r``: the Gauss-Newton Hessian of ``f = |r|^2`` (positive
    semidefinite, so every QP is convex; the constraints' curvature is dropped)."""
    w, p = nlp["x"], nlp["p"]
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", nlp["g"].shape[0])
    jac = ca.jacobian(residuals, w)
    hess = 2.0 * lam_f * ca.mtimes(jac.T, jac)
    return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hess])


#: Silent, non-raising options per supported QP solver. ``qrqp`` (the default, fastest
#: here) can cycle on degenerate active sets; its iteration cap bounds the time that costs,
#: and the SQP then reports failure (-> fallback). ``piqp`` (interior point) does not cycle.
QP_OPTIONS = {
    "qrqp": {
        "print_iter": False,
        "print_header": False,
        "print_info": False,
        "error_on_fail": False,
        "max_iter": 100,
    },
    "piqp": {"error_on_fail": False},
    "daqp": {"error_on_fail": False},
    "osqp": {
        "osqp": {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "polish": True},
        "warm_start_primal": True,
        "warm_start_dual": True,
        "error_on_fail": False,
    },
}


def _solver_options(max_iter: int, qpsol: str) -> dict:
    """``sqpmethod`` options: every print silenced, failures reported rather than raised."""
    if qpsol not in QP_OPTIONS:
        raise ValueError(f"unsupported QP solver {qpsol!r}; supported: {', '.join(QP_OPTIONS)}")
    return {
        "qpsol": qpsol,
        "qpsol_options": QP_OPTIONS[qpsol],
        "max_iter": max_iter,
        "tol_pr": TOL_PR,
        "tol_du": TOL_DU,
        "calc_lam_p": False,  # the parameters' multipliers are never used
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "print_time": False,
        "error_on_fail": False,
        "show_eval_warnings": False,  # a NaN estimate is a reported failure, not a print
    }
