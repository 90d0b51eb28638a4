"""Reference trajectories: lemniscate, square, waypoint and tabulated paths (Alcayaga et al.
2025, Sec. 7.1; the tabulated :class:`SampledPath` is ours, for drawn training paths).

Every reference satisfies :class:`controllers.base.ReferenceLike` and more:

- ``state(t)``: ``t`` a float or an array of times (s) of any shape; returns an array of
  shape ``t.shape + (5,)`` holding ``[x_r, y_r, psi_r, v_r, omega_r]`` (m, m, rad, m/s,
  rad/s). ``psi_r`` is continuous (unwrapped). Times after ``duration`` hold the final
  point with ``v_r = omega_r = 0``.
- ``state_scalar(t)``: the same for one float time, as a tuple (the fast path; a plain
  float given to ``state`` takes it too).
- ``duration`` (s, the default run length), ``name``, ``start_pose()`` and ``xy_path(n)``.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
from pathlib import Path

import numpy as np

from harness.userfiles import UserFileError, read_text
from plant.angles import wrap_angle

_MAX_TURN = math.radians(175.0)  # sharper turns (near reversals) cannot be rounded


class _Reference:
    """Shared plumbing: ``state`` dispatch, ``start_pose`` and ``xy_path``.

    Subclasses set ``name`` and ``duration`` and define ``state_scalar(t)`` (floats, the
    fast path) and ``_state_array(t)`` (ndarray in, ``t.shape + (5,)`` out).
    """

    name: str
    duration: float

    def state(self, t) -> np.ndarray:
        """Reference ``[x_r, y_r, psi_r, v_r, omega_r]`` at times ``t`` (s), shape ``(..., 5)``."""
        if isinstance(t, (float, int)):
            return np.array(self.state_scalar(float(t)))
        return self._state_array(np.asarray(t, dtype=float))

    def start_pose(self) -> tuple[float, float, float]:
        """Pose ``(x, y, psi)`` (m, m, rad) of the reference at ``t = 0``."""
        x, y, psi, _, _ = self.state_scalar(0.0)
        return x, y, psi

    def xy_path(self, n: int = 1000) -> np.ndarray:
        """``(n, 2)`` points (m) along the whole path, equally spaced in time, for plotting."""
        return self._state_array(np.linspace(0.0, self.duration, n))[:, :2]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, duration={self.duration:.2f})"


class Lemniscate(_Reference):
    r"""Lemniscate of Gerono traversed at phase rate ``frequency``.

    With :math:`a = A\,\mathrm{scale}`, :math:`s = f t` and centre :math:`(c_x, c_y)`:

    .. math::
        x_r = c_x + a \cos s, \qquad y_r = c_y + a \sin s \cos s = c_y + \tfrac{a}{2}\sin 2s,

        \psi_r = \operatorname{atan2}(y', x'), \quad v_r = \sqrt{x'^2 + y'^2}, \quad
        \omega_r = \frac{x' y'' - y' x''}{v_r^2},

    with :math:`x' = -a f \sin s`, :math:`y' = a f \cos 2s`, :math:`x'' = -a f^2 \cos s`,
    :math:`y'' = -2 a f^2 \sin 2s`. The path starts at :math:`(c_x + a, c_y)` heading
    :math:`+y` (:math:`\psi_r(0) = \pi/2`), runs the upper-left lobe counter-clockwise,
    then the lower-right one clockwise. The heading stays in :math:`[-\pi/4, 5\pi/4]`, so
    :math:`\psi_r = \pi/2 + \operatorname{atan2}(-x', y')` is continuous for all ``t``.
    The speed is :math:`a f \sqrt{\sin^2 s + \cos^2 2s}`, never zero, between
    :math:`a f \sqrt{7}/4` and :math:`a f \sqrt{2}` (0.198-0.424 m/s at the defaults).

    Parameters
    ----------
    amplitude : float
        A, m (> 0).
    frequency : float
        f, rad/s (> 0); one lap takes :math:`2\pi/f` s (83.8 s at 0.075 rad/s).
    center : (float, float)
        Centre shift, m.
    scale : float
        Multiplies A (> 0); the RL training randomises it (see :meth:`randomised`).
    duration : float
        Run length, s (168 s is two laps at the defaults).
    """

    def __init__(
        self,
        amplitude: float = 4.0,
        frequency: float = 0.075,
        center: tuple[float, float] = (0.0, 0.0),
        scale: float = 1.0,
        duration: float = 168.0,
    ):
        if amplitude * scale <= 0 or frequency <= 0 or duration <= 0:
            raise ValueError(
                "Lemniscate needs amplitude * scale > 0, frequency > 0 and duration > 0; got "
                f"amplitude={amplitude}, scale={scale}, frequency={frequency}, duration={duration}"
            )
        self.amplitude, self.frequency, self.scale = (
            float(amplitude),
            float(frequency),
            float(scale),
        )
        self.center = (float(center[0]), float(center[1]))
        self.duration = float(duration)
        self.name = "lemniscate"
        self._a = self.amplitude * self.scale

    @classmethod
    def randomised(cls, rng: np.random.Generator, spread: float = 0.25, **kwargs) -> Lemniscate:
        """A lemniscate with ``scale`` drawn from U[1 - spread, 1 + spread] and each centre
        coordinate from U[-spread, spread] * amplitude (m): the training draw (Alcayaga et al.
        2025, Sec. 7.3)."""
        amplitude = kwargs.pop("amplitude", 4.0)
        scale = rng.uniform(1.0 - spread, 1.0 + spread)
        center = tuple(rng.uniform(-spread, spread, size=2) * amplitude)
        return cls(amplitude=amplitude, scale=scale, center=center, **kwargs)

    def state_scalar(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x_r, y_r, psi_r, v_r, omega_r)`` at one time ``t`` (s); see the class formulas."""
        a, f = self._a, self.frequency
        s = f * min(t, self.duration)
        sin_s, cos_s = math.sin(s), math.cos(s)
        dx, dy = -a * f * sin_s, a * f * (1.0 - 2.0 * sin_s * sin_s)
        x, y = self.center[0] + a * cos_s, self.center[1] + a * sin_s * cos_s
        psi = 0.5 * math.pi + math.atan2(-dx, dy)
        if t > self.duration:
            return x, y, psi, 0.0, 0.0
        ddx, ddy = -a * f * f * cos_s, -4.0 * a * f * f * sin_s * cos_s
        v2 = dx * dx + dy * dy
        return x, y, psi, math.sqrt(v2), (dx * ddy - dy * ddx) / v2

    def _state_array(self, t: np.ndarray) -> np.ndarray:
        a, f = self._a, self.frequency
        s = f * np.minimum(t, self.duration)
        dx, dy = -a * f * np.sin(s), a * f * np.cos(2.0 * s)
        ddx, ddy = -a * f * f * np.cos(s), -2.0 * a * f * f * np.sin(2.0 * s)
        v2 = dx**2 + dy**2
        moving = t <= self.duration
        return np.stack(
            [
                self.center[0] + a * np.cos(s),
                self.center[1] + 0.5 * a * np.sin(2.0 * s),
                0.5 * np.pi + np.arctan2(-dx, dy),
                np.where(moving, np.sqrt(v2), 0.0),
                np.where(moving, (dx * ddy - dy * ddx) / v2, 0.0),
            ],
            axis=-1,
        )


