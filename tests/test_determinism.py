"""Runs replay bit for bit: the same ``anymal-lqr run`` in fresh processes, under environments of different sizes
(which move the process's stack and heap, so the solvers' workspaces land at other addresses and alignments),
gives the same report, the constraint QP's failure count included. The case is issue 15's: on ice (mu 0.07) the
friction cones are active and the QP fails now and then, where an alignment-dependent iterate would show."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from anymal_lqr.experiments.sweep import TIMING_FIELDS

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_a_run_on_ice_replays_bit_for_bit_in_fresh_processes_and_other_environments() -> None:
    argv = [sys.executable, "-m", "anymal_lqr.cli", "run", "--friction", "0.07", "--duration", "10", "--quiet"]
    pads = (0, 1, 7, 4096, 65537)  # bytes of one extra environment variable: other stack and heap offsets
    reports = []
    for pad in pads:  # one at a time: five at once would starve the tests the other pytest worker runs
        proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300,
                              env={**os.environ, "ANYMAL_TEST_PAD": "x" * pad})
        out, err = proc.stdout, proc.stderr
        assert proc.returncode in (0, 1), err[-2000:]  # 1: it fell (a result like any other)
        report = json.loads(out)
        reports.append({k: v for k, v in report.items() if k not in TIMING_FIELDS})
    # repr of every float: bit for bit, not approximately
    texts = [json.dumps(r, sort_keys=True, default=repr) for r in reports]
    assert all(t == texts[0] for t in texts), [r["qp_failures"] for r in reports]
    assert reports[0]["friction"] == 0.07 and reports[0]["cycles"] > 0
