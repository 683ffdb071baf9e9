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
