"""Benchmark: log a 1-hour, 1 kHz synthetic run (pose, wrench, command, truth, analysis table,
phases) to an .rrd file with deftrack_cli.viz.rerun_view, and draw the Fig. 8 plot of it.

Target (issue 6): the .rrd in under 10 s on the team machine.  Prints the times and the ratio
to the target.  Run: ``python benchmarks/bench_view.py [--minutes 60] [--plot] [--full]``.
``--full`` times what ``deftrack view`` does after reading the log instead: the real analysis
(contact, EKF, control replay, phases) of a deftrack_cli.synthetic run, then the .rrd.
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
    parser.add_argument("--full", action="store_true", help="the real analysis instead of a made-up table")
    args = parser.parse_args()
    if args.full:
        full(args.minutes)
        return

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


def full(minutes: float) -> None:
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config
    from deftrack_cli.synthetic import SyntheticSpec, generate

    t = time.perf_counter()
    run = generate(SyntheticSpec(duration_s=minutes * 60.0))
    print(f"synthetic Kelvin-Voigt run: {len(run.pose):,} pose + {len(run.wrench):,} wrench samples "
          f"in {time.perf_counter() - t:.1f} s")
    config = load_config()
    t = time.perf_counter()
    result = estimate_run(run, config)
    t_estimate = time.perf_counter() - t
    t = time.perf_counter()
    phases = result.segments.segmentation.intervals  # segmented inside estimate_run
    t_phases = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        recording = open_recording("deftrack-bench", Path(tmp) / "full.rrd")
        log_run(recording, run, result.table, phases, rest_position_m=result.geometry.rest_position_m,
                normal=result.geometry.normal)
        close_recording(recording)
        t_rrd = time.perf_counter() - t
    total = t_estimate + t_phases + t_rrd
    print(f"estimate_run {t_estimate:.2f} s, phases {t_phases:.2f} s, rrd {t_rrd:.2f} s: "
          f"{total:.2f} s after reading (target {TARGET_S:.0f} s -> ratio {total / TARGET_S:.2f})")


if __name__ == "__main__":
    main()
