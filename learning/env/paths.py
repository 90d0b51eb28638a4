"""A family of training paths drawn per episode: lemniscates, polygons and closed splines.

A :class:`PathFamily` (``env.distribution.paths`` in a run config) holds the ranges;
:func:`draw_path` turns one random generator into one episode's reference, a
:class:`sim.references.SampledPath`. One draw, in this order:

1. the kind, by the weights ``lemniscate_weight``, ``polygon_weight``, ``spline_weight``;
2. its geometry, one closed lap turned by U[0, 2 pi) about its centre and, for polygons and
   splines, mirrored with probability 1/2 (so both turning senses occur):

   - a lemniscate of Gerono of amplitude 4 m x U[lemniscate_scale];
   - a polygon: with probability ``rectangle_share`` a rectangle of sides U[polygon_side],
     otherwise N ~ U{polygon_corners} vertices at polar angles 2 pi (i + U[-0.25, 0.25]) / N
     and radii R U[0.7, 1.3], R = side / (2 sin(pi / N)) for a mean side ~ U[polygon_side]
     (turns of random angle, some of either sign; redrawn if one is sharper than 150 deg);
     with probability ``rounded_share`` its corners are circular arcs of radius
     U[corner_radius] (where they fit), otherwise sharp: a heading step with omega_r = 0;
   - a spline: a periodic cubic spline through N ~ U{spline_points} control points at polar
     angles as above and radii U[spline_radius] x U[0.8, 1.2];
3. the speed profile along the lap: the cruise speed U[speed], capped by the curvature
   (v <= omega_max / |kappa|, so |omega_r| <= omega_max); with probability
   ``profile_share`` the sharp corners are passed at U[corner_speed] instead of at cruise
   speed; with probability ``stop_probability`` the robot stops once per lap (v_r = 0 for
   U[stop_duration] s) at a random point; speed changes at most ``acceleration`` m/s^2;
4. held out (below): a lap too close to a held-out reference is drawn again from 1;
5. with ``random_phase``, the start point along the lap (a time U[0, lap time)).

The reference runs whole laps until it covers the episode horizon, tabulated every ``dt`` s.

Held out. The evaluation references (the paper's lemniscate, ``Lemniscate()``; the square,
``Square()``, 5 m at 0.6 m/s; the mine route at 0.3 m/s, its waypoint polyline closed back to
its start) are never trained on: a drawn lap is rejected when its *shape distance* to one of
them is below ``held_out_shape`` m AND its mean speed (lap length / lap time) lies within
``held_out_speed`` m/s of that reference's. The shape distance is the RMS distance of 64
points equally spaced along both laps, each centred on its centroid, minimised over the start
point, the direction of travel, a mirror image and a rotation (2-D Procrustes in closed form).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.interpolate import CubicSpline

from plant.params import ModelParams
from sim.references import Lemniscate, SampledPath, Square, WaypointPath, rounded_pieces

MAX_REDRAWS = 1000
"""Draws of one lap before a family whose draws all lie in a held-out box is an error."""

ARC_STEP = 0.05
"""Arc-length spacing of a lap's geometry samples on straights, m (a quarter of it on curves,
where a chord's direction departs from the heading by up to |kappa| x spacing / 2)."""

SHAPE_POINTS = 64
"""Points per lap in the held-out shape distance."""

_MAX_POLYGON_TURN = math.radians(150.0)
_MINE_MAP = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "mine_map.json"
_MINE_SPEED = 0.3  # m/s, the mine scenario's default --speed

Range = tuple[float, float]


def _check_range(name: str, bounds, low: float, high: float) -> None:
    """ValueError naming ``name`` unless ``low <= bounds[0] <= bounds[1] <= high``."""
    a, b = bounds
    if not (math.isfinite(a) and math.isfinite(b) and low <= a <= b <= high):
        raise ValueError(
            f"{name} must be a range with {low} <= low <= high <= {high}, got {bounds}"
        )


