#!/usr/bin/env python3
"""Thin wrapper: ``python scripts/teleop.py ...`` is ``anymal-lqr-teleop ...`` (see nodes/tools/teleop.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nodes.tools.teleop import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
