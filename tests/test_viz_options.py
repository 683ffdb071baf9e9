"""The shared --rrd / --viewer / --connect / --plot options, through a small typer app."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from test_viz_data import make_phases, make_run, make_table
from typer.testing import CliRunner

from deftrack_cli.cli.common import user_errors
from deftrack_cli.cli.viz_options import Connect, Plot, Rrd, Viewer, check_outputs, rerun_sink
from deftrack_cli.errors import DataError

demo = typer.Typer(pretty_exceptions_enable=False)


@demo.command()
@user_errors
def show(rrd: Rrd = None, viewer: Viewer = False, connect: Connect = None, plot: Plot = None,
         force: bool = False, fail: bool = False) -> None:
    from deftrack_cli.viz.plot import plot_fig8
    from deftrack_cli.viz.rerun_view import log_run

    check_outputs(rrd, plot, force=force)
    run = make_run(0.5)
    table, phases = make_table(run), make_phases(run)
    with rerun_sink(rrd, viewer, connect, force=force) as recording:
        if recording is not None:
            log_run(recording, run, table, phases)
        if fail:
            raise DataError("synthetic.mcap: the analysis failed halfway; nothing to show")
    if plot is not None:
        plot_fig8(run, table, phases, plot, force=force)


def unused_url() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"rerun+http://127.0.0.1:{sock.getsockname()[1]}/proxy"


runner = CliRunner()


def test_rrd_and_plot(tmp_path: Path) -> None:
    result = runner.invoke(demo, ["--rrd", str(tmp_path / "a.rrd"), "--plot", str(tmp_path / "a.png")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "a.rrd").stat().st_size > 1000 and (tmp_path / "a.png").stat().st_size > 1000
    result = runner.invoke(demo, ["--rrd", str(tmp_path / "a.rrd")])
    assert result.exit_code == 1
    assert result.output.strip() == f"error: {tmp_path / 'a.rrd'}: already exists; pass --force to overwrite it"
    assert runner.invoke(demo, ["--rrd", str(tmp_path / "a.rrd"), "--force"]).exit_code == 0


def test_bad_paths_fail_before_any_work(tmp_path: Path) -> None:
    result = runner.invoke(demo, ["--plot", str(tmp_path / "a.jpg")])
    assert result.exit_code == 1 and "error:" in result.output and ".png" in result.output
    result = runner.invoke(demo, ["--rrd", str(tmp_path / "a.mcap")])
    assert result.exit_code == 1 and "must end in .rrd" in result.output


def test_connect_without_viewer_is_one_sentence() -> None:
    url = unused_url()
    result = runner.invoke(demo, ["--connect", url])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: no Rerun viewer is reachable at {url}")


def test_connect_without_viewer_still_writes_the_rrd(tmp_path: Path) -> None:
    result = runner.invoke(demo, ["--connect", unused_url(), "--rrd", str(tmp_path / "b.rrd")])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("warning: no Rerun viewer is reachable")
    assert f"still writing {tmp_path / 'b.rrd'}" in result.output
    assert (tmp_path / "b.rrd").stat().st_size > 1000


def test_viewer_without_display(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from deftrack_cli.viz import rerun_view

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(rerun_view, "DEFAULT_VIEWER_PORT", int(unused_url().split(":")[-1].split("/")[0]))
    result = runner.invoke(demo, ["--viewer"])
    assert result.exit_code == 1
    assert result.output.startswith("error: cannot open the Rerun viewer: there is no display")
    assert len(result.output.strip().splitlines()) == 1


def test_failed_command_leaves_no_partial_rrd(tmp_path: Path) -> None:
    result = runner.invoke(demo, ["--rrd", str(tmp_path / "c.rrd"), "--fail"])
    assert result.exit_code == 1 and "failed halfway" in result.output
    assert list(tmp_path.iterdir()) == []


def test_options_module_imports_neither_rerun_nor_matplotlib() -> None:
    code = ("import sys, deftrack_cli.cli.viz_options; "
            "bad = [m for m in ('rerun', 'matplotlib', 'pandas') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
