"""``deftrack estimate`` where users wait for it: an hour of many presses, and short logs (issue 19).

Every figure is a ratio to a baseline measured in the same run, on the same machine:

1. **The 120-contact hour**: one hour of 1 kHz pose + 500 Hz wrench (+ 50 Hz truth: 5.76 M messages)
   with 120 separate presses (the tool lifted off for 1 s every 30 s; stiffness stepping every 5 s),
   written once as MCAP into ``--dir`` (reused with ``--keep``).  ``deftrack estimate LOG --out
   table.parquet`` in a fresh process: wall time, CPU time (the forked child's included) and peak
   memory; against plain rosbags (``AnyReader`` + ``deserialize``) decoding the first tenth of the
   same file.  Targets: <= 5 s, <= 0.5x the rosbags tenth, <= 2 GB.  Then the same command with numpy's
   huge pages off (``NUMPY_MADVISE_HUGEPAGE=0``), beside how long a fresh process takes to first touch
   1 GB with and without them: the machine's share of the time, told apart from deftrack's.
2. **Short logs**: ``deftrack estimate sample_logs/press.mcap`` (8 s) and ``deftrack info`` of it
   against ``python -c "import numpy, scipy.linalg, pandas"``, each the median of ``--repeat`` runs
   taken in turn.  Targets: <= 1.2x and <= 0.6x.  Beside them, numba's own start-up (importing it and
   loading one cached kernel, the first load setting numba up) as the same ratio: the floor of any
   command that runs the compiled filter.

The machine is shared: the load average is printed before and after; compare CPU times, and ratios
of runs taken in turn, rather than single wall times.

    python benchmarks/bench_estimate.py [--dir /tmp/deftrack_bench] [--keep] [--only hour|short] [--repeat 5]
    python benchmarks/bench_estimate.py --long MINUTES   # one long contact instead (stiffness steps every 5 s)
    python benchmarks/bench_estimate.py --stages LOG     # stage times of estimate_run on an existing log

``--stages`` reads LOG in this process, then runs ``deftrack_cli.analysis.estimate_run`` with its
stages wrapped: wall and CPU time of the calling thread for each (the filter and the summary run on
a second thread, shown by its name; a forked child's stages print too, as ``MainThread`` or the
thread it was forked from), the total wall and process CPU time of the analysis, and the load
average before and after.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the deftrack command runs (cli/app.py)

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_logs" / "press.mcap"
STAGES = {"analysis": ("locate_environment", "refine_rest_position", "run_observer", "motion_of", "normal_force_of",
                       "replay_control", "segment_parts", "_summary"),
          "contact": ("detect_contacts",)}
HOUR_S, PRESS_EVERY_S, LIFT_S = 3600.0, 30.0, 1.0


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
          f"(all threads of this process); load {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def _stepping(duration_s: float) -> tuple[tuple[float, float], ...]:
    """Stiffness knots stepping every 5 s through five levels [N/m]."""
    levels = (1000.0, 3000.0, 600.0, 4500.0, 2000.0)
    knots: list[tuple[float, float]] = [(0.0, 1000.0)]
    for i in range(1, int(duration_s // 5) + 1):
        knots += [(5.0 * i, levels[(i - 1) % 5]), (5.0 * i, levels[i % 5])]
    return tuple(knots)


def hour_log(root: Path, keep: bool) -> Path:
    """The 120-contact hour as MCAP under ``root`` (generated unless ``keep`` finds it there)."""
    path = root / "presses_120.mcap"
    if keep and path.is_file():
        return path
    from deftrack_cli.io import write_run
    from deftrack_cli.synthetic import SyntheticSpec, generate

    lifts = tuple((PRESS_EVERY_S * (i + 1) - 4.0, PRESS_EVERY_S * (i + 1) - 4.0 + LIFT_S)
                  for i in range(int(HOUR_S // PRESS_EVERY_S)))
    start = time.perf_counter()
    run = generate(SyntheticSpec(duration_s=HOUR_S, stiffness_knots=_stepping(HOUR_S), lift_intervals=lifts,
                                 truth_rate_hz=50.0, with_cmd_pose=False))
    root.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    write_run(run, path)
    print(f"generated {path}: {sum(len(s) for s in run.streams):,} messages in {time.perf_counter() - start:.0f} s",
          flush=True)
    return path


class Usage(NamedTuple):
    """What a fresh process took: wall s, CPU s (user + system, forked children included), peak resident
    memory [GB], the system part of the CPU s, and its minor page faults (memory it touched first)."""

    wall_s: float
    cpu_s: float
    peak_gb: float
    system_s: float
    minor_faults: int


def _command(args: list[str], env: dict[str, str] | None = None) -> Usage:
    """The :class:`Usage` of ``args`` run as a fresh process (in ``env``, default this one's)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    system = after.ru_stime - before.ru_stime
    # ru_maxrss: kB, the largest child so far
    return Usage(wall, (after.ru_utime - before.ru_utime) + system, after.ru_maxrss / 1024**2, system,
                 after.ru_minflt - before.ru_minflt)


def fresh_memory_s_per_gb(huge_pages: bool = True) -> float:
    """Seconds a fresh process takes to first touch 1 GB (filling 512 MB, minus refilling it).

    On a virtual machine whose host takes back the guest's free memory (a balloon's free-page reporting),
    memory is slow to touch the first time after a pause: the same fill varies by 20x between machines
    and moments, and an hour's analysis touches a few GB.  Printed beside the wall time so it can be
    told apart from the program's own work.  numpy asks the kernel for transparent huge pages for
    large arrays; with ``defrag = madvise`` (this machine's setting) the faulting process compacts
    memory itself to find them, which is where most of that spread comes from: ``huge_pages=False``
    measures the same fill with ``NUMPY_MADVISE_HUGEPAGE=0`` (4 KiB pages).
    """
    code = ("import time, numpy as np\n"
            "a = np.empty(1 << 26); t = time.perf_counter(); a.fill(1.0); first = time.perf_counter() - t\n"
            "t = time.perf_counter(); a.fill(2.0); print(2 * (first - (time.perf_counter() - t)))")
    env = {**os.environ, "NUMPY_MADVISE_HUGEPAGE": "1" if huge_pages else "0"}
    return float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                env=env).stdout)


