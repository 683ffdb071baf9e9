"""The static Fig. 8 figure and the signals it shares with the Rerun recording."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from test_viz_data import make_phases, make_run, make_table

from deftrack_cli.errors import OutputError
from deftrack_cli.model import Role
from deftrack_cli.viz import PHASE_COLORS, hex_color, lighten, phase_color
from deftrack_cli.viz.plot import check_plot_path, plot_fig8
from deftrack_cli.viz.series import (
    decimation_stride,
    desired_deformation_m,
    fig8_series,
    stream_series,
    table_series,
)


@pytest.fixture(scope="module")
def data() -> tuple[object, object, object]:
    run = make_run(6.0, 500.0)
    return run, make_table(run), make_phases(run)


def test_png_is_written_and_readable(data: tuple[object, object, object], tmp_path: Path) -> None:
    from matplotlib.image import imread

    run, table, phases = data
    path = plot_fig8(run, table, phases, tmp_path / "fig8.png")  # type: ignore[arg-type]
    assert path.stat().st_size > 20_000
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > image.shape[1] > 1000  # four tall stacked panels
    assert image[..., :3].std() > 0.05  # not blank
    assert sorted(os.listdir(tmp_path)) == ["fig8.png"]  # atomic: no temporary left


@pytest.mark.parametrize(("suffix", "magic"), [(".svg", b"<?xml"), (".pdf", b"%PDF")])
def test_vector_formats(data: tuple[object, object, object], tmp_path: Path, suffix: str, magic: bytes) -> None:
    run, table, phases = data
    path = plot_fig8(run, table, phases, tmp_path / f"fig8{suffix}")  # type: ignore[arg-type]
    assert path.read_bytes().startswith(magic)


def test_phase_shading_uses_the_shared_colours(data: tuple[object, object, object], tmp_path: Path) -> None:
    run, table, phases = data
    path = plot_fig8(run, table, phases, tmp_path / "fig8.svg")  # type: ignore[arg-type]
    svg = path.read_text(encoding="utf-8")
    for label in "ABCD":
        assert hex_color(PHASE_COLORS[label]) in svg


def test_refuses_overwrite_and_bad_suffix(data: tuple[object, object, object], tmp_path: Path) -> None:
    run, table, phases = data
    path = tmp_path / "fig8.png"
    path.write_bytes(b"old")
    with pytest.raises(OutputError, match="already exists; pass --force"):
        plot_fig8(run, table, phases, path)  # type: ignore[arg-type]
    assert path.read_bytes() == b"old"
    plot_fig8(run, table, phases, path, force=True)  # type: ignore[arg-type]
    assert path.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(OutputError, match=r"use \.png, \.svg, \.pdf"):
        check_plot_path(tmp_path / "fig8.jpg")
    with pytest.raises(OutputError, match="does not exist"):
        check_plot_path(tmp_path / "nope" / "fig8.png")


def test_plot_without_table_or_phases(tmp_path: Path) -> None:
    run = make_run(1.0, 200.0, truth=False, cmd=False)
    path = plot_fig8(run, None, (), tmp_path / "raw.png")
    assert path.stat().st_size > 10_000


def test_series_fall_back_and_derive(data: tuple[object, object, object]) -> None:
    run, table, _phases = data
    names = {(s.panel, s.name) for s in fig8_series(run, table)}  # type: ignore[arg-type]
    assert ("position", "commanded") in names and ("position", "reference") not in names
    assert ("stiffness", "truth") in names and ("damping", "truth") in names
    no_cmd = make_run(1.0, 200.0, truth=False, cmd=False)
    names = {(s.panel, s.name) for s in fig8_series(no_cmd, make_table(no_cmd))}
    assert ("position", "reference") in names  # x⁰ replayed by the control law instead
    assert ("stiffness", "truth") not in names
    desired = desired_deformation_m(table)
    assert desired is not None
    k = np.asarray(table["stiffness_z_n_per_m"])  # type: ignore[index]
    np.testing.assert_allclose(desired[np.isfinite(k), 2], 0.004)  # f_d / K̂ (eq. 1)
    assert np.isnan(desired[~np.isfinite(k), 2]).all()
    # without a table the logged wrench is the measured force; with one, the analysis' force
    measured = next(s for s in fig8_series(run) if s.name == "measured" and s.panel == "force")  # type: ignore[arg-type]
    np.testing.assert_array_equal(measured.values, run.get(Role.WRENCH).force_n)  # type: ignore[attr-defined]
    measured = next(s for s in fig8_series(run, table) if s.name == "measured" and s.panel == "force")  # type: ignore[arg-type]
    np.testing.assert_array_equal(measured.values[:, 2], table["force_z_n"])  # type: ignore[index]
    sliced = fig8_series(run, table, max_rows=100)  # type: ignore[arg-type]
    assert all(len(s) <= 100 for s in sliced) and {(s.panel, s.name) for s in sliced} == {
        (s.panel, s.name) for s in fig8_series(run, table)}  # type: ignore[arg-type]


def test_fig8_series_is_the_logged_streams_plus_the_table(data: tuple[object, object, object]) -> None:
    run, table, _phases = data
    streams = {(s.panel, s.name) for s in stream_series(run)}  # type: ignore[arg-type]
    tables = {(s.panel, s.name) for s in table_series(table, reference=False)}
    assert streams == {("position", "commanded"), ("position", "measured"), ("wrench", "force"),
                       ("stiffness", "truth"), ("damping", "truth")}
    assert streams.isdisjoint(tables) and ("position", "reference") not in tables
    every = fig8_series(run, table)  # type: ignore[arg-type]
    assert {(s.panel, s.name) for s in every} == streams | tables
    # drawing order: bands, targets, truth, then the actual signal on top
    assert [s.name for s in every if s.panel == "stiffness"] == ["plus_2sigma", "minus_2sigma", "truth", "estimate"]
    assert [s.name for s in every if s.panel == "position"] == ["commanded", "measured"]
    sliced = table_series(table, max_rows=100)
    assert {len(s) for s in sliced} == {100}  # 3000 rows, every 30th
    np.testing.assert_array_equal(sliced[0].t_ns, np.asarray(table["stamp_ns"])[::30])  # type: ignore[index]
    assert table_series(None) == [] and stream_series(make_run(1.0, 100.0, truth=False, cmd=False))[0].name == \
        "measured"


def test_decimation_stride() -> None:
    t_ns = np.arange(10_000, dtype=np.int64) * 1_000_000  # 1 kHz, 10 s
    assert decimation_stride(t_ns, np.inf, 20_000) == 1
    assert decimation_stride(t_ns, np.inf, 1_000) == 10
    assert decimation_stride(t_ns, 30.0, 10**9) == 34
    assert decimation_stride(t_ns[:1], 30.0, 1) == 1


def test_colours() -> None:
    assert phase_color("C") == PHASE_COLORS["C"] and phase_color("?") != PHASE_COLORS["A"]
    assert lighten((0, 0, 0), 1.0) == (255, 255, 255)
    assert hex_color((255, 0, 16)) == "#ff0010"


def test_positions_are_drawn_in_mm_from_the_measured_start() -> None:
    from deftrack_cli.viz.plot import _relative_to_start_mm
    from deftrack_cli.viz.series import Series

    t = np.arange(3, dtype=np.int64)
    measured = Series("position", "measured", t, np.array([[np.nan, 0.5, 0.3], [0.6, 0.5, 0.299], [0.6, 0.5, 0.298]]),
                      "actual")
    commanded = Series("position", "commanded", t, np.full((3, 3), [0.6, 0.5, 0.295]), "target")
    out = {s.name: s.values for s in _relative_to_start_mm([commanded, measured])}
    np.testing.assert_allclose(out["measured"][1:], [[0.0, 0.0, -1.0], [0.0, 0.0, -2.0]], atol=1e-9)
    np.testing.assert_allclose(out["commanded"][0], [0.0, 0.0, -5.0], atol=1e-9)
