"""Benchmark: log a 1-hour, 1 kHz synthetic run (pose, wrench, command, truth, analysis table,
phases) to an .rrd file with deftrack_cli.viz.rerun_view, and draw the Fig. 8 plot of it.

Target (issue 6): the .rrd in under 10 s on the team machine.  Prints the times and the ratio
to the target.  Run: ``python benchmarks/bench_view.py [--minutes 60] [--plot]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_viz_data import make_phases, make_run, make_table

from deftrack_cli.viz.rerun_view import close_recording, log_run, open_recording

TARGET_S = 10.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--plot", action="store_true", help="also time plot_fig8 to a PNG")
    args = parser.parse_args()

    t = time.perf_counter()
    run = make_run(args.minutes * 60.0, 1000.0)
    table = make_table(run)
    phases = make_phases(run)
    print(f"synthetic run: {len(run.pose):,} pose + {len(run.wrench):,} wrench samples, "
          f"table {table.shape}, built in {time.perf_counter() - t:.1f} s")

    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "bench.rrd"
        t = time.perf_counter()
        recording = open_recording("deftrack-bench", rrd)
        counts = log_run(recording, run, table, phases, rest_position_m=[0.5, 0.1, 0.3], normal=[0, 0, -1])
        t_logged = time.perf_counter() - t
        close_recording(recording)
        elapsed = time.perf_counter() - t
        size_mb = rrd.stat().st_size / 1e6
        print(f"rrd: {elapsed:.2f} s (send_columns {t_logged:.2f} s, flush+close {elapsed - t_logged:.2f} s), "
              f"{size_mb:.0f} MB, {sum(counts.values()):,} rows in {len(counts)} entities; "
              f"target {TARGET_S:.0f} s -> ratio {elapsed / TARGET_S:.2f}")
        if args.plot:
            from deftrack_cli.viz.plot import plot_fig8

            t = time.perf_counter()
            plot_fig8(run, table, phases, Path(tmp) / "fig8.png")
            print(f"plot_fig8 png: {time.perf_counter() - t:.2f} s")


if __name__ == "__main__":
    main()
