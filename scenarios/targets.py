"""The targets the fair fight and the hybrids set, checked against a suite's rows.

The suite's report (:mod:`scenarios.suite_report`) gives each target its threshold, the
controller that comes closest, its values and whether the target is met, so that the
verdicts come from the runs, never from a hand-typed number. pos_rmse and pos_iae are the
metrics of :mod:`analysis.metrics` (m and m s over t >= 10 s). A learned agent is a
training line (:func:`controllers.agents.training_line`: ``td3`` with its seeds, ``td3_paths``
with its seeds); on the tests run over training seeds (``lemniscate``, ``square``,
``memory``) its value is the mean over its training seeds of each seed's mean over the
evaluation seeds, elsewhere (``mine``, ``unseen``) the mean over the runs of seed 0.

Targets of the fair fight (all learned lines compete, the study's and the fair fight's; the
hybrids do not):

- ``memory <= nmpc``: on the memory test (slippery uneven ground, true b1, b2 at +25 %) one
  learned agent at most the nominal NMPC's pos_rmse on both references;
- ``memory <= 1.5 nmpc_adaptive``: the same against 1.5 times the adaptive NMPC's;
- ``nominal``: one learned agent at most 0.025 m (lemniscate) and 0.035 m (square);
- ``worst seed``: every fair-fight agent's worst training seed at most 0.10 / 0.15 m on the
  nominal references;
- ``LSTM <= MLP``: on the memory test each fair-fight LSTM agent's pos_iae at most its MLP
  version's, in at least 3 of the 4 pairs on each reference;
- ``mine``, ``unseen``: one learned agent within 1.25 times the NMPC's pos_rmse.

Targets of the hybrids: each residual agent at most the NMPC on every test and variant run,
and at most the adaptive NMPC on the memory test on one reference; each distilled policy
within 1.3 times its teacher (the adaptive NMPC) on the nominal references and the memory
test. A hybrid is a training line too (``nmpc_distilled`` with ``nmpc_distilled_seed1``, ...):
its value on each test is the mean over its training seeds of each seed's mean.
"""

from __future__ import annotations

import numpy as np

from analysis import tables
from controllers import registry
from controllers.agents import (
    ALGORITHMS,
    DISTILLED_AGENTS,
    HYBRIDS,
    RESIDUAL_AGENTS,
    training_line,
)

#: The nominal references' tests and the memory test's variants, (test, variant) each.
NOMINAL = (("lemniscate", "nominal"), ("square", "nominal"))
MEMORY = (("memory", "lemniscate"), ("memory", "square"))
#: The fair fight's thresholds (m).
NOMINAL_RMSE = (0.025, 0.035)
WORST_SEED_RMSE = (0.10, 0.15)
ADAPTIVE_FACTOR = 1.5
ROUTE_FACTOR = 1.25
DISTILLED_FACTOR = 1.3
LSTM_PAIRS_NEEDED = 3


def line_of(name: str) -> tuple[str, int] | None:
    """The training line and seed of a registered learned or hybrid name (``td3_seed2`` ->
    ``("td3", 2)``, ``td3_paths`` -> ``("td3_paths", 0)``, ``nmpc_distilled_seed1`` ->
    ``("nmpc_distilled", 1)``; :func:`controllers.agents.training_line`), None for anything
    else (classical controllers, flat-trained versions, a controller of one's own)."""
    if name not in registry.names(versions=True, hybrids=True):
        return None
    return training_line(name)


def agent_line(name: str) -> bool:
    """Whether ``name`` heads or belongs to a learned agent's training line (not a hybrid's)."""
    line = line_of(name)
    return line is not None and line[0] not in HYBRIDS


