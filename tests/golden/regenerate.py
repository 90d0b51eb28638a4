"""Rewrite tests/golden/classical.json from tests/golden/cases.py.

    python tests/golden/regenerate.py

Run it only when a change of behaviour is intended, and say why in the commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from cases import CASES, run_case  # noqa: E402

if __name__ == "__main__":
    golden = {name: run_case(name) for name in CASES}
    path = Path(__file__).with_name("classical.json")
    path.write_text(json.dumps(golden, indent=2, sort_keys=True) + "\n")
    print(f"wrote {len(golden)} cases to {path}")
