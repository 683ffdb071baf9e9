"""Outputs are atomic, never overwrite without --force, and an interrupted run leaves nothing behind."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.errors import OutputError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.io.atomic import all_or_nothing, atomic_output
from deftrack_cli.synthetic import SyntheticSpec, generate

runner = CliRunner()
WRITERS = {  # format -> (module, function, output name)
    "mcap": ("deftrack_cli.io.mcap_writer", "write_mcap", "out.mcap"),
    "ros1bag": ("deftrack_cli.io.rosbag1_writer", "write_rosbag1", "out.bag"),
    "ros2bag": ("deftrack_cli.io.rosbag2_writer", "write_rosbag2", "out_bag2"),
    "csv": ("deftrack_cli.io.csv_writer", "write_csv", "out.csv"),
}


def small_run() -> Any:
    return generate(SyntheticSpec(duration_s=3.0, pose_rate_hz=200.0, wrench_rate_hz=200.0, truth_rate_hz=50.0))


def leftovers(folder: Path) -> list[Path]:
    """Temporary outputs (``.NAME.*.tmp``) anywhere below ``folder``."""
    return [p for p in folder.rglob("*") if p.name.startswith(".") and p.name.endswith(".tmp")]


def interrupt_after_writing(real: Callable[..., None]) -> Callable[..., None]:
    """A writer that writes everything, then is interrupted (Ctrl-C) before returning."""
    def writer(run: Any, path: Path) -> None:
        real(run, path)
        raise KeyboardInterrupt
    return writer


def interrupt_mid_write(run: Any, path: Path) -> None:
    """A writer interrupted half-way through its file."""
    with Path(path).open("wb") as handle:
        handle.write(b"half a file")
        raise KeyboardInterrupt


@pytest.mark.parametrize("fmt", list(WRITERS))
@pytest.mark.parametrize("how", ["mid-write", "after-write"])
def test_interrupted_writer_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str,
                                           how: str) -> None:
    import importlib

    module_name, func, name = WRITERS[fmt]
    module = importlib.import_module(module_name)
    fake = interrupt_mid_write if how == "mid-write" else interrupt_after_writing(getattr(module, func))
    monkeypatch.setattr(module, func, fake)
    with pytest.raises(KeyboardInterrupt):
        write_run(small_run(), tmp_path / name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", list(WRITERS))
def test_interrupted_overwrite_keeps_the_earlier_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      fmt: str) -> None:
    import importlib

    module_name, func, name = WRITERS[fmt]
    run = small_run()
    target = write_run(run, tmp_path / name)
    before = read_run(target)
    module = importlib.import_module(module_name)
    monkeypatch.setattr(module, func, interrupt_mid_write)
    with pytest.raises(KeyboardInterrupt):
        write_run(run, target, force=True)
    assert not leftovers(tmp_path)
    after = read_run(target)
    assert len(after.pose) == len(before.pose) and (after.pose.values == before.pose.values).all()


@pytest.mark.parametrize("fmt", list(WRITERS))
def test_existing_output_is_refused_without_force_and_replaced_with_it(tmp_path: Path, fmt: str) -> None:
    _, _, name = WRITERS[fmt]
    run = small_run()
    target = write_run(run, tmp_path / name)
    with pytest.raises(OutputError, match="already exists; pass --force"):
        write_run(run, target)
    write_run(run, target, force=True)
    assert len(read_run(target).pose) == len(run.pose)
    assert not leftovers(tmp_path)


def test_group_commits_together_or_not_at_all(tmp_path: Path) -> None:
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    with pytest.raises(KeyboardInterrupt), all_or_nothing():
        with atomic_output(a) as tmp:
            tmp.write_text("a")
        assert not a.exists()  # not yet: the group is still running
        with atomic_output(b) as tmp:
            tmp.write_text("b")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    with all_or_nothing():
        with all_or_nothing(), atomic_output(a) as tmp:  # nested: joins the outer group
            tmp.write_text("a")
        assert not a.exists()
        with atomic_output(b) as tmp:
            tmp.write_text("b")
    assert a.read_text() == "a" and b.read_text() == "b"
    assert not leftovers(tmp_path)


def test_group_moves_nothing_when_one_target_appeared_meanwhile(tmp_path: Path) -> None:
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    with pytest.raises(OutputError, match="created by someone else"), all_or_nothing():
        with atomic_output(a) as tmp:
            tmp.write_text("a")
        with atomic_output(b) as tmp:
            tmp.write_text("b")
        b.write_text("another process")
    assert not a.exists() and b.read_text() == "another process"
    assert not leftovers(tmp_path)


def test_writer_that_produces_nothing_is_an_output_error(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="the writer produced nothing"), atomic_output(tmp_path / "x.csv"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_missing_output_folder_is_one_sentence(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match=r"the folder .*nowhere does not exist"), \
            atomic_output(tmp_path / "nowhere" / "x.csv"):
        raise AssertionError("not reached")


def test_estimate_interrupted_while_writing_the_summary_leaves_no_table(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import deftrack_cli.commands.estimate

    log = write_run(small_run(), tmp_path / "log.mcap")

    def interrupted(*_args: object, **_kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(deftrack_cli.commands.estimate, "write_summary", interrupted)
    result = runner.invoke(app, ["estimate", str(log), "--out", str(tmp_path / "t.csv"),
                                 "--summary", str(tmp_path / "s.json")])
    assert result.exit_code == 130 and "interrupted; no output was written" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.mcap"]  # the table written first is gone too


def test_estimate_writes_both_outputs_when_it_succeeds(tmp_path: Path) -> None:
    log = write_run(small_run(), tmp_path / "log.mcap")
    result = runner.invoke(app, ["estimate", str(log), "--out", str(tmp_path / "t.csv"),
                                 "--summary", str(tmp_path / "s.json")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "t.csv").stat().st_size > 0 and json.loads((tmp_path / "s.json").read_text())
    assert not leftovers(tmp_path)


def test_error_after_the_first_output_leaves_none(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import deftrack_cli.commands.estimate

    log = write_run(small_run(), tmp_path / "log.mcap")
    (tmp_path / "s.json").write_text("{}")  # --force: both replaced, or neither
    real = deftrack_cli.commands.estimate.write_summary

    def failing(*args: Any, **kwargs: Any) -> None:
        real(*args, **kwargs)
        raise OutputError("disk full")

    monkeypatch.setattr(deftrack_cli.commands.estimate, "write_summary", failing)
    result = runner.invoke(app, ["estimate", str(log), "--out", str(tmp_path / "t.csv"), "--summary",
                                 str(tmp_path / "s.json"), "--force"])
    assert result.exit_code == 1 and "error: disk full" in result.output
    assert not (tmp_path / "t.csv").exists() and (tmp_path / "s.json").read_text() == "{}"
    assert not leftovers(tmp_path)


def test_simulate_interrupted_mid_write_leaves_no_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import deftrack_cli.io.mcap_writer

    monkeypatch.setattr(deftrack_cli.io.mcap_writer, "write_mcap", interrupt_mid_write)
    result = runner.invoke(app, ["simulate", "--out", str(tmp_path / "sim.mcap"), "--duration", "0.2"])
    assert result.exit_code == 130, result.output
    assert list(tmp_path.iterdir()) == []
