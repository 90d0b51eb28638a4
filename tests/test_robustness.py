"""The disturbance options of the scenario commands, the suite's robustness test and the
robustness sweep (python -m scenarios.robustness): checked options, recorded conditions,
the sweep's plan, failure levels and files."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from analysis.robustness import curves, first_failure, plot_robustness
from scenarios import robustness, square, suite
from scenarios.cli import build_parser, disturbances_of
from scenarios.suite_plan import (
    SUITE_LEVELS,
    SWEEP_LEVELS,
    build_tests,
    disturbance_levels,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--latency", "0.7"], r"^error: --latency 0.7: latency must be in \[0, 0.5\] s"),
        (["--latency", "0.01"], r"^error: --latency 0.01: .*multiple of the plant's sub-step"),
        (["--latency", "soon"], r"^error: --latency needs a number, got 'soon'"),
        (["--track-gain", "0.3"], r"^error: --track-gain 0.3: track_gain must be in"),
        (["--fault-track", "right"], r"^error: --fault-track needs --track-gain"),
        (["--track-gain", "0.8", "--fault-track", "up"], r"^error: --fault-track must be left"),
        (["--input-bias", "0.1"], r"^error: --input-bias needs V,W, got '0.1'"),
        (["--input-noise", "0.1,nan"], r"^error: --input-noise needs finite numbers"),
        (["--fix-outage", "5:2"], r"^error: --fix-outage 5:2: fix_outage length must be 0"),
        (["--fix-outage", "5"], r"^error: --fix-outage needs START:LENGTH"),
        (["--heading-drift", "0.5"], r"^error: --heading-drift 0.5: heading_drift must be"),
        (["--sensor-scale", "0"], r"^error: --sensor-scale 0: sensor_scale must be in"),
        (["--slip-step", "5"], r"^error: --slip-step needs T:PRESET_OR_LEVEL"),
        (["--slip-step", "5:ice"], r"^error: --slip-step 5:ice: slip step needs a slip level"),
        (["--slip-step=-1:mud"], r"^error: --slip-step -1:mud: slip step time must be >= 0"),
    ],
)
def test_a_bad_disturbance_option_is_one_line_naming_it(argv, message, tmp_path, capsys):
    argv = ["--controller", "pi", "--output", str(tmp_path / "o"), *argv]
    assert square.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert re.search(message, err), err
    assert not (tmp_path / "o").exists()  # refused before any work


def test_a_negative_pair_is_given_with_an_equals_sign():
    args = build_parser("square", "").parse_args(["--input-bias=-0.05,0.1", "--track-gain", "0.9"])
    d = disturbances_of(args)
    assert d.input_bias == (-0.05, 0.1) and d.track_gain == 0.9 and d.fault_track == "left"


def test_run_json_records_the_disturbances_and_a_changed_one_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--controller", "pi", "--duration", "12", "--no-plot", "--output", str(out)]
    disturbed = ["--latency", "0.2", "--input-noise", "0.02,0.05", "--slip-step", "5:mud"]
    assert square.main([*common, *disturbed]) == 0
    conditions = json.loads((out / "run.json").read_text())["conditions"]
    assert conditions["disturbances"]["latency"] == 0.2
    assert conditions["disturbances"]["input_noise"] == [0.02, 0.05]
    assert conditions["disturbances"]["track_gain"] == 1.0
    assert conditions["slip_step"] == "5:mud"
    assert "disturbances latency=0.2;input_noise=0.02,0.05" in (out / "summary.md").read_text()
    capsys.readouterr()
    changed = ["--latency", "0.3", "--input-noise", "0.02,0.05", "--slip-step", "5:mud"]
    assert square.main([*common, *changed]) == 2
    assert "other conditions (differing: disturbances)" in capsys.readouterr().err
    assert square.main([*common, *disturbed]) == 0  # the same disturbances resume
    assert "1 already in" in capsys.readouterr().err


def test_the_suites_robustness_test_has_one_mid_level_of_each_disturbance():
    tests = build_tests(quick=True)
    variants = tests["robustness"]
    assert [v.name for v in variants] == [
        f"lemniscate_{d}{SUITE_LEVELS[d]:g}" for d in SUITE_LEVELS
    ]
    for v in variants:
        plant = v.make_plant()
        assert plant.disturbances.active != bool(v.slip_step), v.name
        if v.slip_step:
            assert plant.terrain.patch_at(10.0, 0, 0).slip_ratio == SUITE_LEVELS["slip_step"]
    for test, others in tests.items():
        if test != "robustness":
            assert not any(o.make_plant().disturbances.active for o in others), test


def test_each_disturbance_is_swept_over_at_least_five_levels_from_the_nominal_plant():
    for disturbance, levels in SWEEP_LEVELS.items():
        assert len(levels) >= 5, disturbance
        assert disturbance_levels(disturbance, levels[0]) == ((), ()), disturbance
        assert disturbance_levels(disturbance, levels[-1]) != ((), ()), disturbance
    assert SWEEP_LEVELS["latency"][-1] == 0.5 and SWEEP_LEVELS["track_gain"][-1] == 0.5
    assert SWEEP_LEVELS["fix_outage"][-1] == 30.0 and SWEEP_LEVELS["sensor_scale"][-1] == 4.0
    full, quick = robustness.sweep_points(False), robustness.sweep_points(True)
    per_reference = 1 + sum(len(levels) - 1 for levels in SWEEP_LEVELS.values())
    assert len(full) == 2 * per_reference
    assert len(quick) == 2 * (1 + len(SWEEP_LEVELS))


def test_first_failure_goes_from_the_nominal_level():
    levels, means = [0.0, 0.1, 0.2, 0.3], [0.1, 0.2, 0.7, 0.4]
    assert first_failure(levels, means, 0.5) == 0.2
    assert first_failure(levels, means, 0.8) is None
    # a track gain: nominal at 1, worse as it falls
    assert first_failure([0.5, 0.7, 1.0], [0.9, 0.6, 0.1], 0.5, descending=True) == 0.7


def _row(controller, variant, seed, rmse):
    return {"controller": controller, "variant": variant, "seed": seed, "pos_rmse": rmse}


def test_sweep_rows_share_the_nominal_run_and_the_table_names_the_failing_level(tmp_path):
    rows = [
        _row("pi", "lemniscate_nominal", 0, 0.1),
        _row("pi", "lemniscate_latency0.5", 0, 0.9),
        _row("pi", "lemniscate_track_gain0.5", 0, 0.3),
    ]
    swept = robustness.sweep_rows(rows, quick=True)
    assert [(r["disturbance"], r["level"], r["pos_rmse"]) for r in swept] == [
        ("latency", 0.0, 0.1),
        ("latency", 0.5, 0.9),
        ("track_gain", 1.0, 0.1),
        ("track_gain", 0.5, 0.3),
    ]
    table = robustness.failure_table(swept, "lemniscate", 0.5).splitlines()
    assert table[0] == "| controller | latency | track_gain |"
    assert table[2] == "| pi | 0.5 | ok |"
    assert robustness.failure_table(swept, "square", 0.5).splitlines()[2] == "| pi | - | - |"
    figure = plot_robustness(swept[:2], tmp_path / "latency.png", "latency", "s", 0.5)
    assert figure.stat().st_size > 1000


def test_a_training_line_s_seeds_pool_under_its_head_in_the_curves():
    """ppo_paths with seed 1 pools (mean over 2 runs at each level, band from both);
    td3_seed1 without td3 among the rows keeps its own name."""
    rows = [
        _row("ppo_paths", "lemniscate_nominal", 0, 0.1),
        _row("ppo_paths", "lemniscate_latency0.5", 0, 0.6),
        _row("ppo_paths_seed1", "lemniscate_nominal", 0, 0.3),
        _row("ppo_paths_seed1", "lemniscate_latency0.5", 0, 0.2),
        _row("td3_seed1", "lemniscate_nominal", 0, 0.05),
    ]
    swept = robustness.sweep_rows(rows, quick=True)
    assert {(r["controller"], r["training_seed"]) for r in swept} == {
        ("ppo_paths", 0),
        ("ppo_paths", 1),
        ("td3_seed1", 0),
    }
    levels, means, low, high = curves(swept)[("ppo_paths", "lemniscate")]
    assert list(levels) == [0.0, 0.5] and means == pytest.approx([0.2, 0.4])
    assert list(low) == [0.1, 0.2] and list(high) == [0.3, 0.6]
    # mean 0.4 at 0.5 s: fails at a 0.35 m threshold, not at 0.5 m
    assert robustness.failure_table(swept, "lemniscate", 0.35).splitlines()[2] == (
        "| ppo_paths | 0.5 |"
    )


def test_training_seeds_add_each_line_s_shipped_seeds_after_its_head():
    names = robustness.with_line_seeds(["nmpc", "ppo", "ppo_paths", "ppo_flat"])
    assert names[:4] == ["nmpc", "ppo", "ppo_seed1", "ppo_seed2"]  # the study's are shipped
    assert names[4] == "ppo_paths" and names[-1] == "ppo_flat"
    shipped = [n for n in ("ppo_paths_seed1", "ppo_paths_seed2") if suite.shipped_version(n)]
    assert names[5:-1] == shipped


def test_the_cli_page_names_every_option_of_the_sweep(capsys):
    with pytest.raises(SystemExit):
        robustness.main(["--help"])
    options = set(re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", capsys.readouterr().out))
    page = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert "python -m scenarios.robustness" in page
    missing = [o for o in options - {"--help"} if not re.search(rf"(?<![\w-]){o}(?![\w-])", page)]
    assert not missing


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--disturbances", "wind"], "--disturbances: unknown ['wind']"),
        (["--seeds", "2-1"], "--seeds: empty range"),
        (["--failure-rmse", "0"], "--failure-rmse must be a positive number"),
        (["--controllers", "nope"], "nope"),
    ],
)
def test_bad_sweep_options_are_refused(argv, message, tmp_path, capsys):
    assert robustness.main(["--quick", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err


@pytest.mark.slow
def test_a_quick_sweep_writes_its_files_and_resumes(tmp_path, capsys):
    """Two disturbances, pi only: 2 references x (nominal + 2 strongest levels) = 6 runs."""
    out = tmp_path / "sweep"
    argv = ["--quick", "--controllers", "pi", "--disturbances", "latency,fix_outage"]
    argv += ["--workers", "1", "--out", str(out)]
    assert robustness.main(argv) == 0
    with open(out / "robustness.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 2  # references x disturbances x levels (nominal shared)
    assert {r["disturbance"] for r in rows} == {"latency", "fix_outage"}
    nominal = {(r["reference"], r["pos_rmse"]) for r in rows if float(r["level"]) == 0.0}
    assert len(nominal) == 2  # one nominal run per reference, under both disturbances
    outage = [r for r in rows if r["disturbance"] == "fix_outage" and r["level"] == "30.0"]
    assert all(float(r["pos_rmse"]) > 0 for r in outage)
    for name in ("robustness_latency.png", "robustness_fix_outage.png"):
        assert (out / "figures" / name).stat().st_size > 1000
    report = (out / "robustness.md").read_text()
    assert "## First failing level on the square" in report
    assert "| pi |" in report and "0.5 m" in report
    capsys.readouterr()
    assert robustness.main(argv) == 0
    assert "6 runs: 6 cached, 0 to run" in capsys.readouterr().err
    # another controller into the same folder: the outputs hold the one asked for, not the
    # cached pi runs beside it
    assert robustness.main([*argv[:2], "smc", *argv[3:]]) == 0
    with open(out / "robustness.csv", newline="") as f:
        assert {r["controller"] for r in csv.DictReader(f)} == {"smc"}
    assert "| smc |" in (out / "robustness.md").read_text()
    assert "| pi |" not in (out / "robustness.md").read_text()


def _fake_sweep(folder):
    """A finished sweep's files: pi fails the square at latency 0.4 s (mean over 2 seeds
    0.6 m > 0.5 m), never on the lemniscate; one curve figure."""
    rows = []
    for ref, failing in (("lemniscate", 0.3), ("square", 0.6)):
        for level, value in ((0.0, 0.05), (0.2, 0.2), (0.4, failing)):
            rows += [
                {
                    "controller": "pi",
                    "reference": ref,
                    "disturbance": "latency",
                    "level": level,
                    "seed": seed,
                    "pos_rmse": value,
                }  # fmt: skip
                for seed in (0, 1)
            ]
    (folder / "figures").mkdir(parents=True)
    robustness.write_csv(rows, folder / "robustness.csv")
    (folder / "figures" / "robustness_latency.png").write_bytes(b"\x89PNG fake")
    (folder / "robustness.json").write_text(json.dumps({"command": "python -m x --y"}))


@pytest.mark.slow
def test_the_suite_report_shows_a_finished_sweep(tmp_path):
    _fake_sweep(tmp_path / "sweep")
    report = tmp_path / "report" / "results.md"
    argv = ["--quick", "--tests", "square", "--controllers", "pi", "--workers", "1"]
    argv += ["--output", str(tmp_path / "suite"), "--report", str(report)]
    assert suite.main([*argv, "--robustness", str(tmp_path / "sweep")]) == 0
    text = report.read_text()
    section = text.split("## Robustness to disturbances: curves over levels")[1]
    assert "From `python -m x --y` (12 rows)" in section
    lemniscate, square = section.split("**square**")
    assert "| pi | ok |" in lemniscate and "| pi | 0.4 |" in square
    assert "![robustness_latency](figures/robustness_latency.png)" in section
    assert (report.parent / "figures" / "robustness_latency.png").read_bytes() == b"\x89PNG fake"


def test_the_suite_refuses_a_robustness_folder_without_a_sweep(tmp_path, capsys):
    argv = ["--quick", "--tests", "square", "--controllers", "pi", "--workers", "1"]
    argv += ["--output", str(tmp_path / "suite"), "--robustness", str(tmp_path)]
    assert suite.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no robustness.csv" in err and err.count("\n") == 1
