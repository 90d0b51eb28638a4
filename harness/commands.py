"""What the command lines of ``learning/`` and ``scenarios/`` share.

One usage error (reported in one line with exit status 2, never a traceback), one rule for
output folders (an existing non-empty folder is never written into without ``--force``) and
one provenance record (the git commit a result was computed at).
"""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path

#: The repository the code runs from (git is asked about this tree, whatever the cwd).
ROOT = Path(__file__).resolve().parents[1]


class UsageError(ValueError):
    """A mistake in the command line or its inputs: reported in one line, exit status 2."""


def prepare_output(
    output: Path,
    force: bool = False,
    subfolders: Sequence[str] = (),
    refusal: str = "pass --force to write into it",
) -> Path:
    """Create ``output`` and its ``subfolders`` and check that it can be written.

    An existing non-empty folder is refused (UsageError ending in ``refusal``) unless
    ``force``; so are a path that is not a folder and a folder that cannot be written.
    Returns ``output`` as a Path.
    """
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise UsageError(f"output {output} exists and is not a folder")
    if output.exists() and any(output.iterdir()) and not force:
        raise UsageError(f"output {output} is not empty; {refusal}")
    try:
        output.mkdir(parents=True, exist_ok=True)
        for name in subfolders:
            (output / name).mkdir(exist_ok=True)
        probe = output / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"cannot write to output folder {output}: {err.strerror}") from None
    return output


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
