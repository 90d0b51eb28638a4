"""``python -m scenarios.ablation``: why the robust agents track as they do.

    python -m scenarios.ablation --seeds 5 --out docs/ablations.md
    python -m scenarios.ablation --seeds 3 --reuse-suite runs/suite --out docs/ablations.md

Each ablation sets checkpoints that differ in one thing against each other, on the nominal
lemniscate and square and on the memory test (slippery uneven ground from t = 0, true b1
and b2 at +25 %), the suite's own variants (:mod:`scenarios.suite_plan`):

- ``privileged_critic``: TD3 with a critic that reads the true state, the ground's slip and
  the true model, against the shipped TD3 (same actor inputs);
- ``distribution``: each agent trained on the paper's flat distribution (``<agent>_flat``)
  against the same agent trained on the randomized one (``<agent>``, seed 0);
- ``window``: TD3-LSTM with an 8-, 16- (shipped) and 32-step history window (0.8, 1.6 and
  3.2 s at 10 Hz): how much history the off-policy LSTM needs to infer slip;
- ``layout``: TD3 and TD3-LSTM with the paper's 11-entry observation (its eq. 22) against
  the shipped reference-preview layout (both keep the EKF-correction terms);
- the fair fight's three, each on the cheapest MLP/LSTM pair (:data:`FAIR_PAIR`) against
  its ``<agent>_paths`` agent, one change each (``learning/configs/ablation/<agent>_paths_
  <change>.yaml``): ``fair_paths`` trains on lemniscates of the path family only (no
  corners), ``fair_preview`` on the earlier 3-point preview without the error integral and
  rate, ``fair_privileged`` with the critic reading what the actor reads.

An ablation whose checkpoints are only partly trained is run on those it has, and its
section names the others; one with none is refused.

The ablation checkpoints live in ``learning/ablations/<name>/``, trained from
``learning/configs/ablation/<name>.yaml`` (the commands are in their manifests, one
training seed each); the others are the shipped agents. Cells are the mean over evaluation
seeds; the training's wall and CPU time come from its manifest. Runs go through
:func:`scenarios.experiment.run_one` on ``--workers`` processes, so they are the suite's
runs exactly; ``--reuse-suite`` reads the shipped agents' runs from a suite
folder's cache instead of repeating them (:func:`from_suite`).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import registry
from harness.commands import UsageError, git_commit
from harness.executors import LocalBackend
from harness.store import check_seed_count
from harness.userfiles import read_json
from learning.deploy.integrity import ABLATION_DIR, AGENT_DIR
from scenarios.experiment import code_fingerprint
from scenarios.suite import Task, read_cache_entry
from scenarios.suite_plan import build_tests
from scenarios.suite_report import ABLATIONS_TITLE, ABLATIONS_TITLES

#: (condition label, suite test, variant name) of every column pair of the tables.
CONDITIONS = (
    ("nominal lemniscate", "lemniscate", "nominal"),
    ("nominal square", "square", "nominal"),
    ("memory lemniscate", "memory", "lemniscate"),
    ("memory square", "memory", "square"),
)


@dataclass(frozen=True)
class Arm:
    """One checkpoint of an ablation: its row label and its folder (relative to the repo)."""

    label: str
    folder: str


def _shipped(name: str) -> str:
    return str((AGENT_DIR / name).relative_to(AGENT_DIR.parent.parent))


def _ablation(name: str) -> str:
    return str((ABLATION_DIR / name).relative_to(ABLATION_DIR.parent.parent))


#: The MLP/LSTM pair of the fair fight's ablations: the cheapest to train.
FAIR_PAIR = ("ppo", "ppo_lstm")


def _fair(change: str, shipped: str, ablated: str) -> tuple[Arm, ...]:
    """Each agent of :data:`FAIR_PAIR` on many paths (shipped) and with one ``change``."""
    return tuple(
        arm
        for agent in FAIR_PAIR
        for arm in (
            Arm(f"{agent}_paths, {shipped} (shipped)", _shipped(f"{agent}_paths")),
            Arm(f"{agent}_paths, {ablated}", _ablation(f"{agent}_paths_{change}")),
        )
    )


ABLATIONS: dict[str, tuple[Arm, ...]] = {
    "privileged_critic": (
        Arm("td3, critic sees what the actor sees (shipped)", _shipped("td3")),
        Arm("td3, privileged critic", _ablation("td3_privileged")),
    ),
    "distribution": tuple(
        arm
        for agent in registry.AGENTS
        for arm in (
            Arm(f"{agent}, flat-trained", _shipped(f"{agent}_flat")),
            Arm(f"{agent}, randomized", _shipped(agent)),
        )
    ),
    "window": (
        Arm("td3_lstm, 8-step window", _ablation("td3_lstm_window8")),
        Arm("td3_lstm, 16-step window (shipped)", _shipped("td3_lstm")),
        Arm("td3_lstm, 32-step window", _ablation("td3_lstm_window32")),
    ),
    "layout": (
        Arm("td3, preview layout (shipped)", _shipped("td3")),
        Arm("td3, paper's 11-entry layout", _ablation("td3_paper")),
        Arm("td3_lstm, preview layout (shipped)", _shipped("td3_lstm")),
        Arm("td3_lstm, paper's 11-entry layout", _ablation("td3_lstm_paper")),
    ),
    "fair_paths": _fair("lemniscates", "many paths", "lemniscates only"),
    "fair_preview": _fair(
        "preview3", "10-point preview, error integral and rate", "3-point preview, no error tails"
    ),
    "fair_privileged": _fair(
        "no_privileged", "privileged critic", "critic reads what the actor reads"
    ),
}


def trained(folder: str) -> bool:
    """Whether ``folder`` (relative to the repository) holds a checkpoint."""
    return (AGENT_DIR.parent.parent / folder / "model.zip").is_file()


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.ablation",
        description="Run the ablations of the robust agents (privileged critic, training "
        "distribution, LSTM window, observation layout) on "
        "the nominal and memory conditions and write their tables.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--seeds", type=int, default=5, help="evaluation seeds 0..N-1")
    parser.add_argument(
        "--ablations", default=",".join(ABLATIONS), help="comma-separated ablations"
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    parser.add_argument("--out", type=Path, default=None, help="Markdown file to write")
    parser.add_argument(
        "--reuse-suite",
        type=Path,
        default=None,
        metavar="DIR",
        help="read the shipped agents' runs from this suite folder's cache where it holds "
        "them under the current code (e.g. runs/suite); the others are run",
    )
    parser.add_argument(
        "--force", action="store_true", help="replace an --out file this tool did not write"
    )
    args = parser.parse_args(argv)
    check_seed_count(args.seeds)
    chosen = [a.strip() for a in args.ablations.split(",") if a.strip()]
    unknown = [a for a in chosen if a not in ABLATIONS]
    if unknown or not chosen:
        raise UsageError(f"unknown ablation(s) {unknown}; ablations: {', '.join(ABLATIONS)}")
    args.ablations = chosen
    if args.reuse_suite is not None and not (args.reuse_suite / "suite.json").is_file():
        raise UsageError(f"--reuse-suite {args.reuse_suite} holds no suite results (suite.json)")
    if args.out is not None and args.out.exists() and not args.force:
        first = args.out.read_text(errors="replace").split("\n", 1)[0]
        if first not in ABLATIONS_TITLES:
            raise UsageError(f"{args.out} exists and was not written by this tool (--force)")
    return args


def _condition_variants(tests: dict) -> dict:
    """Condition label -> the suite variant it runs."""
    return {
        label: next(v for v in tests[test] if v.name == variant)
        for label, test, variant in CONDITIONS
    }


def run_arm(task: tuple[str, int]) -> tuple[str, dict]:
    """Worker: one checkpoint over every condition for one seed; (folder, {condition: row})."""
    import torch

    from learning.deploy.controller import LearnedController
    from scenarios.experiment import run_one

    torch.set_num_threads(1)
    folder, seed = task
    controller = LearnedController.from_checkpoint(AGENT_DIR.parent.parent / folder)
    variants = _condition_variants(build_tests(quick=False))
    rows = {
        label: run_one(controller, v.experiment(seed), seed)[0] for label, v in variants.items()
    }
    return folder, rows


def from_suite(folder: str, seed: int, suite: Path) -> dict | None:
    """A shipped agent's rows for one seed read from a suite folder's cache (``--reuse-suite``),
    or None unless every condition is cached there under the agent's current code
    fingerprint and the suite ran the same variants (not ``--quick``, no ``--terrain``).
    Those rows are the runs :func:`run_arm` would make: same checkpoint, same
    :func:`scenarios.experiment.run_one`, same seed."""
    path = AGENT_DIR.parent.parent / folder
    if path.parent != AGENT_DIR:
        return None
    settings = read_json(suite / "suite.json")["conditions"]["variants"]
    rows = {}
    for label, variant in _condition_variants(build_tests(quick=False)).items():
        if json.loads(json.dumps(variant.as_dict())) not in settings.get(variant.test, []):
            return None
        key = Task(variant, path.name, seed, save_trace=False).key
        row, fingerprint = read_cache_entry(suite / "cache" / f"{key}.json")
        if row is None or fingerprint != code_fingerprint(path.name):
            return None
        rows[label] = row
    return rows


def collect(
    folders: list[str], seeds: int, workers: int, suite: Path | None = None
) -> dict[str, dict[str, list[dict]]]:
    """folder -> condition -> metric rows over the seeds (from ``suite``'s cache where it
    holds them, see :func:`from_suite`; the others run on ``workers`` processes)."""
    results: dict[str, dict[str, list[dict]]] = {f: {} for f in folders}
    tasks = []
    for task in ((f, s) for f in folders for s in range(seeds)):
        rows = from_suite(*task, suite) if suite is not None else None
        if rows is None:
            tasks.append(task)
        else:
            _add(results, task[0], rows)
    if suite is not None:
        reused = len(folders) * seeds - len(tasks)
        print(f"{reused} runs read from {suite}, {len(tasks)} to run", file=sys.stderr)
    for done, (folder, rows) in enumerate(LocalBackend(workers).map_unordered(run_arm, tasks)):
        _add(results, folder, rows)
        print(f"\r{done + 1}/{len(tasks)} runs", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return results


def _add(results: dict, folder: str, rows: dict) -> None:
    for label, row in rows.items():
        results[folder].setdefault(label, []).append(row)


def _training_minutes(folder: str) -> str:
    """The training's wall and CPU time from its manifest, in min, as two table cells."""
    manifest = json.loads((AGENT_DIR.parent.parent / folder / "manifest.json").read_text())
    return f"{manifest['wall_time_s'] / 60:.1f} | {manifest['cpu_time_s'] / 60:.1f}"


