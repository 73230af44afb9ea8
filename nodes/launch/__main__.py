"""``python -m nodes.launch ...`` is ``anymal-lqr-launch ...``."""

from nodes.launch.cli import main

raise SystemExit(main())
