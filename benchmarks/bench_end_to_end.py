"""``deftrack estimate`` end to end on one hour of 1 kHz pose + 1 kHz wrench (7.2 M messages), per format.

Uses the logs of ``bench_ingest.py`` (generated once into ``--dir``; ``--keep`` reuses them): MCAP,
ROS 1 bag, ROS 2 bag (mcap storage) and ROS 2 bag (sqlite3 storage).  For each format, in fresh subprocesses:

* ``deftrack_cli.commands.estimate.estimate_log`` (the library function behind ``deftrack estimate``, no
  output files): total wall time, the split read (``read_run``) / analysis (everything after),
  the CPU time of all threads (total and read: less dependent on a shared machine's load), and
  peak memory (VmHWM of that process);
* plain rosbags ``AnyReader`` + ``deserialize`` of every message of the same file (the baseline
  that only reads), and the ingest ratio against deftrack's read.

A warm-up estimate on the small ``1M`` log fills the numba cache first.  Targets: ingest
>= 1 M messages/s and >= 8x rosbags, whole estimate <= 10 s, peak <= 2 GB.

    python benchmarks/bench_end_to_end.py [--dir /tmp/deftrack_bench] [--keep] [--size 1h] [--no-rosbags]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_ingest import FORMATS, ensure_logs, measure, peak_rss_mb


def child(path: str) -> None:
    """Subprocess entry: estimate_log on ``path`` with the read timed separately; JSON on stdout."""
    import deftrack_cli.io as io
    from deftrack_cli.commands.estimate import estimate_log

    seen: dict[str, float] = {}
    real_read = io.read_run

    def timed_read(*args: object, **kwargs: object) -> object:
        start, cpu = time.perf_counter(), time.process_time()
        run = real_read(*args, **kwargs)  # type: ignore[arg-type]
        seen["read_s"] = time.perf_counter() - start
        seen["read_cpu_s"] = time.process_time() - cpu  # all threads: less dependent on the machine's load
        seen["messages"] = float(sum(len(s) for s in run.streams))
        return run

    io.read_run = timed_read  # type: ignore[assignment]
    start, cpu = time.perf_counter(), time.process_time()
    estimate_log(path, progress=False, warn=lambda _msg: None)
    seen["total_s"] = time.perf_counter() - start
    seen["total_cpu_s"] = time.process_time() - cpu
    seen["peak_mb"] = peak_rss_mb()
    print(json.dumps(seen))


def run_child(path: Path) -> dict[str, float]:
    done = subprocess.run([sys.executable, __file__, "--child", str(path)], check=True, capture_output=True,
                          text=True)
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=Path("/tmp/deftrack_bench"))
    parser.add_argument("--keep", action="store_true", help="reuse logs already generated in --dir")
    parser.add_argument("--size", default="1h")
    parser.add_argument("--formats", default=",".join(FORMATS))
    parser.add_argument("--no-rosbags", action="store_true", help="skip the rosbags baseline")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child)
        return
    paths = ensure_logs(args.dir, args.size, args.keep)
    warm = ensure_logs(args.dir, "1M", args.keep)
    run_child(warm["mcap"])  # numba cache, page cache
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1, 5, 15 min), "
          f"{os.cpu_count()} cores", flush=True)
    for fmt in args.formats.split(","):
        path = paths[fmt]
        est = run_child(path)
        read_rate = est["messages"] / est["read_s"]
        line = (f"{args.size} {fmt:15s} estimate {est['total_s']:6.2f} s (read {est['read_s']:.2f} s = "
                f"{read_rate:,.0f} msg/s, analysis {est['total_s'] - est['read_s']:.2f} s), "
                f"cpu {est['total_cpu_s']:.2f} s (read {est['read_cpu_s']:.2f} s), peak {est['peak_mb']:,.0f} MB")
        if not args.no_rosbags:
            base = measure("rosbags", path)
            rate = base["messages"] / base["wall_s"]
            line += (f" | rosbags AnyReader+deserialize {rate:,.0f} msg/s ({base['wall_s']:.1f} s, "
                     f"peak {base['peak_mb']:,.0f} MB) | ingest ratio {read_rate / rate:.1f}x")
        print(f"{line} | load {os.getloadavg()[0]:.2f}", flush=True)
    print(f"load after: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1, 5, 15 min)")


if __name__ == "__main__":
    main()
