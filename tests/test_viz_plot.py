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
    PANELS,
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
    from deftrack_cli.viz.series import Series, for_display

    t = np.arange(3, dtype=np.int64)
    measured = Series("position", "measured", t, np.array([[np.nan, 0.5, 0.3], [0.6, 0.5, 0.299], [0.6, 0.5, 0.298]]),
                      "actual")
    commanded = Series("position", "commanded", t, np.full((3, 3), [0.6, 0.5, 0.295]), "target")
    deformation = Series("deformation", "obtained", t, np.full((3, 3), 0.003), "actual")
    out = {s.name: s.values for s in for_display([commanded, measured, deformation])}
    np.testing.assert_allclose(out["measured"][1:], [[0.0, 0.0, -1.0], [0.0, 0.0, -2.0]], atol=1e-9)
    np.testing.assert_allclose(out["commanded"][0], [0.0, 0.0, -5.0], atol=1e-9)
    np.testing.assert_allclose(out["obtained"], 3.0)  # deformations in mm too
    assert PANELS["position"][1] == "mm" and PANELS["deformation"][1] == "mm"


def test_truth_is_dashed_in_each_axis_colour(tmp_path: Path) -> None:
    import re

    from deftrack_cli.viz import AXIS_COLORS, darken

    run = make_run(4.0, 200.0)
    table = make_table(run)
    table["stiffness_x_n_per_m"] = table["stiffness_z_n_per_m"]  # two estimated axes, two truths
    path = plot_fig8(run, table, make_phases(run), tmp_path / "fig.svg")
    svg = path.read_text(encoding="utf-8")
    dashed = set(re.findall(r'stroke-dasharray: [0-9.,]+; stroke-dashoffset: 0; stroke: (#[0-9a-f]{6})', svg))
    assert hex_color(darken(AXIS_COLORS["z"], 0.35)) in dashed and hex_color(darken(AXIS_COLORS["x"], 0.35)) in dashed
    assert "#262626" not in dashed  # no black truth of unknown axis


def test_desired_deformation_is_the_laws_x_d(data: tuple[object, object, object]) -> None:
    _run, table, _phases = data
    series = {s.name: s for s in table_series(table, law_deformation_m=[0.001, 0.002, 0.003])  # type: ignore[arg-type]
              if s.panel == "deformation"}
    k = np.asarray(table["stiffness_z_n_per_m"])  # type: ignore[index]
    desired = series["desired"].values
    np.testing.assert_allclose(desired[np.isfinite(k), 2], 0.003)  # x_d itself, no f_d / K̂ spikes
    assert np.isnan(desired[~np.isfinite(k), 2]).all()


def test_plot_size_and_fonts(data: tuple[object, object, object], tmp_path: Path) -> None:
    from matplotlib.image import imread

    from deftrack_cli.viz.plot import figure_style

    run, table, phases = data
    path = plot_fig8(run, table, phases, tmp_path / "column.png", size_in=(3.5, 4.5))  # type: ignore[arg-type]
    height, width = imread(path).shape[:2]
    assert (width, height) == (1050, 1350)  # 300 dpi for a paper column
    small, _ = figure_style((3.5, 4.5))
    large, _ = figure_style((9.0, 10.0))
    assert small >= 6.5 and large > small


def test_time_window_draws_only_that_stretch(data: tuple[object, object, object], tmp_path: Path) -> None:
    import re

    run, table, phases = data
    whole = plot_fig8(run, table, phases, tmp_path / "whole.svg")  # type: ignore[arg-type]
    part = plot_fig8(run, table, phases, tmp_path / "part.svg", time_window_s=(2.0, 3.0))  # type: ignore[arg-type]
    ticks = re.findall(r"<!-- (\d+(?:\.\d+)?) -->", part.read_text(encoding="utf-8"))
    assert "2.0" in ticks and "3.0" in ticks and "5" not in ticks, ticks
    assert part.stat().st_size < 0.5 * whole.stat().st_size  # a sixth of the samples
    with pytest.raises(OutputError, match="holds no sample"):
        plot_fig8(run, table, phases, tmp_path / "none.png", time_window_s=(100.0, None))  # type: ignore[arg-type]


@pytest.mark.parametrize(("text", "expected"), [("3.5x2.6", (3.5, 2.6)), ("88.9mmx66.04mm", (3.5, 2.6)),
                                                ("17.78cmx10in", (7.0, 10.0))])
def test_plot_size_option(text: str, expected: tuple[float, float]) -> None:
    from deftrack_cli.viz import parse_plot_size

    assert parse_plot_size(text) == pytest.approx(expected)


@pytest.mark.parametrize(("text", "expected"), [("2:6", (2.0, 6.0)), (":10", (None, 10.0)), ("1500ms:", (1.5, None)),
                                                ("1s:4.5s", (1.0, 4.5))])
def test_time_window_option(text: str, expected: tuple[float | None, float | None]) -> None:
    from deftrack_cli.viz import parse_time_window

    assert parse_time_window(text) == expected


@pytest.mark.parametrize(("option", "text", "said"), [("--plot-size", "9", "WIDTHxHEIGHT"),
                                                      ("--plot-size", "0.1x4", "between 0.5 and 50"),
                                                      ("--time-window", "6:2", "after its start"),
                                                      ("--time-window", "2-6", "START:END")])
def test_figure_options_refuse_bad_values(option: str, text: str, said: str, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from deftrack_cli.cli.app import app

    result = CliRunner().invoke(app, ["view", str(tmp_path / "x.mcap"), "--plot", str(tmp_path / "x.png"), option,
                                      text])
    assert result.exit_code == 2 and said in result.output, result.output
