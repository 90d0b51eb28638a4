"""Tune an agent's hyperparameters with Optuna: ``python -m learning.tune --agent NAME``.

Usage::

    python -m learning.tune --agent td3 --trials 40                # learning/configs/td3.yaml
    python -m learning.tune --agent td3 --trials 20 --steps 40000 --n-envs 4
    python -m learning.tune --agent td3 --study-name td3-a --storage postgresql://u:p@db/optuna

Search. TPE (``optuna.samplers.TPESampler(seed=--seed)``) over the distributions of
``--search`` (default ``learning/configs/search/<agent>.yaml``: dotted paths into the run
config, e.g. ``algorithm.gamma: {type: categorical, choices: [0.9, 0.95]}``;
:func:`load_search_space`), every other field as in ``--config``. Each trial trains the
sampled config through :class:`learning.training.trainer.Trainer`, exactly as ``learning.train``
would, into ``<out>/<study>/trials/trial-<N>/``: each study has its own folder under
``--out`` (default ``train_runs/tune``), so two studies never share trial folders or a
``best.yaml``, and each trial holds its folder's lock while it trains.

Objective (minimised): the worst pos_rmse (m, after 10 s) over seeds and over the two nominal
scenarios in the trainer's final evaluation of the trial's best checkpoint
(``train.final_seeds``, nominal plant, EKF in the loop). Pruning: at every periodic
evaluation the trial reports the worst pos_rmse over ``train.eval_seeds`` and scenarios
at that step; ``--pruner median`` (default, after 2 complete trials) or ``halving``
(successive halving) stops trials that fall behind there.

Distributed. The study lives in ``--storage``: by default an Optuna journal file
``<out>/<study>/journal.log`` (a file several processes on one machine, or on a shared file
system, can append to); an RDB URL (``sqlite:///tune.db``, ``postgresql://...``) works
across machines. Several ``learning.tune`` processes with the same ``--study-name`` and
``--storage`` share the work, each running its own ``--trials`` (give each its own
``--seed`` so their first random trials differ).

Outputs in ``<out>/<study>/``, rewritten whole (``os.replace``) from the whole study when a
process finishes: ``best.yaml`` (the best
trial's full run config: ``python -m learning.train --agent NAME --config best.yaml``
trains it), ``trials.csv`` (one row per trial: number, state, value, its parameters) and
``history.png`` (objective per trial and the best so far). Bad input prints ``error: ...``
and exits with status 2; Ctrl-C stops after writing the outputs (status 130).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from functools import partial
from pathlib import Path

import yaml

from harness.commands import UsageError, interruptible
from harness.store import atomic_path, write_atomic
from harness.userfiles import clip, read_json, read_yaml, require_type, shorten
from learning.algos.table import AGENTS
from learning.config import CONFIG_DIR, ConfigError, load_run_config, parse_run_config, to_dict

SPEC_KEYS = {
    "float": {"type", "low", "high", "log", "step"},
    "int": {"type", "low", "high", "log", "step"},
    "categorical": {"type", "choices"},
}
OPTUNA_MISSING = 'Optuna is not installed: install the tune extra, pip install -e ".[tune]"'


def load_search_space(path, base: dict) -> dict[str, dict]:
    """The ``params`` mapping of a search-space YAML, checked against the run config ``base``.

    Every key must be a dotted path to an existing scalar field of ``base`` (the config as
    :func:`learning.config.to_dict` writes it); every value ``{type: float|int, low, high,
    log?, step?}`` or ``{type: categorical, choices: [...]}``, each bound and choice one the
    run config accepts at that path. Raises ConfigError naming the path, the key, the
    expected type and the value otherwise.
    """
    data = read_yaml(path, error=ConfigError)
    if not isinstance(data, dict) or set(data) != {"params"} or not data["params"]:
        raise ConfigError(f"{path}: expected one key 'params' mapping paths to distributions")
    if not isinstance(data["params"], dict):
        raise ConfigError(f"{path}: params: expected a mapping, got {clip(data['params'])}")
    for key, spec in data["params"].items():
        where = f"{path}: {key}"
        _lookup(base, key, where)
        check_distribution(spec, where)
        values = spec["choices"] if spec["type"] == "categorical" else [spec["low"], spec["high"]]
        for value in values:
            try:
                parse_run_config(apply(base, {key: value}))
            except ConfigError as error:
                raise ConfigError(
                    f"{where}: the run config refuses {clip(value)}: {error}"
                ) from None
    return data["params"]


def check_distribution(spec, where: str) -> None:
    """ConfigError unless ``spec`` is one distribution of the module docstring, its entries
    of the right types (numbers finite, ``low < high``, ``step > 0``, ``log`` with
    ``low > 0`` and without ``step``, ``choices`` a non-empty list of scalars)."""
    kind = spec.get("type") if isinstance(spec, dict) else None
    if kind not in SPEC_KEYS:
        raise ConfigError(
            f"{where}: 'type' must be one of {', '.join(SPEC_KEYS)}, got {clip(kind)}"
        )
    unknown = set(spec) - SPEC_KEYS[kind]
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {clip(sorted(unknown))} for type {kind}")
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, list) or not choices:
            raise ConfigError(f"{where}: choices: expected a non-empty list, got {clip(choices)}")
        for choice in choices:
            if not isinstance(choice, (str, int, float, bool)) or choice != choice:
                raise ConfigError(f"{where}: choices: expected numbers or text, got {clip(choice)}")
        return
    number = (int,) if kind == "int" else (int, float)
    for name in ("low", "high", "step"):
        if name in spec or name != "step":
            require_type(
                spec.get(name), number, f"{where}: {name}", f"a finite {kind}", ConfigError
            )
            if not math.isfinite(spec[name]):
                raise ConfigError(f"{where}: {name}: expected a finite {kind}, got {spec[name]}")
    if not spec["low"] < spec["high"]:
        raise ConfigError(f"{where}: needs low < high, got {spec['low']} and {spec['high']}")
    if "step" in spec and not spec["step"] > 0:
        raise ConfigError(f"{where}: step: expected a number > 0, got {spec['step']}")
    log = spec.get("log", False)
    require_type(log, bool, f"{where}: log", "true or false", ConfigError)
    if log and (spec["low"] <= 0 or "step" in spec):
        raise ConfigError(f"{where}: log: needs low > 0 and no step, got {clip(spec)}")


def _lookup(config: dict, dotted: str, where: str):
    node = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{where}: no such field in the run config")
        node = node[part]
    if isinstance(node, (dict, list)):
        raise ConfigError(f"{where}: not a scalar field")
    return node


def suggest(trial, space: dict[str, dict]) -> dict:
    """One value per search-space path, drawn by ``trial`` (``{path: value}``)."""
    values = {}
    for key, spec in space.items():
        options = {k: v for k, v in spec.items() if k != "type"}
        if spec["type"] == "categorical":
            values[key] = trial.suggest_categorical(key, options["choices"])
        elif spec["type"] == "int":
            values[key] = trial.suggest_int(key, **options)
        else:
            values[key] = trial.suggest_float(key, **options)
    return values


def apply(base: dict, values: dict) -> dict:
    """A copy of the config ``base`` with each dotted path set to its value."""
    config = json.loads(json.dumps(base))
    for key, value in values.items():
        *parents, leaf = key.split(".")
        node = config
        for part in parents:
            node = node[part]
        node[leaf] = value
    return config


def worst_pos_rmse(row: dict) -> float:
    """max over scenarios of an evaluation row's worst-seed pos_rmse, m."""
    return max(row["lemniscate_pos_rmse"], row["square_pos_rmse"])