class Square(_Reference):
    r"""Counter-clockwise square at constant speed, sharp corners (Alcayaga et al. 2025, 7.1).

    Starts at ``start`` heading :math:`+x`; edge :math:`k` (0-based, ``side / speed`` s each)
    has heading :math:`\psi_r = k\pi/2`, so the continuous heading rises by a *step* of
    :math:`\pi/2` at each corner while :math:`\omega_r = 0` throughout (the step is the
    point of the test). :math:`v_r` = ``speed`` until ``duration`` (``laps`` laps), then
    the final corner (the start) is held with :math:`v_r = 0`. Times before 0 give the start
    state. Defaults: 5 m side at 0.6 m/s, one lap 33.33 s, ten laps 333.3 s.

    Parameters
    ----------
    side : float
        Side length, m (> 0).
    speed : float
        Speed along the edges, m/s (> 0).
    laps : int
        Number of laps in ``duration``.
    start : (float, float)
        First corner (the start point), m; the square spans ``start + [0, side]^2``.
    """

    _UNIT_CORNERS = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    _DIRECTIONS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))

    def __init__(
        self,
        side: float = 5.0,
        speed: float = 0.6,
        laps: int = 10,
        start: tuple[float, float] = (0.0, 0.0),
    ):
        if side <= 0 or speed <= 0 or laps < 1:
            raise ValueError(
                f"Square needs side > 0, speed > 0 and laps >= 1; got {side}, {speed}, {laps}"
            )
        self.side, self.speed, self.laps = float(side), float(speed), int(laps)
        self.start = (float(start[0]), float(start[1]))
        self.edge_time = self.side / self.speed
        self.duration = 4 * self.laps * self.edge_time
        self.name = "square"
        self._corners = np.array(self.start) + self.side * np.array(self._UNIT_CORNERS)
        self._corner_list = self._corners.tolist()

    def state_scalar(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x_r, y_r, psi_r, v_r, omega_r)`` at one time ``t`` (s)."""
        phase = min(max(t, 0.0), self.duration) / self.edge_time
        k = min(int(phase), 4 * self.laps - 1)
        along = (phase - k) * self.side
        x0, y0 = self._corner_list[k % 4]
        ux, uy = self._DIRECTIONS[k % 4]
        v = self.speed if t <= self.duration else 0.0
        return x0 + along * ux, y0 + along * uy, k * 0.5 * math.pi, v, 0.0

    def _state_array(self, t: np.ndarray) -> np.ndarray:
        phase = np.clip(t, 0.0, self.duration) / self.edge_time
        k = np.minimum(np.floor(phase).astype(int), 4 * self.laps - 1)
        along = ((phase - k) * self.side)[..., None]
        xy = self._corners[k % 4] + along * np.array(self._DIRECTIONS)[k % 4]
        v = np.where(t <= self.duration, self.speed, 0.0)
        return np.concatenate(
            [xy, (0.5 * np.pi * k)[..., None], v[..., None], np.zeros_like(v)[..., None]],
            axis=-1,
        )


class WaypointPath(_Reference):
    r"""A waypoint polyline made a smooth, time-parameterised path.

    Each interior corner is rounded by a circular arc tangent to both segments, of radius
    ``corner_radius`` where it fits: the tangent length :math:`r \tan(|\delta|/2)` (turn
    angle :math:`\delta`) is capped at half of each adjacent segment (the whole segment at
    the two end segments), the radius shrinking to match. Each straight or arc piece is run
    at constant speed :math:`v = \min(\text{speed}, \omega_{max} / |\kappa|)` (curvature
    :math:`\kappa`, 0 on straights), so :math:`|\omega_r| = |\kappa| v \le \omega_{max}`;
    time is arc length / :math:`v` piece by piece. :math:`\psi_r` is the continuous
    tangent heading; :math:`\kappa` and, when slowed, :math:`v_r` step at arc ends.
    ``corner_radius = 0`` keeps sharp corners (heading steps there, as on the square).
    After ``duration`` the last waypoint is held with :math:`v_r = \omega_r = 0`; times
    before 0 give the start state.

    Parameters
    ----------
    points : array_like (N, 2)
        Waypoints, m; N >= 2, finite, no two consecutive equal, no turn sharper than 175 deg.
    speed : float
        Cruise speed, m/s (> 0).
    corner_radius : float
        Arc radius at the corners, m (>= 0).
    omega_max : float
        Bound on :math:`|\omega_r|`, rad/s (> 0).
    name : str
        Name of the reference.
    """

    def __init__(
        self,
        points,
        speed: float,
        corner_radius: float = 1.0,
        omega_max: float = 1.0,
        name: str = "waypoints",
    ):
        self.points = _check_points(points)
        if not speed > 0 or not omega_max > 0 or not corner_radius >= 0:
            raise ValueError(
                "WaypointPath needs speed > 0, omega_max > 0 and corner_radius >= 0; got "
                f"speed={speed}, omega_max={omega_max}, corner_radius={corner_radius}"
            )
        self.speed, self.corner_radius, self.omega_max = speed, corner_radius, omega_max
        self.name = name
        pieces = rounded_pieces(self.points, float(corner_radius))
        x0, y0, h0, length, kappa = (np.array(column) for column in zip(*pieces, strict=True))
        rate = np.divide(
            omega_max, np.abs(kappa), out=np.full_like(kappa, np.inf), where=kappa != 0
        )
        self._pieces = np.stack([x0, y0, h0, kappa, np.minimum(float(speed), rate)], axis=-1)
        self._t0 = np.concatenate([[0.0], np.cumsum(length / self._pieces[:, 4])])
        self.duration = float(self._t0[-1])
        self._t0_list = self._t0[:-1].tolist()
        self._pieces_list = self._pieces.tolist()

    @classmethod
    def from_csv(cls, path, speed: float, **kwargs) -> WaypointPath:
        """Read waypoints from a CSV file with header columns ``x`` and ``y`` (m; other
        columns ignored). Raises ValueError naming the file and the problem."""
        path = Path(path)
        try:
            return cls(_read_xy_csv(path), speed, **kwargs)
        except UserFileError:  # already names the file
            raise
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def state_scalar(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x_r, y_r, psi_r, v_r, omega_r)`` at one time ``t`` (s)."""
        tc = min(max(t, 0.0), self.duration)
        k = max(bisect.bisect_right(self._t0_list, tc) - 1, 0)
        x0, y0, h0, kappa, v = self._pieces_list[k]
        u = (tc - self._t0_list[k]) * v
        half_turn = 0.5 * kappa * u
        chord = u * math.sin(half_turn) / half_turn if half_turn else u
        x, y = x0 + chord * math.cos(h0 + half_turn), y0 + chord * math.sin(h0 + half_turn)
        if t > self.duration:
            return x, y, h0 + 2.0 * half_turn, 0.0, 0.0
        return x, y, h0 + 2.0 * half_turn, v, kappa * v

    def _state_array(self, t: np.ndarray) -> np.ndarray:
        tc = np.clip(t, 0.0, self.duration)
        k = np.clip(np.searchsorted(self._t0, tc, side="right") - 1, 0, len(self._pieces) - 1)
        x0, y0, h0, kappa, v = np.moveaxis(self._pieces[k], -1, 0)
        u = (tc - self._t0[k]) * v
        half_turn = 0.5 * kappa * u
        chord = u * np.sinc(half_turn / np.pi)  # sin(a)/a: the chord of the arc run so far
        v = np.where(t <= self.duration, v, 0.0)
        return np.stack(
            [
                x0 + chord * np.cos(h0 + half_turn),
                y0 + chord * np.sin(h0 + half_turn),
                h0 + 2.0 * half_turn,
                v,
                kappa * v,
            ],
            axis=-1,
        )


