"""Bad and real-world input through the CLI: each case has its exit code and a message fragment.

Every case is run with ``typer.testing.CliRunner``; none may print a traceback.  Exit 1 is a
user-facing error (one ``error: ...`` sentence naming the file), 2 a usage error, 0 a result
whose repairs are said (in ``info``'s notes or as a warning).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import write_run
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream
from deftrack_cli.synthetic import SyntheticSpec, generate

runner = CliRunner()
T0 = 1_700_000_000_000_000_000


def press_run(duration_s: float = 4.0, **spec: object) -> Run:
    """A small press against a 1000 -> 3000 N/m surface (200 Hz, a few hundred samples)."""
    return generate(SyntheticSpec(duration_s=duration_s, pose_rate_hz=200.0, wrench_rate_hz=200.0,
                                  truth_rate_hz=50.0, stiffness_knots=((0.0, 1000.0), (2.5, 1000.0), (2.5, 3000.0)),
                                  **spec))  # type: ignore[arg-type]


def plain_rows(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose stamps [s from start], positions (N, 3) m and forces (N, 3) N on the pose stamps."""
    pose, wrench = run.pose, run.wrench
    t = pose.t_ns.astype(np.float64)
    force = np.column_stack([np.interp(t, wrench.t_ns.astype(np.float64), wrench.force_n[:, a]) for a in range(3)])
    return (pose.t_ns - pose.t_ns[0]) * 1e-9, pose.position_m.copy(), force


def plain_csv(path: Path, t_s: np.ndarray | None, position: np.ndarray, force: np.ndarray | None, *,
              header: str | None = None, pos_scale: float = 1.0) -> Path:
    cols = ([] if t_s is None else [t_s]) + [position[:, a] * pos_scale for a in range(3)]
    names = ([] if t_s is None else ["time_s"]) + ["x", "y", "z"]
    if force is not None:
        cols += [force[:, a] for a in range(3)]
        names += ["fx", "fy", "fz"]
    lines = [header or ",".join(names)]
    lines += [",".join(repr(float(v)) for v in row) for row in zip(*cols, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def csv_from(tmp: Path, edit: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[object, ...]] | None = None,
             name: str = "log.csv", **kwargs: object) -> Path:
    t, x, f = plain_rows(press_run())
    if edit is not None:
        t, x, f = edit(t, x, f)  # type: ignore[assignment]
    return plain_csv(tmp / name, t, x, f, **kwargs)  # type: ignore[arg-type]


def mcap(tmp: Path, name: str = "log.mcap", run: Run | None = None) -> Path:
    return write_run(run or press_run(), tmp / name)


def stamped_log(tmp: Path, name: str, header_ns: Callable[[np.ndarray], np.ndarray]) -> Path:
    """The press in recording order (log time steady at 200 Hz), header stamps ``header_ns(log_ns)``.

    MCAP (``.mcap``), ROS 1 bag (``.bag``) or ROS 2 bag (no suffix), written message by message so
    that the file keeps what the header stamps say (the project's writers use the stamps as log time).
    """
    from deftrack_cli.io import ros_objects

    fmt = {".mcap": "mcap", ".bag": "ros1bag", "": "ros2bag"}[Path(name).suffix]
    store = ros_objects.typestore("ros1" if fmt == "ros1bag" else "cdr")
    t = store.types
    serialize = store.serialize_ros1 if fmt == "ros1bag" else store.serialize_cdr
    path = tmp / name
    _, x, f = plain_rows(press_run())
    log_ns = T0 + np.arange(len(x), dtype=np.int64) * 5_000_000
    stamps = header_ns(log_ns)
    vec, point, quat = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
    topics = (("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped"),
              ("/robot/wrench", "geometry_msgs/msg/WrenchStamped"))

    def messages() -> list[tuple[int, int, bytes]]:
        out = []
        for i in range(len(x)):
            sec, nsec = divmod(int(stamps[i]), 1_000_000_000)
            stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
            fields: dict[str, Any] = {"stamp": stamp, "frame_id": "base"}
            if "seq" in t["std_msgs/msg/Header"].__dataclass_fields__:
                fields["seq"] = i
            header = t["std_msgs/msg/Header"](**fields)
            pose = t["geometry_msgs/msg/PoseStamped"](header=header, pose=t["geometry_msgs/msg/Pose"](
                position=point(x=x[i, 0], y=x[i, 1], z=x[i, 2]), orientation=quat(x=0.0, y=1.0, z=0.0, w=0.0)))
            wrench = t["geometry_msgs/msg/WrenchStamped"](header=header, wrench=t["geometry_msgs/msg/Wrench"](
                force=vec(x=f[i, 0], y=f[i, 1], z=f[i, 2]), torque=vec(x=0.0, y=0.0, z=0.0)))
            out.append((int(log_ns[i]), 0, bytes(serialize(pose, topics[0][1]))))
            out.append((int(log_ns[i]), 1, bytes(serialize(wrench, topics[1][1]))))
        return out

    if fmt == "mcap":
        from mcap.writer import Writer

        with path.open("wb") as handle:
            writer = Writer(handle)
            writer.start(profile="ros2", library="test")
            ids = []
            for topic, msg_type in topics:
                msgdef, _ = store.generate_msgdef(msg_type, ros_version=2)
                sid = writer.register_schema(name=msg_type, encoding="ros2msg", data=msgdef.encode())
                ids.append(writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid))
            for log, k, data in messages():
                writer.add_message(ids[k], log_time=log, publish_time=log, data=data)
            writer.finish()
    elif fmt == "ros1bag":
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as bag1:
            conns = [bag1.add_connection(topic, msg_type, typestore=store) for topic, msg_type in topics]
            for log, k, data in messages():
                bag1.write(conns[k], log, data)
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag2:
            conns = [bag2.add_connection(topic, msg_type, typestore=store) for topic, msg_type in topics]
            for log, k, data in messages():
                bag2.write(conns[k], log, data)
    return path


