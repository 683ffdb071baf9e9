"""Rerun output: write an .rrd, read it back with rerun.chunk.RrdReader, compare with the run."""

from __future__ import annotations

import math
import os
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from test_viz_data import T0_NS, Phase, make_phases, make_run, make_table

from deftrack_cli.errors import ConfigError, OutputError, ViewerError
from deftrack_cli.model import Role
from deftrack_cli.viz import PHASE_COLORS
from deftrack_cli.viz import rerun_view as rv

REST = np.array([0.5, 0.1, 0.3])
NORMAL = np.array([0.0, 0.0, -1.0])


def unused_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def read_back(path: Path) -> tuple[dict[str, dict[str, Any]], dict[str, list[Any]], Any]:
    """Temporal columns per entity (concatenated over chunks), static record batches, the reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    reader.store()  # needs the footer (manifest): the recording was closed, not cut off
    temporal: dict[str, dict[str, list[Any]]] = {}
    static: dict[str, list[Any]] = {}
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.is_static:
            static.setdefault(chunk.entity_path, []).append(batch)
            continue
        columns = temporal.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name != "rerun.controls.RowId":
                columns.setdefault(name, []).append(batch.column(name))
    merged = {e: {n: pa.concat_arrays(parts) for n, parts in cols.items()} for e, cols in temporal.items()}
    return merged, static, reader


def stamps_ns(column: Any) -> Any:
    return np.asarray(column.cast(pa.int64()), dtype=np.int64)


def scalars(column: Any, width: int) -> Any:
    return np.asarray(column.flatten(), dtype=np.float64).reshape(-1, width)


def named(temporal: dict[str, dict[str, Any]], static: dict[str, list[Any]], entity: str) -> dict[str, Any]:
    """The instances of a packed entity by their series names (``x measured`` -> (N,) values)."""
    names = static[entity][0].column("SeriesLines:names").flatten().to_pylist()
    values = scalars(temporal[entity]["Scalars:scalars"], len(names))
    return {name: values[:, i] for i, name in enumerate(names)}


def in_mm_from(values: Any, start: Any) -> Any:
    return (values - start) * 1e3


def undashed(logged: Any, expected: Any) -> None:
    """A dashed series: where it is drawn it is the expected one; about a third of it is left out."""
    drawn, known = np.isfinite(logged), np.isfinite(expected)
    assert not (drawn & ~known).any()
    assert 0.5 < drawn[known].mean() < 0.8, drawn[known].mean()
    np.testing.assert_allclose(logged[drawn], expected[drawn])


def _static_named(path: Path, entity: str) -> dict[str, Any]:
    temporal, static, _reader = read_back(path)
    return named(temporal, static, entity)


def vectors(column: Any) -> Any:
    return np.asarray(column.flatten().flatten(), dtype=np.float64).reshape(len(column), -1)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Any, dict[str, int], Path]:
    run = make_run(4.0, 1000.0)
    table = make_table(run)
    phases = make_phases(run)
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    recording = rv.open_recording("deftrack-test", path)
    counts = dict(rv.log_run(recording, run, table, phases, rest_position_m=REST, normal=NORMAL))
    assert rv.close_recording(recording) == path
    return run, table, phases, counts, path


def test_rrd_has_every_entity_and_a_blueprint(written: Any) -> None:
    _run, _table, _phases, counts, path = written
    temporal, static, reader = read_back(path)
    assert len(reader.recordings()) == 1
    assert reader.recordings()[0].application_id == "deftrack-test"
    assert len(reader.blueprints()) == 1  # the default Fig. 8 layout travels with the file
    origins = set()
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins.update(batch.column("ViewBlueprint:space_origin").flatten().to_pylist())
    assert origins == {"world", "phases", "plots/position", "plots/deformation", "plots/force", "plots/stiffness",
                       "plots/damping", "plots/wrench", "plots/phase"}
    expected = {"/world/tcp", "/world/cmd", "/world/force", "/phases", "/plots/phase/truth",
                *(f"/plots/phase/{p}" for p in "ABCD"),
                # the phase boundaries drawn on every time-series panel
                *(f"/plots/{p}/phase_boundaries" for p in ("position", "deformation", "force", "stiffness",
                                                           "damping", "wrench")),
                # what the log carries, one entity per stream
                "/plots/position/measured", "/plots/position/commanded", "/plots/wrench/force",
                "/plots/stiffness/truth", "/plots/damping/truth",
                # the analysis table, one entity per panel (the commanded pose makes x⁰ unnecessary)
                *(f"/plots/{p}/analysis" for p in ("deformation", "force", "stiffness", "damping"))}
    assert set(temporal) == expected
    assert {f"/{e}" for e in counts} == expected
    for entity in ("/world/tcp_path", "/world/cmd_path", "/world/environment/rest",
                   "/world/environment/surface", "/world/environment/normal", "/world"):
        assert entity in static
    for entity, columns in temporal.items():
        assert set(columns) >= {"log_time", "time"}, entity
        assert len(columns["log_time"]) == counts[entity.lstrip("/")], entity


def test_time_series_values_and_both_timelines_match_the_run(written: Any) -> None:
    run, table, _phases, _counts, path = written
    temporal, static, _reader = read_back(path)
    pose = run.get(Role.POSE)
    start = pose.position_m[0]
    measured = temporal["/plots/position/measured"]
    assert len(measured["log_time"]) == len(pose)  # below SERIES_MAX_ROWS: every sample
    np.testing.assert_array_equal(stamps_ns(measured["log_time"]), pose.t_ns)  # ns exact, sub-ms digits kept
    assert stamps_ns(measured["log_time"])[0] == T0_NS
    np.testing.assert_array_equal(stamps_ns(measured["time"]), pose.t_ns - run.start_ns)
    # positions in mm from the measured start
    np.testing.assert_allclose(scalars(measured["Scalars:scalars"], 3), in_mm_from(pose.position_m, start))
    commanded = named(temporal, static, "/plots/position/commanded")  # dashed: a third left out
    cmd = run.get(Role.CMD_POSE)
    for i, a in enumerate("xyz"):
        undashed(commanded[f"{a} commanded"], in_mm_from(cmd.position_m[:, i], start[i]))

    raw = temporal["/plots/wrench/force"]  # the logged wrench, at its own stamps
    np.testing.assert_array_equal(stamps_ns(raw["log_time"]), run.wrench.t_ns)
    np.testing.assert_array_equal(scalars(raw["Scalars:scalars"], 3), run.wrench.force_n)
    force = temporal["/plots/force/analysis"]  # desired (dashed), then the analysis' force (same convention as f_d)
    np.testing.assert_array_equal(stamps_ns(force["log_time"]), table["stamp_ns"].to_numpy())
    np.testing.assert_array_equal(stamps_ns(force["time"]), table["stamp_ns"].to_numpy() - run.start_ns)
    forces = named(temporal, static, "/plots/force/analysis")
    for a in "xyz":
        np.testing.assert_array_equal(forces[f"{a} measured"], table[f"force_{a}_n"].to_numpy())
        undashed(forces[f"{a} desired"], table[f"force_setpoint_{a}_n"].to_numpy())

    stiffness = named(temporal, static, "/plots/stiffness/analysis")
    truth = run.get(Role.TRUTH_STIFFNESS)
    truth_lines = named(temporal, static, "/plots/stiffness/truth")
    for i, a in enumerate("xyz"):
        k = table[f"stiffness_{a}_n_per_m"].to_numpy()
        sd = table[f"stiffness_std_{a}_n_per_m"].to_numpy()
        np.testing.assert_array_equal(stiffness[f"{a} estimate"], k)  # NaN where not estimated survives the trip
        # the ±2σ band, clipped to a margin around the estimate and the truth (the filter's first σ is huge)
        upper = stiffness[f"{a} +2σ"]
        inside = np.isfinite(k) & (sd < 100.0)
        np.testing.assert_allclose(upper[inside], (k + 2 * sd)[inside])
        assert np.nanmax(upper) <= 1.5 * np.nanmax(truth.values)
        undashed(truth_lines[f"{a} truth"], truth.values[:, i])
    damping = named(temporal, static, "/plots/damping/analysis")
    for a in "xyz":
        np.testing.assert_array_equal(damping[f"{a} estimate"], table[f"damping_{a}_ns_per_m"].to_numpy())
    deformation = named(temporal, static, "/plots/deformation/analysis")  # mm
    contact = np.isfinite(table["stiffness_z_n_per_m"].to_numpy())
    np.testing.assert_allclose(np.nan_to_num(deformation["z desired"][contact], nan=4.0), 4.0)  # eq. (1): f_d / K̂
    np.testing.assert_allclose(deformation["z obtained"], table["deformation_z_m"].to_numpy() * 1e3)


def test_each_instance_of_a_packed_entity_is_named_and_coloured(written: Any) -> None:
    _run, _table, _phases, _counts, path = written
    _temporal, static, _reader = read_back(path)
    lines = static["/plots/stiffness/analysis"][0]
    names = lines.column("SeriesLines:names").flatten().to_pylist()
    # the legend cuts what does not fit: the estimate first, the band last
    assert names == [f"{a} {n}" for n in ("estimate", "+2σ", "−2σ") for a in "xyz"]
    assert len(lines.column("SeriesLines:colors").flatten()) == 9
    assert static["/plots/force/analysis"][0].column("SeriesLines:names").flatten().to_pylist() == [
        f"{a} {n}" for n in ("measured", "desired") for a in "xyz"]


def test_3d_pose_and_force_are_decimated_for_the_scene_only(written: Any) -> None:
    run, _table, _phases, counts, path = written
    temporal, static, _reader = read_back(path)
    pose = run.get(Role.POSE)
    stride = math.ceil(1000.0 / rv.SCENE_MAX_RATE_HZ)
    tcp = temporal["/world/tcp"]
    np.testing.assert_array_equal(stamps_ns(tcp["log_time"]), pose.t_ns[::stride])
    # rerun keeps 3D geometry in float32 (0.1 µm at 1 m); time series stay float64
    np.testing.assert_allclose(vectors(tcp["Transform3D:translation"]), pose.position_m[::stride], atol=1e-7)
    np.testing.assert_allclose(vectors(tcp["Transform3D:quaternion"]), pose.quaternion_xyzw[::stride], atol=1e-7)
    arrows = temporal["/world/force"]
    assert counts["world/force"] == len(run.wrench.t_ns[::stride])
    origins = vectors(arrows["Arrows3D:origins"])
    np.testing.assert_allclose(origins[:, :2], pose.position_m[::stride, :2], atol=1e-4)  # at the TCP
    direction = vectors(arrows["Arrows3D:vectors"])
    f = run.wrench.force_n[::stride]
    big = np.linalg.norm(f, axis=1) > 1.0
    np.testing.assert_allclose(direction[big] / np.linalg.norm(direction[big], axis=1)[:, None],
                               f[big] / np.linalg.norm(f[big], axis=1)[:, None], atol=1e-6)
    rest = static["/world/environment/rest"][0].column("Points3D:positions")
    np.testing.assert_allclose(vectors(rest)[0], REST, atol=1e-7)
    path_batch = static["/world/tcp_path"][0]
    strip = np.asarray(path_batch.column("LineStrips3D:strips").flatten().flatten().flatten()).reshape(-1, 3)
    np.testing.assert_allclose(strip[0], pose.position_m[0], atol=1e-7)
    np.testing.assert_allclose(strip[-1], pose.position_m[-1], atol=1e-7)


def test_phase_boundaries_are_text_log_entries_with_evidence_and_colours(written: Any) -> None:
    _run, _table, phases, _counts, path = written
    temporal, _static, _reader = read_back(path)
    log = temporal["/phases"]
    np.testing.assert_array_equal(stamps_ns(log["log_time"]), [p.start_ns for p in phases])
    texts = log["TextLog:text"].flatten().to_pylist()
    for p, text in zip(phases, texts, strict=True):
        assert text.startswith(f"phase {p.phase} ") and p.evidence in text
    colors = np.asarray(log["TextLog:color"].flatten(), dtype=np.uint32)
    for p, rgba in zip(phases, colors, strict=True):
        r, g, b = PHASE_COLORS[p.phase]
        assert int(rgba) == (r << 24) | (g << 16) | (b << 8) | 0xFF
    lane = temporal["/plots/phase/C"]
    values = scalars(lane["Scalars:scalars"], 1)[:, 0]
    assert values[0] == values[1] == 2.0 and math.isnan(values[2])
    truth = temporal["/plots/phase/truth"]
    assert scalars(truth["Scalars:scalars"], 1)[:, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 3.0]


def test_logged_streams_stay_complete_and_a_long_table_is_decimated_with_exact_stamps(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rv, "ANALYSIS_MAX_ROWS", 700)
    run = make_run(2.0, 1000.0, truth=False, cmd=False)
    table = make_table(run)
    path = tmp_path / "dec.rrd"
    recording = rv.open_recording("deftrack-test", path)
    counts = rv.log_run(recording, run, table)
    rv.close_recording(recording)
    temporal, _static, _reader = read_back(path)
    measured = temporal["/plots/position/measured"]
    np.testing.assert_array_equal(stamps_ns(measured["log_time"]), run.pose.t_ns)  # every sample
    analysis = temporal["/plots/stiffness/analysis"]
    np.testing.assert_array_equal(stamps_ns(analysis["log_time"]), run.pose.t_ns[::3])
    np.testing.assert_array_equal(scalars(analysis["Scalars:scalars"], 9)[:, :3],  # the estimate, then ±2σ
                                  table[["stiffness_x_n_per_m", "stiffness_y_n_per_m",
                                         "stiffness_z_n_per_m"]].to_numpy()[::3])
    start = run.pose.position_m[0]
    assert counts["plots/stiffness/analysis"] == len(run.pose.t_ns[::3])
    reference = _static_named(path, "/plots/position/analysis")  # no command: x⁰ of eq. (2), dashed, mm
    for i, a in enumerate("xyz"):
        undashed(reference[f"{a} reference"], in_mm_from(table[f"ref_pose_{a}_m"].to_numpy()[::3], start[i]))
    assert "/plots/force/measured" not in temporal  # the analysis has the force; the logged one is in wrench/

    monkeypatch.setattr(rv, "STREAM_MAX_ROWS", 900)
    recording = rv.open_recording("deftrack-test", tmp_path / "raw.rrd")
    counts = rv.log_run(recording, run)  # no table, no phases: measured pose and force only
    rv.close_recording(recording)
    temporal, static, _reader = read_back(tmp_path / "raw.rrd")
    assert set(temporal) == {"/world/tcp", "/world/force", "/plots/position/measured", "/plots/force/measured",
                             "/plots/wrench/force"}
    assert static["/plots/force/measured"][0].column("SeriesLines:names").flatten().to_pylist() == [
        "x measured", "y measured", "z measured"]
    np.testing.assert_array_equal(stamps_ns(temporal["/plots/position/measured"]["log_time"]), run.pose.t_ns[::3])
    np.testing.assert_array_equal(scalars(temporal["/plots/force/measured"]["Scalars:scalars"], 3),
                                  run.wrench.force_n[::3])  # without an analysis the logged force
    assert counts["plots/position/measured"] == len(run.pose.t_ns[::3])


def test_streams_logged_before_the_analysis_are_not_logged_again(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from rerun.chunk import RrdReader

    monkeypatch.setattr(rv, "CHUNK_MAX_ROWS", 128)  # 500 rows -> 4 chunks per series
    run = make_run(1.0, 500.0)
    table, phases = make_table(run), make_phases(run)
    path = tmp_path / "early.rrd"
    recording = rv.open_recording("deftrack-test", path)
    early = dict(rv.log_streams(recording, run))
    assert "plots/position/measured" in early and not any(e.endswith("/analysis") for e in early)
    assert rv.log_streams(recording, run) == early  # a second call adds nothing
    counts = rv.log_run(recording, run, table, phases, rest_position_m=REST, normal=NORMAL)
    rv.close_recording(recording)
    assert set(early) < set(counts)
    temporal, _static, _reader = read_back(path)
    for entity, rows in counts.items():
        assert len(temporal[f"/{entity}"]["log_time"]) == rows, entity  # each entity logged exactly once
    chunks = [c.num_rows for c in RrdReader(path).stream().to_chunks()
              if c.entity_path == "/plots/position/measured" and not c.is_static]
    assert chunks == [128, 128, 128, 116]
    measured = temporal["/plots/position/measured"]  # the chunks put back together: every sample, in order
    np.testing.assert_array_equal(stamps_ns(measured["log_time"]), run.pose.t_ns)
    np.testing.assert_array_equal(stamps_ns(measured["time"]), run.pose.t_ns - run.start_ns)
    lines = named(temporal, _static, "/plots/position/measured")
    assert set(lines) == {"x measured", "z measured"}  # y travels 1 mm in that second: left out
    for i, a in ((0, "x"), (2, "z")):
        np.testing.assert_allclose(lines[f"{a} measured"], in_mm_from(run.pose.position_m[:, i],
                                                                       run.pose.position_m[0, i]))


def test_rrd_is_atomic_and_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "out.rrd"
    path.write_bytes(b"old")
    with pytest.raises(OutputError, match="already exists; pass --force"):
        rv.open_recording("deftrack-test", path)
    recording = rv.open_recording("deftrack-test", path, force=True)
    rv.log_run(recording, make_run(0.5))
    assert path.read_bytes() == b"old"  # nothing replaces it before close
    rv.close_recording(recording, discard=True)
    assert path.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["out.rrd"]  # the temporary sibling is gone
    recording = rv.open_recording("deftrack-test", path, force=True)
    rv.log_run(recording, make_run(0.5))
    rv.close_recording(recording)
    assert path.read_bytes()[:4] != b"old" and sorted(os.listdir(tmp_path)) == ["out.rrd"]
    with pytest.raises(OutputError, match="does not exist"):
        rv.open_recording("deftrack-test", tmp_path / "missing" / "x.rrd")


def test_connect_without_a_viewer_is_one_sentence(tmp_path: Path) -> None:
    url = f"rerun+http://127.0.0.1:{unused_port()}/proxy"
    with pytest.raises(ViewerError, match="no Rerun viewer is reachable at") as info:
        rv.open_recording("deftrack-test", connect_url=url)
    assert "\n" not in str(info.value) and url in str(info.value)
    # with --rrd the file is still written and the problem is kept for the caller to report
    path = tmp_path / "still.rrd"
    recording = rv.open_recording("deftrack-test", path, connect_url=url)
    assert isinstance(recording.viewer_error, ViewerError)
    rv.log_run(recording, make_run(0.5))
    rv.close_recording(recording)
    temporal, _static, _reader = read_back(path)
    assert "/plots/position/measured" in temporal


@pytest.mark.parametrize("url", ["http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:9876/", "nonsense",
                                 "rerun+http://127.0.0.1:99999/proxy"])
def test_malformed_connect_url_is_a_config_error(url: str) -> None:
    with pytest.raises(ConfigError, match="--connect"):
        rv.open_recording("deftrack-test", connect_url=url)


def test_viewer_and_connect_together_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="only one"):
        rv.open_recording("deftrack-test", spawn=True, connect_url=f"rerun+http://127.0.0.1:{unused_port()}/proxy")


def test_open_ended_phase_runs_to_the_end_of_the_log(tmp_path: Path) -> None:
    run = make_run(1.0, 200.0, truth=False)
    path = tmp_path / "open.rrd"
    recording = rv.open_recording("deftrack-test", path)
    rv.log_run(recording, run, phases=[Phase("B", run.start_ns + 10, None, "contact")])  # type: ignore[arg-type]
    rv.close_recording(recording)
    temporal, _static, _reader = read_back(path)
    np.testing.assert_array_equal(stamps_ns(temporal["/plots/phase/B"]["log_time"]),
                                  [run.start_ns + 10, run.end_ns, run.end_ns + 1])
    end_s = (run.end_ns - run.start_ns) * 1e-9
    texts = temporal["/phases"]["TextLog:text"].flatten().to_pylist()
    assert texts == [f"phase B from 0.000 s to {end_s:.3f} s: contact"]


def test_spawn_without_display_is_one_sentence(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(ViewerError, match="there is no display"):
        rv.open_recording("deftrack-test", spawn=True, spawn_port=unused_port())


def test_spawn_with_a_viewer_that_dies_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(rv, "viewer_executable", lambda: None)
    with pytest.raises(ViewerError, match="not installed"):
        rv.open_recording("deftrack-test", spawn=True, spawn_port=unused_port())
    false = "/bin/false" if Path("/bin/false").exists() else "/usr/bin/false"
    monkeypatch.setattr(rv, "viewer_executable", lambda: false)
    with pytest.raises(ViewerError, match="exited at start with code 1"):
        rv.open_recording("deftrack-test", spawn=True, spawn_port=unused_port())


FAKE_VIEWER = """#!{python}
import socket, sys, time
port = int(sys.argv[sys.argv.index("--port") + 1])
if {listen}:
    server = socket.socket()
    server.bind(("127.0.0.1", port))
    server.listen()
