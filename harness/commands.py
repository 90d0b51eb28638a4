"""What the command lines of ``learning/`` and ``scenarios/`` share.

One usage error (reported in one line with exit status 2, never a traceback) and one
provenance record (the git commit a result was computed at). Output folders are
:mod:`harness.store`'s.
"""

from __future__ import annotations

import subprocess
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
