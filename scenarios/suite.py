"""``python -m scenarios.suite``: every controller over every test of the study, in parallel.

Each run (test variant x controller x seed) is cached as one JSON file under
``<output>/cache/`` as soon as it finishes, so an interrupted suite resumes without redoing
it. The folder's ``suite.json`` records the settings; a folder holding another suite's
results (other settings) is refused. Outputs: ``metrics.csv`` (every run), ``tables/``
(Markdown, CSV and LaTeX per test), ``figures/`` and, with ``--report``, a results report.

``--backend local`` (default) runs on ``--workers`` processes of this machine; ``--backend
ray [--address ADDR]`` runs each as a Ray task (:mod:`sim.backends`). Both write the same
cache files, so a suite started on one resumes on the other.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from tqdm import tqdm

from controllers import registry
from scenarios.suite_plan import Variant, build_tests
from sim.backends import add_backend_arguments, make_backend
from sim.commands import UsageError, git_commit, prepare_output

SUITE_VERSION = 1
_CONTROLLERS: dict = {}  # per worker process: controllers built once, reused across runs


@dataclass(frozen=True)
class Task:
    """One run: a variant, a controller and a seed; ``key`` names its cache file."""

    variant: Variant
    controller: str
    seed: int
    save_trace: bool

    @property
    def key(self) -> str:
        v = self.variant
        return f"{v.test}__{v.name}__{self.controller}__seed{self.seed}"


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.suite",
        description="Run the study's comparison: every registered controller over the "
        "lemniscate, square, mine, terrain-disturbance, parameter and oracle-estimator tests.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--controllers", default=",".join(registry.names()), help="comma-separated controllers"
    )
    parser.add_argument(
        "--tests", default=",".join(build_tests(False)), help="comma-separated tests"
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds 0..N-1 per run (default 5, or 1 with --quick)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="short runs, one seed unless --seeds is given, two beta scales",
    )
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="parallel worker processes"
    )
    add_backend_arguments(parser)
    parser.add_argument(
        "--output",
        type=Path,
        default=Path("runs/suite"),
        help="results folder (resumed if it holds this suite's cache)",
    )
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="also write the results report (Markdown) here, with its "
        "figures beside it in figures/",
    )
    args = parser.parse_args(argv)
    if args.seeds is None:
        args.seeds = 1 if args.quick else 5
    return args


def plan(args) -> tuple[list[Task], dict]:
    """The tasks to run and the settings that identify this suite."""
    tests = build_tests(args.quick)
    chosen = [t.strip() for t in args.tests.split(",") if t.strip()]
    unknown = [t for t in chosen if t not in tests]
    if unknown or not chosen:
        raise UsageError(f"unknown test(s) {unknown}; tests: {', '.join(tests)}")
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names:
        raise UsageError("--controllers needs at least one name")
    for name in names:
        try:
            registry.check(name)
        except registry.UnknownControllerError as err:
            raise UsageError(str(err)) from None
    if args.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    tasks = [
        Task(variant, name, seed, save_trace=(seed == 0))
        for test in chosen
        for variant in tests[test]
        for name in names
        for seed in range(args.seeds)
    ]
    settings = {
        "suite_version": SUITE_VERSION,
        "quick": args.quick,
        "variants": {t: [v.as_dict() for v in tests[t]] for t in tests},
    }
    return tasks, settings


def prepare_suite_output(out: Path, settings: dict) -> None:
    """Create or resume ``out``; refuse a folder that holds anything else."""
    manifest = out / "suite.json"
    resume = manifest.exists()
    if resume and json.loads(manifest.read_text()) != json.loads(json.dumps(settings)):
        raise UsageError(
            f"{out} holds results of another suite (different settings, e.g. --quick); "
            "choose another --output or delete it"
        )
    refusal = "it holds no suite results; choose another --output"
    prepare_output(out, force=resume, subfolders=("cache", "traces"), refusal=refusal)
    try:
        manifest.write_text(json.dumps(settings, indent=1) + "\n")
    except OSError as err:
        raise UsageError(f"cannot write to {out}: {err.strerror}") from None


def run_task(task: Task, out: str) -> tuple[str, dict]:
    """Worker: one run (through :func:`scenarios.experiment.run_one`, as the CLIs run), its
    metrics row cached (and its trace kept for seed 0)."""
    import torch

    from scenarios.experiment import run_one

    torch.set_num_threads(1)
    if task.controller not in _CONTROLLERS:
        _CONTROLLERS[task.controller] = registry.make(task.controller)
    v = task.variant
    tic = time.perf_counter()
    row, trace = run_one(_CONTROLLERS[task.controller], v.experiment(task.seed), task.seed)
    row["wall_s"] = time.perf_counter() - tic
    if task.save_trace:
        folder = Path(out) / "traces" / f"{v.test}__{v.name}"
        folder.mkdir(parents=True, exist_ok=True)
        trace.to_csv(folder / f"{task.controller}_seed{task.seed}.csv")
    path = Path(out) / "cache" / f"{task.key}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(row))
    tmp.replace(path)  # atomic: an interrupted write never leaves a half cache entry
    return task.key, row


def execute(tasks: list[Task], out: Path, backend) -> dict[str, dict]:
    """Run the tasks not yet cached on ``backend`` (:mod:`sim.backends`), with a progress
    bar; returns all rows."""
    rows = {}
    todo = []
    for task in tasks:
        cached = out / "cache" / f"{task.key}.json"
        if cached.exists():
            rows[task.key] = json.loads(cached.read_text())
        else:
            todo.append(task)
    print(
        f"{len(tasks)} runs: {len(rows)} cached, {len(todo)} to run on {backend.describe()}",
        file=sys.stderr,
    )
    if not todo:
        return rows
    # slowest first (long runs, NMPC, recurrent agents) so the pool finishes together
    todo.sort(key=lambda t: -(t.variant.duration * (3 if t.controller == "nmpc" else 1)))
    # absolute: a Ray worker does not run in this process's working directory
    results = backend.map_unordered(partial(run_task, out=str(out.resolve())), todo)
    for key, row in tqdm(results, total=len(todo), desc="suite", unit="run"):
        rows[key] = row
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        tasks, settings = plan(args)
        backend = make_backend(args.backend, args.workers, args.address)
        prepare_suite_output(args.output, settings)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tic = time.perf_counter()
    rows = execute(tasks, args.output, backend)
    wall = time.perf_counter() - tic
    ordered = [rows[t.key] for t in tasks]
    from scenarios.suite_report import write_outputs

    write_outputs(
        ordered,
        args.output,
        args.report,
        wall,
        git_commit(),
        " ".join(["python -m scenarios.suite", *(argv if argv is not None else sys.argv[1:])]),
    )
    print(f"suite finished in {wall:.0f} s wall; results in {args.output}/", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
