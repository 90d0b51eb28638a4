"""``python -m scenarios.suite``: every controller over every test of the study, in parallel.

Each run (test variant x controller x seed) is cached as one JSON file under
``<output>/cache/`` as soon as it finishes, so an interrupted suite resumes without redoing
it. The folder's ``suite.json`` records the settings; a folder holding another suite's
results (other settings) is refused. Outputs: ``metrics.csv`` (every run), ``tables/``
(Markdown, CSV and LaTeX per test), ``figures/`` and, with ``--report``, a results report.

The folder is an :class:`harness.store.OutputFolder`: ``suite.json`` holds the settings and
lists every file the suite wrote (cache entries, traces, tables, figures); ``--force``
removes only those, one suite process writes a folder at a time, and a cache entry is read
only if ``suite.json`` lists it and it has the shape of a metrics row; it counts by its
content (test, variant, controller, seed), whatever its file is called.

``--executor local`` (default) runs on ``--workers`` processes of this machine; ``--executor
ray [--address ADDR]`` runs each as a Ray task (:mod:`harness.executors`). Both write the
same cache files, so a suite started on one resumes on the other.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from tqdm import tqdm

from analysis.metrics import METRIC_COLUMNS
from controllers import registry
from harness.commands import UsageError, git_commit, interruptible
from harness.executors import add_backend_arguments, backend_from_args
from harness.store import (
    MAX_SEEDS,
    OutputFolder,
    check_seed_count,
    check_writable_folder,
    command_line,
    write_atomic,
)
from learning.deploy.integrity import AGENT_DIR, TRUST_HELP, TRUST_OPTION
from plant.files import load_terrain, read_mapping
from scenarios.experiment import code_fingerprint, fingerprint_note
from scenarios.suite_plan import Variant, build_tests, controllers_for

SUITE_VERSION = 3
MAX_WORKERS = 256
_CONTROLLERS: dict = {}  # per worker process: controllers built once, reused across runs
RECORD = "suite.json"
TOOL = "scenarios.suite"
#: What the tables step writes (after the runs), relative to the folder.
OUTPUT_PATTERNS = (
    "metrics.csv",
    "tables/*.md",
    "tables/*.csv",
    "tables/*.tex",
    "figures/*.png",
)
#: Every file of the suite's kind (what ``--force`` without a suite.json names).
OWNED_PATTERNS = ("cache/*.json", "traces/*/*_seed*.csv", *OUTPUT_PATTERNS)
#: A cache entry: these keys with these types, every other value a number, text or None.
ENTRY_KEYS = {"controller": str, "test": str, "variant": str, "seed": int, "fingerprint": str}


@dataclass(frozen=True)
class Task:
    """One run: a variant, a controller and a seed; ``key`` names its cache file, and
    ``fingerprint`` is the code fingerprint its cached result must carry."""

    variant: Variant
    controller: str
    seed: int
    save_trace: bool
    fingerprint: str = ""
    spec: str = ""  # the --controllers item, if not the registered name itself
    trust: bool = False

    @property
    def key(self) -> str:
        v = self.variant
        return run_key(v.test, v.name, self.controller, self.seed)

    @property
    def cache_file(self) -> str:
        """Its cache entry, relative to the suite folder."""
        return f"cache/{self.key}.json"

    @property
    def trace_file(self) -> str:
        """Its trace (kept for seed 0 only), relative to the suite folder."""
        return (
            f"traces/{self.variant.test}__{self.variant.name}/{self.controller}_seed{self.seed}.csv"
        )


def run_key(test: str, variant: str, controller: str, seed: int) -> str:
    """What identifies one run, from the fields of its metrics row."""
    return f"{test}__{variant}__{controller}__seed{seed}"


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.suite",
        description="Run the study's comparison: every registered controller over the "
        "lemniscate, square, mine, unseen-path, terrain-disturbance, parameter (paper and "
        "wide), oracle-estimator, memory, flat-vs-randomized training and robustness tests; "
        "learned agents "
        "over their three training seeds where the study compares them.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--controllers",
        default=",".join(default_controllers()),
        help="comma-separated controllers (default: the classical ones, the paper's eight "
        "agents and the hybrids shipped in learning/agents/): registered names, or your own "
        "as module:attr, "
        "path/to/file.py:attr or a trained checkpoint folder (as --controller of the "
        "scenario scripts)",
    )
    parser.add_argument(TRUST_OPTION, action="store_true", help=TRUST_HELP)
    parser.add_argument(
        "--tests", default=",".join(build_tests(False)), help="comma-separated tests"
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        help=f"seeds 0..N-1 per run, N <= {MAX_SEEDS} (default 5, or 1 with --quick); a "
        "seed fixes the sensor noise, outliers and dropouts, the terrain's unevenness, the "
        "EKF's initial estimate error and the controller's own random stream; every seed "
        "starts from the paper's pose (0.3 m, 0.2 rad off the reference's start)",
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
        "unseen, params and oracle tests (the terrain and memory tests keep their own ground)",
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
        help="also write the results report (Markdown) here, with its figures beside it in "
        "figures/ (a file the suite did not write is kept unless --force); checked before "
        "any run",
    )
    parser.add_argument(
        "--no-plot",
        action="store_true",
        help="tables and the report without figures (the per-variant figures take longer "
        "than the runs of the quick suite)",
    )
    parser.add_argument(
        "--robustness",
        type=Path,
        default=None,
        metavar="DIR",
        help="a finished python -m scenarios.robustness folder whose failure tables and "
        "curves the report's robustness section shows",
    )
    parser.add_argument(
        "--unbatched",
        action="store_true",
        help="run every run on its own; by default up to 60 learned runs of one reference run "
        "as one batched episode (the same metrics to rounding, faster; each robot's step_ms "
        "is then its own policy call plus its share of the batched observation)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="start over: remove the files suite.json lists from --output (never others) "
        "and allow replacing a --report file the suite did not write",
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
    specs = resolve_controllers(args.controllers)
    names = list(specs)
    for name, spec in specs.items():
        if note := fingerprint_note(spec):
            print(f"note: {name}'s runs are always redone: {note}", file=sys.stderr)
    check_seed_count(args.seeds)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(
            f"--workers must be at least 1 and at most {MAX_WORKERS}, got {args.workers}"
        )
    unshipped = set()
    tasks = []
    for test in chosen:
        for name in controllers_for(test, names):
            spec = specs.get(name) or registry.resolve(name)
            if spec.spec == name and not shipped_version(name):
                unshipped.add(name)
                continue
            own = "" if spec.spec == name else (spec.checkpoint or spec.entry_point)
            fingerprint = code_fingerprint(spec)
            tasks += [
                Task(v, name, seed, seed == 0, fingerprint, own, args.trust)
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


def resolve_controllers(text: str) -> dict:
    """The ``--controllers`` items resolved (:func:`controllers.registry.resolve`), by
    table name; UsageError for an unknown one or two sharing a name."""
    specs = {}
    for item in dict.fromkeys(c.strip() for c in text.split(",") if c.strip()):
        try:
            spec = registry.resolve(item)
        except (registry.UnknownControllerError, registry.ControllerSpecError) as err:
            raise UsageError(str(err)) from None
        if spec.name in specs:
            raise UsageError(
                f"{specs[spec.name].spec!r} and {item!r} would both be called {spec.name!r} "
                "in the tables; rename one of them"
            )
        specs[spec.name] = spec
    if not specs:
        raise UsageError("--controllers needs at least one name")
    return specs


def default_controllers() -> list[str]:
    """The registered controllers and agents, and the hybrid agents that are shipped (a
    ``model.zip`` in ``learning/agents/<name>/``)."""
    hybrids = [n for n in registry.names(kind="hybrid") if (AGENT_DIR / n / "model.zip").is_file()]
    return [*registry.names(), *hybrids]


def shipped_version(name: str) -> bool:
    """False only for a version of a learned agent (``td3_seed2``) whose checkpoint is not
    in ``learning/agents/``: the suite leaves those out (and says so), while a missing
    agent itself is an error when it is built."""
    if registry.agent_of(name) == name:
        return True
    return (AGENT_DIR / name / "model.zip").is_file()


def output_patterns(output: Path, report: Path | None) -> list[str]:
    """What the tables step writes into ``output`` (relative glob patterns): the tables,
    figures and metrics, and a ``report`` inside ``output`` with its figures."""
    patterns = list(OUTPUT_PATTERNS)
    if report is not None and report.resolve().is_relative_to(output.resolve()):
        relative = report.resolve().relative_to(output.resolve())
        patterns += [relative.as_posix(), (relative.parent / "figures" / "*.png").as_posix()]
    return patterns


def open_suite(store: OutputFolder, tasks: list[Task], settings: dict, args):
    """Open the suite folder (:meth:`OutputFolder.open`: resume the same settings, refuse
    others unless ``args.force``), then claim in ``suite.json`` the cache entries and traces of
    the runs to do, and check that no file the tables step writes is the user's, all
    before any run. Returns the cached rows and the tasks to run (:func:`load_cached`)."""
    store.open(settings, args.force)
    rows, todo = load_cached(tasks, store)
    store.claim([t.cache_file for t in todo] + [t.trace_file for t in todo if t.save_trace])
    for folder in ("cache", "traces"):
        (store.folder / folder).mkdir(exist_ok=True)
    theirs = store.unlisted(output_patterns(store.folder, args.report))
    if theirs:
        raise UsageError(
            f"output {store.folder} holds {', '.join(theirs[:8])}, which suite.json does not "
            "list (the suite did not write them) and its tables step would replace; move "
            "them away or choose another --output"
        )
    return rows, todo


def check_report(report: Path | None, output: Path, force: bool) -> None:
    """Before any run: ``--report`` must be a file name in a folder that can be written,
    not one of the files the suite writes into ``output`` (a report beside them shares the
    suite's ``figures/``), and a report there that the suite did not write is kept unless
    ``force``."""
    from scenarios.suite_report import REPORT_TITLE, report_clash

    if report is None:
        return
    if clash := report_clash(report, output):
        raise UsageError(clash)
    if report.is_dir():
        raise UsageError(
            f"--report {report} is a folder; give a file name, e.g. {report}/results.md"
        )
    check_writable_folder(report.parent, "--report folder")
    figures = report.parent / "figures"
    if figures.exists() and not figures.is_dir():
        raise UsageError(f"--report needs the folder {figures} for its figures: it is a file")
    if force or not report.exists():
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


def run_tasks(tasks: list[Task], out: str) -> list[tuple[str, dict]]:
    """Worker: one group of :func:`worker_groups` through
    :func:`scenarios.experiment.run_together` (the learned runs as one batched episode, the
    others one after another, as the CLIs run them); each run's metrics row is cached with
    the code fingerprint (and its trace kept for seed 0). A failure is raised again as a
    RuntimeError naming the runs."""
    try:
        return _run_tasks(tasks, Path(out))
    except Exception as err:
        runs = tasks[0].key if len(tasks) == 1 else f"{tasks[0].key} (and {len(tasks) - 1} more)"
        raise RuntimeError(f"run {runs} failed ({type(err).__name__}: {err})") from None


def _run_tasks(tasks: list[Task], out: Path) -> list[tuple[str, dict]]:
    import torch

    from scenarios.experiment import run_together

    torch.set_num_threads(1)
    experiments: dict[Variant, object] = {}
    runs = []
    for task in tasks:
        if task.variant not in experiments:
            experiments[task.variant] = task.variant.experiment(task.seed)
        runs.append((_controller(task), experiments[task.variant], task.seed))
    tic = time.perf_counter()
    results = run_together(runs)
    wall_s = (time.perf_counter() - tic) / len(tasks)  # each run's share
    done = []
    for task, (row, trace) in zip(tasks, results, strict=True):
        row["wall_s"] = wall_s
        if task.save_trace:
            path = out / task.trace_file
            path.parent.mkdir(parents=True, exist_ok=True)
            trace.to_csv(path)
        # atomic: an interrupted write never leaves a half cache entry
        write_atomic(out / task.cache_file, json.dumps({**row, "fingerprint": task.fingerprint}))
        done.append((task.key, row))
    return done


def _controller(task: Task):
    """The task's controller, built once per worker process."""
    if task.controller not in _CONTROLLERS:
        spec = registry.resolve(task.spec or task.controller)
        options = {"trust": task.trust} if spec.checkpoint else {}
        _CONTROLLERS[task.controller] = registry.build(spec, **options)
    return _CONTROLLERS[task.controller]


def read_cache_entry(path: Path) -> tuple[dict | None, str]:
    """A cache file's metrics row and the fingerprint it was computed under, or
    ``(None, reason)`` for a file that is not a cache entry (truncated, empty, edited):
    one of :data:`ENTRY_KEYS` missing or of another type, a metric that is not a number,
    or a value that is not a number, text or None."""
    try:
        entry = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        return None, f"unreadable JSON ({err})"
    problem = entry_problem(entry)
    if problem:
        return None, problem
    fingerprint = entry.pop("fingerprint")
    return entry, fingerprint


def entry_problem(entry) -> str:
    """Why ``entry`` is not a cache entry, or ``""`` if it is one."""
    if not isinstance(entry, dict):
        return "not a metrics row (not a JSON object)"
    for key, kind in ENTRY_KEYS.items():
        value = entry.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"not a metrics row ({key!r} missing or not {kind.__name__})"
    for key, value in entry.items():
        if key in METRIC_COLUMNS[3:] and not _is_number(value):
            return f"metric {key!r} is {value!r}, not a number"
        if not (value is None or isinstance(value, (str, int, float))):
            return f"{key!r} is a {type(value).__name__}, not a number or text"
    return ""


def _is_number(value) -> bool:
    """None (a metric that does not apply) or an int or float, not a bool."""
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))