def line_values(rows_by_test: dict, metric: str) -> dict[tuple, tables.NestedStats]:
    """(test, variant, line head) -> ``metric`` over the line's training seeds, for the
    learned agents' lines (not the hybrids')."""
    rows = [
        {**row, "line": line[0], "training_seed": line[1]}
        for test in ("lemniscate", "square", "memory")
        for row in rows_by_test.get(test, [])
        if (line := line_of(row["controller"])) and line[0] not in HYBRIDS
    ]
    by = ("test", "variant", "line")
    stats = tables.aggregate_nested(rows, by, "training_seed", metric)
    return {tuple(g.key[k] for k in by): g for g in stats}


def run_means(rows_by_test: dict, metric: str = "pos_rmse") -> dict[tuple, float]:
    """(test, variant, controller) -> mean of ``metric`` over its runs."""
    values: dict[tuple, list] = {}
    for test, rows in rows_by_test.items():
        for row in rows:
            values.setdefault((test, row["variant"], row["controller"]), []).append(row[metric])
    return {key: float(np.mean(v)) for key, v in values.items()}


def line_means(rows_by_test: dict, metric: str = "pos_rmse") -> dict[tuple, tuple[float, int]]:
    """(test, variant, line head) -> (mean over the line's training seeds of each seed's mean
    of ``metric``, the number of seeds); a controller outside any line under its own name."""
    seeds: dict[tuple, list] = {}
    for (test, variant, name), value in run_means(rows_by_test, metric).items():
        head = (line_of(name) or (name, 0))[0]
        seeds.setdefault((test, variant, head), []).append(value)
    return {key: (float(np.mean(v)), len(v)) for key, v in seeds.items()}


def _closest(candidates: dict[str, tuple], thresholds: tuple) -> tuple[str, tuple, float]:
    """The candidate whose worst ratio value / threshold is smallest: (name, values, ratio)."""
    ratios = {n: max(v / t for v, t in zip(vals, thresholds)) for n, vals in candidates.items()}
    best = min(ratios, key=ratios.get)
    return best, candidates[best], ratios[best]


def _row(target: str, threshold: str, who: str, values: str, met: bool) -> str:
    return f"| {target} | {threshold} | {who} | {values} | {'met' if met else 'missed'} |"


def _pair(values) -> str:
    return " / ".join(f"{v:.4f}" for v in values)


def _seeds(stats: dict, key: tuple) -> int:
    return len(stats[key].unit_means)


def _best_line_row(stats, conditions, thresholds, target, label) -> str | None:
    heads = {k[2] for k in stats}
    candidates = {
        h: tuple(stats[(*c, h)].mean for c in conditions)
        for h in heads
        if all((*c, h) in stats for c in conditions)
    }
    if not candidates:
        return None
    best, values, ratio = _closest(candidates, thresholds)
    seeds = _seeds(stats, (*conditions[0], best))
    return _row(target, label, _who(best, seeds), _pair(values), ratio <= 1.0)


def fair_fight_rows(rows_by_test: dict) -> list[str]:
    """The fair fight's target rows that the runs allow (module docstring)."""
    rmse = line_values(rows_by_test, "pos_rmse")
    means = run_means(rows_by_test)
    out = []
    nmpc = [means.get((*c, "nmpc")) for c in MEMORY]
    adaptive = [means.get((*c, "nmpc_adaptive")) for c in MEMORY]
    if None not in nmpc:
        label = f"nmpc's {_pair(nmpc)} m"
        out.append(_best_line_row(rmse, MEMORY, tuple(nmpc), "memory <= nmpc", label))
    if None not in adaptive:
        scaled = tuple(ADAPTIVE_FACTOR * a for a in adaptive)
        label = f"{ADAPTIVE_FACTOR:g} x nmpc_adaptive = {_pair(scaled)} m"
        out.append(_best_line_row(rmse, MEMORY, scaled, "memory <= 1.5 nmpc_adaptive", label))
    label = f"{_pair(NOMINAL_RMSE)} m"
    out.append(_best_line_row(rmse, NOMINAL, NOMINAL_RMSE, "nominal", label))
    out.append(_worst_seed_row(rmse))
    out += _lstm_rows(line_values(rows_by_test, "pos_iae"))
    for test in ("mine", "unseen"):
        out.append(_route_row(means, test))
    return [row for row in out if row]


