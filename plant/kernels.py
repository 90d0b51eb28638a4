"""Optional compiled RK4 (numba, the ``fast`` extra), from the one model definition.

The kernels compile the closure of :func:`plant.dynamics.make_rhs` itself, so there is no
second copy of the model. :func:`rk4_scalar` (one robot) calls libm like the interpreted
path and matches it bit for bit. :func:`rk4_rows` (B robots) swaps ``cos``, ``sin`` and
``tanh`` for the versions below, which the compiler can vectorise across robots (calls
into libm cannot be, and cost most of the time); sin and cos are within 2.3e-16 of libm's,
tanh within 3 units in the last place:

    sin, cos:  x = j pi/2 + r, |r| <= pi/4 (Cody-Waite: pi/2 = C1 + C2 + C3, C1 and C2 of
               33 bits, so j C1 and j C2 are exact for |j| < 2^20), then the Taylor series
               of sin r to r^17 and of cos r to r^18 (truncation < 1e-19) and the quadrant
               j mod 4 picks +-sin r or +-cos r.
    tanh:      tanh t = -m / (2 + m) with m = expm1(-2 |t|), sign restored;
               expm1(y) = 2^n (1 + p) - 1, y = n ln2 + r, |r| <= ln2/2, p the Taylor series
               of expm1 r to r^13; tanh is exactly +-1 in double beyond |t| = 22.

The reduction is exact for |x| < 2^19 pi/2 (about 8e5 rad); :func:`rk4_rows` takes headings
up to :data:`PSI_LIMIT` and :func:`plant.dynamics.rk4_step_rows` runs the NumPy kernel beyond.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext
from fractions import Fraction

import numpy as np

from plant.model import KERNELS, make_rhs

try:
    import numba
    from numba.extending import register_jitable
except ImportError:  # the optional "fast" extra is not installed
    numba = None

#: Whether the compiled kernel can be used (numba importable).
AVAILABLE = numba is not None
#: Largest |psi| (rad) the compiled kernel takes; beyond it the NumPy kernel runs.
PSI_LIMIT = 1.0e5

_PI_DIGITS = "3.14159265358979323846264338327950288419716939937510582097494459230781640628620899"
_LN2_DIGITS = "0.69314718055994530941723212145817656807550013436025525412068000949339362196969471"


def _exact(digits: str) -> Fraction:
    with localcontext() as ctx:
        ctx.prec = 90
        return Fraction(Decimal(digits))


def _split(value: Fraction, bits: int, parts: int) -> tuple[float, ...]:
    """``value`` as a sum of floats, each but the last with ``bits`` significant bits."""
    out, rest = [], value
    for _ in range(parts - 1):
        scale = Fraction(2) ** (bits - math.frexp(float(rest))[1])
        head = Fraction(math.floor(rest * scale)) / scale
        out.append(float(head))
        rest -= head
    return (*out, float(rest))


_HALF_PI = _exact(_PI_DIGITS) / 2
_LN2 = _exact(_LN2_DIGITS)
_C1, _C2, _C3 = _split(_HALF_PI, 33, 3)
_L1, _L2 = _split(_LN2, 32, 2)
_TWO_OVER_PI = float(1 / _HALF_PI)
_INV_LN2 = float(1 / _LN2)
#: Taylor coefficients, highest power first (for :func:`_horner`), in the variable z = r^2
#: for sin r = r + r z S(z), S = sum (-1)^k/(2k+1)! z^(k-1), k = 1..8, and for
#: cos r = 1 - z/2 + z^2 K(z), K = sum (-1)^k/(2k)! z^(k-2), k = 2..9; in r for
#: expm1 r = r + r^2 E(r), E = sum r^(k-2)/k!, k = 2..13.
_S = tuple(float(Fraction((-1) ** k, math.factorial(2 * k + 1))) for k in range(8, 0, -1))
_K = tuple(float(Fraction((-1) ** k, math.factorial(2 * k))) for k in range(9, 1, -1))
_E = tuple(float(Fraction(1, math.factorial(k))) for k in range(13, 1, -1))
#: 2^-k for the exponent of expm1 (n >= -64 since 2 |t| <= 44).
_POW2 = np.array([2.0**-k for k in range(66)])
_TANH_ONE = 22.0


def _horner(coefficients, x):
    """c_0 x^(n-1) + ... + c_(n-1), coefficients highest power first."""
    acc = coefficients[0]
    for c in coefficients[1:]:
        acc = acc * x + c
    return acc


def _reduce(x):
    """Quadrant j mod 4 and (sin r, cos r) of x = j pi/2 + r."""
    j = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - j * _C1) - j * _C2) - j * _C3
    z = r * r
    sin_r = r + r * z * _horner(_S, z)
    cos_r = 1.0 - 0.5 * z + z * z * _horner(_K, z)
    return np.int64(j) & 3, sin_r, cos_r


def _sin(x):
    q, sin_r, cos_r = _reduce(x)
    value = cos_r if q & 1 else sin_r
    return -value if q & 2 else value


def _cos(x):
    q, sin_r, cos_r = _reduce(x)
    value = sin_r if q & 1 else cos_r
    return -value if (q + 1) & 2 else value


def _tanh(x):
    y = -2.0 * min(abs(x), _TANH_ONE)
    n = math.floor(y * _INV_LN2 + 0.5)
    r = (y - n * _L1) - n * _L2
    scale = _POW2[np.int64(-n)]
    m = scale * (r + r * r * _horner(_E, r)) + (scale - 1.0)
    return math.copysign(-m / (2.0 + m), x)


def _make_rk4_rows(rhs, stage):
    """RK4 over robots, in place on ``rows`` (5, B), built on the compiled ``rhs``.

    The loop over robots is innermost so that the compiler vectorises it.
    """

    def rk4_rows_inplace(rows, u_rows, coefficient_rows, x_c, slip_rows, h, substeps):
        for _ in range(substeps):
            for b in range(rows.shape[1]):
                s = (rows[0, b], rows[1, b], rows[2, b], rows[3, b], rows[4, b])
                u = (u_rows[0, b], u_rows[1, b])
                c = (
                    coefficient_rows[0, b],
                    coefficient_rows[1, b],
                    coefficient_rows[2, b],
                    coefficient_rows[3, b],
                    coefficient_rows[4, b],
                    coefficient_rows[5, b],
                )
                slip = (
                    slip_rows[0, b],
                    slip_rows[1, b],
                    slip_rows[2, b],
                    slip_rows[3, b],
                    slip_rows[4, b],
                    slip_rows[5, b],
                )
                xc = x_c[b]
                k1 = rhs(s, u, c, xc, slip)
                k2 = rhs(stage(s, k1, 0.5 * h), u, c, xc, slip)
                k3 = rhs(stage(s, k2, 0.5 * h), u, c, xc, slip)
                k4 = rhs(stage(s, k3, h), u, c, xc, slip)
                rows[0, b] = s[0] + (h / 6.0) * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
                rows[1, b] = s[1] + (h / 6.0) * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
                rows[2, b] = s[2] + (h / 6.0) * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
                rows[3, b] = s[3] + (h / 6.0) * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
                rows[4, b] = s[4] + (h / 6.0) * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])

    return rk4_rows_inplace


def _stage(s, k, step):
    """s + step k for 5-tuples (written out: the compiler keeps it in registers)."""
    return (
        s[0] + step * k[0],
        s[1] + step * k[1],
        s[2] + step * k[2],
        s[3] + step * k[3],
        s[4] + step * k[4],
    )


def _make_rk4_scalar(rhs, stage):
    """RK4 of one robot on 5-tuples of floats, in the operation order of
    ``plant.dynamics._rk4`` (so that with libm's functions it gives the same bits)."""

    def rk4_scalar(s, u, c, x_c, slip, h, substeps):
        for _ in range(substeps):
            k1 = rhs(s, u, c, x_c, slip)
            k2 = rhs(stage(s, k1, 0.5 * h), u, c, x_c, slip)
            k3 = rhs(stage(s, k2, 0.5 * h), u, c, x_c, slip)
            k4 = rhs(stage(s, k3, h), u, c, x_c, slip)
            s = (
                s[0] + (h / 6.0) * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
                s[1] + (h / 6.0) * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
                s[2] + (h / 6.0) * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
                s[3] + (h / 6.0) * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
                s[4] + (h / 6.0) * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            )
        return s

    return rk4_scalar


def _inline(function):
    """``function``, compiled inline into the kernels that call it, and still a plain
    Python function.

    Why not ``numba.njit(inline="always")``: the kernels close over the functions they
    call, numba keys its on-disk cache by the pickled closure, and a dispatcher pickles
    with a fresh random id in every process, so the cache would never be found again. A
    plain function pickles to the same bytes each time, the model closure of
    :mod:`plant.model` by value, so editing the model changes the key and recompiles
    (numba itself only watches this file).
    """
    return register_jitable(inline="always", error_model="numpy")(function)


def _cached(kernel):
    """``kernel`` compiled on first use and cached on disk.

    Compiling takes tens of seconds; every later process (pytest-xdist workers, CLI runs)
    loads the cached code from ``__pycache__`` (or numba's folder in the user's cache) in
    about a second. Where neither folder is writable numba refuses to cache, and the kernel
    is compiled in each process instead.
    """
    try:
        return numba.njit(error_model="numpy", cache=True)(kernel)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(error_model="numpy")(kernel)


if AVAILABLE:
    # Called by global name from _sin, _cos and _tanh, not through a closure: dispatchers.
    _horner = numba.njit(inline="always", error_model="numpy")(_horner)
    _reduce = numba.njit(inline="always", error_model="numpy")(_reduce)
    sin, cos, tanh = _inline(_sin), _inline(_cos), _inline(_tanh)
    _rk4_rows_inplace = _cached(_make_rk4_rows(_inline(make_rhs(cos, sin, tanh)), _inline(_stage)))
    _rk4_scalar = _cached(
        _make_rk4_scalar(_inline(make_rhs(math.cos, math.sin, math.tanh)), _inline(_stage))
    )


def compile_function(function, helpers=()):
    """``function`` compiled by numba and cached on disk (as the RK4 kernels), with the plain
    functions it calls by name, ``helpers``, compiled inline into it; the helpers stay plain
    Python functions too. Raises ImportError without numba.

    numba keys the on-disk cache by the file of ``function``: a change there recompiles,
    a change of a helper defined in another file does not (clear ``__pycache__``).
    """
    if not AVAILABLE:
        raise ImportError(
            "compiled kernels need the optional 'fast' extra: pip install 'ssmr-tracking[fast]'"
        )
    for helper in helpers:
        _inline(helper)
    return _cached(function)


def resolve(kernel: str) -> str:
    """The RK4 kernel to use: "auto" gives "numba" when it is installed, else "numpy"."""
    if kernel == "auto":
        return "numba" if AVAILABLE else "numpy"
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose 'auto' or one of {KERNELS}")
    if kernel == "numba" and not AVAILABLE:
        raise ValueError("kernel 'numba' needs the optional 'fast' extra (numba is not installed)")
    return kernel


def in_range(psi) -> bool:
    """Whether every heading in ``psi`` (rad) is within :data:`PSI_LIMIT`."""
    return bool(np.all(np.abs(psi) <= PSI_LIMIT))


def rk4_rows(rows, u_rows, coefficient_rows, x_c, slip_rows, dt: float, substeps: int):
    """Compiled counterpart of :func:`plant.dynamics.rk4_step_rows` (same arguments).

    Returns a new (5, B) array. Raises ImportError without numba, ValueError for a heading
    beyond :data:`PSI_LIMIT`.
    """
    if not AVAILABLE:
        raise ImportError(
            "the numba kernel needs the optional 'fast' extra: pip install 'ssmr-tracking[fast]'"
        )
    out = np.array(rows, dtype=float, order="C")
    if not in_range(out[2]):
        raise ValueError(f"the numba kernel takes headings within +-{PSI_LIMIT:g} rad")
    _rk4_rows_inplace(
        out,
        np.ascontiguousarray(u_rows, dtype=float),
        np.ascontiguousarray(coefficient_rows, dtype=float),
        np.ascontiguousarray(x_c, dtype=float),
        np.ascontiguousarray(slip_rows, dtype=float),
        dt / substeps,
        substeps,
    )
    return out


def rk4_scalar(state, u, coefficients, x_c, slip, dt: float, substeps: int) -> tuple:
    """Compiled counterpart of :func:`plant.dynamics.rk4_step_scalar` for one robot.

    It calls libm's cos, sin and tanh, as the interpreted path does, and keeps its order of
    operations, so the two give the same numbers bit for bit. Arguments are tuples of
    floats (state 5, u 2, coefficients 6, slip 6); returns a tuple of 5 floats.
    """
    if not AVAILABLE:
        raise ImportError(
            "the numba kernel needs the optional 'fast' extra: pip install 'ssmr-tracking[fast]'"
        )
    return _rk4_scalar(state, u, coefficients, x_c, slip, dt / substeps, substeps)
