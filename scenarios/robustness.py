"""``python -m scenarios.robustness``: every controller against growing disturbances.

Each disturbance of :data:`scenarios.suite_plan.SWEEP_LEVELS` (actuation latency, a weak
track, input noise, a position-fix outage, sensor noise, a slip step) is swept over its
levels, the nominal plant first, on the lemniscate and the square, for every controller and
seed. The nominal level is one run per controller, reference and seed, shared by every
disturbance. Runs go through the suite's machinery (:mod:`scenarios.suite`): each is cached
in ``<out>/cache/`` as it finishes, with its code fingerprint, on ``--workers`` processes or
Ray (``--executor``), so an interrupted sweep resumes; ``robustness.json`` records the
sweep's settings (a folder holding another sweep is refused unless ``--force``).

Outputs in ``--out``: ``robustness.csv`` (one row per controller, disturbance, level,
reference and seed with every metric), ``figures/robustness_<disturbance>.png`` (pos_rmse
against the level, one panel per controller, a band over seeds) and ``robustness.md``: per
reference, the first level at which each controller's mean pos_rmse over seeds exceeds the
failure threshold (``--failure-rmse``, 0.5 m by default).

With ``--training-seeds`` each training line's head among the controllers (a study agent
``td3``, a fair-fight agent ``td3_paths``) runs with its other shipped training seeds too,
and the curves and tables pool them under the head's name: means and bands over training x
evaluation seeds (the rows keep each run's ``training_seed``).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from analysis.robustness import (
    DESCENDING,
    FAILURE_RMSE,
    RECORD,
    REFERENCES,
    failure_table,
    plot_robustness,
)
from controllers import registry
from controllers.agents import line_seeds, training_line
from harness.commands import UsageError, interruptible
from harness.executors import add_backend_arguments, backend_from_args
from harness.store import OutputFolder, atomic_path, command_line, parse_seeds, write_atomic
from learning.deploy.integrity import TRUST_HELP, TRUST_OPTION
from scenarios import suite
from scenarios.experiment import code_fingerprint
from scenarios.suite_plan import SWEEP_LEVELS, Variant, disturbed_variant

TOOL = "scenarios.robustness"
SWEEP_VERSION = 1
TEST = "robustness_sweep"
#: Run length, s: long enough for pos_rmse over t >= 10 s to see a lap of the square and
#: most of the lemniscate's, short enough for the whole sweep in half an hour on two cores.
DURATION = 60.0
QUICK_DURATION = 30.0
#: The one learned agent of ``--quick``.
QUICK_AGENT = "td3"
#: What each disturbance's level is, for axes and tables.
LEVEL_LABELS = {
    "latency": "actuation latency (s)",
    "track_gain": "left track speed factor",
    "input_noise": "input noise std sigma_v (m/s), sigma_omega = 2 sigma_v (rad/s)",
    "fix_outage": "position-fix outage from 10 s, length (s)",
    "sensor_scale": "sensor noise std factor",
    "slip_step": "slip ratio of a step from flat ground at 10 s",
}
OUTPUT_PATTERNS = ("robustness.csv", "robustness.md", "figures/robustness_*.png")
OWNED_PATTERNS = ("cache/*.json", *OUTPUT_PATTERNS)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.robustness",
        description="Sweep each disturbance (latency, track fault, input noise, fix outage, "
        "sensor noise, slip step) over its levels for every controller on the lemniscate and "
        "the square; writes robustness.csv, one figure per disturbance and robustness.md.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers, named as for the suite (default: the four "
        f"classical and the eight agents; with --quick the classical and {QUICK_AGENT})",
    )
    parser.add_argument(TRUST_OPTION, action="store_true", help=TRUST_HELP)
    parser.add_argument(
        "--training-seeds",
        action="store_true",
        help="run each learned agent's other shipped training seeds (td3_seed1, ...) too and "
        "pool them under its name: bands over training x evaluation seeds",
    )
    parser.add_argument(
        "--disturbances",
        default=",".join(SWEEP_LEVELS),
        help="comma-separated disturbances to sweep",
    )
    parser.add_argument(
        "--seeds", default=None, help="seeds, e.g. 0-2 or 0,3 (default 0-2, or 0 with --quick)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"CI-sized: {QUICK_DURATION:g}-s runs, the nominal and the strongest level, seed 0 "
        "unless --seeds, the classical controllers and one agent unless --controllers",
    )
    parser.add_argument(
        "--failure-rmse",
        type=float,
        default=FAILURE_RMSE,
        metavar="M",
        help="a controller fails at a level where its mean pos_rmse over seeds exceeds M m",
    )
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="parallel worker processes"
    )
    add_backend_arguments(parser)
    parser.add_argument(
        "--out",
        "--output",
        dest="out",
        type=Path,
        default=Path("runs/robustness"),
        help="results folder (resumed if it holds this sweep's cache)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="start over: remove the files robustness.json lists from --out (never others)",
    )
    args = parser.parse_args(argv)
    if args.seeds is None:
        args.seeds = "0" if args.quick else "0-2"
    if args.controllers is None:
        classical = registry.names(kind="classical")
        args.controllers = ",".join([*classical, QUICK_AGENT] if args.quick else registry.names())
    if args.training_seeds:
        args.controllers = ",".join(with_line_seeds(args.controllers.split(",")))
    return args


def with_line_seeds(names: list[str]) -> list[str]:
    """``names`` with each training line's head followed by its other training seeds that
    are shipped (:func:`controllers.agents.line_seeds`)."""
    out = []
    for name in (n.strip() for n in names if n.strip()):
        line = line_seeds(name) if training_line(name) == (name, 0) else [name]
        out += [n for n in line if suite.shipped_version(n)]
    return list(dict.fromkeys(out))


def pool_lines(rows: list[dict]) -> list[dict]:
    """Each row with its ``training_seed`` and, where its training line's head is among the
    rows' controllers, the head's name as its ``controller`` (the rows of ``td3_seed1`` pool
    under ``td3``); other rows keep their own name and training seed 0."""
    names = {r["controller"] for r in rows}
    out = []
    for row in rows:
        head, seed = training_line(row["controller"]) or (row["controller"], 0)
        name = head if head in names else row["controller"]
        out.append({**row, "controller": name, "training_seed": seed if name == head else 0})
    return out


def sweep_points(quick: bool) -> dict[str, tuple[str, str, float]]:
    """Every variant of the sweep by name: ``{name: (reference, disturbance, level)}``;
    the nominal variant of each reference has disturbance ``"nominal"``."""
    points = {}
    for ref in REFERENCES:
        points[f"{ref}_nominal"] = (ref, "nominal", 0.0)
        for disturbance, levels in SWEEP_LEVELS.items():
            for level in (levels[-1],) if quick else levels[1:]:
                points[f"{ref}_{disturbance}{level:g}"] = (ref, disturbance, level)
    return points


def sweep_variants(quick: bool) -> list[Variant]:
    """The variants of :func:`sweep_points`, nominal ones undisturbed."""
    duration = QUICK_DURATION if quick else DURATION
    variants = []
    for name, (ref, disturbance, level) in sweep_points(quick).items():
        if disturbance == "nominal":
            variants.append(Variant(TEST, name, ref, duration))
        else:
            variants.append(disturbed_variant(TEST, ref, duration, disturbance, level))
    return variants


def plan(args) -> tuple[list[suite.Task], dict, dict]:
    """The tasks of the chosen disturbances, controllers and seeds, the settings that
    identify the sweep (every variant, whichever are chosen) and the controllers' specs."""
    chosen = [d.strip() for d in args.disturbances.split(",") if d.strip()]
    unknown = [d for d in chosen if d not in SWEEP_LEVELS]
    if unknown or not chosen:
        raise UsageError(
            f"--disturbances: unknown {unknown or chosen}; choose from {', '.join(SWEEP_LEVELS)}"
        )
    if not (args.failure_rmse > 0 and args.failure_rmse < float("inf")):
        raise UsageError(f"--failure-rmse must be a positive number of m, got {args.failure_rmse}")
    if not 1 <= args.workers <= suite.MAX_WORKERS:
        raise UsageError(
            f"--workers must be at least 1 and at most {suite.MAX_WORKERS}, got {args.workers}"
        )
    seeds = parse_seeds(args.seeds)
    specs = suite.resolve_controllers(args.controllers)
    variants = sweep_variants(args.quick)
    points = sweep_points(args.quick)
    tasks = []
    for name, spec in specs.items():
        own = "" if spec.spec == name else (spec.checkpoint or spec.entry_point)
        fingerprint = code_fingerprint(spec)
        tasks += [
            suite.Task(v, name, seed, False, fingerprint, own, args.trust)
            for v in variants
            if points[v.name][1] in ("nominal", *chosen)
            for seed in seeds
        ]
    settings = {
        "sweep_version": SWEEP_VERSION,
        "quick": args.quick,
        "variants": [v.as_dict() for v in variants],
    }
    return tasks, settings, specs


