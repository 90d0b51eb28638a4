"""What the command lines of ``learning/`` and ``scenarios/`` share.

One usage error (reported in one line with exit status 2, never a traceback), one
provenance record (the git commit a result was computed at) and one way to stop: ``kill``
(SIGTERM) is taken as Ctrl-C (:func:`interruptible`). Output folders are
:mod:`harness.store`'s.
"""

from __future__ import annotations

import functools
import multiprocessing
import signal
import subprocess
import threading
from pathlib import Path

#: The repository the code runs from (git is asked about this tree, whatever the cwd).
ROOT = Path(__file__).resolve().parents[1]


class UsageError(ValueError):
    """A mistake in the command line or its inputs: reported in one line, exit status 2."""


def git_commit() -> str:
    """Full hash of HEAD, with ``-dirty`` if tracked files differ from it, or ``"unknown"``
    outside a git checkout."""
    try:
        head, dirty = (
            subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout
            for cmd in (["git", "rev-parse", "HEAD"], ["git", "status", "--porcelain", "-uno"])
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.strip() + ("-dirty" if dirty.strip() else "")


def interruptible(main):
    """Decorate a command's ``main`` so that SIGTERM (``kill PID``) raises
    KeyboardInterrupt, as Ctrl-C does: the command keeps what it finished (a training saves
    its checkpoint, the suite its cached runs) and exits with its interrupted status (130).
    This matters for a job started in the background by a script, where the shell has
    Ctrl-C ignored and ``kill`` is the only way to stop it. The previous handler is
    restored on return. ``main`` runs as it is outside the main thread (where Python cannot
    set handlers) and in a child process, such as a sweep's worker: there SIGTERM is how
    the parent's pool ends it (``Pool.terminate``), and a worker that took it as Ctrl-C
    would save, return and keep the pool waiting for it."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        child = multiprocessing.parent_process() is not None
        if child or threading.current_thread() is not threading.main_thread():
            return main(*args, **kwargs)
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            return main(*args, **kwargs)
        finally:
            signal.signal(signal.SIGTERM, previous)

    return wrapped


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")
