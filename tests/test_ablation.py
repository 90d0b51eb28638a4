"""python -m scenarios.ablation: its arms are the checkpoints it names, and bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from learning.config import CONFIG_DIR, load_run_config
from learning.deploy.integrity import AGENT_DIR
from scenarios import ablation, suite
from scenarios.experiment import code_fingerprint
from scenarios.suite_plan import build_tests
from scenarios.suite_report import ABLATIONS_TITLE


def _config(folder: str):
    return load_run_config(AGENT_DIR.parent.parent / folder / "config.yaml")


def _recipe(folder: str):
    """A trained arm's config, else the config it will be trained from."""
    path = AGENT_DIR.parent.parent / folder
    if (path / "config.yaml").is_file():
        return load_run_config(path / "config.yaml")
    return load_run_config(CONFIG_DIR / "ablation" / f"{path.name}.yaml")


def test_every_arm_is_a_checkpoint_or_config_of_the_agent_its_label_names():
    for arms in ablation.ABLATIONS.values():
        for arm in arms:
            assert _recipe(arm.folder).agent == arm.label.split(",")[0].removesuffix("_paths")


@pytest.mark.parametrize(
    "name, change",
    [
        ("fair_paths", {"paths": ("polygon_weight", "spline_weight")}),
        ("fair_preview", {"observation": ("preview_times", "error_integral", "error_rate")}),
        ("fair_privileged", {"observation": ("privileged_critic",)}),
    ],
)
def test_a_fair_fight_arm_differs_from_its_paths_agent_in_its_one_change(name, change):
    arms = ablation.ABLATIONS[name]
    assert [a.folder.rsplit("/", 1)[1] for a in arms[::2]] == ["ppo_paths", "ppo_lstm_paths"]
    for ours, changed in zip(arms[::2], arms[1::2]):
        shipped, other = _recipe(ours.folder), _recipe(changed.folder)
        assert shipped.agent == other.agent and shipped.algorithm == other.algorithm
        assert shipped.train == other.train
        ((part, fields),) = change.items()
        env = shipped.env
        held = env.distribution.paths if part == "paths" else env.observation
        moved = other.env.distribution.paths if part == "paths" else other.env.observation
        assert all(getattr(held, f) != getattr(moved, f) for f in fields)
        assert replace(moved, **{f: getattr(held, f) for f in fields}) == held
        if part == "paths":
            assert moved.polygon_weight == moved.spline_weight == 0.0
            moved_env = replace(other.env, distribution=replace(other.env.distribution, paths=held))
            assert moved_env == env
        else:
            assert replace(other.env, observation=held) == env


def test_a_partly_trained_ablation_names_its_untrained_arms(monkeypatch):
    arms = ablation.ABLATIONS["fair_privileged"]
    rows = {label: [{"pos_rmse": 0.1, "pos_iae": 1.0}] for label, _, _ in ablation.CONDITIONS}
    results = {arm.folder: rows for arm in arms[::2]}  # the shipped agents only
    text = ablation.section("fair_privileged", results, seeds=1, command="cmd")
    assert f"| {arms[0].label} |" in text and f"| {arms[1].label} |" not in text
    assert f"Not trained yet: `{arms[1].folder}`, `{arms[3].folder}`." in text


def test_an_ablation_with_no_trained_arm_is_refused(monkeypatch, capsys):
    monkeypatch.setattr(ablation, "trained", lambda folder: False)
    assert ablation.main(["--ablations", "fair_preview", "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint of ablation(s) fair_preview is trained" in err
    assert "learning/ablations/ppo_paths_preview3" in err


def test_the_privileged_arm_differs_from_the_shipped_td3_in_its_critic_only():
    shipped, privileged = (_config(a.folder) for a in ablation.ABLATIONS["privileged_critic"])
    assert not shipped.env.observation.privileged_critic
    assert privileged.env.observation.privileged_critic
    assert replace(privileged.env.observation, privileged_critic=False) == shipped.env.observation


def test_the_window_arms_are_8_16_and_32_steps_and_differ_in_nothing_else():
    configs = [_config(a.folder) for a in ablation.ABLATIONS["window"]]
    assert [c.algorithm.window for c in configs] == [8, 16, 32]
    shipped = configs[1]
    for config in configs:
        assert replace(config.algorithm, window=16) == shipped.algorithm
        assert (config.env, config.train) == (shipped.env, shipped.train)


def test_the_layout_arms_pair_the_preview_and_paper_layouts_of_one_agent():
    arms = ablation.ABLATIONS["layout"]
    for ours, paper in zip(arms[::2], arms[1::2]):
        shipped, changed = _config(ours.folder), _config(paper.folder)
        assert (shipped.agent, shipped.env.observation.layout) == (changed.agent, "robot_preview")
        assert changed.env.observation.layout == "paper"
        assert replace(changed.env.observation, layout="robot_preview") == shipped.env.observation
        assert changed.algorithm == shipped.algorithm


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ablations", "nonsense"], "unknown ablation"),
        (["--seeds", "0"], "--seeds must be at least 1 and at most 10000, got 0"),
        (["--reuse-suite", "no/such/folder"], "holds no suite results"),
    ],
)
def test_bad_input_is_refused_with_a_clear_error(args, message, capsys):
    assert ablation.main(args) == 2
    assert message in capsys.readouterr().err


def test_a_file_it_did_not_write_is_kept(tmp_path, capsys):
    mine = tmp_path / "notes.md"
    mine.write_text("my own notes\n")
    assert ablation.main(["--out", str(mine)]) == 2
    assert "was not written by this tool" in capsys.readouterr().err
    assert mine.read_text() == "my own notes\n"


