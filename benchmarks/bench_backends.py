"""Benchmark the suite's backends: the quick suite on ``--backend local`` and ``--backend ray``.

Each repetition runs the whole quick suite (every registered controller over every test,
one seed) from an empty output folder on each backend, alternating them so that a change in
the machine's load hits both. Ray's cost is split into the start-up of a local head
(``ray.init(num_cpus=WORKERS)``, timed alone) and the suite on the running head; the
speed-up is local wall / (start-up + Ray suite wall). Prints one line per run and the
medians.

Run from the repository root::

    python -m benchmarks.bench_backends [--workers 2] [--repeats 1]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import tempfile
import time
from pathlib import Path

from scenarios import suite


def timed_suite(out: Path, *backend: str) -> float:
    """Wall time (s) of ``python -m scenarios.suite --quick`` into ``out``."""
    tic = time.perf_counter()
    with contextlib.redirect_stderr(io.StringIO()):
        assert suite.main(["--quick", "--output", str(out), *backend]) == 0
    return time.perf_counter() - tic


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_backends")
    parser.add_argument("--workers", type=int, default=2, help="local processes = Ray CPUs")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    import ray

    local, startup, remote = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            local.append(timed_suite(Path(tmp) / f"local{i}", "--workers", str(args.workers)))
            tic = time.perf_counter()
            ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            startup.append(time.perf_counter() - tic)
            remote.append(timed_suite(Path(tmp) / f"ray{i}", "--backend", "ray"))
            ray.shutdown()
            print(
                f"repeat {i}: local {local[-1]:.1f} s; ray start-up {startup[-1]:.1f} s "
                f"+ suite {remote[-1]:.1f} s = {startup[-1] + remote[-1]:.1f} s",
                flush=True,
            )
    total = statistics.median(s + r for s, r in zip(startup, remote))
    print(
        f"median over {args.repeats}: local {statistics.median(local):.1f} s, "
        f"ray {total:.1f} s (start-up {statistics.median(startup):.1f} s); "
        f"speed-up of ray over local {statistics.median(local) / total:.2f}x "
        f"({statistics.median(local) / statistics.median(remote):.2f}x without start-up)"
    )


if __name__ == "__main__":
    main()
