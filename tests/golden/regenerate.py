"""Rewrite the golden regression values.

    python -m tests.golden.regenerate          # classical.json from tests/golden/cases.py
    python -m tests.golden.regenerate --suite  # suite_quick.json from the quick suite

Run it only when a change of behaviour is intended, and say why in the commit.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from tests.golden.cases import CASES, CHECKED, run_case


def classical() -> tuple[dict, Path]:
    return {name: run_case(name) for name in CASES}, Path(__file__).with_name("classical.json")


def quick_suite() -> tuple[dict, Path]:
    """Run the quick suite in a temporary folder and keep the checked metrics of every run."""
    from scenarios import suite

    with tempfile.TemporaryDirectory() as tmp:
        assert suite.main(["--quick", "--output", tmp]) == 0
        rows = {p.stem: json.loads(p.read_text()) for p in Path(tmp, "cache").glob("*.json")}
    golden = {key: {m: row[m] for m in CHECKED} for key, row in rows.items()}
    return golden, Path(__file__).with_name("suite_quick.json")


if __name__ == "__main__":
    golden, path = quick_suite() if "--suite" in sys.argv[1:] else classical()
    path.write_text(json.dumps(golden, indent=2, sort_keys=True) + "\n")
    print(f"wrote {len(golden)} cases to {path}")
