"""Checkpoint integrity and trust: what a checkpoint's ``manifest.json`` vouches for.

Loading a checkpoint runs code: stable-baselines3 unpickles parts of ``model.zip``. So a
checkpoint is loaded only when its ``manifest.json`` holds an ``integrity`` record that
matches its files::

    "integrity": {
      "sha256": {"model.zip": "<64 hex>", "config.yaml": "<64 hex>",
                 "policy.onnx": "<64 hex>", "policy.json": "<64 hex>"},
      "observation": {"layout": ..., "preview_times": [...], ..., "size": 13}
    }

``sha256`` is the SHA-256 of each file's bytes (what ``sha256sum`` prints), for the
checkpoint (:data:`CHECKPOINT_FILES`, checked by :func:`verify` before every load) and for
its ONNX export (:data:`EXPORT_FILES`, recorded by ``learning.export`` and checked by
:func:`verify_export` before ``--runtime onnx`` reads them; a manifest that predates these
two hashes gets the command that re-exports). Files are hashed by
:func:`harness.userfiles.sha256_file` (regular files only, at most
:data:`harness.userfiles.HASH_LIMIT` bytes) and manifests read by
:func:`harness.userfiles.read_json`. ``observation``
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
none), with the export's hashes if ``DIR`` holds one; it is how a checkpoint edited on
purpose, or copied without its manifest, is trusted again. ``verify`` checks the export too
where the manifest records it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from harness import userfiles
from harness.store import write_atomic
from harness.userfiles import clip
from learning.config import ABLATION_DIR, AGENT_DIR, ConfigError, load_env_config, to_dict

#: Environment variable that, set to ``1``, silences the trust notice in every tool.
TRUST_ENV = "SSMR_TRUST_CHECKPOINTS"
#: The option, spelled the same in every command that loads checkpoints, and its help.
TRUST_OPTION = "--trust"
TRUST_HELP = (
    "no notice for a checkpoint from outside the shipped agents (checkpoints are code: load "
    f"only ones from trusted sources; {TRUST_ENV}=1 does the same for every command)"
)
TRUST_NOTICE = (
    "notice: loading checkpoint {path} from outside the shipped agents; checkpoints are code "
    f"(pickles), load only ones from trusted sources (silence: {TRUST_OPTION} or "
    f"{TRUST_ENV}=1)"
)
#: The files of a checkpoint that every load reads, and those of its ONNX export.
CHECKPOINT_FILES = ("model.zip", "config.yaml")
EXPORT_FILES = ("policy.onnx", "policy.json")
_HEX = re.compile(r"[0-9a-f]{64}")


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, unverified or does not match its config."""


def sha256_file(path) -> str:
    """Hex SHA-256 of a regular file's bytes (as ``sha256sum`` prints it); CheckpointError
    for anything else or a file over :data:`harness.userfiles.HASH_LIMIT` bytes."""
    return userfiles.sha256_file(path, error=CheckpointError)


def observation_record(config_path) -> dict:
    """The observation layout of a run config with its ``size``; CheckpointError if bad."""
    try:
        observation = load_env_config(config_path).observation
    except ConfigError as error:
        raise CheckpointError(f"bad config {config_path}: {error}") from None
    return {**to_dict(observation), "size": observation.size}


def integrity_record(model_path, config_path) -> dict:
    """The ``integrity`` entry of a manifest for these two files (module docstring), with
    the hashes of the export beside them if there is one."""
    model_path, config_path = Path(model_path), Path(config_path)
    hashes = {model_path.name: sha256_file(model_path), "config.yaml": sha256_file(config_path)}
    exports = [model_path.parent / name for name in EXPORT_FILES]
    if all(path.is_file() for path in exports):
        hashes.update((path.name, sha256_file(path)) for path in exports)
    return {
        "sha256": hashes,
        "observation": observation_record(config_path),
    }


def read_manifest(folder) -> dict:
    """``folder/manifest.json`` as a dict; CheckpointError (saying how to record one) if absent."""
    path = Path(folder) / "manifest.json"
    if not path.exists():
        raise CheckpointError(
            f"checkpoint {folder} has no manifest.json, so its files cannot be verified; "
            f"if you trust them, record their hashes: python -m learning.integrity record {folder}"
        )
    manifest = userfiles.read_json(path, error=CheckpointError)
    if not isinstance(manifest, dict):
        raise CheckpointError(f"{path} is not a manifest (expected a JSON object)")
    return manifest