def sweep_rows(rows: list[dict], quick: bool) -> list[dict]:
    """The sweep's rows (``controller, reference, disturbance, level, training_seed, seed``
    first, then the metrics; training lines pooled, :func:`pool_lines`): each disturbed run
    once, each nominal run once per disturbance that has disturbed runs, at that
    disturbance's nominal level."""
    rows = pool_lines(rows)
    points = sweep_points(quick)
    swept = [d for d in SWEEP_LEVELS if any(points[r["variant"]][1] == d for r in rows)]
    out = []
    for row in rows:
        ref, disturbance, level = points[row["variant"]]
        for name in swept if disturbance == "nominal" else [disturbance]:
            nominal = SWEEP_LEVELS[name][0]
            head = {
                "controller": row["controller"],
                "reference": ref,
                "disturbance": name,
                "level": nominal if disturbance == "nominal" else level,
                "training_seed": row["training_seed"],
                "seed": row["seed"],
            }
            out.append({**head, **{k: v for k, v in row.items() if k not in head}})
    order = {name: k for k, name in enumerate(SWEEP_LEVELS)}
    controllers = {name: k for k, name in enumerate(dict.fromkeys(r["controller"] for r in out))}
    return sorted(
        out,
        key=lambda r: (
            order[r["disturbance"]],
            controllers[r["controller"]],
            r["reference"],
            -r["level"] if r["disturbance"] in DESCENDING else r["level"],  # nominal first
            r["training_seed"],
            r["seed"],
        ),
    )