def _worst_seed_row(rmse: dict) -> str | None:
    fair = sorted({k[2] for k in rmse if k[2].endswith("_paths")})
    worst = {
        h: tuple(rmse[(*c, h)].worst for c in NOMINAL)
        for h in fair
        if all((*c, h) in rmse for c in NOMINAL)
    }
    if not worst:
        return None
    name, values, ratio = max(
        ((n, v, max(x / t for x, t in zip(v, WORST_SEED_RMSE))) for n, v in worst.items()),
        key=lambda item: item[2],
    )
    seeds = sum(_seeds(rmse, (*NOMINAL[0], h)) for h in worst)
    return _row(
        f"worst training seed, nominal ({len(worst)} fair-fight agents, {seeds} seeds in all)",
        f"{_pair(WORST_SEED_RMSE)} m",
        f"{name} (the worst)",
        _pair(values),
        ratio <= 1.0,
    )


def _lstm_rows(iae: dict) -> list[str]:
    out = []
    for test, variant in MEMORY:
        pairs = [(f"{a}_lstm_paths", f"{a}_paths") for a in ALGORITHMS]
        present = [
            (lstm, mlp)
            for lstm, mlp in pairs
            if (test, variant, lstm) in iae and (test, variant, mlp) in iae
        ]
        if not present:
            continue
        wins = [
            lstm.removesuffix("_paths")
            for lstm, mlp in present
            if iae[(test, variant, lstm)].mean <= iae[(test, variant, mlp)].mean
        ]
        met = len(wins) >= LSTM_PAIRS_NEEDED
        out.append(
            _row(
                f"LSTM <= MLP, pos_iae, memory {variant}",
                f"{LSTM_PAIRS_NEEDED} of {len(ALGORITHMS)} pairs",
                ", ".join(wins) or "none",
                f"{len(wins)} of {len(present)} pairs run",
                met,
            )
        )
    return out


def _route_row(means: dict, test: str) -> str | None:
    nmpc = means.get((test, "nominal", "nmpc"))
    learned = {
        c: v for (t, _, c), v in means.items() if t == test and agent_line(c) and line_of(c)[1] == 0
    }
    if nmpc is None or not learned:
        return None
    best = min(learned, key=learned.get)
    threshold = ROUTE_FACTOR * nmpc
    label = f"{ROUTE_FACTOR:g} x nmpc = {threshold:.4f} m"
    value = f"{learned[best]:.4f} ({learned[best] / nmpc:.2f} x nmpc)"
    return _row(
        f"{test} within 1.25 nmpc", label, f"{best} (seed 0)", value, learned[best] <= threshold
    )


def hybrid_rows(rows_by_test: dict) -> list[str]:
    """The hybrids' target rows for the hybrids that ran (module docstring), each over its
    training seeds (:func:`line_means`)."""
    pooled = line_means(rows_by_test)
    means = {key: mean for key, (mean, _) in pooled.items()}
    seeds = {head: count for (_, _, head), (_, count) in pooled.items()}
    out = []
    for name in (n for n in RESIDUAL_AGENTS if n in seeds):
        out += _residual_rows(means, name, _who(name, seeds[name]))
    for name in (n for n in DISTILLED_AGENTS if n in seeds):
        conditions = [
            c for c in (*NOMINAL, *MEMORY) if (*c, name) in means and (*c, "nmpc_adaptive") in means
        ]
        if not conditions:
            continue
        ratios = [means[(*c, name)] / means[(*c, "nmpc_adaptive")] for c in conditions]
        out.append(
            _row(
                f"{name} within 1.3 nmpc_adaptive",
                f"{DISTILLED_FACTOR:g} x the teacher",
                _who(name, seeds[name]),
                ", ".join(f"{t} {v} {r:.2f}x" for (t, v), r in zip(conditions, ratios)),
                max(ratios) <= DISTILLED_FACTOR,
            )
        )
    return out


