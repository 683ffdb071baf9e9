"""deftrack batch: path expansion, the --set grid, rows equal to estimate/segment, local processes vs a
Dask cluster on loopback, failed runs recorded, CLI errors as one sentence."""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from typer.testing import CliRunner

from deftrack_cli.analysis import estimate_run
from deftrack_cli.cli.app import app
from deftrack_cli.commands.batch import (
    expand_paths,
    parameter_grid,
    parse_sets,
    run_batch,
    split_top_level,
)
from deftrack_cli.config import load_config
from deftrack_cli.errors import ConfigError, DeftrackError, LogError, OutputError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.segment import segment_run
from deftrack_cli.synthetic import SyntheticSpec, generate

runner = CliRunner()
GOOD = ("a.mcap", "sub/b.bag", "sub/c")  # MCAP, ROS 1 bag, ROS 2 bag folder
BAD = ("empty.mcap", "trunc.mcap")
# No dashboard; the scheduler's HTTP server (health routes, started even without a dashboard) on a free
# loopback port: its default 8787 may be taken by another cluster, and distributed then warns.
LOOPBACK_ONLY: dict[str, Any] = {"host": "127.0.0.1", "dashboard_address": None,
                                 "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}


def _short_run(seed: int) -> Any:
    return generate(SyntheticSpec(duration_s=3.0, seed=seed, truth_rate_hz=100.0))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three short good logs in three formats, an empty and a truncated MCAP, and files that are no logs."""
    root = tmp_path_factory.mktemp("batch_logs")
    (root / "sub").mkdir()
    write_run(_short_run(1), root / "a.mcap")
    write_run(_short_run(2), root / "sub" / "b.bag")
    write_run(_short_run(3), root / "sub" / "c")
    (root / "empty.mcap").write_bytes(b"")
    data = (root / "a.mcap").read_bytes()
    (root / "trunc.mcap").write_bytes(data[:300])  # header and the start of the first record only
    (root / "notes.txt").write_text("not a log\n")
    (root / ".results.parquet.abc.tmp").mkdir()  # an unfinished atomic output: hidden, skipped
    (root / ".results.parquet.abc.tmp" / "x.mcap").write_bytes(data)
    return root


@pytest.fixture(scope="module")
def local(folder: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    out = tmp_path_factory.mktemp("batch_out") / "results.parquet"
    return run_batch([folder], out, jobs=2, progress=False), out


@pytest.fixture(scope="module")
def dask_address() -> Iterator[str]:
    """A dask.distributed cluster on loopback, in this process (threads: fast to start), reached over TCP
    like a remote one; closed at the end of the module."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  **LOOPBACK_ONLY) as cluster:
        yield cluster.scheduler_address


def _leaves(value: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    if isinstance(value, Mapping):
        for key, item in value.items():
            yield from _leaves(item, f"{prefix}.{key}")
    else:
        yield prefix, value


def _missing(cell: Any) -> bool:
    return cell is None or cell is pd.NA or (isinstance(cell, float) and math.isnan(cell))


def assert_row_matches(row: Mapping[str, Any], summary: Mapping[str, Any]) -> None:
    """Every leaf of the estimate summary is in the row: scalars exactly, lists as JSON, None as missing."""
    for key, value in _leaves(summary, "summary"):
        cell = row.get(key)
        if value is None:
            assert _missing(cell), key
        elif isinstance(value, list):
            assert json.loads(cell) == value, key
        else:
            assert cell == value, key


def _by_name(table: pd.DataFrame, folder: Path) -> dict[str, dict[str, Any]]:
    return {Path(r["path"]).relative_to(folder.absolute()).as_posix(): r for r in table.to_dict("records")}


# --------------------------------------------------------------------------- paths


def test_expand_folder_recursively_with_ros2_bags_whole(folder: Path) -> None:
    found = [p.relative_to(folder).as_posix() for p in expand_paths([folder])]
    assert found == ["a.mcap", "empty.mcap", "sub/b.bag", "sub/c", "trunc.mcap"]


def test_expand_globs_files_dedupe_and_exclude(folder: Path) -> None:
    rel = lambda paths: [p.relative_to(folder).as_posix() for p in paths]  # noqa: E731
    assert rel(expand_paths([str(folder / "*.mcap")])) == ["a.mcap", "empty.mcap", "trunc.mcap"]
    assert rel(expand_paths([str(folder / "**" / "*.bag")])) == ["sub/b.bag"]
    assert rel(expand_paths([str(folder / "sub" / "*")])) == ["sub/b.bag", "sub/c"]
    # named directly: taken whatever the extension; the same log twice is run once
    assert rel(expand_paths([folder / "notes.txt", folder / "a.mcap", str(folder / "a.*")])) == ["notes.txt",
                                                                                                  "a.mcap"]
    assert rel(expand_paths([folder / "sub"], exclude=[folder / "sub" / "b.bag"])) == ["sub/c"]


def test_expand_errors_are_one_sentence(folder: Path, tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such file or folder"):
        expand_paths([folder / "missing.mcap"])
    with pytest.raises(LogError, match="no file or folder matches"):
        expand_paths([str(folder / "*.db3")])
    with pytest.raises(LogError, match="no logs found"):
        expand_paths([tmp_path])


# --------------------------------------------------------------------------- --set grid


def test_split_and_parse_sets() -> None:
    assert split_top_level("[0.1,4e6,1,10],[0.1,1e7,1,10]") == ["[0.1,4e6,1,10]", "[0.1,1e7,1,10]"]
    assert split_top_level('"a,b",c') == ['"a,b"', "c"]
    sweep = parse_sets(["observer.force_variance_n2=0.01, 4e-2", "observer.process_psd=[0.1,4e6,1,10],[0.2,1e7,1,10]",
                        "contact.axes=z,xyz", "observer.start_from_fit=true"])
    assert sweep == {"observer.force_variance_n2": [0.01, 0.04],
                     "observer.process_psd": [[0.1, 4e6, 1, 10], [0.2, 1e7, 1, 10]],
                     "contact.axes": ["z", "xyz"], "observer.start_from_fit": [True]}
    grid = parameter_grid(sweep)
    assert len(grid) == 8
    assert grid[0] == {"observer.force_variance_n2": 0.01, "observer.process_psd": [0.1, 4e6, 1, 10],
                       "contact.axes": "z", "observer.start_from_fit": True}
    assert parameter_grid({}) == [{}]


@pytest.mark.parametrize(("item", "message"), [
    ("observer.force_variance_n2", "expected key=value"),
    ("observer.force_variance_n2=", "expected key=value"),
    ("observer.force_variance_n2=1,,2", "empty value"),
    ("observer.process_psd=[0.1,4e6", "unbalanced"),
    ("observer.process_psd=[0.1;4e6]", "not valid TOML"),
])
def test_bad_set_items(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_sets([item])
    with pytest.raises(ConfigError, match="given twice"):
        parse_sets(["contact.axes=z", "contact.axes=x"])


def test_unknown_or_mistyped_key_fails_before_any_work(folder: Path) -> None:
    with pytest.raises(ConfigError, match=r"unknown configuration key observer\.nosuch"):
        run_batch([folder / "a.mcap"], sets=["observer.nosuch=1,2"], progress=False)
    with pytest.raises(ConfigError, match="must be a list"):
        run_batch([folder / "a.mcap"], sets=["observer.process_psd=1"], progress=False)


# --------------------------------------------------------------------------- results


def test_local_batch_equals_estimate_and_segment(folder: Path, local: tuple[Any, Path]) -> None:
    result, out = local
    assert (result.n_ok, result.n_failed, result.n_logs) == (3, 2, 5)
    rows = _by_name(result.table, folder)
    config = load_config()
    for name in GOOD:
        row = rows[name]
        assert row["status"] == "ok" and _missing(row["error"])
        run = read_run(folder.absolute() / name)
        assert row["format"] == run.format and row["duration_s"] == (run.end_ns - run.start_ns) * 1e-9
        estimate = estimate_run(run, config)
        assert_row_matches(row, estimate.summary)
        assert row["summary.axes.z.final_stiffness_n_per_m"] > 0
        assert 0 <= row["summary.truth_metrics.z.max_steady_state_error"] < 1  # errors vs truth are there
        seg = segment_run(run, config, estimate=estimate)
        assert row["segment.phases_found"] == seg.segmentation.phases_found()
        assert row["segment.n_intervals"] == len(seg.rows)
        assert row["segment.B.duration_s"] == sum(r["duration_s"] for r in seg.rows if r["phase"] == "B")
    # the file holds the same table (atomically written, no temporary left behind)
    pd.testing.assert_frame_equal(pd.read_parquet(out), result.table, check_exact=True)
    assert sorted(p.name for p in out.parent.iterdir()) == ["results.parquet"]


def test_corrupted_logs_are_recorded_with_their_sentence(folder: Path, local: tuple[Any, Path]) -> None:
    rows = _by_name(local[0].table, folder)
    for name in BAD:
        row = rows[name]
        with pytest.raises(DeftrackError) as err:
            read_run(folder.absolute() / name)
        assert row["status"] == "error" and row["error"] == str(err.value)
        assert _missing(row["summary.axes.z.final_stiffness_n_per_m"])
    assert "is empty" in rows["empty.mcap"]["error"] and _missing(rows["empty.mcap"]["format"])
    assert rows["trunc.mcap"]["format"] == "mcap"  # told from the magic bytes although unreadable


def test_dask_cluster_gives_identical_rows(folder: Path, local: tuple[Any, Path], dask_address: str) -> None:
    assert dask_address.startswith("tcp://127.0.0.1:")
    result = run_batch([folder], scheduler=dask_address, progress=False)
    assert result.engine == f"Dask scheduler {dask_address}"
    pd.testing.assert_frame_equal(result.table, local[0].table, check_exact=True)


@pytest.mark.slow
def test_dask_worker_processes_give_identical_rows(folder: Path, local: tuple[Any, Path]) -> None:
    """Worker processes (tasks pickled into another interpreter), ~8 s: cluster start-up and imports."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, **LOOPBACK_ONLY) as cluster:
        result = run_batch([folder], scheduler=cluster.scheduler_address, progress=False)
    pd.testing.assert_frame_equal(result.table, local[0].table, check_exact=True)


def test_sweep_grid_rows_and_parameter_columns(folder: Path) -> None:
    psd = ([0.3, 10.0, 0.1, 10.0], [0.1, 4e6, 1.0, 10.0])
    result = run_batch([folder / "a.mcap", folder / "empty.mcap"], segment=False, jobs=1, progress=False,
                       sets=["observer.force_variance_n2=0.01,0.04",
                             "observer.process_psd=" + ",".join(json.dumps(p) for p in psd)])
    table = result.table
    assert len(table) == 2 * 4 and (result.n_ok, result.n_failed, result.n_combinations) == (4, 4, 4)
    assert list(table.columns[6:8]) == ["param.observer.force_variance_n2", "param.observer.process_psd"]
    assert not any(str(c).startswith("segment.") for c in table.columns)
    good = table[table.status == "ok"]
    assert list(good["param.observer.force_variance_n2"]) == [0.01, 0.01, 0.04, 0.04]
    assert [json.loads(v) for v in good["param.observer.process_psd"]] == [*psd, *psd]
    run = read_run(folder / "a.mcap")
    for row in good.to_dict("records"):
        overrides = {"observer.force_variance_n2": row["param.observer.force_variance_n2"],
                     "observer.process_psd": json.loads(row["param.observer.process_psd"])}
        summary = estimate_run(run, load_config(overrides=overrides)).summary
        assert summary["observer"]["force_variance_n2"] == overrides["observer.force_variance_n2"]
        assert_row_matches(row, summary)
    assert len({r for r in good["summary.axes.z.final_stiffness_n_per_m"]}) == 4  # the parameters mattered


def test_output_checked_before_work(folder: Path, tmp_path: Path) -> None:
    (tmp_path / "r.parquet").write_bytes(b"keep")
    with pytest.raises(OutputError, match="already exists; pass --force"):
        run_batch([folder / "nothing-here"], tmp_path / "r.parquet")
    with pytest.raises(OutputError, match=r"use \.parquet or \.csv"):
        run_batch([folder], tmp_path / "r.json")
    assert (tmp_path / "r.parquet").read_bytes() == b"keep"
    with pytest.raises(ConfigError, match="cannot be combined"):
        run_batch([folder], jobs=2, scheduler="tcp://127.0.0.1:8786")


def test_progress_bar_over_runs_on_stderr(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = run_batch([folder / "empty.mcap", folder / "trunc.mcap"], jobs=1, progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""  # results go to stdout only through the CLI's report
    assert captured.err.startswith("\rbatch [") and "2/2 runs, 2 failed" in captured.err
    assert "0 ok, 2 failed" in result.report()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


# --------------------------------------------------------------------------- CLI


def test_cli_batch_writes_table_and_summary(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "results.csv"
    args = ["batch", str(folder / "a.mcap"), str(folder / "empty.mcap"), "--out", str(out), "--jobs", "1",
            "--no-segment", "--set", "observer.force_variance_n2=0.0225,0.05"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "4 runs (2 logs × 2 parameter combinations): 2 ok, 2 failed" in result.stdout
    assert f"written: {out}" in result.stdout and "the file is empty" in result.stdout
    table = pd.read_csv(out)  # pandas 3 parses floats exactly (round trip)
    assert list(table["status"]) == ["ok", "ok", "error", "error"]
    assert list(table["param.observer.force_variance_n2"]) == [0.0225, 0.05, 0.0225, 0.05]
    # the default value reproduces deftrack estimate's summary (CSV keeps floats exactly)
    summary = estimate_run(read_run(folder / "a.mcap"), load_config()).summary
    assert table["summary.axes.z.final_stiffness_n_per_m"][0] == summary["axes"]["z"]["final_stiffness_n_per_m"]

    again = runner.invoke(app, args)
    assert again.exit_code == 1
    assert again.output.strip() == f"error: {out}: already exists; pass --force to overwrite it"
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0


def test_cli_output_inside_the_searched_folder_is_not_a_log(tmp_path: Path) -> None:
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n")
    args = ["batch", str(tmp_path), "--out", str(tmp_path / "results.csv"), "--jobs", "1"]
    assert runner.invoke(app, args).exit_code == 0
    again = runner.invoke(app, [*args, "--force"])
    assert again.exit_code == 0 and "1 run (1 log): 0 ok, 1 failed" in again.stdout
    assert list(pd.read_csv(tmp_path / "results.csv")["path"]) == [str(tmp_path / "broken.mcap")]


@pytest.mark.parametrize(("extra", "message"), [
    (["--set", "observer.nosuch=1,2"], "error: unknown configuration key observer.nosuch"),
    (["--set", "observer.process_psd=[1,2"], "error: --set value '[1,2': unbalanced brackets or quotes"),
    (["--set", "novalue"], "error: --set 'novalue': expected key=value"),
    (["--scheduler", "tcp://127.0.0.1:{port}", "--scheduler-timeout", "1"],
     "error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port} within 1 s"),
])
def test_cli_errors_are_one_sentence(folder: Path, tmp_path: Path, extra: list[str], message: str) -> None:
    port = str(_free_port())
    extra = [e.replace("{port}", port) for e in extra]
    result = runner.invoke(app, ["batch", str(folder / "a.mcap"), "--out", str(tmp_path / "r.parquet"), *extra])
    assert result.exit_code == 1
    assert result.output.startswith(message.replace("{port}", port)) and result.output.count("\n") == 1
    assert not (tmp_path / "r.parquet").exists()


def test_cli_missing_path_and_usage(tmp_path: Path) -> None:
    result = runner.invoke(app, ["batch", str(tmp_path / "nope"), "--out", str(tmp_path / "r.parquet")])
    assert result.exit_code == 1 and result.output.strip() == f"error: {tmp_path / 'nope'}: no such file or folder"
    assert runner.invoke(app, ["batch", str(tmp_path)]).exit_code == 2  # --out is required
    assert runner.invoke(app, ["batch", str(tmp_path), "--out", "r.parquet", "--jobs", "0"]).exit_code == 2


def test_report_shows_n_a_for_an_axis_that_is_not_identifiable() -> None:
    from deftrack_cli.commands.batch import _stiffness

    row = {"summary.axes.z.identifiable": False, "summary.axes.z.stiffness_n_per_m": None,
           "summary.axes.x.identifiable": True, "summary.axes.x.stiffness_n_per_m": 1234.5,
           "summary.axes.z.final_stiffness_n_per_m": 3.0, "summary.axes.y.identifiable": float("nan")}
    assert _stiffness(row) == "x=1234.5 z=n/a"  # y: a column of other runs, not estimated in this one
