"""Your own controller on the command line: ``--controller module:attr``, ``file.py:attr``
or a checkpoint folder, in the scenario scripts and the suite; results that notice your
code changed."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from analysis.tables import read_metrics_csv
from controllers import registry
from learning.config import AGENT_DIR
from scenarios import square, suite
from scenarios.experiment import UNFINGERPRINTED, code_fingerprint, fingerprint_note

ROOT = Path(__file__).resolve().parents[1]
#: A controller of one's own: the PI law under another name (so its numbers are PI's).
OWN_CONTROLLER = """
from controllers.pi import PIController


class Gentle(PIController):
    pass


def make_gentle(params=None):
    return Gentle(params=params)


def not_a_controller(params=None):
    return 3


NUMBER = 1
"""
SHORT = ["--duration", "12", "--no-plot"]


@pytest.fixture
def own_file(tmp_path):
    path = tmp_path / "my_controllers.py"
    path.write_text(OWN_CONTROLLER)
    return path


def run_square(tmp_path, capsys, *argv) -> tuple[int, str, str]:
    status = square.main([*argv, *SHORT, "--output", str(tmp_path / "run")])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def rows_by_name(tmp_path) -> dict:
    return {r["controller"]: r for r in read_metrics_csv(tmp_path / "run" / "metrics.csv")}


def test_resolving_a_registered_name_imports_neither_torch_nor_casadi():
    code = (
        "import sys; from controllers import registry; from scenarios.experiment import "
        "code_fingerprint; s = registry.resolve('pi'); code_fingerprint(s); "
        "print(s.name, s.kind, 'torch' in sys.modules, 'casadi' in sys.modules)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.split() == ["pi", "classical", "False", "False"], out.stderr


def test_a_file_attr_runs_in_the_table_under_its_own_name(tmp_path, capsys, own_file):
    status, out, _ = run_square(tmp_path, capsys, "--controller", f"{own_file}:Gentle,pi")
    assert status == 0
    rows = rows_by_name(tmp_path)
    assert set(rows) == {"Gentle", "pi"} and "Gentle" in out
    # the same law under the same seed: the same numbers, to the bit
    assert rows["Gentle"]["pos_rmse"] == rows["pi"]["pos_rmse"]
    assert (tmp_path / "run" / "traces" / "Gentle_seed0.csv").is_file()


def test_a_module_attr_factory_runs(tmp_path, capsys, own_file, monkeypatch):
    monkeypatch.syspath_prepend(str(own_file.parent))
    status, _, _ = run_square(tmp_path, capsys, "--controller", "my_controllers:make_gentle")
    assert status == 0
    assert set(rows_by_name(tmp_path)) == {"make_gentle"}


def test_editing_your_controller_redoes_its_runs_only(tmp_path, capsys, own_file):
    argv = ("--controller", f"{own_file}:Gentle,pi")
    assert run_square(tmp_path, capsys, *argv)[0] == 0
    status, _, err = run_square(tmp_path, capsys, *argv)
    assert status == 0 and "2 already in" in err and "0 to run" in err
    before = code_fingerprint(f"{own_file}:Gentle")
    own_file.write_text(OWN_CONTROLLER + "\n# a change of mine\n")
    from scenarios import experiment

    experiment._fingerprint.cache_clear()  # this process has seen the old file
    assert code_fingerprint(f"{own_file}:Gentle") != before
    status, _, err = run_square(tmp_path, capsys, *argv)
    assert status == 0 and "1 already in" in err and "1 to run" in err
    assert "run 1/1: Gentle seed 0" in err


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("no_such_module_zz:X", "no module named 'no_such_module_zz'"),
        ("{file}:Missing", "has no attribute 'Missing'"),
        ("{broken}:X", "fails to import (ModuleNotFoundError"),
        ("{file}:NUMBER", "NUMBER is an object of type int, not a controller class"),
        ("{file}:not_a_controller", "not_a_controller(...) returned an object of type int"),
        ("{folder}", "the folder is not a checkpoint (missing model.zip, config.yaml"),
        ("nowhere/run_folder", "no such checkpoint folder"),
        ("{file}:", "is not a Python name"),
        ("zzz", "unknown controller 'zzz'"),
    ],
)
def test_a_bad_controller_gets_one_clear_line(tmp_path, capsys, own_file, item, message):
    broken = tmp_path / "broken.py"
    broken.write_text("import no_such_module_qq\n")
    item = item.format(file=own_file, broken=broken, folder=tmp_path)
    status, _, err = run_square(tmp_path, capsys, "--controller", item)
    assert status == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    if "broken" in item:
        assert str(broken) in err  # says which file


def test_two_items_with_one_table_name_are_refused(tmp_path, capsys, own_file):
    other = tmp_path / "other.py"
    other.write_text(OWN_CONTROLLER)
    item = f"{own_file}:Gentle,{other}:Gentle"
    status, _, err = run_square(tmp_path, capsys, "--controller", item)
    assert status == 2 and "would both be called 'Gentle'" in err


@pytest.mark.slow
def test_a_class_in_main_is_redone_every_time_and_says_why(tmp_path):
    script = tmp_path / "script.py"
    out = tmp_path / "run"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys
            from controllers.pi import PIController
            from scenarios import square

            class Mine(PIController):
                pass

            argv = ["--controller", "__main__:Mine", "--duration", "12", "--no-plot",
                    "--output", {str(out)!r}]
            sys.exit(square.main(argv))
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for _ in range(2):
        result = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, env=env
        )
        assert result.returncode == 0, result.stderr
    assert "0 already in" in result.stderr and "1 to run" in result.stderr
    assert "note: Mine's runs are always redone: Mine is defined in __main__" in result.stderr
    recorded = json.loads((out / "run.json").read_text())["fingerprints"]["Mine"]
    assert recorded.startswith(UNFINGERPRINTED)


@pytest.fixture
def own_checkpoint(tmp_path):
    """A copy of the shipped td3 as a checkpoint folder of one's own."""
    folder = tmp_path / "my_td3"
    shutil.copytree(AGENT_DIR / "td3", folder)
    return folder