def report_evaluation(trial, row: dict) -> None:
    """Report a periodic evaluation to Optuna; raise TrialPruned when the pruner says so."""
    import optuna

    value = worst_pos_rmse(row)
    trial.report(value if math.isfinite(value) else math.inf, step=int(row["steps"]))
    if trial.should_prune():
        raise optuna.TrialPruned(f"pruned at {row['steps']} steps (worst pos_rmse {value:.3f} m)")


def objective(trial, base: dict, space: dict, out: Path) -> float:
    """Train one sampled config; the worst pos_rmse (m) of its final evaluation."""
    from learning.training.trainer import Trainer

    data = apply(base, suggest(trial, space))
    config = parse_run_config(data, f"trial {trial.number}")
    name = f"trial-{trial.number:04d}"
    trial.set_user_attr("config", to_dict(config))
    trial.set_user_attr("folder", str(out / "trials" / name))
    trainer = Trainer(
        config,
        out / "trials" / name,
        out / "work" / name,
        {},
        on_evaluation=partial(report_evaluation, trial),
    )
    if trainer.run(f"python -m learning.tune (trial {trial.number})") != 0:
        raise KeyboardInterrupt  # the trainer caught Ctrl-C and saved; stop the study too
    manifest = read_json(out / "trials" / name / "manifest.json")
    return max(manifest["evaluation"]["worst"].values())


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.tune",
        description="Tune an agent's hyperparameters with Optuna (TPE, pruning).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--agent", required=True, choices=list(AGENTS))
    parser.add_argument("--config", help="base run config (default learning/configs/<agent>.yaml)")
    parser.add_argument(
        "--search", help="search space (default learning/configs/search/<agent>.yaml)"
    )
    parser.add_argument("--trials", type=int, default=20, help="trials this process runs")
    parser.add_argument("--timeout", type=float, help="start no trial after this many s")
    parser.add_argument("--study-name", default=None, help="default tune-<agent>")
    parser.add_argument("--storage", default=None, help="journal file or RDB URL")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("train_runs/tune"),
        help="parent folder: the study writes into <out>/<study-name>/",
    )
    parser.add_argument("--steps", type=int, default=None, help="override train.total_steps")
    parser.add_argument("--n-envs", type=int, default=None, help="override train.n_envs")
    parser.add_argument("--pruner", choices=("median", "halving", "none"), default="median")
    parser.add_argument("--seed", type=int, default=0, help="TPE sampler seed")
    args = parser.parse_args(argv)
    for name in ("trials", "steps", "n_envs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer")
    if args.timeout is not None and not args.timeout > 0:
        parser.error("--timeout must be positive")
    args.study_name = args.study_name or f"tune-{args.agent}"
    if not args.study_name.replace("-", "").replace("_", "").replace(".", "").isalnum():
        parser.error("--study-name may hold only letters, digits, '-', '_' and '.'")
    args.folder = args.out / args.study_name
    return args


