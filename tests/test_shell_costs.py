"""The node-shell table of ``anymal-lqr perf-report --graph-report``: what a node costs beyond its stage."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from anymal_lqr.errors import ConfigError
from anymal_lqr.experiments.performance import NODE_STAGES, SHELL_BUDGET_US, load_graph_report, shell_costs


def _report(cpu_ms: dict[str, float], stage_us: dict[str, float]) -> dict:
    return {
        "mode": "realtime",
        "node_cycle_ms": {n: {"median": 2 * c, "p99": 3 * c, "cpu_median": c, "cpu_p99": 2 * c} for n,
                          c in cpu_ms.items()},
        "node_stage_times_us": {n: {NODE_STAGES[n]: {"median": s, "p99": 2 * s}} for n, s in stage_us.items()},
    }


def test_shell_is_node_cpu_minus_its_stage_and_the_emulator_has_none() -> None:
    cpu = {"footstep_mpc": 0.31, "trajectory_generator": 1.2, "controller": 0.9, "emulator": 0.5}
    in_node = {"footstep_mpc": 250.0, "trajectory_generator": 300.0, "controller": 700.0}
    in_process = {"footstep_plan_us": {"median": 200.0}, "references_us": {"median": 90.0},
                  "controller_us": {"median": 560.0}}
    rows = {r.node: r for r in shell_costs("run.json", _report(cpu, in_node), in_process)}
    assert set(rows) == set(cpu)
    for node, stage in NODE_STAGES.items():
        row = rows[node]
        assert row.node_cpu_us == pytest.approx(1e3 * cpu[node])
        assert row.node_stage_us == in_node[node]
        assert row.shell_us == pytest.approx(1e3 * cpu[node] - in_node[node])
        assert row.over_inprocess_us == pytest.approx(1e3 * cpu[node] - in_process[stage]["median"])
        assert row.within_budget == (row.over_inprocess_us <= SHELL_BUDGET_US)
    assert {r.within_budget for r in rows.values() if r.node != "emulator"} == {True, False}
    assert rows["emulator"].shell_us is None and rows["emulator"].over_inprocess_us is None
    assert rows["emulator"].within_budget is None


def test_a_file_that_is_not_a_launcher_report_is_refused_by_name(tmp_path: Path) -> None:
    bad = tmp_path / "run_report.json"
    bad.write_text(json.dumps({"fell": False, "mean_vx": 0.5}))  # an `anymal-lqr run` report
    with pytest.raises(ConfigError, match=r"run_report\.json.*node_cycle_ms.*anymal-lqr-launch --report"):
        load_graph_report(bad)
    with pytest.raises(ConfigError, match="missing.json: not a readable JSON"):
        load_graph_report(tmp_path / "missing.json")


def test_a_node_without_timed_cycles_shows_no_figure_and_no_verdict() -> None:
    """The launcher writes a NaN median (no cycle timed) as null: the row has NaN and no target verdict."""
    report = _report({"controller": 0.9}, {"controller": 700.0})
    report["node_cycle_ms"]["controller"]["cpu_median"] = None
    (row,) = shell_costs("run.json", report, {"controller_us": {"median": 560.0}})
    assert math.isnan(row.node_cpu_us) and math.isnan(row.over_inprocess_us)
    assert row.within_budget is None


def test_a_report_with_a_field_of_the_wrong_type_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "odd.json"
    bad.write_text(json.dumps({"mode": "lockstep", "node_cycle_ms": "fast", "node_stage_times_us": {}}))
    with pytest.raises(ConfigError, match=r"odd\.json.*node_cycle_ms"):
        load_graph_report(bad)


def test_the_process_cpu_per_cycle_is_the_measure_when_the_report_has_it() -> None:
    """Newer reports carry the whole process's CPU per cycle (every thread, the decoding outside the timed cycle):
    the target compares that one, the shell column still the timed cycle."""
    report = _report({"controller": 0.5}, {"controller": 400.0})
    report["node_cycle_ms"]["controller"]["process_cpu_per_cycle"] = 1.3
    (row,) = shell_costs("run.json", report, {"controller_us": {"median": 430.0}})
    assert row.node_cpu_us == pytest.approx(500.0) and row.process_cpu_us == pytest.approx(1300.0)
    assert row.shell_us == pytest.approx(100.0)
    assert row.over_inprocess_us == pytest.approx(870.0) and row.within_budget is False


def test_a_node_reports_its_whole_process_cpu_per_cycle(context) -> None:
    """``process_cpu_ms_per_cycle`` counts every thread of the process: a busy second thread shows in it and not in
    the timed cycle's own CPU."""
    import threading
    import time

    import rclpy

    from nodes.shells.base import GraphNode

    node = GraphNode("controller", context=context,
                     parameter_overrides=[rclpy.parameter.Parameter("mode", value="realtime")])

    def spin(seconds: float) -> None:
        end = time.thread_time() + seconds
        while time.thread_time() < end:
            pass

    try:
        for _ in range(4):
            other = threading.Thread(target=spin, args=(0.02,))
            other.start()
            node.timed(lambda: spin(0.005))
            other.join()
        values = node.diagnostic_snapshot()
        assert 4.0 <= values["cycle_cpu_ms_median"] <= 15.0
        # 3 intervals after the first cycle began, each with 20 ms of the other thread and 5 ms of the cycle.
        assert values["process_cpu_ms_per_cycle"] >= 20.0
    finally:
        node.destroy_node()