def recorded_hashes(folder, manifest: dict) -> dict[str, str]:
    """The ``integrity.sha256`` mapping of ``folder``'s manifest, its types checked;
    CheckpointError (saying how to record one) if absent or malformed."""
    record = manifest.get("integrity")
    where = Path(folder) / "manifest.json"
    if not isinstance(record, dict) or not isinstance(record.get("sha256"), dict):
        raise CheckpointError(
            f"{where} records no file hashes; if you trust the files, record them: "
            f"python -m learning.integrity record {folder}"
        )
    for name, digest in record["sha256"].items():
        if not isinstance(digest, str) or not _HEX.fullmatch(digest):
            raise CheckpointError(
                f"{where}: integrity.sha256.{clip(name)}: expected 64 hexadecimal digits, "
                f"got {clip(digest)}"
            )
    return record["sha256"]


def _check_hash(path: Path, hashes: dict, missing: str, changed: str) -> None:
    """``path`` against ``hashes[path.name]``: CheckpointError(``missing``) if the manifest
    records no hash of it, CheckpointError(``changed``) if its bytes hash otherwise."""
    if path.name not in hashes:
        raise CheckpointError(missing)
    if sha256_file(path) != hashes[path.name]:
        raise CheckpointError(changed)


def verify(model_path, config_path) -> dict:
    """Check both files against the ``integrity`` record of the manifest beside them.

    Returns the manifest. Raises CheckpointError naming the file that differs, or saying
    how to record the hashes when the manifest or its record is missing.
    """
    model_path, config_path = Path(model_path), Path(config_path)
    folder = model_path.parent
    manifest = read_manifest(folder)
    hashes = recorded_hashes(folder, manifest)
    hint = f"python -m learning.integrity record {folder}"
    for path in (model_path, config_path):
        _check_hash(
            path,
            hashes,
            f"{folder / 'manifest.json'} records no hash of {path.name}",
            f"{path} was changed after training: its sha256 differs from the one in "
            f"manifest.json; restore the file, or if the change is yours and trusted: {hint}",
        )
    if not _same_layout(manifest["integrity"].get("observation"), observation_record(config_path)):
        raise CheckpointError(
            f"{folder / 'manifest.json'}: the observation layout it records differs from "
            f"{config_path}'s; if you trust the files: {hint}"
        )
    return manifest


def verify_export(folder, remedy: str) -> None:
    """Check ``folder``'s ``policy.onnx`` and ``policy.json`` against its manifest's hashes
    (recorded by ``learning.export``); CheckpointError ending in ``remedy`` (the command
    that re-exports) if a hash is missing or differs."""
    folder = Path(folder)
    hashes = recorded_hashes(folder, read_manifest(folder))
    for name in EXPORT_FILES:
        _check_hash(
            folder / name,
            hashes,
            f"{folder / 'manifest.json'} records no hash of {name} (exported before exports "
            f"were recorded, or copied in); {remedy}",
            f"{folder / name} differs from the export manifest.json records (edited, or copied "
            f"from another checkpoint); {remedy}",
        )


def record_export(folder) -> Path:
    """Add the hashes of ``folder``'s fresh export to the manifest's integrity record (which
    must exist: the checkpoint was verified to be exported); returns the manifest's path."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    hashes = recorded_hashes(folder, manifest)
    hashes.update((name, sha256_file(folder / name)) for name in EXPORT_FILES)
    return write_atomic(folder / "manifest.json", json.dumps(manifest, indent=2) + "\n")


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
    manifest = read_manifest(folder) if path.exists() else {}
    for name in CHECKPOINT_FILES:
        if not (folder / name).is_file():
            raise CheckpointError(f"cannot record {folder}: missing {name}")
    manifest["integrity"] = integrity_record(folder / "model.zip", folder / "config.yaml")
    return write_atomic(path, json.dumps(manifest, indent=2) + "\n")


def main(argv=None) -> int:
    """``verify`` or ``record`` each folder; prints one line per folder; exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.integrity",
        description="Verify or record the sha256 of checkpoints' model.zip and config.yaml "
        "(and of their ONNX export, policy.onnx and policy.json, where there is one).",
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
                manifest = read_manifest(folder)
                if "policy.onnx" in recorded_hashes(folder, manifest):
                    agent = manifest.get("agent", "NAME")
                    remedy = f"python -m learning.export --agent {agent} --checkpoint {folder}"
                    verify_export(folder, f"re-export it: {remedy}")
                print(f"ok {folder}")
        except (CheckpointError, OSError) as error:
            print(f"error: {error}", file=sys.stderr)
            status = 1
    return status