def _deftrack(*args: str) -> list[str]:
    return [sys.executable, "-m", "deftrack_cli", *args]


def rosbags_tenth(path: Path) -> tuple[float, int]:
    """Wall s and messages of plain rosbags decoding the first tenth (in time) of ``path``."""
    from rosbags.highlevel import AnyReader

    start = time.perf_counter()
    count = 0
    with AnyReader([path]) as reader:
        stop = reader.start_time + (reader.end_time - reader.start_time) // 10
        for conn, _t, raw in reader.messages(stop=stop):
            reader.deserialize(raw, conn.msgtype)
            count += 1
    return time.perf_counter() - start, count


def bench_hour(root: Path, keep: bool) -> None:
    log = hour_log(root, keep)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "table.parquet"
        _compiled_modules_warm(_deftrack("estimate", str(SAMPLE)))
        load = os.getloadavg()[0]
        fresh = fresh_memory_s_per_gb()
        fresh_small_pages = fresh_memory_s_per_gb(huge_pages=False)
        used = _command(_deftrack("estimate", str(log), "--out", str(out)))
        out.unlink()
        small_pages = _command(_deftrack("estimate", str(log), "--out", str(out)),
                               {**os.environ, "NUMPY_MADVISE_HUGEPAGE": "0"})
        base_wall, messages = rosbags_tenth(log)
    wall = used.wall_s
    print(f"120-contact hour ({log.name}, MCAP): deftrack estimate --out table.parquet {wall:.2f} s wall "
          f"(target <= 5 s), {used.cpu_s:.2f} s CPU, peak {used.peak_gb:.2f} GB (target <= 2 GB)")
    print(f"  of the CPU {used.system_s:.2f} s in the kernel, {used.minor_faults:,} minor page faults; a fresh process "
          f"here takes {fresh:.2f} s to first touch 1 GB ({fresh_small_pages:.2f} s without huge pages)")
    print(f"  the same with NUMPY_MADVISE_HUGEPAGE=0 (4 KiB pages only): {small_pages.wall_s:.2f} s wall, "
          f"{small_pages.cpu_s:.2f} s CPU of which {small_pages.system_s:.2f} s in the kernel")
    print(f"  plain rosbags AnyReader + deserialize of its first tenth ({messages:,} messages): {base_wall:.2f} s; "
          f"estimate / that = {wall / base_wall:.2f} (target <= 0.5); load {load:.2f} -> {os.getloadavg()[0]:.2f}")


