"""``anymal-lqr``: run ANYmal B in MuJoCo with the foothold MPC and LQR controller, without ROS."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from anymal_lqr.errors import AnymalLqrError
from anymal_lqr.gait import GaitName
from anymal_lqr.params import DEFAULT_PARAMS_PATH, load_parameter_file, locomotion_parameters, with_friction
from anymal_lqr.planner import VelocityCommand
from anymal_lqr.simulation import CommandLimits, Push, SimulationConfig

PROGRESS_MIN_DURATION_S = 3.0


def build_parser() -> argparse.ArgumentParser:
    limits = CommandLimits()
    parser = argparse.ArgumentParser(
        prog="anymal-lqr",
        description="Foothold MPC + LQR in projected inverse dynamics (Xin et al., RA-L 2021) on ANYmal B in MuJoCo.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run",
        help="simulate a closed-loop run and print a JSON report",
        description="Simulate ANYmal B walking in MuJoCo and print a JSON report (see README for its fields).",
    )
    run.add_argument("--gait", default="trot", choices=[g.value for g in GaitName], help="gait (default: trot)")
    run.add_argument("--vx", type=float, default=0.0, help=f"forward velocity [m/s], |vx| <= {limits.max_vx_mps} (default: 0)")
    run.add_argument("--vy", type=float, default=0.0, help=f"lateral velocity [m/s], |vy| <= {limits.max_vy_mps} (default: 0)")
    run.add_argument(
        "--yaw-rate", type=float, default=0.0, help=f"yaw rate [rad/s], |yaw rate| <= {limits.max_yaw_rate_radps} (default: 0)"
    )
    run.add_argument("--duration", type=float, default=10.0, help="simulated time [s] (default: 10)")
    run.add_argument("--controller", default=None, choices=["lqr", "impedance"],
                     help="base controller (default: the parameter file's, lqr)")
    run.add_argument("--friction", type=float, default=None,
                     help="ground friction coefficient, also used by the controller's friction cones (default: 0.8)")
    run.add_argument("--push", action="append", default=[], metavar="T,FX,FY,FZ,DUR",
                     help="push the base with force (FX,FY,FZ) [N] from time T for DUR [s]; repeatable")
    run.add_argument("--seed", type=int, default=0, help="seed of the initial joint-angle perturbation (default: 0)")
    run.add_argument("--params", type=Path, default=DEFAULT_PARAMS_PATH, help="ROS 2 parameter file (default: params/anymal_lqr.yaml)")
    run.add_argument("--report", type=Path, default=None, help="also write the JSON report to this file")
    run.add_argument("--plot", type=Path, default=None,
                     help="write a PNG summary (velocity tracking, posture, torques, footholds, K) to this file")
    run.add_argument("--quiet", action="store_true", help="no progress bar; print only the report")
    return parser


def config_from_args(args: argparse.Namespace) -> SimulationConfig:
    params = locomotion_parameters(load_parameter_file(args.params), args.gait)
    if args.friction is not None:
        params = with_friction(params, args.friction)
    controller = params.controller if args.controller is None else replace(params.controller, kind=args.controller)
    return SimulationConfig(
        duration_s=args.duration,
        command=VelocityCommand(args.vx, args.vy, args.yaw_rate),
        pushes=tuple(Push.parse(p) for p in args.push),
        seed=args.seed,
        planner=params.planner,
        controller=controller,
        emulator=params.emulator,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
        from anymal_lqr.simulation import run_simulation

        show_progress = not args.quiet and config.duration_s > PROGRESS_MIN_DURATION_S
        recorder = None
        if args.plot is not None:
            from anymal_lqr.plots import RunRecorder

            recorder = RunRecorder()
        report = run_simulation(config, progress=show_progress, on_cycle=recorder.add if recorder else None)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(report.to_dict(), indent=2)
    print(text)
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(text + "\n")
    if recorder is not None:
        title = f"{config.planner.gait.gait.value}, {config.controller.kind.value}, command {report.command}"
        print(f"anymal-lqr: wrote {recorder.save_png(args.plot, title)}", file=sys.stderr)
    return 1 if report.fell else 0


if __name__ == "__main__":
    raise SystemExit(main())
