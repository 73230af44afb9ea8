#!/usr/bin/env python3
"""Benchmark: the in-process control cycle back to back against cycles spaced by sleeps (as in realtime).

One `anymal_lqr.sim.loop.LocomotionLoop.step` is a whole 2.5 ms cycle of the paper's pipeline in one
process (footstep MPC, references, LQR in projected inverse dynamics, constraint QP, MuJoCo step). Run
back to back it stays in warm caches; in the realtime graph each node sleeps between cycles, which this
measures by sleeping ``--gap-ms`` after each step. Both runs trot at 0.5 m/s from the same seed; the
first ``--warmup`` cycles are not timed. Prints the medians and their ratio (same run, same machine).

    .venv/bin/python scripts/bench_cycle_spacing.py --cycles 800 --gap-ms 2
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


def median_cycle_ms(cycles: int, warmup: int, gap_s: float) -> float:
    loop = LocomotionLoop(SimulationConfig(duration_s=cycles * 0.0025 + 1.0, command=VelocityCommand(0.5, 0.0, 0.0)))
    times = []
    for k in range(cycles):
        start = time.perf_counter()
        loop.step()
        if k >= warmup:
            times.append((time.perf_counter() - start) * 1e3)
        if gap_s > 0:
            time.sleep(gap_s)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--cycles", type=int, default=800, help="control cycles per run")
    parser.add_argument("--warmup", type=int, default=200, help="cycles not timed at the start of each run")
    parser.add_argument("--gap-ms", type=float, default=2.0, help="sleep after each cycle in the spaced run [ms]")
    args = parser.parse_args(argv)
    if args.cycles <= args.warmup or args.warmup < 0 or not 0 < args.gap_ms <= 100:
        parser.error("need cycles > warmup >= 0 and 0 < gap-ms <= 100")
    back_to_back = median_cycle_ms(args.cycles, args.warmup, 0.0)
    spaced = median_cycle_ms(args.cycles, args.warmup, args.gap_ms * 1e-3)
    print(json.dumps({"cycle_ms_median_back_to_back": round(back_to_back, 3),
                      f"cycle_ms_median_with_{args.gap_ms:g}_ms_gaps": round(spaced, 3),
                      "ratio": round(spaced / back_to_back, 2), "control_period_ms": 2.5}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
