"""Reference trajectories: closed forms against finite differences, timing and geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.references import Lemniscate, SampledPath, Square, WaypointPath, initial_state

WAYPOINTS = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [1.0, 7.0]])


def tabulated_lemniscate(dt: float = 0.1, duration: float = 60.0) -> SampledPath:
    """The default lemniscate's states every ``dt`` s, as a SampledPath."""
    times = np.linspace(0.0, duration, round(duration / dt) + 1)
    return SampledPath(dt, Lemniscate().state(times), name="tabulated lemniscate")


def all_references():
    return [
        Lemniscate(),
        Square(),
        WaypointPath(WAYPOINTS, 0.5, corner_radius=1.0),
        tabulated_lemniscate(),
    ]


def unwrap_gap(a, b):
    """Largest |a - b| with angle differences wrapped to (-pi, pi]."""
    return np.max(np.abs(np.angle(np.exp(1j * (a - b)))))


# --- contract shared by every reference -------------------------------------------------


@pytest.mark.parametrize("ref", all_references(), ids=lambda r: r.name)
def test_state_shape_contract(ref):
    assert ref.state(1.0).shape == (5,)
    assert ref.state(3).shape == (5,)
    assert ref.state(np.float64(2.0)).shape == (5,)
    assert ref.state(np.array(2.0)).shape == (5,)
    assert ref.state(np.linspace(0, 10, 7)).shape == (7, 5)
    assert ref.state(np.zeros((2, 3, 4))).shape == (2, 3, 4, 5)
    assert ref.xy_path(50).shape == (50, 2)
    assert isinstance(ref.name, str) and ref.duration > 0


@pytest.mark.parametrize("ref", all_references(), ids=lambda r: r.name)
def test_scalar_fast_path_matches_array_path(ref):
    t = np.linspace(-1.0, ref.duration + 5.0, 1001)
    scalar = np.array([ref.state_scalar(float(ti)) for ti in t])
    np.testing.assert_allclose(scalar, ref.state(t), atol=1e-12)


@pytest.mark.parametrize("ref", all_references(), ids=lambda r: r.name)
def test_after_the_end_the_final_point_is_held_at_rest(ref):
    end, later = ref.state(ref.duration), ref.state(np.array([ref.duration + 1.0, 1e4]))
    np.testing.assert_allclose(later[:, :3], np.tile(end[:3], (2, 1)), atol=1e-12)
    np.testing.assert_array_equal(later[:, 3:], 0.0)
    assert end[3] > 0


@pytest.mark.parametrize("ref", all_references(), ids=lambda r: r.name)
def test_start_pose_is_the_state_at_zero(ref):
    np.testing.assert_allclose(ref.start_pose(), ref.state(0.0)[:3])


# --- lemniscate --------------------------------------------------------------------------


def test_lemniscate_position_formula_and_start():
    ref = Lemniscate()
    t = np.linspace(0, 168, 301)
    s = 0.075 * t
    np.testing.assert_allclose(ref.state(t)[:, 0], 4 * np.cos(s), atol=1e-12)
    np.testing.assert_allclose(ref.state(t)[:, 1], 4 * np.sin(s) * np.cos(s), atol=1e-12)
    np.testing.assert_allclose(ref.state(0.0), [4.0, 0.0, np.pi / 2, 0.3, 0.075], atol=1e-12)


def test_lemniscate_heading_speed_and_rate_match_finite_differences():
    ref, h = Lemniscate(), 1e-4
    t = np.linspace(0.5, 167.5, 2001)
    ahead, behind, now = ref.state(t + h), ref.state(t - h), ref.state(t)
    velocity = (ahead[:, :2] - behind[:, :2]) / (2 * h)
    np.testing.assert_allclose(now[:, 3], np.linalg.norm(velocity, axis=1), rtol=1e-6)
    assert unwrap_gap(now[:, 2], np.arctan2(velocity[:, 1], velocity[:, 0])) < 1e-6
    heading_rate = (ahead[:, 2] - behind[:, 2]) / (2 * h)
    np.testing.assert_allclose(now[:, 4], heading_rate, atol=1e-6)