def listed_entries(store: OutputFolder) -> dict[str, tuple[Path, dict | None, str]]:
    """The cache entries ``suite.json`` lists, by run (:func:`run_key` of their content,
    not their file name: a copy under another name is the same run): ``{key: (path, row
    or None, fingerprint or reason)}``. Unreadable entries are keyed by file name; files in
    ``cache/`` the record does not list are not read (and are named once)."""
    listed = [name for name in store.record["files"] if name.startswith("cache/")]
    unlisted = store.unlisted(["cache/*.json"])
    if unlisted:
        print(
            f"note: ignoring {len(unlisted)} file(s) in {store.folder / 'cache'} that "
            f"suite.json does not list (not written by this suite), e.g. {unlisted[0]}",
            file=sys.stderr,
        )
    entries = {}
    for name in listed:
        path = store.folder / name
        if not path.is_file():
            continue
        row, fingerprint = read_cache_entry(path)
        key = (
            Path(name).stem
            if row is None
            else run_key(row["test"], row["variant"], row["controller"], row["seed"])
        )
        entries.setdefault(key, (path, row, fingerprint))
    return entries


def load_cached(tasks: list[Task], store: OutputFolder) -> tuple[dict[str, dict], list[Task]]:
    """Rows of the tasks already cached under their current fingerprint, and the tasks to
    run: missing, corrupt (named on stderr) or stale (computed by other code)."""
    entries = listed_entries(store)
    rows, todo, stale = {}, [], 0
    for task in tasks:
        if task.key not in entries:
            todo.append(task)
            continue
        path, row, fingerprint = entries[task.key]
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


