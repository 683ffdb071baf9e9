"""Ingest throughput: deftrack ``read_run`` against plain rosbags ``AnyReader`` + ``deserialize`` on the same files.

Generates (once; ``--keep`` reuses what is in ``--dir``) synthetic contact logs of 1 kHz pose +
1 kHz wrench (PoseStamped + WrenchStamped, plus 1 Hz truth topics) with deftrack's own writers, in
MCAP (zstd chunks), ROS 1 bag and ROS 2 bag (mcap storage):

* ``1M``: 500 s, 1,000,000 messages;
* ``1h``: one hour, 7,200,000 messages.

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

SIZES = {"1M": 500.0, "1h": 3600.0}  # seconds of 1 kHz pose + 1 kHz wrench
FORMATS = {"mcap": "log.mcap", "ros1bag": "log.bag", "ros2bag": "log_ros2"}


def log_paths(root: Path, size: str) -> dict[str, Path]:
    return {fmt: root / size / name for fmt, name in FORMATS.items()}


def ensure_logs(root: Path, size: str, keep: bool) -> dict[str, Path]:
    """Write the synthetic log of ``size`` in every format under ``root/size`` unless ``keep`` finds it there."""
    import shutil

    paths = log_paths(root, size)
    done = root / size / "complete"
    if keep and done.is_file():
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
        write_run(run, path, fmt)
        print(f"wrote {path} in {time.perf_counter() - start:.1f} s", flush=True)
    done.write_text("ok\n")
    return paths


# ---------------------------------------------------------------------------------- timed readers


def read_ours(path: Path) -> dict[str, float]:
    from deftrack_cli.io import read_run

    start = time.perf_counter()
    run = read_run(path)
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


def child(which: str, path: str) -> None:
    """Subprocess entry: time one reader, print JSON with the peak RSS."""
    before = resource.getrusage(resource.RUSAGE_SELF)
    result = (read_ours if which == "ours" else read_rosbags)(Path(path))
    usage = resource.getrusage(resource.RUSAGE_SELF)
    result["cpu_s"] = usage.ru_utime + usage.ru_stime - before.ru_utime - before.ru_stime  # less load-dependent
    result["peak_mb"] = usage.ru_maxrss / 1024.0  # Linux: KiB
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
    parser.add_argument("--sizes", default="1M,1h")
    parser.add_argument("--formats", default=",".join(FORMATS))
    parser.add_argument("--no-rosbags", action="store_true", help="skip the rosbags baseline")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return
    for size in args.sizes.split(","):
        paths = ensure_logs(args.dir, size, args.keep)
        for fmt in args.formats.split(","):
            path = paths[fmt]
            ours = measure("ours", path)
            line = (f"{size:3s} {fmt:8s} deftrack {ours['messages'] / ours['wall_s']:10,.0f} msg/s "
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
