"""``python -m benchmarks``: every benchmark in one run, written as one Markdown table.

Runs the plant, vector-env, training, gradient-update, NMPC, inference and suite (batched
against one-at-a-time runs) benchmarks one after the other,
each as its own process (``python -m benchmarks.bench_<name> ...``, so that one's threads,
JIT caches and imports do not change another's figures), and writes ``benchmarks/results.md``
(or ``--out``): the commit, the machine (cores, CPU model), the load average before and
after, and one table row per benchmark with its command, wall time, status and the figures
it printed. ``--quick`` runs each in a few seconds (smaller problems: a smoke test, not
figures to quote). A file this command did not write is never overwritten.

    python -m benchmarks [--quick] [--out benchmarks/results.md] [--only plant,nmpc]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from harness.commands import UsageError, git_commit

ROOT = Path(__file__).resolve().parents[1]
#: First line of every file this command writes: what it may overwrite.
MARKER = "<!-- written by python -m benchmarks -->"
#: name -> (arguments of the full run, arguments of the quick run), in the order they run.
BENCHMARKS = {
    "plant": ([], ["--quick"]),
    "vec_env": ([], ["--sizes", "1", "16", "--steps", "20"]),
    "training": ([], ["--agents", "ppo", "--steps", "100", "--updates", "10"]),
    "updates": (
        [],
        ["--agents", "td3", "--updates", "8", "--rounds", "1", "--threads", "1"],
    ),
    "nmpc": ([], ["--quick"]),
    "inference": ([], ["--agents", "td3_lstm", "--duration", "5", "--rounds", "1"]),
    "suite": ([], ["--agents", "td3_paths", "--seeds", "2", "--duration", "20", "--rounds", "1"]),
}
#: A benchmark that runs longer than this is stopped and reported as failed, s.
TIMEOUT_S = {"full": 3600.0, "quick": 300.0}


def machine() -> str:
    """``<cores> cores, <CPU model>`` from ``os.cpu_count`` and ``/proc/cpuinfo``."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {model}"


def load_average() -> str:
    """The 1, 5 and 15-minute load averages, as ``a / b / c``."""
    return " / ".join(f"{load:.2f}" for load in os.getloadavg())


def run_benchmark(name: str, arguments: list[str], timeout_s: float) -> dict:
    """Run one benchmark as a process; its command, wall time (s), status and output lines."""
    command = [sys.executable, "-m", f"benchmarks.bench_{name}", *arguments]
    started = time.perf_counter()
    try:
        result = subprocess.run(
            command, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False
        )
        lines = result.stdout.strip().splitlines()
        status = "ok" if result.returncode == 0 else f"failed (exit {result.returncode})"
        if result.returncode != 0:
            lines += result.stderr.strip().splitlines()[-1:]
    except subprocess.TimeoutExpired:
        lines, status = [], f"failed (stopped after {timeout_s:.0f} s)"
    shown = " ".join(["python -m", f"benchmarks.bench_{name}", *arguments])
    return {
        "name": name,
        "command": shown,
        "wall_s": time.perf_counter() - started,
        "status": status,
        "lines": lines,
    }


def _cell(text: str) -> str:
    """Text fit for a Markdown table cell (pipes escaped, runs of spaces kept short)."""
    return " ".join(text.replace("|", "\\|").split())


def render(rows: list[dict], header: dict) -> str:
    """The results file: the marker, the header fields and the table."""
    out = [MARKER, "# Benchmark results", ""]
    out += [f"- {field}: {value}" for field, value in header.items()]
    out += ["", "| benchmark | command | wall s | status | figures |", "|---|---|---|---|---|"]
    for row in rows:
        figures = "<br>".join(_cell(line) for line in row["lines"] if line.strip())
        out.append(
            f"| {row['name']} | `{row['command']}` | {row['wall_s']:.1f} | {row['status']} "
            f"| {figures} |"
        )
    return "\n".join(out) + "\n"


def check_writable(out: Path) -> None:
    """Refuse to replace a file this command did not write (UsageError)."""
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file name")
    if out.exists():
        with out.open(errors="replace") as handle:
            first = handle.readline().strip()
        if first != MARKER:
            raise UsageError(f"--out {out} exists and was not written by python -m benchmarks")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--quick", action="store_true", help="each benchmark in a few seconds")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results.md", help="Markdown file"
    )
    parser.add_argument(
        "--only", default=",".join(BENCHMARKS), help="comma-separated benchmarks to run"
    )
    args = parser.parse_args(argv)
    args.only = [name.strip() for name in args.only.split(",") if name.strip()]
    unknown = [name for name in args.only if name not in BENCHMARKS]
    if unknown or not args.only:
        raise UsageError(
            f"unknown benchmark {', '.join(unknown) or '(none given)'}; "
            f"known: {', '.join(BENCHMARKS)}"
        )
    return args


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        check_writable(args.out)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    mode = "quick" if args.quick else "full"
    header = {
        "commit": git_commit(),
        "machine": machine(),
        "mode": mode + (" (smoke test: not figures to quote)" if args.quick else ""),
        "load average before (1 / 5 / 15 min)": load_average(),
    }
    rows = []
    for name in args.only:
        print(f"running {name} ...", flush=True)
        rows.append(run_benchmark(name, BENCHMARKS[name][args.quick], TIMEOUT_S[mode]))
        print(f"  {rows[-1]['status']} in {rows[-1]['wall_s']:.1f} s", flush=True)
    header["load average after (1 / 5 / 15 min)"] = load_average()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(rows, header))
    print(f"wrote {args.out}")
    return 0 if all(row["status"] == "ok" for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