#: A control step's compute besides the plant's and the EKF's, in their step's units, for
#: the schedule only: the NMPC's QP (about 0.4 ms against the plant's 0.25), the adaptive
#: NMPC's QP and slip EKF (0.9 ms), a residual agent's NMPC and network, any other agent's
#: network (0.2-0.4 ms; ``python -m benchmarks``); a feedback law's is next to nothing.
STEP_COST = {"nmpc": 2.0, "nmpc_adaptive": 4.0, "residual": 3.0, "learned": 1.0, "feedback": 0.0}


def run_cost(task: Task) -> float:
    """A run's expected compute in plant steps: duration x (1 + :data:`STEP_COST` of its
    controller); a controller given by a spec (a user's) counts as a learned agent."""
    name = task.controller
    if name in STEP_COST:
        step = STEP_COST[name]
    elif task.spec:
        step = STEP_COST["learned"]
    elif registry.kind(name) == "classical":
        step = STEP_COST["feedback"]
    elif "residual" in registry.agent_of(name):
        step = STEP_COST["residual"]
    else:
        step = STEP_COST["learned"]
    return task.variant.duration * (1.0 + step)


def execute(
    tasks: list[Task], rows: dict, todo: list[Task], out: Path, backend, batch: bool = True
) -> dict:
    """Run ``todo`` (the tasks not yet cached) on ``backend`` (:mod:`harness.executors`),
    with a progress bar; returns all rows (``rows``, the cached ones, and the new). Each
    worker call gets one group of :func:`worker_groups` (with ``batch``, many learned runs as
    one batched episode).

    Ctrl-C (KeyboardInterrupt) or a failed run stops the workers at once (queued runs are
    dropped, finished ones stay cached) and is raised again for :func:`main` to report.
    """
    print(
        f"{len(tasks)} runs: {len(rows)} cached, {len(todo)} to run on {backend.describe()}",
        file=sys.stderr,
    )
    if not todo:
        return rows
    groups = worker_groups(todo, batch)
    # absolute: a Ray worker does not run in this process's working directory
    results = backend.map_unordered(partial(run_tasks, out=str(out.resolve())), groups)
    with tqdm(total=len(todo), desc="suite", unit="run") as bar:
        for done in results:
            rows.update(done)
            bar.update(len(done))
    return rows