def base_config(args) -> dict:
    """The run config every trial starts from, as plain data (with --steps, --n-envs)."""
    config = load_run_config(args.config or CONFIG_DIR / f"{args.agent}.yaml")
    if config.agent != args.agent:
        raise ConfigError(f"config is for agent {config.agent!r}, not {args.agent!r}")
    data = to_dict(config)
    if args.steps is not None:
        data["train"]["total_steps"] = args.steps
    if args.n_envs is not None:
        data["train"]["n_envs"] = args.n_envs
    return to_dict(parse_run_config(data))


def make_storage(spec: str | None, out: Path):
    """An Optuna storage: an RDB URL (opened here, so that a bad one is reported before any
    work), else a journal file (default in ``out``); UsageError naming what to check."""
    import optuna
    from optuna.storages.journal import JournalFileBackend

    if spec and "://" in spec:
        try:
            return optuna.storages.RDBStorage(spec)
        except Exception as error:  # SQLAlchemy's many error types, one line for the user
            raise UsageError(
                f"--storage {shown_url(spec)}: cannot open the database "
                f"({type(error).__name__}: {shorten(str(error))}); check the URL's scheme "
                "(sqlite:///FILE, postgresql://USER@HOST/DB), that its driver is installed, "
                "and that the database or the sqlite file's folder exists and is reachable"
            ) from None
    path = Path(spec) if spec else out / "journal.log"
    if path.exists() and not path.is_file():
        raise UsageError(f"--storage {path}: not a regular file (a journal file is expected)")
    try:
        return optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    except OSError as error:
        raise UsageError(
            f"--storage {path}: cannot open the journal file ({error.strerror})"
        ) from None


