"""Rewrite the golden regression values.

    python -m tests.golden.regenerate          # classical.json from tests/golden/cases.py
    python -m tests.golden.regenerate --suite  # suite_quick.json from the quick suite
    python -m tests.golden.regenerate --suite --controllers nmpc,nmpc_adaptive
                                               # only those controllers' runs; the others kept

Run it only when a change of behaviour is intended, and say why in the commit.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from tests.golden.cases import CASES, CHECKED, run_case


def classical() -> tuple[dict, Path]:
    return {name: run_case(name) for name in CASES}, Path(__file__).with_name("classical.json")


def quick_suite(controllers: str | None = None) -> tuple[dict, Path]:
    """Run the quick suite in a temporary folder and keep the checked metrics of every run;
    with ``controllers`` (comma-separated), run only theirs and keep the file's other runs.

    Only the runs of the whole quick suite's plan are kept: a training seed named on its own
    (``td3_residual_seed1``) runs on every test, its line only on the seed tests."""
    from scenarios import suite

    path = Path(__file__).with_name("suite_quick.json")
    selection = ["--controllers", controllers] if controllers else []
    with tempfile.TemporaryDirectory() as tmp:
        assert suite.main(["--quick", "--no-plot", "--output", tmp, *selection]) == 0
        rows = {p.stem: json.loads(p.read_text()) for p in Path(tmp, "cache").glob("*.json")}
    planned = {task.key for task in suite.plan(suite.parse_args(["--quick"]))[0]}
    golden = json.loads(path.read_text()) if controllers else {}
    golden.update({key: {m: row[m] for m in CHECKED} for key, row in rows.items()})
    return {key: golden[key] for key in sorted(golden) if key in planned}, path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m tests.golden.regenerate")
    parser.add_argument("--suite", action="store_true", help="suite_quick.json instead")
    parser.add_argument("--controllers", help="with --suite: rerun only these (comma-separated)")
    args = parser.parse_args(argv)
    if args.controllers and not args.suite:
        parser.error("--controllers applies to --suite only")
    golden, path = quick_suite(args.controllers) if args.suite else classical()
    path.write_text(json.dumps(golden, indent=2, sort_keys=True) + "\n")
    print(f"wrote {len(golden)} cases to {path}")


if __name__ == "__main__":
    main()