#: The most runs a worker drives as one batched episode: enough that the batched plant's
#: per-call cost is shared out (at 60 robots it is about a tenth of one robot's step), few
#: enough that the workers share a suite's learned runs and a finished batch is cached soon.
BATCH_RUNS = 60


def worker_groups(todo: list[Task], batch: bool = True) -> list[list[Task]]:
    """The runs each worker call gets, the costliest first (:func:`run_cost`), so that the
    pool finishes together. With ``batch``, the runs that can join a batched episode
    (:func:`batchable`) on one reference and duration go together, up to
    :data:`BATCH_RUNS` at a time (:func:`scenarios.experiment.run_together`), and every
    other controller's seeds of one variant together; else each run alone."""
    if not batch:
        return sorted(([task] for task in todo), key=lambda g: run_cost(g[0]), reverse=True)
    grouped: dict[tuple, list[Task]] = {}
    for task in todo:
        v = task.variant
        key = ("batch", v.reference, v.duration) if batchable(task) else (task.controller, v)
        grouped.setdefault(key, []).append(task)
    groups = []
    for key, tasks in grouped.items():
        size = BATCH_RUNS if key[0] == "batch" else len(tasks)
        groups += [tasks[k : k + size] for k in range(0, len(tasks), size)]
    return sorted(groups, key=lambda g: sum(map(run_cost, g)), reverse=True)


