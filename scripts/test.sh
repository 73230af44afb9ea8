#!/usr/bin/env bash
# Set up .venv and run the test suite (about 6 minutes on 2 cores). Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup_venv.sh"
cd "$root"
exec .venv/bin/python -m pytest -n 2 "$@"
