"""``python -m scenarios.ablation``: why the robust agents track as they do (issue 11).

    python -m scenarios.ablation --seeds 5 --out docs/ablations.md

Each ablation sets checkpoints that differ in one thing against each other, on the nominal
lemniscate and square and on the memory test (slippery uneven ground from t = 0, true b1
and b2 at +25 %), the suite's own variants (:mod:`scenarios.suite_plan`):

- ``privileged_critic``: TD3 with a critic that reads the true state, the ground's slip and
  the true model, against the shipped TD3 (same actor inputs);
- ``distribution``: each agent trained on the paper's flat distribution (``<agent>_flat``)
  against the same agent trained on the randomized one (``<agent>``, seed 0).

The ablation checkpoints live in ``learning/ablations/<name>/`` (trained by the commands in
their manifests, one training seed each); the others are the shipped agents.
``learning/configs/ablation/`` also holds the window (8 and 32 steps) and observation-layout
ablations' configs, not trained yet: an arm is added here once its checkpoint ships. Cells are the
mean over evaluation seeds; ``wall`` is the training wall time from the manifest. Runs go
through :func:`scenarios.experiment.run_one` on ``--workers`` processes, so they are the
suite's runs exactly.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import registry
from learning.integrity import ABLATION_DIR, AGENT_DIR
from sim.backends import LocalBackend
from sim.commands import UsageError, git_commit

#: (condition label, suite test, variant name) of every column pair of the tables.
CONDITIONS = (
    ("nominal lemniscate", "lemniscate", "nominal"),
    ("nominal square", "square", "nominal"),
    ("memory lemniscate", "memory", "lemniscate"),
    ("memory square", "memory", "square"),
)


TITLE = "# Ablations of the robust agents (issue 11)"


@dataclass(frozen=True)
class Arm:
    """One checkpoint of an ablation: its row label and its folder (relative to the repo)."""

    label: str
    folder: str


def _shipped(name: str) -> str:
    return str((AGENT_DIR / name).relative_to(AGENT_DIR.parent.parent))


def _ablation(name: str) -> str:
    return str((ABLATION_DIR / name).relative_to(ABLATION_DIR.parent.parent))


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
}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.ablation",
        description="Run issue 11's ablations (privileged critic, training distribution) on "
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
        "--force", action="store_true", help="replace an --out file this tool did not write"
    )
    args = parser.parse_args(argv)
    if not 1 <= args.seeds <= 100:
        raise UsageError(f"--seeds must be in 1..100, got {args.seeds}")
    chosen = [a.strip() for a in args.ablations.split(",") if a.strip()]
    unknown = [a for a in chosen if a not in ABLATIONS]
    if unknown or not chosen:
        raise UsageError(f"unknown ablation(s) {unknown}; ablations: {', '.join(ABLATIONS)}")
    args.ablations = chosen
    if args.out is not None and args.out.exists() and not args.force:
        first = args.out.read_text(errors="replace").split("\n", 1)[0]
        if first != TITLE:
            raise UsageError(f"{args.out} exists and was not written by this tool (--force)")
    return args


def run_arm(task: tuple[str, int]) -> tuple[str, dict]:
    """Worker: one checkpoint over every condition for one seed; (folder, {condition: row})."""
    import torch

    from learning.controller import LearnedController
    from scenarios.experiment import run_one
    from scenarios.suite_plan import build_tests

    torch.set_num_threads(1)
    folder, seed = task
    controller = LearnedController.from_checkpoint(AGENT_DIR.parent.parent / folder)
    tests = build_tests(quick=False)
    rows = {}
    for label, test, variant in CONDITIONS:
        (chosen,) = [v for v in tests[test] if v.name == variant]
        rows[label] = run_one(controller, chosen.experiment(seed), seed)[0]
    return folder, rows


def collect(folders: list[str], seeds: int, workers: int) -> dict[str, dict[str, list[dict]]]:
    """folder -> condition -> metric rows over the seeds."""
    results: dict[str, dict[str, list[dict]]] = {f: {} for f in folders}
    tasks = [(f, s) for f in folders for s in range(seeds)]
    for done, (folder, rows) in enumerate(LocalBackend(workers).map_unordered(run_arm, tasks)):
        for label, row in rows.items():
            results[folder].setdefault(label, []).append(row)
        print(f"\r{done + 1}/{len(tasks)} runs", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return results


def _wall_min(folder: str) -> str:
    manifest = json.loads((AGENT_DIR.parent.parent / folder / "manifest.json").read_text())
    return f"{manifest['wall_time_s'] / 60:.1f}"


def table(arms: tuple[Arm, ...], results: dict) -> str:
    """One ablation as Markdown: pos_rmse (m) per condition, pos_iae (m s) on the memory
    test, and the training wall time."""
    header = [f"{label} pos_rmse" for label, _, _ in CONDITIONS]
    header += [f"{label} pos_iae" for label, test, _ in CONDITIONS if test == "memory"]
    lines = [
        f"| checkpoint | {' | '.join(header)} | training wall (min) |",
        "|---" * (len(header) + 2) + "|",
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
        lines.append(f"| {arm.label} | {formatted} | {_wall_min(arm.folder)} |")
    return "\n".join(lines)


def report(chosen: list[str], results: dict, seeds: int, command: str) -> str:
    lines = [
        TITLE,
        "",
        f"Written by `{command}` at git commit `{git_commit()}`. Cells: mean over "
        f"evaluation seeds 0..{seeds - 1}; pos_rmse over t >= 10 s, in m; pos_iae in m s. "
        "One training seed per checkpoint: differences within the spread of "
        "`docs/results.md`'s training-seed table are not evidence either way.",
        "",
    ]
    for name in chosen:
        lines += [f"## {name}", "", table(ABLATIONS[name], results), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        folders = list(dict.fromkeys(arm.folder for n in args.ablations for arm in ABLATIONS[n]))
        missing = [f for f in folders if not (AGENT_DIR.parent.parent / f / "model.zip").is_file()]
        if missing:
            raise UsageError(f"checkpoints not found: {', '.join(missing)} (train them first)")
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results = collect(folders, args.seeds, args.workers)
    command = "python -m scenarios.ablation " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(args.ablations, results, args.seeds, command.strip())
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
