"""``deftrack estimate`` on a 10-minute 1 kHz log (pose 1 kHz, wrench 500 Hz, truth 2 x 500 Hz: 1.2 M messages).

Generates the synthetic log once (deftrack_cli.synthetic, stiffness stepping every 5 s), writes it
as MCAP with the project's writer into a temporary folder, then times the command end to end in a
fresh process (start-up, reading, contact, two observer passes, control replay, metrics, CSV output).

    python benchmarks/bench_estimate.py [--minutes 10] [--format mcap]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--format", default="mcap", choices=["mcap", "ros1bag", "csv"])
    args = parser.parse_args()

    from deftrack_cli.io import write_run
    from deftrack_cli.synthetic import SyntheticSpec, generate

    duration = args.minutes * 60.0
    knots: list[tuple[float, float]] = [(0.0, 1000.0)]
    levels = (1000.0, 3000.0, 600.0, 4500.0, 2000.0)
    for i in range(1, int(duration // 5) + 1):
        knots += [(5.0 * i, levels[(i - 1) % 5]), (5.0 * i, levels[i % 5])]
    start = time.perf_counter()
    run = generate(SyntheticSpec(duration_s=duration, stiffness_knots=tuple(knots), truth_rate_hz=500.0,
                                 with_cmd_pose=False))
    gen_s = time.perf_counter() - start
    messages = sum(len(s) for s in run.streams)
    suffix = {"mcap": ".mcap", "ros1bag": ".bag", "csv": ".csv"}[args.format]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / f"long{suffix}"
        start = time.perf_counter()
        write_run(run, log, args.format)
        write_s = time.perf_counter() - start
        out = Path(tmp) / "est.csv"
        cmd = [sys.executable, "-m", "deftrack_cli", "estimate", str(log), "--out", str(out)]
        subprocess.run(cmd, check=True, capture_output=True)  # warm the numba cache
        out.unlink()
        start = time.perf_counter()
        done = subprocess.run(cmd, check=True, capture_output=True, text=True)
        est_s = time.perf_counter() - start
    print(f"log: {args.minutes:g} min, {messages:,} messages, {args.format} "
          f"(generated in {gen_s:.1f} s, written in {write_s:.1f} s)")
    print(f"deftrack estimate: {est_s:.2f} s wall clock (target < 15 s)")
    print("\n".join(done.stdout.splitlines()[:9]))


if __name__ == "__main__":
    main()
