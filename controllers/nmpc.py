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

The NLP is built once with ``ca.nlpsol`` over parameters (not Opti), solved by
``sqpmethod`` with the ``qrqp`` QP solver and a Gauss-Newton Hessian (the cost is a sum
of squares, so every QP is convex), warm-started from the previous solution shifted by one
period (the multipliers are reused unshifted). If the solver reports failure, the
controller applies the shifted previous plan instead (kept inside the input and rate
limits) and counts the failure in ``solver_failures``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.base import ControllerInput
from plant.dynamics import casadi_rk4, speed_input
from plant.params import ModelParams

#: Reference channels per horizon step in the parameter vector: x, y, cos psi, sin psi, v, omega.
_REF_WIDTH = 6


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
        QP solver of the SQP, a key of :data:`QP_OPTIONS`.

    Attributes
    ----------
    solve_times : list of float
        Wall time of every solver call since the last reset, s.
    solver_failures : int
        Solves that failed since the last reset (the shifted plan was applied instead).
    """

    def __init__(
        self,
        params: ModelParams,
        horizon: int = 20,
        dt: float = 0.1,
        weights: NMPCWeights | None = None,
        max_iter: int = 10,
        qpsol: str = "qrqp",
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 shooting interval, got {horizon}")
        self.name = "nmpc"
        self.params = params
        self.horizon = horizon
        self.dt = dt
        self.weights = weights or NMPCWeights()
        self._solver, self._lbg, self._ubg, self._lbw, self._ubw = self._build(max_iter, qpsol)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Drop the warm start and the last input; clear the counters (``seed`` unused)."""
        self.solver_failures = 0
        self.solve_times: list[float] = []
        self._u_last = np.zeros(2)
        self._states: np.ndarray | None = None  # (N+1, 5) plan, None until the first solve
        self._inputs = np.zeros((self.horizon, 2))
        self._lam_g = np.zeros(self._lbg.size)
        self._lam_w = np.zeros(self._lbw.size)

    def act(self, obs: ControllerInput) -> np.ndarray:
        """Solve the NLP from the estimate and return the first input ``[u_v, u_omega]``."""
        ref = np.asarray(obs.reference.state(obs.t + self.dt * np.arange(self.horizon + 1)))
        state = np.array(obs.estimate, dtype=float)
        if self._states is None:
            self._cold_start(state, ref)
        else:
            state[2] = _same_branch(state[2], self._states[0, 2])
            self._states[0] = state
        params = np.concatenate([state, self._u_last, self._reference_channels(ref).ravel()])
        bounds = self._input_bounds()
        started = time.perf_counter()
        sol = self._solver(
            x0=self._pack(),
            p=params,
            lbg=self._lbg,
            ubg=self._ubg,
            lam_x0=self._lam_w,
            lam_g0=self._lam_g,
            **bounds,
        )
        self.solve_times.append(time.perf_counter() - started)
        if self._solver.stats()["success"]:
            self._unpack(sol)
        else:  # the warm start already is the previous plan shifted by one period
            self.solver_failures += 1
        u = np.clip(self._inputs[0], bounds["lbx"][5:7], bounds["ubx"][5:7])
        self._u_last = u
        self._shift()
        return u

    # -- building the NLP (once) ------------------------------------------------------------

    def _build(self, max_iter: int, qpsol: str):
        """Symbolic NLP and its ``sqpmethod``/``qrqp`` solver; returns solver and bounds."""
        n, limits = self.horizon, self.params.limits
        step = casadi_rk4(self.params, dt=self.dt)
        states = ca.SX.sym("s", 5, n + 1)
        inputs = ca.SX.sym("u", 2, n)
        s_hat, u_last = ca.SX.sym("s_hat", 5), ca.SX.sym("u_last", 2)
        ref = ca.SX.sym("ref", _REF_WIDTH, n + 1)
        shooting = [states[:, 0] - s_hat]
        shooting += [states[:, k + 1] - step(states[:, k], inputs[:, k]) for k in range(n)]
        rates = ca.horzcat(inputs[:, 0] - u_last, ca.diff(inputs, 1, 1))
        residuals = self._residuals(states, inputs, rates, ref)
        nlp = {
            "x": self._decision(states, inputs),
            "p": ca.vertcat(s_hat, u_last, ca.vec(ref)),
            "f": ca.sumsqr(residuals),
            "g": ca.vertcat(*shooting, ca.vec(rates[:, 1:])),
        }
        options = _solver_options(max_iter, qpsol)
        options["hess_lag"] = _gauss_newton_hessian(nlp, residuals)
        solver = ca.nlpsol("nmpc", "sqpmethod", nlp, options)
        rate_bound = np.tile([limits.dv_max, limits.domega_max], n - 1)
        lbg = np.concatenate([np.zeros(5 * (n + 1)), -rate_bound])
        ubg = np.concatenate([np.zeros(5 * (n + 1)), rate_bound])
        u_bound = np.array([limits.v_max, limits.omega_max])
        big = np.full(5, np.inf)
        ubw = self._pack_arrays(np.tile(big, (n + 1, 1)), np.tile(u_bound, (n, 1)))
        return solver, lbg, ubg, -ubw, ubw

    def _residuals(self, states, inputs, rates, ref):
        """Weighted residuals ``r`` of the cost ``sum r^2`` (module docstring), symbolic."""
        w = self.weights
        tracked, r_next = states[:, 1:], ref[:, 1:]
        u_ss = ca.vertcat(*speed_input(self.params.beta, ref[4, :-1], ref[5, :-1]))
        terms = [
            (w.position, tracked[0:2, :] - r_next[0:2, :]),
            (w.heading, ca.cos(tracked[2, :]) - r_next[2, :]),
            (w.heading, ca.sin(tracked[2, :]) - r_next[3, :]),
            (w.speed, tracked[3, :] - r_next[4, :]),
            (w.effort[0], inputs[0, :] - u_ss[0, :]),
            (w.effort[1], inputs[1, :] - u_ss[1, :]),
            (w.rate[0], rates[0, :]),
            (w.rate[1], rates[1, :]),
        ]
        return ca.vertcat(*(math.sqrt(weight) * ca.vec(term) for weight, term in terms))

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

    def _reference_channels(self, ref: np.ndarray) -> np.ndarray:
        """``(N+1, 5)`` reference states -> ``(N+1, 6)`` rows of x, y, cos, sin, v, omega."""
        psi = ref[:, 2]
        return np.column_stack([ref[:, :2], np.cos(psi), np.sin(psi), ref[:, 3:5]])

    def _input_bounds(self) -> dict:
        """Variable bounds, with the first rate limit folded into the bounds of ``u_0``.

        As a constraint ``|u_0 - u_-1| <= du`` would be parallel to the bound on ``u_0``;
        when both are active the QP's active set is degenerate and ``qrqp`` stalls.
        """
        limits = self.params.limits
        rate = np.array([limits.dv_max, limits.domega_max])
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[5:7] = np.maximum(lbw[5:7], self._u_last - rate)
        ubw[5:7] = np.minimum(ubw[5:7], self._u_last + rate)
        return {"lbx": lbw, "ubx": ubw}

    def _cold_start(self, state: np.ndarray, ref: np.ndarray) -> None:
        """First guess after a reset: the reference itself, starting from the estimate."""
        state[2] = _same_branch(state[2], ref[0, 2])
        self._states = ref.copy()
        self._states[0] = state
        self._inputs = np.column_stack(speed_input(self.params.beta, ref[:-1, 3], ref[:-1, 4]))
        self._clip_inputs()

    def _pack(self) -> np.ndarray:
        return self._pack_arrays(self._states, self._inputs)

    def _unpack(self, sol) -> None:
        """Store the optimal plan and multipliers as the next warm start."""
        w = np.asarray(sol["x"]).ravel()
        body = w[: 7 * self.horizon].reshape(self.horizon, 7)
        self._states = np.vstack([body[:, :5], w[7 * self.horizon :]])
        self._inputs = body[:, 5:].copy()
        self._lam_g = np.asarray(sol["lam_g"]).ravel()
        self._lam_w = np.asarray(sol["lam_x"]).ravel()

    def _shift(self) -> None:
        """Advance the plan by one period, repeating its last state and input."""
        self._states = np.vstack([self._states[1:], self._states[-1:]])
        self._inputs = np.vstack([self._inputs[1:], self._inputs[-1:]])
        self._clip_inputs()

    def _clip_inputs(self) -> None:
        self._inputs = self.params.limits.clip(self._inputs)


def _same_branch(angle: float, target: float) -> float:
    """``angle`` shifted by a multiple of 2 pi to lie within pi of ``target``, rad."""
    return float(angle + 2.0 * np.pi * np.round((target - angle) / (2.0 * np.pi)))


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
}


def _solver_options(max_iter: int, qpsol: str) -> dict:
    """``sqpmethod`` options: every print silenced, failures reported rather than raised."""
    if qpsol not in QP_OPTIONS:
        raise ValueError(f"unsupported QP solver {qpsol!r}; supported: {', '.join(QP_OPTIONS)}")
    return {
        "qpsol": qpsol,
        "qpsol_options": QP_OPTIONS[qpsol],
        "max_iter": max_iter,
        "tol_pr": 1e-6,  # shooting gaps, in state units
        "tol_du": 1e-4,  # Gauss-Newton converges linearly: 1e-6 costs iterations, not accuracy
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "print_time": False,
        "error_on_fail": False,
        "show_eval_warnings": False,  # a NaN estimate is a reported failure, not a print
    }
