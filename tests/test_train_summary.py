"""The end of a training run: a summary table, where everything went, the next commands,
and a progress bar over the final evaluation."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from controllers import registry
from learning.config import AGENT_DIR, TrainSettings
from learning.training.evaluation import (
    condition_plant,
    evaluate,
    evaluate_metrics,
    mean_score,
    score,
)
from learning.training.train import main, run_summary
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from tests.conftest import write_tiny_config


def test_the_summary_of_a_shipped_agent_s_manifest_says_its_numbers():
    folder = AGENT_DIR / "td3"
    manifest = json.loads((folder / "manifest.json").read_text())
    text = run_summary(folder, folder / "work", manifest)
    worst = manifest["evaluation"]["worst"]
    assert f"finished: td3, {manifest['steps']:,} env steps" in text
    assert f"{manifest['wall_time_s'] / 60:.1f} min wall" in text
    assert f"{manifest['cpu_time_s'] / 60:.1f} min CPU" in text
    lemniscate = next(line for line in text.splitlines() if line.startswith("lemniscate "))
    assert lemniscate.split() == [
        "lemniscate",
        f"{worst['lemniscate']:.4f}",
        "0.1500",
        "yes" if worst["lemniscate"] <= 0.15 else "no",
    ]
    assert f"wrote {folder}/ (model.zip, config.yaml, manifest.json, evaluations.csv)" in text
    assert f"python -m scenarios.lemniscate --controller {folder}" in text
    assert f"python -m learning.export --agent td3 --checkpoint {folder}" in text


def test_score_is_the_worst_ratio_to_the_targets():
    settings = TrainSettings()
    results = {"lemniscate": [0.075, 0.03], "square": [0.15, 0.45]}
    assert score(results, settings) == max(0.075 / 0.15, 0.45 / 0.30)  # 1.5: square, seed 1


def test_the_final_evaluation_shows_its_progress(capsys):
    pi = registry.make("pi")
    evaluate_metrics(pi, [0, 1], {"lemniscate": 11.0, "square": 11.0}, progress="final evaluation")
    err = capsys.readouterr().err
    assert "final evaluation" in err and "4/4" in err


def test_a_training_run_ends_with_its_summary(tmp_path, capsys):
    out = tmp_path / "run"
    config = write_tiny_config(tmp_path, "td3")
    assert main(["--agent", "td3", "--config", str(config), "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "finished: td3, 256 env steps" in printed.out
    assert f"wrote {out}/" in printed.out and "next:" in printed.out
    assert not printed.out.rstrip().endswith("}")  # a summary, not the last JSON progress row
    assert "final evaluation, mean action" in printed.err


def test_the_score_over_grounds_is_the_mean_of_their_scores():
    assert mean_score({"nominal": 0.2, "memory": 0.6}) == pytest.approx(0.4, abs=1e-15)
    assert mean_score({"nominal": 0.2, "memory": math.inf}) == math.inf
    with pytest.raises(ValueError, match="eval_conditions must be distinct names of nominal"):
        TrainSettings(eval_conditions=("nominal", "mud"))
    with pytest.raises(ValueError, match="eval_conditions must be distinct"):
        TrainSettings(eval_conditions=("memory", "memory"))


def test_the_memory_ground_is_the_suites_memory_test():
    """Slippery uneven ground from t = 0, true b1 and b2 at 1.25x, nominal model in the EKF;
    the same PI run tracks worse there than on the nominal plant."""
    plant = condition_plant("memory")
    nominal = ModelParams()
    np.testing.assert_allclose(plant.params.beta[:2], 1.25 * np.asarray(nominal.beta[:2]))
    np.testing.assert_array_equal(plant.params.beta[2:], nominal.beta[2:])
    assert plant.estimator_params == nominal
    assert plant.terrain == Terrain.transitions((0.0,), ("slippery_uneven",))
    assert condition_plant("nominal") == PlantConfig()
    runs = {
        c: evaluate(
            registry.make("pi"), [0], {"lemniscate": 30.0, "square": 30.0}, condition_plant(c)
        )
        for c in ("nominal", "memory")
    }
    assert runs["memory"]["lemniscate"][0] > 1.5 * runs["nominal"]["lemniscate"][0]


def test_a_training_evaluated_on_both_grounds_scores_their_mean(tmp_path):
    out = tmp_path / "run"
    config = write_tiny_config(tmp_path, "td3", eval_conditions=["nominal", "memory"])
    assert main(["--agent", "td3", "--config", str(config), "--out", str(out)]) == 0
    with (out / "evaluations.csv").open(newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 2
    for row in rows:
        ratios = {
            prefix: max(
                float(row[f"{prefix}lemniscate_pos_rmse"]) / 0.15,
                float(row[f"{prefix}square_pos_rmse"]) / 0.30,
            )
            for prefix in ("", "memory_")
        }
        assert float(row["score"]) == pytest.approx(sum(ratios.values()) / 2, rel=1e-5)
        assert float(row["memory_lemniscate_pos_rmse"]) != float(row["lemniscate_pos_rmse"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert "the mean over the grounds nominal, memory of the largest" in run_summary(
        out, tmp_path / "work", manifest
    )
