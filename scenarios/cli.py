"""The command line shared by ``python -m scenarios.square``, ``.lemniscate`` and ``.mine``.

Every option is explained by ``--help``. Output (see the README): a folder with
``metrics.csv`` (one row per controller and seed), ``summary.md`` (mean ± std over seeds),
``traces/<controller>_seed<k>.csv``, PNG plots of paths, errors and controls, and
``run.json``: the conditions, the code fingerprint of each controller and the text of any
terrain, parameters or waypoint file, so that the folder alone says how to reproduce it.

Each run's trace and metrics row are written as soon as it finishes. Running the same
command again on the same ``--output`` resumes: runs already in the folder (same
conditions, same code) are kept and only the missing ones are run; other controllers or
more seeds under the same conditions are added. A folder holding runs under other
conditions is refused; ``--force`` removes the files ``run.json`` lists as written by this
tool (and nothing else) and starts over. The folder is held by one command at a time
(:class:`harness.store.OutputFolder`): a second command on it is refused, naming the first.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

from analysis import plots, tables
from analysis.metrics import METRIC_COLUMNS
from analysis.trace import Trace
from controllers import registry
from harness.commands import UsageError, interruptible
from harness.store import (
    MAX_SEEDS,
    OutputFolder,
    atomic_path,
    check_seed_count,
    command_line,
    write_atomic,
)
from learning.deploy.controller import RUNTIMES
from learning.deploy.integrity import TRUST_HELP, TRUST_OPTION
from plant.disturbances import TRACKS, Disturbances, latency_substeps, slip_step_terrain
from plant.files import BETA_SCALE_RANGE, load_params, load_terrain
from plant.interface import ESTIMATORS, PlantConfig
from plant.params import ModelParams
from plant.terrain import PRESETS, Terrain
from scenarios.experiment import (
    Experiment,
    build_controllers,
    code_fingerprint,
    fingerprint_note,
    run_one,
)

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
#: Longest run, s: two hours of robot time, 72 000 control steps, about 50 MB of trace.
MAX_DURATION = 7200.0
#: Runs longer than this (s of robot time) report their progress every tenth of the run.
LONG_RUN = 600.0
RECORD = "run.json"
#: Figures of the first seed (left out with --no-plot).
FIGURES = ("paths.png", "errors.png", "controls.png")
#: Copies of the input files that make the folder reproducible.
INPUT_COPIES = ("terrain.yaml", "params.yaml", "waypoints.csv")
#: The files of this tool's kind (what ``--force`` without a run.json names, not touches).
OWNED_PATTERNS = (
    "metrics.csv",
    "summary.md",
    *FIGURES,
    *INPUT_COPIES,
    "traces/*_seed*.csv",
)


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
        help=f"controllers to run; registered: {', '.join(registry.names())}; and of each "
        "learned agent its versions <agent>_flat (trained on flat ground), <agent>_seed1, "
        "<agent>_seed2 (its other training seeds); or your own: module:attr or "
        "path/to/file.py:attr (a controller class or factory, see controllers/base.py), or "
        "a trained checkpoint folder path/to/run_folder; the table calls each by its name "
        "(the attr's, the folder's)",
    )
    parser.add_argument(
        "--compare",
        default=None,
        metavar="NAME[,NAME...]",
        help="controllers added to the table as baselines, named as for --controller "
        "(default: nmpc when a learned controller is run, none otherwise)",
    )
    parser.add_argument(TRUST_OPTION, action="store_true", help=TRUST_HELP)
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        help=f"number of seeds (0..N-1, N <= {MAX_SEEDS}); seed k fixes the sensor noise, "
        "outliers and dropouts, the terrain's random unevenness, the EKF's initial estimate "
        "error and the controller's own random stream (reset(seed)), for every controller "
        "alike; every seed starts the robot from the same pose, the paper's 0.3 m sideways "
        "and 0.2 rad off the reference's start",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help=f"run length in s, at most {MAX_DURATION:g} (default: the reference's own)",
    )
    parser.add_argument(
        "--terrain",
        default="flat",
        metavar="PRESET|FILE.yaml",
        help=f"terrain preset ({', '.join(PRESETS)}) or a terrain file (README: 'Your own "
        "terrain and robot')",
    )
    parser.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE.yaml",
        help="the TRUE robot's parameters from a file (a published set or beta b1..b6, "
        "x_c, beta_scale); default: the nominal Pioneer 3-DX",
    )
    parser.add_argument(
        "--beta-scale",
        type=float,
        default=1.0,
        help=f"multiply the TRUE b1 and b2 by this, in [{BETA_SCALE_RANGE[0]:g}, "
        f"{BETA_SCALE_RANGE[1]:g}] (paper 7.8 robustness test; controllers keep the nominal "
        "model)",
    )
    add_disturbance_arguments(parser)
    parser.add_argument(
        "--estimator",
        default="ekf",
        choices=ESTIMATORS,
        help="what the controllers see: the EKF estimate, or the true state (oracle, an ablation)",
    )
    parser.add_argument(
        "--runtime",
        default="auto",
        choices=RUNTIMES,
        help="how learned controllers run their policy: torch (one thread), or onnxruntime "
        "on the checkpoint's exported policy.onnx (python -m learning.export; extra [deploy]); "
        "auto: onnxruntime where it is installed and the export is recorded, else torch",
    )
    parser.add_argument(
        "--settle-time",
        type=float,
        default=10.0,
        help="pos_rmse and pos_max are taken over t >= this, s (below the run length)",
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
            "--speed",
            type=float,
            default=0.3,
            help="reference speed along the path, m/s (at most the robot's input limit)",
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
        help="start over in a non-empty --output folder: remove the files this tool wrote "
        "there (never others); without it, the same command on the same folder resumes",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    return parser


def add_disturbance_arguments(parser) -> None:
    """The disturbance options (:mod:`plant.disturbances`; docs/robustness.md), each
    parsed and checked by :func:`disturbances_of`; their defaults are the nominal plant."""
    group = parser.add_argument_group("disturbances (docs/robustness.md)")
    options = (
        (
            "--latency",
            "S",
            "actuation latency, s, in [0, 0.5], a multiple of 0.025 s: the "
            "robot applies the command issued S s ago",
        ),
        (
            "--track-gain",
            "G",
            "one track runs at G times its commanded speed, G in [0.5, 1] (default 1: no fault)",
        ),
        ("--fault-track", "left|right", "the track of --track-gain (default left)"),
        ("--input-bias", "V,W", "added to the applied speeds: V m/s, W rad/s"),
        (
            "--input-noise",
            "V,W",
            "standard deviations of white noise on the applied speeds "
            "per 0.1-s period: V m/s, W rad/s (seeded)",
        ),
        (
            "--fix-outage",
            "START:LENGTH",
            "no position fix from START s for LENGTH s (5 to 30 s); the EKF predicts through it",
        ),
        ("--heading-drift", "R", "the heading sensor drifts by R rad/s (|R| <= 0.1)"),
        (
            "--sensor-scale",
            "F",
            "every sensor's noise std times F, in [0.1, 10] (the EKF "
            "keeps its nominal noise model)",
        ),
        (
            "--slip-step",
            "T:PRESET_OR_LEVEL",
            "the ground switches at T s to a terrain preset "
            "or to slip ratio LEVEL in [0, 0.95] (longitudinal and yaw)",
        ),
    )
    for flag, metavar, text in options:
        group.add_argument(flag, default=None, metavar=metavar, help=text)


#: Each disturbance option's Disturbances field.
DISTURBANCE_FLAGS = {
    "--latency": "latency",
    "--track-gain": "track_gain",
    "--input-bias": "input_bias",
    "--input-noise": "input_noise",
    "--fix-outage": "fix_outage",
    "--heading-drift": "heading_drift",
    "--sensor-scale": "sensor_scale",
}


def disturbances_of(args, dt: float = 0.1, substeps: int = 4) -> Disturbances:
    """The :class:`Disturbances` of the options; a UsageError naming the option for a bad
    value. ``dt`` and ``substeps`` are the plant's (latency is a multiple of dt / substeps)."""
    levels = {}
    for flag, name in DISTURBANCE_FLAGS.items():
        text = getattr(args, name)
        if text is None:
            continue
        value = _parse_level(flag, text)
        try:
            Disturbances(**{name: value})
            if name == "latency":
                latency_substeps(value, dt, substeps)
        except ValueError as err:
            raise UsageError(f"{flag} {text}: {err}") from None
        levels[name] = value
    track = args.fault_track if args.fault_track is not None else "left"
    if track not in TRACKS:
        raise UsageError(f"--fault-track must be left or right, got {track!r}")
    if args.fault_track is not None and "track_gain" not in levels:
        raise UsageError("--fault-track needs --track-gain (the faulty track's speed factor)")
    return Disturbances(fault_track=track, **levels)


