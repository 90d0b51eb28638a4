"""``python -m scenarios.suite``: every controller over every test of the study, in parallel.

Each run (test variant x controller x seed) is cached as one JSON file under
``<output>/cache/`` as soon as it finishes, so an interrupted suite resumes without redoing
it. The folder's ``suite.json`` records the settings; a folder holding another suite's
results (other settings) is refused. Outputs: ``metrics.csv`` (every run), ``tables/``
(Markdown, CSV and LaTeX per test), ``figures/`` and, with ``--report``, a results report.

``--backend local`` (default) runs on ``--workers`` processes of this machine; ``--backend
ray [--address ADDR]`` runs each as a Ray task (:mod:`harness.executors`). Both write the same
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
from harness.commands import UsageError, git_commit, prepare_output
from harness.executors import add_backend_arguments, make_backend
from harness.userfiles import read_json
from learning.deploy.integrity import AGENT_DIR
from plant.files import load_terrain, read_mapping
from scenarios.experiment import code_fingerprint
from scenarios.suite_plan import Variant, build_tests, controllers_for

SUITE_VERSION = 2
MAX_SEEDS = 1_000
MAX_WORKERS = 256
_CONTROLLERS: dict = {}  # per worker process: controllers built once, reused across runs
#: What the suite writes into its folder, relative to it (what ``--force`` may remove).
OWNED_FILES = ("suite.json", "metrics.csv")
OWNED_PATTERNS = (
    "cache/*.json",
    "cache/*.tmp",
    "traces/*/*_seed*.csv",
    "tables/*.md",
    "tables/*.csv",
    "tables/*.tex",
    "figures/*.png",
)
OWNED_FOLDERS = ("cache", "traces", "tables", "figures")


@dataclass(frozen=True)
class Task:
    """One run: a variant, a controller and a seed; ``key`` names its cache file, and
    ``fingerprint`` is the code fingerprint its cached result must carry."""

    variant: Variant
    controller: str
    seed: int
    save_trace: bool
    fingerprint: str = ""

    @property
    def key(self) -> str:
        v = self.variant
        return f"{v.test}__{v.name}__{self.controller}__seed{self.seed}"


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.suite",
        description="Run the study's comparison: every registered controller over the "
        "lemniscate, square, mine, terrain-disturbance, parameter (paper and wide), "
        "oracle-estimator, memory and flat-vs-randomized training tests; learned agents "
        "over their three training seeds where the study compares them.",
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
        help=f"seeds 0..N-1 per run, N <= {MAX_SEEDS} (default 5, or 1 with --quick)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="short runs, one seed unless --seeds is given, two beta scales",
    )
    parser.add_argument(
        "--terrain",
        type=Path,
        default=None,
        metavar="FILE.yaml",
        help="a terrain file replacing the flat ground of the lemniscate, square, mine, "
        "params and oracle tests (the terrain and memory tests keep their own ground)",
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
        "figures beside it in figures/ (a file the suite did not write is kept unless --force)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="start over: remove the suite's own files from --output (never others) and "
        "allow replacing a --report file the suite did not write",
    )
    args = parser.parse_args(argv)
    if args.seeds is None:
        args.seeds = 1 if args.quick else 5
    return args


def plan(args) -> tuple[list[Task], dict]:
    """The tasks to run (repeated names dropped) and the settings that identify this suite."""
    ground = ""
    if args.terrain is not None:
        load_terrain(args.terrain)  # every problem of the file reported before any work
        ground = json.dumps(read_mapping(args.terrain)[0], sort_keys=True)
    tests = build_tests(args.quick, ground)
    chosen = list(dict.fromkeys(t.strip() for t in args.tests.split(",") if t.strip()))
    unknown = [t for t in chosen if t not in tests]
    if unknown or not chosen:
        raise UsageError(f"unknown test(s) {unknown}; tests: {', '.join(tests)}")
    names = list(dict.fromkeys(c.strip() for c in args.controllers.split(",") if c.strip()))
    if not names:
        raise UsageError("--controllers needs at least one name")
    for name in names:
        try:
            registry.check(name)
        except registry.UnknownControllerError as err:
            raise UsageError(str(err)) from None
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise UsageError(f"--seeds must be at least 1 and at most {MAX_SEEDS}, got {args.seeds}")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(
            f"--workers must be at least 1 and at most {MAX_WORKERS}, got {args.workers}"
        )
    unshipped = set()
    tasks = []
    for test in chosen:
        for name in controllers_for(test, names):
            if not shipped_version(name):
                unshipped.add(name)
                continue
            tasks += [
                Task(v, name, seed, save_trace=(seed == 0), fingerprint=code_fingerprint(name))
                for v in tests[test]
                for seed in range(args.seeds)
            ]
    if unshipped:
        print(
            f"note: left out the agent versions not shipped in learning/agents/: "
            f"{', '.join(sorted(unshipped))}",
            file=sys.stderr,
        )
    settings = {
        "suite_version": SUITE_VERSION,
        "quick": args.quick,
        "variants": {t: [v.as_dict() for v in tests[t]] for t in tests},
    }
    return tasks, settings


def shipped_version(name: str) -> bool:
    """False only for a version of a learned agent (``td3_seed2``) whose checkpoint is not
    in ``learning/agents/``: the suite leaves those out (and says so), while a missing
    agent itself is an error when it is built."""
    if registry.agent_of(name) == name:
        return True
    return (AGENT_DIR / name / "model.zip").is_file()


def prepare_suite_output(out: Path, settings: dict, force: bool = False) -> None:
    """Create or resume ``out``; refuse a folder that holds anything else. ``force`` first
    removes the suite's own files (:func:`remove_owned`) and starts a new suite there."""
    manifest = out / "suite.json"
    if force and out.is_dir():
        remove_owned(out)
    resume = manifest.exists()
    if resume and _read_json(manifest) != json.loads(json.dumps(settings)):
        raise UsageError(
            f"{out} holds results of another suite (different settings, e.g. --quick or "
            "--terrain); choose another --output, or pass --force to replace them"
        )
    refusal = "it holds no suite results; choose another --output"
    prepare_output(out, force=resume or force, subfolders=("cache", "traces"), refusal=refusal)
    try:
        manifest.write_text(json.dumps(settings, indent=1) + "\n")
    except OSError as err:
        raise UsageError(f"cannot write to {out}: {err.strerror}") from None


