"""``deftrack estimate`` on a 10-minute 1 kHz log (pose 1 kHz, wrench 500 Hz, truth 2 x 500 Hz: 1.2 M messages).

Generates the synthetic log once (deftrack_cli.synthetic, stiffness stepping every 5 s), writes it
as MCAP with the project's writer into a temporary folder, then times the command end to end in a
fresh process (start-up, reading, contact, two observer passes, control replay, metrics, CSV output).

    python benchmarks/bench_estimate.py [--minutes 10] [--format mcap]
    python benchmarks/bench_estimate.py --stages LOG   # stage times of estimate_run on an existing log

``--stages`` reads LOG in this process, then runs ``deftrack_cli.analysis.estimate_run`` with its
stages wrapped: wall and CPU time of the calling thread for each (the filter and the summary run on
a second thread, shown by its name), the total wall and process CPU time of the analysis, and the
load average before and after (the machine is shared: compare CPU times, not wall times).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

STAGES = {"analysis": ("locate_environment", "refine_rest_position", "run_observer", "motion_of", "normal_force_of",
                       "replay_control", "segment_parts", "_summary"),
          "contact": ("detect_contacts",)}


def stages(log: str) -> None:
    """Stage times of estimate_run on ``log`` (see the module docstring)."""
    import threading

    import deftrack_cli.analysis as analysis
    import deftrack_cli.contact as contact
    from deftrack_cli.config import load_config
    from deftrack_cli.io import read_run

    def wrap(module: Any, name: str) -> None:
        real = getattr(module, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            wall, cpu = time.perf_counter(), time.thread_time()
            try:
                return real(*args, **kwargs)
            finally:
                who = threading.current_thread().name[:12]
                print(f"  {who:12s} {name:22s} wall {time.perf_counter() - wall:6.2f} s"
                      f"  thread CPU {time.thread_time() - cpu:6.2f} s", flush=True)

        setattr(module, name, timed)

    warm = threading.Thread(target=analysis.warm_up)
    warm.start()
    start = time.perf_counter()
    run = read_run(log)
    print(f"read {log}: {time.perf_counter() - start:.2f} s, {sum(len(s) for s in run.streams):,} samples")
    warm.join()
    for name in STAGES["analysis"]:
        if hasattr(analysis, name):  # (older trees have fewer stages)
            wrap(analysis, name)
    analysis.detect_contacts = contact.detect_contacts
    wrap(analysis, "detect_contacts")
    print(f"load {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min), {os.cpu_count()} cores")
    wall, cpu = time.perf_counter(), time.process_time()
    analysis.estimate_run(run, load_config(None, None))
    print(f"estimate_run: wall {time.perf_counter() - wall:.2f} s, CPU {time.process_time() - cpu:.2f} s "
          f"(all threads); load {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--format", default="mcap", choices=["mcap", "ros1bag", "csv"])
    parser.add_argument("--stages", metavar="LOG", help="stage times of estimate_run on this log instead")
    args = parser.parse_args()
    if args.stages:
        stages(args.stages)
        return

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
