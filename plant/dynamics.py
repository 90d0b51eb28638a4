"""SSMR dynamics (Alcayaga et al. 2025, Eq. 10) with terrain slip for NumPy, floats, CasADi
and numba.

The model itself, with its state, input, slip parameters and equations, is
:func:`plant.model.make_rhs`; this module integrates it (RK4), gives its Jacobians, its
CasADi form and its inverse for the speeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from plant.model import (  # noqa: F401  (the model's names, re-exported)
    INPUT_NAMES,
    KERNELS,
    NO_SLIP,
    ROLLING_V_EPS,
    SLIP_NAMES,
    STATE_NAMES,
    make_rhs,
)
from plant.params import ModelParams

_FLOAT_RHS = make_rhs(math.cos, math.sin, math.tanh)
_NUMPY_RHS = make_rhs(np.cos, np.sin, np.tanh)


def model_coefficients(beta) -> tuple:
    """(b3/b1, b4/b1, 1/b1, b5/b2, b6/b2, 1/b2): the coefficients of the speed equations."""
    b1, b2, b3, b4, b5, b6 = beta
    return (b3 / b1, b4 / b1, 1.0 / b1, b5 / b2, b6 / b2, 1.0 / b2)


def speed_input(beta, v, omega, dv=0.0, domega=0.0) -> tuple:
    """The input that gives the speed rates ``(dv, domega)`` at speeds ``(v, omega)``.

    The speed equations (Alcayaga et al. 2025, Eq. 10; no slip, no rolling resistance,
    d = 0) solved for u:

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
    comps = _NUMPY_RHS(
        _split(state), _split(u), model_coefficients(params.beta), params.x_c, _split(slip)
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
        return _NUMPY_RHS(comps, us, coeffs, params.x_c, slips)

    comps = _rk4(f, _split(state), dt / substeps, substeps)
    return np.stack(np.broadcast_arrays(*comps), axis=-1)


def rk4_step_rows(
    rows, u_rows, coefficient_rows, x_c, slip_rows, dt=0.1, substeps=4, kernel="numpy"
):
    """Advance B robots, each with its own parameters, over one control period ``dt`` (s).

    The batch is a structure of arrays: each component is one contiguous row, robots along
    the last axis, which is what both kernels run fastest on.

    Parameters
    ----------
    rows : array (5, B)
        States [x, y, psi, v, omega] of the B robots (m, m, rad, m/s, rad/s).
    u_rows : array (2, B)
        Inputs [u_v, u_omega] held over the period.
    coefficient_rows : array (6, B)
        :func:`model_coefficients` of each robot's beta.
    x_c : array (B,)
        ICR offsets, m.
    slip_rows : array (6, B)
        Slip parameters in the order of ``SLIP_NAMES``, held over the period.
    kernel : {"numpy", "numba"}
        "numpy": :func:`make_rhs` on NumPy rows. "numba": the same closure compiled by
        :mod:`plant.kernels` (needs the optional ``fast`` extra; headings beyond its
        ``PSI_LIMIT`` run on NumPy); equal to rounding.

    Returns
    -------
    array (5, B), a new array.
    """
    _check_step(dt, substeps)
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {KERNELS}")
    if kernel == "numba":
        from plant import kernels

        if kernels.in_range(rows[2]):
            return kernels.rk4_rows(rows, u_rows, coefficient_rows, x_c, slip_rows, dt, substeps)
    us, coeffs, slips = tuple(u_rows), tuple(coefficient_rows), tuple(slip_rows)

    def f(comps):
        return _NUMPY_RHS(comps, us, coeffs, x_c, slips)

    return np.array(_rk4(f, tuple(rows), dt / substeps, substeps))


def rk4_step_scalar(
    state, u, params: ModelParams, slip=NO_SLIP, dt=0.1, substeps=4, kernel="numpy"
):
    """Fast path of :func:`rk4_step` for one robot with plain floats; returns a tuple of 5.

    ``kernel="numba"`` runs :func:`plant.kernels.rk4_scalar`, the same numbers bit for bit.
    """
    step = scalar_stepper(params, kernel)
    floats = (tuple(map(float, state)), (float(u[0]), float(u[1])), tuple(map(float, slip)))
    return step(*floats, dt, substeps)


def scalar_stepper(params: ModelParams, kernel: str = "numpy") -> Callable:
    """:func:`rk4_step_scalar` with the parameters and the kernel bound, for a plant's loop:
    ``step(state, u, slip, dt, substeps)`` with tuples of floats (5, 2 and 6)."""
    coeffs = model_coefficients(params.beta)
    x_c = params.x_c
    if kernel == "numba":
        from plant import kernels

        compiled = kernels.rk4_scalar

        def step(state, u, slip, dt, substeps):
            return compiled(state, u, coeffs, x_c, slip, dt, substeps)

        return step

    def step(state, u, slip, dt, substeps):
        def f(comps):
            return _FLOAT_RHS(comps, u, coeffs, x_c, slip)

        return _rk4(f, state, dt / substeps, substeps)

    return step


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
    """CasADi function ``f(s, u[, slip]) -> ds/dt`` built from :func:`make_rhs`.

    The NMPC uses the nominal model (``with_slip=False``): it knows neither slip nor a
    parameter change.
    """
    import casadi as ca

    s = ca.SX.sym("s", 5)
    u = ca.SX.sym("u", 2)
    slip = ca.SX.sym("slip", 6) if with_slip else ca.DM(NO_SLIP)
    comps = make_rhs(ca.cos, ca.sin, ca.tanh)(
        [s[i] for i in range(5)],
        [u[0], u[1]],
        model_coefficients(params.beta),
        params.x_c,
        [slip[i] for i in range(6)],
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
    coeffs = model_coefficients(params.beta)
    a = np.zeros((5, 5))
    a[:, 2:] = _state_jacobian_columns(math.cos(psi), math.sin(psi), v, omega, coeffs, params.x_c)
    b = np.zeros((5, 2))
    b[3, 0] = coeffs[2]
    b[4, 1] = coeffs[5]
    return a, b


#: Nonzero entries of the psi, v, omega columns of A, as flat indices of a (5, 3) block.
_A_COLUMN_ENTRIES = np.array([0, 1, 2, 3, 4, 5, 8, 10, 11, 13, 14])


def _state_jacobian_columns(cos_psi, sin_psi, v, omega, coefficients, x_c) -> np.ndarray:
    """Columns psi, v, omega of A = df/ds (nominal model); its x and y columns are zero.

    (5, 3) for floats, (B, 5, 3) for arrays (B,) (a contiguous array either way).
    """
    a3, a4, _, a5, a6, _ = coefficients
    entries = (
        -v * sin_psi - x_c * omega * cos_psi,
        cos_psi,
        -x_c * sin_psi,
        v * cos_psi - x_c * omega * sin_psi,
        sin_psi,
        x_c * cos_psi,
        1.0,
        -a4,
        2.0 * a3 * omega,
        -a5 * omega,
        -a5 * v - a6,
    )
    if isinstance(cos_psi, float):
        columns = np.zeros(15)
        columns[_A_COLUMN_ENTRIES] = entries
        return columns.reshape(5, 3)
    rows = np.zeros((15, len(cos_psi)))
    for index, entry in zip(_A_COLUMN_ENTRIES, entries, strict=True):
        rows[index] = entry
    return np.ascontiguousarray(rows.T).reshape(-1, 5, 3)


def jacobians(state, u, params: ModelParams, dt: float = 0.1):
    """Jacobians of one control period s[k+1] = Phi(s[k], u[k]) for the EKF covariance.

    With the continuous Jacobians A, B at s[k], the period's transition is approximated by
    the fourth-order series of the matrix exponential (what one RK4 step gives for a
    linear system):

        F = I + A dt + (A dt)^2/2 + (A dt)^3/6 + (A dt)^4/24
        G = (I + A dt/2 + (A dt)^2/6 + (A dt)^3/24) B dt

    (explicit Euler, F = I + A dt, under-propagates the speed covariance by ~10 % at
    dt = 0.1 s because b4/b1 is about 3.8/s.) ``u`` is unused: the model is affine in u.
    F comes from :func:`transition_matrices`.

    Returns
    -------
    F : array (5, 5), G : array (5, 2)
    """
    del u
    _, _, psi, v, omega = (float(c) for c in state)
    f = transition_matrices(psi, v, omega, model_coefficients(params.beta), params.x_c, dt)
    a, b = continuous_jacobians(state, params)
    ad = a * dt
    ad2 = ad @ ad
    g = (np.eye(5) + ad / 2.0 + ad2 / 6.0 + ad2 @ ad / 24.0) @ b * dt
    return f, g


def transition_matrices(psi, v, omega, coefficients, x_c, dt: float = 0.1) -> np.ndarray:
    """F = I + A dt + (A dt)^2/2 + (A dt)^3/6 + (A dt)^4/24 of :func:`jacobians`, for one
    robot (floats: (5, 5)) or B robots (arrays (B,), coefficients (6, B): (B, 5, 5)).

    Parameters
    ----------
    psi, v, omega : float or array (B,)
        Heading (rad), traction speeds (m/s, rad/s) where the model is linearised.
    coefficients : 6 floats or array (6, B)
        :func:`model_coefficients` of each robot.
    x_c : float or array (B,)
        ICR offset, m.
    dt : float
        Control period, s.
    """
    cos, sin = (math.cos, math.sin) if isinstance(psi, float) else (np.cos, np.sin)
    columns = _state_jacobian_columns(cos(psi), sin(psi), v, omega, coefficients, x_c)
    a = np.zeros((*columns.shape[:-2], 5, 5))
    a[..., :, 2:] = columns
    ad = a * dt
    ad2 = ad @ ad
    ad3 = ad2 @ ad
    return _EYE5 + ad + ad2 / 2.0 + ad3 / 6.0 + ad3 @ ad / 24.0


_EYE5 = np.eye(5)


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
