"""Checkpoint integrity and trust: what a checkpoint's ``manifest.json`` vouches for.

Loading a checkpoint runs code: stable-baselines3 unpickles parts of ``model.zip``. So a
checkpoint is loaded only when its ``manifest.json`` holds an ``integrity`` record that
matches its files::

    "integrity": {
      "sha256": {"model.zip": "<64 hex>", "config.yaml": "<64 hex>"},
      "observation": {"layout": ..., "preview_times": [...], ..., "size": 13}
    }

``sha256`` is the SHA-256 of each file's bytes (what ``sha256sum`` prints); ``observation``
is the observation layout of ``config.yaml`` with its size (entries), compared entry by
entry (an entry the record lacks is a field added later, whose default keeps the layout).
A hash catches any edit, including one that keeps the observation size (``preview_times``
2 s -> 4 s), which SB3's own space check cannot see. :func:`verify` refuses a missing
manifest, a missing record and any mismatch with :class:`CheckpointError`.

Integrity is not trust: whoever crafts a zip can write a matching manifest. A checkpoint
from outside the shipped agents (``learning/agents/``) therefore prints
:data:`TRUST_NOTICE` once per load unless the caller trusts it (``trust=True``, ``--trust``
or the environment variable ``SSMR_TRUST_CHECKPOINTS=1``).

Command line::

    python -m learning.integrity verify DIR [DIR ...]   # check the records, exit 1 on a mismatch
    python -m learning.integrity record DIR [DIR ...]   # (re)write the records of files you trust

``record`` adds the record to ``DIR/manifest.json`` (creating a minimal manifest if there is
none); it is how a checkpoint edited on purpose, or copied without its manifest, is trusted
again.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from harness.store import sha256_file, write_atomic
from learning.config import ABLATION_DIR, AGENT_DIR, ConfigError, load_env_config, to_dict

#: Environment variable that, set to ``1``, silences the trust notice in every tool.
TRUST_ENV = "SSMR_TRUST_CHECKPOINTS"
TRUST_NOTICE = (
    "notice: loading checkpoint {path} from outside the shipped agents; checkpoints are code "
    f"(pickles), load only ones from trusted sources (silence: --trust or {TRUST_ENV}=1)"
)


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, unverified or does not match its config."""


def observation_record(config_path) -> dict:
    """The observation layout of a run config with its ``size``; CheckpointError if bad."""
    try:
        observation = load_env_config(config_path).observation
    except ConfigError as error:
        raise CheckpointError(f"bad config {config_path}: {error}") from None
    return {**to_dict(observation), "size": observation.size}


def integrity_record(model_path, config_path) -> dict:
    """The ``integrity`` entry of a manifest for these two files (module docstring)."""
    model_path, config_path = Path(model_path), Path(config_path)
    hashes = {model_path.name: sha256_file(model_path), "config.yaml": sha256_file(config_path)}
    return {
        "sha256": hashes,
        "observation": observation_record(config_path),
    }


def read_manifest(folder) -> dict:
    """``folder/manifest.json`` as a dict; CheckpointError (saying how to record one) if absent."""
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {folder} has no manifest.json, so its files cannot be verified; "
            f"if you trust them, record their hashes: python -m learning.integrity record {folder}"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"cannot read {path}: {error}") from None
    if not isinstance(manifest, dict):
        raise CheckpointError(f"{path} is not a manifest (expected a JSON object)")
    return manifest


def verify(model_path, config_path) -> dict:
    """Check both files against the ``integrity`` record of the manifest beside them.

    Returns the manifest. Raises CheckpointError naming the file that differs, or saying
    how to record the hashes when the manifest or its record is missing.
    """
    model_path, config_path = Path(model_path), Path(config_path)
    folder = model_path.parent
    manifest = read_manifest(folder)
    record = manifest.get("integrity")
    hint = f"python -m learning.integrity record {folder}"
    if not isinstance(record, dict) or not isinstance(record.get("sha256"), dict):
        raise CheckpointError(
            f"{folder / 'manifest.json'} records no file hashes; if you trust the files, "
            f"record them: {hint}"
        )
    for path in (model_path, config_path):
        expected = record["sha256"].get(path.name)
        if expected is None:
            raise CheckpointError(f"{folder / 'manifest.json'} records no hash of {path.name}")
        if sha256_file(path) != expected:
            raise CheckpointError(
                f"{path} was changed after training: its sha256 differs from the one in "
                f"manifest.json; restore the file, or if the change is yours and trusted: {hint}"
            )
    if not _same_layout(record.get("observation"), observation_record(config_path)):
        raise CheckpointError(
            f"{folder / 'manifest.json'}: the observation layout it records differs from "
            f"{config_path}'s; if you trust the files: {hint}"
        )
    return manifest


def _same_layout(recorded, current: dict) -> bool:
    """The recorded layout's entries (``size`` among them) equal the config's; entries the
    record lacks are fields added to ObservationConfig later, whose defaults keep the old
    observation."""
    return (
        isinstance(recorded, dict)
        and "size" in recorded
        and all(current.get(key) == value for key, value in recorded.items())
    )


def is_shipped(path) -> bool:
    """True if ``path`` (symlinks resolved) lies inside the shipped agents' or ablations'
    folder."""
    resolved = Path(path).resolve()
    return any(resolved.is_relative_to(d.resolve()) for d in (AGENT_DIR, ABLATION_DIR))


def trusted(trust: bool = False) -> bool:
    """``trust``, or ``SSMR_TRUST_CHECKPOINTS=1`` in the environment (trust every checkpoint)."""
    return trust or os.environ.get(TRUST_ENV, "") == "1"


def notify_untrusted(path, trust: bool = False) -> None:
    """Print :data:`TRUST_NOTICE` to stderr for a checkpoint outside the shipped agents."""
    if not is_shipped(path) and not trusted(trust):
        print(TRUST_NOTICE.format(path=path), file=sys.stderr)


def record(folder) -> Path:
    """Write the integrity record of ``folder``'s model.zip and config.yaml into its manifest
    (keeping the manifest's other entries); returns the manifest's path."""
    folder = Path(folder)
    path = folder / "manifest.json"
    manifest = read_manifest(folder) if path.is_file() else {}
    for name in ("model.zip", "config.yaml"):
        if not (folder / name).is_file():
            raise CheckpointError(f"cannot record {folder}: missing {name}")
    manifest["integrity"] = integrity_record(folder / "model.zip", folder / "config.yaml")
    return write_atomic(path, json.dumps(manifest, indent=2) + "\n")


def main(argv=None) -> int:
    """``verify`` or ``record`` each folder; prints one line per folder; exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.integrity",
        description="Verify or record the sha256 of checkpoints' model.zip and config.yaml.",
    )
    parser.add_argument("action", choices=("verify", "record"))
    parser.add_argument("folders", nargs="+", type=Path, help="checkpoint folders")
    args = parser.parse_args(argv)
    status = 0
    for folder in args.folders:
        try:
            if args.action == "record":
                print(f"recorded {record(folder)}")
            else:
                verify(folder / "model.zip", folder / "config.yaml")
                print(f"ok {folder}")
        except (CheckpointError, OSError) as error:
            print(f"error: {error}", file=sys.stderr)
            status = 1
    return status