def shown_url(url: str) -> str:
    """``url`` with its password hidden (``***``), clipped, for messages."""
    from sqlalchemy.engine import make_url

    try:
        url = make_url(url).render_as_string(hide_password=True)
    except Exception:  # unparsable: shown as given (it has no password SQLAlchemy can find)
        pass
    return shorten(url)


def make_pruner(name: str):
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    return optuna.pruners.NopPruner()


def write_outputs(study, out: Path) -> Path | None:
    """``trials.csv``, ``history.png`` and (if a trial completed) ``best.yaml``."""
    import optuna

    trials = study.get_trials(deepcopy=False)
    params = sorted({key for t in trials for key in t.params})
    with atomic_path(out / "trials.csv") as temporary, temporary.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["number", "state", "value", "duration_s", *params, "folder"])
        for t in trials:
            duration = t.duration.total_seconds() if t.duration else ""
            writer.writerow(
                [t.number, t.state.name, "" if t.value is None else t.value, duration]
                + [t.params.get(key, "") for key in params]
                + [t.user_attrs.get("folder", "")]
            )
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    plot_history(complete, out / "history.png")
    if not complete:
        return None
    best = min(complete, key=lambda t: t.value)
    path = out / "best.yaml"
    header = f"# best of study {study.study_name!r}: trial {best.number}, objective "
    header += f"{best.value:.4f} m (worst pos_rmse of the final evaluation)\n"
    write_atomic(path, header + yaml.safe_dump(best.user_attrs["config"], sort_keys=False))
    return path


def plot_history(complete: list, path: Path) -> None:
    """Objective of each complete trial against its number, with the best so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numbers = [t.number for t in complete]
    values = [t.value for t in complete]
    best = [min(values[: i + 1]) for i in range(len(values))]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(numbers, values, "o", label="trial")
    ax.step(numbers, best, where="post", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("worst pos_rmse (m)")
    ax.set_title("optimisation history")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@interruptible
def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    args = parse_args(argv)
    try:
        import optuna
    except ImportError:
        print(f"error: {OPTUNA_MISSING}", file=sys.stderr)
        return 2
    try:
        base = base_config(args)
        space = load_search_space(args.search or CONFIG_DIR / "search" / f"{args.agent}.yaml", base)
        storage = make_storage(args.storage, args.folder) if args.storage else None
        for folder in ("trials", "work"):  # not locked: the study's other tuners share it
            (args.folder / folder).mkdir(parents=True, exist_ok=True)
        study = optuna.create_study(
            study_name=args.study_name,
            storage=storage or make_storage(None, args.folder),
            sampler=optuna.samplers.TPESampler(seed=args.seed),
            pruner=make_pruner(args.pruner),
            direction="minimize",
            load_if_exists=True,
        )
    except (ConfigError, UsageError, OSError, ValueError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    status = 0
    try:
        study.optimize(
            partial(objective, base=base, space=space, out=args.folder),
            n_trials=args.trials,
            timeout=args.timeout,
        )
    except KeyboardInterrupt:
        status = 130
    except ConfigError as error:  # a sampled combination the config rejects
        print(f"error: {error}; narrow the search space", file=sys.stderr)
        status = 2
    except UsageError as error:  # a trial folder held by another process
        print(f"error: {error}", file=sys.stderr)
        status = 2
    best = write_outputs(study, args.folder)
    print(f"study {args.study_name}: {len(study.trials)} trials; outputs in {args.folder}/")
    if best is not None:
        print(f"best trial {study.best_trial.number}: {study.best_value:.4f} m -> {best}")
    return status
