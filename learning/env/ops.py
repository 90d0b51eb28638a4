"""The few math functions the episode, observation and reward formulas call, for one robot
(Python floats, :mod:`math`) or for N robots (arrays (N,), NumPy).

The formulas of :mod:`learning.env.episode`, :mod:`learning.env.observations` and
:mod:`learning.env.reward` are written once over *components* (``state[0]`` is x: a float
for one robot, an array (N,) for N robots) and pick their functions by :func:`ops_of`, so
the single env and a deployed agent run them on floats (fast, and bit for bit what they
always computed) and the vector env on arrays. On this toolkit's NumPy builds ``np.cos``,
``np.sin`` and ``np.exp`` return libm's values, so the two agree to the last bit but for
``hypot`` (1 ulp at most).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np


class Ops(NamedTuple):
    """cos, sin, exp, hypot, the elementwise maximum of two values and ``a and not b`` of
    two truth values."""

    cos: Callable
    sin: Callable
    exp: Callable
    hypot: Callable
    maximum: Callable
    and_not: Callable


def _and_not_floats(a: bool, b: bool) -> bool:
    return a and not b


def _and_not_arrays(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a & ~b


FLOATS = Ops(math.cos, math.sin, math.exp, math.hypot, max, _and_not_floats)
ARRAYS = Ops(np.cos, np.sin, np.exp, np.hypot, np.maximum, _and_not_arrays)


def ops_of(value) -> Ops:
    """:data:`FLOATS` for a float (NumPy's float64 included), else :data:`ARRAYS`."""
    return FLOATS if isinstance(value, float) else ARRAYS
