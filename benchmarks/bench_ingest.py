"""Ingest throughput: deftrack ``read_run`` against plain rosbags ``AnyReader`` + ``deserialize`` on the same files.

Generates (once; ``--keep`` reuses what is in ``--dir``) synthetic contact logs of 1 kHz pose +
1 kHz wrench (PoseStamped + WrenchStamped, plus 1 Hz truth topics) with deftrack's own writers, in
MCAP (zstd chunks), ROS 1 bag, ROS 2 bag (mcap storage) and ROS 2 bag (sqlite3 storage, copied from
the mcap one with rosbags):

* ``1M``: 500 s, 1,000,000 messages;
* ``1h``: one hour, 7,200,000 messages;
* ``types``: 250,000 each of TFMessage (2 transforms), JointState (7 joints), Vector3Stamped and
  TransformStamped (read with the pose taken from ``/tf``, so every topic is decoded).

Each read runs in a fresh subprocess so that its peak memory (``ru_maxrss``) is its own.  Prints
messages/s, the ratio to rosbags, wall time and peak memory per format.

    python benchmarks/bench_ingest.py [--dir /tmp/deftrack_bench] [--keep] [--sizes 1M,1h] [--no-rosbags]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SIZES = {"1M": 500.0, "1h": 3600.0}  # seconds of 1 kHz pose + 1 kHz wrench
FORMATS = {"mcap": "log.mcap", "ros1bag": "log.bag", "ros2bag": "log_ros2", "ros2bag-sqlite3": "log_ros2_sqlite3"}


def log_paths(root: Path, size: str) -> dict[str, Path]:
    return {fmt: root / size / name for fmt, name in FORMATS.items()}


def ensure_logs(root: Path, size: str, keep: bool) -> dict[str, Path]:
    """Write the synthetic log of ``size`` in every format under ``root/size`` unless ``keep`` finds it there."""
    import shutil

    paths = log_paths(root, size)
    done = root / size / "complete"
    if keep and done.is_file():
        if not paths["ros2bag-sqlite3"].exists():
            to_sqlite3(paths["ros2bag"], paths["ros2bag-sqlite3"])
        return paths
    from deftrack_cli.io import write_run
    from deftrack_cli.synthetic import SyntheticSpec, generate

    duration = SIZES[size]
    knots: list[tuple[float, float]] = [(0.0, 1000.0)]
    levels = (1000.0, 3000.0, 600.0, 4500.0, 2000.0)
    for i in range(1, int(duration // 5) + 1):
        knots += [(5.0 * i, levels[(i - 1) % 5]), (5.0 * i, levels[i % 5])]
    start = time.perf_counter()
    run = generate(SyntheticSpec(duration_s=duration, stiffness_knots=tuple(knots), wrench_rate_hz=1000.0,
                                 truth_rate_hz=1.0, with_cmd_pose=False))
    print(f"generated {size}: {sum(len(s) for s in run.streams):,} messages in {time.perf_counter() - start:.1f} s",
          flush=True)
    (root / size).mkdir(parents=True, exist_ok=True)
    done.unlink(missing_ok=True)
    for fmt, path in paths.items():
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
        start = time.perf_counter()
        if fmt == "ros2bag-sqlite3":
            to_sqlite3(paths["ros2bag"], path)
        else:
            write_run(run, path, fmt)
        print(f"wrote {path} in {time.perf_counter() - start:.1f} s", flush=True)
    done.write_text("ok\n")
    return paths


def to_sqlite3(source: Path, target: Path) -> None:
    """Copy a ROS 2 bag (mcap storage) into sqlite3 storage with rosbags, custom_data included."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from ruamel.yaml import YAML

    from deftrack_cli.io import ros_objects

    store = ros_objects.typestore("cdr")
    info = YAML(typ="safe").load((source / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    writer = Writer(target, version=9, storage_plugin=StoragePlugin.SQLITE3)
    for key, value in (info.get("custom_data") or {}).items():
        writer.set_custom_data(str(key), str(value))
    with Reader(source) as reader, writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            writer.write(conns[conn.id], t_ns, raw)


TYPE_TOPICS = (("/tf", "tf2_msgs/msg/TFMessage"), ("/robot/joint_states", "sensor_msgs/msg/JointState"),
               ("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped"),
               ("/robot/flange", "geometry_msgs/msg/TransformStamped"))


def _type_messages(encoding: str, n: int) -> list[list[bytes]]:
    """n messages of each TYPE_TOPICS type, 1 kHz stamps: one message per type serialised by rosbags, then
    copies with their stamps and doubles rewritten (the layout does not change, so no per-message objects)."""
    import numpy as np

    from deftrack_cli.io import ros_objects
    from deftrack_cli.io.fast import codec

    store = ros_objects.typestore(encoding)  # type: ignore[arg-type]
    t = store.types
    serialize = store.serialize_ros1 if encoding == "ros1" else store.serialize_cdr

    def header(frame: str) -> object:
        stamp = t["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=0)
        fields = t["std_msgs/msg/Header"].__dataclass_fields__
        return t["std_msgs/msg/Header"](**({"seq": 0} if "seq" in fields else {}), stamp=stamp, frame_id=frame)

    def transform(parent: str, child: str) -> object:
        tf = t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                              rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        return t["geometry_msgs/msg/TransformStamped"](header=header(parent), child_frame_id=child, transform=tf)

    joints = [f"panda_joint{i}" for i in range(1, 8)]
    zeros = np.zeros(7)
    templates = [
        t["tf2_msgs/msg/TFMessage"](transforms=[transform("base", "link1"), transform("link1", "tool")]),
        t["sensor_msgs/msg/JointState"](header=header("base"), name=joints, position=zeros, velocity=zeros,
                                        effort=zeros),
        t["geometry_msgs/msg/Vector3Stamped"](header=header("base"), vector=t["geometry_msgs/msg/Vector3"](
            x=0.0, y=0.0, z=0.0)),
        transform("base", "flange"),
    ]
    rng = np.random.default_rng(2)
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    out = []
    for (_topic, msg_type), obj in zip(TYPE_TOPICS, templates, strict=True):
        raw = bytes(serialize(obj, msg_type))
        tpl = codec._parse(raw, msg_type, encoding)  # type: ignore[arg-type]
        mat = np.tile(np.frombuffer(raw, np.uint8), (n, 1))
        sec, nsec = (t_ns // 1_000_000_000).astype("<u4"), (t_ns % 1_000_000_000).astype("<u4")
        for at in tpl.stamps:
            mat[:, at:at + 4] = sec.view(np.uint8).reshape(n, 4)
            mat[:, at + 4:at + 8] = nsec.view(np.uint8).reshape(n, 4)
        for at, k in tpl.blocks:
            values = rng.normal(size=(n, k))
            if k == 7:  # a transform: unit quaternion
                values[:, 3:7] /= np.linalg.norm(values[:, 3:7], axis=1)[:, None]
            mat[:, at:at + 8 * k] = values.astype("<f8").view(np.uint8).reshape(n, 8 * k)
        flat = mat.tobytes()
        out.append([flat[i * len(raw):(i + 1) * len(raw)] for i in range(n)])
    return out


def ensure_type_logs(root: Path, n: int, keep: bool) -> dict[str, Path]:
    """TFMessage (2 transforms), JointState (7 joints), Vector3Stamped, TransformStamped: n each, every format."""
    import shutil

    paths = log_paths(root, "types")
    done = root / "types" / "complete"
    if keep and done.is_file():
        if not paths["ros2bag-sqlite3"].exists():
            to_sqlite3(paths["ros2bag"], paths["ros2bag-sqlite3"])
        return paths
    (root / "types").mkdir(parents=True, exist_ok=True)
    done.unlink(missing_ok=True)
    order = sorted((i, k) for k in range(len(TYPE_TOPICS)) for i in range(n))
    for fmt, path in paths.items():
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
        start = time.perf_counter()
        if fmt == "ros2bag-sqlite3":
            to_sqlite3(paths["ros2bag"], path)
            continue
        encoding = "ros1" if fmt == "ros1bag" else "cdr"
        raws = _type_messages(encoding, n)
        from deftrack_cli.io import ros_objects

        store = ros_objects.typestore(encoding)  # type: ignore[arg-type]
        log_ns = [1_700_000_000_000_000_000 + i * 1_000_000 + k for i, k in order]
        if fmt == "mcap":
            from mcap.writer import Writer

            with path.open("wb") as handle:
                writer = Writer(handle)
                writer.start(profile="ros2", library="bench")
                ids = []
                for topic, msg_type in TYPE_TOPICS:
                    msgdef, _ = store.generate_msgdef(msg_type, ros_version=2)
                    sid = writer.register_schema(name=msg_type, encoding="ros2msg", data=msgdef.encode())
                    ids.append(writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid))
                for (i, k), t in zip(order, log_ns, strict=True):
                    writer.add_message(ids[k], log_time=t, data=raws[k][i], publish_time=t)
                writer.finish()  # type: ignore[no-untyped-call]
        else:
            if fmt == "ros1bag":
                from rosbags.rosbag1 import Writer as Writer1

                bag: Any = Writer1(path)
            else:
                from rosbags.rosbag2 import StoragePlugin
                from rosbags.rosbag2 import Writer as Writer2

                bag = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
            with bag:
                conns = [bag.add_connection(topic, msg_type, typestore=store) for topic, msg_type in TYPE_TOPICS]
                for (i, k), t in zip(order, log_ns, strict=True):
                    bag.write(conns[k], t, raws[k][i])
        print(f"wrote {path} ({len(order):,} messages) in {time.perf_counter() - start:.1f} s", flush=True)
    done.write_text("ok\n")
    return paths


# ---------------------------------------------------------------------------------- timed readers


def read_ours(path: Path) -> dict[str, float]:
    from deftrack_cli.io import read_run
    from deftrack_cli.io.base import ReadOptions

    # the per-type log: take the pose from /tf so that the TF topic is decoded too
    options = ReadOptions(tool_frame="tool" if path.parent.name == "types" else None)
    start = time.perf_counter()
    run = read_run(path, options)
    wall = time.perf_counter() - start
    return {"messages": float(sum(len(s) for s in run.streams)), "wall_s": wall}


def read_rosbags(path: Path) -> dict[str, float]:
    from rosbags.highlevel import AnyReader

    start = time.perf_counter()
    count = 0
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            count += 1
    return {"messages": float(count), "wall_s": time.perf_counter() - start}


def peak_rss_mb() -> float:
    """Peak resident memory of this process (VmHWM; ru_maxrss would include the parent's, kept across exec)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(which: str, path: str) -> None:
    """Subprocess entry: time one reader, print JSON with the peak RSS."""
    before = resource.getrusage(resource.RUSAGE_SELF)
    result = (read_ours if which == "ours" else read_rosbags)(Path(path))
    usage = resource.getrusage(resource.RUSAGE_SELF)
    result["cpu_s"] = usage.ru_utime + usage.ru_stime - before.ru_utime - before.ru_stime  # less load-dependent
    result["peak_mb"] = peak_rss_mb()
    print(json.dumps(result))


def measure(which: str, path: Path) -> dict[str, float]:
    done = subprocess.run([sys.executable, __file__, "--child", which, str(path)], check=True,
                          capture_output=True, text=True)
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=Path("/tmp/deftrack_bench"))
    parser.add_argument("--keep", action="store_true", help="reuse logs already generated in --dir")
    parser.add_argument("--sizes", default="1M,1h,types", help="1M, 1h (pose + wrench) and/or types "
                        "(250k each of TFMessage, JointState, Vector3Stamped, TransformStamped)")
    parser.add_argument("--formats", default=",".join(FORMATS))
    parser.add_argument("--no-rosbags", action="store_true", help="skip the rosbags baseline")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return
    for size in args.sizes.split(","):
        paths = ensure_type_logs(args.dir, 250_000, args.keep) if size == "types" else \
            ensure_logs(args.dir, size, args.keep)
        for fmt in args.formats.split(","):
            path = paths[fmt]
            ours = measure("ours", path)
            line = (f"{size:5s} {fmt:15s} deftrack {ours['messages'] / ours['wall_s']:10,.0f} msg/s "
                    f"(wall {ours['wall_s']:.2f} s, cpu {ours['cpu_s']:.2f} s, peak {ours['peak_mb']:,.0f} MB)")
            if not args.no_rosbags:
                base = measure("rosbags", path)
                rate, base_rate = ours["messages"] / ours["wall_s"], base["messages"] / base["wall_s"]
                cpu_ratio = (base["cpu_s"] / base["messages"]) / (ours["cpu_s"] / ours["messages"])
                line += (f" | rosbags AnyReader+deserialize {base_rate:9,.0f} msg/s (wall {base['wall_s']:.1f} s, "
                         f"cpu {base['cpu_s']:.1f} s, peak {base['peak_mb']:,.0f} MB) | ratio {rate / base_rate:.1f}x "
                         f"wall, {cpu_ratio:.1f}x cpu")
            print(f"{line} | load {os.getloadavg()[0]:.2f}", flush=True)


if __name__ == "__main__":
    main()