def test_lemniscate_heading_is_continuous():
    psi = Lemniscate().state(np.linspace(0, 168, 20001))[:, 2]
    assert np.max(np.abs(np.diff(psi))) < 0.01  # |omega_r| dt, no 2 pi jumps
    assert -np.pi / 4 - 1e-9 <= psi.min() and psi.max() <= 5 * np.pi / 4 + 1e-9


def test_lemniscate_default_speed_range():
    v = Lemniscate().state(np.linspace(0, 2 * np.pi / 0.075, 100001))[:, 3]
    # exact bounds a f sqrt(7)/4 and a f sqrt(2) with a f = 0.3 m/s: the quoted 0.20-0.42
    assert v.min() == pytest.approx(0.3 * math.sqrt(7) / 4, abs=1e-6)  # 0.198
    assert v.max() == pytest.approx(0.3 * math.sqrt(2), abs=1e-6)  # 0.424


def test_lemniscate_scale_and_shift():
    base, moved = Lemniscate(), Lemniscate(scale=1.25, center=(1.0, -0.5))
    t = np.linspace(0, 168, 101)
    a, b = base.state(t), moved.state(t)
    np.testing.assert_allclose(b[:, :2], 1.25 * a[:, :2] + [1.0, -0.5], atol=1e-12)
    np.testing.assert_allclose(b[:, 2], a[:, 2], atol=1e-12)
    np.testing.assert_allclose(b[:, 3], 1.25 * a[:, 3], atol=1e-12)
    np.testing.assert_allclose(b[:, 4], a[:, 4], atol=1e-12)  # rate is scale-free


def test_lemniscate_randomised_stays_within_spread():
    rng = np.random.default_rng(0)
    for _ in range(50):
        ref = Lemniscate.randomised(rng, spread=0.25)
        assert 0.75 <= ref.scale <= 1.25
        assert max(abs(c) for c in ref.center) <= 1.0


# --- square ------------------------------------------------------------------------------


def test_square_lap_time_and_duration():
    ref = Square()
    assert 4 * ref.edge_time == pytest.approx(33.333, abs=1e-3)
    assert ref.duration == pytest.approx(333.333, abs=1e-3)
    np.testing.assert_allclose(ref.state(4 * ref.edge_time)[:2], [0, 0], atol=1e-12)


def test_square_corners_and_heading_steps():
    ref, edge = Square(), 5.0 / 0.6
    corners = ref.state(edge * np.arange(5))
    np.testing.assert_allclose(corners[:, :2], [[0, 0], [5, 0], [5, 5], [0, 5], [0, 0]], atol=1e-9)
    mid_edges = ref.state(edge * (np.arange(40) + 0.5))
    np.testing.assert_allclose(mid_edges[:, 2], 0.5 * np.pi * np.arange(40))
    np.testing.assert_array_equal(mid_edges[:, 3:], [[0.6, 0.0]] * 40)


def test_square_points_lie_on_the_edges():
    xy = Square(start=(1.0, 2.0)).state(np.linspace(0, 333, 5001))[:, :2] - [1.0, 2.0]
    on_edge = np.minimum.reduce(
        [abs(xy[:, 0]), abs(xy[:, 0] - 5), abs(xy[:, 1]), abs(xy[:, 1] - 5)]
    )
    assert on_edge.max() < 1e-9
    assert xy.min() >= -1e-9 and xy.max() <= 5 + 1e-9


# --- waypoint path -----------------------------------------------------------------------


def test_waypoint_path_passes_near_each_waypoint():
    radius = 1.0
    xy = WaypointPath(WAYPOINTS, 0.5, corner_radius=radius).xy_path(20001)
    for point in WAYPOINTS:
        assert np.min(np.linalg.norm(xy - point, axis=1)) < radius
    np.testing.assert_allclose(xy[[0, -1]], WAYPOINTS[[0, -1]], atol=1e-9)