def _parse_level(flag: str, text: str):
    """A number, or for the pair options two numbers (V,W or START:LENGTH)."""
    separator = {"--input-bias": ",", "--input-noise": ",", "--fix-outage": ":"}.get(flag)
    parts = text.split(separator) if separator else [text]
    form = {",": "V,W", ":": "START:LENGTH", None: "a number"}[separator]
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != len(parts) or len(parts) != (2 if separator else 1):
        raise UsageError(f"{flag} needs {form}, got {text!r}")
    if not all(math.isfinite(x) for x in numbers):
        raise UsageError(f"{flag} needs finite numbers, got {text!r}")
    return tuple(numbers) if separator else numbers[0]


def slip_step_of(args, terrain: Terrain) -> Terrain:
    """``terrain`` with the ``--slip-step T:PRESET_OR_LEVEL`` switch added to its schedule."""
    if args.slip_step is None:
        return terrain
    time, _, ground = args.slip_step.partition(":")
    try:
        start = float(time)
    except ValueError:
        start = math.nan
    if not (ground and math.isfinite(start)):
        raise UsageError(f"--slip-step needs T:PRESET_OR_LEVEL (T in s), got {args.slip_step!r}")
    try:
        return slip_step_terrain(terrain, start, ground)
    except ValueError as err:
        raise UsageError(f"--slip-step {args.slip_step}: {err}") from None