def _compiled_modules_warm(args: list[str]) -> None:
    """Run ``args`` once so that numba's cache is warm and deftrack's modules have their bytecode (.pyc).

    An installed deftrack has it (pip compiles on install; a checkout writes it on its first run),
    as numpy, scipy and pandas have theirs.  The session environment here sets PYTHONDONTWRITEBYTECODE,
    which otherwise made every run compile deftrack's ~40 modules from source (~0.2 s) while the
    baseline's imports load bytecode."""
    env = {name: value for name, value in os.environ.items() if name != "PYTHONDONTWRITEBYTECODE"}
    _command(args, env)


def bench_short(repeat: int) -> None:
    first_kernel = ("import gc; gc.set_threshold(20000, 20, 100); "  # as the command sets them (cli/app.py) ...
                    "import numpy as np, numba; from deftrack_cli.timeline import all_finite; "
                    "all_finite(np.zeros((4, 3))); gc.freeze()")  # ... and freezes them before it exits
    commands = {"imports": [sys.executable, "-c", "import numpy, scipy.linalg, pandas"],
                "estimate": _deftrack("estimate", str(SAMPLE)), "info": _deftrack("info", str(SAMPLE)),
                "numba": [sys.executable, "-c", first_kernel]}
    _compiled_modules_warm(commands["estimate"])
    load = os.getloadavg()[0]
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(repeat):  # in turn: a burst of load on the shared machine hits all three alike
        for name, args in commands.items():
            times[name].append(_command(args)[0])
    median = {name: statistics.median(values) for name, values in times.items()}
    print(f"short log ({SAMPLE.relative_to(ROOT)}, 8 s), median of {repeat}: "
          f'python -c "import numpy, scipy.linalg, pandas" {median["imports"]:.2f} s')
    for name, target in (("estimate", 1.2), ("info", 0.6)):
        print(f"  deftrack {name:8s} {median[name]:.2f} s = {median[name] / median['imports']:.2f}x the imports "
              f"(target <= {target}x)")
    print(f"  of which numba's floor: importing numpy and numba and loading one cached kernel (the first load "
          f"sets numba up) {median['numba']:.2f} s = {median['numba'] / median['imports']:.2f}x the imports")
    print(f"  load {load:.2f} -> {os.getloadavg()[0]:.2f}")


def bench_long(minutes: float) -> None:
    """One long contact (the older benchmark): 1 kHz pose, 500 Hz wrench, 500 Hz truth."""
    from deftrack_cli.io import write_run
    from deftrack_cli.synthetic import SyntheticSpec, generate

    duration = minutes * 60.0
    run = generate(SyntheticSpec(duration_s=duration, stiffness_knots=_stepping(duration), truth_rate_hz=500.0,
                                 with_cmd_pose=False))
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "long.mcap"
        write_run(run, log)
        out = Path(tmp) / "est.csv"
        _compiled_modules_warm(_deftrack("estimate", str(SAMPLE)))
        wall, cpu, peak_gb, _, _ = _command(_deftrack("estimate", str(log), "--out", str(out)))
    print(f"one contact of {minutes:g} min ({sum(len(s) for s in run.streams):,} messages, MCAP): deftrack estimate "
          f"--out est.csv {wall:.2f} s wall, {cpu:.2f} s CPU, peak {peak_gb:.2f} GB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "deftrack_bench")
    parser.add_argument("--keep", action="store_true", help="reuse the hour's log already in --dir")
    parser.add_argument("--only", choices=["hour", "short"])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--long", type=float, metavar="MINUTES", help="one long contact of this many minutes")
    parser.add_argument("--stages", metavar="LOG", help="stage times of estimate_run on this log instead")
    args = parser.parse_args()
    if args.stages:
        stages(args.stages)
        return
    if args.long:
        bench_long(args.long)
        return
    print(f"load {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min), {os.cpu_count()} cores")
    if args.only != "short":
        bench_hour(args.dir, args.keep)
    if args.only != "hour":
        bench_short(args.repeat)


if __name__ == "__main__":
    main()
