"""``deftrack info`` and :func:`deftrack_cli.commands.info.describe_run`: content, JSON shape, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.commands.info import describe_run, format_description
from deftrack_cli.io import read_run, write_run
from deftrack_cli.model import PHASE_LABELS, POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream

runner = CliRunner()


def sample_run() -> Run:
    """Pose at 100 Hz with one 50 ms gap, wrench at 200 Hz, truth phase; on an epoch clock."""
    t0 = 1_700_000_000_000_000_000
    pose_t = t0 + np.concatenate([np.arange(50), np.arange(54, 100)]) * 10_000_000
    wrench_t = t0 + np.arange(200) * 5_000_000
    rng = np.random.default_rng(3)
    pose = np.column_stack([rng.normal(size=(len(pose_t), 3)), np.tile([0.0, 0.0, 0.0, 1.0], (len(pose_t), 1))])
    streams = (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, pose_t, pose, POSE_COLUMNS,
               POSE_UNITS, frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, wrench_t,
               rng.normal(size=(200, 6)), WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
        Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, pose_t,
               np.zeros(len(pose_t)), ("label",), ("",), labels=PHASE_LABELS),
    )
    return Run("sim.mcap", "mcap", streams, base_frame="base", tool_frame="tool",
               metadata={"deftrack.scenario": "step"}, notes=("an assumption",))


def test_describe_run_rates_jitter_gaps() -> None:
    desc = describe_run(sample_run())
    json.dumps(desc)  # plain values only
    pose, wrench = desc["streams"][0], desc["streams"][1]
    assert pose["count"] == 96 and wrench["count"] == 200
    assert pose["largest_gap_s"] == pytest.approx(0.05)
    assert pose["rate_hz"] == pytest.approx(95 / 0.99)
    assert wrench["rate_hz"] == pytest.approx(200.0) and wrench["jitter_s"] == pytest.approx(0.0)
    assert pose["jitter_s"] > 0
    assert desc["duration_s"] == pytest.approx(0.995)
    assert desc["roles"] == {"pose": "/robot/tcp_pose", "wrench": "/robot/wrench",
                             "truth_phase": "/deftrack/truth/phase"}
    assert desc["streams"][2]["labels"] == list(PHASE_LABELS)
    assert desc["notes"] == ["an assumption"] and desc["metadata"] == {"deftrack.scenario": "step"}


def test_format_description_is_an_aligned_table() -> None:
    text = format_description(describe_run(sample_run()))
    lines = text.splitlines()
    header = next(ln for ln in lines if ln.startswith("topic"))
    rows = lines[lines.index(header) + 1: lines.index(header) + 4]
    for column in ("role", "count", "rate [Hz]", "jitter [ms]", "max gap [ms]"):
        assert column in header
    start = header.index("role")
    assert [r[start:].split()[0] for r in rows] == ["pose", "wrench", "truth_phase"]  # same column in every row
    assert "2023-11-14T22:13:20.000 UTC" in text
    assert "  - an assumption" in text and "deftrack.scenario = step" in text


@pytest.mark.parametrize("name", ["log.csv", "log.mcap", "log.bag", "log_ros2"])
def test_info_json_for_every_format(tmp_path: Path, name: str) -> None:
    path = write_run(sample_run(), tmp_path / name)
    result = runner.invoke(app, ["info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["format"] == {"log.csv": "csv", "log.mcap": "mcap", "log.bag": "ros1bag", "log_ros2": "ros2bag"}[name]
    by_topic = {s["topic"]: s for s in data["streams"]}
    for stream in data["streams"]:
        assert {"topic", "type", "role", "count", "rate_hz", "start_ns", "end_ns", "jitter_s", "largest_gap_s",
                "units", "time_source"} <= stream.keys()
    pose, wrench = by_topic["/robot/tcp_pose"], by_topic["/robot/wrench"]
    assert (pose["role"], pose["count"], pose["start_ns"]) == ("pose", 96, 1_700_000_000_000_000_000)
    assert wrench["role"] == "wrench" and wrench["rate_hz"] == pytest.approx(200.0)
    assert pose["largest_gap_s"] == pytest.approx(0.05)
    assert by_topic["/deftrack/truth/phase"]["role"] == "truth_phase"


def test_info_human_output_on_csv(tmp_path: Path) -> None:
    path = write_run(sample_run(), tmp_path / "log.csv")
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "format     csv" in out
    assert "/robot/tcp_pose" in out and "wrench" in out and "200.00" in out
    assert "x y z [m]" in out and "fx fy fz [N]" in out
    assert "time from column 't_ns' in ns" in out  # the reader's notes are shown
    assert "deftrack.scenario = step" in out


def test_mcap_to_csv_keeps_values(tmp_path: Path) -> None:
    mcap = write_run(sample_run(), tmp_path / "a.mcap")
    from_mcap = read_run(mcap)
    back = read_run(write_run(from_mcap, tmp_path / "a.csv"))
    for stream in from_mcap.streams:
        if len(stream) == 0 or stream.role is Role.OTHER:
            continue
        got = next(s for s in back.streams if s.topic == stream.topic)
        np.testing.assert_array_equal(got.t_ns, stream.t_ns)
        np.testing.assert_array_equal(got.values, stream.values)


def test_info_csv_without_force_still_describes_it(tmp_path: Path) -> None:
    path = tmp_path / "pose_only.csv"
    path.write_text("time_s,x,y,z\n0,0,0,0\n0.1,0,0,1\n")
    result = runner.invoke(app, ["info", str(path), "--json"])
    assert result.exit_code == 0
    assert [s["role"] for s in json.loads(result.stdout)["streams"]] == ["pose"]


def test_info_options_reach_the_reader(tmp_path: Path) -> None:
    path = tmp_path / "odd.csv"
    path.write_text("PosX,PosY,PosZ\n1,2,3\n4,5,6\n")
    result = runner.invoke(app, ["info", str(path), "--json", "--rate", "10", "--units", "position=mm",
                                 "--columns", "x=PosX,y=PosY,z=PosZ"])
    assert result.exit_code == 0, result.output
    pose = json.loads(result.stdout)["streams"][0]
    assert pose["rate_hz"] == pytest.approx(10.0) and pose["time_source"] == "rate"


def _assert_one_sentence_error(result: object, *fragments: str) -> None:
    assert result.exit_code == 1, result.output  # type: ignore[attr-defined]
    err = result.stderr  # type: ignore[attr-defined]
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in result.output  # type: ignore[attr-defined]
    for fragment in fragments:
        assert fragment in err


def test_bad_inputs_exit_1_with_one_sentence(tmp_path: Path) -> None:
    empty = tmp_path / "empty.csv"
    empty.write_bytes(b"")
    _assert_one_sentence_error(runner.invoke(app, ["info", str(empty)]), str(empty), "empty")
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(bytes(range(256)) * 4)
    _assert_one_sentence_error(runner.invoke(app, ["info", str(garbage)]), "unknown log format")
    folder = tmp_path / "folder"
    folder.mkdir()
    _assert_one_sentence_error(runner.invoke(app, ["info", str(folder)]), "without metadata.yaml")
    _assert_one_sentence_error(runner.invoke(app, ["info", str(tmp_path / "missing.mcap")]), "no such file")
    no_time = tmp_path / "no_time.csv"
    no_time.write_text("x,y,z\n1,2,3\n")
    _assert_one_sentence_error(runner.invoke(app, ["info", str(no_time)]), "no time column", "--rate")
    bad_column = tmp_path / "ok.csv"
    bad_column.write_text("time_s,x,y,z\n0,1,2,3\n")
    _assert_one_sentence_error(runner.invoke(app, ["info", str(bad_column), "--columns", "x=Nope"]), "no column")


@pytest.mark.parametrize("args", [
    ["info"],
    ["info", "x.csv", "--bogus"],
    ["info", "x.csv", "--columns", "justaname"],
    ["info", "x.csv", "--wrench-frame", "sideways"],
    ["info", "x.csv", "--rate", "-5"],
])
def test_usage_errors_exit_2(args: list[str]) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert "Traceback" not in result.output
