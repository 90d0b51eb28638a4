"""The family of drawn training paths: limits, closure, heading, held-out box, streams."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from learning.config import ConfigError, from_dict
from learning.env.episode import EnvConfig, ReferenceTable, TrainingDistribution, draw_reference
from learning.env.paths import (
    ARC_STEP,
    PathFamily,
    Timing,
    draw_path,
    held_out_match,
    polygon_lap,
)
from plant.params import ModelParams
from scenarios.mine_map import MineMap
from sim.references import Lemniscate, SampledPath, Square
from tests.test_vec_env import CONFIG, _assert_env_k_is_the_single_env

LIMITS = ModelParams().limits
HORIZON = 64.0  # s, a 60-s episode with preview
KINDS = {
    "lemniscate": dict(lemniscate_weight=1.0, polygon_weight=0.0, spline_weight=0.0),
    "polygon": dict(lemniscate_weight=0.0, polygon_weight=1.0, spline_weight=0.0),
    "spline": dict(lemniscate_weight=0.0, polygon_weight=0.0, spline_weight=1.0),
}


def _draws(family: PathFamily, count: int, seed: int = 0) -> list[SampledPath]:
    rng = np.random.default_rng(seed)
    return [draw_path(rng, family, HORIZON, random_phase=True) for _ in range(count)]


def _steps(path: SampledPath) -> np.ndarray:
    """True at the grid intervals holding a sharp corner's heading step (> 0.2 rad in
    one interval; the bound on |omega_r| allows 0.05 rad at dt = 0.05 s)."""
    return np.abs(np.diff(path.table[:, 2])) > 0.2


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_keeps_speed_turn_rate_and_acceleration_within_bounds(kind):
    family = PathFamily(**KINDS[kind], stop_probability=0.5, profile_share=0.5)
    for path in _draws(family, 40):
        x, y, psi, v, omega = path.table.T
        assert path.name == f"drawn {kind}"
        assert path.duration >= HORIZON
        assert v.min() >= 0 and v.max() <= family.speed[1] + 1e-9 <= LIMITS.v_max
        assert np.abs(omega).max() <= family.omega_max * 1.01  # 1 %: kappa and v both interpolated
        assert np.abs(np.diff(v)).max() / path.dt <= family.acceleration * (1 + 1e-6)
        if kind != "polygon":
            assert not _steps(path).any()  # smooth kinds: no heading steps


def test_sharp_corners_step_the_heading_with_zero_turn_rate_and_slow_down_when_profiled():
    family = PathFamily(**KINDS["polygon"], rounded_share=0.0, profile_share=1.0)
    for path in _draws(family, 20, seed=3):
        steps = np.flatnonzero(_steps(path))
        assert steps.size >= 3  # at least a triangle's corners
        assert np.all(path.table[:, 4] == 0.0)  # straight sides only: omega_r = 0 throughout
        turns = np.diff(path.table[:, 2])[steps]
        assert np.all(np.abs(turns) <= math.radians(150) + 1e-9)
        # the grid point before the corner lies within dt of it: a dt of acceleration more
        assert np.all(
            path.table[steps, 3] <= family.corner_speed[1] + family.acceleration * path.dt
        )


def test_stops_hold_still_for_the_drawn_time():
    family = PathFamily(stop_probability=1.0, stop_duration=(2.0, 3.0))
    for path in _draws(family, 10, seed=4):
        standing = path.table[: round(path.period / path.dt), 3] == 0.0
        assert standing.sum() * path.dt >= 2.0 - 2 * path.dt  # one stop per lap, >= 2 s
        xy = path.table[:, :2][np.flatnonzero(standing)]
        np.testing.assert_allclose(xy, xy[:1].repeat(len(xy), 0), atol=1e-9)  # in one place


@pytest.mark.parametrize("kind", KINDS)
def test_closed_paths_return_to_their_start_after_a_lap(kind):
    for path in _draws(PathFamily(**KINDS[kind]), 10, seed=5):
        start, lap = path.state_scalar(0.0), path.state_scalar(path.period)
        assert math.dist(start[:2], lap[:2]) < 1e-3  # m, interpolation chord error
        turn = lap[2] - start[2]  # 0 for a lemniscate, +-2 pi for a simple loop
        expected = 0.0 if kind == "lemniscate" else math.copysign(2 * math.pi, turn)
        assert turn == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize("kind", KINDS)
def test_heading_is_the_direction_of_motion(kind):
    """psi_r against atan2 of the position's finite differences, where moving and away from
    sharp corners. The geometry is sampled every ARC_STEP / 4 = 12.5 mm, so a chord's
    direction is the mean of its ends' headings to within |kappa| 12.5 mm / 2."""
    for path in _draws(PathFamily(**KINDS[kind], stop_probability=0.5), 10, seed=6):
        x, y, psi, v, omega = path.table.T
        dx, dy = np.diff(x), np.diff(y)
        moving = np.minimum(v[1:], v[:-1]) > 1e-3
        corner = _steps(path)
        keep = moving & ~corner & ~np.roll(corner, 1) & ~np.roll(corner, -1)
        turn_rate = np.maximum(np.abs(omega[1:]), np.abs(omega[:-1]))
        kappa = turn_rate / np.maximum(np.maximum(v[1:], v[:-1]), 1e-9)
        middle = 0.5 * (psi[1:] + psi[:-1])
        error = np.angle(np.exp(1j * (np.arctan2(dy, dx) - middle)))
        assert np.all(np.abs(error[keep]) <= 1e-6 + 0.5 * kappa[keep] * ARC_STEP / 4)


