"""The background warm-up covers every compiled specialisation ``estimate`` uses.

``estimate`` loads numba's cache while the log is read (analysis.warm_up, from commands.reading: a
small log is read in a forked child and its run pickled back, a larger one beside a thread).  If the
analysis then calls a compiled function with other array types (a writable copy where the warm-up
used a read-only Stream view, a strided column where it used a contiguous one), numba compiles a
new specialisation in the middle of the run (~15 s for the filter on a fresh install).  Checked
in a fresh interpreter: the other tests compile other specialisations in this one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deftrack_cli import forked
from deftrack_cli.commands import reading
from deftrack_cli.errors import LogError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import Run
from deftrack_cli.synthetic import SyntheticSpec, generate

SCRIPT = """
import json, pathlib, sys, tempfile
from deftrack_cli import contact, control, timeline
from deftrack_cli.analysis import estimate_run, warm_up
from deftrack_cli.commands import reading
from deftrack_cli.config import load_config
from deftrack_cli.io import write_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.observer import kernel
from deftrack_cli.synthetic import SyntheticSpec, generate

modules = (contact, timeline, control, kernel)

def specialisations():
    return {f"{m.__name__}.{name}": len(obj.signatures) for m in modules for name, obj in vars(m).items()
            if hasattr(obj, "signatures") and getattr(obj, "__module__", "") == m.__name__}

if sys.argv[1] == "thread":
    reading.FORKED_READ_MAX_BYTES = -1
with tempfile.TemporaryDirectory() as folder:
    # as the commands read: a small log in a forked child (the run pickled back), a larger one beside a thread
    log = write_run(generate(SyntheticSpec(seed=0, duration_s=4.0)), pathlib.Path(folder) / "r.mcap", "mcap")
    run = reading.read_warmed(log, ReadOptions())
    warm_up()  # (the thread's may still be running)
    before = specialisations()
    estimate_run(run, load_config())
    after = specialisations()
print(json.dumps({"filter": after["deftrack_cli.observer.kernel.run_axis_streams"],
                  "new": {k: [before[k], v] for k, v in after.items() if v != before[k]}}))
"""


@pytest.mark.parametrize("read", ["fork", "thread"])
def test_estimate_compiles_nothing_after_the_warm_up(read: str) -> None:
    done = subprocess.run([sys.executable, "-c", SCRIPT, read], capture_output=True, text=True, check=True,
                          timeout=600)
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["new"] == {}, seen["new"]
    assert seen["filter"] == 1  # thinned first pass and full last pass: one specialisation of the filter


def _reading_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """read_run leaves a note of the process it ran in."""
    import deftrack_cli.io

    def read_here(log: Path, options: ReadOptions) -> Run:
        return read_run(log, options).with_notes(f"read in process {os.getpid()}")

    monkeypatch.setattr(deftrack_cli.io, "read_run", read_here)


@pytest.mark.skipif(not forked.can_fork(), reason="the forked read needs Linux and two cores")
def test_a_small_log_is_read_in_a_child_and_comes_back_whole(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    log = write_run(generate(SyntheticSpec(seed=1, duration_s=3.0)), tmp_path / "r.bag", "ros1bag")
    direct = read_run(log, ReadOptions())
    _reading_process(monkeypatch)
    run = reading.read_warmed(log, ReadOptions())
    assert run.notes[:-1] == direct.notes and run.notes[-1] != f"read in process {os.getpid()}"
    assert (run.source, run.format, dict(run.metadata)) == (direct.source, direct.format, dict(direct.metadata))
    for theirs, mine in zip(run.streams, direct.streams, strict=True):
        assert (theirs.topic, theirs.role, theirs.columns) == (mine.topic, mine.role, mine.columns)
        assert (theirs.t_ns == mine.t_ns).all() and (theirs.values == mine.values).all()
        assert not theirs.values.flags.writeable


def test_a_larger_log_is_read_here_beside_the_warm_up(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = write_run(generate(SyntheticSpec(seed=1, duration_s=3.0)), tmp_path / "r.mcap", "mcap")
    monkeypatch.setattr(reading, "FORKED_READ_MAX_BYTES", log.stat().st_size)
    _reading_process(monkeypatch)
    assert reading.read_warmed(log, ReadOptions()).notes[-1] == f"read in process {os.getpid()}"


@pytest.mark.parametrize("content", [b"", b"not a log at all\n" * 8, b"\x89MCAP0\r\n" + b"\x00" * 40])
def test_a_log_the_child_cannot_read_fails_with_the_readers_sentence(tmp_path: Path, content: bytes) -> None:
    log = tmp_path / "bad.mcap"
    log.write_bytes(content)
    with pytest.raises(LogError) as direct:
        read_run(log, ReadOptions())
    with pytest.raises(LogError) as warmed:
        reading.read_warmed(log, ReadOptions())
    assert str(warmed.value) == str(direct.value)


@pytest.mark.skipif(not forked.can_fork(), reason="the forked read needs Linux and two cores")
@pytest.mark.parametrize("command", ["estimate", "segment"])
def test_the_commands_read_a_small_log_in_a_child(command: str, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """estimate and segment read through read_warmed: a short log in a child beside numba's warm-up (a
    read that failed there and was done again here would write this process's id)."""
    import deftrack_cli.io
    from deftrack_cli.commands.estimate import estimate_log
    from deftrack_cli.commands.segment import segment_log

    log = write_run(generate(SyntheticSpec(seed=2, duration_s=3.0)), tmp_path / "r.mcap", "mcap")
    reader = tmp_path / "reader"

    def read_noting_the_process(path: Path, options: ReadOptions) -> Run:
        reader.write_text(str(os.getpid()))
        return read_run(path, options)

    monkeypatch.setattr(deftrack_cli.io, "read_run", read_noting_the_process)
    if command == "estimate":
        result, _ = estimate_log(log, progress=False)
        assert result.contacts
    else:
        segments, _ = segment_log(log, progress=False)
        assert segments.rows
    assert int(reader.read_text()) != os.getpid()
