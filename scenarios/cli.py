"""The command line shared by ``python -m scenarios.square``, ``.lemniscate`` and ``.mine``.

Every option is explained by ``--help``. Output (see the README): a folder with
``metrics.csv`` (one row per controller and seed), ``summary.md`` (mean ± std over seeds),
``traces/<controller>_seed<k>.csv`` and PNG plots of paths, errors and controls.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from analysis import plots, tables
from analysis.metrics import METRIC_COLUMNS
from controllers import registry
from learning.controller import RUNTIMES
from plant.interface import ESTIMATORS, PlantConfig
from plant.params import ModelParams
from plant.terrain import PRESETS, Terrain
from scenarios.experiment import Experiment, build_controllers, run_experiment
from sim.commands import UsageError, prepare_output

#: Columns shown in the terminal table (all columns go to metrics.csv and summary.md).
TERMINAL_METRICS = (
    "pos_rmse",
    "pos_max",
    "pos_iae",
    "psi_iae",
    "v_iae",
    "tvu",
    "step_ms_median",
    "solver_failures",
)
LEARNED_DEFAULT_BASELINE = "nmpc"


def build_parser(scenario: str, description: str, waypoints: bool = False):
    parser = argparse.ArgumentParser(
        prog=f"python -m scenarios.{scenario}",
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--controller",
        default="nmpc,smc,pi",
        metavar="NAME[,NAME...]",
        help=f"controllers to run; registered: {', '.join(registry.names())}",
    )
    parser.add_argument(
        "--compare",
        default=None,
        metavar="NAME[,NAME...]",
        help="controllers added to the table as baselines (default: nmpc when a learned "
        "controller is run, none otherwise)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="number of seeds (0..N-1); each seed fixes initial state, noise, "
        "dropouts and terrain for every controller alike",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="run length in s (default: the reference's own)",
    )
    parser.add_argument("--terrain", default="flat", help=f"terrain preset: {', '.join(PRESETS)}")
    parser.add_argument(
        "--beta-scale",
        type=float,
        default=1.0,
        help="multiply the TRUE b1 and b2 by this (paper 7.8 robustness test; "
        "controllers keep the nominal model)",
    )
    parser.add_argument(
        "--estimator",
        default="ekf",
        choices=ESTIMATORS,
        help="what the controllers see: the EKF estimate, or the true state (oracle, an ablation)",
    )
    parser.add_argument(
        "--runtime",
        default="torch",
        choices=RUNTIMES,
        help="how learned controllers run their policy: torch (one thread), or onnxruntime "
        "on the checkpoint's exported policy.onnx (python -m learning.export; extra [deploy])",
    )
    parser.add_argument(
        "--settle-time",
        type=float,
        default=10.0,
        help="pos_rmse and pos_max are taken over t >= this, s",
    )
    parser.add_argument(
        "--paper-units",
        action="store_true",
        help="integral criteria in the paper's units (sums over 0.1-s samples, "
        "t in samples) instead of SI",
    )
    if waypoints:
        parser.add_argument(
            "--waypoints",
            type=Path,
            default=None,
            help="CSV with x,y columns (m) to follow instead of the shipped mine route A-B-C",
        )
        parser.add_argument(
            "--speed", type=float, default=0.3, help="reference speed along the path, m/s"
        )
    parser.add_argument(
        "--output",
        type=Path,
        default=None,
        help="output folder (default: a new runs/<scenario>_<time>/)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="allow writing into an existing, non-empty --output folder",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    return parser


def controller_names(args) -> list[str]:
    """The --controller list followed by the --compare baselines, without repeats."""
    names = _split_names(args.controller, "--controller")
    if args.compare is None:
        learned = [n for n in names if n in registry.names(kind="learned")]
        compare = [LEARNED_DEFAULT_BASELINE] if learned else []
    else:
        compare = _split_names(args.compare, "--compare") if args.compare else []
    ordered = list(dict.fromkeys(names + compare))
    for name in ordered:
        try:
            registry.check(name)
        except registry.UnknownControllerError as err:
            raise UsageError(str(err)) from None
    return ordered


def _split_names(text: str, option: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"{option} needs at least one controller name")
    return names


def plant_config(args) -> PlantConfig:
    if args.terrain not in PRESETS:
        raise UsageError(f"unknown terrain preset {args.terrain!r}; presets: {', '.join(PRESETS)}")
    if not args.beta_scale > 0:
        raise UsageError(f"--beta-scale must be > 0, got {args.beta_scale}")
    return PlantConfig(
        params=ModelParams().scaled(args.beta_scale),
        terrain=Terrain.from_preset(args.terrain),
        estimator=args.estimator,
    )


def one_torch_thread() -> None:
    """One torch thread: a control step's networks are tiny, and on a busy machine a second
    thread waits for a core (a two-thread default once made td3_lstm's median step 39 ms)."""
    import torch

    torch.set_num_threads(1)


def check_numbers(args) -> None:
    if args.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.duration is not None and args.duration <= args.settle_time:
        raise UsageError(
            f"--duration ({args.duration} s) must exceed --settle-time ({args.settle_time} s)"
        )


def output_folder(scenario: str, output: Path | None, force: bool) -> Path:
    """``--output``, or a new ``runs/<scenario>_<YYYYmmdd-HHMMSS>[_k]/``, prepared for writing."""
    if output is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        output = Path("runs") / f"{scenario}_{stamp}"
        suffix = 1
        while output.exists():
            output = Path("runs") / f"{scenario}_{stamp}_{suffix}"
            suffix += 1
    return prepare_output(output, force, subfolders=("traces",))


def write_outputs(
    out: Path, rows, traces, experiment: Experiment, plot: bool, background: Callable | None
) -> None:
    tables.write_metrics_csv(rows, out / "metrics.csv")
    groups = tables.aggregate(rows)
    extra = [k for k in rows[0] if k not in METRIC_COLUMNS and k not in experiment.labels]
    summary = [
        f"# {experiment.name}: {len(experiment.seeds)} seed(s), terrain "
        f"{experiment.plant.terrain.name}, true params {experiment.plant.params.name}, "
        f"estimator {experiment.plant.estimator}",
        "",
        "Mean ± std over seeds; SI units"
        + (" (paper units for IAE..ITSE)" if experiment.paper_units else "")
        + ".",
        "",
        tables.render_markdown(groups, [*METRIC_COLUMNS[3:], *extra]),
    ]
    (out / "summary.md").write_text("\n".join(summary) + "\n")
    for trace in traces:
        trace.to_csv(out / "traces" / f"{trace.controller}_seed{trace.seed}.csv")
    if plot:
        first_seed = [t for t in traces if t.seed == experiment.seeds[0]]
        plots.plot_paths(
            first_seed,
            out / "paths.png",
            background=background,
            title=f"{experiment.name}, seed {experiment.seeds[0]}",
        )
        plots.plot_errors(first_seed, out / "errors.png")
        plots.plot_controls(first_seed, out / "controls.png")


def run_cli(
    scenario: str,
    description: str,
    make_reference: Callable,
    argv=None,
    waypoints: bool = False,
    extras: Callable | None = None,
) -> int:
    """Parse, run, print and write; returns the exit status (2 for a usage error).

    ``make_reference(args)`` builds the reference; ``extras(args)``, if given, returns
    ``(extra_metrics, background)``: a ``trace -> dict`` scorer and a map-drawing callable.
    """
    args = build_parser(scenario, description, waypoints).parse_args(argv)
    try:
        names = controller_names(args)
        check_numbers(args)
        config = plant_config(args)
        reference = make_reference(args)
        extra_metrics, background = extras(args) if extras else (None, None)
        out = output_folder(scenario, args.output, args.force)
        learned = [n for n in names if n in registry.names(kind="learned")]
        if learned and args.runtime == "torch":
            one_torch_thread()
        controllers = build_controllers(
            names, options={n: {"runtime": args.runtime} for n in learned}
        )
    except (UsageError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    experiment = Experiment(
        scenario,
        reference,
        config,
        seeds=tuple(range(args.seeds)),
        duration=args.duration,
        settle_time=args.settle_time,
        paper_units=args.paper_units,
        extra_metrics=extra_metrics,
    )
    rows, traces = run_experiment(
        controllers,
        experiment,
        progress=lambda name, seed: print(f"running {name:10s} seed {seed}", file=sys.stderr),
    )
    extra = [k for k in rows[0] if k not in METRIC_COLUMNS]
    tables.print_table(tables.aggregate(rows), [*TERMINAL_METRICS, *extra])
    write_outputs(out, rows, traces, experiment, not args.no_plot, background)
    print(
        f"wrote {out}/ (metrics.csv, summary.md, traces/"
        + ("" if args.no_plot else ", paths.png, errors.png, controls.png")
        + ")"
    )
    return 0
