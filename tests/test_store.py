"""The output-folder store (harness/store.py): seed ranges, the atomic writer, the lock of
one writer per folder, and a folder owned by its record (conditions, resume, --force)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from harness.commands import UsageError
from harness.store import (
    LOCK_NAME,
    MAX_SEED_VALUE,
    MAX_SEEDS,
    FolderLock,
    OutputFolder,
    check_seed_count,
    command_line,
    parse_seeds,
    write_atomic,
)
from harness.userfiles import sha256_file

ROOT = Path(__file__).resolve().parents[1]
PATTERNS = ("metrics.csv", "params.yaml", "figures/*.png", "traces/*.csv")


# ---- seeds ------------------------------------------------------------------------------


def test_seed_ranges_in_order_without_repeats():
    assert parse_seeds("0-2,9,1,5-6") == [0, 1, 2, 9, 5, 6]
    assert parse_seeds(" 7 ") == [7]
    assert parse_seeds(f"0-{MAX_SEEDS - 1}") == list(range(MAX_SEEDS))
    # two overlapping halves name MAX_SEEDS seeds, of which half are distinct
    half = MAX_SEEDS // 2
    assert parse_seeds(f"0-{half - 1},0-{half - 1}") == list(range(half))


@pytest.mark.parametrize(
    "text, message",
    [
        ("0-100000", f"names 100001 seeds; at most {MAX_SEEDS}"),
        (f"0-{10**15}", f"seed {10**15} is above {MAX_SEED_VALUE}"),
        (f"0-{MAX_SEEDS - 1},{MAX_SEEDS}", f"names {MAX_SEEDS + 1} seeds"),
        ("a-b", "is not N or N-M"),
        ("-3", "is not N or N-M"),
        ("1-", "is not N or N-M"),
        ("", "is not N or N-M"),
        ("3-1", "empty range '3-1'"),
    ],
)
def test_bad_seed_ranges_are_refused_before_expanding(text, message):
    with pytest.raises(UsageError, match=message.replace("(", r"\(")):
        parse_seeds(text)


def test_one_seed_count_bound():
    assert check_seed_count(MAX_SEEDS) == MAX_SEEDS
    for count in (0, MAX_SEEDS + 1):
        with pytest.raises(UsageError, match=f"at least 1 and at most {MAX_SEEDS}, got {count}"):
            check_seed_count(count)


# ---- files ------------------------------------------------------------------------------


def test_an_interrupted_atomic_write_leaves_the_old_file_and_no_partial(tmp_path, monkeypatch):
    target = tmp_path / "run.json"
    target.write_text("old")

    def interrupted(source, destination):
        raise KeyboardInterrupt

    monkeypatch.setattr("harness.store.os.replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, "new", durable=True)
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["run.json"]
    monkeypatch.undo()
    write_atomic(target, b"abc", durable=True)
    assert target.read_bytes() == b"abc"
    # FIPS 180-2's example digest of "abc"
    assert sha256_file(target) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_command_line_is_rerunnable_and_holds_no_machine_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["--output", str(tmp_path / "runs" / "a b"), f"--params={tmp_path / 'p.yaml'}", "-x"]
    text = command_line("python -m scenarios.square", argv)
    assert text == "python -m scenarios.square --output 'runs/a b' --params=p.yaml -x"
    assert str(tmp_path) not in text
    outside = command_line("python -m scenarios.square", ["--output", "/elsewhere/out"])
    assert outside.endswith("--output /elsewhere/out")  # as typed: no relative path reaches it


# ---- one writer per folder ----------------------------------------------------------------


def test_a_second_writer_is_refused_naming_the_first(tmp_path):
    with FolderLock(tmp_path, "python -m scenarios.square --controller pi"):
        holder = json.loads((tmp_path / LOCK_NAME).read_text())
        assert holder["pid"] == os.getpid()
        with pytest.raises(UsageError) as refused:
            FolderLock(tmp_path, "python -m scenarios.square --controller smc").acquire()
        message = str(refused.value)
        assert f"pid {os.getpid()}" in message and "--controller pi" in message
    assert not (tmp_path / LOCK_NAME).exists()
    with FolderLock(tmp_path, "again"):  # released: free again
        pass


def test_the_lock_of_a_killed_process_is_free(tmp_path):
    code = (
        "import sys, time; from harness.store import FolderLock; "
        f"FolderLock({str(tmp_path)!r}, 'holder').acquire(); print('held', flush=True); "
        "time.sleep(60)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(UsageError, match=f"pid {proc.pid} .*holder"):
            FolderLock(tmp_path, "second").acquire()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == proc.pid  # stale file
    with FolderLock(tmp_path, "after the kill"):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_the_workers_of_a_killed_holder_are_waited_for(tmp_path):
    """kill -9 of a command whose worker (forked, sharing the lock) ends 1 s after it:
    the next command waits for the worker instead of refusing, naming a dead pid."""
    code = (
        "import os, time; from harness.store import FolderLock; "
        f"FolderLock({str(tmp_path)!r}, 'parent').acquire(); parent = os.getpid()\n"
        "if os.fork() == 0:\n"
        "    while os.getppid() == parent: time.sleep(0.05)\n"
        "    time.sleep(1.0); os._exit(0)\n"
        "print('held', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.stdout.readline().strip() == "held"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with FolderLock(tmp_path, "after the worker ended"):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


# ---- a folder owned by record ------------------------------------------------------------


def _folder(path, command="python -m tool") -> OutputFolder:
    return OutputFolder(path, "run.json", "tool", PATTERNS, command)


def _written(path: Path, conditions: dict, names=("metrics.csv", "traces/a.csv")) -> None:
    """A folder the tool wrote: ``names`` claimed, then written."""
    with _folder(path) as store:
        assert store.open(conditions, force=False) is None
        store.claim(names)
        for name in names:
            (path / name).parent.mkdir(parents=True, exist_ok=True)
            (path / name).write_text("ours")


def test_the_record_lists_what_was_claimed_and_the_same_conditions_resume(tmp_path):
    out = tmp_path / "out"
    _written(out, {"a": 1})
    record = json.loads((out / "run.json").read_text())
    assert record["files"] == ["metrics.csv", "traces/a.csv"]
    assert record["conditions"] == {"a": 1} and record["command"] == "python -m tool"
    with _folder(out) as store:
        previous = store.open({"a": 1}, force=False)
        assert previous["files"] == ["metrics.csv", "traces/a.csv"]
        assert store.owns("traces/a.csv") and not store.owns("traces/b.csv")
        store.claim(["traces/b.csv"])
    assert json.loads((out / "run.json").read_text())["files"] == [
        "metrics.csv",
        "traces/a.csv",
        "traces/b.csv",
    ]


def test_other_conditions_are_refused_and_force_removes_only_listed_files(tmp_path):
    out = tmp_path / "out"
    _written(out, {"a": 1, "b": 2})
    (out / "notes.txt").write_text("mine")
    (out / "traces" / "mine.csv").write_text("mine")
    with _folder(out) as store, pytest.raises(UsageError, match=r"differing: a\)"):
        store.open({"a": 3, "b": 2}, force=False)
    assert (out / "metrics.csv").read_text() == "ours"
    with _folder(out) as store:
        assert store.open({"a": 3, "b": 2}, force=True) is None
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "notes.txt",
        "traces",
        "traces/mine.csv",
    ]


def test_force_without_a_record_refuses_and_names_the_files(tmp_path):
    out = tmp_path / "user"
    (out / "figures").mkdir(parents=True)
    files = {"metrics.csv": "m", "params.yaml": "p", "figures/fig.png": "f", "notes.txt": "n"}
    for name, text in files.items():
        (out / name).write_text(text)
    with _folder(out) as store, pytest.raises(UsageError) as refused:
        store.open({"a": 1}, force=True)
    message = str(refused.value)
    assert "figures/fig.png, metrics.csv, params.yaml" in message and "no run.json" in message
    assert {name: (out / name).read_text() for name in files} == files
    with _folder(out) as store, pytest.raises(UsageError, match="not empty"):
        store.open({"a": 1}, force=False)


def test_force_without_a_record_adds_to_a_folder_of_other_files(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with _folder(tmp_path) as store:
        assert store.open({"a": 1}, force=True) is None
        store.claim(["metrics.csv"])
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_record_of_another_tool_is_not_ours(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps({"tool": "other", "conditions": {}, "files": []}))
    with _folder(tmp_path) as store, pytest.raises(UsageError, match="no run.json of this tool"):
        store.open({}, force=False)
    with _folder(tmp_path) as store, pytest.raises(UsageError, match="did not write run.json"):
        store.open({}, force=True)


def test_claiming_a_file_the_user_put_there_is_refused(tmp_path):
    out = tmp_path / "out"
    _written(out, {"a": 1})
    (out / "traces" / "b.csv").write_text("the user's")
    with _folder(out) as store:
        store.open({"a": 1}, force=False)
        with pytest.raises(UsageError, match="holds traces/b.csv, which its run.json does not"):
            store.claim(["traces/b.csv"])
        assert store.unlisted() == ["traces/b.csv"]
    assert (out / "traces" / "b.csv").read_text() == "the user's"


def test_a_refused_new_folder_is_not_left_behind(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(UsageError), _folder(out) as store:
        store.open({}, force=False)
        raise UsageError("refused later")
    assert not out.exists()


def test_an_output_that_is_a_file_or_under_a_file_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(UsageError, match="exists and is not a folder"), _folder(blocker):
        pass
    with pytest.raises(UsageError, match="cannot write to output folder"), _folder(blocker / "x"):
        pass
