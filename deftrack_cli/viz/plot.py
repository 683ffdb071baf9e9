"""Static figure laid out like the paper's Fig. 8 (matplotlib, Agg backend, imported lazily).

Four stacked panels sharing the time axis: (1) commanded (dotted) vs measured (solid) TCP
position in mm from the start, (2) desired (dotted, the control law's x_d) vs obtained (solid)
environment deformation in mm, (3) desired (dotted) vs measured (solid) interaction force, (4)
estimated stiffness with its ±2σ band and the ground truth (dashed) when the log has it.  Colour
is the axis (x red, y green, z blue) in every panel.  Task phases A-D shade the background in the
colours the Rerun recording uses.  ``size_in`` and ``time_window_s`` (``--plot-size``,
``--time-window``) give a figure for a paper column of the seconds that matter.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import OutputError
from deftrack_cli.model import Run
from deftrack_cli.viz import AXIS_COLORS, AXIS_NAMES, PhaseLike, darken, hex_color, phase_color
from deftrack_cli.viz.series import PANELS, Series, fig8_series, for_display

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


def _draw_series(ax: Any, series: Series, start_ns: int, shown: Sequence[bool] = (True, True, True),
                 width: float = 1.0) -> None:
    """One line per axis in the axis' colour; the line style says the role (solid measured, dotted
    desired/commanded, dashed truth, in a darker shade so that it stands out from the estimate)."""
    t_s = _time_s(series.t_ns, start_ns)  # already decimated by fig8_series(max_rows=...)
    for i, axis in enumerate(AXIS_NAMES):
        column = series.values[:, i]
        if not shown[i] or not np.isfinite(column).any():
            continue
        color = AXIS_COLORS[axis]
        widths = {"actual": 1.3, "target": 1.3, "truth": 1.1, "method": 1.0}
        ax.plot(t_s, column, color=hex_color(darken(color, 0.35) if series.kind in ("truth", "method") else color),
                linestyle=_linestyle(series), linewidth=widths[series.kind] * width, label=f"{axis} {series.name}")
        if series.kind == "actual":
            _mark_ends(ax, t_s, column, hex_color(color))


def _mark_ends(ax: Any, t_s: Any, column: Any, color: str) -> None:
    """A small dot where an estimated stretch stops before the end (contact lost, another axis taken up):
    a line that simply ends reads like a drawing error."""
    finite = np.isfinite(column)
    stops = np.flatnonzero(finite[:-1] & ~finite[1:])
    if len(stops):
        ax.plot(t_s[stops], column[stops], linestyle="none", marker="o", markersize=2.5, color=color)


def _draw_band(ax: Any, upper: Series, lower: Series, start_ns: int, shown: Sequence[bool]) -> None:
    """±2σ per axis: a light fill with a thin edge in the axis colour (overlapping fills of several axes
    stay readable: each is faint and outlined)."""
    t_s = _time_s(upper.t_ns, start_ns)
    for i, axis in enumerate(AXIS_NAMES):
        hi, lo = upper.values[:, i], lower.values[:, i]
        if shown[i] and np.isfinite(hi).any():
            color = hex_color(AXIS_COLORS[axis])
            ax.fill_between(t_s, lo, hi, color=color, alpha=0.10, linewidth=0, label=f"{axis} ±2σ")
            for edge in (hi, lo):
                ax.plot(t_s, edge, color=color, alpha=0.35, linewidth=0.5)


def _shade_phases(strip: Any, axes: Sequence[Any], phases: Sequence[PhaseLike], start_ns: int,
                  end_of_log_ns: int, fontsize: float, span_s: float) -> None:
    """Light phase shading on every panel and a labelled colour bar on the strip above them (``span_s``:
    the drawn time span)."""
    for p in phases:
        end_ns = end_of_log_ns if p.end_ns is None else int(p.end_ns)  # open interval: to the end
        t0, t1 = (int(p.start_ns) - start_ns) * 1e-9, (end_ns - start_ns) * 1e-9
        color = hex_color(phase_color(str(p.phase)))
        for ax in axes:
            ax.axvspan(t0, t1, color=color, alpha=0.13, linewidth=0, zorder=0)
        strip.axvspan(t0, t1, color=color, alpha=0.85, linewidth=0)
        if t1 - t0 >= 0.03 * span_s:  # a label wider than its interval would run into the next one
            strip.text((t0 + t1) / 2, 0.5, str(p.phase), transform=strip.get_xaxis_transform(), ha="center",
                       va="center", fontsize=fontsize, fontweight="bold", color="white", clip_on=True)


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


def _within(series: Sequence[Series], start_ns: int, window_s: tuple[float | None, float | None] | None
            ) -> list[Series]:
    """The samples of each series inside the time window (the y ranges then fit what is drawn)."""
    if window_s is None:
        return list(series)
    from dataclasses import replace

    lo = -np.inf if window_s[0] is None else window_s[0]
    hi = np.inf if window_s[1] is None else window_s[1]
    out = []
    for s in series:
        t_s = _time_s(s.t_ns, start_ns)
        keep = slice(int(np.searchsorted(t_s, lo, side="left")), int(np.searchsorted(t_s, hi, side="right")))
        out.append(replace(s, t_ns=s.t_ns[keep], values=s.values[keep]))
    return out


def _legend(ax: Any, mine: Sequence[Series], fontsize: float) -> None:
    """Line style = role, one entry each, only for what is drawn (colour = axis: the figure's own legend)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    shown_axes = _shown_axes(mine)
    handles: list[Any] = []
    for s in mine:
        if not any(np.isfinite(s.values[:, i]).any() for i in range(3) if shown_axes[i]):
            continue  # nothing of it drawn in this window
        if s.kind == "band":
            if s.name == "plus_2sigma":
                handles.append(Patch(facecolor="0.85", edgecolor="0.5", linewidth=0.5, label="±2σ"))
        else:
            handles.append(Line2D([], [], color="0.3", linestyle=_linestyle(s), linewidth=1.2, label=s.name))
    if handles:
        ax.legend(handles=handles, fontsize=fontsize, loc="best", framealpha=0.8, handlelength=1.8)


def _axis_legend(fig: Any, series: Sequence[Series], fontsize: float) -> None:
    """One key for the colours of the axes, at the top right of the figure, for the axes drawn."""
    from matplotlib.lines import Line2D

    drawn = [axis for i, axis in enumerate(AXIS_NAMES)
             if any(s.kind == "actual" and np.isfinite(s.values[:, i]).any() for s in series)]
    if drawn:
        fig.legend(handles=[Line2D([], [], color=hex_color(AXIS_COLORS[a]), linewidth=1.6, label=a) for a in drawn],
                   loc="upper right", ncols=len(drawn), fontsize=fontsize, frameon=False, handlelength=1.5)


def figure_style(size_in: tuple[float, float]) -> tuple[float, int]:
    """Base font size [pt] and resolution [dpi] for a figure of ``size_in`` inches: fonts that stay
    readable in a paper column (3.5 in wide: 6.5 pt) and at full width (9 in: 9 pt)."""
    width, height = size_in
    fontsize = float(np.clip(5.0 + 0.45 * min(width, 1.1 * height), 6.5, 10.0))
    return fontsize, 300 if width < 5.0 else DPI


def plot_fig8(run: Run, table: Any | None, phases: Sequence[PhaseLike], path: str | Path, *,
              force: bool = False, title: str | None = None, size_in: tuple[float, float] | None = None,
              time_window_s: tuple[float | None, float | None] | None = None,
              law_deformation_m: Any = None) -> Path:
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
    size_in : (width, height) in inches, or None for FIGURE_SIZE_IN; fonts follow the size
    time_window_s : (start, end) s since the run's start (either None: open), or None for all
    law_deformation_m : (3,) x_d of the replayed control law: the desired deformation drawn

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        Bad suffix, missing folder, existing file without ``force``, a window with nothing in it.
    """
    from deftrack_cli.io.atomic import atomic_output

    path = check_plot_path(path, force=force)
    from matplotlib.figure import Figure  # rendered by the Agg canvas: no pyplot, no GUI backend

    start_ns = run.start_ns
    size = size_in or FIGURE_SIZE_IN
    fontsize, dpi = figure_style(size)
    series = for_display(fig8_series(run, table, max_rows=MAX_POINTS_PER_LINE, law_deformation_m=law_deformation_m))
    series = _within(series, start_ns, time_window_s)
    if time_window_s is not None and not any(len(s) for s in series):
        duration = (run.end_ns - start_ns) * 1e-9
        raise OutputError(f"--time-window {_window_text(time_window_s)} holds no sample; the run lasts "
                          f"{duration:.3f} s")
    by_panel: dict[str, list[Series]] = {p: [s for s in series if s.panel == p] for p in PLOT_PANELS}

    # Figure() directly (not pyplot): no global state, nothing left open, safe in threads.
    from matplotlib import rc_context

    with rc_context({"font.size": fontsize, "axes.titlesize": fontsize, "axes.labelsize": fontsize,
                     "xtick.labelsize": fontsize * 0.9, "ytick.labelsize": fontsize * 0.9}):
        fig = Figure(figsize=size, dpi=dpi, layout="constrained")
        strip, *axes = fig.subplots(len(PLOT_PANELS) + 1, 1, sharex=True,
                                    gridspec_kw={"height_ratios": [0.12] + [1.0] * len(PLOT_PANELS)})
        strip.set_yticks([])
        strip.set_ylabel("phase", rotation=0, ha="right", va="center")
        for ax, panel in zip(axes, PLOT_PANELS, strict=True):
            mine = by_panel[panel]
            name, unit = PANELS[panel]
            shown = _shown_axes(mine)
            bands = {s.name: s for s in mine if s.kind == "band"}
            if "plus_2sigma" in bands and "minus_2sigma" in bands:
                _draw_band(ax, bands["plus_2sigma"], bands["minus_2sigma"], start_ns, shown)
            for s in mine:
                if s.kind != "band":
                    _draw_series(ax, s, start_ns, shown, width=fontsize / 9.0)
            if bands:
                _limit_to_lines(ax, [s for s in mine if s.kind != "band"], shown)
            ax.set_ylabel(f"{panel} [{unit}]")
            ax.set_title(name, loc="left")
            ax.grid(True, linewidth=0.4, alpha=0.5)
            if ax.lines or ax.collections:
                _legend(ax, mine, fontsize * 0.8)
            else:
                ax.text(0.5, 0.5, "not in this log / not estimated", transform=ax.transAxes, ha="center",
                        va="center", color="0.5")
        duration_s = (run.end_ns - start_ns) * 1e-9
        lo, hi = time_window_s if time_window_s is not None else (None, None)
        span_s = (duration_s if hi is None else hi) - (0.0 if lo is None else lo)
        _shade_phases(strip, axes, phases, start_ns, run.end_ns, fontsize, span_s)
        if not phases:
            strip.set_visible(False)
        if time_window_s is not None:
            axes[-1].set_xlim(left=lo, right=hi)
        axes[-1].set_xlabel("time since start [s]")
        # a narrow figure (a paper column) keeps the file name only: the colour key shares the line
        default_title = Path(run.source).name + ("" if size[0] < 6.0 else ": deformation tracking (cf. paper Fig. 8)")
        fig.suptitle(title or default_title, fontsize=fontsize * 1.15, x=0.02, ha="left")
        _axis_legend(fig, series, fontsize)

        with atomic_output(path, force=force) as tmp:
            fig.savefig(tmp, format=path.suffix.lower().lstrip("."))
    return path


def _window_text(window_s: tuple[float | None, float | None]) -> str:
    lo, hi = window_s
    return f"{'' if lo is None else f'{lo:g}'}:{'' if hi is None else f'{hi:g}'}"
