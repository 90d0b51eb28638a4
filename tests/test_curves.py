"""Learning curves and episodes-to-target, on synthetic run folders with known answers."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from scipy import stats

from learning.training.curves import (
    CurveError,
    aggregate,
    band,
    convergence,
    final_change,
    format_convergence,
    format_table,
    load_run,
    main,
    plot_families,
    sample_efficiency,
    time_to_target,
)

TARGETS = (0.15, 0.30)
STEPS = np.arange(1, 11) * 8000.0
SCALES = {0: 0.5, 1: 0.6, 2: 0.7}  # the seeds' curves differ by a factor


def _rmse(scale: float, steps: np.ndarray) -> np.ndarray:
    """lemniscate pos_rmse = a / (1 + steps / 10^4); the square's is twice that."""
    return scale / (1.0 + steps / 1e4)


def _write_run(folder, agent, seed, steps=STEPS, columns=None):
    folder.mkdir(parents=True)
    scale = SCALES[seed]
    rows = {
        "steps": steps,
        "episodes": steps / 600.0,
        "wall_s": steps / 100.0,
        "mean_episode_reward": 100.0 * scale * np.log1p(steps / 1e4),
        "score": 0.0 * steps,
        "lemniscate_pos_rmse": _rmse(scale, steps),
        "square_pos_rmse": 2.0 * _rmse(scale, steps),
        "best_score": 0.0 * steps,
    }
    names = columns or list(rows)
    with (folder / "evaluations.csv").open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(names)
        writer.writerows(zip(*(rows[n] for n in names)))
    manifest = {
        "agent": agent,
        "seed": seed,
        "config": {"train": {"target_lemniscate": TARGETS[0], "target_square": TARGETS[1]}},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


@pytest.fixture
def runs(tmp_path):
    folders = [
        _write_run(tmp_path / f"{a}-seed{s}", a, s) for a in ("td3", "td3_lstm") for s in SCALES
    ]
    return [load_run(f) for f in folders]


def test_band_is_the_student_t_interval_of_the_mean():
    values = np.array([[1.0, 2.0], [2.0, np.nan], [3.0, 4.0]])
    mean, low, high = band(values)
    half = stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3)
    np.testing.assert_allclose(mean, [2.0, 3.0])
    np.testing.assert_allclose([low[0], high[0]], [2.0 - half, 2.0 + half])
    half_two = stats.t.ppf(0.975, 1) * math.sqrt(2.0) / math.sqrt(2)
    np.testing.assert_allclose([low[1], high[1]], [3.0 - half_two, 3.0 + half_two])
    single = band(np.array([[5.0], [np.nan]]))
    assert [float(v[0]) for v in single] == [5.0, 5.0, 5.0]


def test_curves_average_the_seeds_on_a_common_grid(runs):
    steps, mean, low, high = aggregate(runs[:3], "lemniscate_pos_rmse")
    np.testing.assert_array_equal(steps, STEPS)
    np.testing.assert_allclose(mean, _rmse(0.6, STEPS))
    half = stats.t.ppf(0.975, 2) * 0.1 / math.sqrt(3) / (1.0 + STEPS / 1e4)
    np.testing.assert_allclose(high - mean, half)
    np.testing.assert_allclose(mean - low, half)


def test_a_shorter_run_is_interpolated_inside_its_range_only(tmp_path, runs):
    short = load_run(_write_run(tmp_path / "short", "td3", 0, steps=np.array([4000.0, 12000.0])))
    steps, mean, _, _ = aggregate([short, runs[1]], "wall_s")
    at = {float(s): m for s, m in zip(steps, mean)}
    assert at[8000.0] == pytest.approx((80.0 + 80.0) / 2)  # 80 interpolated on [40, 120]
    assert at[4000.0] == pytest.approx(40.0) and at[16000.0] == pytest.approx(160.0)


def test_time_to_target_is_the_first_row_meeting_both(runs):
    for run in runs:
        scale = SCALES[run.seed]
        met = (_rmse(scale, STEPS) <= TARGETS[0]) & (2 * _rmse(scale, STEPS) <= TARGETS[1])
        first = STEPS[np.argmax(met)]
        assert time_to_target(run) == {
            "steps": first,
            "episodes": first / 600,
            "wall_s": first / 100,
        }


def test_sample_efficiency_table(runs, tmp_path):
    table = sample_efficiency(runs)
    assert [(r["agent"], r["family"], r["seeds"], r["reached"]) for r in table] == [
        ("td3", "MLP", 3, 3),
        ("td3_lstm", "LSTM", 3, 3),
    ]
    # first rows meeting 0.15 m: a / (1 + s/1e4) <= 0.15 -> s >= 1e4 (a / 0.15 - 1)
    firsts = [STEPS[STEPS >= 1e4 * (a / 0.15 - 1) - 1e-9][0] for a in SCALES.values()]
    # geometric mean and the t-interval of the logs: positive bounds for a positive count
    centre, low, high = table[0]["episodes"]
    logs = np.log(np.array(firsts) / 600)
    assert centre == pytest.approx(np.exp(logs.mean()))
    half = stats.sem(logs) * stats.t.ppf(0.975, 2)
    assert (low, high) == pytest.approx((np.exp(logs.mean() - half), np.exp(logs.mean() + half)))
    assert 0 < low < centre < high
    text = format_table(table)
    assert text.splitlines()[2].startswith("| td3 | MLP | 3/3 | ")
    never = load_run(_write_run(tmp_path / "never", "sac", 2, steps=np.array([8000.0])))
    assert sample_efficiency([never])[0]["reached"] == 0
    assert "| sac | MLP | 0/1 | - | - | - |" in format_table(sample_efficiency([never]))


