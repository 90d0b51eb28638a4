"""The experiment suite: the quick suite end to end, its regression values, resuming, and bad
input. The quick suite runs every registered controller over every test (one seed, short
runs); ``python -m tests.golden.regenerate --suite`` rewrites its golden values."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from controllers import registry
from scenarios import suite
from scenarios.suite_plan import TRAINING_SEED_TESTS, build_tests, controllers_for
from tests.golden.cases import CHECKED

GOLDEN = Path(__file__).parent / "golden" / "suite_quick.json"
RTOL = 2e-3
#: The slip-estimating NMPC's closed loop carries IPOPT's iterates through 11 estimated
#: states: the same code and seed gave runs up to 0.42 % apart on two machines (the quick
#: suite regenerated on 2026-12-18 against the golden of 2026-12-14), every other controller
#: at most 0.013 %.
CONTROLLER_RTOL = {"nmpc_adaptive": 1e-2}


@pytest.fixture(scope="module")
def quick_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite") / "quick"
    report = out.parent / "report" / "results.md"
    code = suite.main(["--quick", "--output", str(out), "--report", str(report)])
    assert code == 0
    return out, report


@pytest.mark.slow
def test_quick_suite_writes_tables_figures_and_report(quick_suite):
    out, report = quick_suite
    for test in build_tests(quick=True):
        for ext in ("md", "csv", "tex"):
            assert (out / "tables" / f"{test}.{ext}").stat().st_size > 0
    assert (out / "figures" / "params_lemniscate_pos_rmse.png").exists()
    assert (out / "figures" / "mine__nominal_paths.png").exists()
    text = report.read_text()
    assert "paper's findings" in text and "Oracle ablation" in text
    assert "(figures/scoreboard.png)" in text
    assert (report.parent / "figures" / "scoreboard.png").exists()
    rows = (out / "metrics.csv").read_text().splitlines()
    runs = sum(
        len(variants) * len(controllers_for(test, suite.default_controllers()))
        for test, variants in build_tests(quick=True).items()
    )
    assert len(rows) == 1 + runs
    assert (out / "figures" / "params__square_b46x0.70_paths.png").exists()


@pytest.mark.slow
def test_quick_suite_reports_learned_agents_over_their_training_seeds(quick_suite):
    out, report = quick_suite
    table = (out / "tables" / "training_seeds.md").read_text().splitlines()[2:]
    agents = registry.names(kind="learned")
    hybrids = [h for h in registry.names(kind="hybrid") if h in suite.default_controllers()]
    variants = sum(len(build_tests(quick=True)[t]) for t in TRAINING_SEED_TESTS)
    assert len(table) == variants * (len(agents) + len(hybrids))  # the shipped hybrids' lines
    for line in table:
        assert line.split("|")[4].strip() == "3", line  # seeds 0, 1 and 2
    flat = (out / "tables" / "randomization_vs_flat.md").read_text().splitlines()[2:]
    assert len(flat) == len(build_tests(quick=True)["randomization"]) * len(agents)
    text = report.read_text()
    assert "## Over training seeds" in text and "## Flat-trained against randomized" in text
    assert "td3_seed1" not in (out / "tables" / "memory.md").read_text()  # seed 0 there


def _cached_rows(out: Path) -> dict:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "cache").glob("*.json"))}


@pytest.mark.slow
def test_quick_suite_metrics_match_golden(quick_suite):
    out, _ = quick_suite
    golden = json.loads(GOLDEN.read_text())
    rows = _cached_rows(out)
    assert sorted(rows) == sorted(golden)
    worst = ("", 0.0)
    for key, want in golden.items():
        for metric in CHECKED:
            got = rows[key][metric]
            if metric == "solver_failures":
                assert got == want[metric], f"{key}: solver_failures {got} != {want[metric]}"
                continue
            rtol = CONTROLLER_RTOL.get(key.split("__")[2], RTOL)  # test__variant__name__seed
            ratio = abs(got - want[metric]) / max(abs(want[metric]), 1e-9) / rtol
            if ratio > worst[1]:
                worst = (
                    f"{key} {metric}: got {got!r}, golden {want[metric]!r}, rtol {rtol}",
                    ratio,
                )
    assert worst[1] <= 1.0, f"largest difference: {worst[0]} ({worst[1]:.1f}x its rtol)"


@pytest.mark.slow
def test_resume_recomputes_nothing(quick_suite, capsys):
    out, _ = quick_suite
    before = {p: p.stat().st_mtime_ns for p in (out / "cache").glob("*.json")}
    assert suite.main(["--quick", "--output", str(out)]) == 0
    assert "0 to run" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in (out / "cache").glob("*.json")} == before


@pytest.mark.slow
def test_interrupted_suite_runs_only_what_is_missing(quick_suite, tmp_path, capsys):
    out, _ = quick_suite
    partial = tmp_path / "partial"
    (partial / "cache").mkdir(parents=True)
    (partial / "suite.json").write_text((out / "suite.json").read_text())
    cached = sorted((out / "cache").glob("*.json"))
    for path in cached[1:]:  # all but one run "finished before the interruption"
        (partial / "cache" / path.name).write_text(path.read_text())
    assert suite.main(["--quick", "--output", str(partial)]) == 0
    assert f"{len(cached) - 1} cached, 1 to run" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tests", "lemniscate,moon"], "unknown test(s) ['moon']"),
        (["--controllers", "pi,warp"], "unknown controller 'warp'"),
        (["--seeds", "0"], "--seeds must be at least 1"),
    ],
)
def test_bad_input(args, message, tmp_path, capsys):
    assert suite.main(["--quick", "--output", str(tmp_path / "o"), *args]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_refuses_a_folder_with_another_suite(quick_suite, capsys):
    out, _ = quick_suite
    assert suite.main(["--output", str(out), "--tests", "lemniscate"]) == 2  # not --quick
    assert "holds results under other conditions" in capsys.readouterr().err


def test_refuses_a_non_suite_folder(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert suite.main(["--quick", "--output", str(tmp_path)]) == 2
    assert "holds no suite.json of this tool" in capsys.readouterr().err


def _plan_by_test(argv: list[str]) -> dict[str, set[str]]:
    tasks, _ = suite.plan(suite.parse_args(argv))
    by_test = {}
    for task in tasks:
        by_test.setdefault(task.variant.test, set()).add(task.controller)
    return by_test


def test_plan_runs_learned_agents_over_their_training_seeds_and_flat_versions(capsys):
    argv = ["--controllers", "nmpc,td3", "--tests", "memory,randomization,mine", "--seeds", "2"]
    assert _plan_by_test(argv) == {
        "memory": {"nmpc", "td3", "td3_seed1", "td3_seed2"},
        "randomization": {"td3_flat"},
        "mine": {"nmpc", "td3"},
    }
    assert "left out" not in capsys.readouterr().err


def test_plan_leaves_out_an_unshipped_training_seed_and_says_so(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(suite, "AGENT_DIR", tmp_path)  # no version of any agent shipped
    argv = ["--controllers", "td3", "--tests", "memory", "--seeds", "1"]
    assert _plan_by_test(argv) == {"memory": {"td3"}}
    err = capsys.readouterr().err
    assert "left out the agent versions not shipped" in err and "td3_seed1, td3_seed2" in err


def test_a_hybrid_s_training_seeds_run_and_reach_the_tables(tmp_path):
    out = tmp_path / "distilled"
    argv = ["--quick", "--tests", "lemniscate", "--controllers", "nmpc_distilled"]
    assert suite.main([*argv, "--no-plot", "--workers", "1", "--output", str(out)]) == 0
    ran = {line.split(",")[0] for line in (out / "metrics.csv").read_text().splitlines()[1:]}
    assert ran == {"nmpc_distilled", "nmpc_distilled_seed1", "nmpc_distilled_seed2"}
    table = (out / "tables" / "training_seeds.md").read_text()
    assert "| nmpc_distilled | 3 |" in table.replace("| lemniscate | nominal ", "")


def test_the_schedule_runs_the_costliest_runs_first():
    """run_cost: a run's duration x (1 + its controller's step cost): on the same test the
    adaptive NMPC before a residual agent before the NMPC before an agent before PI, and a
    test twice as long doubles a run's cost."""
    argv = ["--controllers", "pi,td3,nmpc,nmpc_adaptive,td3_residual", "--tests", "lemniscate"]
    tasks, _ = suite.plan(suite.parse_args([*argv, "--seeds", "1"]))
    named = [t for t in tasks if t.controller in argv[1].split(",")]  # no training seeds
    order = [t.controller for t in sorted(named, key=suite.run_cost, reverse=True)]
    assert order == ["nmpc_adaptive", "td3_residual", "nmpc", "td3", "pi"]
    pi = next(t for t in tasks if t.controller == "pi")
    longer = dataclasses.replace(
        pi, variant=dataclasses.replace(pi.variant, duration=2 * pi.variant.duration)
    )
    assert suite.run_cost(longer) == 2 * suite.run_cost(pi) == 2 * pi.variant.duration