def batchable(task: Task) -> bool:
    """Whether a run can join other controllers' runs in a batched episode: a registered
    learned agent's, not a residual one's (its NMPC solves per robot), on a variant without
    disturbances (the batched plant models none). The worker checks the built controller
    again (:func:`sim.runner.can_batch`)."""
    if task.spec or task.variant.disturbances:
        return False
    name = task.controller
    return registry.kind(name) != "classical" and "residual" not in registry.agent_of(name)


def cached_rows(
    store: OutputFolder, variants: dict[str, list[dict]], specs: dict | None = None
) -> list[dict]:
    """Every cached run listed in ``store``'s record of the suite's ``variants``
    (``suite.json``'s, by test) that the current code would give (stale and corrupt
    entries are left out), once per run, ordered by test, variant, registered controller
    (then ``specs``, the run's own controllers by name) and seed."""
    pairs = [(test, v["name"]) for test, vs in variants.items() for v in vs]
    order = {pair: k for k, pair in enumerate(pairs)}
    specs = specs or {}
    registered = registry.names(versions=True, hybrids=True)  # a hybrid's seeds included
    names = {n: k for k, n in enumerate([*registered, *specs])}
    rows = []
    for _, row, fingerprint in listed_entries(store).values():
        if row is None or row["controller"] not in names:
            continue
        spec = specs.get(row["controller"], row["controller"])
        if (row["test"], row["variant"]) in order and fingerprint == code_fingerprint(spec):
            rows.append(row)
    return sorted(
        rows, key=lambda r: (order[r["test"], r["variant"]], names[r["controller"]], r["seed"])
    )


