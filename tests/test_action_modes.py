"""Evaluation on the mean action and on sampled actions, and the training-history rows."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from controllers import registry
from learning.algos.table import AGENTS, get_spec
from learning.config import TrainSettings
from learning.deploy.controller import AGENT_DIR, LearnedController
from learning.training.evaluation import (
    TrackingEvalCallback,
    action_modes,
    evaluate,
    evaluate_metrics,
    main,
)

SHORT = {"lemniscate": 20.0, "square": 20.0}


def test_stochastic_agents_are_the_gaussian_ones():
    stochastic = {name for name in AGENTS if get_spec(name).stochastic}
    assert stochastic == {"ppo", "sac", "ppo_lstm", "sac_lstm"}
    assert action_modes("sac_lstm") == {"mean": True, "sampled": False}
    assert action_modes("td3") == {"mean": True}


@pytest.mark.parametrize(
    "agent", [pytest.param("sac", marks=pytest.mark.slow), "td3_lstm", "ppo_lstm"]
)
def test_the_mean_mode_is_the_shipped_adapter_exactly(agent):
    ours = evaluate(LearnedController.from_checkpoint(AGENT_DIR / agent), [0], SHORT)
    assert ours == evaluate(registry.make(agent, runtime="torch"), [0], SHORT)


@pytest.mark.parametrize("agent", ["sac", pytest.param("ppo_lstm", marks=pytest.mark.slow)])
def test_sampled_actions_are_seeded_rougher_and_leave_torch_alone(agent):
    controller = LearnedController.from_checkpoint(AGENT_DIR / agent, deterministic=False)
    torch.manual_seed(123)
    outer = torch.get_rng_state()
    first = evaluate_metrics(controller, [0, 1], SHORT, metrics=("pos_rmse", "tvu"))
    assert torch.equal(torch.get_rng_state(), outer)
    again = evaluate_metrics(controller, [0, 1], SHORT, metrics=("pos_rmse", "tvu"))
    assert again == first
    controller.deterministic = True
    mean = evaluate_metrics(controller, [0, 1], SHORT, metrics=("pos_rmse", "tvu"))
    for scenario in SHORT:
        assert first[scenario]["pos_rmse"] != mean[scenario]["pos_rmse"]
        # sampling adds independent noise to every input: the inputs vary more
        assert np.mean(first[scenario]["tvu"]) > np.mean(mean[scenario]["tvu"])
        assert first[scenario]["pos_rmse"][0] != first[scenario]["pos_rmse"][1]


def test_a_deterministic_actor_acts_the_same_in_both_modes():
    sampled = LearnedController.from_checkpoint(AGENT_DIR / "td3", deterministic=False)
    mean = LearnedController.from_checkpoint(AGENT_DIR / "td3")
    assert evaluate(sampled, [0], SHORT) == evaluate(mean, [0], SHORT)


def test_cli_prints_both_modes_and_rejects_a_bad_checkpoint(tmp_path, capsys):
    assert main([str(AGENT_DIR / "sac"), "--seeds", "0", "--duration", "15"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert [r.split("|")[1].strip() for r in rows[1:]] == ["mean", "mean", "sampled", "sampled"]
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "missing model.zip" in err


def test_history_rows_of_an_older_run_are_kept_under_the_new_columns(tmp_path):
    history = tmp_path / "evaluations.csv"
    history.write_text("steps,wall_s,score,best_score\n8000,87.9,4.77,4.77\n")
    callback = TrackingEvalCallback(
        None, TrainSettings(), tmp_path / "best.zip", tmp_path / "last.zip", history
    )
    callback._append(
        {"steps": 16000, "episodes": 26, "wall_s": 180.0, "score": 1.4, "best_score": 1.4}
    )
    callback._append(
        {"steps": 24000, "episodes": 40, "wall_s": 270.0, "score": 1.2, "best_score": 1.2}
    )
    with history.open(newline="") as file:
        rows = list(csv.DictReader(file))
    assert list(rows[0]) == ["steps", "wall_s", "score", "best_score", "episodes"]
    assert rows[0]["steps"] == "8000" and rows[0]["episodes"] == ""
    assert [r["episodes"] for r in rows[1:]] == ["26", "40"]
