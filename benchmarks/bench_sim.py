"""Real-time factor of `deftrack simulate` in DIRECT mode: the press, and the assembly of section IV.

Usage: python benchmarks/bench_sim.py [DURATION_S] [--ft500] [--no-assembly]   (default 60)

1. The whole command as a user runs it (`deftrack simulate --scenario press --duration D`, a fresh
   process: interpreter, imports, numba cache load, pybullet, the loop, MCAP writing): its wall
   time and CPU time, each as a real-time factor (simulated seconds per second); then the same
   command for 0.01 s, the fixed cost any run pays, and the factor of the rest.
2. The same in this process, split: imports, set-up (pybullet world, controller warm-up: numba's
   cache), the 1 kHz loop (wall and CPU, from the run's own note) and the MCAP writing.
3. With --ft500: the loop with a 500 Hz F/T sensor (half the observer's force updates).
4. `deftrack simulate --scenario assembly --duration 12` as a whole command, its factors likewise, and its
   loop's share (from the run's note).

The load average before and after is printed: the machine is shared, a busy one gives lower wall
factors; the CPU-time factors vary less.  Targets (issue 19): the whole command >= 30x for a 60 s
press, >= 8x for the 12 s assembly.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

ASSEMBLY_S = 12.0


def _whole_command(duration_s: float, out: Path, scenario: str = "press") -> tuple[float, float, str]:
    """Wall and CPU seconds of `deftrack simulate` in a child process, and what it printed."""
    exe = shutil.which("deftrack") or str(Path(sys.executable).with_name("deftrack"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([exe, "simulate", "--scenario", scenario, "--duration", f"{duration_s:g}", "--out", str(out)],
                          check=True, stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.stdout


def _loop_wall_s(note: str) -> float:
    """The loop's wall time from the run's note "simulated by deftrack (press), 60 s in X s (...)"."""
    return float(note.split(" in ", 1)[1].split(" s ", 1)[0])


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    duration_s = float(args[0]) if args else 60.0
    load_before = os.getloadavg()
    print(f"press {duration_s:g} s simulated (pose and F/T at 1 kHz), DIRECT mode")
    with TemporaryDirectory() as tmp:
        wall, cpu, _ = _whole_command(duration_s, Path(tmp) / "cli.mcap")
        print(f"  whole command : {wall:6.2f} s wall = {duration_s / wall:5.1f}x real time; "
              f"{cpu:6.2f} s CPU = {duration_s / cpu:5.1f}x (target >= 30x for 60 s)")
        # what any run pays whatever its length: interpreter, imports, numba's cache, the pybullet world
        fixed_wall, fixed_cpu, _ = _whole_command(0.01, Path(tmp) / "short.mcap")
        print(f"  of which fixed: {fixed_wall:6.2f} s wall, {fixed_cpu:6.2f} s CPU (the same command for 0.01 s); "
              f"the rest {duration_s / max(wall - fixed_wall, 1e-9):5.1f}x wall, "
              f"{duration_s / max(cpu - fixed_cpu, 1e-9):5.1f}x CPU")

        clock = [(time.perf_counter(), time.process_time())]

        def lap() -> tuple[float, float]:
            clock.append((time.perf_counter(), time.process_time()))
            return clock[-1][0] - clock[-2][0], clock[-1][1] - clock[-2][1]

        from deftrack_cli.config import load_config
        from deftrack_cli.io import write_run
        from deftrack_cli.sim.loop import SimParams, simulate

        imports = lap()
        run = simulate(SimParams(scenario="press", duration_s=duration_s, seed=0, progress=False,
                                 config=load_config()))
        sim = lap()
        write_run(run, Path(tmp) / "press.mcap")
        write = lap()
    note = run.notes[0]  # "simulated by deftrack (press), 60 s in X s (Nx real time, Y s CPU)"
    loop_wall = _loop_wall_s(note)
    loop_cpu = float(note.rsplit(", ", 1)[1].split(" s CPU", 1)[0])
    setup = (sim[0] - loop_wall, sim[1] - loop_cpu)
    print("  in-process parts (wall s / CPU s):")
    for name, (w, c) in (("imports", imports), ("set-up", setup), ("1 kHz loop", (loop_wall, loop_cpu)),
                         ("MCAP writing", write)):
        print(f"    {name:13s}: {w:6.2f} / {c:6.2f}")
    total = tuple(a + b + c for a, b, c in zip(imports, sim, write, strict=True))
    print(f"    {'sum':13s}: {total[0]:6.2f} / {total[1]:6.2f}  = {duration_s / total[0]:.1f}x wall, "
          f"{duration_s / total[1]:.1f}x CPU")
    print(f"  loop alone    : {duration_s / loop_wall:5.1f}x real time wall, {duration_s / loop_cpu:5.1f}x CPU"
          "  (the factor the command's progress bar and note report)")
    if "--ft500" in sys.argv:
        run = simulate(SimParams(scenario="press", duration_s=duration_s, seed=0, progress=False,
                                 config=load_config(overrides={"sim.wrench_rate_hz": 500.0})))
        print(f"  F/T at 500 Hz : {run.notes[0].split('), ', 1)[1]}")
    if "--no-assembly" not in sys.argv:
        with TemporaryDirectory() as tmp:
            wall, cpu, printed = _whole_command(ASSEMBLY_S, Path(tmp) / "assembly.mcap", "assembly")
        print(f"assembly {ASSEMBLY_S:g} s, whole command: {wall:6.2f} s wall = {ASSEMBLY_S / wall:5.1f}x real time; "
              f"{cpu:6.2f} s CPU = {ASSEMBLY_S / cpu:5.1f}x (target >= 8x)")
        note = next(line for line in printed.splitlines() if line.startswith("simulated by deftrack"))
        loop_wall = _loop_wall_s(note)
        print(f"  of which the 1 kHz loop {loop_wall:5.2f} s = {ASSEMBLY_S / loop_wall:5.1f}x real time, the rest "
              f"(start-up, pybullet worlds, writing) {wall - loop_wall:5.2f} s")
    print("load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}, after: {:.2f} {:.2f} {:.2f}".format(
        *load_before, *os.getloadavg()))


if __name__ == "__main__":
    main()
