#!/usr/bin/env python3
"""Thin wrapper: ``python scripts/launch.py ...`` is ``anymal-lqr-launch ...`` (see nodes/launch/)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nodes.launch.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