def test_waypoint_path_constant_speed_and_geometry_consistency():
    ref, h = WaypointPath(WAYPOINTS, 0.5, corner_radius=1.0), 1e-4
    t = np.linspace(0.01, ref.duration - 0.01, 3001)
    now = ref.state(t)
    velocity = (ref.state(t + h)[:, :2] - ref.state(t - h)[:, :2]) / (2 * h)
    straight = now[:, 4] == 0
    assert straight.sum() > 1000
    np.testing.assert_allclose(now[straight, 3], 0.5)
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=1), now[:, 3], atol=1e-6)
    assert unwrap_gap(now[:, 2], np.arctan2(velocity[:, 1], velocity[:, 0])) < 1e-3
    assert np.max(np.abs(np.diff(now[:, 2]))) < 0.01  # rounded corners: continuous heading


def test_waypoint_path_respects_the_rate_limit_by_slowing():
    ref = WaypointPath(WAYPOINTS, 1.0, corner_radius=0.5, omega_max=0.8)
    state = ref.state(np.linspace(0, ref.duration, 20001))
    assert np.max(np.abs(state[:, 4])) <= 0.8 + 1e-12
    assert state[:, 3].min() == pytest.approx(0.4)  # 0.8 rad/s * 0.5 m on the arcs


def test_waypoint_path_sharp_corners_step_the_heading():
    ref = WaypointPath([[0, 0], [2, 0], [2, 2]], 0.5, corner_radius=0.0)
    assert ref.duration == pytest.approx(8.0)
    np.testing.assert_allclose(ref.state(np.array([1.0, 7.0]))[:, 2], [0, np.pi / 2])


def test_waypoint_heading_is_unwrapped_through_many_turns():
    spiral = [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0.1], [0.9, 0.1], [0.9, 0.9]]
    psi = WaypointPath(spiral, 0.2, corner_radius=0.2).state(np.linspace(0, 30, 3001))[:, 2]
    assert psi[-1] == pytest.approx(2 * np.pi + np.pi / 2)
    assert np.max(np.abs(np.diff(psi))) < 0.05


def write_csv(tmp_path, text):
    path = tmp_path / "route.csv"
    path.write_text(text)
    return path


def test_from_csv_reads_x_y_and_ignores_other_columns(tmp_path):
    path = write_csv(tmp_path, "id, y, x\n0, 0, 0\n1, 0, 3\n2, 4, 3\n")
    ref = WaypointPath.from_csv(path, 0.5)
    np.testing.assert_allclose(ref.points, [[0, 0], [3, 0], [3, 4]])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a,b\n0,0\n1,1\n", "columns 'x' and 'y'"),
        ("x,y\n0,0\n1,nan\n", "NaN or inf"),
        ("x,y\n0,0\ninf,1\n", "NaN or inf"),
        ("x,y\n0,0\n", "at least 2"),
        ("x,y\n", "at least 2"),
        ("x,y\n0,0\n1,1\n1,1\n", "repeated consecutive"),
        ("x,y\n0,0\n1,one\n", "non-numeric"),
    ],
)
def test_from_csv_rejects_bad_files_naming_them(tmp_path, text, message):
    path = write_csv(tmp_path, text)
    with pytest.raises(ValueError, match=message) as error:
        WaypointPath.from_csv(path, 0.5)
    assert "route.csv" in str(error.value)


def test_from_csv_missing_file_and_bad_speed(tmp_path):
    with pytest.raises(ValueError, match="nowhere.csv: file not found"):
        WaypointPath.from_csv(tmp_path / "nowhere.csv", 0.5)
    path = write_csv(tmp_path, "x,y\n0,0\n1,1\n")
    for speed in (0.0, -1.0):
        with pytest.raises(ValueError, match=r"route.csv: .*speed > 0"):
            WaypointPath.from_csv(path, speed)


def test_waypoint_path_rejects_reversals():
    with pytest.raises(ValueError, match="turn of"):
        WaypointPath([[0, 0], [1, 0], [0, 0.01]], 0.5)


# --- initial state -----------------------------------------------------------------------