@interruptible
def main(argv=None) -> int:
    args = parse_args(argv)
    command = command_line("python -m scenarios.suite", sys.argv[1:] if argv is None else argv)
    with ExitStack() as held:  # one suite process per folder, until its tables are written
        try:
            tasks, settings = plan(args)
            check_report(args.report, args.output, args.force)
            sweep = robustness_sweep(args.robustness)
            backend = backend_from_args(args, args.workers)
            store = held.enter_context(
                OutputFolder(args.output, RECORD, TOOL, OWNED_PATTERNS, command)
            )
            rows, todo = open_suite(store, tasks, settings, args)
        except KeyboardInterrupt:  # while connecting to a cluster: nothing was run
            print("\ninterrupted before any run", file=sys.stderr)
            return 130
        except (UsageError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        return run_suite(store, tasks, rows, todo, backend, settings, args, sweep)


def robustness_sweep(folder: Path | None):
    """``(folder, rows, command)`` of the finished robustness sweep in ``folder`` for the
    report (:func:`analysis.robustness.read_sweep`), None without one."""
    if folder is None:
        return None
    from analysis.robustness import read_sweep

    return (folder, *read_sweep(folder))


def run_suite(store: OutputFolder, tasks, rows, todo, backend, settings, args, sweep=None) -> int:
    """Run what is missing, then write the tables, figures and report from every cached run
    the record lists, and list what was written in it; the exit status."""
    out = store.folder
    tic = time.perf_counter()
    try:
        execute(tasks, rows, todo, out, backend, batch=not args.unbatched)
    except KeyboardInterrupt:
        cached = sum(
            t.cache_file in store.record["files"] and (out / t.cache_file).is_file() for t in tasks
        )
        print(
            f"\ninterrupted: workers stopped; {cached} run(s) cached in {out}/cache/ "
            "(run the same command again to resume)",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as err:
        print(f"error: {err}; finished runs stay cached in {out}/cache/", file=sys.stderr)
        return 1
    wall = time.perf_counter() - tic
    rows = [  # the seeds asked for: runs of more seeds cached before would skew the means
        row
        for row in cached_rows(store, settings["variants"], resolve_controllers(args.controllers))
        if row["seed"] < args.seeds
    ]
    from scenarios.suite_report import write_outputs

    try:
        write_outputs(
            rows,
            out,
            args.report,
            wall,
            git_commit(),
            store.command,
            sweep,
            args.workers,
            plot=not args.no_plot,
        )
    finally:  # open_suite found none of these unlisted, so each one is ours, even half-done
        store.claim_written(store.unlisted(output_patterns(out, args.report)))
    print(
        f"suite finished in {wall:.0f} s wall; {len(rows)} runs in the tables; results in {out}/",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
