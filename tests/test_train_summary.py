"""The end of a training run: a summary table, where everything went, the next commands,
and a progress bar over the final evaluation."""

from __future__ import annotations

import json

from controllers import registry
from learning.config import AGENT_DIR, TrainSettings
from learning.training.evaluation import evaluate_metrics, score
from learning.training.train import main, run_summary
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
    assert f"wrote {folder}/ (model.zip, config.yaml, evaluations.csv, manifest.json)" in text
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
