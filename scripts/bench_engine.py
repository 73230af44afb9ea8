"""Side by side: the same closed-loop runs on a ``multiprocessing`` pool (the engine before issue 32) and on the Dask
``RunEngine`` (a LocalCluster of as many workers), alternating, plus the engine's scheduling cost per run.

    .venv/bin/python scripts/bench_engine.py --runs 12 --duration 3 --repeats 2

Prints, per repeat, each engine's makespan (start-up included and apart) and, for the Dask engine, the overhead
per run: the makespan of trivial tasks through it, per task, against a run's mean wall time."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from anymal_lqr.control.controller import BaseControllerKind  # noqa: E402
from anymal_lqr.experiments.engine import RunEngine  # noqa: E402
from anymal_lqr.experiments.scenarios import RunSpec, simulate  # noqa: E402
from anymal_lqr.planning.planner import VelocityCommand  # noqa: E402
from anymal_lqr.sim.loop import Push  # noqa: E402


def _specs(runs: int, duration_s: float) -> list[RunSpec]:
    return [RunSpec(f"push {k}", BaseControllerKind.LQR, duration_s, command=VelocityCommand(0.5, 0.0, 0.0),
                    pushes=(Push(1.0, (0.0, 50.0 + 25.0 * k, 0.0), 0.1),), seed=k) for k in range(runs)]


def _timed(spec: RunSpec) -> float:
    start = time.perf_counter()
    simulate(spec)
    return time.perf_counter() - start


def _noop(x: int) -> int:
    return x


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=12)
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    specs = _specs(args.runs, args.duration)
    out: list[dict[str, float | str]] = []
    for repeat in range(args.repeats):
        start = time.perf_counter()
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            up = time.perf_counter()
            walls = list(pool.imap(_timed, specs))
        end = time.perf_counter()
        out.append({"engine": "pool", "repeat": repeat, "makespan_s": end - start, "startup_s": up - start,
                    "runs_s": end - up, "mean_run_s": sum(walls) / len(walls)})
        start = time.perf_counter()
        with RunEngine(workers=args.workers) as engine:
            up = time.perf_counter()
            walls = [w for _, w in engine.map(_timed, specs)]
            runs_end = time.perf_counter()
            trivial = list(engine.map(_noop, list(range(200))))
            per_task = (time.perf_counter() - runs_end) / len(trivial) * args.workers
        end = time.perf_counter()
        out.append({"engine": "dask", "repeat": repeat, "makespan_s": runs_end - start, "startup_s": up - start,
                    "runs_s": runs_end - up, "mean_run_s": sum(walls) / len(walls),
                    "overhead_per_run_s": per_task, "overhead_share": per_task / (sum(walls) / len(walls))})
        for row in out[-2:]:
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