def _suite_folder(tmp_path, agent: str, seed: int, ground: str = "", fingerprint=None):
    """A suite folder whose cache holds ``agent``'s runs of every ablation condition, each
    with pos_rmse = 0.01 * (condition index + 1)."""
    tests = build_tests(quick=False, ground=ground)
    settings = {
        "conditions": {"variants": {t: [v.as_dict() for v in vs] for t, vs in tests.items()}}
    }
    (tmp_path / "cache").mkdir()
    (tmp_path / "suite.json").write_text(json.dumps(settings))
    for k, (_, test, name) in enumerate(ablation.CONDITIONS):
        variant = next(v for v in tests[test] if v.name == name)
        key = suite.Task(variant, agent, seed, save_trace=False).key
        row = {
            "controller": agent,
            "seed": seed,
            "test": test,
            "variant": name,
            "pos_rmse": 0.01 * (k + 1),
            "fingerprint": fingerprint or code_fingerprint(agent),
        }
        (tmp_path / "cache" / f"{key}.json").write_text(json.dumps(row))
    return tmp_path


def test_a_shipped_agent_s_runs_are_read_from_the_suite_cache(tmp_path):
    folder = _suite_folder(tmp_path, "td3", seed=1)
    rows = ablation.from_suite("learning/agents/td3", 1, folder)
    assert [rows[label]["pos_rmse"] for label, _, _ in ablation.CONDITIONS] == pytest.approx(
        [0.01, 0.02, 0.03, 0.04]
    )
    assert ablation.from_suite("learning/agents/td3", 0, folder) is None  # seed 0 not cached


@pytest.mark.parametrize("case", ["stale code", "other ground", "ablation checkpoint"])
def test_the_suite_cache_is_not_read_where_its_runs_are_not_this_code_s(tmp_path, case):
    if case == "stale code":
        folder = _suite_folder(tmp_path, "td3", 0, fingerprint="0123456789abcdef")
    elif case == "other ground":
        folder = _suite_folder(tmp_path, "td3", 0, ground=json.dumps({"slip_ratio": 0.2}))
    else:
        # cached under its folder's name: read, it would be taken for a registered agent
        folder = _suite_folder(tmp_path, "td3_privileged", 0, fingerprint=code_fingerprint("td3"))
    arm = (
        "learning/ablations/td3_privileged"
        if case == "ablation checkpoint"
        else ("learning/agents/td3")
    )
    assert ablation.from_suite(arm, 0, folder) is None


def _section(name: str, value: float) -> str:
    rows = {
        label: [{"pos_rmse": value, "pos_iae": 10 * value}] for label, _, _ in ablation.CONDITIONS
    }
    results = {arm.folder: rows for arm in ablation.ABLATIONS[name]}
    return ablation.section(name, results, seeds=1, command=f"cmd {value}")


def test_each_row_ends_with_its_manifest_s_training_wall_and_cpu_minutes():
    text = _section("window", 0.1)
    for arm in ablation.ABLATIONS["window"]:
        manifest = json.loads((AGENT_DIR.parent.parent / arm.folder / "manifest.json").read_text())
        wall, cpu = manifest["wall_time_s"] / 60, manifest["cpu_time_s"] / 60
        row = next(line for line in text.splitlines() if line.startswith(f"| {arm.label} |"))
        assert row.endswith(f"| 0.1000 | 1.0000 | 1.0000 | {wall:.1f} | {cpu:.1f} |"), row


def test_rerunning_one_ablation_replaces_its_section_and_keeps_the_others():
    first = ablation.report({"distribution": _section("distribution", 0.5)})
    first = ablation.report(
        {"privileged_critic": _section("privileged_critic", 0.1)}, ablation.read_sections(first)
    )
    again = ablation.report(
        {"privileged_critic": _section("privileged_critic", 0.2)}, ablation.read_sections(first)
    )
    kept = ablation.read_sections(again)
    assert list(kept) == ["privileged_critic", "distribution"]  # the ABLATIONS order
    assert kept["distribution"] == ablation.read_sections(first)["distribution"]
    assert "| 0.2000 |" in kept["privileged_critic"] and "| 0.1000 |" not in again
    assert "`cmd 0.2`" in kept["privileged_critic"] and "`cmd 0.5`" in kept["distribution"]


def test_a_section_from_before_sections_had_provenance_keeps_the_file_s():
    old = f"{ABLATIONS_TITLE}\n\nWritten by `old cmd` at git commit `abc`. Cells: ...\n\n"
    old += "## distribution\n\n| checkpoint |\n|---|\n| td3 |\n"
    ((name, text),) = ablation.read_sections(old).items()
    assert name == "distribution"
    assert text.startswith("## distribution\n\nWritten by `old cmd` at git commit `abc`.")
    assert text.endswith("| td3 |\n")


def test_a_report_under_the_title_before_the_rename_is_still_this_tool_s(tmp_path):
    """A report under the title it wrote before is updated in place and embedded, not refused."""
    from scenarios.suite_report import ABLATIONS_TITLES, ablations_section

    old_title = ABLATIONS_TITLES[1]
    assert old_title != ABLATIONS_TITLE and old_title.startswith(ABLATIONS_TITLE)
    old = tmp_path / "ablations.md"
    old.write_text(f"{old_title}\n\nintro\n\n## distribution\n\n| checkpoint |\n|---|\n| td3 |\n")
    assert ablation.parse_args(["--out", str(old)]).out == old  # no --force needed
    section = ablations_section(old)
    assert section[0].startswith("## Ablations") and "### distribution" in section
    assert list(ablation.read_sections(old.read_text())) == ["distribution"]