@dataclass(frozen=True)
class PathFamily:
    """Ranges of the drawn training paths (module docstring; all ours).

    Attributes
    ----------
    lemniscate_weight, polygon_weight, spline_weight : float
        Relative frequencies of the kinds (>= 0, not all 0).
    speed : (float, float)
        Cruise speed range, m/s, within (0, v_max] of the robot's input limits.
    omega_max : float
        Bound on |omega_r| on curves, rad/s, in (0, the input limit omega_max].
    acceleration : float
        Bound on |dv_r/dt|, m/s^2, in (0, the input limit dv_max].
    lemniscate_scale : (float, float)
        Multiplies the 4-m amplitude, > 0.
    polygon_corners : (int, int)
        Range of the number of corners, within [3, 8].
    polygon_side : (float, float)
        Range of the (mean) side length, m, > 0.
    rectangle_share : float
        Share of polygons that are rectangles, in [0, 1].
    rounded_share : float
        Share of polygons with rounded corners, in [0, 1].
    corner_radius : (float, float)
        Range of the rounding radius, m, > 0.
    spline_points : (int, int)
        Range of the number of spline control points, within [4, 16].
    spline_radius : (float, float)
        Range of the control points' mean distance from the centre, m, > 0.
    profile_share : float
        Share of episodes that slow down for sharp corners, in [0, 1].
    corner_speed : (float, float)
        Range of the speed at a sharp corner when slowing, m/s, > 0.
    stop_probability : float
        Probability of one stop per lap, in [0, 1].
    stop_duration : (float, float)
        Range of a stop's length, s, > 0.
    held_out_shape : float
        Shape distance (m) below which a lap is near a held-out reference, >= 0.
    held_out_speed : float
        Mean-speed difference (m/s) below which it is near one, >= 0.
    dt : float
        Tabulation step, s, in (0, 0.1].
    """

    lemniscate_weight: float = 1.0
    polygon_weight: float = 2.0
    spline_weight: float = 1.0
    speed: Range = (0.2, 0.8)
    omega_max: float = 1.0
    acceleration: float = 0.3
    lemniscate_scale: Range = (0.5, 1.5)
    polygon_corners: tuple[int, int] = (3, 8)
    polygon_side: Range = (1.5, 6.0)
    rectangle_share: float = 0.3
    rounded_share: float = 0.5
    corner_radius: Range = (0.3, 1.5)
    spline_points: tuple[int, int] = (5, 9)
    spline_radius: Range = (1.5, 5.0)
    profile_share: float = 0.5
    corner_speed: Range = (0.1, 0.3)
    stop_probability: float = 0.2
    stop_duration: Range = (1.0, 4.0)
    held_out_shape: float = 0.5
    held_out_speed: float = 0.15
    dt: float = 0.05

    def __post_init__(self) -> None:
        limits = ModelParams().limits
        weights = (self.lemniscate_weight, self.polygon_weight, self.spline_weight)
        if min(weights) < 0 or sum(weights) <= 0 or not all(map(math.isfinite, weights)):
            raise ValueError(
                "lemniscate_weight, polygon_weight and spline_weight must be >= 0 and not all "
                f"0, got {weights}"
            )
        _check_range("speed", self.speed, 1e-3, limits.v_max)
        for name, limit in (("omega_max", limits.omega_max), ("acceleration", limits.dv_max)):
            if not 0 < getattr(self, name) <= limit:
                raise ValueError(f"{name} must be in (0, {limit}], got {getattr(self, name)}")
        for name in ("lemniscate_scale", "polygon_side", "corner_radius", "spline_radius"):
            _check_range(name, getattr(self, name), 1e-3, 1e3)
        _check_range("corner_speed", self.corner_speed, 1e-3, limits.v_max)
        _check_range("stop_duration", self.stop_duration, 1e-3, 1e3)
        _check_range("polygon_corners", self.polygon_corners, 3, 8)
        _check_range("spline_points", self.spline_points, 4, 16)
        for name in ("rectangle_share", "rounded_share", "profile_share", "stop_probability"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("held_out_shape", "held_out_speed"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.dt <= 0.1:
            raise ValueError(f"dt must be in (0, 0.1] s, got {self.dt}")


class Lap(NamedTuple):
    """One closed lap's geometry at increasing arc lengths ``s`` (m, 0 to the lap length):
    position (m), continuous heading ``psi`` (rad), curvature ``kappa`` (1/m) and ``sharp``,
    True at the two samples of each sharp corner (the heading steps between them)."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray
    sharp: np.ndarray


class Timing(NamedTuple):
    """A speed profile along a lap: times ``t`` (s, from 0), arc lengths ``s`` (m) and speed
    ``v`` (m/s); a stop is one arc length at two times."""

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray


def draw_path(
    rng: np.random.Generator, family: PathFamily, horizon: float, random_phase: bool
) -> SampledPath:
    """One training reference of ``family`` covering ``horizon`` s (module docstring)."""
    weights = np.array([family.lemniscate_weight, family.polygon_weight, family.spline_weight])
    for _ in range(MAX_REDRAWS):
        kind = int(rng.choice(3, p=weights / weights.sum()))
        lap = (_lemniscate_lap, _polygon_lap, _spline_lap)[kind](rng, family)
        timing = speed_profile(rng, family, lap)
        if held_out_match(lap, timing, family) is None:
            break
    else:
        raise ValueError(
            f"{MAX_REDRAWS} path draws in a row lay in the held-out box: widen the family's "
            "ranges or narrow held_out_shape / held_out_speed"
        )
    start = rng.uniform(0.0, timing.t[-1]) if random_phase else 0.0
    laps = int(math.ceil((start + horizon) / timing.t[-1]))
    name = ("lemniscate", "polygon", "spline")[kind]
    return SampledPath.retimed(
        lap[:5],
        timing,
        family.dt,
        laps=laps,
        start=start,
        name=f"drawn {name}",
        period=float(timing.t[-1]),
    )


def _rotation(rng: np.random.Generator, mirror: bool) -> np.ndarray:
    """A 2x2 rotation by U[0, 2 pi), after a mirror image in x when ``mirror``."""
    angle = rng.uniform(0.0, 2.0 * math.pi)
    c, s = math.cos(angle), math.sin(angle)
    flip = np.diag([1.0, -1.0 if mirror and rng.random() < 0.5 else 1.0])
    return np.array([[c, -s], [s, c]]) @ flip


def _smooth_lap(p: np.ndarray, r: np.ndarray, dr: np.ndarray, ddr: np.ndarray) -> Lap:
    """A smooth closed curve's lap from its points ``r`` (n, 2) at parameters ``p`` (n,) and
    the first and second derivatives in ``p``: s by the trapezoid rule on |r'|,
    psi = atan2(y', x') (unwrapped), kappa = (x' y'' - y' x'') / |r'|^3."""
    speed = np.hypot(dr[:, 0], dr[:, 1])
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(p))])
    psi = np.unwrap(np.arctan2(dr[:, 1], dr[:, 0]))
    kappa = (dr[:, 0] * ddr[:, 1] - dr[:, 1] * ddr[:, 0]) / speed**3
    return Lap(s, r[:, 0], r[:, 1], psi, kappa, np.zeros(len(s), dtype=bool))