def _who(name: str, seeds: int) -> str:
    return f"{name} ({seeds} training seed{'s' if seeds > 1 else ''})"


def _residual_rows(means: dict, name: str, who: str) -> list[str]:
    conditions = sorted({(t, v) for t, v, c in means if c == name and (t, v, "nmpc") in means})
    worse = [f"{t} {v}" for t, v in conditions if means[(t, v, name)] > means[(t, v, "nmpc")]]
    count = f"worse on {', '.join(worse)}" if worse else f"at or below on all {len(conditions)}"
    out = [_row(f"{name} <= nmpc, every test", "nmpc's pos_rmse", who, count, not worse)]
    memory = [c for c in MEMORY if (*c, name) in means and (*c, "nmpc_adaptive") in means]
    if memory:
        values = [means[(*c, name)] for c in memory]
        adaptive = [means[(*c, "nmpc_adaptive")] for c in memory]
        met = any(v <= a for v, a in zip(values, adaptive))
        label = f"nmpc_adaptive's {_pair(adaptive)} m"
        out.append(
            _row(f"{name} <= nmpc_adaptive, memory, one reference", label, who, _pair(values), met)
        )
    return out


#: The fair fight's summary table's columns: (test, variant, header).
SUMMARY_COLUMNS = (
    ("lemniscate", "nominal", "lemniscate"),
    ("square", "nominal", "square"),
    ("memory", "lemniscate", "lemniscate, hidden slip"),
    ("memory", "square", "square, hidden slip"),
    ("mine", "nominal", "mine"),
    ("unseen", "nominal", "unseen zigzag"),
)
#: The classical controllers the summary shows, in order, where they ran.
SUMMARY_CLASSICAL = ("pi", "smc", "nmpc", "nmpc_adaptive")


def summary_table(rows_by_test: dict) -> str:
    """Markdown: pos_rmse (m) of the classical controllers, the fair fight's agents
    (``<agent>_paths``) and the hybrids on the nominal references, the memory test and
    the two routes; a line's value is :func:`line_means` (the mean over its training seeds
    where they ran, seed 0's runs elsewhere), its seed count beside its name. Empty unless
    a fair-fight agent or a hybrid ran one of the columns."""
    means = line_means(rows_by_test)
    columns = [c for c in SUMMARY_COLUMNS if any(k[:2] == c[:2] for k in means)]
    heads = {k[2] for k in means}
    fair = [f"{a}_paths" for a in (*ALGORITHMS, *(f"{a}_lstm" for a in ALGORITHMS))]
    learned = [n for n in (*fair, *HYBRIDS) if n in heads]
    if not columns or not learned:
        return ""
    shown = [n for n in SUMMARY_CLASSICAL if n in heads] + learned
    lines = [
        "| controller | " + " | ".join(c[2] for c in columns) + " |",
        "|---|" + "--:|" * len(columns),
    ]
    for name in shown:
        seeds = means.get(("lemniscate", "nominal", name), (0.0, 1))[1]
        label = f"`{name}`" + (f" ({seeds} seeds)" if seeds > 1 else "")
        cells = [means.get((*c[:2], name)) for c in columns]
        lines.append(
            f"| {label} | " + " | ".join(f"{v[0]:.4f}" if v else "-" for v in cells) + " |"
        )
    return "\n".join(lines)


def targets_table(rows_by_test: dict) -> str:
    """Markdown: every target the runs allow, its threshold, the closest controller, its
    values and the verdict; empty if none."""
    rows = fair_fight_rows(rows_by_test) + hybrid_rows(rows_by_test)
    if not rows:
        return ""
    head = [
        "| target | threshold | closest | pos_rmse (m) or count | verdict |",
        "|---|---|---|---|---|",
    ]
    return "\n".join(head + rows)