def controller_specs(args) -> list[registry.ControllerSpec]:
    """The --controller items followed by the --compare baselines, resolved
    (:func:`controllers.registry.resolve`), without repeats; two items that would share a
    table name are refused."""
    specs = [_resolve(item) for item in _split_names(args.controller, "--controller")]
    if args.compare is None:
        learned = any(spec.kind in registry.TRAINED_KINDS for spec in specs)
        compare = [LEARNED_DEFAULT_BASELINE] if learned else []
    else:
        compare = _split_names(args.compare, "--compare") if args.compare else []
    by_name = {}
    for spec in specs + [_resolve(item) for item in compare]:
        other = by_name.setdefault(spec.name, spec)
        if other.entry_point != spec.entry_point or other.checkpoint != spec.checkpoint:
            raise UsageError(
                f"{other.spec!r} and {spec.spec!r} would both be called {spec.name!r} in the "
                "table; rename one of them"
            )
    return list(by_name.values())


def _resolve(item: str) -> registry.ControllerSpec:
    try:
        return registry.resolve(item)
    except (registry.UnknownControllerError, registry.ControllerSpecError) as err:
        raise UsageError(str(err)) from None


def _split_names(text: str, option: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"{option} needs at least one controller name")
    return names


def plant_config(args) -> tuple[PlantConfig, dict[str, str]]:
    """The true plant of ``--terrain``, ``--params``, ``--beta-scale``, ``--estimator``,
    ``--slip-step`` and the disturbance options, and the text of the terrain and
    parameters files used (by output file name)."""
    files = {}
    if _is_file_option(args.terrain):
        terrain, files["terrain.yaml"] = load_terrain(Path(args.terrain))
    elif args.terrain in PRESETS:
        terrain = Terrain.from_preset(args.terrain)
    else:
        raise UsageError(
            f"unknown terrain preset {args.terrain!r}; presets: {', '.join(PRESETS)}, "
            "or a terrain file FILE.yaml"
        )
    params, scale = ModelParams(), 1.0
    if args.params is not None:
        params, scale, files["params.yaml"] = load_params(args.params)
        if scale != 1.0 and args.beta_scale != 1.0:
            raise UsageError(
                f"--beta-scale {args.beta_scale} and beta_scale {scale} in {args.params}: "
                "give only one of them"
            )
    scale = scale if args.beta_scale == 1.0 else args.beta_scale
    config = PlantConfig(
        params=params.scaled(scale) if scale != 1.0 else params,
        terrain=slip_step_of(args, terrain),
        estimator=args.estimator,
        disturbances=disturbances_of(args),
    )
    return config, files


