"""SSMR dynamics (paper Eq. 10) with terrain slip, from one definition for NumPy, floats and CasADi.

State ``s = [x, y, psi, v, omega]``: position of the reference point in the world frame (m),
heading (rad), and the traction speeds that the robot's low-level speed loops regulate:
forward speed ``v`` (m/s) and turning speed ``omega`` (rad/s). Input ``u = [u_v, u_omega]``:
the commanded traction speeds (m/s, rad/s).

Slip separates what the wheels do from what the chassis does. With slip parameters
``(i, i_yaw, v_drift, c_roll, d_v, d_omega)`` the chassis ground velocity in the body frame is

    u_g = (1 - i) v,   r_g = (1 - i_yaw) omega,   w_g = x_c r_g + v_drift

and the model reads

    x'     = u_g cos psi - w_g sin psi
    y'     = u_g sin psi + w_g cos psi
    psi'   = r_g
    v'     = (b3/b1) omega^2 - (b4/b1) v + u_v/b1 - c_roll tanh(v / v_eps) + d_v
    omega' = -(b5/b2) v omega - (b6/b2) omega + u_omega/b2 + d_omega

With all slip parameters zero this is exactly paper Eq. 10 with d = 0, and the lateral
(non-holonomic) constraint ``-x' sin psi + y' cos psi - x_c psi' = v_drift`` holds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from plant.params import ModelParams

STATE_NAMES = ("x", "y", "psi", "v", "omega")
INPUT_NAMES = ("u_v", "u_omega")
SLIP_NAMES = ("slip_ratio", "yaw_slip", "lateral_drift", "rolling_resistance", "d_v", "d_omega")
#: Speed scale of the smooth sign in the rolling-resistance term, m/s.
ROLLING_V_EPS = 0.02
#: Zero slip, the nominal model.
NO_SLIP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

_FLOAT_MATH = SimpleNamespace(cos=math.cos, sin=math.sin, tanh=math.tanh)
_NUMPY_MATH = SimpleNamespace(cos=np.cos, sin=np.sin, tanh=np.tanh)


def rhs_components(s, u, coefficients, x_c, slip, lib):
    """The one definition of the model: time derivatives as a tuple of 5 expressions.

    ``s``, ``u``, ``slip`` are sequences of components (floats, NumPy arrays of any common
    shape, or CasADi symbols); ``coefficients`` come from :func:`model_coefficients`;
    ``lib`` supplies ``cos``, ``sin`` and ``tanh`` for that type.
    """
    _, _, psi, v, omega = s
    u_v, u_omega = u
    a3, a4, a_u, a5, a6, a_w = coefficients
    i_long, i_yaw, v_drift, c_roll, d_v, d_omega = slip
    u_g = (1.0 - i_long) * v
    r_g = (1.0 - i_yaw) * omega
    w_g = x_c * r_g + v_drift
    cos_psi, sin_psi = lib.cos(psi), lib.sin(psi)
    return (
        u_g * cos_psi - w_g * sin_psi,
        u_g * sin_psi + w_g * cos_psi,
        r_g,
        a3 * omega * omega - a4 * v + a_u * u_v - c_roll * lib.tanh(v / ROLLING_V_EPS) + d_v,
        -a5 * v * omega - a6 * omega + a_w * u_omega + d_omega,
    )


def model_coefficients(beta) -> tuple:
    """(b3/b1, b4/b1, 1/b1, b5/b2, b6/b2, 1/b2): the coefficients of the speed equations."""
    b1, b2, b3, b4, b5, b6 = beta
    return (b3 / b1, b4 / b1, 1.0 / b1, b5 / b2, b6 / b2, 1.0 / b2)


def speed_input(beta, v, omega, dv=0.0, domega=0.0) -> tuple:
    """The input that gives the speed rates ``(dv, domega)`` at speeds ``(v, omega)``.

    The speed equations of paper Eq. 10 (no slip, no rolling resistance, d = 0) solved for u:

        u_v     = b1 v'     + b4 v     - b3 omega^2
        u_omega = b2 omega' + b6 omega + b5 v omega

    (m/s, rad/s). With ``dv = domega = 0`` it is the steady-state input that holds the
    speeds. The PI and sliding-mode laws use it as their inverse dynamics, the NMPC as its
    effort reference; floats, NumPy arrays and CasADi expressions alike.
    """
    b1, b2, b3, b4, b5, b6 = beta
    return b1 * dv + b4 * v - b3 * omega**2, b2 * domega + b6 * omega + b5 * v * omega


def rhs(state, u, params: ModelParams, slip=NO_SLIP) -> np.ndarray:
    """Time derivative ds/dt for NumPy arrays batched over leading axes.

    Parameters
    ----------
    state : array, shape (..., 5)
    u : array, shape (..., 2)
    params : ModelParams
    slip : array, shape (..., 6) or (6,)
        Slip parameters in the order of ``SLIP_NAMES``.

    Returns
    -------
    array, shape (..., 5)
    """
    state, u, slip = _as_batch(state, u, slip)
    comps = rhs_components(
        _split(state),
        _split(u),
        model_coefficients(params.beta),
        params.x_c,
        _split(slip),
        _NUMPY_MATH,
    )
    return np.stack(np.broadcast_arrays(*comps), axis=-1)


def rk4_step(state, u, params: ModelParams, slip=NO_SLIP, dt: float = 0.1, substeps: int = 4):
    """Advance the NumPy state over one control period ``dt`` (s) with RK4 sub-steps.

    The input and slip are held constant over the period (zero-order hold).
    Shapes as for :func:`rhs`; returns an array of the state's shape.
    """
    state, u, slip = _as_batch(state, u, slip)
    _check_step(dt, substeps)
    us, slips = _split(u), _split(slip)

    coeffs = model_coefficients(params.beta)

    def f(comps):
        return rhs_components(comps, us, coeffs, params.x_c, slips, _NUMPY_MATH)

    comps = _rk4(f, _split(state), dt / substeps, substeps)
    return np.stack(np.broadcast_arrays(*comps), axis=-1)


def rk4_step_scalar(state, u, params: ModelParams, slip=NO_SLIP, dt=0.1, substeps=4):
    """Fast path of :func:`rk4_step` for one robot with plain floats; returns a tuple of 5."""

    coeffs = model_coefficients(params.beta)

    def f(comps):
        return rhs_components(comps, u, coeffs, params.x_c, slip, _FLOAT_MATH)

    return _rk4(f, tuple(state), dt / substeps, substeps)


def _rk4(f: Callable, comps, h: float, substeps: int) -> tuple:
    """Classic fourth-order Runge-Kutta on sequences of components (floats or arrays)."""
    for _ in range(substeps):
        k1 = f(comps)
        k2 = f([c + 0.5 * h * k for c, k in zip(comps, k1)])
        k3 = f([c + 0.5 * h * k for c, k in zip(comps, k2)])
        k4 = f([c + h * k for c, k in zip(comps, k3)])
        comps = [
            c + (h / 6.0) * (a + 2.0 * b + 2.0 * bb + d)
            for c, a, b, bb, d in zip(comps, k1, k2, k3, k4)
        ]
    return tuple(comps)


def casadi_rhs(params: ModelParams, with_slip: bool = False):
    """CasADi function ``f(s, u[, slip]) -> ds/dt`` built from :func:`rhs_components`.

    The NMPC uses the nominal model (``with_slip=False``): it knows neither slip nor a
    parameter change.
    """
    import casadi as ca

    s = ca.SX.sym("s", 5)
    u = ca.SX.sym("u", 2)
    slip = ca.SX.sym("slip", 6) if with_slip else ca.DM(NO_SLIP)
    lib = SimpleNamespace(cos=ca.cos, sin=ca.sin, tanh=ca.tanh)
    comps = rhs_components(
        [s[i] for i in range(5)],
        [u[0], u[1]],
        model_coefficients(params.beta),
        params.x_c,
        [slip[i] for i in range(6)],
        lib,
    )
    inputs = [s, u, slip] if with_slip else [s, u]
    names = ["s", "u", "slip"] if with_slip else ["s", "u"]
    return ca.Function("ssmr_rhs", inputs, [ca.vertcat(*comps)], names, ["ds"])


def casadi_rk4(params: ModelParams, dt: float = 0.1, substeps: int = 4, with_slip: bool = False):
    """CasADi function ``F(s, u[, slip]) -> s_next``: RK4 over one period, slip held.

    The nominal NMPC uses ``with_slip=False``; a controller that estimates slip passes its
    estimate as the third argument (order of ``SLIP_NAMES``).
    """
    import casadi as ca

    _check_step(dt, substeps)
    f = casadi_rhs(params, with_slip)
    s = ca.SX.sym("s", 5)
    u = ca.SX.sym("u", 2)
    extra = [ca.SX.sym("slip", 6)] if with_slip else []
    h = dt / substeps
    x = s
    for _ in range(substeps):
        k1 = f(x, u, *extra)
        k2 = f(x + 0.5 * h * k1, u, *extra)
        k3 = f(x + 0.5 * h * k2, u, *extra)
        k4 = f(x + h * k3, u, *extra)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    names = ["s", "u", "slip"][: 2 + len(extra)]
    return ca.Function("ssmr_rk4", [s, u, *extra], [x], names, ["s_next"])


def continuous_jacobians(state, params: ModelParams):
    """Jacobians A = df/ds (5 x 5) and B = df/du (5 x 2) of the nominal model at ``state``."""
    _, _, psi, v, omega = (float(c) for c in state)
    a3, a4, a_u, a5, a6, a_w = model_coefficients(params.beta)
    x_c = params.x_c
    c, s = math.cos(psi), math.sin(psi)
    a = np.zeros((5, 5))
    a[0, 2:] = (-v * s - x_c * omega * c, c, -x_c * s)
    a[1, 2:] = (v * c - x_c * omega * s, s, x_c * c)
    a[2, 4] = 1.0
    a[3, 3:] = (-a4, 2.0 * a3 * omega)
    a[4, 3:] = (-a5 * omega, -a5 * v - a6)
    b = np.zeros((5, 2))
    b[3, 0] = a_u
    b[4, 1] = a_w
    return a, b


def jacobians(state, u, params: ModelParams, dt: float = 0.1):
    """Jacobians of one control period s[k+1] = Phi(s[k], u[k]) for the EKF covariance.

    With the continuous Jacobians A, B at s[k], the period's transition is approximated by
    the fourth-order series of the matrix exponential (what one RK4 step gives for a
    linear system):

        F = I + A dt + (A dt)^2/2 + (A dt)^3/6 + (A dt)^4/24
        G = (I + A dt/2 + (A dt)^2/6 + (A dt)^3/24) B dt

    (explicit Euler, F = I + A dt, under-propagates the speed covariance by ~10 % at
    dt = 0.1 s because b4/b1 is about 3.8/s.) ``u`` is unused: the model is affine in u.

    Returns
    -------
    F : array (5, 5), G : array (5, 2)
    """
    del u
    a, b = continuous_jacobians(state, params)
    ad = a * dt
    ad2 = ad @ ad
    ad3 = ad2 @ ad
    eye = np.eye(5)
    f = eye + ad + ad2 / 2.0 + ad3 / 6.0 + ad3 @ ad / 24.0
    g = (eye + ad / 2.0 + ad2 / 6.0 + ad3 / 24.0) @ b * dt
    return f, g


def _split(arr: np.ndarray) -> tuple:
    return tuple(arr[..., i] for i in range(arr.shape[-1]))


def _as_batch(state, u, slip):
    state = _checked(state, 5, "state")
    u = _checked(u, 2, "input u")
    slip = _checked(slip, 6, "slip")
    return state, u, slip


def _checked(arr, width: int, what: str) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != width:
        raise ValueError(f"{what} must have a last axis of length {width}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains NaN or inf: {arr!r}"[:200])
    return arr


def _check_step(dt: float, substeps: int) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
