"""What a training run owns: the files it may replace or remove, and the folder it resumes from.

A run writes two folders (see :mod:`learning.train`):

- ``--out``: :data:`RUN_FILES` only. ``--force`` replaces these, and only when a
  ``manifest.json`` of a training run shows this tool wrote them; every other file in the
  folder is left as it is. The model is replaced by ``os.replace`` of a complete file, so
  the previous agent stays in place until a better one exists.
- the working folder: :data:`WORK_FILES` and the marker :data:`MARKER`, which names the
  resolved ``--out`` it serves and the run's id. Its default,
  ``train_runs/work/<out name>-<key>``, is keyed to the full resolved ``--out`` path
  (:func:`run_key`), so ``a/run`` and ``b/run`` never share one; a marker naming another
  output, or a non-empty folder without one, is refused.

``--resume DIR`` loads pickles (``last.zip``, ``replay_buffer.pkl``) only from the working
folder whose marker names ``DIR`` and the manifest's ``run_id``, and only if each file's
sha256 is the one the run recorded in ``manifest.json`` (:func:`check_resumable`). The
manifest stores the working folder relative to ``--out`` (:func:`workdir_of` resolves it).

One writer per run: :func:`hold_output` takes the ``--out`` folder's
:class:`harness.store.FolderLock` before anything in it is changed, and a second training
(or sweep worker, or tuner trial) into the same folder is refused, naming the first.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import uuid
from pathlib import Path

from harness.commands import UsageError
from harness.store import LOCK_NAME, FolderLock, check_writable_folder, write_atomic
from harness.userfiles import read_json, sha256_file

#: What the run writes to ``--out``.
RUN_FILES = ("model.zip", "config.yaml", "manifest.json", "evaluations.csv")
#: A new best model while it is being written; renamed to model.zip once complete.
STAGED_MODEL = "model.zip.partial"
#: What the run writes to its working folder, besides the marker.
WORK_FILES = ("last.zip", "replay_buffer.pkl", "progress.log", "tb")
#: The pickles ``--resume`` loads from the working folder (sha256 in the manifest).
RESUME_FILES = ("last.zip", "replay_buffer.pkl")
#: The working folder's marker: ``{"out": resolved --out, "run_id": hex}``.
MARKER = "ssmr-run.json"


def run_key(out) -> str:
    """First 12 hex digits of the sha256 of the resolved output path."""
    return hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:12]


def default_workdir(out) -> Path:
    """``train_runs/work/<out name>-<run_key(out)>``."""
    return Path("train_runs") / "work" / f"{Path(out).name}-{run_key(out)}"


def is_run_manifest(path) -> bool:
    """True if ``path`` is a manifest written by ``python -m learning.train``."""
    try:
        manifest = read_json(path)
    except ValueError:
        return False
    return isinstance(manifest, dict) and {"agent", "commands"} <= set(manifest)


_HELD: dict[str, FolderLock] = {}  # the --out folders this process trains into


def hold_output(out) -> None:
    """Take the lock of the output folder ``out`` for this process (once; it is kept until
    :func:`release_output`); UsageError naming the process that holds it."""
    out = Path(out)
    key = str(out.resolve())
    if key in _HELD:
        return
    if out.exists() and not out.is_dir():
        raise UsageError(f"output {out} exists and is not a folder")
    check_writable_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(out, " ".join(sys.argv) or "learning.train")
    lock.acquire()
    _HELD[key] = lock


def release_output(out) -> None:
    """Drop the lock :func:`hold_output` took on ``out`` (nothing if it holds none)."""
    lock = _HELD.pop(str(Path(out).resolve()), None)
    if lock is not None:
        lock.release()


def claim_output(out, force: bool) -> Path:
    """Take ``--out`` (:func:`hold_output`) and prepare it for a new run; UsageError if it
    holds files that are not ours.

    A non-empty folder needs ``force``. Then the :data:`RUN_FILES` in it must come with a
    training manifest; the previous run's ``evaluations.csv`` and any half-written file are
    removed, its model, config and manifest stay until the new run replaces them, and the
    user's other files are never touched.
    """
    out = Path(out)
    existed = out.exists()
    hold_output(out)
    try:
        _clear_previous_run(out, force)
    except UsageError:
        release_output(out)
        if not existed:
            out.rmdir()
        raise
    return out


def _clear_previous_run(out: Path, force: bool) -> None:
    if any(p.name != LOCK_NAME for p in out.iterdir()):
        if not force:
            raise UsageError(
                f"output {out} is not empty; pass --force to replace the training run in it "
                "(only the files this tool wrote are replaced)"
            )
        ours = sorted(name for name in RUN_FILES if (out / name).exists())
        if ours and not is_run_manifest(out / "manifest.json"):
            raise UsageError(
                f"output {out} holds {', '.join(ours)} but no manifest.json of a training run, "
                "so this tool did not write them; move them away or choose another --out"
            )
        for name in ("evaluations.csv", *(f"{name}.partial" for name in RUN_FILES)):
            (out / name).unlink(missing_ok=True)


def read_marker(workdir) -> dict | None:
    """The working folder's marker, or None if it has none (or an unreadable one)."""
    try:
        marker = read_json(Path(workdir) / MARKER)
    except ValueError:
        return None
    return marker if isinstance(marker, dict) and {"out", "run_id"} <= set(marker) else None


