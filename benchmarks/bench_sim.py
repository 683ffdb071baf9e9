"""Real-time factor of `deftrack simulate --scenario press` in DIRECT mode.

Usage: python benchmarks/bench_sim.py [DURATION_S]   (default 60)

Prints the wall time of the whole call (imports of pybullet / numba included, as a user sees it)
and of the 1 kHz loop alone, each as a real-time factor (simulated seconds per wall second), and
the load average before and after (the machine is shared: a busy one gives lower factors).
Target (issue 4): >= 20x for a 60 s press.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory


def main() -> None:
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    load_before = os.getloadavg()
    t0, cpu0 = time.perf_counter(), time.process_time()
    from deftrack_cli.config import load_config
    from deftrack_cli.sim.loop import SimParams, simulate, simulate_to_file

    with TemporaryDirectory() as tmp:
        summary = simulate_to_file(SimParams(scenario="press", duration_s=duration_s, seed=0, progress=False),
                                   Path(tmp) / "press.mcap")
        total_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    loop_line = summary.splitlines()[-1]  # "simulated by deftrack (press), 60 s in X s (Nx real time, Y s CPU)"
    print(f"press {duration_s:g} s simulated (pose and F/T at 1 kHz)")
    print(f"  loop alone     : {loop_line.split('), ', 1)[1]}")
    print(f"  whole command  : {total_s:.2f} s wall = {duration_s / total_s:.1f}x real time "
          f"(imports, numba cache load, MCAP writing included; {cpu_s:.2f} s CPU)")
    # The same loop with a 500 Hz F/T sensor (half the observer's force updates), for comparison.
    run = simulate(SimParams(scenario="press", duration_s=duration_s, seed=0, progress=False,
                             config=load_config(overrides={"sim.wrench_rate_hz": 500.0})))
    print(f"  F/T at 500 Hz  : {run.notes[0].split('), ', 1)[1]}")
    print("  (on a shared machine the CPU seconds vary less than the wall time)")
    print("load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}, after: {:.2f} {:.2f} {:.2f}".format(
        *load_before, *os.getloadavg()))


if __name__ == "__main__":
    main()
