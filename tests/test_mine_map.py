"""The shipped mine map: the route stays clear of the walls, clearance of known points."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest

from scenarios.make_mine_map import MAP_PATH, build_map
from scenarios.mine_map import MineMap, Tunnel, clearance_metrics

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def mine():
    return MineMap.load()


def corridor():
    """One 4-m-wide straight tunnel along the x axis from 0 to 10 m."""
    tunnel = Tunnel("test", 4.0, np.array([[0.0, 0.0], [10.0, 0.0]]))
    return MineMap([tunnel], {"A": (1, 0)}, [[1, 0], [9, 0]])


def test_shipped_file_matches_its_generator():
    assert json.loads(MAP_PATH.read_text()) == build_map()


def test_map_dimensions_and_widths(mine):
    x_min, x_max, y_min, y_max = mine.extent()
    assert 35 <= x_max - x_min <= 45 and 25 <= y_max - y_min <= 35
    assert all(3.0 <= t.width <= 5.0 for t in mine.tunnels)
    assert set(mine.waypoints) == {"A", "B", "C"}


def test_route_runs_a_b_c_with_a_sharp_turn_at_b(mine):
    route = mine.route()
    for point, name in zip(route, "ABC", strict=True):
        np.testing.assert_allclose(point, mine.waypoints[name])
    d_in, d_out = route[1] - route[0], route[2] - route[1]
    turn = np.degrees(np.arctan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out))
    assert 90 <= abs(turn) <= 120


def test_mine_reference_stays_one_metre_from_the_walls(mine):
    ref = mine.mine_reference(speed=0.3)
    state = ref.state(np.linspace(0, ref.duration, 5001))
    assert np.all(mine.contains(state[:, :2]))
    assert mine.clearance(state[:, :2]).min() >= 1.0
    np.testing.assert_allclose(state[[0, -1], :2], mine.route()[[0, -1]], atol=1e-9)
    assert np.max(np.abs(state[:, 4])) <= 1.0
    assert ref.name == "mine" and np.max(state[:, 3]) == pytest.approx(0.3)


def test_clearance_of_known_points():
    m = corridor()
    points = np.array([[5, 0], [5, 1.5], [5, -2], [5, 3], [-1, 0], [12, 0]])
    np.testing.assert_allclose(m.clearance(points), [2.0, 0.5, 0.0, -1.0, 1.0, -0.0])
    np.testing.assert_array_equal(m.contains(points), [True, True, True, False, True, True])


def test_clearance_is_vectorised_over_any_shape(mine):
    grid = np.zeros((3, 4, 2))
    assert mine.clearance(grid).shape == (3, 4)
    assert np.ndim(mine.clearance([4.0, 5.0])) == 0
    assert mine.clearance(mine.waypoints["A"]) == pytest.approx(2.5)  # centre of a 5-m drive


def test_clearance_at_a_junction_is_the_best_capsule(mine):
    # 2.5 m up cross-cut 1 from the drive's centreline: on both centrelines' reach
    assert mine.clearance([8.0, 7.0]) == pytest.approx(2.0)
    assert mine.clearance([8.0, 5.0]) == pytest.approx(2.5)


def test_wall_contacts_count_transitions_not_samples():
    m = corridor()
    y = np.array([0, 0, 1.9, 1.9, 1.9, 0, 0, -1.8, 0, 1.95])  # clearance < 0.25 at |y| > 1.75
    metrics = clearance_metrics(np.column_stack([np.full_like(y, 5.0), y]), m)
    assert metrics["wall_contacts"] == 3
    assert metrics["min_clearance"] == pytest.approx(0.05)
    starts_touching = clearance_metrics([[5, 1.9], [5, 0]], m)
    assert starts_touching["wall_contacts"] == 1


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="absent.json: file not found"):
        MineMap.load(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"tunnels": []}')
    with pytest.raises(ValueError, match="bad.json: not a valid mine map"):
        MineMap.load(bad)


def test_draw_fills_tunnels_and_labels_waypoints(mine):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    mine.draw(ax, resolution=0.2)
    labels = {text.get_text() for text in ax.texts}
    assert labels == {"A", "B", "C"}
    assert len(ax.collections) >= 2  # floor fill and walls
    plt.close(fig)