def test_a_checkpoint_folder_runs_as_its_agent_under_its_folder_name(
    tmp_path, capsys, own_checkpoint
):
    item = f"{own_checkpoint},td3"
    status, out, err = run_square(tmp_path, capsys, "--controller", item, "--compare", "")
    assert status == 0
    rows = rows_by_name(tmp_path)
    assert set(rows) == {"my_td3", "td3"}
    assert rows["my_td3"]["pos_rmse"] == rows["td3"]["pos_rmse"]  # the same weights
    assert f"notice: loading checkpoint {own_checkpoint.resolve()}" in err
    assert registry.resolve(str(own_checkpoint)).kind == "learned"


def test_trust_silences_the_notice_and_the_default_baseline_is_nmpc(
    tmp_path, capsys, own_checkpoint, monkeypatch
):
    monkeypatch.delenv("SSMR_TRUST_CHECKPOINTS", raising=False)
    specs = {s.name for s in square_specs(["--controller", str(own_checkpoint)])}
    assert specs == {"my_td3", "nmpc"}
    status, _, err = run_square(
        tmp_path, capsys, "--controller", str(own_checkpoint), "--compare", "", "--trust"
    )
    assert status == 0 and "notice: loading checkpoint" not in err


def square_specs(argv):
    from scenarios.cli import build_parser, controller_specs

    return controller_specs(build_parser("square", "").parse_args(argv))


def test_a_checkpoint_s_bytes_are_in_its_fingerprint(tmp_path, capsys, own_checkpoint):
    item = str(own_checkpoint)
    argv = ("--controller", item, "--compare", "", "--trust")
    assert run_square(tmp_path, capsys, *argv)[0] == 0
    manifest = own_checkpoint / "manifest.json"
    record = json.loads(manifest.read_text())
    before = code_fingerprint(item)
    manifest.write_text(json.dumps({**record, "note": "retrained"}, indent=2))
    from scenarios import experiment

    experiment._fingerprint.cache_clear()
    assert code_fingerprint(item) != before and fingerprint_note(item) == ""
    status, _, err = run_square(tmp_path, capsys, *argv)
    assert status == 0 and "1 to run" in err


def test_a_tampered_checkpoint_is_refused_before_any_run(tmp_path, capsys, own_checkpoint):
    with (own_checkpoint / "model.zip").open("ab") as f:
        f.write(b"\0")
    status, _, err = run_square(tmp_path, capsys, "--controller", str(own_checkpoint))
    assert status == 2
    assert "was changed after training" in err and "Traceback" not in err


def test_the_shipped_folder_is_the_shipped_agent():
    assert registry.resolve(str(AGENT_DIR / "td3")) == registry.resolve("td3")


def test_the_suite_runs_your_own_controller(tmp_path, capsys, own_file):
    out = tmp_path / "suite"
    argv = ["--quick", "--tests", "lemniscate", "--workers", "1", "--output", str(out)]
    assert suite.main([*argv, "--controllers", f"{own_file}:Gentle"]) == 0
    table = (out / "tables" / "lemniscate.md").read_text()
    assert "| Gentle |" in table
    assert suite.main([*argv, "--controllers", f"{own_file}:Gentle"]) == 0
    assert "1 cached, 0 to run" in capsys.readouterr().err
