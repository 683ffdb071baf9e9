"""CPU time of writing a simulated 60 s press run to MCAP, ROS 1 bag and ROS 2 bag (issue 4).

Usage: python benchmarks/bench_write.py [DURATION_S] [--cache FILE] [--no-reference] [--previous COMMIT]

The run is simulated once (``simulate(SimParams(scenario="press", ...))``, ~4 s for 60 s); with
``--cache FILE`` it is pickled there and loaded on the next call.  Then, in this process:

1. ``write_run`` to each format: process CPU time (all threads: the MCAP writer compresses on a
   second thread), this thread's CPU time and wall time, and the SHA-256 of the output (the
   files must not change from one implementation to the next).
2. The MCAP write's stages: ``encode_run`` (CDR and ROS 1) and ``write_chunked``.
3. Unless ``--no-reference``: the same MCAP file written by ``mcap.writer.Writer`` message by
   message, and the messages encoded by the per-message reference encoders (rosbags' serialiser
   for JointState, one String at a time), as ratios against the fast paths measured here.

4. With ``--previous COMMIT`` (e.g. the commit before the fast writers): the tree of that commit's
   ``deftrack_cli`` (``git archive``) and this tree each write the same run in a fresh process
   (numba initialised first, as the simulator has it when it writes): the first MCAP write (numba
   cache loading included), the best of three more, one ROS 1 and one ROS 2 bag write, and the
   ratios previous / now with the load average.

Before the fast writers (commit c096b3f): MCAP ~0.8 s CPU, ROS 1 and ROS 2 bags ~3.3 s each (rosbags'
writers, one call per message).  Target (issue 4): <= 0.25 s CPU for the MCAP write of a 60 s press.
The load average is printed before and after: the machine is shared, CPU times vary less than wall
times.  The session environment sets PYTHONDONTWRITEBYTECODE, so a fresh process compiles every
module it imports (part of the first write's time, in both trees).
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import sys
import time
from collections.abc import Callable
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f}"


def _timed(func: Callable[[], Any], repeat: int = 3) -> tuple[float, float, float, Any]:
    """Best of ``repeat``: process CPU, thread CPU, wall seconds, and the last result."""
    best: tuple[float, float, float] | None = None
    result = None
    for _ in range(repeat):
        w0, p0, t0 = time.perf_counter(), time.process_time(), time.thread_time()
        result = func()
        cur = (time.process_time() - p0, time.thread_time() - t0, time.perf_counter() - w0)
        best = cur if best is None or cur[0] < best[0] else best
    assert best is not None
    return (*best, result)


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _simulate(duration_s: float, cache: Path | None) -> Any:
    import copyreg
    import types

    # a Run's metadata is a read-only mapping proxy, which pickle does not take: cached as a dict
    copyreg.pickle(types.MappingProxyType, lambda m: (dict, (dict(m),)))
    if cache is not None and cache.exists():
        with cache.open("rb") as f:
            return pickle.load(f)
    from deftrack_cli.config import load_config
    from deftrack_cli.sim.loop import SimParams, simulate

    run = simulate(SimParams(scenario="press", duration_s=duration_s, seed=0, progress=False, config=load_config()))
    if cache is not None:
        _save(run, cache)
    return run


def _save(run: Any, cache: Path) -> None:
    part = cache.with_name(cache.name + ".part")
    with part.open("wb") as f:
        pickle.dump(run, f)
    part.replace(cache)


def _child(cache: Path) -> None:
    """Fresh-process measurement (``--child``): one line of numbers for :func:`_compare`."""
    from numba import njit

    njit(lambda x: x + 1)(1)  # numba initialised, as in the simulator before it writes
    import deftrack_cli
    from deftrack_cli.io import write_run

    run = _simulate(0.0, cache)
    with TemporaryDirectory() as tmp:
        first = _timed(lambda: write_run(run, Path(tmp) / "first.mcap"), 1)
        counter = [0]

        def write(fmt: str) -> Path:
            counter[0] += 1
            return write_run(run, Path(tmp) / f"{counter[0]}.{fmt}", fmt)

        warm = _timed(lambda: write("mcap"))
        ros1 = _timed(lambda: write("ros1bag"), 1)
        ros2 = _timed(lambda: write("ros2bag"), 1)
        print("CHILD", Path(deftrack_cli.__file__).parent, *(f"{x:.4f}" for x in first[:3] + warm[:3]),
              f"{ros1[0]:.4f}", f"{ros2[0]:.4f}", _digest(first[3]), _digest(ros1[3]), _digest(ros2[3]))


def _compare(commit: str, cache: Path) -> None:
    import subprocess
    import tarfile

    root = Path(__file__).resolve().parents[1]
    script = Path(__file__).resolve()
    lines = {}
    with TemporaryDirectory() as old:
        archive = subprocess.run(["git", "-C", str(root), "archive", commit, "deftrack_cli"], check=True,
                                 capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(old, filter="data")
        for name, path in (("previous", old), ("now", "")):
            env = dict(os.environ, PYTHONPATH=path) if path else dict(os.environ)
            for _ in range(2):  # the first run writes the bytecode and numba caches of a fresh tree
                out = subprocess.run([sys.executable, str(script), "--child", "--cache", str(cache)], check=True,
                                     capture_output=True, text=True, env=env, cwd=old).stdout
            lines[name] = next(line.split()[1:] for line in out.splitlines() if line.startswith("CHILD"))
    print(f"  fresh processes, {commit} vs this tree ({_load()}):")
    labels = ["first MCAP write CPU", "  this thread", "  wall", "MCAP write CPU (best of 3)", "  this thread",
              "  wall", "ROS 1 bag write CPU", "ROS 2 bag write CPU"]
    for k, label in enumerate(labels):
        before, now = float(lines["previous"][k + 1]), float(lines["now"][k + 1])
        print(f"    {label:28s}: previous {before:6.3f} s, now {now:6.3f} s -> {before / now:4.1f}x")
    same = ["identical" if lines["previous"][9 + k] == lines["now"][9 + k] else "DIFFERENT" for k in range(3)]
    print(f"    files (MCAP, ROS 1, ROS 2): {', '.join(same)}; trees {lines['previous'][0]} and {lines['now'][0]}")


def main() -> None:
    argv = sys.argv[1:]
    cache = Path(argv[argv.index("--cache") + 1]) if "--cache" in argv else None
    previous = argv[argv.index("--previous") + 1] if "--previous" in argv else None
    args = [a for i, a in enumerate(argv)
            if not a.startswith("--") and (i == 0 or argv[i - 1] not in ("--cache", "--previous"))]
    duration_s = float(args[0]) if args else 60.0
    reference = "--no-reference" not in argv
    if "--child" in argv:
        assert cache is not None
        _child(cache)
        return

    from deftrack_cli.io import write_run
    from deftrack_cli.io.fast.chunk_writer import ChannelMessages, write_chunked
    from deftrack_cli.io.ros_messages import METADATA_RECORD, encode_run, output_metadata
    from deftrack_cli.io.ros_objects import typestore

    run = _simulate(duration_s, cache)
    n = sum(len(s) for s in run.streams)
    print(f"press {duration_s:g} s simulated: {len(run.streams)} streams, {n} samples; {_load()}")
    with TemporaryDirectory() as tmp:
        write_run(run, Path(tmp) / "warm.mcap")  # imports, numba cache loading
        mcap_cpu = 0.0
        for fmt, name in (("mcap", "run.mcap"), ("ros1bag", "run.bag"), ("ros2bag", "run_ros2")):
            counter = [0]

            def write(fmt: str = fmt, name: str = name, counter: list[int] = counter) -> Path:
                counter[0] += 1
                return write_run(run, Path(tmp) / f"{counter[0]}_{name}", fmt)

            cpu, thread, wall, out = _timed(write, 3 if fmt == "mcap" else 1)
            if fmt == "mcap":
                mcap_cpu = cpu
            print(f"  write_run {fmt:8s}: {cpu:6.3f} s CPU ({thread:6.3f} s this thread), {wall:6.3f} s wall; "
                  f"sha256 {_digest(out)}; {_load()}")

        enc_cdr = _timed(lambda: encode_run(run, "cdr"))
        enc_ros1 = _timed(lambda: encode_run(run, "ros1"))
        topics = enc_cdr[3]
        store = typestore("cdr")
        schemas = {t.msg_type: store.generate_msgdef(t.msg_type, ros_version=2)[0].encode("utf-8") for t in topics}
        channels = [ChannelMessages(t.topic, "cdr", t.msg_type, "ros2msg", schemas[t.msg_type], t.t_ns, t.raws)
                    for t in topics]
        meta = [(METADATA_RECORD, output_metadata(run))]

        def chunked() -> bytes:
            handle = io.BytesIO()
            write_chunked(handle, channels, meta, profile="ros2", library="deftrack", chunk_size=1024 * 1024)
            return handle.getvalue()

        chunks = _timed(chunked)
        print(f"  stages: encode_run cdr {enc_cdr[0]:.3f} s, ros1 {enc_ros1[0]:.3f} s; "
              f"write_chunked {chunks[0]:.3f} s CPU ({chunks[1]:.3f} s this thread, {chunks[2]:.3f} s wall)")
        print(f"  target: MCAP write <= 0.25 s CPU -> {mcap_cpu:.3f} s ({'met' if mcap_cpu <= 0.25 else 'NOT met'})")
        if reference:
            _references(run, topics, schemas, chunks, enc_cdr[0], mcap_cpu)
        if previous is not None:
            if cache is None:
                cache = Path(tmp) / "run.pkl"
                _save(run, cache)
            _compare(previous, cache)
    print(f"  {_load()}")


def _references(run: Any, topics: Any, schemas: dict[str, bytes], chunks: Any, enc_cdr_s: float,
                mcap_cpu: float) -> None:
    from mcap.writer import CompressionType, Writer

    from deftrack_cli.io import ros_messages
    from deftrack_cli.io.ros_messages import METADATA_RECORD, merged_order, output_metadata

    def writer() -> bytes:
        handle = io.BytesIO()
        w = Writer(handle, compression=CompressionType.ZSTD, chunk_size=1024 * 1024)
        w.start(profile="ros2", library="deftrack")
        ids: dict[str, int] = {}
        channel_ids = []
        for t in topics:
            if t.msg_type not in ids:
                ids[t.msg_type] = w.register_schema(name=t.msg_type, encoding="ros2msg", data=schemas[t.msg_type])
            channel_ids.append(w.register_channel(topic=t.topic, message_encoding="cdr", schema_id=ids[t.msg_type]))
        raws = [list(t.raws) for t in topics]
        for which, index in merged_order(topics):
            stamp = int(topics[which].t_ns[index])
            w.add_message(channel_ids[which], log_time=stamp, data=raws[which][index], publish_time=stamp,
                          sequence=index)
        w.add_metadata(METADATA_RECORD, output_metadata(run))
        w.finish()
        return handle.getvalue()

    ref = _timed(writer, 1)
    same = "identical" if ref[3] == chunks[3] else "DIFFERENT"
    print(f"  mcap.writer.Writer, same messages: {ref[0]:.3f} s CPU -> write_chunked {ref[0] / chunks[0]:.1f}x "
          f"faster, file {same}; Writer + encode_run vs write_run: {(ref[0] + enc_cdr_s) / mcap_cpu:.1f}x")
    joints = next((s for s in run.streams if s.msg_type == ros_messages.JOINT_STATE), None)
    phase = next((s for s in run.streams if s.columns == ("label",)), None)
    slow_joints = getattr(ros_messages, "encode_joint_states_reference", None)
    fast_joints = getattr(ros_messages, "encode_joint_states", None)
    if joints is not None and slow_joints is not None and fast_joints is not None:
        for enc in ("cdr", "ros1"):
            slow = _timed(lambda enc=enc: slow_joints(joints, "world", enc), 1)
            fast = _timed(lambda enc=enc: fast_joints(joints, "world", enc))
            ok = "identical" if list(slow[3]) == list(fast[3]) else "DIFFERENT"
            print(f"  JointState x{len(joints)} {enc:4s}: rosbags {slow[0]:.3f} s, fast {fast[0]:.4f} s "
                  f"-> {slow[0] / max(fast[0], 1e-9):.0f}x, {ok}")
    slow_strings = getattr(ros_messages, "encode_strings", None)
    fast_strings = getattr(ros_messages, "encode_labels", None)
    if phase is not None and slow_strings is not None and fast_strings is not None:
        for enc in ("cdr", "ros1"):
            slow = _timed(lambda enc=enc: slow_strings([phase.label_at(i) for i in range(len(phase))], enc), 1)
            fast = _timed(lambda enc=enc: fast_strings(phase, enc))
            ok = "identical" if list(slow[3]) == list(fast[3]) else "DIFFERENT"
            print(f"  String x{len(phase)} {enc:4s}: per message {slow[0]:.3f} s, table {fast[0]:.4f} s "
                  f"-> {slow[0] / max(fast[0], 1e-9):.0f}x, {ok}")


if __name__ == "__main__":
    main()
