"""What the commands print: JSON on stdout with ``-``, reading notes on stderr, the control law's
flags and its comparison with the logged command, words instead of "nan" and "-"."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.commands.estimate import format_summary
from deftrack_cli.control import compare_with_command
from deftrack_cli.io import write_run
from deftrack_cli.io.reading_notes import notes_that_matter
from deftrack_cli.synthetic import SyntheticSpec, generate

runner = CliRunner()


@pytest.fixture(scope="module")
def press(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("press") / "press.mcap"
    # no excitation of x_d: the synthetic command is then eq. (2) with the replay's x_d (and the
    # simulator's gain)
    write_run(generate(SyntheticSpec(duration_s=5.0, seed=0, excitation_m=0.0, kp=0.05)), path)
    return path


def _unitless_csv(path: Path, *, position_scale: float, time_scale: float) -> Path:
    """A synthetic press as a CSV whose column names say no units (time, x, y, z, fx, fy, fz)."""
    run = generate(SyntheticSpec(duration_s=5.0, seed=1))
    pose, wrench = run.pose, run.wrench
    force = np.column_stack([np.interp(pose.t_ns, wrench.t_ns, wrench.force_n[:, a]) for a in range(3)])
    frame = pd.DataFrame({"time": (pose.t_ns - pose.t_ns[0]) * 1e-9 * time_scale})
    for a, name in enumerate("xyz"):
        frame[name] = pose.position_m[:, a] * position_scale
    for a, name in enumerate(("fx", "fy", "fz")):
        frame[name] = force[:, a]
    frame.to_csv(path, index=False)
    return path


def test_summary_dash_is_json_on_stdout_and_the_table_on_stderr(press: Path) -> None:
    result = runner.invoke(app, ["estimate", str(press), "--summary", "-"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["source"] == str(press) and "axes" in summary
    assert "stiffness N/m" in result.stderr and "control law" in result.stderr
    assert not Path("-").exists()


def test_segment_out_dash_is_json_on_stdout(press: Path) -> None:
    result = runner.invoke(app, ["segment", str(press), "-o", "-"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert [iv["phase"] for iv in doc["intervals"]][:2] == ["A", "B"]
    assert "phases found" in result.stderr


def test_repeated_units_all_apply(tmp_path: Path) -> None:
    """mm and ms from two --units: the duration is 5 s, not 5000, and the positions are those of a robot."""
    log = _unitless_csv(tmp_path / "press_mm_ms.csv", position_scale=1e3, time_scale=1e3)
    result = runner.invoke(app, ["info", str(log), "--json", "--units", "position=mm", "--units", "time=ms"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["duration_s"] == pytest.approx(5.0, abs=0.01)
    notes = " | ".join(info["notes"])
    assert "in mm" in notes and "--units" in notes
    assert "large for a robot" not in notes
    combined = runner.invoke(app, ["info", str(log), "--json", "--units", "position=mm,time=ms"])
    assert json.loads(combined.stdout)["duration_s"] == pytest.approx(5.0, abs=0.01)


def test_estimate_warns_of_millimetres_read_as_metres(tmp_path: Path) -> None:
    log = _unitless_csv(tmp_path / "press_mm.csv", position_scale=1e3, time_scale=1.0)
    result = runner.invoke(app, ["estimate", str(log)])
    assert "warning:" in result.stderr and "large for a robot" in result.stderr, result.output
    assert "--units position=mm" in result.stderr
    assert "large for a robot" not in result.stdout
    fixed = runner.invoke(app, ["estimate", str(log), "--units", "position=mm"])
    assert fixed.exit_code == 0, fixed.output
    assert "large for a robot" not in fixed.stderr


@pytest.mark.parametrize("command", ["segment", "view"])
def test_every_command_reading_a_log_shows_the_notes_that_matter(tmp_path: Path, command: str) -> None:
    log = _unitless_csv(tmp_path / "press_mm.csv", position_scale=1e3, time_scale=1.0)
    args = [command, str(log)] + (["--plot", str(tmp_path / "fig.png")] if command == "view" else [])
    result = runner.invoke(app, args)
    assert "large for a robot" in result.stderr, result.output


@pytest.mark.parametrize(("note", "matters"), [
    ("pose: positions reach 601.2 m, large for a robot; if the columns are in mm pass --units position=mm", True),
    ("length columns without a unit in their names: m assumed (override with --units position=...)", True),
    ("time column 'stamp' has no unit; ms guessed from its median step 1 (1000 Hz); override with --units time=...",
     True),
    ("the MCAP file of 1000 bytes is truncated: the 12 messages of its complete chunks were read, the rest is lost",
     True),
    ("--tool-frame tcp ignored: the log has no TF (tf2_msgs/TFMessage) topic", True),
    ("--rate 100 ignored: the time comes from column 'time'", True),
    ("wrench csv:wrench: base frame, because the log does not say (use --wrench-frame tool if it is in the sensor "
     "frame)", True),
    ("pose: the quaternion columns q0, q1, q2, q3 do not say their order; assumed x, y, z, w (ROS order)", True),
    ("/netft_data: also looks like wrench, but /forcetorque is used (choose with --wrench-topic)", True),
    ("MCAP profile 'ros2'", False),
    ("time from column 't_ns' in ns (from its name)", False),
    ("pose: position from pose_x_m, pose_y_m, pose_z_m in m", False),
    ("wrench /robot/wrench: base frame, because its frame_id 'base' is the pose's base frame", False),
    ("/tool_link_ee_pose: 2563 out-of-order stamps sorted", False),
])
def test_which_reading_notes_matter(note: str, matters: bool) -> None:
    assert notes_that_matter([note]) == ([note] if matters else [])


def test_control_law_flags_are_used_and_named_as_sources(press: Path) -> None:
    result = runner.invoke(app, ["estimate", str(press), "--summary", "-", "--kp", "0.2", "--robot-stiffness",
                                 "2kN/m", "--control-period", "20ms", "--deformation", "1.5mm"])
    assert result.exit_code == 0, result.output
    control = json.loads(result.stdout)["control"]
    assert control["kp"] == [0.2] * 3 and control["robot_stiffness_n_per_m"] == [2000.0] * 3
    assert control["period_s"] == pytest.approx(0.02) and control["desired_deformation_m"] == [0.0015] * 3
    assert control["sources"] == {"kp": "--kp", "robot_stiffness_n_per_m": "--robot-stiffness",
                                  "period_s": "--control-period", "desired_deformation_m": "--deformation"}
    assert "K_p = 0.2  (--kp)" in result.stderr and "every 20 ms (--control-period)" in result.stderr


def test_replay_agrees_with_a_command_made_by_the_same_law(press: Path) -> None:
    """The synthetic command is eq. (2) with the true K_e and the filter's estimate is within a few %:
    tick by tick the replay follows the command to a fraction of its change; 40 times the gain does not."""
    same = runner.invoke(app, ["estimate", str(press), "--summary", "-"])
    versus = json.loads(same.stdout)["control"]["replay_vs_command"]
    assert versus["ticks"] > 400
    assert versus["rms_difference_m"] < 0.8 * versus["rms_logged_change_m"], versus
    assert versus["rms_difference_elsewhere_m"] < 0.4 * versus["rms_logged_change_m"], versus
    other = runner.invoke(app, ["estimate", str(press), "--summary", "-", "--kp", "2"])
    other_versus = json.loads(other.stdout)["control"]["replay_vs_command"]
    assert other_versus["rms_difference_m"] > 10 * versus["rms_difference_m"], other_versus
    assert "tick by tick" in same.stderr and "they disagree" in other.stderr


def test_compare_with_command_finds_where_another_law_ran() -> None:
    ticks = np.arange(0, 300) * 10_000_000
    update = np.zeros((300, 3))
    update[:, 2] = 1e-5
    command = np.zeros((300 * 10, 3))
    t_cmd = np.arange(0, 3000) * 1_000_000
    steps = np.full(300, 1e-5)
    steps[100:150] = 0.0  # the logged controller held still for 0.5 s
    command[:, 2] = np.repeat(np.cumsum(steps), 10)
    found = compare_with_command(ticks, update, t_cmd, command, [2])
    assert found is not None
    assert len(found.disagreeing_ns) == 1
    start, end = found.disagreeing_ns[0]
    assert 0.9e9 <= start <= 1.05e9 and 1.45e9 <= end <= 1.6e9
    assert found.rms_difference_elsewhere_m is not None and found.rms_difference_elsewhere_m < 1e-9


def test_summary_table_has_words_where_numbers_are_missing() -> None:
    summary = {
        "source": "x.mcap", "format": "mcap", "contacts": [{"start_s": 1.0, "end_s": None}],
        "surface_position_m": [0.6, 0.0, 0.3], "normal": [0.0, 0.0, -1.0], "force_sign_convention": "force on the tool",
        "axes": {},
        "truth_metrics": {"z": {"max_steady_state_error": float("nan"), "max_settling_time_s": None,
                                "steps_never_settled": 0, "lag_s": float("nan"), "mean_relative_error": None,
                                "segments": []}},
        "phases": {"found": ["A"], "intervals": [{"phase": "A", "start_s": 0.0, "end_s": 1.0,
                                                  "mean_normal_force_n": None, "mean_deformation_m": None,
                                                  "mean_stiffness_n_per_m": None}]},
        "control": {"period_s": 0.01, "kp": [1.0] * 3, "robot_stiffness_n_per_m": [1000.0] * 3,
                    "desired_deformation_m": [0.002] * 3,
                    "sources": {"kp": "default: not in the configuration or the log metadata; set it with --kp",
                                "robot_stiffness_n_per_m": "config", "desired_deformation_m": "config",
                                "period_s": "config"}, "replay_vs_command": None},
    }
    text = format_summary(summary)
    assert "nan" not in text.lower() and " - " not in text and "- %" not in text and "- s" not in text, text
    assert "no stretch of constant truth" in text and "no commanded pose" in text
    assert "set it with --kp" in text


def test_segment_table_has_no_nan() -> None:
    from deftrack_cli.segment import SegmentResult, render_table

    class _Seg:
        intervals = ()

        def phases_found(self) -> list[str]:
            return ["A"]

    row = {"phase": "A", "start_s": 0.0, "end_s": 1.0, "duration_s": 1.0, "mean_normal_force_n": 0.01,
           "peak_normal_force_n": 0.1, "mean_deformation_m": float("nan"), "mean_stiffness_n_per_m": float("nan"),
           "median_stiffness_n_per_m": float("nan"),
           "angular_travel_rad": float("nan"), "evidence": "no contact"}
    text = render_table(SegmentResult(_Seg(), (row,), (), {"framewise_agreement": 1.0,  # type: ignore[arg-type]
                                                             "median_boundary_error_s": float("nan"),
                                                             "matched_boundaries": 0.0, "true_boundaries": 0.0}))
    assert "nan" not in text.lower() and " - " not in text, text
    assert "no boundary to compare" in text


def test_pybullet_says_nothing_when_the_simulator_starts() -> None:
    code = "from deftrack_cli.sim.robot import _import_pybullet; pb, _ = _import_pybullet(); print('ok')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "ok"
    assert "pybullet build time" not in done.stderr and done.stderr.strip() == ""


def test_times_in_tables_are_tidy(press: Path, tmp_path: Path) -> None:
    """Seconds are ns divided by 1e9 (not times 1e-9): 0.009, never 0.009000000000000001."""
    import re

    table = tmp_path / "est.csv"
    assert runner.invoke(app, ["estimate", str(press), "-o", str(table)]).exit_code == 0
    times = pd.read_csv(table, dtype={"time_s": str})["time_s"]
    untidy = [t for t in times if len(t.partition(".")[2]) > 9]  # stamps are ns: 9 decimals at most
    assert not untidy, untidy[:5]
    segments = runner.invoke(app, ["segment", str(press), "-o", "-"])
    seconds = re.findall(r'"(?:start|end|duration)_s": ([0-9.e-]+)', segments.stdout)
    assert seconds and all(len(v.partition(".")[2]) <= 9 for v in seconds), seconds


def test_batch_lists_the_reading_notes_that_matter(tmp_path: Path) -> None:
    log = _unitless_csv(tmp_path / "press_mm.csv", position_scale=1e3, time_scale=1.0)
    out = tmp_path / "results.csv"
    result = runner.invoke(app, ["batch", str(log), "-o", str(out), "--jobs", "1", "--no-segment"])
    assert result.exit_code == 0, result.output
    assert "reading notes that change a result (1 run" in result.stdout and "large for a robot" in result.stdout
    notes = json.loads(pd.read_csv(out)["reading_warnings"][0])
    assert any("large for a robot" in n for n in notes)