class SampledPath(_Reference):
    r"""A reference tabulated on a uniform time grid, read by linear interpolation.

    Row :math:`i` holds :math:`[x_r, y_r, \psi_r, v_r, \omega_r]` at :math:`t_i = i\,dt`;
    between rows each component is interpolated linearly, :math:`q(t) = q_i + f (q_{i+1} -
    q_i)` with :math:`i = \lfloor t/dt \rfloor`, :math:`f = t/dt - i`. Times before 0 give
    row 0; after ``duration`` = (rows - 1) dt the last point is held with
    :math:`v_r = \omega_r = 0`. A heading step between two rows (a sharp corner) is spread
    over that one interval. :meth:`retimed` builds one from a geometric path and a speed
    profile.

    Parameters
    ----------
    dt : float
        Grid step, s (> 0).
    table : array_like (n, 5)
        Rows ``[x_r, y_r, psi_r, v_r, omega_r]`` (m, m, rad, m/s, rad/s), n >= 2, finite;
        ``psi_r`` continuous (unwrapped).
    name : str
        Name of the reference.
    period : float or None
        Time of one lap of a closed path, s (None: not closed or not known).
    """

    def __init__(self, dt: float, table, name: str = "sampled", period: float | None = None):
        table = np.asarray(table, dtype=float)
        if not dt > 0 or table.ndim != 2 or table.shape[1] != 5 or len(table) < 2:
            raise ValueError(
                f"SampledPath needs dt > 0 and a table of shape (n >= 2, 5); got dt={dt}, "
                f"shape {table.shape}"
            )
        if not np.all(np.isfinite(table)):
            raise ValueError("SampledPath table holds NaN or inf values")
        self.dt, self.table, self.name, self.period = float(dt), table, name, period
        self.duration = (len(table) - 1) * self.dt

    @classmethod
    def retimed(
        cls, geometry, timing, dt: float, laps: int = 1, start: float = 0.0, **kwargs
    ) -> SampledPath:
        r"""Tabulate a geometric path run by a speed profile (time re-parametrisation).

        ``geometry = (s, x, y, psi, kappa)``: the path at increasing arc lengths ``s`` (m,
        from 0), heading ``psi`` (rad, continuous) and curvature ``kappa`` (1/m), read by
        linear interpolation in ``s``. ``timing = (t, s, v)``: arc length ``s`` (m,
        non-decreasing) and speed ``v`` (m/s) at increasing times ``t`` (s, from 0; a stop
        is a repeated ``s``). A closed path (last point = first) may run ``laps`` times, the
        table starting ``start`` s into the first lap: at run time :math:`\tau`, lap
        :math:`n = \lfloor (\tau + \mathrm{start}) / T \rfloor` (:math:`T` = ``t[-1]``) is at
        arc length :math:`s(\tau + \mathrm{start} - nT) + nL` (:math:`L` = ``s[-1]``), its
        heading :math:`n` lap turns :math:`\psi(L) - \psi(0)` on. On the grid
        :math:`\tau_k = k\,dt` up to :math:`\mathrm{laps}\,T`: :math:`s` and :math:`v_r` by
        interpolation in ``t``, the pose at :math:`s`, :math:`\omega_r = \kappa(s)\,v_r`. The
        grid step is ``dt`` shortened so that the grid ends at ``laps T`` exactly.
        ``kwargs``: ``name`` and ``period``.
        """
        s_geo, x, y, psi, kappa = (np.asarray(q, dtype=float) for q in geometry)
        t, s, v = (np.asarray(q, dtype=float) for q in timing)
        lap_time, length, turn = t[-1], s_geo[-1], psi[-1] - psi[0]
        steps = max(int(math.ceil(laps * lap_time / dt - 1e-9)), 1)
        clock = np.linspace(0.0, laps * lap_time, steps + 1) + start
        timing_lap = np.minimum(np.floor(clock / lap_time), laps + (start > 0) - 1)
        along = np.interp(clock - timing_lap * lap_time, t, s) + timing_lap * length
        speed = np.interp(clock - timing_lap * lap_time, t, v)
        lap = np.minimum(np.floor(along / length), laps + (start > 0) - 1)
        at = along - lap * length
        pose = [np.interp(at, s_geo, q) for q in (x, y)]
        pose.append(np.interp(at, s_geo, psi) + lap * turn)
        omega = np.interp(at, s_geo, kappa) * speed
        return cls(laps * lap_time / steps, np.stack([*pose, speed, omega], axis=-1), **kwargs)

    def state_scalar(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x_r, y_r, psi_r, v_r, omega_r)`` at one time ``t`` (s); see the class formula."""
        position = min(max(t, 0.0), self.duration) / self.dt
        i = min(int(position), len(self.table) - 2)
        f = position - i
        a, b = self.table[i : i + 2].tolist()
        x, y, psi, v, omega = (qa + f * (qb - qa) for qa, qb in zip(a, b, strict=True))
        if t > self.duration:
            return x, y, psi, 0.0, 0.0
        return x, y, psi, v, omega

    def _state_array(self, t: np.ndarray) -> np.ndarray:
        position = np.clip(t, 0.0, self.duration) / self.dt
        i = np.minimum(np.floor(position).astype(int), len(self.table) - 2)
        f = (position - i)[..., None]
        a, b = self.table[i], self.table[i + 1]
        out = a + f * (b - a)
        out[..., 3:] *= (t <= self.duration)[..., None]
        return out


def initial_state(
    reference, lateral_offset: float = 0.3, heading_offset: float = 0.2
) -> np.ndarray:
    r"""Robot start state: the reference start pose shifted sideways and turned, at rest.

    .. math::
        [x_0 - d \sin\psi_0,\; y_0 + d \cos\psi_0,\; \psi_0 + \Delta\psi,\; 0,\; 0]

    with :math:`(x_0, y_0, \psi_0)` = ``reference.start_pose()``, ``d = lateral_offset``
    (m, positive to the LEFT of the path direction) and ``heading_offset`` (rad, positive
    counter-clockwise). Spec defaults: 0.3 m and 0.2 rad.

    Returns
    -------
    ndarray (5,)
        ``[x, y, psi, v, omega]`` (m, m, rad, m/s, rad/s).
    """
    x0, y0, psi0 = reference.start_pose()
    return np.array(
        [
            x0 - lateral_offset * math.sin(psi0),
            y0 + lateral_offset * math.cos(psi0),
            psi0 + heading_offset,
            0.0,
            0.0,
        ]
    )


def _check_points(points) -> np.ndarray:
    """Waypoints as a float (N, 2) array; ValueError saying what is wrong otherwise."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"waypoints must have shape (N, 2), got {points.shape}")
    if not np.all(np.isfinite(points)):
        rows = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
        raise ValueError(f"waypoints contain NaN or inf values (rows {rows.tolist()})")
    if len(points) < 2:
        raise ValueError(f"need at least 2 waypoints, got {len(points)}")
    repeated = np.flatnonzero(np.all(np.diff(points, axis=0) == 0, axis=1))
    if repeated.size:
        raise ValueError(f"repeated consecutive waypoints at rows {(repeated + 1).tolist()}")
    return points


