"""The SSMR model (Alcayaga et al. 2025, Eq. 10) with terrain slip, defined once: :func:`make_rhs`.

:mod:`plant.dynamics` integrates it for NumPy, floats and CasADi, and :mod:`plant.kernels`
compiles the same closure with numba; both import it from here, so neither imports the other
at module level.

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

With all slip parameters zero this is exactly their Eq. 10 with d = 0, and the lateral
(non-holonomic) constraint ``-x' sin psi + y' cos psi - x_c psi' = v_drift`` holds.
"""

from __future__ import annotations

from collections.abc import Callable

STATE_NAMES = ("x", "y", "psi", "v", "omega")
INPUT_NAMES = ("u_v", "u_omega")
SLIP_NAMES = ("slip_ratio", "yaw_slip", "lateral_drift", "rolling_resistance", "d_v", "d_omega")
#: Speed scale of the smooth sign in the rolling-resistance term, m/s.
ROLLING_V_EPS = 0.02
#: Zero slip, the nominal model.
NO_SLIP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: Implementations of the batched RK4 (:func:`rk4_step_rows`).
KERNELS = ("numpy", "numba")


def make_rhs(cos, sin, tanh) -> Callable:
    """The one definition of the model, for the given ``cos``, ``sin`` and ``tanh``.

    Returns ``components(s, u, coefficients, x_c, slip)``: the time derivatives as a tuple
    of 5 expressions. ``s``, ``u``, ``slip`` are sequences of components (floats, NumPy
    arrays of any common shape, or CasADi symbols); ``coefficients`` come from
    :func:`model_coefficients`. The functions are free variables of the closure, so the
    numba kernels (:mod:`plant.kernels`) compile this same closure.
    """

    def components(s, u, coefficients, x_c, slip):
        _, _, psi, v, omega = s
        u_v, u_omega = u
        a3, a4, a_u, a5, a6, a_w = coefficients
        i_long, i_yaw, v_drift, c_roll, d_v, d_omega = slip
        u_g = (1.0 - i_long) * v
        r_g = (1.0 - i_yaw) * omega
        w_g = x_c * r_g + v_drift
        cos_psi, sin_psi = cos(psi), sin(psi)
        return (
            u_g * cos_psi - w_g * sin_psi,
            u_g * sin_psi + w_g * cos_psi,
            r_g,
            a3 * omega * omega - a4 * v + a_u * u_v - c_roll * tanh(v / ROLLING_V_EPS) + d_v,
            -a5 * v * omega - a6 * omega + a_w * u_omega + d_omega,
        )

    return components
