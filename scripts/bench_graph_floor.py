#!/usr/bin/env python3
"""Thin wrapper: ``python scripts/bench_graph_floor.py ...`` is ``python -m nodes.tools.graph_floor ...``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nodes.tools.graph_floor import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
