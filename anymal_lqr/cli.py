"""``anymal-lqr``: run ANYmal B in MuJoCo with the foothold MPC and LQR controller, without ROS."""

from __future__ import annotations

import os

# Headless offscreen rendering (``bag video``) needs the GL backend chosen before MuJoCo is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from anymal_lqr.errors import AnymalLqrError, ConfigError  # noqa: E402
from anymal_lqr.params import (  # noqa: E402
    DEFAULT_PARAMS_PATH,
    load_parameter_file,
    locomotion_parameters,
)
from anymal_lqr.planning.gait import GaitName  # noqa: E402
from anymal_lqr.planning.planner import PlannerKind, VelocityCommand  # noqa: E402
from anymal_lqr.runtime import strict_json  # noqa: E402
from anymal_lqr.sim.hardware import HardwareProfile  # noqa: E402
from anymal_lqr.sim.loop import CommandLimits, Push, SimulationConfig, StateSource  # noqa: E402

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
    run.add_argument("--vx", type=float, default=0.0,
                     help=f"forward velocity [m/s], |vx| <= {limits.max_vx_mps} (default: 0)")
    run.add_argument("--vy", type=float, default=0.0,
                     help=f"lateral velocity [m/s], |vy| <= {limits.max_vy_mps} (default: 0)")
    run.add_argument(
        "--yaw-rate", type=float, default=0.0,
        help=f"yaw rate [rad/s], |yaw rate| <= {limits.max_yaw_rate_radps} (default: 0)"
    )
    run.add_argument("--duration", type=float, default=10.0, help="simulated time [s] (default: 10)")
    run.add_argument("--controller", default=None, choices=["lqr", "impedance"],
                     help="base controller (default: the parameter file's, lqr)")
    run.add_argument("--planner", default=None, choices=["robust", "paper"],
                     help="footstep planner: robust (ours: velocity integral) or paper (Eqs. (5)-(10) as published) "
                     "(default: the parameter file's, robust)")
    run.add_argument("--friction", type=float, default=None,
                     help="ground friction coefficient, also used by the controller's friction cones (default: 0.8)")
    run.add_argument("--push", action="append", default=[], metavar="T,FX,FY,FZ,DUR",
                     help="push the base with force (FX,FY,FZ) [N] from time T for DUR [s]; repeatable")
    run.add_argument("--seed", type=int, default=0, help="seed of the initial joint-angle perturbation (default: 0)")
    run.add_argument("--params", type=Path, default=DEFAULT_PARAMS_PATH,
                     help="ROS 2 parameter file (default: params/anymal_lqr.yaml)")
    run.add_argument("--report", type=Path, default=None, help="also write the JSON report to this file")
    run.add_argument("--plot", type=Path, default=None,
                     help="write a PNG summary (velocity tracking, posture, torques, footholds, K) to this file")
    run.add_argument("--numerics", default=None, choices=["fast", "python", "reference"],
                     help="fast: analytic derivatives + warm-started Newton-Kleinman, compiled (C++); python: the same "
                     "in Python (the compiled stages' oracle); reference: the paper's central differences + a fresh "
                     "CARE every cycle (default: the parameter file's, fast)")
    run.add_argument("--hardware", default=None, choices=[h.value for h in HardwareProfile],
                     help="emulated hardware: ideal (exact state, instant torque) or anymal (ANYmal B's IMU, encoders "
                          "and series-elastic actuators; params/anymal_lqr.yaml hardware.*) (default: the parameter "
                          "file's hardware_profile, ideal)")
    run.add_argument("--state-source", default=None, choices=[s.value for s in StateSource],
                     help="what the planner and controller read: ground_truth or estimator (the contact-aided "
                          "Kalman filter on the emulated sensors) (default: estimator with --hardware anymal, else "
                          "the parameter file's state_source, ground_truth)")
    run.add_argument("--quiet", action="store_true", help="no progress bar; print only the report")

    bench = sub.add_parser(
        "bench",
        help="time every stage of the control cycle, reference path against fast path, and print JSON",
        description="Trot in MuJoCo on the fast path while timing, on the same states, a second pipeline with the "
        "paper's reference numerics (central differences at 1e-5, a fresh CARE). Prints per-stage median/p99/max "
        "of both, their ratios (the headline), the gain difference between them and the targets met.",
    )
    bench.add_argument("--gait", default="trot", choices=["trot", "pace"], help="gait (default: trot)")
    bench.add_argument("--vx", type=float, default=0.5, help="forward velocity [m/s] (default: 0.5)")
    bench.add_argument("--duration", type=float, default=6.0, help="simulated time [s] (default: 6)")
    bench.add_argument("--warmup", type=float, default=1.0, help="untimed start [s] (default: 1)")
    bench.add_argument("--seed", type=int, default=0, help="seed of the initial joint-angle perturbation (default: 0)")
    bench.add_argument("--params", type=Path, default=DEFAULT_PARAMS_PATH,
                       help="ROS 2 parameter file (default: params/anymal_lqr.yaml)")
    bench.add_argument("--output", type=Path, default=None, help="also write the JSON to this file")
    bench.add_argument("--quiet", action="store_true", help="no progress bar or summary; print only the JSON")

    perf = sub.add_parser(
        "perf-report",
        help="run the benchmark and the scaling study; write docs/performance.md and its figures",
        description="Run `bench`, then time the cycle against the MPC horizon N = 2..20, the number of stance feet "
        "(2, 3, 4) and the Riccati method (CARE, control.lqr, warm Newton-Kleinman); write DIR/performance.md and "
        "DIR/figures/perf_*.png. Takes a few minutes.",
    )
    perf.add_argument("--output-dir", type=Path, default=Path("docs"), help="where to write (default: docs)")
    perf.add_argument("--params", type=Path, default=DEFAULT_PARAMS_PATH,
                      help="ROS 2 parameter file (default: params/anymal_lqr.yaml)")
    perf.add_argument("--quiet", action="store_true", help="no progress bar")
    perf.add_argument("--graph-report", type=Path, action="append", default=[], metavar="FILE",
                      help="a launcher report (anymal-lqr-launch --report FILE) whose per-node CPU is tabled against "
                      "the in-process stages; repeat for several runs")
    perf.add_argument("--floor-report", type=Path, action="append", default=[], metavar="FILE",
                      help="a floor report (python -m nodes.tools.graph_floor --report FILE: the graph's messages "
                      "without "
                      "its work) tabled beside the launcher reports; repeat for several runs")
    perf.add_argument("--scenarios-dir", type=Path, default=None, metavar="DIR",
                      help="a scenario report's JSON folder (anymal-lqr report's out/scenarios): its makespan on 8, 32 "
                      "and 128 workers, projected from the run wall times it recorded")

    from anymal_lqr.experiments.report import ALL_NAMES, DEFAULT_VARIANTS

    scen = sub.add_parser(
        "scenario",
        help="run one of the paper's Section IV scenarios (or all) for LQR and the impedance baseline",
        description="Run a scenario of the paper's Section IV in simulation for the LQR controller and the impedance "
        "baseline; write OUTPUT_DIR/NAME.json and figures, and print the claims table as JSON.",
    )
    scen.add_argument("name", choices=[*ALL_NAMES, "all"], help="scenario name, or all")
    scen.add_argument("--quick", action="store_true", help="smaller sweeps (a smoke run)")
    scen.add_argument("--jobs", type=int, default=None, help="parallel simulations (default: all cores)")
    scen.add_argument("--output-dir", type=Path, default=Path("out/scenarios"),
                      help="JSON and figures (default: out/scenarios)")
    scen.add_argument("--planner", choices=[k.value for k in PlannerKind], default=None,
                      help="footstep planner (default: the parameter file's, robust)")
    scen.add_argument("--hardware", choices=[h.value for h in HardwareProfile], default=None,
                      help="emulated hardware; anymal also walks on the state estimator (default: the parameter "
                           "file's, ideal)")
    scen.add_argument("--quiet", action="store_true", help="no progress bars")
    scen.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run on the Dask cluster of this scheduler (tcp://HOST:8786; `dask scheduler`, with `dask "
                     "worker ADDRESS` on each host) instead of a local cluster of --jobs worker processes")

    rep = sub.add_parser(
        "report",
        help="run every scenario and regenerate docs/results.md with its figures",
        description="Run every implemented scenario and regenerate DOCS_DIR/results.md (paper value | LQR | impedance "
        "| pass/fail per claim) and DOCS_DIR/figures/results/*.png. About 40 min per variant; --quick in a few "
        "minutes.",
    )
    rep.add_argument("--quick", action="store_true", help="smaller sweeps (a smoke run)")
    rep.add_argument("--jobs", type=int, default=None, help="parallel simulations (default: all cores)")
    rep.add_argument("--docs-dir", type=Path, default=Path("docs"), help="where results.md goes (default: docs)")
    rep.add_argument("--only", default=None, metavar="NAME[,NAME]",
                     help="re-run only these scenarios and take the others from out/scenarios/VARIANT/*.json")
    rep.add_argument("--variants", default=DEFAULT_VARIANTS, metavar="VARIANT[,VARIANT]",
                     help="column groups, the main one first: a footstep planner (robust, paper), optionally on "
                     "emulated ANYmal hardware with the state estimator (robust-anymal)")
    rep.add_argument("--reuse", default="", metavar="VARIANT[,VARIANT]",
                     help="take these variants' results from out/scenarios/VARIANT/*.json without re-running any")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run on the Dask cluster of this scheduler (tcp://HOST:8786; `dask scheduler`, with `dask "
                     "worker ADDRESS` on each host) instead of a local cluster of --jobs worker processes")

    sweep = sub.add_parser(
        "sweep",
        help="closed-loop runs over a grid or list of run options, on a Dask cluster; a table and a heat map",
        description="Run every combination a sweep spec (YAML) gives, on a local Dask cluster or a running one, and "
        "write OUTPUT/results.csv and results.parquet (one row per run: its options, the metrics of `anymal-lqr "
        "run`'s report, wall time, worker, build) and, for a 2-D grid, OUTPUT/heatmap.png. Finished runs are cached "
        "in OUTPUT/cache; --resume runs only the missing ones. The spec format: the README's Sweeps section; a worked "
        "study: docs/sweeps.md.",
    )
    sweep.add_argument("spec", type=Path, help="the sweep spec (YAML: base, grid, runs, heatmap)")
    sweep.add_argument("--output", type=Path, default=None, metavar="DIR",
                       help="where the table, heat map and cache go (default: out/sweeps/SPEC_NAME)")
    sweep.add_argument("--workers", type=int, default=None,
                       help="worker processes of the local cluster (default: all cores)")
    sweep.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler (tcp://HOST:8786) instead of a local one")
    sweep.add_argument("--resume", action="store_true", help="take the runs cached in OUTPUT/cache, run the rest")
    sweep.add_argument("--params", type=Path, default=DEFAULT_PARAMS_PATH,
                       help="ROS 2 parameter file the runs start from (default: params/anymal_lqr.yaml)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")

    from anymal_lqr.remote import operator

    op = sub.add_parser(
        "operator",
        help="watch and drive the robot remotely over zenoh (through the bridge node; no ROS needed)",
        description=operator.__doc__.split("\n\n", 1)[1].replace("``", "").strip(),
        epilog="Exit codes: 0 done, 1 could not connect (bridge down, wrong endpoint or credentials), 2 bad usage, "
        "130 SIGINT, 143 SIGTERM (the summary is printed in every case). Example: anymal-lqr operator --connect "
        "tcp/127.0.0.1:7447 --vx 0.5. "
        "A negative first value needs '=': --vx=-0.3.",
    )
    operator.add_arguments(op)
    add_bag_parser(sub)
    return parser


def add_bag_parser(sub: argparse._SubParsersAction) -> None:
    """``anymal-lqr bag info|plot|export|video BAG``: inspect a bag recorded with ``anymal-lqr-launch --record``."""
    bag = sub.add_parser(
        "bag",
        help="inspect a recorded ROS 2 bag: info, plot, export, video",
        description="Inspect a ROS 2 bag recorded with `anymal-lqr-launch --record DIR` (MCAP or sqlite3; read with "
        "rosbags, no ROS install needed). BAG is the bag directory. A bag the recorder did not close (crash, "
        "SIGKILL) is reported as truncated (exit 3) and not read.",
        epilog="Exit codes: 0 done, 2 bad usage or unreadable bag, 3 truncated bag.",
    )
    tools = bag.add_subparsers(dest="bag_command", required=True)
    info = tools.add_parser("info", help="topics, types, counts, rates and duration",
                            description="Print the bag's topics with type, message count and mean rate "
                            "(log time = simulated time), and its duration.")
    info.add_argument("bag", type=Path, metavar="BAG", help="bag directory")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    plot = tools.add_parser(
        "plot", help="the paper-style figures (Figs. 4, 5, 7, 8, 9) as PNG",
        description="Write five PNG figures: velocity command against measured velocity (paper Fig. 4), top view "
        "of footholds, ZMPs and swing trajectories (Fig. 5), base state during pushes (Fig. 7), the LQR gain K "
        "heatmap (Fig. 8) and planned contact forces against the friction cones (Fig. 9).")
    plot.add_argument("bag", type=Path, metavar="BAG", help="bag directory")
    plot.add_argument("--output-dir", type=Path, default=None, metavar="DIR",
                      help="where the PNGs go (default: BAG_plots next to the bag)")
    plot.add_argument("--quiet", action="store_true", help="no progress bar; print only the paths")
    export = tools.add_parser("export", help="one CSV file per topic",
                              description="Write DIR/<topic>.csv per topic (slashes as __): log_time_ns, then every "
                              "message field flattened (a.b.c, arrays as a[i]).")
    export.add_argument("bag", type=Path, metavar="BAG", help="bag directory")
    export.add_argument("--output-dir", type=Path, default=None, metavar="DIR",
                        help="where the CSVs go (default: BAG_csv next to the bag)")
    export.add_argument("--topics", default=None, metavar="TOPIC[,TOPIC]", help="only these topics (default: all)")
    video = tools.add_parser(
        "video", help="replay the states through MuJoCo's offscreen renderer into MP4 or GIF",
        description="Render the bag's states (/odom + /joint_states) with MuJoCo offscreen (MUJOCO_GL=egl by default) "
        "into an MP4 (bundled ffmpeg) or GIF, with the commanded and measured velocity and the footholds overlaid.")
    video.add_argument("bag", type=Path, metavar="BAG", help="bag directory")
    video.add_argument("--output", type=Path, default=None, metavar="PATH",
                       help="video file, .mp4 or .gif (default: BAG.mp4 next to the bag)")
    video.add_argument("--fps", type=float, default=25.0, help="frames per second (default: 25)")
    video.add_argument("--speed", type=float, default=1.0, help="playback speed, 1 = real time (default: 1)")
    video.add_argument("--width", type=int, default=640, help="frame width [px], multiple of 16 (default: 640)")
    video.add_argument("--height", type=int, default=480, help="frame height [px], multiple of 16 (default: 480)")
    video.add_argument("--start", type=float, default=None, metavar="T",
                       help="first simulated time [s] (default: bag start)")
    video.add_argument("--end", type=float, default=None, metavar="T",
                       help="last simulated time [s] (default: bag end)")
    video.add_argument("--quiet", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> SimulationConfig:
    from anymal_lqr.experiments.run_options import RunOptions

    return RunOptions(
        duration_s=args.duration,
        gait=args.gait,
        command=VelocityCommand(args.vx, args.vy, args.yaw_rate),
        pushes=tuple(Push.parse(p) for p in args.push),
        friction=args.friction,
        planner=args.planner,
        controller=args.controller,
        hardware=args.hardware,
        state_source=args.state_source,
        numerics=args.numerics,
        seed=args.seed,
    ).config(load_parameter_file(args.params))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench":
        return bench_main(args)
    if args.command == "perf-report":
        return perf_main(args)
    if args.command in ("scenario", "report"):
        return scenario_main(args)
    if args.command == "sweep":
        return sweep_main(args)
    if args.command == "operator":
        from anymal_lqr.remote.operator import main as operator_main

        return operator_main(args)
    if args.command == "bag":
        return bag_main(args)
    try:
        config = config_from_args(args)
        from anymal_lqr.sim.loop import run_simulation

        show_progress = not args.quiet and config.duration_s > PROGRESS_MIN_DURATION_S
        recorder = None
        if args.plot is not None:
            from anymal_lqr.sim.run_plots import RunRecorder

            recorder = RunRecorder()
        report = run_simulation(config, progress=show_progress, on_cycle=recorder.add if recorder else None)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    _write_json(report.to_dict(), args.report)
    if recorder is not None:
        title = f"{config.planner.gait.gait.value}, {config.controller.kind.value}, command {report.command}"
        print(f"anymal-lqr: wrote {recorder.save_png(args.plot, title)}", file=sys.stderr)
    return 1 if report.fell else 0


def _write_json(data: object, path: Path | None) -> None:
    """Print ``data`` as strict JSON (NaN and inf as null, as the launcher's report) and write it to ``path``."""
    text = strict_json(data)
    print(text)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")


def _fast_trot(params_path: Path, gait: str, duration_s: float, vx: float, seed: int) -> SimulationConfig:
    params = locomotion_parameters(load_parameter_file(params_path), gait)
    return SimulationConfig(
        duration_s=duration_s,
        command=VelocityCommand(vx, 0.0, 0.0),
        seed=seed,
        planner=params.planner,
        controller=params.controller.fast_path(),
        emulator=params.emulator,
    )


def _cluster_size_error(flag: str, workers: int | None, scheduler: str | None) -> str | None:
    """Why a local cluster's size ``flag`` cannot be taken with ``scheduler``, or None if it can."""
    if workers is not None and workers < 1:
        return f"{flag} {workers} must be >= 1"
    if workers is not None and scheduler is not None:
        return f"{flag} sizes the local cluster; a --scheduler's cluster has its own workers"
    return None


def scenario_main(args: argparse.Namespace) -> int:
    from anymal_lqr.experiments.report import run_scenarios, write_results_markdown

    if (error := _cluster_size_error("--jobs", args.jobs, args.scheduler)) is not None:
        print(f"anymal-lqr: error: {error}", file=sys.stderr)
        return 2
    try:
        if args.command == "scenario":
            results = run_scenarios([args.name], args.quick, args.jobs, args.output_dir, args.output_dir,
                                    progress=not args.quiet,
                                    planner=PlannerKind.parse(args.planner) if args.planner else None,
                                    hardware=HardwareProfile.parse(args.hardware) if args.hardware else None,
                                    scheduler=args.scheduler)
        else:
            from anymal_lqr.experiments.report import Variant, load_results
            from anymal_lqr.experiments.scenarios import SCENARIOS

            variants = [Variant.parse(v) for v in args.variants.split(",") if v.strip()]
            if not variants or len({v.name for v in variants}) != len(variants):
                raise ConfigError(f"--variants {args.variants!r} must name distinct variants (PLANNER or "
                                  "PLANNER-anymal)")
            rerun = list(SCENARIOS) if args.only is None else [n.strip() for n in args.only.split(",")]
            skip = {Variant.parse(v).name for v in args.reuse.split(",") if v.strip()}
            by_variant: dict[str, list] = {}
            figures_rel: dict[str, str] = {}
            for i, variant in enumerate(variants):
                figures_rel[variant.name] = "figures/results" if i == 0 else f"figures/results_{variant.name}"
                out_dir = Path("out/scenarios") / variant.name
                fresh = {r.name: r for r in run_scenarios(rerun if variant.name not in skip else [], args.quick,
                                                          args.jobs, out_dir, args.docs_dir / figures_rel[variant.name],
                                                          progress=not args.quiet, planner=variant.planner,
                                                          hardware=variant.hardware, scheduler=args.scheduler)}
                kept = {r.name: r for r in load_results([n for n in SCENARIOS if n not in fresh], out_dir)}
                by_variant[variant.name] = [fresh.get(n) or kept[n] for n in SCENARIOS]
            results = by_variant[variants[0].name]
            write_results_markdown(by_variant, args.docs_dir / "results.md", figures_rel, args.quick)
            print(f"anymal-lqr: wrote {args.docs_dir / 'results.md'}", file=sys.stderr)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    print(strict_json([{"scenario": r.name, "claims": r.claims} for r in results]))
    return 0


def sweep_main(args: argparse.Namespace) -> int:
    from anymal_lqr.experiments.engine import RunEngine
    from anymal_lqr.experiments.sweep import load_spec, run_sweep

    if (error := _cluster_size_error("--workers", args.workers, args.scheduler)) is not None:
        print(f"anymal-lqr: error: {error}", file=sys.stderr)
        return 2
    output = args.output or Path("out/sweeps") / args.spec.stem
    bar = None
    try:
        spec = load_spec(args.spec, args.params)  # checked before any cluster starts
        with RunEngine(args.scheduler, args.workers) as engine:
            if not args.quiet:
                from tqdm import tqdm

                link = engine.dashboard_link
                if link:
                    print(f"anymal-lqr: dashboard {link}", file=sys.stderr)
                bar = tqdm(total=len(spec.runs), desc=f"sweep {args.spec.stem}", unit="run")

            def progress(done: int, total: int) -> None:
                if bar is not None:
                    bar.update(done - bar.n)

            result = run_sweep(spec, output, engine, resume=args.resume, progress=progress)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    errors = [r for r in result.rows if r.get("error")]
    print(strict_json({"runs": len(result.rows), "cached": result.cached, "errors": len(errors),
                       "csv": str(result.csv), "parquet": str(result.parquet),
                       "heatmap": str(result.heatmap) if result.heatmap else None}))
    for row in errors:
        print(f"anymal-lqr: run {row['run']} failed: {row['error']}", file=sys.stderr)
    return 1 if errors else 0


EXIT_TRUNCATED_BAG = 3


def bag_main(args: argparse.Namespace) -> int:
    """``anymal-lqr bag ...``; exit 3 for a truncated bag, 2 for any other unusable input."""
    from anymal_lqr.bags.storage import TruncatedBagError, bag_directory

    try:
        bag = bag_directory(args.bag)
        sibling = bag.parent / bag.name
        if args.bag_command == "info":
            _bag_info(bag, args.json)
        elif args.bag_command == "plot":
            from anymal_lqr.bags.data import load_run
            from anymal_lqr.bags.plots import plot_all

            figures = plot_all(load_run(bag, progress=not args.quiet),
                               args.output_dir or sibling.with_name(f"{bag.name}_plots"))
            for p in figures.paths():
                print(p)
        elif args.bag_command == "export":
            from anymal_lqr.bags.storage import export_csv

            topics = None if args.topics is None else [t.strip() for t in args.topics.split(",") if t.strip()]
            result = export_csv(bag, args.output_dir or sibling.with_name(f"{bag.name}_csv"), topics)
            if topics is not None and set(topics) - set(result.files):
                print(f"anymal-lqr: warning: no messages on {sorted(set(topics) - set(result.files))}", file=sys.stderr)
            for topic, path in result.files.items():
                print(f"{path}  ({result.rows[topic]} rows, {topic})")
        else:
            from anymal_lqr.bags.data import load_run
            from anymal_lqr.bags.video import VideoConfig, render_video, validate_video_path

            config = VideoConfig(fps=args.fps, speed=args.speed, width=args.width, height=args.height,
                                 start_s=args.start, end_s=args.end)
            output = validate_video_path(args.output or sibling.with_name(f"{bag.name}.mp4"))
            video = render_video(load_run(bag, progress=not args.quiet), output, config, progress=not args.quiet)
            print(f"{video.path}  ({video.frames} frames, t = {video.first_time_s:.3f}..{video.last_time_s:.3f} s, "
                  f"{video.path.stat().st_size} bytes)")
    except TruncatedBagError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return EXIT_TRUNCATED_BAG
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _bag_info(bag: Path, as_json: bool) -> None:
    from anymal_lqr.bags.storage import summarize

    summary = summarize(bag)
    if as_json:
        print(strict_json(summary.to_dict()))
        return
    print(f"bag:       {summary.path}")
    print(f"storage:   {summary.storage} (complete: metadata and footer present)")
    print(f"duration:  {summary.duration_s:.4f} s  ({summary.start_ns / 1e9:.4f} .. {summary.end_ns / 1e9:.4f} s, "
          "log time = simulated time)")
    print(f"messages:  {summary.message_count}")
    width = max(len(t.name) for t in summary.topics) if summary.topics else 5
    type_width = max(len(t.msgtype) for t in summary.topics) if summary.topics else 4
    print(f"{'topic':<{width}}  {'type':<{type_width}}  {'count':>7}  {'rate [Hz]':>9}")
    for t in summary.topics:
        rate = "-" if t.rate_hz != t.rate_hz else f"{t.rate_hz:.1f}"
        print(f"{t.name:<{width}}  {t.msgtype:<{type_width}}  {t.count:>7}  {rate:>9}")


def perf_main(args: argparse.Namespace) -> int:
    from anymal_lqr.experiments.performance import write_report

    try:
        write_report(_fast_trot(args.params, "trot", 6.0, 0.5, 0), args.output_dir, progress=not args.quiet,
                     graph_reports=tuple(args.graph_report), floor_reports=tuple(args.floor_report),
                     scenarios_dir=args.scenarios_dir)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    print(f"anymal-lqr: wrote {args.output_dir / 'performance.md'}", file=sys.stderr)
    return 0


def bench_main(args: argparse.Namespace) -> int:
    from anymal_lqr.experiments.bench import BenchConfig, run_bench
    from anymal_lqr.experiments.machine_speed import speed_cells

    try:
        sim = _fast_trot(args.params, args.gait, args.duration, args.vx, args.seed)
        report = run_bench(BenchConfig(sim, warmup_s=args.warmup), progress=not args.quiet)
    except AnymalLqrError as exc:
        print(f"anymal-lqr: error: {exc}", file=sys.stderr)
        return 2
    _write_json(report, args.output)
    if not args.quiet:
        head = report["headline"]
        print(
            f"anymal-lqr bench: control cycle median {head['fast_total_median_us']:.0f} us "
            f"(p99 {head['fast_total_p99_us']:.0f}) on the fast path, "
            f"{head['reference_total_median_us']:.0f} us on the reference path: "
            f"{head['speedup_median']:.1f}x faster; max gain difference "
            f"{report['equality']['max_gain_relative_difference']:.1e} (relative)",
            file=sys.stderr,
        )
        estimator = report["estimator"]
        print(
            f"  state estimator update median {estimator['update_us']['compiled']['median']:.0f} us compiled, "
            f"{estimator['update_us']['python']['median']:.0f} us in Python "
            f"({estimator['ratio_python_over_compiled_median']:.1f}x; max relative difference "
            f"{estimator['max_relative_difference']:.1e})",
            file=sys.stderr,
        )
        for name, met in report["targets"].items():
            print(f"  {'met   ' if met else 'MISSED'} {name}", file=sys.stderr)
        loop_us, schur_us = speed_cells(report["machine_speed"])
        print(f"  machine yardstick (before / after): Python loop {loop_us} us, 12x12 Schur {schur_us} us",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
