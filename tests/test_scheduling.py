"""nodes.shells.scheduling: a realtime node process puts every thread under SCHED_FIFO, or, where the system refuses,
keeps the normal scheduler and says what to change. Run in a child process (never the test runner's own
scheduling) and read back from the kernel (``os.sched_getscheduler`` of each thread)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from nodes.shells.scheduling import MAX_REALTIME_PRIORITY, prioritise_process

CHILD = r"""
import json, os, threading
from nodes.shells.scheduling import prioritise_process
started = threading.Event(); stop = threading.Event()
def work():
    started.set(); stop.wait()
before = threading.Thread(target=work); before.start(); started.wait()  # a thread that exists already
warnings = []
in_force = prioritise_process(PRIORITY, warnings.append)
started.clear(); after = threading.Thread(target=work); after.start(); started.wait()  # one started later
tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
policies = {t: [os.sched_getscheduler(t), os.sched_getparam(t).sched_priority] for t in tids}
stop.set(); before.join(); after.join()
print(json.dumps({"in_force": in_force, "warnings": warnings, "policies": list(policies.values()),
                  "fifo": os.SCHED_FIFO, "other": os.SCHED_OTHER}))
"""


def _fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (tried on a throw-away child, never on the runner)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling interface")
def test_every_thread_of_the_process_gets_the_priority_or_the_node_is_told_why_not() -> None:
    priority = 7
    out = subprocess.run([sys.executable, "-c", CHILD.replace("PRIORITY", str(priority))],
                         capture_output=True, text=True, timeout=60, check=True)
    result = json.loads(out.stdout)
    if _fifo_permitted():
        assert result["in_force"] == priority and result["warnings"] == []
        # The main thread, the one that ran before and the one started after the call: all SCHED_FIFO.
        assert len(result["policies"]) >= 3
        assert all(p == [result["fifo"], priority] for p in result["policies"]), result["policies"]
    else:
        assert result["in_force"] == 0
        assert len(result["warnings"]) == 1 and "CAP_SYS_NICE" in result["warnings"][0]
        assert all(p[0] == result["other"] for p in result["policies"])


@pytest.mark.parametrize("priority", [0, -3, MAX_REALTIME_PRIORITY + 1])
def test_a_priority_outside_the_fifo_range_is_refused(priority) -> None:
    with pytest.raises(ValueError, match="realtime priority"):
        prioritise_process(priority, lambda _text: None)