def _read_xy_csv(path: Path) -> np.ndarray:
    """The ``x`` and ``y`` columns of a CSV file as a float (N, 2) array.

    A UTF-8 byte-order mark (as spreadsheet programs write) is skipped; a header naming a
    column twice is refused, and so is a field longer than ``csv.field_size_limit()``.
    """
    try:
        with io.StringIO(read_text(path), newline="") as file:  # bounded, regular files only
            reader = csv.DictReader(file, skipinitialspace=True)
            columns = [name.strip() for name in reader.fieldnames or []]
            repeated = sorted({c for c in columns if columns.count(c) > 1})
            if repeated:
                raise ValueError(f"header names column(s) {repeated} more than once")
            if "x" not in columns or "y" not in columns:
                raise ValueError(f"needs header columns 'x' and 'y', found {columns}")
            reader.fieldnames = columns
            rows = list(reader)
    except csv.Error as error:
        raise ValueError(f"not a waypoint table ({error}; waypoint files hold numbers)") from None
    try:
        return np.array([[float(row["x"]), float(row["y"])] for row in rows]).reshape(-1, 2)
    except (TypeError, ValueError) as error:
        raise ValueError(f"non-numeric x/y value ({error})") from None


def rounded_pieces(points: np.ndarray, radius: float) -> list[tuple[float, ...]]:
    """Straight and arc pieces ``(x0, y0, heading0, length, curvature)`` of the polyline
    with corners rounded (see :class:`WaypointPath`); zero-length pieces are dropped."""
    delta = np.diff(points, axis=0)
    length = np.hypot(delta[:, 0], delta[:, 1])
    raw_heading = np.arctan2(delta[:, 1], delta[:, 0])
    turn = wrap_angle(np.diff(raw_heading))
    if np.any(np.abs(turn) > _MAX_TURN):
        i = int(np.argmax(np.abs(turn))) + 1
        raise ValueError(f"turn of {np.degrees(turn[i - 1]):.1f} deg at waypoint {i} (max 175)")
    heading = raw_heading[0] + np.concatenate([[0.0], np.cumsum(turn)])
    share = np.full(len(length), 0.5)
    share[[0, -1]] = 1.0
    tan_half = np.tan(0.5 * np.abs(turn))
    tangent = np.minimum.reduce(
        [radius * tan_half, share[:-1] * length[:-1], share[1:] * length[1:]]
    )
    tangent = np.concatenate([[0.0], tangent, [0.0]])
    pieces = []
    for j, (start, direction) in enumerate(zip(points[:-1], delta / length[:, None], strict=True)):
        pieces.append(
            (
                *(start + tangent[j] * direction),
                heading[j],
                length[j] - tangent[j] - tangent[j + 1],
                0.0,
            )
        )
        if j < len(turn) and tangent[j + 1] > 0:
            arc_radius = tangent[j + 1] / tan_half[j]
            corner_in = points[j + 1] - tangent[j + 1] * direction
            pieces.append(
                (*corner_in, heading[j], arc_radius * abs(turn[j]), np.sign(turn[j]) / arc_radius)
            )
    return [piece for piece in pieces if piece[3] > 1e-12]
