"""The one angle wrap of the toolkit (EKF, metrics, observations, rewards, paths).

.. math::
    \\operatorname{wrap}(a) = \\pi - \\left( (\\pi - a) \\bmod 2\\pi \\right) \\in (-\\pi, \\pi]

with the floored modulo (result in [0, 2 pi)), so ``+pi`` stays ``+pi`` and ``-pi`` maps to
``+pi``. It is the EKF's form, kept so that every closed-loop run reproduces bit for bit;
its cost is rounding: ``wrap(a)`` of an angle already in range can differ from ``a`` by the
spacing of floats near pi (4.4e-16 rad).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(angle):
    """Wrap angles (rad) into (-pi, pi] by the formula of the module docstring.

    Parameters
    ----------
    angle : float or array_like
        Angles, rad.

    Returns
    -------
    float or numpy.ndarray
        A float for a float (the per-step fast path), else an array of ``angle``'s shape.
    """
    if isinstance(angle, float):
        return wrap_scalar(angle)
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), TWO_PI)


def wrap_scalar(angle: float) -> float:
    """:func:`wrap_angle` of one float (plain arithmetic, so numba compiles it too)."""
    return math.pi - (math.pi - angle) % TWO_PI
