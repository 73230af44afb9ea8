#!/usr/bin/env bash
# Set up .venv and run the main demo: trot at 0.5 m/s for 10 s, printing the JSON report.
# Extra arguments are passed to `anymal-lqr run` (e.g. --gait pace, --push 3,0,150,0,0.1).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup_venv.sh"
exec "$root/.venv/bin/anymal-lqr" run --gait trot --vx 0.5 --duration 10 "$@"