time.sleep(30)
"""


def fake_viewer(tmp_path: Path, listen: bool) -> str:
    exe = tmp_path / ("listening" if listen else "silent")
    exe.write_text(FAKE_VIEWER.format(python=sys.executable, listen=listen), encoding="utf-8")
    exe.chmod(0o755)
    return str(exe)


def test_spawn_waits_for_the_viewer_to_listen(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(rv, "viewer_executable", lambda: fake_viewer(tmp_path, listen=True))
    port = unused_port()
    try:
        assert rv.spawn_viewer(port) == f"rerun+http://127.0.0.1:{port}/proxy"
        assert rv.spawn_viewer(port) == f"rerun+http://127.0.0.1:{port}/proxy"  # already running: reused
    finally:
        while rv._SPAWNED:
            process = rv._SPAWNED.pop()
            process.kill()
            process.wait()


def test_spawn_gives_up_on_a_viewer_that_never_listens(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(rv, "viewer_executable", lambda: fake_viewer(tmp_path, listen=False))
    monkeypatch.setattr(rv, "SPAWN_TIMEOUT_S", 0.5)
    with pytest.raises(ViewerError, match="did not listen on port"):
        rv.spawn_viewer(unused_port())
    assert rv._SPAWNED == []  # killed, not kept


def test_connect_streams_to_a_listening_server(tmp_path: Path) -> None:
    import rerun as rr

    server = rr.RecordingStream("deftrack-test-server")
    url = server.serve_grpc(grpc_port=unused_port())
    try:
        recording = rv.open_recording("deftrack-test", tmp_path / "both.rrd", connect_url=url)
        assert recording.viewer_error is None and recording.viewer_url == url
        rv.log_run(recording, make_run(0.5))
        assert rv.close_recording(recording) == tmp_path / "both.rrd"
        assert recording.viewer_error is None
    finally:
        server.disconnect()
    temporal, _static, _reader = read_back(tmp_path / "both.rrd")
    assert "/world/tcp" in temporal


def test_rerun_is_imported_by_no_other_module() -> None:
    root = Path(rv.__file__).resolve().parents[1]
    importers = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                       if "import rerun" in p.read_text(encoding="utf-8")
                       or "from rerun" in p.read_text(encoding="utf-8"))
    assert importers == ["viz/rerun_view.py"]


def _blueprint(reader: Any) -> tuple[dict[str, dict[str, Any]], str]:
    """The blueprint's entities (path -> component -> first value) and the root container's path."""
    parts: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        entry = parts.setdefault(chunk.entity_path.lstrip("/"), {})
        for name in batch.schema.names:
            if ":" in name:
                entry[name.split(":", 1)[1]] = batch.column(name).to_pylist()[-1]
    root = bytes(parts["viewport"]["root_container"][0])
    import uuid

    return parts, f"container/{uuid.UUID(bytes=root)}"


def test_the_default_blueprint_reads_at_a_glance(written: Any) -> None:
    """Side panels collapsed, the time panel on the time since the start, damping and every Fig. 8
    panel in view (only the raw logged wrench behind a tab, beside the force), titles with units and
    with what the line styles mean."""
    _run, _table, _phases, _counts, path = written
    _temporal, _static, reader = read_back(path)
    parts, root = _blueprint(reader)
    collapsed = 2  # rerun's PanelState: hidden 1, collapsed 2, expanded 3
    assert parts["blueprint_panel"]["state"] == [collapsed] and parts["selection_panel"]["state"] == [collapsed]
    assert parts["time_panel"]["state"] == [collapsed] and parts["time_panel"]["timeline"] == ["time"]

    views = {entry["space_origin"][0]: (key, entry) for key, entry in parts.items() if "space_origin" in entry}
    parent = {child: key for key, entry in parts.items() for child in entry.get("contents") or []}
    tabs = [key for key, entry in parts.items() if entry.get("container_kind") == [1]]  # ContainerKind.Tabs
    assert len(tabs) == 1
    assert [parts[c]["space_origin"][0] for c in parts[tabs[0]]["contents"]] == ["plots/force", "plots/wrench"]
    for origin in ("plots/position", "plots/deformation", "plots/stiffness", "plots/damping", "plots/phase"):
        assert parent[views[origin][0]] not in tabs, origin  # in view, not behind a tab
    names = {origin: entry["display_name"][0] for origin, (_key, entry) in views.items()}
    assert "[mm]" in names["plots/position"] and "from the start" in names["plots/position"]
    assert "[mm]" in names["plots/deformation"]
    assert "dashed: truth" in names["plots/stiffness"] and "dashed: desired" in names["plots/force"]
    # three columns from the root: 3D and phases, then two columns of three panels
    columns = parts[root]["contents"]
    assert parts[root]["container_kind"] == [2] and len(columns) == 3  # ContainerKind.Horizontal
    assert [len(parts[c]["contents"]) for c in columns] == [2, 3, 3]


def test_legends_name_only_the_axes_that_have_data(tmp_path: Path) -> None:
    """A press along z: x and y hold still, x and y of the estimate are NaN -> no legend entry for them;
    the truth is drawn on the estimated axis only."""
    from dataclasses import replace

    run = make_run(4.0, 500.0)
    streams = []
    for stream in run.streams:
        if stream.role in (Role.POSE, Role.CMD_POSE):
            values = stream.values.copy()
            values[:, 0], values[:, 1] = 0.5, 0.1
            stream = replace(stream, values=values)
        streams.append(stream)
    run = run.with_streams(streams)
    table = make_table(run)
    for a in "xy":
        for name in ("stiffness_{}_n_per_m", "stiffness_std_{}_n_per_m", "damping_{}_ns_per_m", "deformation_{}_m",
                     "force_setpoint_{}_n"):
            table[name.format(a)] = np.nan
    path = tmp_path / "press.rrd"
    recording = rv.open_recording("deftrack-test", path)
    rv.log_run(recording, run, table, make_phases(run), rest_position_m=REST, normal=NORMAL)
    rv.close_recording(recording)
    _temporal, static, _reader = read_back(path)

    def legend(entity: str) -> list[str]:
        return static[entity][0].column("SeriesLines:names").flatten().to_pylist()

    assert legend("/plots/stiffness/analysis") == ["z estimate", "z +2σ", "z −2σ"]
    assert legend("/plots/stiffness/truth") == ["z truth"]
    assert legend("/plots/deformation/analysis") == ["z obtained", "z desired"]
    assert legend("/plots/position/measured") == ["z measured"]
    assert legend("/plots/position/commanded") == ["z commanded"]


def test_phase_boundaries_are_vertical_lines_on_every_panel(written: Any) -> None:
    run, _table, phases, _counts, path = written
    temporal, static, _reader = read_back(path)
    inner = [int(p.start_ns) for p in phases if int(p.start_ns) != run.start_ns]
    for panel in ("position", "deformation", "force", "stiffness", "damping"):
        entity = f"/plots/{panel}/phase_boundaries"
        stamps = stamps_ns(temporal[entity]["log_time"])
        np.testing.assert_array_equal(stamps[0::3], inner)  # bottom, top, break at each boundary
        np.testing.assert_array_equal(stamps[1::3] - stamps[0::3], 1)
        heights = scalars(temporal[entity]["Scalars:scalars"], 1)[:, 0]
        assert (heights[0::3] < heights[1::3]).all() and np.isnan(heights[2::3]).all()
        style = static[entity][0]
        assert style.column("SeriesLines:names").flatten().to_pylist() == ["phase boundary"]
