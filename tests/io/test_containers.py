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
from tests.io.container_helpers import folder_state, left_in_wal, sqlite_bag, time_slice

runner = CliRunner()


@pytest.fixture(scope="module")
def press() -> Run:
    return generate(SyntheticSpec(duration_s=4.0, seed=2))


def assert_same_streams(run: Run, reference: Run) -> None:
    assert sorted(s.topic for s in run.streams) == sorted(s.topic for s in reference.streams)
    for got, want in zip(sorted(run.streams, key=lambda s: s.topic), sorted(reference.streams, key=lambda s: s.topic),
                         strict=True):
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
    from deftrack_cli.io.fast import mcap_scan
    from tests.io.container_helpers import break_chunk_crc, mcap_by_writer, set_chunk_compression

    good = mcap_by_writer(press, tmp_path / "good.mcap", chunk_size=64 << 10)
    bad = tmp_path / "bad.mcap"
    shutil.copyfile(good, bad)
    (break_chunk_crc(bad, 0) if damage == "crc" else set_chunk_compression(bad, 0, "zzzz"))
    reference = read_run(good)

    def cannot_walk(*_args: object) -> None:
        raise ValueError("the scanner gives up")
    monkeypatch.setattr(mcap_scan, "scan_mcap", cannot_walk)
    run = read_run(bad)
    (note,) = [n for n in run.notes if "was skipped" in n]
    assert note.startswith("chunk 1 was skipped because") and ("CRC" if damage == "crc" else "'zzzz'") in note
    assert_subset(run, reference)
    assert 0 < len(run.pose) < len(reference.pose)


# ------------------------------------------------------------------ ROS 2 storage without its bag, compression


def test_bag_folder_without_metadata_is_read_from_its_storage_files(press: Run, tmp_path: Path) -> None:
    """A killed recording (no metadata.yaml): sqlite3 and mcap storage read directly, with a note."""
    for storage in ("sqlite3", "mcap"):
        bag = sqlite_bag(press, tmp_path / f"bag_{storage}", storage=storage)
        reference = read_run(bag)
        (bag / "metadata.yaml").unlink()
        run = read_run(bag)
        assert_same_streams(run, reference)
        if storage == "sqlite3":
            assert run.format == "ros2bag"
            note = next(n for n in run.notes if "has no metadata.yaml" in n)
            assert "its storage file bag_sqlite3.db3 was read directly" in note
        else:  # an .mcap file is an MCAP file on its own
            assert run.format == "mcap"
            assert f"{bag} is not a ROS 2 bag (no metadata.yaml): its MCAP file bag_mcap.mcap was read" in run.notes
        assert dict(run.metadata) == dict(reference.metadata)  # from the storage's copy of metadata.yaml
        (storage_file,) = [f for f in bag.iterdir()]
        alone = read_run(storage_file)  # the file on its own: the same (a .db3 with a note; a .mcap is an MCAP file)
        assert_same_streams(alone, reference)
        assert alone.format == ("ros2bag" if storage == "sqlite3" else "mcap")
        assert any("no metadata.yaml beside it names it" in n for n in alone.notes) == (storage == "sqlite3")
        out = tmp_path / f"out_{storage}"
        out.mkdir()
        commands_leave_folder_alone(bag, out)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_file_compressed_storage_with_and_without_its_bag(press: Run, tmp_path: Path, storage: str) -> None:
    """rosbag2's file compression (*.db3.zstd / *.mcap.zstd): decompressed into the temporary directory."""
    plain = read_run(sqlite_bag(press, tmp_path / "plain", storage=storage))
    bag = sqlite_bag(press, tmp_path / "zbag", storage=storage, compression="file")
    (compressed,) = [f for f in bag.iterdir() if f.name.endswith(".zstd")]
    assert compressed.name.endswith((".db3.zstd", ".mcap.zstd"))
    before = folder_state(bag)
    assert_same_streams(read_run(bag), plain)  # the bag folder
    assert_same_streams(read_run(compressed), plain)  # its storage file, through the metadata.yaml beside it
    assert run_metadata_kept(read_run(compressed), plain)
    assert folder_state(bag) == before
    bare = tmp_path / "bare" / compressed.name
    bare.parent.mkdir()
    shutil.copyfile(compressed, bare)
    run = read_run(bare)  # alone: no metadata.yaml
    assert_same_streams(run, plain)
    assert any("no metadata.yaml beside it names it" in n for n in run.notes)
    assert sorted(p.name for p in bare.parent.iterdir()) == [compressed.name]
    result = runner.invoke(app, ["info", str(bare)])
    assert result.exit_code == 0 and "ros2bag" in result.output