def _read_json(path: Path):
    try:
        return read_json(path)
    except ValueError:
        return None


def remove_owned(out: Path) -> None:
    """Remove what the suite writes (:data:`OWNED_FILES`, :data:`OWNED_PATTERNS`) from
    ``out``, then its folders if they are left empty; anything else stays."""
    for name in OWNED_FILES:
        (out / name).unlink(missing_ok=True)
    for pattern in OWNED_PATTERNS:
        for path in out.glob(pattern):
            path.unlink()
    for folder in sorted(out.glob("traces/*")) + [out / f for f in OWNED_FOLDERS]:
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def check_report(report: Path | None, force: bool) -> None:
    """Refuse to overwrite a ``--report`` file that the suite did not write, unless ``force``."""
    from scenarios.suite_report import REPORT_TITLE

    if report is None or force or not report.exists():
        return
    try:
        first = report.read_text(errors="replace").split("\n", 1)[0]
    except OSError as err:
        raise UsageError(f"cannot read --report {report}: {err.strerror}") from None
    if first != REPORT_TITLE:
        raise UsageError(
            f"--report {report} exists and was not written by the suite; choose another "
            "file or pass --force to replace it"
        )


def run_task(task: Task, out: str) -> tuple[str, dict]:
    """Worker: one run (through :func:`scenarios.experiment.run_one`, as the CLIs run), its
    metrics row cached with the code fingerprint (and its trace kept for seed 0). A failure
    is raised again as a RuntimeError naming the run."""
    try:
        return _run_task(task, Path(out))
    except Exception as err:
        raise RuntimeError(f"run {task.key} failed ({type(err).__name__}: {err})") from None


def _run_task(task: Task, out: Path) -> tuple[str, dict]:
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
        folder = out / "traces" / f"{v.test}__{v.name}"
        folder.mkdir(parents=True, exist_ok=True)
        trace.to_csv(folder / f"{task.controller}_seed{task.seed}.csv")
    path = out / "cache" / f"{task.key}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({**row, "fingerprint": task.fingerprint}))
    tmp.replace(path)  # atomic: an interrupted write never leaves a half cache entry
    return task.key, row


