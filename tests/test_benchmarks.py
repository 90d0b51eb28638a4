"""``python -m benchmarks``: one run of every benchmark, written as one Markdown table.

The quick run is checked for its form (header fields, one row per benchmark, every one
finished), not its timings, which depend on the machine and its load.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.__main__ import BENCHMARKS, MARKER, check_writable, main
from harness.commands import UsageError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("bench") / "results.md"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--quick", "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return out.read_text()


@pytest.mark.slow  # the quick run of every benchmark: about 45 s
def test_header_names_the_commit_machine_and_load(quick_results):
    lines = quick_results.splitlines()
    assert lines[0] == MARKER
    fields = dict(line[2:].split(": ", 1) for line in lines if line.startswith("- "))
    assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?|unknown", fields["commit"])
    cores, model = fields["machine"].split(" cores, ")
    assert int(cores) == os.cpu_count() and model
    load = r"\d+\.\d\d / \d+\.\d\d / \d+\.\d\d"
    assert re.fullmatch(load, fields["load average before (1 / 5 / 15 min)"])
    assert re.fullmatch(load, fields["load average after (1 / 5 / 15 min)"])
    assert fields["mode"].startswith("quick")


@pytest.mark.slow  # the quick run of every benchmark: about 45 s
def test_one_finished_row_per_benchmark_in_order(quick_results):
    rows = [line for line in quick_results.splitlines() if line.startswith("| ")][1:]
    cells = [[cell.strip() for cell in row.strip("|").split(" | ")] for row in rows]
    assert [c[0] for c in cells] == list(BENCHMARKS)
    for name, command, wall_s, status, figures in cells:
        assert command == f"`python -m benchmarks.bench_{name} {' '.join(BENCHMARKS[name][1])}`"
        assert float(wall_s) > 0.0 and status == "ok" and figures, name


def test_a_file_it_did_not_write_is_refused_and_kept(tmp_path, capsys):
    foreign = tmp_path / "results.md"
    foreign.write_text("# my notes\n")
    assert main(["--quick", "--out", str(foreign)]) == 2
    assert "was not written by python -m benchmarks" in capsys.readouterr().err
    assert foreign.read_text() == "# my notes\n"
    own = tmp_path / "own.md"
    own.write_text(MARKER + "\nold table\n")
    check_writable(own)  # its own file may be replaced
    with pytest.raises(UsageError, match="is a folder"):
        check_writable(tmp_path)


def test_an_unknown_benchmark_is_a_clear_error(tmp_path, capsys):
    assert main(["--only", "plant,gpu", "--out", str(tmp_path / "r.md")]) == 2
    assert "unknown benchmark gpu; known: plant, vec_env" in capsys.readouterr().err
    assert not (tmp_path / "r.md").exists()
