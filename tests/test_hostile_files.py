"""Hostile user files: every one gets a one-line error naming the file, none a traceback.

Files reach the toolkit through one bounded reader (:mod:`harness.userfiles`) and a schema
per kind (terrain, parameters, run config, search space, manifest, export sidecar). The
cases: alias bombs, deep nesting, duplicated keys, YAML tags, empty, binary, UTF-16, huge
(sparse) files, devices, FIFOs, folders, symlink loops, NaN and infinite values, wrong types
in every schema, tampered and foreign checkpoint files, exports over a checkpoint's own
files, and study storages that cannot be opened.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
import yaml

from controllers.agents import AGENTS, SEED_SUFFIXES
from harness.userfiles import (
    CLIP,
    DEPTH_LIMIT,
    TEXT_LIMIT,
    UserFileError,
    clip,
    parse_json,
    parse_yaml,
    read_json,
    read_yaml,
    sha256_file,
)
from learning.config import CONFIG_DIR, ConfigError, load_run_config
from learning.deploy.controller import AGENT_DIR, CheckpointError, LearnedController
from learning.deploy.integrity import main as integrity_main
from learning.deploy.integrity import record
from plant.files import ConditionFileError, load_params, load_terrain, terrain_from_mapping

#: A billion laughs: 10 levels of 10 aliases, 10^10 strings once expanded (under 400 bytes).
ALIAS_BOMB = "a: &a [x,x,x,x,x,x,x,x,x,x]\n" + "".join(
    f"{b}: &{b} [*{a},*{a},*{a},*{a},*{a},*{a},*{a},*{a},*{a},*{a}]\n"
    for a, b in zip("abcdefghi", "bcdefghij", strict=True)
)


def one_line(message: str) -> bool:
    return "\n" not in message.strip() and "Traceback" not in message


def _write(tmp_path, text: str, name: str = "f.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- the bounded parser ---------------------------------------------------------------

BAD_YAML = [
    (ALIAS_BOMB, "aliases (*name) are not allowed"),
    ("a: &x [1, 2]\nb: *x\n", "aliases (*name) are not allowed, line 2"),
    ("base: &b {x: 1}\nother:\n  <<: *b\n", "aliases (*name) are not allowed"),
    ("[" * 200_000, f"nested deeper than {DEPTH_LIMIT} levels"),
    ("a: 1\nb: 2\na: 3\n", "duplicate key 'a', line 3"),
    ("1: x\n", "key 1 is not text"),
    ("? [a, b]\n: x\n", "key ['a', 'b'] is not text"),
    ("x: !!binary aGVsbG8=\n", "tag tag:yaml.org,2002:binary is not allowed"),
    ("x: !!set {a, b}\n", "tag tag:yaml.org,2002:set is not allowed"),
    ("x: !!python/object/apply:os.system [ls]\n", "could not determine a constructor"),
    ("a: [1, 2\n", "not valid YAML"),
    ("a: b\x00c\n", "not valid YAML"),
]


@pytest.mark.parametrize("text, message", BAD_YAML, ids=range(len(BAD_YAML)))
def test_hostile_yaml_is_refused_in_one_line(text, message):
    with pytest.raises(UserFileError) as err:
        parse_yaml(text, "f.yaml")
    assert str(err.value).startswith("f.yaml: ") and message in str(err.value)
    assert one_line(str(err.value)) and len(str(err.value)) < 300


def test_nesting_up_to_the_limit_is_read_and_one_more_level_refused():
    assert parse_yaml("[" * DEPTH_LIMIT + "]" * DEPTH_LIMIT, "f") == _nested(DEPTH_LIMIT)
    with pytest.raises(UserFileError, match="nested deeper"):
        parse_yaml("[" * (DEPTH_LIMIT + 1) + "]" * (DEPTH_LIMIT + 1), "f")
    assert parse_json("[" * DEPTH_LIMIT + "]" * DEPTH_LIMIT, "f") == _nested(DEPTH_LIMIT)
    with pytest.raises(UserFileError, match="nested deeper"):
        parse_json("[" * (DEPTH_LIMIT + 1) + "]" * (DEPTH_LIMIT + 1), "f")


def _nested(depth: int) -> list:
    value: list = []
    for _ in range(depth - 1):
        value = [value]
    return value


def test_yaml_values_are_plain_data_dates_stay_text_and_1e_4_is_a_number():
    value = parse_yaml("name: 2026-12-18\nrate: 1e-4\nbig: -3E+2\nn: 1_000\nv: 1.2.3\n", "f")
    assert value == {"name": "2026-12-18", "rate": 1e-4, "big": -300.0, "n": 1000, "v": "1.2.3"}
    assert json.loads(json.dumps(value)) == value  # nothing json cannot hold


@pytest.mark.parametrize(
    "text, message",
    [
        ("[" * 200_000, "nested deeper"),
        ('{"a": 1, "a": 2}', "duplicate key(s) ['a']"),
        ('{"a": ', "not valid JSON"),
        ("", "not valid JSON"),
    ],
)
def test_hostile_json_is_refused_in_one_line(text, message):
    with pytest.raises(UserFileError) as err:
        parse_json(text, "m.json")
    assert str(err.value).startswith("m.json: ") and message in str(err.value)
    assert one_line(str(err.value))


def test_clip_never_formats_a_huge_or_deep_value_in_full():
    assert len(clip(list(range(10**6)))) <= CLIP
    assert len(clip("x" * 10**6)) <= CLIP and "..." in clip("x" * 10**6)
    assert len(clip(_nested(500))) <= CLIP  # no RecursionError either
    assert clip("a\nb") == "'a\\nb'"


# --- what is read: regular files, bounded -----------------------------------------------


def _fifo(tmp_path) -> Path:
    path = tmp_path / "fifo.yaml"
    os.mkfifo(path)
    return path


def _dev_zero_link(tmp_path) -> Path:
    path = tmp_path / "zero.yaml"
    path.symlink_to("/dev/zero")
    return path


def _loop(tmp_path) -> Path:
    (tmp_path / "a.yaml").symlink_to(tmp_path / "b.yaml")
    (tmp_path / "b.yaml").symlink_to(tmp_path / "a.yaml")
    return tmp_path / "a.yaml"


def _huge(tmp_path) -> Path:
    path = tmp_path / "huge.yaml"
    with path.open("wb") as file:
        file.truncate(TEXT_LIMIT + 1)  # sparse: no disk used
    return path


def _folder(tmp_path) -> Path:
    (tmp_path / "dir.yaml").mkdir()
    return tmp_path / "dir.yaml"


def _binary(tmp_path) -> Path:
    path = tmp_path / "bin.yaml"
    path.write_bytes(bytes(range(128, 256)))
    return path


def _utf16(tmp_path) -> Path:
    path = tmp_path / "utf16.yaml"
    path.write_text("base: flat\n", encoding="utf-16")
    return path


UNREADABLE = [
    (_dev_zero_link, "not a regular file"),
    (_fifo, "not a regular file"),
    (_folder, "not a regular file"),
    (_loop, "cannot open it (Too many levels of symbolic links)"),
    (_huge, f"{TEXT_LIMIT + 1} bytes, larger than the {TEXT_LIMIT} allowed"),
    (_binary, "not UTF-8 text (byte 0"),
    (_utf16, "not UTF-8 text (byte 0"),
    (lambda tmp_path: tmp_path / "missing.yaml", "file not found"),
]


@pytest.mark.parametrize("make, message", UNREADABLE, ids=[m for _, m in UNREADABLE])
def test_unreadable_files_are_refused_before_reading(make, message, tmp_path):
    path = make(tmp_path)
    with pytest.raises(UserFileError) as err:
        read_yaml(path)
    assert str(err.value) == f"{path}: {message}" or str(err.value).startswith(f"{path}: {message}")
    with pytest.raises(ConditionFileError, match="^" + str(path)):  # and as a terrain file
        load_terrain(path)


def test_sha256_hashes_regular_files_only_and_up_to_the_limit(tmp_path):
    path = tmp_path / "blob"
    data = os.urandom(3 << 20)
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()
    with pytest.raises(UserFileError, match="3145728 bytes, larger than the 1024 allowed"):
        sha256_file(path, limit=1024)
    with pytest.raises(UserFileError, match="not a regular file"):
        sha256_file(_dev_zero_link(tmp_path))
    with pytest.raises(UserFileError, match="not a regular file"):
        sha256_file(_fifo(tmp_path))


def test_an_empty_file_is_a_missing_mapping(tmp_path):
    with pytest.raises(ConditionFileError, match="needs a mapping of keys at the top, got None"):
        load_terrain(_write(tmp_path, ""))
    with pytest.raises(ConfigError, match="needs a mapping of keys at the top, got None"):
        load_run_config(_write(tmp_path, ""))
    with pytest.raises(UserFileError, match="not valid JSON"):
        read_json(_write(tmp_path, "", "m.json"))


# --- terrain and parameters files ---------------------------------------------------------

PATCH = "{slip_ratio: 0.1, yaw_slip: 0, lateral_drift: 0, rolling_resistance: 0, unevenness: 0"

BAD_TERRAIN = [
    # the 376-byte file that once wrote a 254 MB summary.md
    ("n: &n [x, x, x, x, x, x, x, x]\nm: &m [*n, *n, *n, *n]\nbase: flat\n", "aliases"),
    (f"base: {PATCH}, name: [a, b]}}\n", "base.name: expected one line of 1 to 64 printable"),
    (f"base: {PATCH}, name: '{'x' * 1000}'}}\n", "base.name: expected one line"),
    (f'base: {PATCH}, name: "a\\nb"}}\n', "base.name: expected one line"),
    (f"base: {PATCH}, name: 7}}\n", "base.name: expected one line"),
    ("base: flat\nschedule: 5\n", "schedule: expected a list, got 5"),
    ("base: flat\nschedule:\n  - 5\n", "schedule[0]: expected a mapping {t: ..., patch: ...}"),
    ("base: flat\nregions:\n  - {x: [.nan, 1], y: [0, 1], patch: mud}\n", "must be a finite"),
    ("base: flat\nregions:\n  - {x: 3, y: [0, 1], patch: mud}\n", "regions[0].x: expected [min"),
    ("base: flat\nschedule:\n  - {t: 5, patch: [mud]}\n", "expected a preset name or a mapping"),
    (
        "base: {slip_ratio: true, yaw_slip: 0, lateral_drift: 0, rolling_resistance: 0, "
        "unevenness: 0}\n",
        "base.slip_ratio: must be a finite number, got True",
    ),
    ("base: flat\nbase: mud\n", "duplicate key 'base'"),
    (f"base: flat\n{'k' * 1000}: 1\n", "unknown key(s) ['kkkkk"),
    (f"base: flat\n{'k' * 5000}: 1\n", "could not find expected ':', line 2 column 5001"),
    ("base: flat\nschedule:\n  - {t: 9, patch: mud}\n  - {t: 1, patch: mud}\n", "must increase"),
]


@pytest.mark.parametrize("text, message", BAD_TERRAIN, ids=range(len(BAD_TERRAIN)))
def test_hostile_terrain_files(text, message, tmp_path):
    path = _write(tmp_path, text)
    with pytest.raises(ConditionFileError) as err:
        load_terrain(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)
    assert one_line(str(err.value)) and len(str(err.value)) < len(str(path)) + 400


def test_a_date_as_a_patch_name_is_its_text_and_survives_the_suites_json(tmp_path):
    path = _write(tmp_path, f"base: {PATCH}, name: 2026-12-18}}\n")
    terrain, _ = load_terrain(path)
    assert terrain.base.name == "2026-12-18"
    content = parse_yaml(path.read_text(), "f")
    assert terrain_from_mapping(json.loads(json.dumps(content))) == terrain


def test_the_suite_plans_with_a_date_named_terrain(tmp_path):
    """The suite once crashed in json.dumps on the date YAML made of the name."""
    from scenarios import suite

    path = _write(tmp_path, f"base: {PATCH}, name: 2026-12-18}}\n")
    argv = ["--quick", "--terrain", str(path), "--tests", "lemniscate", "--controllers", "pi"]
    tasks, settings = suite.plan(suite.parse_args([*argv, "--output", str(tmp_path / "s")]))
    (variant,) = settings["variants"]["lemniscate"]
    assert json.loads(variant["ground"])["base"]["name"] == "2026-12-18"
    assert len(tasks) == 1 and "2026-12-18" in json.dumps(settings)


BAD_PARAMS = [
    ("set: [pioneer3dx]\n", "set: expected the name of a parameter set (text), got ['pioneer3dx']"),
    ("set: {a: 1}\n", "set: expected the name of a parameter set"),
    ("beta: abcdef\n", "beta: expected a list of 6 numbers (b1..b6), got 'abcdef'"),
    ("beta: [0.26, 0.25, 0, 0.99, 0.0026, .nan]\n", "beta[5] (b6): must be a finite number"),
    ("set: pioneer3dx\nbeta_scale: .inf\n", "beta_scale: must be a finite number, got inf"),
    ("set: pioneer3dx\nx_c: 0\n", "x_c must satisfy"),
    ("set: pioneer3dx\nx_c: [0.1]\n", "x_c: must be a finite number, got [0.1]"),
    (ALIAS_BOMB, "aliases"),
]


@pytest.mark.parametrize("text, message", BAD_PARAMS, ids=range(len(BAD_PARAMS)))
def test_hostile_parameter_files(text, message, tmp_path):
    path = _write(tmp_path, text)
    with pytest.raises(ConditionFileError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)
    assert one_line(str(err.value))


def test_the_scenario_cli_reports_a_bad_params_file_in_one_line(tmp_path, capsys):
    from scenarios.square import main

    path = _write(tmp_path, "set: [pioneer3dx]\n")
    argv = ["--controller", "pi", "--params", str(path), "--no-plot", "--output", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "set: expected the name" in err and err.count("\n") == 1


# --- run configs --------------------------------------------------------------------------

BAD_CONFIG = [
    (ALIAS_BOMB, "aliases"),
    ("agent: [td3]\n", "agent: expected an agent's name, got ['td3']"),
    ("agent: td3\nseed: .nan\n", "seed: expected an integer, got nan"),
    ("agent: td3\ntrain: {total_steps: -5}\n", "total_steps must be >= 1, got -5"),
    ("agent: td3\ntrain: {total_steps: 1.5}\n", "train.total_steps: expected an integer"),
    ("agent: td3\ntrain: {target_square: .inf}\n", "expected a finite number, got inf"),
    ("agent: td3\nenv: 5\n", "env: expected a mapping of EnvConfig fields, got 5"),
    ("agent: td3\nagent: ppo\n", "duplicate key 'agent'"),
    ("agent: td3\nalgorithm: {gamma: '0.9'}\n", "algorithm.gamma: expected a number, got '0.9'"),
]


@pytest.mark.parametrize("text, message", BAD_CONFIG, ids=range(len(BAD_CONFIG)))
def test_hostile_run_configs(text, message, tmp_path):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    assert message in str(err.value) and one_line(str(err.value))


def test_train_refuses_an_alias_bomb_config_in_one_line(tmp_path, capsys):
    from learning.training.train import main

    path = _write(tmp_path, ALIAS_BOMB)
    assert main(["--agent", "td3", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "aliases" in err and err.count("\n") == 1


# --- search spaces and study storages -----------------------------------------------------

BAD_SPACE = [
    (
        {"algorithm.gamma": {"type": "float", "low": 0.9, "high": "x"}},
        "high: expected a finite float, got 'x'",
    ),
    (
        {"algorithm.gamma": {"type": "categorical", "choices": 5}},
        "choices: expected a non-empty list, got 5",
    ),
    (
        {"algorithm.gamma": {"type": "categorical", "choices": [[0.9]]}},
        "choices: expected numbers or text",
    ),
    (
        {"algorithm.gamma": {"type": "float", "low": float("nan"), "high": 1}},
        "low: expected a finite float, got nan",
    ),
    (
        {"algorithm.gamma": {"type": "float", "low": 0.9, "high": 1, "log": "yes"}},
        "log: expected true or false",
    ),
    (
        {"algorithm.gamma": {"type": "float", "low": 0.9, "high": 1, "step": 0}},
        "step: expected a number > 0",
    ),
    (
        {"algorithm.batch_size": {"type": "int", "low": 0.5, "high": 64}},
        "low: expected a finite int, got 0.5",
    ),
    (
        {"algorithm.tau": {"type": "float", "low": 0, "high": 0.1, "log": True}},
        "log: needs low > 0",
    ),
    (
        {"algorithm.gamma": {"type": "float", "low": 0.9, "high": 1000.0}},
        "the run config refuses 1000.0",
    ),
    ({"algorithm.gamma": {"type": "float", "low": 1, "high": 0.9}}, "needs low < high"),
    ({"algorithm.gamma": "float"}, "'type' must be one of float, int, categorical"),
]


@pytest.mark.parametrize("params, message", BAD_SPACE, ids=range(len(BAD_SPACE)))
def test_hostile_search_spaces(params, message, tmp_path):
    from learning.config import to_dict
    from learning.training.tune import load_search_space

    base = to_dict(load_run_config(CONFIG_DIR / "td3.yaml"))
    path = _write(tmp_path, yaml.safe_dump({"params": params}))
    with pytest.raises(ConfigError) as err:
        load_search_space(path, base)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)
    assert one_line(str(err.value))


@pytest.mark.parametrize(
    "storage, message",
    [
        ("bogus://x", "--storage bogus://x: cannot open the database (NoSuchModuleError"),
        ("sqlite:////no/such/folder/t.db", "--storage sqlite:////no/such/folder/t.db: cannot"),
        ("mysql://user:hunter2@127.0.0.1:1/db", "--storage mysql://user:***@127.0.0.1:1/db"),
        ("/dev/null", "--storage /dev/null: not a regular file"),
    ],
)
def test_a_study_storage_that_cannot_be_opened_is_one_line(storage, message, tmp_path, capsys):
    pytest.importorskip("optuna")
    from learning.training.tune import main

    out = tmp_path / "tune"
    assert main(["--agent", "td3", "--trials", "1", "--storage", storage, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1
    assert "hunter2" not in err and "Traceback" not in err
    assert not out.exists()  # refused before any folder is made


# --- checkpoints --------------------------------------------------------------------------


@pytest.fixture
def td3_copy(tmp_path) -> Path:
    folder = tmp_path / "td3"
    shutil.copytree(AGENT_DIR / "td3", folder)
    return folder


def _verify_cli(folder, capsys) -> str:
    assert integrity_main(["verify", str(folder)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    return err


def test_a_manifest_of_200000_brackets_is_one_line(td3_copy, capsys):
    (td3_copy / "manifest.json").write_text("[" * 200_000)
    assert "nested deeper than" in _verify_cli(td3_copy, capsys)


def test_a_config_linked_to_dev_zero_is_not_hashed(td3_copy, capsys):
    (td3_copy / "config.yaml").unlink()
    (td3_copy / "config.yaml").symlink_to("/dev/zero")
    assert "config.yaml: not a regular file" in _verify_cli(td3_copy, capsys)
    with pytest.raises(CheckpointError, match="not a regular file"):
        LearnedController.from_checkpoint(td3_copy, trust=True)


def test_a_model_zip_that_is_a_fifo_is_not_read(td3_copy, capsys):
    (td3_copy / "model.zip").unlink()
    os.mkfifo(td3_copy / "model.zip")
    assert "model.zip: not a regular file" in _verify_cli(td3_copy, capsys)


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda m: m["integrity"]["sha256"].update({"model.zip": ["x"]}),
            "expected 64 hexadecimal",
        ),
        (lambda m: m["integrity"]["sha256"].update({"model.zip": "ab" * 31}), "expected 64 hex"),
        (lambda m: m["integrity"].update({"sha256": "x"}), "records no file hashes"),
        (lambda m: m.update({"integrity": 5}), "records no file hashes"),
    ],
)
def test_a_manifest_with_malformed_hashes_is_refused(edit, message, td3_copy, capsys):
    path = td3_copy / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    assert message in _verify_cli(td3_copy, capsys)


def test_a_manifest_with_a_duplicated_key_is_refused(td3_copy, capsys):
    path = td3_copy / "manifest.json"
    path.write_text(path.read_text().replace("{", '{"agent": "td3", ', 1))
    assert "duplicate key(s) ['agent']" in _verify_cli(td3_copy, capsys)


def test_another_agents_policy_onnx_is_refused(td3_copy):
    pytest.importorskip("onnxruntime")
    shutil.copy(AGENT_DIR / "ddpg" / "policy.onnx", td3_copy / "policy.onnx")
    with pytest.raises(CheckpointError, match=r"policy\.onnx differs from the export manifest"):
        LearnedController.from_checkpoint(td3_copy, runtime="onnx", trust=True)


def test_an_edited_sidecar_is_refused_by_hash_and_by_layout(td3_copy):
    pytest.importorskip("onnxruntime")
    path = td3_copy / "policy.json"
    sidecar = json.loads(path.read_text())
    sidecar["observation"]["config"]["preview_times"] = [1.0, 2.0, 4.0]
    path.write_text(json.dumps(sidecar, indent=1) + "\n")
    with pytest.raises(CheckpointError, match=r"policy\.json differs from the export manifest"):
        LearnedController.from_checkpoint(td3_copy, runtime="onnx", trust=True)
    record(td3_copy)  # trusted by hand: the layout check still catches it
    with pytest.raises(CheckpointError, match="observation layout differs from .*config.yaml"):
        LearnedController.from_checkpoint(td3_copy, runtime="onnx", trust=True)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.update({"kind": 5}), "kind: expected a policy kind, got 5"),
        (lambda s: s["observation"].update({"size": "23"}), "observation.size: expected an int"),
        (lambda s: s.update({"inputs": [{"shape": [1]}]}), "inputs[0] to have a name"),
        (lambda s: s["observation"]["config"].update({"colour": 1}), "unknown key(s) ['colour']"),
    ],
)
def test_a_malformed_sidecar_names_the_entry(edit, message, td3_copy):
    pytest.importorskip("onnxruntime")
    path = td3_copy / "policy.json"
    sidecar = json.loads(path.read_text())
    edit(sidecar)
    path.write_text(json.dumps(sidecar))
    record(td3_copy)
    with pytest.raises(CheckpointError) as err:
        LearnedController.from_checkpoint(td3_copy, runtime="onnx", trust=True)
    assert message in str(err.value) and one_line(str(err.value))


def test_a_manifest_from_before_export_hashes_gets_the_re_export_command(td3_copy):
    pytest.importorskip("onnxruntime")
    path = td3_copy / "manifest.json"
    manifest = json.loads(path.read_text())
    for name in ("policy.onnx", "policy.json"):
        del manifest["integrity"]["sha256"][name]
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    LearnedController.from_checkpoint(td3_copy, trust=True)  # torch needs no export hash
    with pytest.raises(CheckpointError, match="records no hash of policy.onnx .*learning.export"):
        LearnedController.from_checkpoint(td3_copy, runtime="onnx", trust=True)


@pytest.mark.parametrize("target", ["manifest.onnx", "notes.onnx", "graph.onnx"])
def test_export_never_writes_over_a_checkpoints_files(target, td3_copy, capsys):
    """The checkpoint's manifest.json, someone's notes.json, someone's graph.onnx (with no
    sidecar beside it): each stays as it was."""
    pytest.importorskip("onnx")
    from learning.deploy.export import main

    (td3_copy / "notes.json").write_text("{}")
    (td3_copy / "graph.onnx").write_bytes(b"someone's graph")
    out = td3_copy / target
    before = {p.name: p.read_bytes() for p in td3_copy.iterdir()}
    argv = ["--agent", "td3", "--checkpoint", str(td3_copy), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "which is not an export; choose another --out" in err and err.count("\n") == 1
    assert {p.name: p.read_bytes() for p in td3_copy.iterdir()} == before


def test_every_shipped_export_is_recorded_in_its_manifest():
    """Every shipped folder has an export (the agents, their training seeds, their flat and
    paths versions, the hybrids: all run on onnxruntime by default), and its manifest
    records the export's hashes."""
    folders = [f for f in sorted(AGENT_DIR.iterdir()) if f.is_dir()]
    exported = [f for f in folders if (f / "policy.onnx").is_file()]
    assert [f.name for f in exported] == [f.name for f in folders]
    assert len(exported) >= len(AGENTS) * (1 + len(SEED_SUFFIXES))
    for folder in exported:
        hashes = json.loads((folder / "manifest.json").read_text())["integrity"]["sha256"]
        for name in ("policy.onnx", "policy.json"):
            assert hashes[name] == hashlib.sha256((folder / name).read_bytes()).hexdigest()