def read_cache_entry(path: Path) -> tuple[dict | None, str]:
    """A cache file's metrics row and the fingerprint it was computed under, or
    ``(None, reason)`` for a file that is not a cache entry (truncated, empty, edited)."""
    try:
        entry = read_json(path)
    except ValueError as err:
        return None, f"unreadable JSON ({err})"
    if not isinstance(entry, dict) or not {"controller", "seed", "test", "variant"} <= set(entry):
        return None, "not a metrics row"
    fingerprint = entry.pop("fingerprint", "")
    return entry, fingerprint


def load_cached(tasks: list[Task], out: Path) -> tuple[dict[str, dict], list[Task]]:
    """Rows of the tasks already cached under their current fingerprint, and the tasks to
    run: missing, corrupt (named on stderr) or stale (computed by other code)."""
    rows, todo, stale = {}, [], 0
    for task in tasks:
        path = out / "cache" / f"{task.key}.json"
        if not path.exists():
            todo.append(task)
            continue
        row, fingerprint = read_cache_entry(path)
        if row is None:
            print(
                f"warning: cache entry {path} is corrupt ({fingerprint}); recomputing it",
                file=sys.stderr,
            )
            todo.append(task)
        elif fingerprint != task.fingerprint:
            stale += 1
            todo.append(task)
        else:
            rows[task.key] = row
    if stale:
        print(
            f"{stale} cached run(s) were computed by other code; recomputing them", file=sys.stderr
        )
    return rows, todo


def execute(tasks: list[Task], out: Path, backend) -> dict[str, dict]:
    """Run the tasks not yet cached on ``backend`` (:mod:`harness.executors`), with a progress
    bar; returns all rows.

    Ctrl-C (KeyboardInterrupt) or a failed run stops the workers at once (queued runs are
    dropped, finished ones stay cached) and is raised again for :func:`main` to report.
    """
    rows, todo = load_cached(tasks, out)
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


def cached_rows(out: Path, variants: dict[str, list[dict]]) -> list[dict]:
    """Every cached run in ``out`` of the suite's ``variants`` (``suite.json``'s, by test)
    that the current code would give (stale and corrupt entries are left out), ordered by
    test, variant, registered controller and seed."""
    pairs = [(test, v["name"]) for test, vs in variants.items() for v in vs]
    order = {pair: k for k, pair in enumerate(pairs)}
    names = {n: k for k, n in enumerate(registry.names(versions=True))}
    rows = []
    for path in sorted((out / "cache").glob("*.json")):
        row, fingerprint = read_cache_entry(path)
        if row is None or row["controller"] not in names:
            continue
        if (row["test"], row["variant"]) in order and fingerprint == code_fingerprint(
            row["controller"]
        ):
            rows.append(row)
    return sorted(
        rows, key=lambda r: (order[r["test"], r["variant"]], names[r["controller"]], r["seed"])
    )


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        tasks, settings = plan(args)
        check_report(args.report, args.force)
        backend = make_backend(args.backend, args.workers, args.address)
        prepare_suite_output(args.output, settings, args.force)
    except (UsageError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tic = time.perf_counter()
    try:
        execute(tasks, args.output, backend)
    except KeyboardInterrupt:
        cached = len(list((args.output / "cache").glob("*.json")))
        print(
            f"\ninterrupted: workers stopped; {cached} run(s) cached in {args.output}/cache/ "
            "(run the same command again to resume)",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as err:
        print(f"error: {err}; finished runs stay cached in {args.output}/cache/", file=sys.stderr)
        return 1
    wall = time.perf_counter() - tic
    rows = cached_rows(args.output, settings["variants"])
    from scenarios.suite_report import write_outputs

    write_outputs(
        rows,
        args.output,
        args.report,
        wall,
        git_commit(),
        " ".join(["python -m scenarios.suite", *(argv if argv is not None else sys.argv[1:])]),
    )
    print(
        f"suite finished in {wall:.0f} s wall; {len(rows)} runs in the tables; results in "
        f"{args.output}/",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
