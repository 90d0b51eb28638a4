"""The output folders this tool owns and resumes: one record, one writer, one atomic write.

Every command that fills a folder with results (the scenario CLIs' ``run.json``, the
suite's ``suite.json``, a training's ``manifest.json``) keeps the same rules:

- **Ownership by record.** The folder's record file lists, relative to the folder, every
  file the tool wrote there (or claimed before writing it). ``--force`` removes only those;
  a file the record does not list is the user's and is never replaced or removed. Without
  a record, ``--force`` refuses and names the files of the tool's kind it found.
- **Conditions.** The record holds the settings that determine the results. The same
  settings resume; other settings are refused unless ``--force``.
- **One writer per folder.** :class:`FolderLock` holds an ``fcntl.flock`` on a lock file
  in the folder for as long as the command runs (the kernel releases it when the process
  dies, even by ``kill -9``); a second writer is refused with a message naming the first
  one's pid, host and command.
- **Atomic writes.** :func:`atomic_path` / :func:`write_atomic`: a temporary file beside
  the target, then ``os.replace``; a reader (or an interrupt) sees the old file or the new
  one, never a part. ``durable=True`` also fsyncs the file and its folder (records).
- **Seeds.** :func:`parse_seeds` and :func:`check_seed_count` share one bound,
  :data:`MAX_SEEDS`, across every command.

The lowest floor: this module imports no other package of the project.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import socket
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from harness.commands import UsageError, git_commit
from harness.userfiles import UserFileError, read_json

#: Most seeds one command runs (each seed is one run per controller, or one training).
MAX_SEEDS = 10_000
#: Largest seed value: NumPy and PyTorch take seeds up to 2**32 - 1.
MAX_SEED_VALUE = 2**32 - 1
#: The lock file every writer holds in its output folder.
LOCK_NAME = ".writer.lock"
#: Seconds to wait for the workers of a dead lock holder to end (they poll twice a second).
ORPHAN_WAIT = 5.0
#: Suffix of the temporary file of an atomic write (left only by a killed process).
PARTIAL = ".partial"


# ---- seeds ------------------------------------------------------------------------------


def check_seed_count(count: int, option: str = "--seeds") -> int:
    """``count`` if it is in [1, :data:`MAX_SEEDS`], else a UsageError naming the range."""
    if not 1 <= count <= MAX_SEEDS:
        raise UsageError(f"{option} must be at least 1 and at most {MAX_SEEDS}, got {count}")
    return count


def parse_seeds(text: str, option: str = "--seeds") -> list[int]:
    """Seeds from ``"0-2"``, ``"0,3,7"`` or a mix (``"0-2,9"``), in order, without repeats.

    The number of seeds the ranges name is checked against :data:`MAX_SEEDS` before any
    range is expanded, and repeats are dropped through a set, so the work is linear in the
    number of seeds returned.
    """
    spans = []
    for part in (p.strip() for p in text.split(",")):
        low, dash, high = part.partition("-")
        if not (low.isdigit() and (high.isdigit() or not dash)):
            raise UsageError(f"{option}: {part!r} is not N or N-M (non-negative integers)")
        span = range(int(low), int(high or low) + 1)
        if not span:
            raise UsageError(f"{option}: empty range {part!r}")
        if span[-1] > MAX_SEED_VALUE:
            raise UsageError(f"{option}: seed {span[-1]} is above {MAX_SEED_VALUE}")
        spans.append(span)
    named = sum(len(span) for span in spans)
    if named > MAX_SEEDS:
        raise UsageError(f"{option} {text!r} names {named} seeds; at most {MAX_SEEDS}")
    seen: set[int] = set()
    seeds = []
    for seed in (s for span in spans for s in span):
        if seed not in seen:
            seen.add(seed)
            seeds.append(seed)
    return seeds


# ---- files ------------------------------------------------------------------------------


@contextmanager
def atomic_path(path, durable: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without an exception
    it replaces ``path`` (``os.replace``), else it is removed. ``durable``: fsync the file
    before and its folder after the rename, so the new file survives a power cut."""
    path = Path(path)
    temporary = path.with_name(path.name + PARTIAL)
    try:
        yield temporary
        if durable:
            _fsync(temporary)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    if durable:
        _fsync(path.parent)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path, data: bytes | str, durable: bool = False) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`; returns ``path``."""
    path = Path(path)
    with atomic_path(path, durable) as temporary:
        temporary.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def check_writable_folder(folder, what: str = "output folder") -> None:
    """UsageError unless ``folder`` (or, if it does not exist yet, its nearest existing
    parent) is a folder this process can create files in; probed by creating one, since
    permission bits do not tell (root ignores them, a read-only mount does not)."""
    folder = Path(folder)
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"cannot write to {what} {folder}: {existing} is not a folder")
    probe = existing / f".write-test-{os.getpid()}"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"cannot write to {what} {folder}: {err.strerror}") from None


def command_line(prog: str, argv: Sequence[str]) -> str:
    """The command as typed, rerunnable from the folder it was typed in: ``prog`` (e.g.
    ``python -m scenarios.square``) and the quoted arguments, an absolute path inside the
    current folder written relative to it (so the record holds no machine paths)."""
    cwd = Path.cwd()

    def relative(token: str) -> str:
        option, equals, value = token.rpartition("=") if token.startswith("--") else ("", "", token)
        if os.path.isabs(value) and Path(value).is_relative_to(cwd):
            value = os.path.relpath(value, cwd)
        return option + equals + value

    return " ".join([prog, *(shlex.quote(relative(t)) for t in argv)])


# ---- one writer per folder ----------------------------------------------------------------


class FolderLock:
    """An exclusive ``fcntl.flock`` on ``<folder>/.writer.lock``, naming its holder.

    The file holds ``{"pid", "host", "command"}`` of the process holding the lock; the
    kernel drops the lock when that process ends, however it ends, so a lock left by a
    dead process is free (its stale file is simply taken over). Worker processes forked
    while it is held share it and so never block their parent.
    """

    def __init__(self, folder, command: str):
        self.path = Path(folder) / LOCK_NAME
        self.command = command
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock; UsageError naming the holder if another process has it. A holder
        that has died on this host while its worker processes (which share the lock)
        still end is waited for, up to :data:`ORPHAN_WAIT` s."""
        deadline = time.monotonic() + ORPHAN_WAIT
        while self._fd is None:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                if not _alive_here(holder) and time.monotonic() < deadline:
                    time.sleep(0.1)
                    continue
                raise UsageError(
                    f"{self.path.parent} is being written by another process (pid "
                    f"{holder.get('pid', '?')} on {holder.get('host', '?')}: "
                    f"{holder.get('command', '?')}); wait for it to finish or choose another "
                    "output folder"
                ) from None
            if _same_file(fd, self.path):
                os.ftruncate(fd, 0)
                holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command}
                os.write(fd, (json.dumps(holder) + "\n").encode())
                self._fd = fd
            else:  # the previous holder removed the file between our open and our lock
                os.close(fd)

    def release(self) -> None:
        """Remove the lock file and drop the lock (removal first, so that a process that
        opened the old file finds it gone and opens the new one)."""
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _alive_here(holder: dict) -> bool:
    """False only for a holder of this host whose process no longer exists."""
    if holder.get("host") != socket.gethostname() or not isinstance(holder.get("pid"), int):
        return True
    try:
        os.kill(holder["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read_holder(fd: int) -> dict:
    try:
        holder = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.fstat(fd).st_ino == path.stat().st_ino
    except FileNotFoundError:
        return False


# ---- a folder owned by record ------------------------------------------------------------


class OutputFolder:
    """An output folder written by one tool, owned through its record file.

    Parameters
    ----------
    folder : path
        The output folder (created if missing).
    record : str
        Name of the record file in it (``run.json``, ``suite.json``).
    tool : str
        The tool's name, stored in the record; a record of another tool is not ours.
    patterns : sequence of str
        Glob patterns, relative to the folder, of the files the tool may write: the files
        of the tool's kind that ``--force`` without a record names instead of touching.
    command : str
        The command as typed (:func:`command_line`), stored in the record and the lock.

    Use as a context manager (the lock is held inside it): :meth:`open`, then
    :meth:`claim` the files to be written before writing them and :meth:`save` the record.
    """

    def __init__(self, folder, record: str, tool: str, patterns: Sequence[str], command: str):
        self.folder = Path(folder)
        self.record_path = self.folder / record
        self.tool = tool
        self.patterns = tuple(patterns)
        self.command = command
        self.lock = FolderLock(self.folder, command)
        self.record: dict = {}
        self._created = False

    def __enter__(self) -> OutputFolder:
        if self.folder.exists() and not self.folder.is_dir():
            raise UsageError(f"output {self.folder} exists and is not a folder")
        check_writable_folder(self.folder)
        self._created = not self.folder.exists()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            message = f"cannot write to output folder {self.folder}: {err.strerror}"
            raise UsageError(message) from None
        self.lock.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()
        if self._created and not any(self.folder.iterdir()):
            self.folder.rmdir()  # refused before writing anything: leave no empty folder

    # -- opening ---------------------------------------------------------------------

    def open(self, conditions: dict, force: bool) -> dict | None:
        """Resume, start or (``force``) restart the folder for ``conditions``.

        Returns the previous record when the folder is resumed (same conditions, no
        ``force``), else None. Refuses (UsageError) a non-empty folder without a record
        unless ``force``, and with ``force`` one holding files of the tool's kind that no
        record lists; a record under other conditions unless ``force``, which then removes
        the files that record lists (and nothing else).
        """
        conditions = json.loads(json.dumps(conditions))
        previous = self.read_record()
        if previous is None:
            self._check_unrecorded(force)
        elif previous["conditions"] != conditions and not force:
            raise UsageError(
                f"output {self.folder} holds results under other conditions (differing: "
                f"{', '.join(_differing(previous['conditions'], conditions))}); choose another "
                "--output or pass --force to replace them"
            )
        elif force:
            self.remove_owned(previous)
            previous = None
        self.record = {
            "tool": self.tool,
            "command": self.command,
            "git_commit": git_commit(),
            "conditions": conditions,
            "files": sorted(previous["files"]) if previous else [],
        }
        return previous

    def read_record(self) -> dict | None:
        """The folder's record if it is one of this tool's, else None."""
        try:
            record = read_json(self.record_path)
        except (OSError, UserFileError, ValueError):
            return None
        if not (
            isinstance(record, dict)
            and record.get("tool") == self.tool
            and isinstance(record.get("files"), list)
            and isinstance(record.get("conditions"), dict)
        ):
            return None
        return record

    def _check_unrecorded(self, force: bool) -> None:
        contents = [p for p in self.folder.iterdir() if p.name != LOCK_NAME]
        if not contents:
            return
        name = self.record_path.name
        if not force:
            raise UsageError(
                f"output {self.folder} is not empty and holds no {name} of this tool; choose "
                "another --output, or pass --force to add to it (no file of yours is touched)"
            )
        found = self.matching()
        if found or self.record_path.exists():
            listed = ", ".join([*found[:8], "..."] if len(found) > 8 else found)
            raise UsageError(
                f"output {self.folder} has no {name} of this tool, so it did not write "
                f"{listed or name}; --force replaces only files a record lists: move them "
                "away or choose another --output"
            )

    def matching(self, patterns: Iterable[str] | None = None) -> list[str]:
        """Files in the folder matching ``patterns`` (default the tool's), relative."""
        found = {
            p.relative_to(self.folder).as_posix()
            for pattern in (self.patterns if patterns is None else patterns)
            for p in self.folder.glob(pattern)
            if p.is_file()
        }
        return sorted(found)

    def remove_owned(self, record: dict) -> None:
        """Remove the files ``record`` lists (and the record), then their folders if left
        empty; anything else stays."""
        folders = set()
        for name in record["files"]:
            path = self.folder / name
            if _inside(path, self.folder) and path.is_file():
                path.unlink()
                folders.update(p for p in path.parents if _inside(p, self.folder))
        self.record_path.unlink(missing_ok=True)
        for folder in sorted(folders, key=lambda p: -len(p.parts)):
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()

    # -- writing ---------------------------------------------------------------------

    def owns(self, name: str) -> bool:
        return name in set(self.record["files"])

    def unlisted(self, patterns: Iterable[str] | None = None) -> list[str]:
        """Files matching ``patterns`` (default the tool's) that the record does not list."""
        owned = set(self.record["files"])
        return [name for name in self.matching(patterns) if name not in owned]

    def claim(self, names: Iterable[str]) -> None:
        """Add ``names`` (relative paths) to the record before writing them and save it;
        UsageError naming any that exists without being listed (the user's file)."""
        owned = set(self.record["files"])
        new = [n for n in dict.fromkeys(names) if n not in owned]
        theirs = [n for n in new if (self.folder / n).exists()]
        if theirs:
            listed = ", ".join([*theirs[:8], "..."] if len(theirs) > 8 else theirs)
            raise UsageError(
                f"output {self.folder} holds {listed}, which its {self.record_path.name} does "
                "not list (this tool did not write them); move them away or choose another "
                "--output"
            )
        if new:
            self.record["files"] = sorted(owned.union(new))
        self.save()

    def claim_written(self, names: Iterable[str]) -> None:
        """Add ``names`` (relative paths this command has just written) to the record and
        save it."""
        self.record["files"] = sorted(set(self.record["files"]).union(names))
        self.save()

    def save(self, **extra) -> None:
        """Write the record (with ``extra`` fields) atomically and durably."""
        self.record.update(extra)
        text = json.dumps(self.record, indent=1) + "\n"
        write_atomic(self.record_path, text, durable=True)


def _differing(old: dict, new: dict) -> list[str]:
    return sorted(k for k in {**old, **new} if old.get(k) != new.get(k))


def _inside(path: Path, folder: Path) -> bool:
    return path != folder and path.resolve().is_relative_to(folder.resolve())