def header_stamps_zero(name: str) -> Callable[[Path], Path]:
    return lambda tmp: stamped_log(tmp, name, np.zeros_like)


def robot_clock_set_back(log_ns: np.ndarray) -> np.ndarray:
    """Header stamps from a robot clock that is set back by 0.5 s mid-log (the recorder's clock is fine)."""
    out = log_ns - 3_000_000
    out[len(out) // 2 :] -= 500_000_000
    return out


def robot_clock_jumps(name: str) -> Callable[[Path], Path]:
    return lambda tmp: stamped_log(tmp, name, robot_clock_set_back)


def robot_clock_jumps_mcap(tmp: Path) -> Path:
    return stamped_log(tmp, "jump.mcap", robot_clock_set_back)


def big_run(n: int = 40_000) -> Run:
    """40 s at 1 kHz of noise: several 1 MiB chunks, so a cut or a corrupted chunk leaves a readable part."""
    rng = np.random.default_rng(5)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Run("memory", "sim", (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, np.c_[rng.normal(size=(n, 3)), quat],
               POSE_COLUMNS, POSE_UNITS, frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t, rng.normal(size=(n, 6)),
               WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")), base_frame="base")


def renamed(path: Path, name: str) -> Path:
    return path.rename(path.with_name(name))


def only_strings_mcap(tmp: Path) -> Path:
    """An MCAP that carries only message types deftrack does not use (std_msgs/String, a custom type)."""
    from mcap.writer import Writer

    path = tmp / "strings.mcap"
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start(profile="ros2", library="test")
        sid = writer.register_schema(name="my_pkg/msg/Blob", encoding="ros2msg", data=b"uint8[] data\n")
        cid = writer.register_channel(topic="/blob", message_encoding="cdr", schema_id=sid)
        for i in range(10):
            writer.add_message(cid, log_time=T0 + i, publish_time=T0 + i, data=b"\x00\x01\x00\x00\x02\x00\x00\x00ab")
        writer.finish()
    return path


def wrench_only_run() -> Run:
    w = press_run().wrench
    return Run("memory", "sim", (w,), base_frame="base")


def pose_only_run() -> Run:
    p = press_run().pose
    return Run("memory", "sim", (p,), base_frame="base")


def truncated(path: Path, keep: float) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def corrupt_middle(path: Path) -> Path:
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(3)
    mid = len(data) // 2
    data[mid : mid + 256] = rng.integers(0, 256, 256, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    return path


def saturated_run() -> Run:
    """The press with the force sensor clipping at the top of its range for 0.4 s."""
    run = press_run()
    w = run.wrench
    values = w.values.copy()
    limit = -7.5  # F/T convention: force on the tool, pressing down gives negative fz
    values[:, 2] = np.maximum(values[:, 2], limit)
    clipped = Stream(w.topic, w.msg_type, Role.WRENCH, w.t_ns, values, w.columns, w.units, frame_id=w.frame_id)
    return run.with_streams([clipped if s is w else s for s in run.streams])


def short_contact_run() -> Run:
    """Free space with one 8 ms tap: shorter than the contact debounce."""
    n = 800
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000
    rng = np.random.default_rng(1)
    pos = np.c_[np.full(n, 0.4), np.zeros(n), 0.3 + rng.normal(0, 1e-5, n)]
    force = rng.normal(0, 0.05, (n, 6))
    force[400:402, 2] -= 5.0
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Run("memory", "sim", (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, np.c_[pos, quat], POSE_COLUMNS,
               POSE_UNITS, frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t, force, WRENCH_COLUMNS,
               WRENCH_UNITS, frame_id="base")), base_frame="base")


def ros2_dir_without_storage(tmp: Path) -> Path:
    bag = write_run(press_run(), tmp / "bag2")
    for f in bag.iterdir():
        if f.name != "metadata.yaml":
            f.unlink()
    return bag


def sqlite_alone(tmp: Path) -> Path:
    path = tmp / "lonely.db3"
    con = sqlite3.connect(path)
    con.execute("create table t (x int)")
    con.commit()
    con.close()
    return path


def with_existing(path_name: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        (tmp / path_name).write_text("earlier result\n")
        return csv_from(tmp)
    return make


def shuffle_small(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    order = np.arange(len(t))
    order[100:102] = [101, 100]  # two rows swapped: a 5 ms backwards step
    return t[order], x[order], f[order]


def jump_back(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    t = t.copy()
    t[300:] -= 0.5  # the recorder's clock is set back by 0.5 s
    return t, x, f


def duplicate(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    idx = np.r_[np.arange(len(t)), [10, 20, 30]]
    idx.sort(kind="stable")
    return t[idx], x[idx], f[idx]


def nan_rows(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    f = f.copy()
    x = x.copy()
    f[50:53, 1] = np.nan
    x[60, 0] = np.inf
    return t, x, f


def corrupted_values(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    x, f = x.copy(), f.copy()
    x[500, 2] = -1e300  # a flipped exponent bit, in contact
    f[600, 1] = 3e38
    return t, x, f


def all_nan_force(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    return t, x, np.full_like(f, np.nan)


def no_contact(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    return t, x, rng.normal(0, 0.02, f.shape)


def constant_time(t: np.ndarray, x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    return np.zeros_like(t), x, f


@dataclass(frozen=True)
class Case:
    id: str
    make: Callable[[Path], Path]
    args: tuple[str, ...]  # the command and options; "{log}" is the made path, "{tmp}" the folder
    exit_code: int
    fragment: str  # must appear in the output (stdout + stderr), case-insensitive


def write_bytes(name: str, data: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        (tmp / name).write_bytes(data)
        return tmp / name
    return make


CASES = [
    Case("missing-file", lambda tmp: tmp / "nope.mcap", ("info", "{log}"), 1, "no such file"),
    Case("empty-csv", write_bytes("empty.csv", b""), ("info", "{log}"), 1, "the file is empty"),
    Case("empty-mcap", write_bytes("empty.mcap", b""), ("estimate", "{log}"), 1, "the file is empty"),
    Case("zero-length-bag", write_bytes("empty.bag", b""), ("segment", "{log}"), 1, "the file is empty"),
    Case("mcap-magic-only", write_bytes("magic.mcap", b"\x89MCAP0\r\n"), ("estimate", "{log}"), 1, "magic.mcap"),
    Case("bag-header-only", write_bytes("head.bag", b"#ROSBAG V2.0\n"), ("segment", "{log}"), 1, "head.bag"),
    Case("truncated-mcap-recovered", lambda tmp: truncated(mcap(tmp, run=big_run()), 0.6), ("info", "{log}"), 0,
         "is truncated: the 47220 messages of its complete chunks were read, the rest is lost"),
    Case("truncated-mcap-one-chunk", lambda tmp: truncated(mcap(tmp), 0.6), ("estimate", "{log}"), 1,
         "nothing could be recovered"),
    Case("truncated-bag", lambda tmp: truncated(write_run(big_run(), tmp / "log.bag"), 0.6), ("info", "{log}"),
         0, "is truncated: the 44421 messages of its complete chunks were read, the rest is lost"),
    Case("truncated-bag-to-header", lambda tmp: truncated(write_run(press_run(), tmp / "log.bag"), 0.001),
         ("info", "{log}"), 1, "log.bag"),
    Case("corrupted-chunk-bag", lambda tmp: corrupt_middle(write_run(big_run(), tmp / "log.bag")),
         ("info", "{log}"), 0, "(a chunk is shorter than its records say): the 35534 messages before it were read"),
    Case("corrupted-only-chunk-bag", lambda tmp: corrupt_middle(write_run(press_run(), tmp / "log.bag")),
         ("info", "{log}"), 1, "log.bag"),
    Case("wrong-extension-mcap-as-csv", lambda tmp: renamed(mcap(tmp), "log.csv"), ("info", "{log}"), 0,
         "the file extension .csv says csv but the content is mcap"),
    Case("unknown-binary", write_bytes("noise.mcap", bytes(range(256)) * 4), ("info", "{log}"), 1,
         "unknown log format"),
    Case("old-bag-version", write_bytes("old.bag", b"#ROSBAG V1.2\nxxxx"), ("info", "{log}"), 1, "not supported"),
    Case("dir-not-ros2-bag", lambda tmp: (tmp / "folder").mkdir() or tmp / "folder", ("info", "{log}"), 1,
         "not a ROS 2 bag"),
    Case("ros2-bag-storage-missing", ros2_dir_without_storage, ("info", "{log}"), 1, "bag2"),
    Case("sqlite-not-a-bag", sqlite_alone, ("info", "{log}"), 1, "not ROS 2 bag storage"),
    Case("unknown-message-types", only_strings_mcap, ("estimate", "{log}"), 1, "no measured pose stream found"),
    Case("missing-wrench", lambda tmp: write_run(pose_only_run(), tmp / "pose.mcap"), ("estimate", "{log}"), 1,
         "no wrench (force) stream found; name it with --wrench-topic"),
    Case("missing-pose", lambda tmp: write_run(wrench_only_run(), tmp / "wrench.bag"), ("segment", "{log}"), 1,
         "no measured pose stream found; name it with --pose-topic"),
    Case("missing-wrench-csv", lambda tmp: csv_from(tmp, lambda t, x, f: (t, x, None)), ("estimate", "{log}"), 1,
         "no wrench (force) stream found"),
    Case("nan-inf-values", lambda tmp: csv_from(tmp, nan_rows), ("info", "{log}"), 0, "NaN/inf values dropped"),
    Case("non-physical-values", lambda tmp: csv_from(tmp, corrupted_values), ("info", "{log}"), 0,
         "csv:pose: 1 samples with non-physical values (beyond 1e+12 in SI units: corrupted) dropped"),
    Case("non-physical-values-estimate", lambda tmp: csv_from(tmp, corrupted_values), ("estimate", "{log}"), 0,
         "stiffness N/m"),
    Case("all-nan-force", lambda tmp: csv_from(tmp, all_nan_force), ("estimate", "{log}"), 1, "log.csv"),
    Case("duplicated-stamps", lambda tmp: csv_from(tmp, duplicate), ("info", "{log}"), 0,
         "3 samples with a duplicated stamp dropped"),
    Case("non-monotonic-stamps", lambda tmp: csv_from(tmp, shuffle_small), ("info", "{log}"), 0,
         "out-of-order stamps sorted"),
    Case("clock-jumps-back", lambda tmp: csv_from(tmp, jump_back), ("estimate", "{log}"), 1,
         "jumps backwards by 0.495 s (1 times); pass --allow-clock-jumps"),
    Case("clock-jumps-back-allowed", lambda tmp: csv_from(tmp, jump_back), ("info", "{log}", "--allow-clock-jumps"),
         0, "out-of-order stamps sorted"),
    Case("clock-jumps-back-mcap", robot_clock_jumps_mcap, ("estimate", "{log}"), 1,
         "/robot/tcp_pose jumps backwards by 0.495 s (1 times); pass --allow-clock-jumps"),
    Case("clock-jumps-back-mcap-allowed", robot_clock_jumps_mcap, ("info", "{log}", "--allow-clock-jumps"), 0,
         "out-of-order stamps sorted"),
    Case("clock-jumps-back-ros1", robot_clock_jumps("jump.bag"), ("segment", "{log}"), 1,
         "/robot/tcp_pose jumps backwards by 0.495 s (1 times); pass --allow-clock-jumps"),
    Case("clock-jumps-back-ros1-allowed", robot_clock_jumps("jump.bag"), ("info", "{log}", "--allow-clock-jumps"),
         0, "/robot/wrench: 100 samples with a duplicated stamp dropped"),  # the 0.5 s replayed on the 5 ms grid
    Case("clock-jumps-back-ros2", robot_clock_jumps("jump_bag2"), ("info", "{log}"), 1,
         "jumps backwards by 0.495 s (1 times); pass --allow-clock-jumps"),
    Case("clock-jumps-back-ros2-allowed", robot_clock_jumps("jump_bag2"),
         ("estimate", "{log}", "--allow-clock-jumps"), 0, "stiffness"),
    Case("constant-time-column", lambda tmp: csv_from(tmp, constant_time), ("estimate", "{log}"), 1, "log.csv"),
    Case("header-stamps-zero", header_stamps_zero("zero.mcap"), ("info", "{log}"), 0,
         "/robot/tcp_pose: header stamps are zero, log time used"),
    Case("header-stamps-zero-ros1", header_stamps_zero("zero.bag"), ("estimate", "{log}"), 0, "stiffness"),
    Case("header-stamps-zero-ros2", header_stamps_zero("zero_bag2"), ("info", "{log}"), 0,
         "/robot/wrench: header stamps are zero, log time used"),
    Case("csv-in-mm", lambda tmp: csv_from(tmp, header="time_s,x_mm,y_mm,z_mm,fx,fy,fz", pos_scale=1000.0),
         ("info", "{log}"), 0, "in mm, converted to m"),
    Case("mixed-units-mm-and-m", lambda tmp: csv_from(tmp, header="time_s,x_mm,y_m,z_mm,fx,fy,fz"),
         ("info", "{log}"), 0, "columns in mixed units (x_mm in mm, y_m in m, z_mm in mm), each converted to m"),
    Case("unitless-mm-values", lambda tmp: csv_from(tmp, pos_scale=1000.0), ("info", "{log}"), 0, "--units"),
    Case("csv-no-time-column", lambda tmp: csv_from(tmp, lambda t, x, f: (None, x, f)), ("info", "{log}"), 1,
         "--rate HZ"),
    Case("csv-no-time-column-with-rate", lambda tmp: csv_from(tmp, lambda t, x, f: (None, x, f)),
         ("info", "{log}", "--rate", "200"), 0, "200"),
    Case("csv-header-only", write_bytes("h.csv", b"time_s,x,y,z,fx,fy,fz\n"), ("info", "{log}"), 1, "h.csv"),
    Case("csv-garbage-cell", write_bytes("g.csv", b"time_s,x,y,z\n0,1,2,3\n0.1,abc,2,3\n"), ("info", "{log}"), 1,
         "non-numeric value 'abc' at line 3"),
    Case("csv-time-out-of-range", write_bytes("big.csv", b"t_ns,x,y,z\n170000000000000000000000,1,2,3\n1,1,2,3\n"),
         ("info", "{log}"), 1, "too large for a timestamp"),
    Case("csv-ms-out-of-range", write_bytes("ms.csv", b"time_ms,x,y,z\n1e16,1,2,3\n2e16,1,2,3\n"),
         ("info", "{log}"), 1, "'1e16' at line 2, too large for a timestamp"),
    Case("csv-rows-longer-than-header", write_bytes("long.csv", b"time_s,x,y,z\n0,1,2,3,4,5\n" + b"".join(
        b"%.2f,1,2,3\n" % (i / 100) for i in range(1, 20))),
         ("info", "{log}"), 1, "more fields than the 4 column names"),
    Case("csv-binary-garbage", write_bytes("b.csv", b"\x00\xff\xfe" * 50), ("info", "{log}"), 1, "b.csv"),
    Case("short-contact", lambda tmp: write_run(short_contact_run(), tmp / "tap.mcap"), ("estimate", "{log}"), 1,
         "no contact found"),
    Case("no-contact", lambda tmp: csv_from(tmp, no_contact), ("estimate", "{log}"), 1, "no contact found"),
    Case("force-saturation", lambda tmp: write_run(saturated_run(), tmp / "sat.mcap"), ("estimate", "{log}"), 0,
         "saturat"),
    Case("output-exists", with_existing("out.csv"), ("estimate", "{log}", "--out", "{tmp}/out.csv"), 1,
         "already exists; pass --force"),
    Case("output-bad-extension", lambda tmp: csv_from(tmp), ("estimate", "{log}", "--out", "{tmp}/out.xlsx"), 1,
         "unsupported output extension"),
    Case("segment-output-exists", with_existing("phases.json"),
         ("segment", "{log}", "--out", "{tmp}/phases.json"), 1, "already exists"),
    Case("simulate-output-exists", lambda tmp: (tmp / "sim.mcap").write_text("x") and tmp / "sim.mcap",
         ("simulate", "--out", "{log}", "--duration", "0.1"), 1, "already exists"),
    Case("bad-config-toml", lambda tmp: (tmp / "c.toml").write_text("[observer\nx=") and tmp / "c.toml",
         ("config", "--config", "{log}"), 1, "c.toml"),
    Case("unknown-preset", lambda tmp: csv_from(tmp), ("estimate", "{log}", "--preset", "nope"), 2, "nope"),
    Case("bad-normal", lambda tmp: csv_from(tmp), ("estimate", "{log}", "--normal", "sideways"), 1, "--normal"),
    Case("usage-unknown-option", lambda tmp: csv_from(tmp), ("info", "{log}", "--frobnicate"), 2, "no such option"),
    Case("usage-negative-rate", lambda tmp: csv_from(tmp), ("info", "{log}", "--rate", "-5"), 2, "positive rate"),
    Case("usage-bad-wrench-frame", lambda tmp: csv_from(tmp), ("info", "{log}", "--wrench-frame", "sensor"), 2,
         "'sensor' is not one of 'base', 'tool'"),
    Case("usage-bad-columns", lambda tmp: csv_from(tmp), ("info", "{log}", "--columns", "x"), 2,
         "name=value pairs"),
    Case("usage-missing-argument", lambda tmp: tmp, ("estimate",), 2, "missing argument"),
    Case("bad-column-override", lambda tmp: csv_from(tmp), ("info", "{log}", "--columns", "x=nothere"), 1, "nothere"),
    Case("bad-units-override", lambda tmp: csv_from(tmp), ("info", "{log}", "--units", "position=furlong"), 1,
         "furlong"),
]


def test_matrix_is_large_enough() -> None:
    assert len({c.id for c in CASES}) == len(CASES) >= 25


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(tmp_path: Path, case: Case) -> None:
    log = case.make(tmp_path)
    args = [a.format(log=log, tmp=tmp_path) for a in case.args]
    result = runner.invoke(app, args)
    output = result.output
    assert result.exit_code == case.exit_code, output
    assert case.fragment.lower() in output.lower(), output
    assert "Traceback" not in output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), output
    if case.exit_code == 1:
        errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
        assert len(errors) == 1, output  # one sentence, one line
        assert result.stderr.count("error:") == 1
    for leftover in tmp_path.rglob("*.tmp"):
        raise AssertionError(f"temporary output left behind: {leftover}")


def test_debug_shows_the_traceback_of_a_user_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEFTRACK_DEBUG", "0")  # restored (removed) after the test, whatever --debug sets
    log = write_bytes("empty.csv", b"")(tmp_path)
    result = runner.invoke(app, ["--debug", "info", str(log)])
    assert result.exit_code == 1
    from deftrack_cli.errors import LogError

    assert isinstance(result.exception, LogError)
    again = runner.invoke(app, ["info", str(log)])  # --debug does not leak into the next invocation
    assert again.exit_code == 1 and "error: " in again.output
    assert not isinstance(again.exception, LogError)


def test_a_bug_keeps_its_traceback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import deftrack_cli.commands.info

    def broken(*_args: object, **_kwargs: object) -> None:
        raise ZeroDivisionError("a bug")

    monkeypatch.setenv("DEFTRACK_DEBUG", "0")
    monkeypatch.setattr(deftrack_cli.commands.info, "describe_log", broken)
    result = runner.invoke(app, ["info", str(csv_from(tmp_path))])
    assert result.exit_code == 1 and isinstance(result.exception, ZeroDivisionError)
    assert "error: " not in result.output


@pytest.mark.parametrize("command", ["info", "estimate", "segment", "view", "batch", "simulate", "config"])
def test_ctrl_c_exits_130_and_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, command: str) -> None:
    import deftrack_cli.io

    def interrupted(*_args: object, **_kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(deftrack_cli.io, "read_run", interrupted)
    monkeypatch.setattr("deftrack_cli.config.load_config", interrupted)
    monkeypatch.setattr("deftrack_cli.config.effective_toml", interrupted)
    log = csv_from(tmp_path)
    args = {"info": ["info", str(log)], "estimate": ["estimate", str(log)], "segment": ["segment", str(log)],
            "view": ["view", str(log), "--plot", str(tmp_path / "f.png")],
            "batch": ["batch", str(log), "--out", str(tmp_path / "r.csv"), "--jobs", "1"],
            "simulate": ["simulate", "--out", str(tmp_path / "s.mcap")], "config": ["config"]}[command]
    result = runner.invoke(app, args)
    assert result.exit_code == 130, result.output
    assert "interrupted" in result.output
    assert not [p for p in tmp_path.iterdir() if p.name != "log.csv"]


def test_every_command_maps_user_errors() -> None:
    """Each registered command is wrapped by ``user_errors`` (so none can print a user error as a traceback)."""
    for info in app.registered_commands:
        callback = info.callback
        assert callback is not None and hasattr(callback, "__wrapped__"), info.name