def run_metadata_kept(run: Run, reference: Run) -> bool:
    return dict(run.metadata) == dict(reference.metadata) and bool(run.metadata)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_message_compressed_storage_file_read_alone_or_through_its_bag(press: Run, tmp_path: Path,
                                                                        storage: str) -> None:
    """rosbag2's message compression: the storage file with its metadata.yaml beside it is read under the bag's
    settings; copied out alone, its zstd frames are recognised; both with a note."""
    plain = read_run(sqlite_bag(press, tmp_path / "plain", storage=storage))
    bag = sqlite_bag(press, tmp_path / "mbag", storage=storage, compression="message")
    (file,) = [f for f in bag.iterdir() if f.name != "metadata.yaml"]
    for run in (read_run(bag), read_run(file)):
        assert_same_streams(run, plain)
        assert any("zstd-compressed one by one (rosbag2 message compression)" in n for n in run.notes), run.notes
    assert run_metadata_kept(read_run(file), plain)
    bare = tmp_path / "bare" / file.name
    bare.parent.mkdir()
    shutil.copyfile(file, bare)
    assert_same_streams(read_run(bare), plain)


def test_a_storage_file_of_a_split_bag_reads_that_file_and_says_so(press: Run, tmp_path: Path) -> None:
    """.db3 and .mcap alike: the path names one storage file of a bag of several, and only it is read."""
    for storage in ("sqlite3", "mcap"):
        folder = split_ros2_folder(press, tmp_path / f"split_{storage}", storage)
        whole = read_run(folder)
        assert_same_streams(whole, read_run(write_run_mcap(press, tmp_path)))
        files = [f for f in sorted(folder.iterdir()) if f.name != "metadata.yaml"]
        assert len(files) == 3
        one = read_run(files[1])
        assert 0 < len(one.pose) < len(whole.pose)
        assert_subset(one, whole)
        assert any(f"{files[1].name} is one of the 3 storage files of the ROS 2 bag" in n and "only it was read" in n
                   for n in one.notes), one.notes
        assert run_metadata_kept(one, whole)