def test_same_seed_same_path_and_another_seed_another():
    family = PathFamily()
    first, again, other = _draws(family, 5, 1), _draws(family, 5, 1), _draws(family, 5, 2)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.table, b.table)
    assert not any(np.array_equal(a.table[:5], b.table[:5]) for a, b in zip(first, other))


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        (dict(speed=(0.2, 1.5)), "speed"),
        (dict(speed=(0.5, 0.2)), "speed"),
        (dict(omega_max=3.0), "omega_max"),
        (dict(acceleration=0.0), "acceleration"),
        (dict(polygon_corners=(2, 5)), "polygon_corners"),
        (dict(polygon_corners=(3, 9)), "polygon_corners"),
        (dict(spline_points=(3, 6)), "spline_points"),
        (dict(polygon_side=(-1.0, 2.0)), "polygon_side"),
        (dict(corner_radius=(0.5, math.inf)), "corner_radius"),
        (dict(rounded_share=1.5), "rounded_share"),
        (dict(stop_probability=-0.1), "stop_probability"),
        (dict(stop_duration=(0.0, 1.0)), "stop_duration"),
        (dict(held_out_shape=-1.0), "held_out_shape"),
        (dict(dt=0.5), "dt"),
        (dict(lemniscate_weight=0.0, polygon_weight=0.0, spline_weight=0.0), "weight"),
    ],
)
def test_bad_ranges_are_refused_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        PathFamily(**changes)


def test_yaml_distribution_with_paths_and_its_errors():
    config = from_dict(EnvConfig, {"distribution": {"paths": {"speed": [0.3, 0.6]}}})
    assert config.distribution.paths == PathFamily(speed=(0.3, 0.6))
    with pytest.raises(ConfigError, match=r"env\.distribution\.paths: omega_max must be in"):
        from_dict(EnvConfig, {"distribution": {"paths": {"omega_max": 9}}}, "env")
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(EnvConfig, {"distribution": {"paths": {"sped": [0.3, 0.6]}}}, "env")
    with pytest.raises(ValueError, match="paths and rectangle_fraction exclude each other"):
        TrainingDistribution(paths=PathFamily(), rectangle_fraction=0.5)


# -- held out -------------------------------------------------------------------------------