def _is_file_option(value: str) -> bool:
    return value.endswith((".yaml", ".yml")) or "/" in value


def one_torch_thread() -> None:
    """One torch thread: a control step's networks are tiny, and on a busy machine a second
    thread waits for a core (a two-thread default once made td3_lstm's median step 39 ms)."""
    import torch

    torch.set_num_threads(1)


def check_numbers(args) -> None:
    """Bounds on every number option, checked before any work; each message names the
    value and the allowed range."""
    check_seed_count(args.seeds)
    if args.duration is not None and not 0 < args.duration <= MAX_DURATION:
        raise UsageError(
            f"--duration must be a positive number of seconds up to {MAX_DURATION:g}, "
            f"got {args.duration}"
        )
    if not (math.isfinite(args.settle_time) and args.settle_time >= 0):
        raise UsageError(f"--settle-time must be a finite time >= 0 s, got {args.settle_time}")
    low, high = BETA_SCALE_RANGE
    if not low <= args.beta_scale <= high:
        raise UsageError(f"--beta-scale must be in [{low:g}, {high:g}], got {args.beta_scale}")
    if getattr(args, "speed", None) is not None and not (
        math.isfinite(args.speed) and args.speed > 0
    ):
        raise UsageError(f"--speed must be > 0 m/s, got {args.speed}")


def check_run(args, reference, config: PlantConfig) -> float:
    """``--speed`` against the robot's input limit, then the run length (s) against
    ``MAX_DURATION`` and ``--settle-time`` against the last sample time; returns the
    run length."""
    v_max = config.params.limits.v_max
    if getattr(args, "speed", None) is not None and args.speed > v_max:
        raise UsageError(
            f"--speed {args.speed:g} m/s exceeds the robot's limit: it must be in "
            f"(0, {v_max:g}] m/s"
        )
    length = float(reference.duration if args.duration is None else args.duration)
    if not 0 < length <= MAX_DURATION:
        raise UsageError(
            f"the reference lasts {length:g} s; runs are limited to {MAX_DURATION:g} s "
            "(give --duration)"
        )
    last = (round(length / config.dt) - 1) * config.dt
    if args.settle_time > last:
        raise UsageError(
            f"--settle-time ({args.settle_time:g} s) must be at most the last sample time "
            f"({last:.1f} s of the {length:g}-s run)"
        )
    return length


def output_folder(scenario: str, output: Path | None) -> Path:
    """``--output``, or a new ``runs/<scenario>_<YYYYmmdd-HHMMSS>[_k]/``."""
    if output is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        output = Path("runs") / f"{scenario}_{stamp}"
        suffix = 1
        while output.exists():
            output = Path("runs") / f"{scenario}_{stamp}_{suffix}"
            suffix += 1
    return output