def test_machine_speed_cells_give_before_and_after_and_a_dash_for_older_reports() -> None:
    from anymal_lqr.experiments.machine_speed import MachineSpeed, machine_speed_entry, speed_cells

    entry = machine_speed_entry(MachineSpeed(41.2, 17.6), MachineSpeed(52.7, 23.4))
    assert speed_cells(entry) == ["41 / 53", "18 / 23"]
    assert speed_cells(None) == ["-", "-"]


def _floor(mode: str, cpu_us: dict[str, float], rtf: float) -> dict:
    return {"mode": mode, "cycles": 100, "real_time_factor": rtf, "launcher_taken": None,
            "relays": [{"name": n, "process_cpu_per_cycle_us": c} for n, c in cpu_us.items()]}


def test_the_floor_section_sums_the_relays_and_sets_them_beside_the_graph(tmp_path: Path) -> None:
    from anymal_lqr.experiments.performance import floor_lines, load_floor_report

    relays = {"emulator": 480.0, "footstep_mpc": 430.0, "trajectory_generator": 510.0, "controller": 530.0}
    path = tmp_path / "floor_lockstep.json"
    path.write_text(json.dumps(_floor("lockstep", relays, 2.07)))
    report = _report({"footstep_mpc": 0.8, "controller": 1.0}, {"footstep_mpc": 200.0, "controller": 600.0})
    report["mode"] = "lockstep"
    for node, cpu in (("footstep_mpc", 1.5), ("controller", 2.4)):
        report["node_cycle_ms"][node]["process_cpu_per_cycle"] = cpu
    shells = shell_costs("graph.json", report, {})
    text = "\n".join(floor_lines({path.name: load_floor_report(path)}, shells, serial_stages_us=700.0))
    total = sum(relays.values())
    row = next(line for line in text.splitlines() if line.startswith("| floor_lockstep.json"))
    assert f"| {total:.0f} | {total / 5000:.0%} |" in row and "| 2.07 |" in row
    assert f"{min(relays.values()):.0f}-{max(relays.values()):.0f} us" in text
    assert f"lockstep: the graph's nodes take {1500 + 2400:.0f} us" in text
    assert f"{2500 / 2.07:.0f} us of wall time per cycle" in text and f"{2500 / 2.07 + 700:.0f} us before" in text
    assert "realtime:" not in text  # no launcher report of that mode


def test_a_composed_floor_counts_its_processes_whole_cpu_not_its_relays_callbacks(tmp_path: Path) -> None:
    from anymal_lqr.experiments.performance import floor_lines, load_floor_report

    hosted = {"footstep_mpc": 210.0, "trajectory_generator": 60.0, "controller": 100.0}
    floor = _floor("lockstep", {"emulator": 600.0, **hosted}, 3.1)
    floor["layout"] = "composed"
    floor["processes"] = [{"name": "emulator", "relays": ["emulator"], "cpu_per_cycle_us": 600.0},
                          {"name": "stack", "relays": list(hosted), "cpu_per_cycle_us": 1250.0}]
    path = tmp_path / "floor_composed.json"
    path.write_text(json.dumps(floor))
    text = "\n".join(floor_lines({path.name: load_floor_report(path)}, []))
    row = next(line for line in text.splitlines() if line.startswith("| floor_composed.json"))
    assert "| composed |" in row and f"| {1850:.0f} | {1850 / 5000:.0%} |" in row  # not 600 + 370
    assert "Each relay alone" not in text  # no relay had a process of its own
    assert f"callbacks take {min(hosted.values()):.0f}-{max(hosted.values()):.0f} us" in text


def test_a_file_that_is_not_a_floor_report_is_refused_by_name(tmp_path: Path) -> None:
    from anymal_lqr.experiments.performance import load_floor_report

    bad = tmp_path / "launch.json"
    bad.write_text(json.dumps(_report({"controller": 0.9}, {"controller": 700.0})))
    with pytest.raises(ConfigError, match=r"launch\.json.*nodes\.tools\.graph_floor --report"):
        load_floor_report(bad)


@pytest.mark.parametrize("appended", [1, 2, 7, 4000, 9001])
def test_recent_samples_percentiles_match_numpy_over_the_kept_window(appended: int) -> None:
    """The diagnostics' percentiles (one sort, linear interpolation) against ``np.percentile`` of the same
    window: the newest ``capacity`` samples, also after the ring buffer wrapped."""
    from nodes.shells.recent_samples import RecentSamples

    capacity = 4000
    samples = RecentSamples(capacity)
    values = np.random.default_rng(appended).lognormal(size=appended)
    for value in values:
        samples.append(float(value))
    window = values[-capacity:]
    q = (0.0, 1.0, 50.0, 99.0, 99.9, 100.0)
    assert samples.percentiles(*q) == pytest.approx(np.percentile(window, q), rel=1e-12, abs=0.0)
    assert samples.max() == window.max()


def test_recent_samples_refuse_a_percentile_out_of_range_and_are_nan_while_empty() -> None:
    from nodes.shells.recent_samples import RecentSamples

    samples = RecentSamples(10)
    assert all(math.isnan(v) for v in samples.percentiles(50, 99))
    samples.append(1.0)
    with pytest.raises(ValueError, match="101"):
        samples.percentiles(101)