def table(arms: tuple[Arm, ...], results: dict) -> str:
    """One ablation as Markdown: pos_rmse (m) per condition, pos_iae (m s) on the memory
    test, and the training's wall and CPU time (CPU: the cost on one idle core, comparable
    where the wall time was shared with other processes)."""
    header = [f"{label} pos_rmse" for label, _, _ in CONDITIONS]
    header += [f"{label} pos_iae" for label, test, _ in CONDITIONS if test == "memory"]
    lines = [
        f"| checkpoint | {' | '.join(header)} | training wall (min) | training CPU (min) |",
        "|---" * (len(header) + 3) + "|",
    ]
    for arm in arms:
        runs = results[arm.folder]
        cells = [np.mean([r["pos_rmse"] for r in runs[label]]) for label, _, _ in CONDITIONS]
        cells += [
            np.mean([r["pos_iae"] for r in runs[label]])
            for label, test, _ in CONDITIONS
            if test == "memory"
        ]
        formatted = " | ".join(f"{c:.4f}" for c in cells)
        lines.append(f"| {arm.label} | {formatted} | {_training_minutes(arm.folder)} |")
    return "\n".join(lines)


INTRO = (
    "Cells: mean over the evaluation seeds; pos_rmse over t >= 10 s, in m; pos_iae in m s. "
    "One training seed per checkpoint: differences within the spread of `docs/results.md`'s "
    "training-seed table are not evidence either way. Each section names the command and "
    "commit that wrote it: rerunning some ablations into this file keeps the others."
)


