"""Containers and damaged files (issue 16): read what is there, say what was lost, never write beside the input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import read_run
from deftrack_cli.model import Run
from deftrack_cli.synthetic import SyntheticSpec, generate
from tests.io.container_helpers import folder_state, left_in_wal, sqlite_bag

runner = CliRunner()


@pytest.fixture(scope="module")
def press() -> Run:
    return generate(SyntheticSpec(duration_s=4.0, seed=2))


def assert_same_streams(run: Run, reference: Run) -> None:
    assert [s.topic for s in run.streams] == [s.topic for s in reference.streams]
    for got, want in zip(run.streams, reference.streams, strict=True):
        np.testing.assert_array_equal(got.t_ns, want.t_ns)
        np.testing.assert_array_equal(got.values, want.values)


def commands_leave_folder_alone(log: Path, out_dir: Path) -> None:
    """info, estimate (with outputs elsewhere) and segment on ``log``: its folder is byte for byte as before."""
    folder = log if log.is_dir() else log.parent
    before = folder_state(folder)
    for args in (["info", str(log)],
                 ["estimate", str(log), "--out", str(out_dir / "est.csv"), "--summary", str(out_dir / "est.json"),
                  "--force"],
                 ["segment", str(log)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, (args, result.output)
        assert folder_state(folder) == before, args
    assert (out_dir / "est.csv").is_file()


# ------------------------------------------------------------------ sqlite3 storage: read-only, nothing beside it


def wal_bag(run: Run, tmp_path: Path) -> Path:
    import sqlite3

    bag = sqlite_bag(run, tmp_path / "walbag")
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA journal_mode=WAL").fetchone() == ("wal",)
    conn.close()
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "walbag.db3"]  # closed cleanly
    return bag


def test_wal_mode_sqlite_bag_leaves_nothing_beside_it(press: Run, tmp_path: Path) -> None:
    bag = wal_bag(press, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    commands_leave_folder_alone(bag, out)
    commands_leave_folder_alone(bag / "walbag.db3", out)
    assert_same_streams(read_run(bag), read_run(write_run_mcap(press, tmp_path)))


def write_run_mcap(run: Run, tmp_path: Path) -> Path:
    from deftrack_cli.io import write_run

    return write_run(run, tmp_path / "reference.mcap", force=True)


def test_pending_write_ahead_log_is_applied_to_a_private_copy(press: Run, tmp_path: Path) -> None:
    bag = left_in_wal(sqlite_bag(press, tmp_path / "bag"), tmp_path / "killed", pending_messages=2000)
    assert (bag / "bag.db3-wal").stat().st_size > 0
    before = folder_state(bag)
    run = read_run(bag)
    assert folder_state(bag) == before
    assert_same_streams(run, read_run(tmp_path / "bag"))  # the 2000 messages in the log are there
    note = next(n for n in run.notes if "bag.db3-wal" in n)
    assert "write-ahead log" in note and "private copy" in note
    out = tmp_path / "out"
    out.mkdir()
    commands_leave_folder_alone(bag, out)


def test_pending_rollback_journal_is_rolled_back_on_a_private_copy(press: Run, tmp_path: Path) -> None:
    """A recorder killed inside a transaction leaves a hot journal: the database as it was before it counts."""
    bag = sqlite_bag(press, tmp_path / "bag")
    killed = tmp_path / "killed"
    shutil.copytree(bag, killed)
    script = ("import os, sqlite3, sys\n"
              "c = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
              "c.execute('PRAGMA journal_mode=DELETE'); c.execute('PRAGMA cache_size=1')\n"
              "c.execute('BEGIN'); c.execute('DELETE FROM messages WHERE id % 2 = 0')\n"
              "os._exit(0)\n")  # no commit, no close: the journal stays hot
    subprocess.run([sys.executable, "-c", script, str(killed / "bag.db3")], check=True)
    assert (killed / "bag.db3-journal").stat().st_size > 0
    before = folder_state(killed)
    run = read_run(killed)
    assert folder_state(killed) == before
    assert_same_streams(run, read_run(bag))
    assert any("rollback journal bag.db3-journal" in n for n in run.notes), run.notes


@pytest.mark.slow
def test_sqlite_bag_on_a_read_only_mount(press: Run, tmp_path: Path) -> None:
    """In a private mount namespace the bag folder is bind-mounted read-only; info reads every message."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) to make a read-only mount")
    bag = wal_bag(press, tmp_path)
    killed = left_in_wal(sqlite_bag(press, tmp_path / "bag"), tmp_path / "killed", pending_messages=500)
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount --bind -o ro {tmp_path} {tmp_path}"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot make a read-only mount here: {probe.stderr.strip()}")
    for log in (bag, killed):
        before = folder_state(log)
        command = (f"mount --bind -o ro {tmp_path} {tmp_path} && touch {log}/probe 2>/dev/null && exit 9; "
                   f"exec {sys.executable} -m deftrack_cli info --json {log}")
        done = subprocess.run(["unshare", "-rm", "sh", "-c", command], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        import json

        counts = {s["topic"]: s["count"] for s in json.loads(done.stdout)["streams"]}
        assert counts["/robot/tcp_pose"] == len(press.pose), counts
        assert folder_state(log) == before


# ------------------------------------------------------------------ MCAP: one chunk policy, unknown channels, cuts


def stream_counts(run: Run) -> dict[str, int]:
    return {s.topic: len(s) for s in run.streams}


def assert_subset(run: Run, reference: Run) -> None:
    """Every sample ``run`` holds is in ``reference`` at the same stamp with the same values (nothing altered)."""
    for stream in run.streams:
        (want,) = [s for s in reference.streams if s.topic == stream.topic]
        index = np.searchsorted(want.t_ns, stream.t_ns)
        assert (index < len(want)).all()
        np.testing.assert_array_equal(want.t_ns[index], stream.t_ns)
        np.testing.assert_array_equal(want.values[index], stream.values)


def lost_per_topic(note: str) -> dict[str, int]:
    import re

    inside = re.search(r"its \d+ messages \((.*?)\) are lost", note)
    assert inside is not None, note
    return {topic: int(n) for n, topic in (item.split(" on ", 1) for item in inside.group(1).split(", "))}


@pytest.mark.parametrize("damage", ["compression", "crc"])
@pytest.mark.parametrize("which", [0, 3, -1])
def test_every_damaged_chunk_is_skipped_and_named(press: Run, tmp_path: Path, damage: str, which: int) -> None:
    """The first, a middle and the last chunk under one policy: skipped, the rest read, the loss counted."""
    from tests.io.container_helpers import break_chunk_crc, chunk_offsets, mcap_by_writer, set_chunk_compression

    good = mcap_by_writer(press, tmp_path / "good.mcap", chunk_size=64 << 10)
    total = len(chunk_offsets(good.read_bytes()))
    assert total >= 6
    bad = tmp_path / "bad.mcap"
    shutil.copyfile(good, bad)
    if damage == "compression":
        set_chunk_compression(bad, which, "zzzz")
        reason = "because it is compressed with 'zzzz', which deftrack cannot decompress"
    else:
        break_chunk_crc(bad, which)
        reason = "because its records do not match its CRC (the bytes are corrupted)"
    reference, run = read_run(good), read_run(bad)
    number = which % total + 1
    (note,) = [n for n in run.notes if "was skipped" in n]
    assert note.startswith(f"chunk {number} of {total} (") and reason in note, note
    lost = lost_per_topic(note)
    missing = {t: n - stream_counts(run).get(t, 0) for t, n in stream_counts(reference).items()}
    assert {t: n for t, n in missing.items() if n} == lost  # what the note says is what is missing
    assert sum(lost.values()) > 0
    assert_subset(run, reference)
    result = runner.invoke(app, ["info", str(bad)])
    assert result.exit_code == 0 and f"chunk {number} of {total}" in result.output


@pytest.mark.parametrize("damage", ["compression", "crc"])
def test_single_damaged_chunk_is_refused_with_the_reason(press: Run, tmp_path: Path, damage: str) -> None:
    from tests.io.container_helpers import break_chunk_crc, mcap_by_writer, set_chunk_compression

    bad = mcap_by_writer(press, tmp_path / "one.mcap", chunk_size=64 << 20)
    (break_chunk_crc(bad, 0) if damage == "crc" else set_chunk_compression(bad, 0, "zzzz"))
    result = runner.invoke(app, ["info", str(bad)])
    assert result.exit_code == 1
    assert "no message could be read: chunk 1 of 1" in result.output
    assert "the log holds no messages" not in result.output
    assert ("CRC" if damage == "crc" else "'zzzz'") in result.output


def test_truncated_unchunked_mcap_counts_what_was_read(press: Run, tmp_path: Path) -> None:
    from tests.io.container_helpers import mcap_by_writer

    full = mcap_by_writer(press, tmp_path / "flat.mcap", chunked=False)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:len(data) // 3])
    run = read_run(cut)
    n = sum(len(s) for s in run.streams)
    (note,) = [x for x in run.notes if "truncated" in x]
    assert f"the {n} messages before the cut were read" in note and "chunk" not in note
    assert_subset(run, read_run(full))


@pytest.mark.parametrize("chunked", [True, False])
def test_messages_on_an_undefined_channel_id_are_counted(press: Run, tmp_path: Path, chunked: bool) -> None:
    from tests.io.container_helpers import mcap_by_writer

    path = mcap_by_writer(press, tmp_path / "ghost.mcap", chunked=chunked, unknown_channel=77)
    run = read_run(path)
    expected = (len(press.streams[0]) + 9) // 10
    (note,) = [x for x in run.notes if "channel id" in x]
    assert note.startswith(f"{expected} messages on channel id 77 ({expected}) were skipped"), note
    assert_same_streams(run, read_run(mcap_by_writer(press, tmp_path / "clean.mcap", chunked=chunked)))


@pytest.mark.parametrize("damage", ["compression", "crc"])
def test_the_mcap_packages_reader_applies_the_same_chunk_policy(press: Run, tmp_path: Path, damage: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """The fallback for files the scanner cannot walk: the damaged chunk is skipped and named there too
    (the mcap package alone reads an unknown compression as raw records and ignores the CRC)."""
    from deftrack_cli.io import ros_mcap_scan
    from tests.io.container_helpers import break_chunk_crc, mcap_by_writer, set_chunk_compression

    good = mcap_by_writer(press, tmp_path / "good.mcap", chunk_size=64 << 10)
    bad = tmp_path / "bad.mcap"
    shutil.copyfile(good, bad)
    (break_chunk_crc(bad, 0) if damage == "crc" else set_chunk_compression(bad, 0, "zzzz"))
    reference = read_run(good)

    def cannot_walk(*_args: object) -> None:
        raise ValueError("the scanner gives up")
    monkeypatch.setattr(ros_mcap_scan, "scan_mcap", cannot_walk)
    run = read_run(bad)
    (note,) = [n for n in run.notes if "was skipped" in n]
    assert note.startswith("chunk 1 was skipped because") and ("CRC" if damage == "crc" else "'zzzz'") in note
    assert_subset(run, reference)
    assert 0 < len(run.pose) < len(reference.pose)
