"""Bad input is rejected where it enters, with a message naming the field; the CLI reports cleanly."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from anymal_lqr.control.cycle import STAGE_NAMES
from anymal_lqr.errors import ConfigError
from anymal_lqr.params import load_parameter_file, locomotion_parameters, with_friction
from anymal_lqr.planning.gait import GaitConfig
from anymal_lqr.planning.planner import PlannerConfig, VelocityCommand
from anymal_lqr.sim.loop import Push, SimulationConfig

REPORT_FIELDS = {
    "fell", "sim_time_s", "mean_vx", "mean_vy", "mean_yaw_rate", "min_base_height_m", "max_abs_torque_nm",
    "max_friction_ratio", "max_stance_slip_m", "control_cycle_ms", "mpc_solve_us", "qp_failures", "lqr_failures",
    "stage_times_us", "riccati_fallbacks",
}


@pytest.mark.parametrize("field", ["vx", "vy", "yaw_rate"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_command_names_the_field(field: str, value: float) -> None:
    """A NaN or infinite velocity command raises ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        VelocityCommand(**{field: value})


@pytest.mark.parametrize(("field", "value"), [("vx", 1.5), ("vy", -0.9), ("yaw_rate", 2.0)])
def test_out_of_range_command_names_the_field(field: str, value: float) -> None:
    """A command beyond the documented limits is an error for a configured run."""
    with pytest.raises(ConfigError, match=field):
        SimulationConfig(command=VelocityCommand(**{field: value}))


def test_unknown_gait_is_rejected() -> None:
    """An unknown gait name raises ConfigError naming the gait and the choices."""
    with pytest.raises(ConfigError, match="gait='gallop'"):
        GaitConfig(gait="gallop")
    with pytest.raises(ConfigError, match="gallop"):
        locomotion_parameters(load_parameter_file(), "gallop")


@pytest.mark.parametrize("mu", [0.0, -0.3, math.nan])
def test_non_positive_friction_is_rejected(mu: float) -> None:
    """Friction <= 0 (or NaN) raises ConfigError naming 'friction'."""
    params = locomotion_parameters(load_parameter_file())
    with pytest.raises(ConfigError, match="friction"):
        with_friction(params, mu)


def test_parameter_file_defaults_equal_the_dataclass_defaults() -> None:
    """params/anymal_lqr.yaml and the frozen config defaults (the paper's values) agree for trot."""
    params = locomotion_parameters(load_parameter_file(), "trot")
    assert params.planner == PlannerConfig()
    assert params.controller.q_pose == 1500.0 and params.controller.r_stance == 0.03


def test_parameter_file_typo_is_an_error(tmp_path: Path) -> None:
    """An unknown parameter name in a node is reported, not silently ignored."""
    path = tmp_path / "p.yaml"
    path.write_text("controller:\n  ros__parameters:\n    q_poze: 10.0\n")
    with pytest.raises(ConfigError, match="q_poze"):
        locomotion_parameters(load_parameter_file(path))


def test_parameter_type_error_names_parameter(tmp_path: Path) -> None:
    """A parameter of the wrong type is reported with its name and value."""
    path = tmp_path / "p.yaml"
    path.write_text("footstep_mpc:\n  ros__parameters:\n    horizon_steps: three\n")
    with pytest.raises(ConfigError, match="horizon_steps"):
        locomotion_parameters(load_parameter_file(path))


def test_push_parsing() -> None:
    """--push T,FX,FY,FZ,DUR parses to the same numbers; malformed text is an error."""
    push = Push.parse("1.5,0,120,-3,0.2")
    assert (push.start_s, push.force_world_n, push.duration_s) == (1.5, (0.0, 120.0, -3.0), 0.2)
    for bad in ("1,2,3", "a,b,c,d,e", "1,0,0,0,-1", "nan,0,0,0,1"):
        with pytest.raises(ConfigError):
            Push.parse(bad)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "anymal_lqr.cli", *args], capture_output=True, text=True, timeout=300, check=False
    )


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("--vx", "nan"), "vx"),
        (("--vy", "3"), "vy"),
        (("--friction", "0"), "friction"),
        (("--push", "1,2"), "push"),
        (("--duration", "-1"), "duration_s"),
    ],
)
def test_cli_bad_input_exits_2_naming_the_field(args: tuple[str, ...], field: str) -> None:
    """The CLI turns bad input into exit code 2 and one error line naming the field, no traceback."""
    result = _cli("run", "--quiet", *args)
    assert result.returncode == 2
    assert field in result.stderr
    assert "Traceback" not in result.stderr


def test_cli_unknown_gait_is_rejected_by_argparse() -> None:
    """An unknown --gait lists the valid choices."""
    result = _cli("run", "--gait", "gallop")
    assert result.returncode == 2
    assert "trot" in result.stderr and "pace" in result.stderr


def test_cli_run_writes_report(tmp_path: Path) -> None:
    """A short CLI run prints the JSON report with every documented field, writes --report and a PNG --plot."""
    report_path = tmp_path / "out" / "report.json"
    plot_path = tmp_path / "plot.png"
    result = _cli(
        "run", "--quiet", "--duration", "0.6", "--vx", "0.3", "--report", str(report_path), "--plot", str(plot_path)
    )
    assert result.returncode == 0, result.stderr
    printed = json.loads(result.stdout)
    written = json.loads(report_path.read_text())
    assert printed == written
    assert REPORT_FIELDS <= set(printed)
    assert printed["fell"] is False
    assert set(printed["control_cycle_ms"]) == {"median", "p99", "max"}
    assert set(printed["stage_times_us"]) == set(STAGE_NAMES)
    assert printed["sim_time_s"] == pytest.approx(0.6)
    assert plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_json_is_strict_with_nonfinite_values_as_null() -> None:
    """`anymal-lqr run` and the other JSON printers write RFC 8259 JSON: a planned normal force <= 0 makes
    max_friction_ratio inf, which Python would print as `Infinity`, a token jq and most parsers refuse."""
    from anymal_lqr.runtime import strict_json

    def refuse(token: str) -> None:
        raise ValueError(f"non-standard JSON token {token}")

    data = {"max_friction_ratio": math.inf, "series": [math.nan, 0.5, (-math.inf, 2)], "nested": {"ok": 1.25}}
    parsed = json.loads(strict_json(data), parse_constant=refuse)
    assert parsed["max_friction_ratio"] is None and parsed["series"][0] is None
    assert parsed["series"][1] == data["series"][1] and parsed["series"][2] == [None, 2]
    assert parsed["nested"] == data["nested"]
    import numpy as np  # NumPy arrays and scalars (scenario results hold them) are written the same way

    parsed = json.loads(strict_json({"a": np.array([1.5, np.nan]), "s": np.float32(np.inf), "i": np.int64(3)}),
                        parse_constant=refuse)
    assert parsed == {"a": [1.5, None], "s": None, "i": 3}
