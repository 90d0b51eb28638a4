"""Batched evaluation: one learned agent driving several seeds at once on the batched plant
(``sim.runner.run_episodes``) gives the traces and metrics of the one-run loop, and the
suite runs a learned agent's seeds of one variant as one batched episode."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from controllers import registry
from plant.disturbances import Disturbances
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from scenarios import suite
from scenarios.experiment import Experiment, run_one, run_together
from sim.references import Lemniscate, Square
from sim.runner import Robot, can_batch, run_batch, run_episode, run_episodes

#: Slippery, uneven ground with b1, b2 off by 25 %: slip, sensor noise, outliers and the
#: EKF's corrections all reach the observation.
SLIPPERY = PlantConfig(
    params=ModelParams().scaled(1.25), terrain=Terrain.from_preset("slippery_uneven")
)
COMPARED = ("x", "y", "psi", "v", "omega", "x_hat", "y_hat", "psi_hat", "u_v", "u_omega")


@pytest.fixture(scope="module")
def agents():
    """One agent of each policy kind: feed-forward, windowed LSTM (off-policy), recurrent
    PPO, all with the EKF-correction and error-tail terms, and a flat-trained one; on
    onnxruntime (robots in one predict_rows call) and one on torch (robot by robot)."""
    names = ("td3_paths", "td3_lstm_paths", "ppo_lstm_paths", "ddpg_flat")
    built = {name: registry.build(registry.resolve(name)) for name in names}
    built["ddpg_flat_torch"] = registry.build(registry.resolve("ddpg_flat"), runtime="torch")
    return built


@pytest.mark.parametrize(
    "name", ["td3_paths", "td3_lstm_paths", "ppo_lstm_paths", "ddpg_flat", "ddpg_flat_torch"]
)
def test_a_batched_episode_is_the_one_run_loop_for_every_seed(agents, name):
    controller = agents[name]
    reference, seeds = Square(), [0, 3, 7]
    batch = run_episodes(controller, reference, SLIPPERY, seeds, duration=12.0, scenario="s")
    for seed, trace in zip(seeds, batch, strict=True):
        single = run_episode(controller, reference, SLIPPERY, seed, duration=12.0, scenario="s")
        assert (trace.seed, trace.scenario, trace.controller) == (seed, "s", controller.name)
        assert len(trace) == len(single) == 120
        np.testing.assert_array_equal(trace.t, single.t)
        for column in COMPARED:
            np.testing.assert_allclose(trace.column(column), single.column(column), atol=1e-9)
        np.testing.assert_allclose(trace.extra["slip_ratio"], single.extra["slip_ratio"])
        assert np.all(np.isfinite(trace.step_ms)) and np.all(trace.step_ms > 0)


def test_the_batched_seeds_differ_as_their_runs_do(agents):
    """Each robot has its own streams: two seeds give two different runs (a batch that
    shared one robot's noise would pass the equality test only for one seed)."""
    a, b = run_episodes(agents["td3_paths"], Lemniscate(), SLIPPERY, [0, 1], duration=5.0)
    assert np.max(np.abs(a.x_hat - b.x_hat)) > 1e-4


def test_several_agents_on_several_plants_share_one_batch(agents):
    """run_batch: each robot its own controller, plant and seed, on one batched plant; each
    trace is that robot's one-run loop."""
    flat = PlantConfig(terrain=Terrain.from_preset("flat"))
    robots = [
        Robot(agents["td3_lstm_paths"], SLIPPERY, 1, "memory"),
        Robot(agents["ddpg_flat"], flat, 2, "nominal"),
        Robot(agents["td3_lstm_paths"], flat, 1, "nominal"),
        Robot(agents["ppo_lstm_paths"], SLIPPERY, 5),
    ]
    traces = run_batch(robots, Lemniscate(), duration=8.0)
    for robot, trace in zip(robots, traces, strict=True):
        single = run_episode(robot.controller, Lemniscate(), robot.plant, robot.seed, duration=8.0)
        assert trace.scenario == (robot.scenario or "lemniscate")
        for column in COMPARED:
            np.testing.assert_allclose(trace.column(column), single.column(column), atol=1e-9)


def test_run_together_gives_the_rows_of_run_one(agents):
    """Learned runs batched, a classical one alone, in the order given; the metrics agree
    to 1e-6 (a closed loop of hundreds of steps carries the batched plant's last-bit
    differences, NumPy's vectorised cos and sin, to about 1e-8 in pos_rmse)."""
    lemniscate = {"reference": Lemniscate(), "duration": 40.0}
    nominal = Experiment(name="lemniscate/nominal", plant=PlantConfig(), **lemniscate)
    memory = Experiment(name="memory/lemniscate", plant=SLIPPERY, **lemniscate)
    pi = registry.build(registry.resolve("pi"))
    runs = [
        (agents["td3_lstm_paths"], memory, 2),
        (pi, memory, 2),
        (agents["td3_paths"], nominal, 4),
        (agents["td3_lstm_paths"], memory, 4),
    ]
    for (controller, experiment, seed), (row, _) in zip(runs, run_together(runs), strict=True):
        want, _ = run_one(controller, experiment, seed)
        assert (row["controller"], row["scenario"]) == (controller.name, experiment.name)
        for metric in ("pos_rmse", "pos_iae", "psi_iae", "tvu"):
            assert row[metric] == pytest.approx(want[metric], rel=1e-6), metric
    square = Experiment(name="square/nominal", reference=Square(), plant=PlantConfig())
    with pytest.raises(ValueError, match="one reference and duration"):
        run_together([runs[0], (agents["td3_paths"], square, 0)])


def test_what_cannot_run_as_a_batch_runs_alone():
    """A classical controller and a residual agent (its NMPC solves per robot) have no
    batched form, and the batched plant models no disturbances: run_seeds falls back to
    one run after another, and run_episodes refuses."""
    td3 = registry.build(registry.resolve("td3"))
    disturbed = PlantConfig(disturbances=Disturbances(latency=0.1))
    assert can_batch(td3, PlantConfig()) and not can_batch(td3, disturbed)
    for name in ("pi", "td3_residual"):
        controller = registry.build(registry.resolve(name))
        assert not can_batch(controller, PlantConfig())
        with pytest.raises(ValueError, match="cannot run as a batch"):
            run_episodes(controller, Lemniscate(), PlantConfig(), [0, 1], duration=1.0)


def test_the_suite_batches_learned_runs_by_reference_and_the_rest_by_variant():
    args = suite.parse_args(["--tests", "lemniscate,memory", "--controllers", "pi,td3,td3_paths"])
    tasks, _ = suite.plan(args)
    groups = suite.worker_groups(tasks)
    assert sorted(t.key for g in groups for t in g) == sorted(t.key for t in tasks)
    for group in groups:
        if suite.batchable(group[0]):
            assert all(map(suite.batchable, group)) and len(group) <= suite.BATCH_RUNS
            assert len({(t.variant.reference, t.variant.duration) for t in group}) == 1
        else:
            assert len({(t.controller, t.variant) for t in group}) == 1
            assert sorted(t.seed for t in group) == list(range(5))
    learned = [g for g in groups if suite.batchable(g[0])]
    assert any(len({t.controller for t in g}) > 1 for g in learned)  # versions share batches
    assert any(len({t.variant for t in g}) > 1 for g in learned)  # and variants
    assert not suite.batchable(next(t for t in tasks if t.controller == "pi"))
    assert all(len(g) == 1 for g in suite.worker_groups(tasks, batch=False))


def test_batched_and_unbatched_suites_agree(tmp_path):
    argv = ["--quick", "--tests", "lemniscate", "--controllers", "td3,pi", "--seeds", "2"]
    argv += ["--no-plot", "--workers", "1"]
    rows = {}
    for mode in ([], ["--unbatched"]):
        out = tmp_path / ("batched" if not mode else "unbatched")
        assert suite.main([*argv, *mode, "--output", str(out)]) == 0
        with open(out / "metrics.csv", newline="") as f:
            runs = csv.DictReader(f)
            rows[bool(mode)] = {(r["controller"], r["scenario"], r["seed"]): r for r in runs}
    assert len(rows[False]) == 8 and rows[False].keys() == rows[True].keys()
    for key, row in rows[False].items():
        for metric in ("pos_rmse", "pos_iae", "tvu"):
            assert float(row[metric]) == pytest.approx(float(rows[True][key][metric]), rel=1e-6)


def test_an_exported_policy_refuses_rows_of_the_wrong_shape_or_not_finite(agents):
    policy = agents["td3_paths"].model
    good = np.zeros((3, policy.obs_dim), np.float32)
    actions, _ = policy.predict_rows(good)
    assert actions.shape == (3, 2)
    with pytest.raises(ValueError, match="shape"):
        policy.predict_rows(good[:, 1:])
    good[1, 4] = np.nan
    with pytest.raises(ValueError, match="finite"):
        policy.predict_rows(good)


@pytest.mark.parametrize("name", ["td3_lstm_paths", "ppo_lstm_paths"])
def test_rows_without_episode_starts_go_on_as_predict_does(agents, name):
    """A recurrent exported policy's state carries on when no episode_start is given, in
    predict_rows as in predict; robot k's actions are predict's for robot k alone."""
    policy = agents[name].model
    rng = np.random.default_rng(3)
    steps = rng.uniform(-1, 1, (4, 2, policy.obs_dim)).astype(np.float32)
    rows_state = None
    singles = [None, None]
    for obs in steps:
        actions, rows_state = policy.predict_rows(obs, rows_state)
        for k in range(2):
            single, singles[k] = policy.predict(obs[k], singles[k])
            np.testing.assert_allclose(actions[k], single, atol=1e-6)
