"""CSV reader: naming schemes, units, delimiters, free-text lines, overrides, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deftrack_cli.errors import ConfigError, DataError, LogError, MissingStreamError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.csv_reader import read_csv
from deftrack_cli.model import Role, Run


def write(tmp_path: Path, text: str, name: str = "log.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def read(path: Path, **options: object) -> Run:
    return read_csv(path, ReadOptions(**options))  # type: ignore[arg-type]


def notes_of(run: Run) -> str:
    return "\n".join(run.notes)


def test_plain_scheme_x_y_z_quaternion_force_torque(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,x,y,z,qx,qy,qz,qw,fx,fy,fz,tx,ty,tz\n"
                           "0.0,0.1,0.2,0.3,0,0,0,1,1,2,3,0.1,0.2,0.3\n"
                           "0.5,0.4,0.5,0.6,0,0,1,0,4,5,6,0.4,0.5,0.6\n")
    run = read(path)
    np.testing.assert_array_equal(run.pose.t_ns, [0, 500_000_000])
    np.testing.assert_array_equal(run.pose.position_m[1], [0.4, 0.5, 0.6])
    np.testing.assert_array_equal(run.pose.quaternion_xyzw[1], [0, 0, 1, 0])
    np.testing.assert_array_equal(run.wrench.force_n[0], [1, 2, 3])
    np.testing.assert_array_equal(run.wrench.torque_nm[1], [0.4, 0.5, 0.6])
    assert run.format == "csv" and run.pose.time_source == "column"
    assert "'time_s' in s" in notes_of(run)


def test_mm_and_newton_names_converted_and_noted(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,pos_x_mm,pos_y_mm,pos_z_mm,force_x_N,force_y_N,force_z_N\n"
                           "0.0,100,-200,300.5,0.1,0.2,0.3\n0.1,101,-201,301,0.1,0.2,0.3\n")
    run = read(path)
    np.testing.assert_allclose(run.pose.position_m[0], [0.1, -0.2, 0.3005])
    text = notes_of(run)
    assert "in mm, converted to m" in text
    assert "no orientation columns; identity orientation assumed" in text
    assert "no torque columns; torque set to zero" in text
    np.testing.assert_array_equal(run.pose.quaternion_xyzw[0], [0, 0, 0, 1])
    np.testing.assert_array_equal(run.wrench.torque_nm, 0.0)


def test_current_and_goal_with_w_first_quaternion(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,current_pos_x,current_pos_y,current_pos_z,current_orientation_w,"
                           "current_orientation_x,current_orientation_y,current_orientation_z,goal_pos_x,goal_pos_y,"
                           "goal_pos_z,goal_orientation_w,goal_orientation_x,goal_orientation_y,goal_orientation_z,"
                           "force_x,force_y,force_z,torque_x,torque_y,torque_z,joint_1,joint_2\n"
                           "0.0,1,2,3,0.5,0.5,0.5,0.5,4,5,6,1,0,0,0,1,2,3,4,5,6,0.1,0.2\n"
                           "0.05,1,2,3,0,1,0,0,4,5,6,1,0,0,0,1,2,3,4,5,6,0.1,0.2\n")
    run = read(path)
    np.testing.assert_array_equal(run.pose.quaternion_xyzw[1], [1, 0, 0, 0])  # w first in the file
    cmd = run.require(Role.CMD_POSE)
    np.testing.assert_array_equal(cmd.position_m[0], [4, 5, 6])
    np.testing.assert_array_equal(cmd.quaternion_xyzw[0], [0, 0, 0, 1])
    joints = run.require(Role.JOINT_STATES)
    assert joints.columns == ("joint_1/position", "joint_2/position") and joints.units == ("rad", "rad")
    assert "w first" in notes_of(run) and "m assumed" in notes_of(run)


@pytest.mark.parametrize("prefix", ["desired", "cmd", "target"])
def test_command_prefixes_become_cmd_pose(tmp_path: Path, prefix: str) -> None:
    path = write(tmp_path, f"t_ns,x,y,z,{prefix}_x,{prefix}_y,{prefix}_z\n1,0,0,0,1,1,1\n2,0,0,0,2,2,2\n")
    run = read(path)
    np.testing.assert_array_equal(run.require(Role.CMD_POSE).position_m[1], [2, 2, 2])


def test_rostopic_echo_names(tmp_path: Path) -> None:
    header = ("%time,field.header.stamp,field.pose.position.x,field.pose.position.y,field.pose.position.z,"
              "field.pose.orientation.x,field.pose.orientation.y,field.pose.orientation.z,field.pose.orientation.w")
    run = read(write(tmp_path, f"{header}\n1700000000000000000,1,0.1,0.2,0.3,0,0,0,1\n"
                               "1700000000010000000,2,0.1,0.2,0.3,0,0,0,1\n"))
    np.testing.assert_array_equal(run.pose.position_m[0], [0.1, 0.2, 0.3])
    assert int(np.diff(run.pose.t_ns)[0]) == 10_000_000
    assert "ns since the epoch guessed" in notes_of(run)


def test_quat_index_columns_assume_xyzw_and_say_how_to_override(tmp_path: Path) -> None:
    text = "time_s,x,y,z,quat_0,quat_1,quat_2,quat_3\n0,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n"
    path = write(tmp_path, text)
    run = read(path)
    np.testing.assert_array_equal(run.pose.quaternion_xyzw[0], [1, 0, 0, 0])
    assert "assumed x, y, z, w" in notes_of(run) and "--columns qw=quat_0" in notes_of(run)
    swapped = read(path, columns={"qw": "quat_0", "qx": "quat_1", "qy": "quat_2", "qz": "quat_3"})
    np.testing.assert_array_equal(swapped.pose.quaternion_xyzw[0], [0, 0, 0, 1])


def test_roll_pitch_yaw_converted_like_scipy_extrinsic_xyz(tmp_path: Path) -> None:
    rpy = np.array([[0.3, -0.2, 1.1], [-2.0, 0.4, 3.0]])
    rows = "\n".join(f"{i},0,0,0,{r},{p},{y}" for i, (r, p, y) in enumerate(rpy))
    run = read(write(tmp_path, f"time_s,x,y,z,roll,pitch,yaw\n{rows}\n"))
    expected = Rotation.from_euler("xyz", rpy).as_quat()
    got = run.pose.quaternion_xyzw
    np.testing.assert_allclose(np.abs(np.sum(got * expected, axis=1)), 1.0, atol=1e-12)
    # ROS RPY: R = Rz(yaw) Ry(pitch) Rx(roll)
    manual = (Rotation.from_euler("z", rpy[0, 2]) * Rotation.from_euler("y", rpy[0, 1])
              * Rotation.from_euler("x", rpy[0, 0]))
    np.testing.assert_allclose(Rotation.from_quat(got[0]).as_matrix(), manual.as_matrix(), atol=1e-12)
    assert "extrinsic x-y-z" in notes_of(run)


def test_degrees_in_names_converted(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,90,0,0\n"))
    expected = Rotation.from_euler("x", np.pi / 2).as_quat()
    np.testing.assert_allclose(run.pose.quaternion_xyzw[0], expected, atol=1e-12)


@pytest.mark.parametrize(("delimiter", "suffix"), [(";", "csv"), ("\t", "tsv"), (",", "txt")])
def test_delimiters_sniffed(tmp_path: Path, delimiter: str, suffix: str) -> None:
    header = delimiter.join(["time", "x", "y", "z", "fx", "fy", "fz"])
    rows = [delimiter.join(["0.001", "1", "2", "3", "4", "5", "6"]), delimiter.join(["0.002"] + ["1"] * 6)]
    run = read(write(tmp_path, "\n".join([header, *rows]) + "\n", f"log.{suffix}"))
    np.testing.assert_array_equal(run.pose.t_ns, [1_000_000, 2_000_000])
    np.testing.assert_array_equal(run.wrench.force_n[0], [4, 5, 6])


def test_semicolon_with_decimal_comma(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s;x;y;z\n0,5;1,25;2;3\n1,0;1;2;3\n"))
    np.testing.assert_array_equal(run.pose.t_ns, [500_000_000, 1_000_000_000])
    np.testing.assert_array_equal(run.pose.position_m[0], [1.25, 2, 3])


def test_free_text_first_line_skipped(tmp_path: Path) -> None:
    path = write(tmp_path, "Recorded on the bench by Alice, 2019\ntime_s,x,y,z\n0,1,2,3\n1,1,2,3\n")
    run = read(path)
    assert len(run.pose) == 2
    assert "line 1 is free text" in notes_of(run)


def test_sarafun_style_description_with_feature_names_and_rate(tmp_path: Path) -> None:
    names = ["objectRightX(m)", "objectRightY(m)", "objectRightZ(m)", "objectRight roll(radian)",
             "objectRight pitch (radian)", "objectRight yaw (radian)", "objectLeft X (m)", "objectLeft Y (m)",
             "objectLeft Z (m)", "objectRightFx (N)", "objectRightFy (N)", "objectRightFz (N)",
             "objectRightTx (N m)", "objectRightTy (N m)", "objectRightTz (N m)"]
    first = "Freq 500 --> Features: time; " + ";".join(names)
    rows = [";".join([str(i), "0.1", "0.2", "0.3", "0", "0", "0", "9", "9", "9", "1", "2", "3", "4", "5", "6"])
            for i in range(4)]
    run = read(write(tmp_path, "\n".join([first, *rows]) + "\n"))
    np.testing.assert_array_equal(run.pose.t_ns, [0, 2_000_000, 4_000_000, 6_000_000])  # 500 Hz
    np.testing.assert_array_equal(run.pose.position_m[0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(run.wrench.values[0], [1, 2, 3, 4, 5, 6])
    text = notes_of(run)
    assert "500 Hz taken from the description line" in text
    assert "object_right taken as the tool" in text


@pytest.mark.parametrize(("name", "values", "step_ns"), [
    ("t_ns", ("1000", "2000"), 1000),
    ("stamp_ns", ("1700000000000000001", "1700000000000000002"), 1),
    ("timestamp_ms", ("10", "12.5"), 2_500_000),
    ("time_us", ("5", "7"), 2000),
    ("time", ("0.001", "0.002"), 1_000_000),          # no unit: steps of 1 ms -> seconds guessed
    ("time", ("1700000000000000000", "1700000000001000000"), 1_000_000),  # epoch ns guessed
])
def test_time_units(tmp_path: Path, name: str, values: tuple[str, str], step_ns: int) -> None:
    run = read(write(tmp_path, f"{name},x,y,z\n{values[0]},0,0,0\n{values[1]},1,1,1\n"))
    assert int(np.diff(run.pose.t_ns)[0]) == step_ns
    if name == "time":
        assert "has no unit" in notes_of(run) and "guessed" in notes_of(run)


def test_sample_counter_time_column_uses_rate(tmp_path: Path) -> None:
    path = write(tmp_path, "time,x,y,z\n0,0,0,0\n1,0,0,0\n2,0,0,0\n")
    run = read(path, rate_hz=250.0)
    np.testing.assert_array_equal(run.pose.t_ns, [0, 4_000_000, 8_000_000])
    assert "counts samples (steps of 1); 250 Hz from --rate" in notes_of(run)
    guessed = read(path)  # no rate anywhere: steps of 1 read as ms, and said
    np.testing.assert_array_equal(guessed.pose.t_ns, [0, 1_000_000, 2_000_000])
    assert "ms guessed from its median step 1" in notes_of(guessed)


def test_rate_ignored_when_the_time_column_has_units(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n0,0,0,0\n1,0,0,0\n"), rate_hz=250.0)
    np.testing.assert_array_equal(run.pose.t_ns, [0, 1_000_000_000])
    assert "--rate 250 ignored" in notes_of(run)


def test_nanosecond_stamps_are_exact(tmp_path: Path) -> None:
    run = read(write(tmp_path, "t_ns,x,y,z\n1700000000123456789,0,0,0\n1700000000123456790,0,0,0\n"))
    assert run.pose.t_ns.tolist() == [1700000000123456789, 1700000000123456790]


def test_decimal_seconds_are_exact(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n-0.5,0,0,0\n1700000000.123456789,0,0,0\n"))
    assert run.pose.t_ns.tolist() == [-500_000_000, 1700000000123456789]


def test_columns_and_units_override(tmp_path: Path) -> None:
    path = write(tmp_path, "stamp,PosX,PosY,PosZ,Force_Z,Fx2,Fy2\n0,1,2,3,4,5,6\n10,1,2,3,4,5,6\n")
    run = read(path, columns={"time": "stamp", "x": "PosX", "y": "PosY", "z": "PosZ", "fx": "Fx2", "fy": "Fy2",
                              "fz": "Force_Z"}, units={"position": "mm", "time": "ms", "force": "kN"})
    np.testing.assert_array_equal(run.pose.t_ns, [0, 10_000_000])
    np.testing.assert_allclose(run.pose.position_m[0], [0.001, 0.002, 0.003])
    np.testing.assert_allclose(run.wrench.force_n[0], [5000, 6000, 4000])
    assert "--columns" in notes_of(run) and "(--units)" in notes_of(run)


def test_torque_override_in_nmm(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,fx,fy,fz,tx,ty,tz\n0,1,1,1,1000,2000,3000\n"), units={"torque": "Nmm"})
    np.testing.assert_allclose(run.wrench.torque_nm[0], [1, 2, 3])


def test_bad_overrides_are_config_errors(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,x,y,z\n0,0,0,0\n")
    with pytest.raises(ConfigError, match="no column 'nope'"):
        read(path, columns={"x": "nope"})
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        read(path, columns={"colour": "x"})
    with pytest.raises(ConfigError, match="unknown quantity"):
        read(path, units={"speed": "m/s"})
    with pytest.raises(ConfigError, match="not a unit of length"):
        read(path, units={"position": "N"})


def test_no_time_column_refused_then_accepted_with_rate(tmp_path: Path) -> None:
    path = write(tmp_path, "x,y,z,fx,fy,fz\n0,0,0,1,1,1\n1,1,1,1,1,1\n2,2,2,1,1,1\n")
    with pytest.raises(LogError, match=r"no time column .*--columns time=NAME.*--rate HZ") as err:
        read(path)
    assert str(path) in str(err.value)
    run = read(path, rate_hz=100.0)
    np.testing.assert_array_equal(run.pose.t_ns, [0, 10_000_000, 20_000_000])
    assert run.pose.time_source == "rate"
    assert "100 Hz (--rate)" in notes_of(run)


def test_no_force_columns_read_but_require_wrench_fails(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n0,0,0,0\n1,0,0,0\n"))
    assert run.get(Role.WRENCH) is None
    with pytest.raises(MissingStreamError, match=r"log.csv: no wrench \(force\) stream found"):
        run.require(Role.WRENCH)


def test_extra_numeric_columns_kept_as_other_streams(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z,contact_flag,deformed_x_mm,deformed_y_mm,deformed_z_mm,comment\n"
                               "0,0,0,0,1,10,20,30,hello\n1,0,0,0,0,10,20,30,bye\n"))
    others = {s.topic: s for s in run.streams if s.role is Role.OTHER}
    assert set(others) == {"csv:contact_flag", "csv:deformed"}
    np.testing.assert_allclose(others["csv:deformed"].values[0], [0.01, 0.02, 0.03])
    assert others["csv:deformed"].units == ("m", "m", "m")
    assert "csv:deformed: converted to SI: deformed_x_mm (mm -> m)" in notes_of(run)
    assert "non-numeric columns ignored: comment" in notes_of(run)


def test_unitless_large_positions_warn_about_mm(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n0,-4.4,-44.0,-126.7\n"))
    assert "if the columns are in mm pass --units position=mm" in notes_of(run)


def test_duplicated_stamps_dropped_and_counted(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n0,0,0,0\n0.05,1,1,1\n0.05,2,2,2\n0.1,3,3,3\n"))
    assert len(run.pose) == 3
    assert "1 samples with a duplicated stamp dropped" in notes_of(run)


def test_metadata_comment_lines_parsed(tmp_path: Path) -> None:
    run = read(write(tmp_path, "# robot=panda\n# note without value\n# deftrack.kp=1,1,1\ntime_s,x,y,z\n0,0,0,0\n"))
    assert dict(run.metadata) == {"robot": "panda", "deftrack.kp": "1,1,1"}


def test_zero_quaternion_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="zero quaternions"):
        read(write(tmp_path, "time_s,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,0\n"))


@pytest.mark.parametrize(("text", "match"), [
    ("", "no header or data rows"),
    ("time_s,x,y,z\n", "only one line"),
    ("# only=comments\n", "no header or data rows"),
    ("a plain text file\nwith words in it\nand no columns\n", "cannot tell the delimiter"),
    ("time_s,x,y,z\n0,1,2,3\n0.1,abc,2,3\n", r"non-numeric value 'abc' at line 3"),
])
def test_malformed_files_give_one_sentence(tmp_path: Path, text: str, match: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(LogError, match=match) as err:
        read(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_truncated_last_row_is_dropped_and_said(tmp_path: Path) -> None:
    run = read(write(tmp_path, "time_s,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.2,1,"))
    assert len(run.pose) == 2
    assert "1 samples with NaN/inf values dropped" in notes_of(run)


def test_ragged_row_deep_in_the_file_names_the_line(tmp_path: Path) -> None:
    rows = "".join(f"{i * 0.01},1,2,3\n" for i in range(300))
    path = write(tmp_path, "time_s,x,y,z\n" + rows + "9,1,2,3,4,5\n")
    with pytest.raises(LogError, match=r"cannot parse the CSV .*line 302"):
        read(path)


@pytest.mark.parametrize("first_row", ["0.0,0.1,0.2,0.3,1,2,3,", "0.0,0.1,0.2,0.3,1,2,3"])
def test_a_trailing_delimiter_on_the_first_row_is_no_damage(tmp_path: Path, first_row: str) -> None:
    """One empty field more at the end of the first row (a trailing delimiter): read as without it."""
    rows = "".join(f"{0.1 * i:.1f},0.1,0.2,0.3,1,2,{3 + i}\n" for i in range(1, 6))
    run = read(write(tmp_path, f"time_s,x,y,z,fx,fy,fz\n{first_row}\n{rows}"))
    np.testing.assert_array_equal(run.pose.position_m[0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(run.wrench.force_n[:, 2], [3, 4, 5, 6, 7, 8])
    np.testing.assert_array_equal(run.pose.t_ns[:2], [0, 100_000_000])


@pytest.mark.parametrize("first_row", ["0.0,0.1,0.2,0.3,1,2,3,9", "0.0,0.1,0.2,0.3,1,2,3,9,",
                                       "0.0,0.1,0.2,0.3,1,2,3,,"])
def test_a_first_row_longer_than_the_header_is_refused(tmp_path: Path, first_row: str) -> None:
    """More than one trailing empty field, or a value beyond the header: no cell is dropped silently."""
    rows = "".join(f"{0.1 * i:.1f},0.1,0.2,0.3,1,2,3\n" for i in range(1, 6))
    with pytest.raises(LogError, match="more fields than the 7 column names of the header"):
        read(write(tmp_path, f"time_s,x,y,z,fx,fy,fz\n{first_row}\n{rows}"))
