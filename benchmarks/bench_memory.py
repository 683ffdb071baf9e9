"""Peak resident memory of ``deftrack estimate`` on a long 1 kHz log (default: 1 hour, limit 2 GB).

Generates the synthetic log (pose and wrench at ``--rate`` Hz, stiffness stepping every 5 s, truth
at 100 Hz) in a child process, writes it with the project's writer into a temporary folder, then
runs ``deftrack estimate LOG --out table.parquet`` in a fresh process and samples its resident set
size (psutil, every 20 ms) until it exits; ``ru_maxrss`` of the child confirms the peak.  With
``--profile`` it also reports, in-process with tracemalloc, which stage allocates the most.

    python benchmarks/bench_memory.py [--minutes 60] [--rate 1000] [--format mcap] [--profile] [--keep DIR]

Prints the peak and its ratio to the 2 GB budget (< 1 passes).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

BUDGET_BYTES = 2 * 1024**3

GENERATE = textwrap.dedent("""
    import sys
    from deftrack_cli.io import write_run
    from deftrack_cli.synthetic import SyntheticSpec, generate

    duration, rate, path = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    levels = (1000.0, 3000.0, 600.0, 4500.0, 2000.0)
    knots = [(0.0, 1000.0)]
    for i in range(1, int(duration // 5) + 1):
        knots += [(5.0 * i, levels[(i - 1) % 5]), (5.0 * i, levels[i % 5])]
    run = generate(SyntheticSpec(duration_s=duration, stiffness_knots=tuple(knots), pose_rate_hz=rate,
                                 wrench_rate_hz=rate, truth_rate_hz=100.0, with_cmd_pose=False))
    write_run(run, path)
    print(sum(len(s) for s in run.streams))
""")

ESTIMATE = textwrap.dedent("""
    import resource, sys
    from deftrack_cli.cli.app import app
    try:
        app(args=sys.argv[1:], standalone_mode=False)
    finally:
        sys.stderr.write(f"MAXRSS_KB {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}\\n")
""")

PROFILE = textwrap.dedent("""
    import sys, time, tracemalloc
    tracemalloc.start(1)
    from deftrack_cli.io import read_run
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config
    from deftrack_cli.commands.estimate import write_table
    from pathlib import Path

    def mb(x):
        return f"{x / 2**20:8.0f} MB"

    tracemalloc.reset_peak()
    run = read_run(sys.argv[1])
    cur, peak = tracemalloc.get_traced_memory()
    print(f"read      : held {mb(cur)}  peak {mb(peak)}")
    tracemalloc.reset_peak()
    result = estimate_run(run, load_config(None, None))
    cur, peak = tracemalloc.get_traced_memory()
    print(f"estimate  : held {mb(cur)}  peak {mb(peak)}  (table {mb(result.table.memory_usage(deep=True).sum())})")
    tracemalloc.reset_peak()
    write_table(result, Path(sys.argv[2]), force=True)
    cur, peak = tracemalloc.get_traced_memory()
    print(f"write     : held {mb(cur)}  peak {mb(peak)}")
""")


def peak_rss(cmd: list[str]) -> tuple[int, float, int, str]:
    """Run ``cmd``; return (peak RSS sampled with psutil [B], wall time [s], exit code, stderr)."""
    import psutil

    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ps = psutil.Process(proc.pid)
    peak = 0
    while proc.poll() is None:
        try:
            rss = ps.memory_info().rss + sum(c.memory_info().rss for c in ps.children(recursive=True))
            peak = max(peak, rss)
        except psutil.Error:
            pass
        time.sleep(0.02)
    _, err = proc.communicate()
    text = err.decode(errors="replace")
    if proc.returncode:
        sys.stderr.write(text)
    return peak, time.perf_counter() - start, proc.returncode, text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=1000.0, help="pose and wrench rate [Hz]")
    parser.add_argument("--format", default="mcap", choices=["mcap", "ros1bag", "ros2bag", "csv"])
    parser.add_argument("--profile", action="store_true", help="also show per-stage allocations (tracemalloc)")
    parser.add_argument("--keep", type=Path, help="generate the log into this folder once and reuse it next time")
    args = parser.parse_args()
    suffix = {"mcap": ".mcap", "ros1bag": ".bag", "ros2bag": "", "csv": ".csv"}[args.format]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep if args.keep is not None else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log = folder / f"long_{args.minutes:g}min_{args.rate:g}hz{suffix}"
        count = folder / f"{log.name}.messages"
        start = time.perf_counter()
        if not (args.keep is not None and count.is_file()):
            out = subprocess.run([sys.executable, "-c", GENERATE, str(args.minutes * 60), str(args.rate), str(log)],
                                 check=True, capture_output=True, text=True)
            count.write_text(out.stdout.strip())
        size = sum(p.stat().st_size for p in ([log] if log.is_file() else log.rglob("*")))
        print(f"log: {args.minutes:g} min at {args.rate:g} Hz, {int(count.read_text()):,} messages, {args.format}, "
              f"{size / 2**20:.0f} MB on disk (generated or found in {time.perf_counter() - start:.0f} s)")
        print(f"load: {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min)")
        table = Path(tmp) / "table.parquet"
        cmd = [sys.executable, "-c", ESTIMATE, "estimate", str(log), "--out", str(table), "--force"]
        peak, wall_s, code, err = peak_rss(cmd)
        lines = [line for line in err.splitlines() if line.startswith("MAXRSS_KB ")]
        maxrss = int(lines[-1].split()[1]) * 1024 if lines else 0  # Linux reports kB
        print(f"estimate: exit {code}, {wall_s:.1f} s, peak RSS {peak / 2**20:.0f} MB (psutil, sampled), "
              f"{maxrss / 2**20:.0f} MB (ru_maxrss of the process)")
        print(f"ratio to the 2 GB budget: {max(peak, maxrss) / BUDGET_BYTES:.2f} (< 1 passes)")
        if args.profile:
            subprocess.run([sys.executable, "-c", PROFILE, str(log), str(table)], check=True)


if __name__ == "__main__":
    main()
