#!/usr/bin/env python3
"""Thin wrapper: ``python scripts/soak.py ...`` is ``anymal-lqr-soak ...`` (see nodes/tools/soak.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nodes.tools.soak import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