def open_run_folder(
    store: OutputFolder, force: bool, conditions: dict, specs: dict
) -> tuple[list, dict]:
    """Open ``store`` for ``conditions`` (:meth:`OutputFolder.open`: resume, start, or with
    ``force`` restart); returns the metric rows already there that this command keeps
    (same conditions, same code, trace present) and their controllers' fingerprints.
    ``specs`` are this command's resolved controllers, by table name."""
    previous = store.open(conditions, force)
    if previous is None:
        return [], {}
    fingerprints = previous.get("fingerprints", {})
    items = {**previous.get("controllers", {}), **{n: s.spec for n, s in specs.items()}}
    kept = [
        row
        for row in _read_rows(store.folder)
        if _still_valid(row["controller"], fingerprints, items.get(row["controller"]))
        and store.owns(trace_path(row["controller"], row["seed"]))
        and (store.folder / trace_path(row["controller"], row["seed"])).is_file()
    ]
    return kept, {r["controller"]: fingerprints[r["controller"]] for r in kept}


def _read_rows(out: Path) -> list[dict]:
    path = out / "metrics.csv"
    if not path.is_file():
        return []
    try:
        return tables.read_metrics_csv(path)
    except (OSError, ValueError, KeyError) as err:
        print(f"warning: {path} is unreadable ({err}); its runs are redone", file=sys.stderr)
        return []


def _still_valid(controller: str, fingerprints: dict, item: str | None) -> bool:
    """True if ``controller``'s rows were computed by its current code; ``item`` is the
    --controller item it came from (None: a registered name)."""
    if item is None and controller not in registry.names(versions=True):
        return False
    try:
        return fingerprints.get(controller) == code_fingerprint(item or controller)
    except (registry.UnknownControllerError, registry.ControllerSpecError):
        return False  # an own controller that no longer resolves: its rows are not kept


def trace_name(controller: str, seed: int) -> str:
    return f"{controller}_seed{seed}.csv"


def trace_path(controller: str, seed: int) -> str:
    """A run's trace, relative to the output folder."""
    return f"traces/{trace_name(controller, seed)}"


def claim_files(store: OutputFolder, todo, files: dict, plot: bool) -> None:
    """Claim in the record, before any run, every file this command may write: the metrics,
    summary, figures, input copies and the traces of ``todo``; refused if one of them is
    the user's."""
    names = ["metrics.csv", "summary.md", *(FIGURES if plot else ()), *files]
    store.claim([*names, *(trace_path(n, s) for n, s in todo)])
    (store.folder / "traces").mkdir(exist_ok=True)


def write_record(store: OutputFolder, fingerprints: dict, files: dict, items: dict) -> None:
    """Copies of the terrain, parameters and waypoint files and ``run.json`` (conditions,
    code fingerprints, command, commit, files, and the ``--controller`` item of each own
    controller by its table name), so the folder alone can reproduce its runs."""
    for name, text in files.items():
        write_atomic(store.folder / name, text)
    store.save(fingerprints=fingerprints, controllers=items)


def write_metrics(out: Path, rows: list[dict]) -> None:
    """``metrics.csv`` of ``rows``, replaced whole (never half-written)."""
    with atomic_path(out / "metrics.csv") as temporary:
        tables.write_metrics_csv(rows, temporary)