def _samples(perimeter: float) -> np.ndarray:
    """Parameter samples in [0, 1] for a curve about ``perimeter`` m long: 8 per ARC_STEP,
    so at most ARC_STEP / 4 apart where the curve runs up to twice its mean rate."""
    return np.linspace(0.0, 1.0, int(8 * perimeter / ARC_STEP) + 2)


def _lemniscate_lap(rng: np.random.Generator, family: PathFamily) -> Lap:
    """A lemniscate of Gerono, x = a cos u, y = a sin u cos u (u = 2 pi p), rotated."""
    a = Lemniscate().amplitude * rng.uniform(*family.lemniscate_scale)
    rotation = _rotation(rng, mirror=False).T
    p = _samples(6.1 * a)  # a lap is 6.1 a long
    u, w = 2.0 * math.pi * p, 2.0 * math.pi  # w = du/dp
    c, s, c2, s2 = np.cos(u), np.sin(u), np.cos(2 * u), np.sin(2 * u)
    r = np.stack([a * c, 0.5 * a * s2], axis=-1)
    dr = w * np.stack([-a * s, a * c2], axis=-1)
    ddr = w * w * np.stack([-a * c, -2.0 * a * s2], axis=-1)
    return _smooth_lap(p, r @ rotation, dr @ rotation, ddr @ rotation)


def _polar_points(rng: np.random.Generator, n: int, radius: float, jitter: float) -> np.ndarray:
    """``n`` points (n, 2) at polar angles 2 pi (i + U[-0.25, 0.25]) / n and radii
    ``radius`` x U[1 - jitter, 1 + jitter], counter-clockwise around the origin."""
    angle = 2.0 * math.pi * (np.arange(n) + rng.uniform(-0.25, 0.25, n)) / n
    r = radius * rng.uniform(1.0 - jitter, 1.0 + jitter, n)
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)


def _polygon_vertices(rng: np.random.Generator, family: PathFamily) -> np.ndarray:
    """The vertices (n, 2) of a drawn polygon, counter-clockwise, before rotation."""
    if rng.random() < family.rectangle_share:
        w, h = rng.uniform(*family.polygon_side, size=2)
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) - 0.5 * np.array([w, h])
    for _ in range(MAX_REDRAWS):
        n = int(rng.integers(family.polygon_corners[0], family.polygon_corners[1] + 1))
        side = rng.uniform(*family.polygon_side)
        vertices = _polar_points(rng, n, side / (2.0 * math.sin(math.pi / n)), 0.3)
        edges = np.diff(vertices, axis=0, append=vertices[:1])
        heading = np.arctan2(edges[:, 1], edges[:, 0])
        turns = np.angle(np.exp(1j * (np.roll(heading, -1) - heading)))
        if np.all(np.abs(turns) <= _MAX_POLYGON_TURN):
            return vertices
    raise ValueError("no polygon with turns up to 150 deg drawn")  # unreachable in practice


