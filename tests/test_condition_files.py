"""Terrain and true-robot parameters from YAML files, each problem named by key and value,
the file recorded in the run's output folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.tables import read_metrics_csv
from plant.files import ConditionFileError, load_params, load_terrain
from plant.params import PIONEER_3DX_NO_LASER
from plant.terrain import PRESETS
from scenarios import lemniscate, square, suite
from scenarios.suite_plan import build_tests

EXAMPLES = Path(__file__).resolve().parents[1] / "scenarios" / "examples"
TERRAIN = EXAMPLES / "terrain_mud_patch.yaml"
PARAMS = EXAMPLES / "params_heavy_pioneer.yaml"


def test_example_terrain_file_builds_the_described_ground():
    terrain, text = load_terrain(TERRAIN)
    assert text == TERRAIN.read_text()
    assert terrain.base == PRESETS["slippery_uneven"]
    assert terrain.patch_at(10.0, 0.0, 5.0) == PRESETS["slippery_uneven"]
    assert terrain.patch_at(30.0, 0.0, 5.0) == PRESETS["mud"]
    late = terrain.patch_at(95.0, 0.0, 5.0)
    assert (late.slip_ratio, late.yaw_slip, late.unevenness) == (0.1, 0.05, 0.2)
    assert terrain.patch_at(95.0, 3.0, 0.0) == PRESETS["gravel"]  # the region wins


def test_example_params_file():
    params, scale, _ = load_params(PARAMS)
    assert params.beta == PIONEER_3DX_NO_LASER and params.x_c == 0.18 and scale == 1.2


def _file(tmp_path, text: str) -> Path:
    path = tmp_path / "f.yaml"
    path.write_text(text)
    return path


BAD_TERRAIN = [
    ("base: lava\n", "base: unknown terrain preset 'lava'"),
    ("base: flat\nfriction: 0.3\n", "unknown key(s) ['friction']"),
    ("schedule: []\n", "missing key(s) ['base']"),
    ("base: {slip_ratio: 0.1}\n", "base: missing key(s) ['yaw_slip'"),
    (
        "base: {slip_ratio: 1.5, yaw_slip: 0, lateral_drift: 0, rolling_resistance: 0, "
        "unevenness: 0}\n",
        "base.slip_ratio: must be in [0, 1], got 1.5",
    ),
    (
        "base: {slip_ratio: .nan, yaw_slip: 0, lateral_drift: 0, rolling_resistance: 0, "
        "unevenness: 0}\n",
        "base.slip_ratio: must be a finite number, got nan",
    ),
    (
        "base: flat\nschedule:\n  - {t: 5, patch: {slip_ratio: 0, yaw_slip: 0, lateral_drift: 0,"
        " rolling_resistance: 1e6, unevenness: 0}}\n",
        "schedule[0].patch.rolling_resistance: must be in [0, 2] m/s^2, got 1000000.0",
    ),
    ("base: flat\nschedule:\n  - {t: -1, patch: mud}\n", "schedule[0].t: must be >= 0 s, got -1"),
    ("base: flat\nschedule:\n  - {t: .inf, patch: mud}\n", "schedule[0].t: must be a finite"),
    ("base: flat\nregions:\n  - {x: [4, 2], y: [0, 1], patch: mud}\n", "regions[0].x: needs min"),
    ("base: flat\nregions:\n  - {x: [1, 2], patch: mud}\n", "regions[0]: missing key(s) ['y']"),
    ("base: [flat\n", "not valid YAML"),
    ("- flat\n", "needs a mapping of keys at the top"),
]


@pytest.mark.parametrize("text, message", BAD_TERRAIN)
def test_bad_terrain_files(text, message, tmp_path):
    path = _file(tmp_path, text)
    with pytest.raises(ConditionFileError) as err:
        load_terrain(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


BAD_PARAMS = [
    ("x_c: 0.2\n", "give exactly one of 'set'"),
    ("set: pioneer3dx\nbeta: [1, 1, 0, 1, 0, 1]\n", "give exactly one of 'set'"),
    ("set: robot9\n", "set: unknown parameter set 'robot9'"),
    ("beta: [1, 2, 3]\n", "beta: expected a list of 6 numbers"),
    ("beta: [1, 1, 0, 1, 0, .nan]\n", "beta[5] (b6): must be a finite number, got nan"),
    ("beta: [-1, 1, 0, 1, 0, 1]\n", "b1 and b2 are inertia-like time scales"),
    ("set: pioneer3dx\nx_c: 0\n", "x_c must satisfy 0.01 <= |x_c| <= 1.0 m"),
    ("set: pioneer3dx\nbeta_scale: 1e9\n", "beta_scale: must be in [0.25, 4], got 1000000000.0"),
    ("set: pioneer3dx\nmass: 30\n", "unknown key(s) ['mass']"),
]


@pytest.mark.parametrize("text, message", BAD_PARAMS)
def test_bad_params_files(text, message, tmp_path):
    path = _file(tmp_path, text)
    with pytest.raises(ConditionFileError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_cli_bad_file_is_one_line(tmp_path, capsys):
    path = _file(tmp_path, "base: flat\nfriction: 1\n")
    code = square.main(["--controller", "pi", "--terrain", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "unknown key(s) ['friction']" in err and "Traceback" not in err
    assert square.main(["--controller", "pi", "--terrain", str(tmp_path / "no.yaml")]) == 2
    assert "no.yaml: file not found" in capsys.readouterr().err


def test_cli_records_the_files_and_reproduces_from_the_folder(tmp_path):
    out = tmp_path / "run"
    argv = ["--controller", "pi", "--duration", "40", "--no-plot", "--compare", ""]
    files = ["--terrain", str(TERRAIN), "--params", str(PARAMS)]
    assert lemniscate.main([*argv, *files, "--output", str(out)]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["conditions"]["terrain"] == TERRAIN.read_text()
    assert record["conditions"]["beta"][0] == pytest.approx(PIONEER_3DX_NO_LASER[0] * 1.2)
    assert (out / "terrain.yaml").read_text() == TERRAIN.read_text()
    again = tmp_path / "again"
    copies = ["--terrain", str(out / "terrain.yaml"), "--params", str(out / "params.yaml")]
    assert lemniscate.main([*argv, *copies, "--output", str(again)]) == 0
    first, second = (_tracking(p) for p in (out, again))
    # bit for bit: the folder alone reproduces the run (compared as JSON text, where a
    # metric that is NaN by definition, failure_time without a failure, equals itself)
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    flat = tmp_path / "flat"
    assert lemniscate.main([*argv, "--output", str(flat)]) == 0
    assert _tracking(flat)["pos_rmse"] != first["pos_rmse"]


def _tracking(folder: Path) -> dict:
    """The metrics row without the wall-clock step times."""
    (row,) = read_metrics_csv(folder / "metrics.csv")
    return {k: v for k, v in row.items() if not k.startswith("step_ms")}


def test_cli_refuses_two_beta_scales(tmp_path, capsys):
    argv = ["--controller", "pi", "--params", str(PARAMS), "--beta-scale", "1.1"]
    assert square.main([*argv, "--output", str(tmp_path / "o")]) == 2
    assert "give only one of them" in capsys.readouterr().err


def test_suite_terrain_applies_to_the_default_ground_tests_only(tmp_path):
    ground = json.dumps({"base": "mud"})
    tests = build_tests(quick=True, ground=ground)
    mud = PRESETS["mud"]
    for name in ("lemniscate", "square", "mine", "unseen", "params", "oracle"):
        assert all(v.make_plant().terrain.base == mud for v in tests[name])
    plain = build_tests(quick=True)
    for name in ("terrain", "memory"):
        assert tests[name] == plain[name]


@pytest.mark.slow
def test_suite_with_a_terrain_file_is_another_suite(tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["--quick", "--tests", "square", "--controllers", "pi", "--workers", "1"]
    assert suite.main([*argv, "--output", str(out), "--terrain", str(TERRAIN)]) == 0
    settings = json.loads((out / "suite.json").read_text())
    assert "slippery_uneven" in settings["conditions"]["variants"]["square"][0]["ground"]
    assert suite.main([*argv, "--output", str(out)]) == 2
    assert "holds results under other conditions (differing: variants)" in capsys.readouterr().err