def write_summary(
    out: Path, rows, experiment: Experiment, plot: bool, background: Callable | None
) -> None:
    """``summary.md`` over every row in the folder and, if ``plot``, the figures of the
    first seed's traces."""
    groups = tables.aggregate(rows)
    extra = [k for k in rows[0] if k not in METRIC_COLUMNS and k not in experiment.labels]
    seeds = sorted({r["seed"] for r in rows})
    summary = [
        f"# {experiment.name}: {len(seeds)} seed(s), terrain "
        f"{experiment.plant.terrain.name}, true params {experiment.plant.params.name}, "
        f"estimator {experiment.plant.estimator}, disturbances "
        f"{experiment.plant.disturbances.describe()}",
        "",
        "Mean ± std over seeds; SI units"
        + (" (paper units for IAE..ITSE)" if experiment.paper_units else "")
        + ".",
        "",
        tables.render_markdown(groups, [*METRIC_COLUMNS[3:], *extra]),
    ]
    write_atomic(out / "summary.md", "\n".join(summary) + "\n")
    if plot:
        names = list(dict.fromkeys(r["controller"] for r in rows if r["seed"] == seeds[0]))
        first_seed = [Trace.from_csv(out / "traces" / trace_name(n, seeds[0])) for n in names]
        plots.plot_paths(
            first_seed,
            out / "paths.png",
            background=background,
            title=f"{experiment.name}, seed {seeds[0]}",
        )
        plots.plot_errors(first_seed, out / "errors.png")
        plots.plot_controls(first_seed, out / "controls.png")


def conditions_of(scenario: str, args, config: PlantConfig, length: float, files: dict) -> dict:
    """Everything but the controllers and seeds that determines this command's runs."""
    return {
        "scenario": scenario,
        "terrain": files.get("terrain.yaml", args.terrain),
        "params": files.get("params.yaml", config.params.name),
        "true_params": config.params.name,
        "beta": list(config.params.beta),
        "x_c": config.params.x_c,
        "estimator": args.estimator,
        "runtime": args.runtime,
        "duration": length,
        "settle_time": args.settle_time,
        "paper_units": args.paper_units,
        "speed": getattr(args, "speed", None),
        "waypoints": files.get("waypoints.csv"),
        "disturbances": config.disturbances.as_dict(),
        "slip_step": args.slip_step,
    }


