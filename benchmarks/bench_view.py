"""Benchmark: the Rerun recording of a 1-hour, 1 kHz run (issue 6: ``deftrack view`` writes its .rrd in < 10 s).

Three modes; each prints its times and the ratio to the 10 s target.

* default: a synthetic 1-hour run with a made-up analysis table and phases (tests/test_viz_data.py)
  logged with deftrack_cli.viz.rerun_view, one step after the other with nothing to overlap:
  ``log_streams`` (what the log carries, and importing rerun; calling thread), rerun encoding
  it (its own threads: what deftrack view hides behind the analysis), ``log_run`` (the table)
  and flush + close (what is left after the analysis).  ``--plot`` also times plot_fig8.
* ``--view``: ``deftrack view LOG --rrd`` (deftrack_cli.commands.view.view_log) end to end on the 1-hour
  MCAP of bench_ingest.py (``--dir``; generated there when missing), in fresh subprocesses:
  total wall, read / logged streams / analysis / after the analysis (table + flush + close),
  peak memory (VmHWM).  ``--sequential`` logs everything after the analysis instead (no
  overlap), for comparison.  ``--repeat N`` runs it N times; a first run on the small log warms
  the numba cache.
* ``--full``: the real analysis of a deftrack_cli.synthetic run in this process, then the .rrd.

    python benchmarks/bench_view.py [--minutes 60] [--plot]
    python benchmarks/bench_view.py --view [--dir /tmp/deftrack_bench] [--repeat 2] [--sequential]
    python benchmarks/bench_view.py --full [--minutes 60]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

TARGET_S = 10.0


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min), {os.cpu_count()} cores"


def synthetic(minutes: float, plot: bool) -> None:
    from test_viz_data import make_phases, make_run, make_table

    from deftrack_cli.viz.rerun_view import close_recording, log_run, log_streams, open_recording

    t = time.perf_counter()
    run = make_run(minutes * 60.0, 1000.0)
    table = make_table(run)
    phases = make_phases(run)
    print(f"synthetic run: {len(run.pose):,} pose + {len(run.wrench):,} wrench samples, "
          f"table {table.shape}, built in {time.perf_counter() - t:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "bench.rrd"
        cpu = os.times()
        t = time.perf_counter()
        recording = open_recording("deftrack-bench", rrd)
        log_streams(recording, run)
        t_streams = time.perf_counter() - t
        recording.stream.flush()  # in deftrack view this encoding happens while the analysis runs
        t_encode = time.perf_counter() - t - t_streams
        t = time.perf_counter()
        counts = log_run(recording, run, table, phases, rest_position_m=[0.5, 0.1, 0.3], normal=[0, 0, -1])
        t_table = time.perf_counter() - t
        close_recording(recording)
        t_after = time.perf_counter() - t
        now = os.times()
        cpu_s = now.user - cpu.user + now.system - cpu.system  # every thread of the process, rerun's too
        size_mb = rrd.stat().st_size / 1e6
        total = t_streams + t_encode + t_after
        print(f"rrd: {total:.2f} s one step after the other = streams {t_streams:.2f} s (calling thread) + their "
              f"encoding {t_encode:.2f} s (rerun's threads; overlaps the analysis in deftrack view) + table "
              f"{t_table:.2f} s and flush+close {t_after - t_table:.2f} s (after the analysis); "
              f"{size_mb:.0f} MB, {sum(counts.values()):,} rows in {len(counts)} entities; CPU {cpu_s:.2f} s")
        print(f"rrd work outside the analysis in deftrack view: {t_streams + t_after:.2f} s; "
              f"target {TARGET_S:.0f} s for the whole view -> ratio {(t_streams + t_after) / TARGET_S:.2f}")
        if plot:
            from deftrack_cli.viz.plot import plot_fig8

            t = time.perf_counter()
            plot_fig8(run, table, phases, Path(tmp) / "fig8.png")
            print(f"plot_fig8 png: {time.perf_counter() - t:.2f} s")


def view_child(log: str, rrd: str, sequential: bool) -> None:
    """Subprocess entry: view_log(log, rrd=rrd) with its stages timed; JSON on stdout."""
    from bench_ingest import peak_rss_mb

    import deftrack_cli.analysis as analysis
    import deftrack_cli.io as io
    import deftrack_cli.viz.rerun_view as rerun_view
    from deftrack_cli.commands import view
    from deftrack_cli.viz import sinks

    seen: dict[str, float] = {}

    def timed(module: Any, name: str, key: str) -> None:
        real = getattr(module, name)

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return real(*args, **kwargs)
            finally:
                seen[key] = seen.get(key, 0.0) + time.perf_counter() - start

        setattr(module, name, wrapper)

    timed(io, "read_run", "read_s")
    timed(analysis, "estimate_run", "analysis_s")
    timed(rerun_view, "log_streams", "streams_s")
    timed(sinks.SinkSession, "send", "after_s")
    if sequential:
        sinks.SinkSession.show_streams = lambda self, run: None  # type: ignore[method-assign]
    start, cpu = time.perf_counter(), os.times()
    view.view_log(log, rrd=rrd, progress=False, warn=lambda _message: None)
    seen["total_s"] = time.perf_counter() - start
    now = os.times()
    seen["cpu_s"] = now.user - cpu.user + now.system - cpu.system
    seen["peak_mb"] = peak_rss_mb()
    seen["rrd_mb"] = Path(rrd).stat().st_size / 1e6
    print(json.dumps(seen))


def run_view_child(log: Path, sequential: bool) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        command = [sys.executable, __file__, "--child", str(log), str(Path(tmp) / "view.rrd")]
        done = subprocess.run(command + (["--sequential"] if sequential else []), check=True,
                              capture_output=True, text=True)
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def view_end_to_end(root: Path, repeat: int, sequential: bool) -> None:
    from bench_ingest import ensure_logs

    log = ensure_logs(root, "1h", keep=True)["mcap"]
    run_view_child(ensure_logs(root, "1M", keep=True)["mcap"], sequential)  # numba cache, page cache
    how = "sequential (everything logged after the analysis)" if sequential else "streams logged during the analysis"
    print(f"deftrack view {log} --rrd, {how}")
    for _ in range(repeat):
        print(load(), flush=True)
        r = run_view_child(log, sequential)
        streams = f", logged streams {r['streams_s']:.2f} s" if "streams_s" in r else ""
        print(f"  total {r['total_s']:.2f} s (read {r['read_s']:.2f} s{streams}, analysis {r['analysis_s']:.2f} s, "
              f"after the analysis {r['after_s']:.2f} s), CPU {r['cpu_s']:.1f} s, peak {r['peak_mb']:,.0f} MB, "
              f"rrd {r['rrd_mb']:.0f} MB; "
              f"target {TARGET_S:.0f} s -> ratio {r['total_s'] / TARGET_S:.2f}; "
              f"rrd work outside the analysis {r['total_s'] - r['read_s'] - r['analysis_s']:.2f} s", flush=True)


def full(minutes: float) -> None:
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config
    from deftrack_cli.synthetic import SyntheticSpec, generate
    from deftrack_cli.viz.rerun_view import close_recording, log_run, log_streams, open_recording

    t = time.perf_counter()
    run = generate(SyntheticSpec(duration_s=minutes * 60.0))
    print(f"synthetic Kelvin-Voigt run: {len(run.pose):,} pose + {len(run.wrench):,} wrench samples "
          f"in {time.perf_counter() - t:.1f} s")
    config = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        recording = open_recording("deftrack-bench", Path(tmp) / "full.rrd")
        log_streams(recording, run)  # before the analysis as in deftrack view (there in a thread)
        t_streams = time.perf_counter() - t
        result = estimate_run(run, config)
        t_estimate = time.perf_counter() - t - t_streams
        log_run(recording, run, result.table, result.segments.segmentation.intervals,
                rest_position_m=result.geometry.rest_position_m, normal=result.geometry.normal)
        close_recording(recording)
        total = time.perf_counter() - t
    print(f"logged streams {t_streams:.2f} s, estimate_run {t_estimate:.2f} s, table + close "
          f"{total - t_streams - t_estimate:.2f} s: {total:.2f} s after reading "
          f"(target {TARGET_S:.0f} s -> ratio {total / TARGET_S:.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--plot", action="store_true", help="also time plot_fig8 to a PNG")
    parser.add_argument("--full", action="store_true", help="the real analysis of a synthetic run, then the .rrd")
    parser.add_argument("--view", action="store_true", help="deftrack view of the 1-hour MCAP, end to end")
    parser.add_argument("--dir", type=Path, default=Path("/tmp/deftrack_bench"), help="logs of bench_ingest.py")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--sequential", action="store_true", help="--view without logging during the analysis")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        view_child(args.child[0], args.child[1], args.sequential)
    elif args.view:
        view_end_to_end(args.dir, args.repeat, args.sequential)
    elif args.full:
        full(args.minutes)
    else:
        print(load())
        synthetic(args.minutes, args.plot)


if __name__ == "__main__":
    main()
