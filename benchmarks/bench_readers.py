"""Read throughput of deftrack's ROS readers against plain rosbags on a 1,000,000-message file.

Writes 500k PoseStamped + 500k WrenchStamped once (MCAP, ROS 1 bag, ROS 2 bag with mcap storage)
into a temporary folder with deftrack's own writers, then times, in the same process:

* deftrack ``read_run`` (everything: decode, clean-up, roles, frames);
* rosbags ``AnyReader`` + ``deserialize_cdr`` / ``deserialize_ros1`` of every message (no columns built);
* for MCAP also ``mcap`` + ``mcap_ros2`` decoding (``iter_decoded_messages``).

Usage: ``python benchmarks/bench_readers.py [--messages 1000000]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from deftrack_cli.io import read_run
from deftrack_cli.io.mcap_writer import write_mcap
from deftrack_cli.io.rosbag1_writer import write_rosbag1
from deftrack_cli.io.rosbag2_writer import write_rosbag2
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream


def make_run(n_total: int) -> Run:
    n = n_total // 2
    rng = np.random.default_rng(1)
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    pose = Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t_ns,
                  np.concatenate([rng.normal(size=(n, 3)), quat], axis=1), POSE_COLUMNS, POSE_UNITS, frame_id="base")
    wrench = Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t_ns + 500_000,
                    rng.normal(size=(n, 6)), WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")
    return Run("bench", "sim", (pose, wrench), base_frame="base")


def timed(func: Callable[[], int]) -> tuple[float, int]:
    start = time.perf_counter()
    count = func()
    return time.perf_counter() - start, count


def ours(path: Path) -> int:
    run = read_run(path)
    return sum(len(s) for s in run.streams)


def anyreader(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    count = 0
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            count += 1
    return count


def mcap_ros2(path: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    count = 0
    with path.open("rb") as handle:
        for _ in make_reader(handle, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=1_000_000)
    args = parser.parse_args()
    run = make_run(args.messages)
    with tempfile.TemporaryDirectory() as tmp:
        files = {"mcap": Path(tmp) / "bench.mcap", "ros1bag": Path(tmp) / "bench.bag",
                 "ros2bag": Path(tmp) / "bench_ros2"}
        writers = {"mcap": write_mcap, "ros1bag": write_rosbag1, "ros2bag": write_rosbag2}
        for fmt, path in files.items():
            seconds, _ = timed(lambda w=writers[fmt], p=path: (w(run, p), 0)[1])
            print(f"write {fmt:8s} {args.messages / seconds:12,.0f} msg/s  ({seconds:.1f} s)", flush=True)
        for fmt, path in files.items():
            t_ours, n_ours = timed(lambda p=path: ours(p))
            t_any, n_any = timed(lambda p=path: anyreader(p))
            line = (f"read  {fmt:8s} deftrack {n_ours / t_ours:12,.0f} msg/s ({t_ours:.1f} s) | "
                    f"rosbags AnyReader+deserialize {n_any / t_any:10,.0f} msg/s ({t_any:.1f} s) | "
                    f"ratio {t_any / t_ours:.1f}x")
            if fmt == "mcap":
                t_m, n_m = timed(lambda p=path: mcap_ros2(p))
                line += f" | mcap+mcap_ros2 {n_m / t_m:10,.0f} msg/s ({t_m:.1f} s), ratio {t_m / t_ours:.1f}x"
            print(line, flush=True)


if __name__ == "__main__":
    main()