def split_ros2_folder(run: Run, folder: Path, storage: str) -> Path:
    """A ROS 2 bag of three storage files, as rosbag2 splits by size: one metadata.yaml listing them all."""
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    duration = (run.end_ns - run.start_ns) / 1e9
    parts = [sqlite_bag(time_slice(run, i * duration / 3, (i + 1) * duration / 3 + (1 if i == 2 else 0)),
                        folder.with_name(f"{folder.name}-{i}"), storage=storage) for i in range(3)]
    shutil.copytree(parts[0], folder)
    meta = yaml.load((folder / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    first = Path(info["relative_file_paths"][0])
    (folder / first.name).rename(folder / f"{folder.name}_0{first.suffix}")
    info["relative_file_paths"] = [f"{folder.name}_{i}{first.suffix}" for i in range(3)]
    for i, part in enumerate(parts[1:], start=1):
        (stored,) = [f for f in part.iterdir() if f.name != "metadata.yaml"]
        shutil.copyfile(stored, folder / f"{folder.name}_{i}{first.suffix}")
    with (folder / "metadata.yaml").open("w") as handle:
        yaml.dump(meta, handle)
    return folder


# ------------------------------------------------------------------ split recordings: several paths, a folder


def write_parts(run: Run, folder: Path, name: str, count: int = 3) -> list[Path]:
    """``run`` cut in ``count`` consecutive stretches, each written as ``<name>_<i><suffix>`` (``name`` ends with
    the suffix: a_.bag, a_.mcap, a_ for ROS 2 bag folders, a_.db3 for sqlite3 storage alone)."""
    from deftrack_cli.io import write_run

    folder.mkdir(exist_ok=True)
    duration = (run.end_ns - run.start_ns) / 1e9
    stem, dot, suffix = name.partition(".")
    paths = []
    for i in range(count):
        part = time_slice(run, i * duration / count, (i + 1) * duration / count + (1 if i == count - 1 else 0))
        target = folder / f"{stem}{i}{dot}{suffix}"
        if suffix == "db3":
            bag = sqlite_bag(part, folder / f"tmp_{i}")
            (bag / f"tmp_{i}.db3").rename(target)
            shutil.rmtree(bag)
        else:
            write_run(part, target)
        paths.append(target)
    return paths


@pytest.mark.parametrize("name", ["a_.bag", "a_.mcap", "a_", "a_.db3"])
def test_split_recording_given_as_paths_or_as_its_folder(press: Run, tmp_path: Path, name: str) -> None:
    """ROS 1 splits, MCAP splits, several ROS 2 bag folders, sqlite3 splits without metadata.yaml: one run equal to
    the unsplit recording, with a note listing the parts in time order."""
    from deftrack_cli.io import write_run

    whole = read_run(write_run(press, tmp_path / "whole.mcap"))
    parts = write_parts(press, tmp_path / "parts", name)
    shuffled = [parts[2], parts[0], parts[1]]
    for run in (read_run(shuffled), *([read_run(tmp_path / "parts")] if name != "a_" else [])):
        assert_same_streams(run, whole)
        note = next(n for n in run.notes if n.startswith("read as one log from 3 parts"))
        names = [p.name for p in parts]
        assert note.index(names[0]) < note.index(names[1]) < note.index(names[2]), note
        assert "gaps" not in note
        if name != "a_.db3":
            assert dict(run.metadata) == dict(whole.metadata)


def test_estimate_takes_the_parts_of_a_recording(press: Run, tmp_path: Path) -> None:
    """`deftrack estimate a_0.bag a_1.bag a_2.bag` gives what the unsplit log gives (and leaves the folder alone)."""
    from deftrack_cli.io import write_run

    whole = write_run(press, tmp_path / "whole.bag")
    parts = write_parts(press, tmp_path / "parts", "a_.bag")
    before = folder_state(tmp_path / "parts")
    split = runner.invoke(app, ["estimate", *map(str, parts)])
    single = runner.invoke(app, ["estimate", str(whole)])
    assert split.exit_code == 0 and single.exit_code == 0, split.output
    assert split.stdout.splitlines()[0] == f"log: {', '.join(map(str, parts))} (ros1bag)"
    assert split.stdout.splitlines()[1:] == single.stdout.splitlines()[1:]
    assert folder_state(tmp_path / "parts") == before
    info = runner.invoke(app, ["info", str(tmp_path / "parts")])
    assert info.exit_code == 0 and "read as one log from 3 parts" in info.output


def test_parts_that_overlap_in_time_are_refused(press: Run, tmp_path: Path) -> None:
    from deftrack_cli.io import write_run

    parts = write_parts(press, tmp_path / "parts", "a_.bag")
    again = tmp_path / "copy_of_a_1.bag"
    shutil.copyfile(parts[1], again)
    result = runner.invoke(app, ["info", str(parts[0]), str(parts[1]), str(again)])
    assert result.exit_code == 1
    assert "a_1.bag and copy_of_a_1.bag both hold /robot/tcp_pose over the same" in result.output
    assert "not consecutive parts of one recording" in result.output
    twice = runner.invoke(app, ["info", str(parts[0]), str(parts[0])])
    assert twice.exit_code == 1 and "given twice" in twice.output
    other = write_run(press, tmp_path / "other.mcap")
    mixed = runner.invoke(app, ["info", str(parts[0]), str(other)])  # the same run in another file: overlaps
    assert mixed.exit_code == 1 and "not consecutive parts" in mixed.output


def test_parts_with_a_gap_and_two_recorders_at_once(press: Run, tmp_path: Path) -> None:
    """Parts far apart in time: read, the gap said; two files recorded at the same time with different topics
    (one recorder for the pose, one for the wrench): one run, nothing refused."""
    import dataclasses

    from deftrack_cli.io import write_run

    early = time_slice(press, 0, 1.5)
    late = time_slice(press, 3.0, 10)
    paths = [write_run(early, tmp_path / "early.mcap"), write_run(late, tmp_path / "late.mcap")]
    note = next(n for n in read_run(paths).notes if n.startswith("read as one log from 2 parts"))
    assert "the log has gaps between them (1.5 s before late.mcap)" in note
    pose_only = dataclasses.replace(press, streams=tuple(s for s in press.streams if s.topic != "/robot/wrench"))
    wrench_only = dataclasses.replace(press, streams=tuple(s for s in press.streams if s.topic == "/robot/wrench"))
    recorders = [write_run(pose_only, tmp_path / "arm.bag"), write_run(wrench_only, tmp_path / "ft.bag")]
    assert_same_streams(read_run(recorders), read_run(write_run(press, tmp_path / "whole.bag")))


def test_folders_that_are_not_one_recording(tmp_path: Path, press: Run) -> None:
    from deftrack_cli.io import write_run

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    write_run(press, mixed / "a.bag")
    write_run(press, mixed / "b.mcap")
    result = runner.invoke(app, ["info", str(mixed)])
    assert result.exit_code == 1 and "holds ROS 1 bags (1) and other logs (1)" in result.output
    tables = tmp_path / "tables"
    tables.mkdir()
    write_run(press, tables / "a.csv")
    result = runner.invoke(app, ["info", str(tables)])
    assert result.exit_code == 1 and "a folder of 1 text tables, not one recording" in result.output
    result = runner.invoke(app, ["info", str(tables / "a.csv"), str(mixed / "a.bag")])
    assert result.exit_code == 1 and "a CSV file cannot be one part of a recording" in result.output


# ------------------------------------------------------------------ nothing beside any input, whatever it is


def _kind(kind: str, press: Run, tmp_path: Path) -> tuple[Path, list[str]]:
    """One input of each kind (damaged ones included) and the extra options it needs."""
    from deftrack_cli.io import write_run
    from tests.io.container_helpers import break_chunk_crc, mcap_by_writer

    folder = tmp_path / "input"
    folder.mkdir()
    if kind in ("mcap", "bag", "csv"):
        return write_run(press, folder / f"log.{kind}"), []
    if kind == "ros2-mcap":
        return write_run(press, folder / "bag"), []
    if kind == "damaged-mcap":
        path = mcap_by_writer(press, folder / "damaged.mcap", chunk_size=64 << 10)
        break_chunk_crc(path, 2)
        return path, []
    if kind == "killed-wal":
        return left_in_wal(sqlite_bag(press, tmp_path / "bag"), folder / "killed", pending_messages=300), []
    if kind == "db3-zstd-alone":
        bag = sqlite_bag(press, tmp_path / "zbag", compression="file")
        (compressed,) = bag.glob("*.zstd")
        shutil.copyfile(compressed, folder / compressed.name)
        return folder / compressed.name, []
    if kind == "split-folder":
        write_parts(press, folder, "a_.bag")
        return folder, []
    assert kind == "headerless-txt"
    table = np.column_stack([(press.wrench.t_ns - press.start_ns) / 1e9, press.wrench.force_n,
                             press.pose.position_m[np.searchsorted(press.pose.t_ns, press.wrench.t_ns)]])
    np.savetxt(folder / "log.txt", table, fmt="%.17g")
    return folder / "log.txt", ["--columns", "0=time,1=fx,2=fy,3=fz,4=x,5=y,6=z"]


@pytest.mark.parametrize("kind", ["mcap", "bag", "csv", "ros2-mcap", "damaged-mcap", "killed-wal", "db3-zstd-alone",
                                  "split-folder", "headerless-txt"])
def test_no_command_writes_beside_its_input(press: Run, tmp_path: Path, kind: str) -> None:
    log, extra = _kind(kind, press, tmp_path)
    folder = log if log.is_dir() else log.parent
    before = folder_state(folder)
    out = tmp_path / "out"
    out.mkdir()
    for args in (["info", str(log)], ["segment", str(log), "--out", str(out / "seg.csv"), "--force"],
                 ["estimate", str(log), "--out", str(out / "est.csv"), "--summary", str(out / "est.json"), "--force"]):
        result = runner.invoke(app, [*args, *extra])
        assert result.exit_code == 0, (args, result.output)
        assert folder_state(folder) == before, args