def claim_workdir(workdir, out) -> str:
    """Clear (of our files only) or create the working folder of a new run for ``out``;
    writes its marker and returns the new run id."""
    workdir, resolved = Path(workdir), str(Path(out).resolve())
    if workdir.is_dir() and any(workdir.iterdir()):
        marker = read_marker(workdir)
        if marker is None:
            raise UsageError(
                f"working folder {workdir} holds files this tool did not write "
                f"(no {MARKER}); choose another --workdir"
            )
        if marker["out"] != resolved:
            raise UsageError(
                f"working folder {workdir} belongs to the run in {marker['out']}; "
                "choose another --workdir"
            )
        for name in WORK_FILES:
            path = workdir / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
    workdir.mkdir(parents=True, exist_ok=True)
    run_id = uuid.uuid4().hex
    write_atomic(workdir / MARKER, json.dumps({"out": resolved, "run_id": run_id}) + "\n")
    return run_id


def relative_workdir(workdir, out) -> str:
    """The working folder as the manifest stores it: relative to the output folder."""
    return os.path.relpath(Path(workdir).resolve(), Path(out).resolve())


def workdir_of(out, manifest: dict) -> Path | None:
    """The working folder the manifest of the run in ``out`` names (resolved against
    ``out``, not the current folder), or None if it names none."""
    relative = manifest.get("workdir")
    return Path(out) / relative if isinstance(relative, str) and relative else None


def resume_hashes(workdir, names=RESUME_FILES) -> dict[str, str]:
    """sha256 of each of ``names`` present in the working folder."""
    return {name: sha256_file(workdir / name) for name in names if (Path(workdir) / name).is_file()}


def check_resumable(out, workdir, manifest: dict) -> None:
    """Take ``out`` (:func:`hold_output`); UsageError unless ``workdir`` is the working
    folder of the run in ``out`` (marker names the resolved ``out`` and
    ``manifest["run_id"]``) and every pickle in it has the sha256 recorded in
    ``manifest["resume_files"]``."""
    hold_output(out)
    try:
        _check_resumable(Path(out), Path(workdir), manifest)
    except UsageError:
        release_output(out)
        raise


def _check_resumable(out: Path, workdir: Path, manifest: dict) -> None:
    marker = read_marker(workdir)
    if marker is None:
        raise UsageError(
            f"cannot resume {out}: {workdir} is not a working folder of this tool (no {MARKER})"
        )
    if marker["out"] != str(out.resolve()) or marker["run_id"] != manifest.get("run_id"):
        raise UsageError(
            f"cannot resume {out}: working folder {workdir} belongs to another run "
            f"(of {marker['out']})"
        )
    if not (workdir / "last.zip").is_file():
        raise UsageError(f"cannot resume {out}: no last checkpoint {workdir / 'last.zip'}")
    recorded = manifest.get("resume_files") or {}
    for name, digest in resume_hashes(workdir).items():
        if recorded.get(name) != digest:
            raise UsageError(
                f"cannot resume {out}: {workdir / name} is not the file this run saved "
                "(its sha256 differs from manifest.json)"
            )
