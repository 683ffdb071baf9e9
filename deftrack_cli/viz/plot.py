"""Static figure laid out like the paper's Fig. 8 (matplotlib, Agg backend, imported lazily).

Four stacked panels sharing the time axis: (1) commanded (dotted) vs measured (solid) TCP
position, (2) desired (dotted) vs obtained (solid) environment deformation, (3) desired
(dotted) vs measured (solid) interaction force, (4) estimated stiffness with its ±2σ band and
the ground truth when the log has it.  Task phases A-D shade the background in the colours the
Rerun recording uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import OutputError
from deftrack_cli.model import Run
from deftrack_cli.viz import AXIS_COLORS, AXIS_NAMES, PhaseLike, hex_color, phase_color
from deftrack_cli.viz.series import PANELS, Series, fig8_series

PLOT_SUFFIXES = (".png", ".svg", ".pdf")
PLOT_PANELS = ("position", "deformation", "force", "stiffness")
MAX_POINTS_PER_LINE = 20_000  # more is invisible at figure resolution and slows the vector formats
FIGURE_SIZE_IN = (9.0, 10.0)
DPI = 150

_LINESTYLE: dict[str, Any] = {"actual": "-", "target": ":", "truth": "--"}
# the other estimators (series of kind "method"), one dash pattern each
_METHOD_LINESTYLE: dict[str, Any] = {"rls": "-.", "window-ls": (0, (1, 1.5)), "hunt-crossley": (0, (6, 2))}


def _linestyle(series: Series) -> Any:
    return _METHOD_LINESTYLE.get(series.name, "-.") if series.kind == "method" else _LINESTYLE[series.kind]


def check_plot_path(path: str | Path, *, force: bool = False) -> Path:
    """Validate a ``--plot`` target before any work: known suffix, folder exists, no overwrite.

    Raises
    ------
    OutputError
        Unknown suffix, missing folder, or the file exists and ``force`` is False.
    """
    path = Path(path)
    if path.suffix.lower() not in PLOT_SUFFIXES:
        raise OutputError(f"{path}: cannot tell the plot format from the extension {path.suffix!r}; "
                          f"use {', '.join(PLOT_SUFFIXES)}")
    if path.exists() and not force:
        raise OutputError(f"{path}: already exists; pass --force to overwrite it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{path}: the folder {parent} does not exist")
    return path


def _time_s(t_ns: Any, start_ns: int) -> Any:
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(start_ns)) * 1e-9


def _shown_axes(mine: Sequence[Series]) -> tuple[bool, bool, bool]:
    """Axes to draw in a panel: where its estimate/actual has data (truth of an axis the observer
    did not estimate, e.g. a zero stiffness along the surface, would only add clutter)."""
    actual = [s for s in mine if s.kind == "actual"] or list(mine)
    x, y, z = (any(np.isfinite(s.values[:, i]).any() for s in actual) for i in range(3))
    return x, y, z


def _draw_series(ax: Any, series: Series, start_ns: int, shown: Sequence[bool] = (True, True, True)) -> None:
    t_s = _time_s(series.t_ns, start_ns)  # already decimated by fig8_series(max_rows=...)
    values = series.values
    for i, axis in enumerate(AXIS_NAMES):
        column = values[:, i]
        if not shown[i] or not np.isfinite(column).any():
            continue
        color = hex_color(AXIS_COLORS[axis])
        label = f"{axis} {series.name}"
        if series.kind == "truth":
            ax.plot(t_s, column, linestyle="--", color="0.15", linewidth=1.0, label=label)
        else:
            ax.plot(t_s, column, linestyle=_linestyle(series), color=color,
                    linewidth=1.4 if series.kind == "actual" else 1.2, label=label)


def _draw_band(ax: Any, upper: Series, lower: Series, start_ns: int) -> None:
    t_s = _time_s(upper.t_ns, start_ns)
    for i, axis in enumerate(AXIS_NAMES):
        hi, lo = upper.values[:, i], lower.values[:, i]
        if np.isfinite(hi).any():
            ax.fill_between(t_s, lo, hi, color=hex_color(AXIS_COLORS[axis]), alpha=0.18, linewidth=0,
                            label=f"{axis} ±2σ")


def _shade_phases(strip: Any, axes: Sequence[Any], phases: Sequence[PhaseLike], start_ns: int,
                  end_of_log_ns: int) -> None:
    """Light phase shading on every panel and a labelled colour bar on the strip above them."""
    for p in phases:
        end_ns = end_of_log_ns if p.end_ns is None else int(p.end_ns)  # open interval: to the end
        t0, t1 = (int(p.start_ns) - start_ns) * 1e-9, (end_ns - start_ns) * 1e-9
        color = hex_color(phase_color(str(p.phase)))
        for ax in axes:
            ax.axvspan(t0, t1, color=color, alpha=0.13, linewidth=0, zorder=0)
        strip.axvspan(t0, t1, color=color, alpha=0.85, linewidth=0)
        strip.text((t0 + t1) / 2, 0.5, str(p.phase), transform=strip.get_xaxis_transform(), ha="center",
                   va="center", fontsize=9, fontweight="bold", color="white", clip_on=True)


def _limit_to_lines(ax: Any, lines: Sequence[Series], shown: Sequence[bool]) -> None:
    """y range from the lines, not the ±2σ band: the filter's initial uncertainty is huge."""
    parts = [s.values[:, [i for i in range(3) if shown[i]]].ravel() for s in lines]
    values = np.concatenate(parts) if parts else np.zeros(0)
    values = values[np.isfinite(values)]
    if len(values) < 2:
        return
    lo, hi = np.percentile(values, [0.5, 99.5])
    pad = 0.15 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
    ax.set_ylim(lo - pad, hi + pad)