def _polygon_lap(rng: np.random.Generator, family: PathFamily) -> Lap:
    """A drawn polygon, rotated and maybe mirrored, corners sharp or rounded."""
    vertices = _polygon_vertices(rng, family) @ _rotation(rng, mirror=True).T
    rounded = rng.random() < family.rounded_share
    return polygon_lap(vertices, rng.uniform(*family.corner_radius) if rounded else 0.0)


def polygon_lap(vertices, radius: float) -> Lap:
    """The closed polygon through ``vertices`` (n, 2) (m) as a lap from the middle of its
    first side, corners rounded by arcs of ``radius`` m where they fit (0: sharp corners,
    heading steps; see :func:`sim.references.rounded_pieces`)."""
    vertices = np.asarray(vertices, dtype=float)
    middle = 0.5 * (vertices[0] + vertices[1])
    loop = np.concatenate([[middle], vertices[1:], vertices[:1], [middle]])
    pieces = rounded_pieces(loop, radius)
    parts, start = [], 0.0
    for x0, y0, h0, length, kappa in pieces:
        step = ARC_STEP if kappa == 0 else 0.25 * ARC_STEP
        u = np.linspace(0.0, length, int(length / step) + 2)
        half = 0.5 * kappa * u
        chord = u * np.sinc(half / np.pi)
        # the end of one piece and the start of the next share a point: 1 nm apart in s
        parts.append(
            (
                start + u + (1e-9 if parts else 0.0),
                x0 + chord * np.cos(h0 + half),
                y0 + chord * np.sin(h0 + half),
                h0 + 2.0 * half,
                np.full_like(u, kappa),
            )
        )
        start += length
    s, x, y, psi, kappa = (np.concatenate(q) for q in zip(*parts, strict=True))
    step = (np.diff(s) < 1e-8) & (np.abs(np.diff(psi)) > 1e-9)
    sharp = np.concatenate([step, [False]]) | np.concatenate([[False], step])
    return Lap(s, x, y, psi, kappa, sharp)


def _spline_lap(rng: np.random.Generator, family: PathFamily) -> Lap:
    """A periodic cubic spline through polar control points (chord-length knots)."""
    n = int(rng.integers(family.spline_points[0], family.spline_points[1] + 1))
    points = _polar_points(rng, n, rng.uniform(*family.spline_radius), 0.2)
    points = points @ _rotation(rng, mirror=True).T
    closed = np.concatenate([points, points[:1]])
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    spline = CubicSpline(knots / knots[-1], closed, bc_type="periodic")
    p = _samples(1.2 * knots[-1])
    return _smooth_lap(p, spline(p), spline(p, 1), spline(p, 2))


def speed_profile(rng: np.random.Generator, family: PathFamily, lap: Lap) -> Timing:
    r"""The lap's speed: cruise U[speed] capped by :math:`\omega_{max} / |\kappa|`, sharp
    corners at U[corner_speed] with probability ``profile_share``, one stop with
    probability ``stop_probability``; then :math:`|dv/dt| \le` ``acceleration`` (a) by
    :func:`rate_limited`. Time by the trapezoid rule on 1/v:
    :math:`\Delta t = 2 \Delta s / (v_i + v_{i+1})` (exact at constant acceleration)."""
    cap = np.minimum(
        rng.uniform(*family.speed), family.omega_max / np.maximum(np.abs(lap.kappa), 1e-12)
    )
    if rng.random() < family.profile_share:
        cap[lap.sharp] = np.minimum(cap[lap.sharp], rng.uniform(*family.corner_speed))
    stop, dwell = None, 0.0
    if rng.random() < family.stop_probability:
        stop = int(rng.integers(1, len(cap) - 1))
        dwell = rng.uniform(*family.stop_duration)
        cap[stop] = 0.0
    v = rate_limited(cap, lap.s, family.acceleration)
    ds, pair = np.diff(lap.s), v[1:] + v[:-1]
    dt = np.divide(2.0 * ds, pair, out=np.zeros_like(ds), where=pair > 0)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    if stop is None:
        return Timing(t, lap.s, v)
    t[stop + 1 :] += dwell
    return Timing(
        np.insert(t, stop + 1, t[stop] + dwell),
        np.insert(lap.s, stop, lap.s[stop]),
        np.insert(v, stop, 0.0),
    )