def _lap_points(reference, lap_time: float) -> tuple[np.ndarray, float]:
    """(64, 2) points equally spaced in arc length along the closed lap (an open route
    closed by its chord), centred; and the mean speed (m/s)."""
    xy = reference.state(np.linspace(0.0, lap_time, 3001))[:, :2]
    closed = np.concatenate([xy, xy[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    at = np.linspace(0.0, s[-1], 64, endpoint=False)
    points = np.stack([np.interp(at, s, closed[:, 0]), np.interp(at, s, closed[:, 1])], -1)
    return points - points.mean(axis=0), (s[-2]) / lap_time


def _kabsch_distance(p: np.ndarray, q: np.ndarray) -> float:
    """RMS distance of two centred point sets after the best rotation by SVD (Kabsch),
    over every start point, both directions and the mirror image: an independent check of
    the family's FFT formula."""
    best = math.inf
    for variant in (q, q[::-1], q * [1, -1], (q * [1, -1])[::-1]):
        shifted = np.stack([np.roll(variant, c, axis=0) for c in range(len(q))])
        h = np.einsum("cji,jk->cik", shifted, p)  # cross-covariance, each shift
        u, sigma, vt = np.linalg.svd(h)
        sign = np.sign(np.linalg.det(u @ vt))  # a rotation, not a reflection
        trace = sigma[:, 0] + sign * sigma[:, 1]
        residual = (p**2).sum() + (variant**2).sum() - 2 * trace
        best = min(best, math.sqrt(max(residual.min(), 0.0) / len(p)))
    return best


def _held_out() -> dict[str, tuple]:
    lemniscate, square = Lemniscate(), Square()
    mine = MineMap.load().mine_reference()
    return {
        "lemniscate": _lap_points(lemniscate, 2 * math.pi / lemniscate.frequency),
        "square": _lap_points(square, 4 * square.edge_time),
        "mine": _lap_points(mine, mine.duration),
    }


@pytest.mark.slow  # 2000 draws with Procrustes distances: about a minute
def test_no_draw_lies_within_the_held_out_box_of_any_evaluation_reference():
    """Two thousand draws, half from a family aimed at the square (5 +- 0.5 m sides, sharp
    corners, its speed in range) and at the paper's lemniscate (scale 0.9-1.1): every lap is
    at least 0.49 m (shape) or 0.147 m/s (mean speed) from each held-out reference, by an
    independent distance (the box is 0.5 m and 0.15 m/s; 2 % for the resampling)."""
    aimed = PathFamily(
        lemniscate_weight=1.0,
        polygon_weight=1.0,
        spline_weight=0.0,
        speed=(0.2, 0.8),
        lemniscate_scale=(0.9, 1.1),
        rectangle_share=1.0,
        polygon_side=(4.5, 5.5),
        rounded_share=0.0,
        profile_share=0.0,
        stop_probability=0.0,
    )
    held_out = _held_out()
    checked = near = 0
    for family, count in ((aimed, 1000), (PathFamily(), 1000)):
        for path in _draws(family, count, seed=11):
            points, speed = _lap_points(path, path.period)
            radius = np.sqrt((points**2).sum(axis=1).mean())
            for reference, reference_speed in held_out.values():
                if abs(speed - reference_speed) >= 0.147:
                    continue
                # the shape distance is at least the difference of the RMS radii
                if abs(radius - np.sqrt((reference**2).sum(axis=1).mean())) >= 0.49:
                    continue
                near += 1
                assert _kabsch_distance(points, reference) >= 0.49
            checked += 1
    assert checked == 2000 and near > 100  # the aimed half came near, and was kept out


def test_the_box_rejects_a_draw_equal_to_each_held_out_reference():
    family = PathFamily()
    square = polygon_lap([[0, 0], [5, 0], [5, 5], [0, 5]], 0.0)
    assert (
        held_out_match(
            square, Timing(square.s / 0.6, square.s, np.full_like(square.s, 0.6)), family
        )
        == "square"
    )
    slower = Timing(square.s / 0.4, square.s, np.full_like(square.s, 0.4))
    assert held_out_match(square, slower, family) is None  # the same square at 0.4 m/s
    bigger = polygon_lap([[0, 0], [7, 0], [7, 7], [0, 7]], 0.0)
    assert (
        held_out_match(
            bigger, Timing(bigger.s / 0.6, bigger.s, np.full_like(bigger.s, 0.6)), family
        )
        is None
    )
    route = MineMap.load().route()
    mine = polygon_lap(np.roll(route, -1, axis=0), 0.0)
    assert (
        held_out_match(mine, Timing(mine.s / 0.3, mine.s, np.full_like(mine.s, 0.3)), family)
        == "mine"
    )


def test_the_box_rejects_the_papers_lemniscate_drawn_by_the_family():
    """A lemniscate draw at scale 1 and the paper's mean speed is never returned: the
    family draws again (here it must, every time, so it gives up with a clear error)."""
    speed = _held_out()["lemniscate"][1]
    family = PathFamily(
        **KINDS["lemniscate"], lemniscate_scale=(1.0, 1.0), speed=(speed, speed), omega_max=2.0
    )
    with pytest.raises(ValueError, match="held-out box"):
        draw_path(np.random.default_rng(0), family, HORIZON, random_phase=False)


# -- streams and the environments -------------------------------------------------------------


def _draw_reference_before(rng, config):
    """draw_reference as it was before the path family (the oracle for paths=None)."""
    d = config.distribution
    horizon = config.episode_length + max(config.observation.preview_times) + 1.0
    if rng.random() < d.rectangle_fraction:
        side, speed = rng.uniform(*d.rectangle_side), rng.uniform(*d.rectangle_speed)
        lap = 4.0 * side / speed
        t0 = rng.uniform(0.0, lap) if d.random_phase else 0.0
        start = tuple(rng.uniform(-0.5 * side, 0.0, size=2))
        return Square(side, speed, laps=int((t0 + horizon) // lap) + 1, start=start), t0
    period = 2.0 * math.pi / Lemniscate().frequency
    t0 = rng.uniform(0.0, period) if d.random_phase else 0.0
    return Lemniscate.randomised(rng, spread=d.spread, duration=t0 + horizon), t0


@pytest.mark.parametrize("rectangle_fraction", [0.0, 0.5])
def test_without_a_family_the_draws_are_bit_identical_to_before(rectangle_fraction):
    config = EnvConfig(distribution=TrainingDistribution(rectangle_fraction=rectangle_fraction))
    times = np.linspace(-1.0, 200.0, 77)
    for seed in range(6):
        new, old = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(4):
            (reference, t0), (expected, t0_before) = (
                draw_reference(new, config),
                _draw_reference_before(old, config),
            )
            assert type(reference) is type(expected) and t0 == t0_before
            np.testing.assert_array_equal(reference.state(times), expected.state(times))
        assert new.bit_generator.state == old.bit_generator.state


def test_the_reference_table_reads_sampled_paths_as_they_read_themselves():
    rng = np.random.default_rng(2)
    references = [
        *_draws(PathFamily(), 3, seed=8),
        Lemniscate.randomised(rng, duration=60.0),
        Square(4.0, 0.5, 1, (1.0, -1.0)),
        *_draws(PathFamily(dt=0.03), 1, seed=9),
    ]
    table = ReferenceTable(len(references))
    for k, reference in enumerate(references):
        table.assign(k, reference)
    t = rng.uniform(-5.0, 250.0, (len(references), 9))
    t[:, 0] = [ref.duration for ref in references]  # the last row itself
    expected = [[ref.state_scalar(float(tk)) for tk in row] for ref, row in zip(references, t)]
    np.testing.assert_allclose(table.state(t), expected, rtol=0, atol=1e-12)
    rows = np.array([5, 0])
    np.testing.assert_allclose(table.state(t[rows, 1], rows), np.array(expected)[rows, 1])


def test_env_k_reproduces_the_single_env_with_the_path_family():
    """Drawn paths of all kinds (the sampled table's formula) across autoresets."""
    config = dataclasses.replace(
        CONFIG, distribution=dataclasses.replace(CONFIG.distribution, paths=PathFamily())
    )
    assert _assert_env_k_is_the_single_env(config, 3, steps=230, seed=2) >= 6