def section(name: str, results: dict, seeds: int, command: str) -> str:
    """One ablation's section: its heading, provenance line, table of the trained arms and
    the arms not trained yet."""
    arms = [arm for arm in ABLATIONS[name] if arm.folder in results]
    untrained = [arm.folder for arm in ABLATIONS[name] if arm.folder not in results]
    note = f"\nNot trained yet: {', '.join(f'`{f}`' for f in untrained)}.\n" if untrained else ""
    return (
        f"## {name}\n\nWritten by `{command}` at git commit `{git_commit()}`; evaluation "
        f"seeds 0..{seeds - 1}.\n\n{table(tuple(arms), results)}\n{note}"
    )


def read_sections(text: str) -> dict[str, str]:
    """The sections of a file this tool wrote, by ablation name. A section without its own
    provenance line (from before sections had one) is given the file's."""
    head, *parts = text.split("\n## ")
    provenance = next((line for line in head.splitlines() if line.startswith("Written by")), "")
    sections = {}
    for part in parts:
        name, _, body = part.partition("\n")
        body = body.strip()
        if provenance and "Written by" not in body.split("|", 1)[0]:
            body = f"{provenance}\n\n{body}"
        sections[name.strip()] = f"## {name.strip()}\n\n{body}\n"
    return sections


def report(new: dict[str, str], old: dict[str, str] | None = None) -> str:
    """The file: the new sections, and the old ones not rerun, in :data:`ABLATIONS` order
    (sections of ablations no longer defined last)."""
    sections = {**(old or {}), **new}
    order = [n for n in ABLATIONS if n in sections] + [n for n in sections if n not in ABLATIONS]
    return "\n".join([ABLATIONS_TITLE, "", INTRO, "", *(sections[n] for n in order)])


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        untrained = [n for n in args.ablations if not any(trained(a.folder) for a in ABLATIONS[n])]
        if untrained:
            folders = [a.folder for n in untrained for a in ABLATIONS[n]]
            raise UsageError(
                f"no checkpoint of ablation(s) {', '.join(untrained)} is trained: "
                f"{', '.join(folders)} (train them first)"
            )
        arms = (arm.folder for n in args.ablations for arm in ABLATIONS[n])
        folders = [f for f in dict.fromkeys(arms) if trained(f)]
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results = collect(folders, args.seeds, args.workers, args.reuse_suite)
    command = "python -m scenarios.ablation " + " ".join(argv if argv is not None else sys.argv[1:])
    new = {n: section(n, results, args.seeds, command.strip()) for n in args.ablations}
    if args.out is not None:
        old = args.out.read_text() if args.out.exists() else ""
        kept = read_sections(old) if old.split("\n", 1)[0] in ABLATIONS_TITLES else {}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report(new, kept))
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        print(report(new))
    return 0


if __name__ == "__main__":
    sys.exit(main())