def _relative_to_start_mm(mine: Sequence[Series]) -> list[Series]:
    """Positions as mm from the measured start, per axis: in metres in the base frame, an arm half a
    metre out flattens the millimetres of a press into a straight line."""
    from dataclasses import replace

    source = next((s for s in mine if s.name == "measured"), mine[0] if mine else None)
    if source is None:
        return []
    origin = np.full(3, np.nan)
    for i in range(3):
        finite = np.flatnonzero(np.isfinite(source.values[:, i]))
        if len(finite):
            origin[i] = source.values[finite[0], i]
    return [replace(s, values=(s.values - origin) * 1e3) for s in mine]


def _legend(ax: Any, mine: Sequence[Series]) -> None:
    """Colour = axis, line style = role: one entry each instead of one per line."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = []
    for axis, shown in zip(AXIS_NAMES, _shown_axes(mine), strict=True):
        if shown:
            handles.append(Line2D([], [], color=hex_color(AXIS_COLORS[axis]), linewidth=1.4, label=axis))
    for s in mine:
        if s.kind == "band":
            if s.name == "plus_2sigma":
                handles.append(Patch(color="0.6", alpha=0.35, label="±2σ"))
        elif s.kind == "truth":
            handles.append(Line2D([], [], color="0.15", linestyle="--", linewidth=1.0, label="truth"))
        else:
            handles.append(Line2D([], [], color="0.3", linestyle=_linestyle(s), linewidth=1.2, label=s.name))
    ax.legend(handles=handles, fontsize=7, ncols=len(handles), loc="upper right", framealpha=0.75,
              handlelength=1.8, columnspacing=1.0)


def plot_fig8(run: Run, table: Any | None, phases: Sequence[PhaseLike], path: str | Path, *,
              force: bool = False, title: str | None = None) -> Path:
    """Draw the four Fig. 8 panels and write them to ``path`` (.png, .svg or .pdf) atomically.

    Parameters
    ----------
    run : Run
        POSE, CMD_POSE, WRENCH and TRUTH_STIFFNESS are drawn when present.
    table : pandas.DataFrame or None
        Per-pose-sample analysis table (``stamp_ns`` and the ``*_{x,y,z}_*`` columns).
    phases : sequence of PhaseLike
        Intervals shading the background.
    path : path
        Output file; its suffix chooses the format.
    force : bool
        Overwrite an existing file.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        Bad suffix, missing folder, existing file without ``force``.
    """
    from deftrack_cli.io.atomic import atomic_output

    path = check_plot_path(path, force=force)
    from matplotlib.figure import Figure  # rendered by the Agg canvas: no pyplot, no GUI backend

    start_ns = run.start_ns
    series = fig8_series(run, table, max_rows=MAX_POINTS_PER_LINE)
    by_panel: dict[str, list[Series]] = {p: [s for s in series if s.panel == p] for p in PLOT_PANELS}

    # Figure() directly (not pyplot): no global state, nothing left open, safe in threads.
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
    strip, *axes = fig.subplots(len(PLOT_PANELS) + 1, 1, sharex=True,
                                gridspec_kw={"height_ratios": [0.12] + [1.0] * len(PLOT_PANELS)})
    strip.set_yticks([])
    strip.set_ylabel("phase", rotation=0, ha="right", va="center", fontsize=8)
    for ax, panel in zip(axes, PLOT_PANELS, strict=True):
        mine = by_panel[panel]
        name, unit = PANELS[panel]
        if panel == "position":
            mine, name, unit = _relative_to_start_mm(mine), f"{name} (from the start)", "mm"
        bands = {s.name: s for s in mine if s.kind == "band"}
        if "plus_2sigma" in bands and "minus_2sigma" in bands:
            _draw_band(ax, bands["plus_2sigma"], bands["minus_2sigma"], start_ns)
        for s in mine:
            if s.kind != "band":
                _draw_series(ax, s, start_ns, _shown_axes(mine))
        if bands:
            _limit_to_lines(ax, [s for s in mine if s.kind != "band"], _shown_axes(mine))
        ax.set_ylabel(f"{panel} [{unit}]")
        ax.set_title(name, fontsize=9, loc="left")
        ax.grid(True, linewidth=0.4, alpha=0.5)
        if ax.lines or ax.collections:
            _legend(ax, mine)
        else:
            ax.text(0.5, 0.5, "not in this log / not estimated", transform=ax.transAxes, ha="center",
                    va="center", color="0.5", fontsize=9)
    _shade_phases(strip, axes, phases, start_ns, run.end_ns)
    if not phases:
        strip.set_visible(False)
    axes[-1].set_xlabel("time since start [s]")
    fig.suptitle(title or f"{Path(run.source).name}: deformation tracking (cf. paper Fig. 8)", fontsize=11)

    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format=path.suffix.lower().lstrip("."))
    return path