def rate_limited(cap: np.ndarray, s: np.ndarray, a: float) -> np.ndarray:
    r"""The largest speed :math:`v \le` ``cap`` (m/s) along arc lengths ``s`` (m) with
    :math:`|d(v^2)/ds| \le 2a`, i.e. :math:`|dv/dt| \le a` (m/s^2), periodic over the lap.

    Forward, :math:`v_j^2 - 2 a s_j = \min_{i \le j} (\mathrm{cap}_i^2 - 2 a s_i)`; backward
    likewise with :math:`+2 a s`: two running minima, on three laps end to end, of which the
    middle one is returned (so the lap's end speed meets its start speed).
    """
    length = s[-1]
    s3 = np.concatenate([s[:-1] - length, s[:-1], s + length])
    cap3 = np.concatenate([cap[:-1], cap[:-1], cap]) ** 2
    forward = np.minimum.accumulate(cap3 - 2.0 * a * s3) + 2.0 * a * s3
    backward = np.minimum.accumulate((forward + 2.0 * a * s3)[::-1])[::-1] - 2.0 * a * s3
    middle = slice(len(s) - 1, 2 * len(s) - 1)
    return np.sqrt(np.maximum(backward[middle], 0.0))


def _shape(x: np.ndarray, y: np.ndarray, s: np.ndarray) -> np.ndarray:
    """SHAPE_POINTS points equally spaced in arc length along a closed lap, as complex
    numbers centred on their mean (m)."""
    at = np.linspace(0.0, s[-1], SHAPE_POINTS, endpoint=False)
    z = np.interp(at, s, x) + 1j * np.interp(at, s, y)
    return z - z.mean()


def shape_distance(p: np.ndarray, q: np.ndarray) -> float:
    r"""RMS distance (m) of two centred shapes (:func:`_shape`) minimised over the start
    point (cyclic shift c), direction, mirror image and rotation :math:`	heta`:
    :math:`\min_	heta \sum_j |p_j - e^{i	heta} q_{j+c}|^2 = \sum |p|^2 + \sum |q|^2 -
    2 |\sum_j p_j ar q_{j+c}|`, every c at once by FFT cross-correlation."""
    energy = np.sum(np.abs(p) ** 2) + np.sum(np.abs(q) ** 2)
    best = 0.0
    for variant in (q, q[::-1], np.conj(q), np.conj(q[::-1])):
        correlation = np.fft.ifft(np.fft.fft(p) * np.conj(np.fft.fft(variant)))
        best = max(best, float(np.abs(correlation).max()))
    return math.sqrt(max(energy - 2.0 * best, 0.0) / len(p))


def _reference_shape(reference, lap_time: float) -> tuple:
    """A held-out reference's (shape, mean speed m/s) over its first ``lap_time`` s; an
    open route is closed back to its start for the shape."""
    xy = reference.state(np.linspace(0.0, lap_time, 4001))[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    closed = np.concatenate([xy, xy[:1]])
    s_closed = np.append(s, s[-1] + math.hypot(*(xy[-1] - xy[0])))
    return _shape(closed[:, 0], closed[:, 1], s_closed), s[-1] / lap_time


@functools.cache
def held_out_shapes() -> dict[str, tuple]:
    """Name -> (shape, mean speed m/s) of each held-out reference (module docstring)."""
    lemniscate, square = Lemniscate(), Square()
    mine = json.loads(_MINE_MAP.read_text())
    route = WaypointPath(mine["route"], _MINE_SPEED, mine["corner_radius"], name="mine")
    return {
        "lemniscate": _reference_shape(lemniscate, 2.0 * math.pi / lemniscate.frequency),
        "square": _reference_shape(square, 4 * square.edge_time),
        "mine": _reference_shape(route, route.duration),
    }


def held_out_match(lap: Lap, timing: Timing, family: PathFamily) -> str | None:
    """The name of the held-out reference the lap lies near (shape distance below
    ``held_out_shape`` m and mean speed within ``held_out_speed`` m/s), else None.

    The shape distance is at least the difference of the two shapes' RMS radii (triangle
    inequality), which settles most laps without the full distance."""
    shape, speed = _shape(lap.x, lap.y, lap.s), lap.s[-1] / timing.t[-1]
    radius = math.sqrt(np.mean(np.abs(shape) ** 2))
    for name, (reference, reference_speed) in held_out_shapes().items():
        if abs(speed - reference_speed) >= family.held_out_speed:
            continue
        if abs(radius - math.sqrt(np.mean(np.abs(reference) ** 2))) >= family.held_out_shape:
            continue
        if shape_distance(shape, reference) < family.held_out_shape:
            return name
    return None
