"""What a seed fixes, as --help and the docs say: the noise, terrain and EKF streams, not
the start pose (every seed starts from the paper's 0.3 m / 0.2 rad offset)."""

from __future__ import annotations

import numpy as np

from controllers import registry
from plant.interface import PlantConfig
from plant.terrain import Terrain
from scenarios.cli import build_parser
from sim.references import Square, initial_state
from sim.runner import run_episode


def runs(seeds):
    config = PlantConfig(terrain=Terrain.from_preset("slippery_uneven"))
    pi = registry.make("pi")
    return [run_episode(pi, Square(), config, seed, duration=3.0) for seed in seeds]


def test_every_seed_starts_from_the_papers_pose_and_draws_its_own_streams():
    first, again, other = runs((0, 0, 1))
    start = initial_state(Square())
    for trace in (first, other):
        true_start = [trace.x[0], trace.y[0], trace.psi[0], trace.v[0], trace.omega[0]]
        np.testing.assert_array_equal(true_start, start)
    # the EKF's initial estimate error is the seed's
    assert first.x_hat[0] != other.x_hat[0]
    assert first.x_hat[0] == again.x_hat[0]
    # so are the sensor noise and the terrain: the same seed repeats the run to the bit
    np.testing.assert_array_equal(first.x, again.x)
    assert not np.array_equal(first.x, other.x)


def test_the_help_says_what_a_seed_fixes():
    text = " ".join(build_parser("square", "").format_help().split())
    for words in ("sensor noise", "unevenness", "initial estimate error", "same pose"):
        assert words in text
    assert "0.3 m sideways and 0.2 rad" in text