def write_csv(rows: list[dict], path: Path) -> None:
    """``rows`` as CSV, the union of their columns in first-seen order (atomic)."""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_path(path) as temporary, open(temporary, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def write_outputs(rows: list[dict], out: Path, args, command: str, wall: float) -> None:
    """robustness.csv, one figure per disturbance and robustness.md from ``rows``."""
    write_csv(rows, out / "robustness.csv")
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    swept = list(dict.fromkeys(r["disturbance"] for r in rows))
    pooled = any(r["training_seed"] for r in rows)
    runs = "training x evaluation seeds" if pooled else "seeds"
    for disturbance in swept:
        plot_robustness(
            [r for r in rows if r["disturbance"] == disturbance],
            figures / f"robustness_{disturbance}.png",
            f"pos_rmse under {disturbance}: mean over {runs}, band min to max",
            LEVEL_LABELS[disturbance],
            args.failure_rmse,
            descending=disturbance in DESCENDING,
        )
    seeds = sorted({r["seed"] for r in rows})
    duration = QUICK_DURATION if args.quick else DURATION
    lines = [
        "# Robustness of the controllers to disturbances",
        "",
        f"Command: `{command}`. {len(rows)} rows, seeds {seeds}, {duration:g}-s runs, "
        f"{wall:.0f} s wall for the runs done now. pos_rmse over t >= 10 s; a controller "
        f"fails at the first level where its mean pos_rmse over {runs} exceeds "
        f"{args.failure_rmse:g} m (docs/robustness.md).",
        "",
        "Levels: " + "; ".join(f"{d}: {LEVEL_LABELS[d]}" for d in swept) + ".",
        "",
    ]
    for ref in REFERENCES:
        lines += [
            f"## First failing level on the {ref}",
            "",
            "`ok`: no level run fails; `-`: not run.",
            "",
            failure_table(rows, ref, args.failure_rmse),
            "",
        ]
    lines += ["## Curves", ""]
    lines += [f"![{d}](figures/robustness_{d}.png)" for d in swept]
    write_atomic(out / "robustness.md", "\n".join(lines) + "\n")


@interruptible
def main(argv=None) -> int:
    args = parse_args(argv)
    command = command_line("python -m scenarios.robustness", sys.argv[1:] if argv is None else argv)
    with ExitStack() as held:  # one sweep process per folder, until its outputs are written
        try:
            tasks, settings, specs = plan(args)
            backend = backend_from_args(args, args.workers)
            store = held.enter_context(
                OutputFolder(args.out, RECORD, TOOL, OWNED_PATTERNS, command)
            )
            store.open(settings, args.force)
            rows, todo = suite.load_cached(tasks, store)
            store.claim([t.cache_file for t in todo])
            (store.folder / "cache").mkdir(exist_ok=True)
            if theirs := store.unlisted(OUTPUT_PATTERNS):
                raise UsageError(
                    f"output {store.folder} holds {', '.join(theirs[:8])}, which {RECORD} "
                    "does not list (the sweep did not write them) and the sweep would replace; "
                    "move them away or choose another --out"
                )
        except KeyboardInterrupt:
            print("\ninterrupted before any run", file=sys.stderr)
            return 130
        except (UsageError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        return run_sweep(store, tasks, rows, todo, backend, settings, specs, args)


def run_sweep(store, tasks, rows, todo, backend, settings, specs, args) -> int:
    """Run what is missing, then write the outputs from every cached run of this sweep the
    record lists; the exit status."""
    out = store.folder
    tic = time.perf_counter()
    try:
        suite.execute(tasks, rows, todo, out, backend)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: workers stopped; finished runs stay cached in {out}/cache/ "
            "(run the same command again to resume)",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as err:
        print(f"error: {err}; finished runs stay cached in {out}/cache/", file=sys.stderr)
        return 1
    wall = time.perf_counter() - tic
    cached = [  # the controllers asked for only: another's cached runs may be a part
        row
        for row in suite.cached_rows(store, {TEST: settings["variants"]}, specs)
        if row["controller"] in specs
    ]
    try:
        write_outputs(sweep_rows(cached, args.quick), out, args, store.command, wall)
    finally:  # the check before the runs found none of these unlisted: each one is ours
        store.claim_written(store.unlisted(OUTPUT_PATTERNS))
    print(f"sweep finished in {wall:.0f} s wall; results in {out}/robustness.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
