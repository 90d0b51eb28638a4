"""Kinematics of the tracked point, shared by the PI and sliding-mode laws.

The state's position ``p = (x, y)`` is the point whose lateral body-frame speed is
``x_c omega``, so

    p' = A(psi) eta,   A(psi) = [[cos psi, -x_c sin psi],
                                 [sin psi,  x_c cos psi]],   eta = (v, omega),

with ``det A = x_c``, invertible for ``x_c != 0``:
``A^-1 = [[cos psi, sin psi], [-sin psi / x_c, cos psi / x_c]]``.
"""

from __future__ import annotations

import math

import numpy as np

#: Step of the central difference that gives the reference's tangential acceleration, s.
_REF_DIFF_STEP = 0.01


def point_velocity(psi: float, v: float, omega: float, x_c: float) -> np.ndarray:
    """``p' = A(psi) eta = (v cos psi - x_c omega sin psi, v sin psi + x_c omega cos psi)``,
    m/s, for heading ``psi`` (rad), speeds ``v`` (m/s), ``omega`` (rad/s) and ``x_c`` (m)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([v * c - x_c * omega * s, v * s + x_c * omega * c])


def inverse_point_jacobian(psi: float, x_c: float) -> np.ndarray:
    """``A(psi)^-1`` (2, 2): point velocity (m/s) -> speeds ``(v, omega)`` (m/s, rad/s)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s], [-s / x_c, c / x_c]])


def reference_point_motion(reference, t: float) -> tuple[float, ...]:
    """Position, velocity and acceleration of the reference point at ``t``.

    ``p_r' = v_r (cos psi_r, sin psi_r)`` and ``p_r'' = v_r' (cos, sin) + v_r omega_r
    (-sin, cos)``, with ``v_r'`` from a central difference of the reference's speed. At a
    heading step (square corner) ``omega_r = 0`` and ``p_r''`` stays finite.

    Returns
    -------
    tuple of 6 floats
        ``(x_r, y_r, x_r', y_r', x_r'', y_r'')`` in m, m/s, m/s^2.
    """
    h = _REF_DIFF_STEP
    rows = reference.state(np.array([t, t - h, t + h]))
    x_r, y_r, psi_r, v_r, omega_r = (float(c) for c in rows[0])
    dv_r = float(rows[2, 3] - rows[1, 3]) / (2.0 * h)
    c, s = math.cos(psi_r), math.sin(psi_r)
    return x_r, y_r, v_r * c, v_r * s, dv_r * c - v_r * omega_r * s, dv_r * s + v_r * omega_r * c