@pytest.mark.parametrize("ref", all_references(), ids=lambda r: r.name)
def test_initial_state_is_offset_left_and_turned(ref):
    x0, y0, psi0 = ref.start_pose()
    x, y, psi, v, omega = initial_state(ref)
    offset = np.array([x - x0, y - y0])
    assert np.linalg.norm(offset) == pytest.approx(0.3)
    left = np.array([-np.sin(psi0), np.cos(psi0)])
    assert offset @ left == pytest.approx(0.3)  # the whole offset points left
    assert psi - psi0 == pytest.approx(0.2)
    assert v == 0.0 and omega == 0.0


def test_initial_state_on_the_lemniscate():
    np.testing.assert_allclose(
        initial_state(Lemniscate()), [3.7, 0.0, np.pi / 2 + 0.2, 0, 0], atol=1e-12
    )


# --- sampled path ------------------------------------------------------------------------


def test_sampled_path_interpolates_the_lemniscate_within_the_second_derivative_bound():
    """Linear interpolation on a grid dt errs by at most max|q''| dt^2 / 8 per component:
    at the defaults |x''|, |y''| <= a f^2 sqrt(5) = 0.050 m/s^2, so 6.3e-5 m at dt = 0.1 s;
    psi, v, omega by the same bound from their own second differences."""
    dt, path = 0.1, tabulated_lemniscate()
    t = np.random.default_rng(0).uniform(0.0, 60.0, 2000)
    error = np.abs(path.state(t) - Lemniscate().state(t))
    fine = Lemniscate().state(np.linspace(0.0, 60.0, 60001))
    second = np.abs(np.diff(fine, 2, axis=0)).max(axis=0) / 1e-3**2  # per s^2
    assert second[0] <= 4.0 * 0.075**2 * math.sqrt(5.0)
    assert np.all(error.max(axis=0) <= second * dt**2 / 8 * 1.01 + 1e-12)
    assert error[:, :2].max() <= 6.3e-5


def test_sampled_path_retimed_runs_a_circle_at_its_speed():
    """A 2-m circle at 0.5 m/s against x = R cos(vt/R), y = R sin(vt/R), psi = vt/R + pi/2,
    omega = v/R: at the grid times to 1e-6 (geometry sampled every 1 mm), between them within
    the chord's sagitta v^2 dt^2 / (8 R) (7.7e-5 m at dt = 0.07 s)."""
    radius, speed = 2.0, 0.5
    s = np.linspace(0.0, 2 * math.pi * radius, 12567)
    angle = s / radius
    geometry = (s, radius * np.cos(angle), radius * np.sin(angle), angle + math.pi / 2, s * 0 + 0.5)
    lap = s[-1] / speed
    path = SampledPath.retimed(geometry, ([0.0, lap], [0.0, s[-1]], [speed, speed]), dt=0.07)
    assert path.duration == pytest.approx(lap, rel=1e-12) and path.dt <= 0.07

    def circle(t):
        return np.stack(
            [
                radius * np.cos(speed * t / radius),
                radius * np.sin(speed * t / radius),
                speed * t / radius + math.pi / 2,
                np.full_like(t, speed),
                np.full_like(t, speed / radius),
            ],
            axis=-1,
        )

    grid = np.arange(len(path.table)) * path.dt
    np.testing.assert_allclose(path.state(grid), circle(grid), rtol=0, atol=1e-6)
    t = np.linspace(0.0, lap, 333)
    sagitta = speed**2 * path.dt**2 / (8 * radius)
    np.testing.assert_allclose(path.state(t)[:, :2], circle(t)[:, :2], rtol=0, atol=1.01 * sagitta)
    np.testing.assert_allclose(path.state(t)[:, 2:], circle(t)[:, 2:], rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("dt", "table", "message"),
    [
        (0.0, np.zeros((3, 5)), "dt > 0"),
        (0.1, np.zeros((1, 5)), "shape"),
        (0.1, np.zeros((3, 4)), "shape"),
        (0.1, np.full((3, 5), np.nan), "NaN"),
    ],
)
def test_sampled_path_rejects_bad_tables(dt, table, message):
    with pytest.raises(ValueError, match=message):
        SampledPath(dt, table)