@interruptible
def run_cli(
    scenario: str,
    description: str,
    make_reference: Callable,
    argv=None,
    waypoints: bool = False,
    extras: Callable | None = None,
) -> int:
    """Parse, run (each run written as it finishes), print and write; returns the exit
    status: 0, 2 for a usage error, 1 if a run failed, 130 if interrupted.

    ``make_reference(args)`` builds the reference; ``extras(args)``, if given, returns
    ``(extra_metrics, background)``: a ``trace -> dict`` scorer and a map-drawing callable.
    """
    parser = build_parser(scenario, description, waypoints)
    args = parser.parse_args(argv)
    command = command_line(parser.prog, sys.argv[1:] if argv is None else argv)
    with ExitStack() as held:  # the output folder's lock, until the last file is written
        try:
            specs = {spec.name: spec for spec in controller_specs(args)}
            names = list(specs)
            check_numbers(args)
            config, files = plant_config(args)
            reference = make_reference(args)
            length = check_run(args, reference, config)
            if getattr(args, "waypoints", None) is not None:
                files["waypoints.csv"] = args.waypoints.read_text(encoding="utf-8-sig")
            extra_metrics, background = extras(args) if extras else (None, None)
            conditions = conditions_of(scenario, args, config, length, files)
            seeds = tuple(range(args.seeds))
            experiment = Experiment(
                scenario,
                reference,
                config,
                seeds=seeds,
                duration=args.duration,
                settle_time=args.settle_time,
                paper_units=args.paper_units,
                extra_metrics=extra_metrics,
            )
            folder = output_folder(scenario, args.output)
            store = held.enter_context(
                OutputFolder(folder, RECORD, "scenarios", OWNED_PATTERNS, command)
            )
            kept, fingerprints = open_run_folder(store, args.force, conditions, specs)
            done = {(r["controller"], r["seed"]) for r in kept}
            todo = [(n, s) for n in names for s in seeds if (n, s) not in done]
            controllers = _build(todo, specs, args.runtime, args.trust)
            claim_files(store, todo, files, not args.no_plot)
        except (UsageError, ValueError, FileNotFoundError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        fingerprints.update({n: code_fingerprint(specs[n]) for n in names})
        for name in names:
            if note := fingerprint_note(specs[name]):
                print(f"note: {name}'s runs are always redone: {note}", file=sys.stderr)
        write_record(
            store, fingerprints, files, {n: s.spec for n, s in specs.items() if s.spec != n}
        )
        return run_all(folder, controllers, todo, kept, names, experiment, length, args, background)


def _build(todo, specs: dict, runtime: str, trust: bool) -> dict:
    """The controllers of the runs to do, by table name (learned ones on ``runtime``;
    ``trust`` silences the notice for checkpoints outside the shipped folders)."""
    pending = list(dict.fromkeys(n for n, _ in todo))
    learned = [n for n in pending if specs[n].kind in registry.TRAINED_KINDS]
    if learned and runtime != "onnx":  # auto may fall back to torch
        one_torch_thread()
    options = {n: {"runtime": runtime, "trust": trust} for n in learned}
    return build_controllers([specs[n].spec for n in pending], options=options)


def run_all(out, controllers, todo, kept, names, experiment, length, args, background) -> int:
    """Run ``todo``, then write the metrics of every run in the folder (``kept`` and the
    new ones), the terminal table, the summary and the figures; the exit status."""
    total = len(names) * len(experiment.seeds)
    print(
        f"{total} runs: {total - len(todo)} already in {out}/, {len(todo)} to run",
        file=sys.stderr,
    )
    rows = list(kept)
    status = run_and_write(controllers, todo, experiment, length, out, rows)
    if status != 0:
        return status
    rows = order_rows(rows, names)
    write_metrics(out, rows)
    extra = [k for k in rows[0] if k not in METRIC_COLUMNS]
    tables.print_table(tables.aggregate(rows), [*TERMINAL_METRICS, *extra])
    write_summary(out, rows, experiment, not args.no_plot, background)
    print(
        f"wrote {out}/ (metrics.csv, summary.md, run.json, traces/"
        + ("" if args.no_plot else ", paths.png, errors.png, controls.png")
        + ")"
    )
    return 0


def run_and_write(controllers, todo, experiment, length: float, out: Path, rows) -> int:
    """Run each (controller, seed) of ``todo``, writing its trace and the metrics (``rows``
    plus it) as it finishes; returns 0, or 1 / 130 with a message after a failure / Ctrl-C."""
    current = None
    try:
        for k, (name, seed) in enumerate(todo, start=1):
            current = (name, seed)
            print(f"run {k}/{len(todo)}: {name} seed {seed}", file=sys.stderr)
            progress = _progress(name, seed, length) if length > LONG_RUN else None
            row, trace = run_one(controllers[name], experiment, seed, progress)
            trace.to_csv(out / "traces" / trace_name(name, seed))
            rows.append(row)
            write_metrics(out, rows)
    except KeyboardInterrupt:
        print(
            f"interrupted during {current[0]} seed {current[1]}: {len(rows)} finished run(s) "
            f"kept in {out}/; run the same command again to do the rest",
            file=sys.stderr,
        )
        return 130
    except Exception as err:  # a failed run keeps the finished ones; the message names it
        print(
            f"error: run {current[0]} seed {current[1]} failed ({type(err).__name__}: {err}); "
            f"{len(rows)} finished run(s) kept in {out}/; run the same command again to "
            "retry the rest",
            file=sys.stderr,
        )
        return 1
    return 0


def _progress(name: str, seed: int, length: float) -> Callable[[int, int], None]:
    tic = time.perf_counter()

    def report(k: int, n: int) -> None:
        if k:
            print(
                f"  {name} seed {seed}: {100 * k // n} % (t = {length * k / n:.0f} of "
                f"{length:.0f} s, {time.perf_counter() - tic:.0f} s elapsed)",
                file=sys.stderr,
            )

    return report


def order_rows(rows: list[dict], names: list[str]) -> list[dict]:
    """Rows by controller (this command's order first, then the folder's others), seed."""
    order = {n: k for k, n in enumerate(dict.fromkeys([*names, *(r["controller"] for r in rows)]))}
    return sorted(rows, key=lambda r: (order[r["controller"]], r["seed"]))
