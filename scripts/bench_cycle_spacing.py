#!/usr/bin/env python3
"""Benchmark: the in-process control cycle back to back against cycles spaced by sleeps (as in realtime).

One `anymal_lqr.sim.loop.LocomotionLoop.step` is a whole 2.5 ms cycle of the paper's pipeline in one
process (footstep MPC, references, LQR in projected inverse dynamics, constraint QP, MuJoCo step). Run
back to back it stays in warm caches; in the graph each node waits between cycles (in realtime for the
next period, in lockstep for the other process), which this measures by waiting ``--gap-ms`` after each
step of every other block of ``--block`` cycles: asleep (``--wait sleep``, as a node blocked on its next
message) or busy in a loop that touches none of the cycle's data (``--wait spin``: the CPU never idles, so
what remains of the slow-down is the cycle's data and code going cold). One trot at 0.5 m/s; the first
``--warmup`` cycles are not timed. Prints the two medians and their ratio (same run, same machine).

    .venv/bin/python scripts/bench_cycle_spacing.py --gap-ms 2 --wait spin
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anymal_lqr.planning.planner import VelocityCommand  # noqa: E402
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig  # noqa: E402


def _spin(duration_s: float) -> None:
    end = time.perf_counter() + duration_s
    while time.perf_counter() < end:
        pass


WAITS = {"sleep": time.sleep, "spin": _spin}


def median_cycles_ms(cycles: int, warmup: int, block: int, gap_s: float, wait: str) -> tuple[float, float]:
    """Medians of the back-to-back and the spaced cycles [ms]: one loop, the two alternating in blocks of
    ``block`` cycles, so that the machine's drift during the run falls on both alike."""
    loop = LocomotionLoop(SimulationConfig(duration_s=(warmup + cycles) * 0.0025 + 1.0,
                                           command=VelocityCommand(0.5, 0.0, 0.0)))
    for _ in range(warmup):
        loop.step()
    pause = WAITS[wait]
    times: dict[bool, list[float]] = {False: [], True: []}
    for k in range(cycles):
        spaced = (k // block) % 2 == 1
        start = time.perf_counter()
        loop.step()
        times[spaced].append((time.perf_counter() - start) * 1e3)
        if spaced:
            pause(gap_s)
    return statistics.median(times[False]), statistics.median(times[True])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--cycles", type=int, default=2400, help="timed control cycles, half of them spaced")
    parser.add_argument("--warmup", type=int, default=200, help="cycles not timed at the start")
    parser.add_argument("--block", type=int, default=100, help="cycles per block; the blocks alternate")
    parser.add_argument("--gap-ms", type=float, default=2.0, help="wait after each cycle in the spaced run [ms]")
    parser.add_argument("--wait", choices=sorted(WAITS), default="sleep",
                        help="how the spaced run waits: asleep, or busy without touching the cycle's data")
    args = parser.parse_args(argv)
    if args.warmup < 0 or not 0 < args.block <= args.cycles // 2 or not 0 < args.gap_ms <= 100:
        parser.error("need warmup >= 0, 0 < block <= cycles / 2 and 0 < gap-ms <= 100")
    back_to_back, spaced = median_cycles_ms(args.cycles, args.warmup, args.block, args.gap_ms * 1e-3, args.wait)
    print(json.dumps({"cycle_ms_median_back_to_back": round(back_to_back, 3),
                      f"cycle_ms_median_with_{args.gap_ms:g}_ms_gaps": round(spaced, 3), "wait": args.wait,
                      "ratio": round(spaced / back_to_back, 2), "control_period_ms": 2.5}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
