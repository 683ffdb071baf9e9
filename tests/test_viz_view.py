"""``deftrack view``: the whole analysis of a log written by the project's own writer, end to end."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import numpy as np
import pytest
from test_viz_rerun import named, read_back, stamps_ns
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import write_run
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream
from deftrack_cli.synthetic import SyntheticSpec, generate

runner = CliRunner()


def unused_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Run]:
    run = generate(SyntheticSpec(duration_s=4.0, seed=2))
    path = tmp_path_factory.mktemp("view") / "press.mcap"
    write_run(run, path)
    return path, run


def test_view_writes_rrd_and_plot(log: tuple[Path, Run], tmp_path: Path) -> None:
    path, run = log
    rrd, png = tmp_path / "press.rrd", tmp_path / "press.png"
    result = runner.invoke(app, ["view", str(path), "--rrd", str(rrd), "--plot", str(png)])
    assert result.exit_code == 0, result.output
    assert f"wrote {rrd}" in result.stdout and f"wrote {png}" in result.stdout
    assert png.read_bytes()[:4] == b"\x89PNG"
    temporal, static, reader = read_back(rrd)
    assert len(reader.blueprints()) == 1
    estimate = temporal["/plots/stiffness/analysis"]  # +2σ, −2σ, estimate
    pose = run.get(Role.POSE)
    assert pose is not None
    np.testing.assert_array_equal(stamps_ns(estimate["log_time"]), pose.t_ns)  # every pose sample, exact stamps
    np.testing.assert_array_equal(stamps_ns(temporal["/plots/position/measured"]["log_time"]), pose.t_ns)
    k = named(temporal, static, "/plots/stiffness/analysis")["z estimate"]
    assert np.isfinite(k).sum() > len(k) // 2  # estimated along z once in contact
    assert 500.0 < np.nanmedian(k[len(k) // 2:]) < 5000.0
    assert len(temporal["/phases"]["log_time"]) >= 2  # at least approach and contact
    assert "/world/environment/surface" in static and "/world/tcp" in temporal


def test_view_log_without_contact_still_shows_the_data(tmp_path: Path) -> None:
    n = 500
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 2_000_000
    pose = np.column_stack([np.linspace(0.4, 0.41, n), np.zeros(n), np.full(n, 0.3), np.zeros((n, 3)), np.ones(n)])
    run = Run("free.mcap", "mcap", (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t_ns, pose, POSE_COLUMNS, POSE_UNITS,
               frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t_ns,
               np.random.default_rng(0).normal(0, 0.01, (n, 6)), WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")))
    path = tmp_path / "free.mcap"
    write_run(run, path)
    rrd = tmp_path / "free.rrd"
    result = runner.invoke(app, ["view", str(path), "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    assert "warning:" in result.stderr and "no contact" in result.stderr and "without an analysis" in result.stderr
    temporal, _static, _reader = read_back(rrd)
    assert "/plots/position/measured" in temporal and "/plots/stiffness/analysis" not in temporal


def test_view_connect_without_viewer_fails_before_the_analysis(log: tuple[Path, Run]) -> None:
    path, _run = log
    url = f"rerun+http://127.0.0.1:{unused_port()}/proxy"
    result = runner.invoke(app, ["view", str(path), "--connect", url])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert result.stderr.startswith(f"error: no Rerun viewer is reachable at {url}")


def test_view_without_options_spawns_and_says_no_display(log: tuple[Path, Run], monkeypatch: pytest.MonkeyPatch,
                                                         tmp_path: Path) -> None:
    from deftrack_cli.viz import rerun_view

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(rerun_view, "DEFAULT_VIEWER_PORT", unused_port())
    path, _run = log
    result = runner.invoke(app, ["view", str(path)])
    assert result.exit_code == 1
    assert result.stderr.startswith("error: cannot open the Rerun viewer: there is no display")
    # with --viewer and --rrd the file is still written, the sentence is a warning
    rrd = tmp_path / "x.rrd"
    result = runner.invoke(app, ["view", str(path), "--viewer", "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    assert "warning: cannot open the Rerun viewer: there is no display" in result.stderr
    assert rrd.stat().st_size > 1000


def test_view_refuses_to_overwrite(log: tuple[Path, Run], tmp_path: Path) -> None:
    path, _run = log
    (tmp_path / "a.rrd").write_bytes(b"old")
    result = runner.invoke(app, ["view", str(path), "--rrd", str(tmp_path / "a.rrd")])
    assert result.exit_code == 1 and "already exists; pass --force" in result.stderr
    assert (tmp_path / "a.rrd").read_bytes() == b"old"
    result = runner.invoke(app, ["view", str(path), "--plot", str(tmp_path / "a.gif")])
    assert result.exit_code == 1 and "use .png, .svg, .pdf" in result.stderr


def test_a_failure_while_logging_the_streams_reaches_the_caller(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from deftrack_cli.viz import rerun_view
    from deftrack_cli.viz.sinks import ResultSinks, sink_session

    def broken(recording: object, run: object) -> None:
        raise RuntimeError("stream logging broke")

    monkeypatch.setattr(rerun_view, "log_streams", broken)
    run = generate(SyntheticSpec(duration_s=0.5, seed=1))
    rrd = tmp_path / "broken.rrd"
    with pytest.raises(RuntimeError, match="stream logging broke"), sink_session(ResultSinks(rrd=rrd)) as session:
        assert session is not None
        session.show_streams(run)  # runs in a thread; its error comes out of send
        session.send(run)
    assert not rrd.exists() and list(tmp_path.iterdir()) == []  # the partial recording is discarded
