"""CSV writer -> CSV reader round trips: every role, exact stamps and float64 values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from deftrack_cli.io import read_run, write_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.csv_reader import read_csv
from deftrack_cli.io.csv_writer import write_csv
from deftrack_cli.model import (
    PHASE_LABELS,
    POSE_COLUMNS,
    POSE_UNITS,
    WRENCH_COLUMNS,
    WRENCH_UNITS,
    Role,
    Run,
    Stream,
)


def _unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def full_run(n: int = 20, seed: int = 0) -> Run:
    """A run with one stream of every role, on different clocks (so the outer join leaves holes)."""
    rng = np.random.default_rng(seed)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    pose = np.column_stack([rng.normal(size=(n, 3)), _unit_quaternions(rng, n)])
    cmd = np.column_stack([rng.normal(size=(n, 3)), _unit_quaternions(rng, n)])
    streams = (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, pose, POSE_COLUMNS, POSE_UNITS,
               frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t[::2] + 333,
               rng.normal(size=(len(t[::2]), 6)), WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
        Stream("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", Role.CMD_POSE, t[1::3], cmd[1::3],
               POSE_COLUMNS, POSE_UNITS),
        Stream("/robot/joint_states", "sensor_msgs/msg/JointState", Role.JOINT_STATES, t,
               rng.normal(size=(n, 4)), ("iiwa_joint_1/position", "iiwa_joint_1/velocity", "iiwa_joint_1/effort",
                                         "iiwa_joint_2/position"), ("rad", "rad/s", "N·m", "rad")),
        Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_STIFFNESS, t,
               rng.uniform(100, 5000, size=(n, 3)), ("x", "y", "z"), ("N/m",) * 3),
        Stream("/deftrack/truth/damping", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_DAMPING, t,
               rng.uniform(1, 50, size=(n, 3)), ("x", "y", "z"), ("N·s/m",) * 3),
        Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, t,
               rng.integers(0, 4, size=n).astype(float), ("label",), ("",), labels=PHASE_LABELS),
        Stream("/gripper/width", "std_msgs/msg/Float64", Role.OTHER, t[::4], rng.normal(size=len(t[::4])),
               ("data",), ("",)),
    )
    return Run("sim.mcap", "mcap", streams, base_frame="base", tool_frame="tool",
               metadata={"deftrack.kp": "1,1,1", "deftrack.scenario": "step", "odd": "a=b\nsecond line"})


def assert_same_streams(original: Run, back: Run) -> None:
    for stream in original.streams:
        if len(stream) == 0:
            continue  # a CSV row needs a stamp: empty streams are not written
        got = next(s for s in back.streams if s.topic == stream.topic)
        assert got.role is stream.role
        np.testing.assert_array_equal(got.t_ns, stream.t_ns)
        if stream.role is Role.TRUTH_PHASE:
            assert [got.label_at(i) for i in range(len(got))] == [stream.label_at(i) for i in range(len(stream))]
        else:
            assert got.columns == stream.columns
            np.testing.assert_array_equal(got.values, stream.values)  # bit-exact, not approximately


def test_every_role_round_trips_exactly(tmp_path: Path) -> None:
    run = full_run()
    path = tmp_path / "run.csv"
    write_csv(run, path)
    back = read_csv(path, ReadOptions())
    assert_same_streams(run, back)
    assert dict(back.metadata) == dict(run.metadata)
    assert (back.base_frame, back.tool_frame) == ("base", "tool")
    assert back.get(Role.WRENCH) is not None and back.wrench.frame_id == "base"
    assert back.get(Role.JOINT_STATES).units == ("rad", "rad/s", "N·m", "rad")  # type: ignore[union-attr]
    assert back.get(Role.TRUTH_DAMPING).units == ("N·s/m",) * 3  # type: ignore[union-attr]


def test_written_layout_names_units_and_comments(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    write_csv(full_run(6), path)
    lines = path.read_text().splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    header = lines[len(comments)].split(",")
    assert all(ln.startswith("#") for ln in lines[: len(comments)])
    assert "# deftrack.kp=1,1,1" in comments
    assert header[0] == "t_ns"
    for name in ("pose_x_m", "pose_qw", "wrench_fx_n", "wrench_tz_nm", "cmd_pose_qw", "truth_stiffness_x_n_per_m",
                 "truth_damping_z_ns_per_m", "truth_phase", "joint_iiwa_joint_1_position_rad",
                 "joint_iiwa_joint_1_velocity_rad_per_s", "joint_iiwa_joint_1_effort_nm"):
        assert name in header
    # outer join: the wrench stamps are offset, so pose rows have empty wrench cells
    first = lines[len(comments) + 1].split(",")
    assert first[header.index("wrench_fx_n")] == ""
    assert first[header.index("truth_phase")] in PHASE_LABELS


def test_write_run_dispatches_csv_and_read_run_reads_it(tmp_path: Path) -> None:
    run = full_run(8)
    path = write_run(run, tmp_path / "out.csv")
    assert_same_streams(run, read_run(path))


_floats = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    steps=arrays(np.int64, st.integers(1, 30), elements=st.integers(1, 10**12)),
    start=st.integers(-(10**18), 10**18),
    data=st.data(),
)
def test_property_stamps_and_values_round_trip(tmp_path: Path, steps: np.ndarray, start: int,
                                               data: st.DataObject) -> None:
    t_ns = start + np.cumsum(steps)
    n = len(t_ns)
    position = data.draw(arrays(np.float64, (n, 3), elements=_floats))
    quat = data.draw(arrays(np.float64, (n, 4), elements=st.floats(0.1, 1.0)))
    quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    wrench = data.draw(arrays(np.float64, (n, 6), elements=_floats))
    stiffness = data.draw(arrays(np.float64, (n, 3), elements=_floats))
    phases = data.draw(arrays(np.float64, n, elements=st.sampled_from([0.0, 1.0, 2.0, 3.0])))
    joints = data.draw(arrays(np.float64, (n, 3), elements=_floats))
    every = data.draw(st.integers(1, 3))
    offset = data.draw(st.integers(0, 2))
    run = Run("p", "mcap", (
        Stream("/p", "t", Role.POSE, t_ns, np.column_stack([position, quat]), POSE_COLUMNS, POSE_UNITS),
        Stream("/c", "t", Role.CMD_POSE, t_ns[offset:], np.column_stack([position, quat])[offset:][:, [2, 1, 0, 3,
               4, 5, 6]], POSE_COLUMNS, POSE_UNITS),
        Stream("/w", "t", Role.WRENCH, t_ns[::every], wrench[::every], WRENCH_COLUMNS, WRENCH_UNITS),
        Stream("/j", "t", Role.JOINT_STATES, t_ns, joints, ("a/position", "a/velocity", "b/effort"),
               ("rad", "rad/s", "N·m")),
        Stream("/d", "t", Role.TRUTH_DAMPING, t_ns[::every], stiffness[::every] / 7, ("x", "y", "z"),
               ("N·s/m",) * 3),
        Stream("/k", "t", Role.TRUTH_STIFFNESS, t_ns, stiffness, ("x", "y", "z"), ("N/m",) * 3),
        Stream("/ph", "t", Role.TRUTH_PHASE, t_ns, phases, ("label",), ("",), labels=PHASE_LABELS),
    ))
    path = tmp_path / "prop.csv"
    write_csv(run, path)
    back = read_csv(path, ReadOptions())
    assert_same_streams(run, back)


def test_writer_refuses_metadata_key_with_equals_sign(tmp_path: Path) -> None:
    from deftrack_cli.errors import OutputError

    run = Run("x", "csv", full_run(3).streams, metadata={"a=b": "c"})
    with pytest.raises(OutputError, match="metadata key"):
        write_csv(run, tmp_path / "bad.csv")