def test_an_older_history_without_the_reward_columns_still_loads(tmp_path):
    columns = ["steps", "wall_s", "score", "lemniscate_pos_rmse", "square_pos_rmse", "best_score"]
    run = load_run(_write_run(tmp_path / "old", "td3", 0, columns=columns))
    assert np.all(np.isnan(run.history["episodes"]))
    reached = time_to_target(run)  # 0.5 / (1 + s / 1e4) <= 0.15 first at 24000
    assert reached["steps"] == 24000.0 and math.isnan(reached["episodes"])


def test_one_figure_per_family_and_a_printed_table(runs, tmp_path, capsys):
    paths = plot_families(runs, tmp_path / "figures")
    assert [p.name for p in paths] == ["curves_mlp.png", "curves_lstm.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    folders = [str(r.folder) for r in runs]
    assert main([*folders, "--out", str(tmp_path / "cli")]) == 0
    out = capsys.readouterr().out
    assert "| td3_lstm | LSTM | 3/3 |" in out and "curves_lstm.png" in out


def test_bad_run_folders_give_one_line_errors(tmp_path, capsys):
    assert main([str(tmp_path / "missing")]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    bad = _write_run(tmp_path / "bad", "td3", 0)
    (bad / "manifest.json").write_text(
        json.dumps(
            {
                "agent": "dqn",
                "seed": 0,
                "config": {"train": {"target_lemniscate": 0.1, "target_square": 0.2}},
            }
        )
    )
    assert main([str(bad)]) == 2
    assert "unknown agent 'dqn'" in capsys.readouterr().err
    with pytest.raises(CurveError, match="two runs of td3 seed 0"):
        sample_efficiency([load_run(_write_run(tmp_path / f"dup{i}", "td3", 0)) for i in (1, 2)])


def test_final_change_is_the_fitted_lines_change_over_the_last_fifth(tmp_path):
    # rows at 8k ... 80k: the last 20 % of 80k steps is 64k..80k, rows 64k, 72k, 80k; the
    # least-squares line through three points of a/(1+s/1e4) changes by
    # slope * 16k / mean, with slope the closed form of three equally spaced points
    run = load_run(_write_run(tmp_path / "r", "td3", 0))
    s = np.array([64e3, 72e3, 80e3])
    y = _rmse(0.5, s)
    slope = (y[2] - y[0]) / (s[2] - s[0])  # for equally spaced x the LS slope is this
    assert final_change(run, "lemniscate_pos_rmse") == pytest.approx(slope * 16e3 / y.mean())
    assert final_change(run, "square_pos_rmse") == pytest.approx(slope * 16e3 / y.mean())
    flat = load_run(_write_run(tmp_path / "one", "td3", 1, steps=np.array([8000.0])))
    assert math.isnan(final_change(flat, "lemniscate_pos_rmse"))


def test_the_convergence_table_counts_flat_seeds_and_reads_cpu_time(tmp_path):
    # a/(1+s/1e4) falls by about 18 % over 64k..80k, above the 10 % tolerance; a run whose
    # errors settled at 0.05 / 0.10 m plus 1 % wiggle is flat
    slow = _write_run(tmp_path / "slow", "td3", 0)
    flat = _write_run(tmp_path / "flat", "td3", 1)
    history = (flat / "evaluations.csv").read_text().splitlines()
    header = history[0].split(",")
    rows = [line.split(",") for line in history[1:]]
    for k, row in enumerate(rows):
        row[header.index("lemniscate_pos_rmse")] = str(0.05 * (1 + 0.01 * (-1) ** k))
        row[header.index("square_pos_rmse")] = str(0.10)
    (flat / "evaluations.csv").write_text("\n".join(",".join(r) for r in [header, *rows]))
    manifest = json.loads((flat / "manifest.json").read_text())
    (flat / "manifest.json").write_text(json.dumps({**manifest, "cpu_time_s": 120.0}))
    runs = [load_run(slow), load_run(flat)]
    changes = [final_change(run, "lemniscate_pos_rmse") for run in runs]
    assert changes[0] < -0.10 and abs(changes[1]) < 0.03
    assert final_change(runs[1], "square_pos_rmse") == pytest.approx(0.0, abs=1e-12)
    (row,) = convergence(runs)
    assert (row["agent"], row["seeds"], row["flat"]) == ("td3", 2, 1)
    assert row["steps"] == pytest.approx(80e3)
    assert math.isnan(row["cpu_s"])  # one run has no CPU time: the mean says so
    assert row["lemniscate_change"] == pytest.approx(np.mean(changes))
    text = format_convergence(convergence(runs[1:]))
    assert "| td3 | 1 | 80000 | 2.0 | " in text and "| 1/1 |" in text
