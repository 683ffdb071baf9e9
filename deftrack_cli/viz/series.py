"""The signals of the paper's Fig. 8, gathered once from a run and its analysis table.

Both the Rerun recording and the matplotlib figure draw these, so that they always show the
same thing.  Pure numpy; pandas is only touched through the table's columns.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from deftrack_cli.model import FloatArray, IntArray, Role, Run
from deftrack_cli.viz import AXIS_NAMES

Panel = Literal["position", "deformation", "force", "stiffness", "damping"]
Kind = Literal["actual", "target", "band", "truth", "method"]

# the other estimators of ``estimate --method / --compare`` (deftrack_cli.methods): name -> column prefix
METHOD_COLUMNS: dict[str, str] = {"rls": "rls", "window-ls": "window_ls", "hunt-crossley": "hc"}

# Panel -> (title, unit as drawn, see :func:`for_display`); the first four are the four panels of Fig. 8.
PANELS: dict[str, tuple[str, str]] = {
    "position": ("TCP position from the start: commanded vs measured", "mm"),
    "deformation": ("Environment deformation: desired vs obtained", "mm"),
    "force": ("Interaction force: desired vs measured", "N"),
    "stiffness": ("Estimated environment stiffness", "N/m"),
    "damping": ("Estimated environment damping", "N·s/m"),
    "wrench": ("Logged force, base frame", "N"),
}


@dataclass(frozen=True, eq=False)
class Series:
    """One three-axis signal of a panel.

    Parameters
    ----------
    panel : str
        Key of :data:`PANELS`.
    name : str
        ``measured``, ``commanded``, ``reference``, ``desired``, ``obtained``, ``estimate``,
        ``plus_2sigma``, ``minus_2sigma`` or ``truth``; for ``method`` series the estimator
        (``rls``, ``window-ls``, ``hunt-crossley``).
    t_ns : (N,) int64
        Stamps, ns since the epoch (the run's clock).
    values : (N, 3) float64
        x, y, z in SI units (m, N, N/m, N·s/m; :func:`for_display` turns lengths into the mm of
        :data:`PANELS`); NaN where not estimated.
    kind : str
        ``actual`` (solid), ``target`` (commanded / desired: dotted or light), ``band``
        (±2σ), ``truth`` (ground truth of simulated runs) or ``method`` (another estimator's
        estimate beside the EKF's).
    """

    panel: str
    name: str
    t_ns: IntArray
    values: FloatArray
    kind: Kind

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _table_block(table: Any, pattern: str, stride: int = 1) -> FloatArray | None:
    """(N, 3) block of table columns ``pattern.format(a)`` for a in x, y, z, every ``stride``-th row;
    None if absent or all NaN."""
    if table is None:
        return None
    names = [pattern.format(a) for a in AXIS_NAMES]
    if not all(n in table.columns for n in names):
        return None
    block = np.empty((-(-len(table) // stride), 3))
    for i, n in enumerate(names):  # column views sliced before copying: no copy of the whole table
        block[:, i] = np.asarray(table[n], dtype=np.float64)[::stride]
    if block.size == 0 or not np.isfinite(block).any():
        return None
    out: FloatArray = block
    return out


def _partial_block(table: Any, pattern: str, stride: int = 1) -> FloatArray | None:
    """As :func:`_table_block` for columns present for some axes only (NaN for the others)."""
    names = [pattern.format(a) for a in AXIS_NAMES]
    if table is None or not any(n in table.columns for n in names):
        return None
    block = np.full((-(-len(table) // stride), 3), np.nan)
    for i, n in enumerate(names):
        if n in table.columns:
            block[:, i] = np.asarray(table[n], dtype=np.float64)[::stride]
    return block if np.isfinite(block).any() else None


def _columns(values: FloatArray, index: list[int]) -> FloatArray:
    """C-contiguous copy of some columns of ``values`` (a slice when they are consecutive)."""
    if index == list(range(index[0], index[0] + len(index))):
        out: FloatArray = np.ascontiguousarray(values[:, index[0]:index[0] + len(index)])
        return out
    return np.take(values, index, axis=1)


def desired_deformation_m(table: Any, stride: int = 1, law_m: Any = None) -> FloatArray | None:
    """(N, 3) desired deformation Δx_d of the table (every ``stride``-th row), m; NaN where undefined.

    ``law_m`` (3,): the x_d the control law was replayed with, drawn where the law runs (where the
    stiffness is estimated).  Without it, ``deformation_desired_{a}_m`` when the table has it, else
    recovered from eq. (1), f_d = K̂_e Δx_d, as ``force_setpoint / stiffness`` (which spikes where
    the set-point, held between control ticks, meets a new estimate).
    """
    stiffness = _table_block(table, "stiffness_{}_n_per_m", stride)
    if law_m is not None:
        if stiffness is None:
            return None
        law = np.asarray(law_m, dtype=np.float64).reshape(3)
        out: FloatArray = np.where(np.isfinite(stiffness), law, np.nan)
        return out
    given = _table_block(table, "deformation_desired_{}_m", stride)
    if given is not None:
        return given
    force_d = _table_block(table, "force_setpoint_{}_n", stride)
    if force_d is None or stiffness is None:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(np.abs(stiffness) > 1e-9, force_d / stiffness, np.nan)
    return out if np.isfinite(out).any() else None


_KIND_ORDER: dict[str, int] = {"band": 0, "target": 1, "truth": 2, "method": 3, "actual": 4}


def _stride(n: int, max_rows: int | None) -> int:
    return 1 if max_rows is None else max(1, -(-n // max_rows))


def _from_stream(run: Run, role: Role, panel: str, name: str, columns: tuple[str, ...], kind: Kind,
                 max_rows: int | None) -> Series | None:
    stream = run.get(role)
    if stream is None or not len(stream):
        return None
    k = _stride(len(stream), max_rows)
    index = [stream.columns.index(c) for c in columns]
    return Series(panel, name, stream.t_ns[::k], _columns(stream.values[::k], index), kind)


def stream_series(run: Run, *, max_rows: int | None = None, truth: bool = True) -> list[Series]:
    """The signals of Fig. 8 that the log itself carries (no analysis needed).

    Parameters
    ----------
    run : Run
        CMD_POSE (position/commanded), POSE (position/measured), WRENCH (wrench/force, the raw
        logged force in the base frame), TRUTH_STIFFNESS and TRUTH_DAMPING (``*/truth``; not for a
        simulated Hunt-Crossley contact, whose truth is k and λ, metadata ``deftrack.contact_model``).
    max_rows : int or None
        Keep every k-th sample of a stream longer than this; None keeps every sample.
    truth : bool
        Include the ground truth (False: only the measured and commanded streams).

    Returns
    -------
    list of Series
        Panel by panel, targets before actuals.
    """
    wanted: list[tuple[Role, str, str, tuple[str, ...], Kind]] = [
        (Role.CMD_POSE, "position", "commanded", ("x", "y", "z"), "target"),
        (Role.POSE, "position", "measured", ("x", "y", "z"), "actual"),
        (Role.WRENCH, "wrench", "force", ("fx", "fy", "fz"), "actual")]
    # a simulated Hunt-Crossley body: its truth is k [N/mⁿ] and λ, not a stiffness in N/m to draw beside K̂
    if truth and run.metadata.get("deftrack.contact_model") != "hunt-crossley":
        wanted += [(Role.TRUTH_STIFFNESS, "stiffness", "truth", AXIS_NAMES, "truth"),
                   (Role.TRUTH_DAMPING, "damping", "truth", AXIS_NAMES, "truth")]
    out = [_from_stream(run, role, panel, name, columns, kind, max_rows) for role, panel, name, columns, kind in wanted]
    return [s for s in out if s is not None]


def logged_force_series(run: Run, *, max_rows: int | None = None) -> Series | None:
    """force/measured from the logged wrench (base frame), for when there is no analysis table."""
    return _from_stream(run, Role.WRENCH, "force", "measured", ("fx", "fy", "fz"), "actual", max_rows)


def table_series(table: Any | None, *, max_rows: int | None = None, reference: bool = True,
                 law_deformation_m: Any = None) -> list[Series]:
    """The signals of Fig. 8 that the analysis table provides, all at the table's stamps.

    Parameters
    ----------
    table : pandas.DataFrame or None
        Per-pose-sample analysis table (``stamp_ns`` plus the ``*_{x,y,z}_*`` columns of
        ``deftrack_cli.analysis``); missing columns just leave their series out.
    max_rows : int or None
        Keep every k-th row of a longer table (sliced before any column is copied).
    reference : bool
        Include position/reference, the x⁰ replayed by eq. (2) (wanted when the log has no
        commanded pose).
    law_deformation_m : (3,) or None
        The x_d of the replayed law (``summary["control"]["desired_deformation_m"]``): the
        desired deformation drawn where the law runs (see :func:`desired_deformation_m`).

    Returns
    -------
    list of Series
        Panel by panel, bands and targets before actuals; empty without a table.
    """
    if table is None or "stamp_ns" not in table.columns or not len(table):
        return []
    k = _stride(len(table), max_rows)
    table_t: IntArray = np.ascontiguousarray(np.asarray(table["stamp_ns"], dtype=np.int64)[::k])
    out: list[Series] = []

    def add(panel: str, name: str, pattern: str, kind: Kind) -> None:
        block = _table_block(table, pattern, k)
        if block is not None:
            out.append(Series(panel, name, table_t, block, kind))

    if reference:
        add("position", "reference", "ref_pose_{}_m", "target")
    desired = desired_deformation_m(table, k, law_deformation_m)
    if desired is not None:
        out.append(Series("deformation", "desired", table_t, desired, "target"))
    add("deformation", "obtained", "deformation_{}_m", "actual")
    # Desired and measured force in the analysis' convention (on the environment, positive into
    # it, bias removed); the raw logged wrench keeps its own panel since its sign may differ.
    add("force", "desired", "force_setpoint_{}_n", "target")
    add("force", "measured", "force_{}_n", "actual")
    stiffness = _table_block(table, "stiffness_{}_n_per_m", k)
    std = _table_block(table, "stiffness_std_{}_n_per_m", k)
    if stiffness is not None and std is not None:
        out.append(Series("stiffness", "plus_2sigma", table_t, stiffness + 2.0 * std, "band"))
        out.append(Series("stiffness", "minus_2sigma", table_t, stiffness - 2.0 * std, "band"))
    if stiffness is not None:
        out.append(Series("stiffness", "estimate", table_t, stiffness, "actual"))
    add("damping", "estimate", "damping_{}_ns_per_m", "actual")
    for method, prefix in METHOD_COLUMNS.items():
        for panel, pattern in (("stiffness", "_stiffness_{}_n_per_m"), ("damping", "_damping_{}_ns_per_m")):
            block = _partial_block(table, prefix + pattern, k)
            if block is not None:
                out.append(Series(panel, method, table_t, block, "method"))
    return out


def fig8_series(run: Run, table: Any | None = None, *, max_rows: int | None = None,
                law_deformation_m: Any = None) -> list[Series]:
    """Every signal of Fig. 8 (plus damping) that the run and the table provide.

    :func:`stream_series` and :func:`table_series` together; position/reference only when the
    log has no commanded pose, and the logged wrench stands in for the measured force when the
    table has none.

    Parameters
    ----------
    run : Run
        POSE, CMD_POSE, WRENCH, TRUTH_STIFFNESS and TRUTH_DAMPING are used when present.
    table : pandas.DataFrame or None
        Per-pose-sample analysis table.
    max_rows : int or None
        Keep every k-th sample of a source longer than this (k = ceil(N / max_rows)); slicing
        happens before any column is copied, so long runs stay cheap.  None keeps every sample.
    law_deformation_m : (3,) or None
        The replayed law's x_d (see :func:`table_series`).

    Returns
    -------
    list of Series
        Panel by panel (order of :data:`PANELS`), targets before actuals so that actuals are
        drawn on top.
    """
    out = stream_series(run, max_rows=max_rows)
    has_cmd = any(s.panel == "position" and s.name == "commanded" for s in out)
    out += table_series(table, max_rows=max_rows, reference=not has_cmd, law_deformation_m=law_deformation_m)
    if not any(s.panel == "force" and s.name == "measured" for s in out):
        fallback = logged_force_series(run, max_rows=max_rows)
        if fallback is not None:
            out.append(fallback)
    panels = list(PANELS)
    return sorted(out, key=lambda s: (panels.index(s.panel), _KIND_ORDER[s.kind]))


def decimation_stride(t_ns: IntArray, max_rate_hz: float, max_rows: int) -> int:
    """Keep-every-k stride so that a series stays under ``max_rate_hz`` and ``max_rows``.

    Parameters
    ----------
    t_ns : (N,) int64
        Strictly increasing stamps.
    max_rate_hz : float
        Highest mean sample rate kept.
    max_rows : int
        Highest number of rows kept.
    """
    n = int(t_ns.shape[0])
    if n < 2:
        return 1
    duration_s = float(t_ns[-1] - t_ns[0]) * 1e-9
    rate_hz = (n - 1) / duration_s if duration_s > 0 else math.inf
    by_rate = math.ceil(rate_hz / max_rate_hz) if math.isfinite(rate_hz) else n
    by_rows = math.ceil(n / max_rows)
    return max(1, by_rate, by_rows)


def for_display(series: Sequence[Series], origin_m: Any = None) -> list[Series]:
    """The series in the units of :data:`PANELS`: positions as mm from the measured start, per axis (an
    arm half a metre out in metres flattens the millimetres of a press into a straight line; the
    commanded pose keeps its offset from the measured start), deformations in mm; the rest as it is.

    ``origin_m`` (3,): the measured start position [m] when the measured series is not among ``series``.
    """
    position = [s for s in series if s.panel == "position"]
    source = next((s for s in position if s.name == "measured"), position[0] if position else None)
    if origin_m is not None:
        origin = np.asarray(origin_m, dtype=np.float64).reshape(3)
    else:
        origin = first_values(source.values) if source is not None else np.full(3, np.nan)
    out = []
    for s in series:
        if s.panel == "position":
            s = replace(s, values=(s.values - origin) * 1e3)
        elif s.panel == "deformation":
            s = replace(s, values=s.values * 1e3)
        out.append(s)
    return out


def first_values(values: FloatArray) -> FloatArray:
    """(3,) the first finite value of each column of ``values`` (N, 3); NaN for a column with none."""
    out = np.full(3, np.nan)
    for i in range(3):
        finite = np.flatnonzero(np.isfinite(values[:, i]))
        if len(finite):
            out[i] = values[finite[0], i]
    return out


def moving_axes(series: Sequence[Series], *, min_travel: float = 2.0,
                min_share: float = 0.1) -> tuple[bool, bool, bool]:
    """Axes along which any of ``series`` travels at least ``min_travel`` (in their unit, mm for
    positions) and at least ``min_share`` of the longest travel: a press along z leaves x and y
    flat, and their lines at 0 only take the legend's room."""
    travel = np.zeros(3)
    for s in series:
        for i in range(3):
            column = s.values[:, i]
            finite = column[np.isfinite(column)]
            if len(finite):
                travel[i] = max(travel[i], float(finite.max() - finite.min()))
    longest = float(travel.max())
    x, y, z = (bool(t >= min_travel and t >= min_share * longest) for t in travel)
    return x, y, z


def only_axes(series: Series, shown: Sequence[bool]) -> Series:
    """``series`` with the axes not ``shown`` set to NaN (left out of a drawing)."""
    if all(shown):
        return series
    values = series.values.copy()
    values[:, [i for i in range(3) if not shown[i]]] = np.nan
    return replace(series, values=values)
