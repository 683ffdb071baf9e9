"""The signals of the paper's Fig. 8, gathered once from a run and its analysis table.

Both the Rerun recording and the matplotlib figure draw these, so that they always show the
same thing.  Pure numpy; pandas is only touched through the table's columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from deftrack_cli.model import FloatArray, IntArray, Role, Run
from deftrack_cli.viz import AXIS_NAMES

Panel = Literal["position", "deformation", "force", "stiffness", "damping"]
Kind = Literal["actual", "target", "band", "truth"]

# Panel -> (title, unit); the first four are the four panels of Fig. 8.
PANELS: dict[str, tuple[str, str]] = {
    "position": ("TCP position: commanded vs measured", "m"),
    "deformation": ("Environment deformation: desired vs obtained", "m"),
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
        ``plus_2sigma``, ``minus_2sigma`` or ``truth``.
    t_ns : (N,) int64
        Stamps, ns since the epoch (the run's clock).
    values : (N, 3) float64
        x, y, z in the panel's unit; NaN where not estimated.
    kind : str
        ``actual`` (solid), ``target`` (commanded / desired: dotted or light), ``band``
        (±2σ) or ``truth`` (ground truth of simulated runs).
    """

    panel: str
    name: str
    t_ns: IntArray
    values: FloatArray
    kind: Kind

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _table_block(table: Any, pattern: str) -> FloatArray | None:
    """(N, 3) block of table columns ``pattern.format(a)`` for a in x, y, z; None if absent or all NaN."""
    if table is None:
        return None
    names = [pattern.format(a) for a in AXIS_NAMES]
    if not all(n in table.columns for n in names):
        return None
    block = np.column_stack([np.asarray(table[n], dtype=np.float64) for n in names])
    if block.size == 0 or not np.isfinite(block).any():
        return None
    out: FloatArray = block
    return out


def desired_deformation_m(table: Any) -> FloatArray | None:
    """(N, 3) desired deformation Δx_d of the table, m; NaN where undefined.

    Taken from ``deformation_desired_{a}_m`` when the analysis provides it, otherwise recovered
    from eq. (1), f_d = K̂_e Δx_d, as ``force_setpoint / stiffness``.
    """
    given = _table_block(table, "deformation_desired_{}_m")
    if given is not None:
        return given
    force_d = _table_block(table, "force_setpoint_{}_n")
    stiffness = _table_block(table, "stiffness_{}_n_per_m")
    if force_d is None or stiffness is None:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = np.where(np.abs(stiffness) > 1e-9, force_d / stiffness, np.nan)
    return out if np.isfinite(out).any() else None


def fig8_series(run: Run, table: Any | None = None, *, max_rows: int | None = None) -> list[Series]:
    """Every signal of Fig. 8 (plus damping) that the run and the table provide.

    Parameters
    ----------
    run : Run
        POSE, CMD_POSE, WRENCH, TRUTH_STIFFNESS and TRUTH_DAMPING are used when present.
    table : pandas.DataFrame or None
        Per-pose-sample analysis table (``stamp_ns`` plus the ``*_{x,y,z}_*`` columns of
        ``deftrack_cli.analysis``); missing columns just leave their series out.
    max_rows : int or None
        Keep every k-th sample of a source longer than this (k = ceil(N / max_rows)); slicing
        happens before any column is copied, so long runs stay cheap.  None keeps every sample.

    Returns
    -------
    list of Series
        In drawing order (targets before actuals so that actuals are drawn on top).
    """
    out: list[Series] = []

    def stride(n: int) -> int:
        return 1 if max_rows is None else max(1, -(-n // max_rows))

    def from_stream(role: Role, panel: str, name: str, columns: tuple[str, ...], kind: Kind) -> bool:
        stream = run.get(role)
        if stream is None or not len(stream):
            return False
        k = stride(len(stream))
        index = [stream.columns.index(c) for c in columns]
        out.append(Series(panel, name, stream.t_ns[::k], stream.values[::k][:, index], kind))
        return True

    table_t: IntArray | None = None
    if table is not None and "stamp_ns" in table.columns and len(table):
        k = stride(len(table))
        if k > 1:
            table = table.iloc[::k]
        table_t = np.asarray(table["stamp_ns"], dtype=np.int64)

    def add_table(panel: str, name: str, pattern: str, kind: Kind) -> None:
        block = _table_block(table, pattern)
        if table_t is not None and block is not None:
            out.append(Series(panel, name, table_t, block, kind))

    xyz, force = ("x", "y", "z"), ("fx", "fy", "fz")
    if not from_stream(Role.CMD_POSE, "position", "commanded", xyz, "target"):
        add_table("position", "reference", "ref_pose_{}_m", "target")  # x⁰ replayed by eq. (2)
    from_stream(Role.POSE, "position", "measured", xyz, "actual")

    desired = desired_deformation_m(table)
    if table_t is not None and desired is not None:
        out.append(Series("deformation", "desired", table_t, desired, "target"))
    add_table("deformation", "obtained", "deformation_{}_m", "actual")

    # Desired and measured force in the analysis' convention (on the environment, positive into
    # it, bias removed); the raw logged wrench keeps its own panel since its sign may differ.
    add_table("force", "desired", "force_setpoint_{}_n", "target")
    if _table_block(table, "force_{}_n") is not None:
        add_table("force", "measured", "force_{}_n", "actual")
    else:
        from_stream(Role.WRENCH, "force", "measured", force, "actual")
    from_stream(Role.WRENCH, "wrench", "force", force, "actual")

    stiffness = _table_block(table, "stiffness_{}_n_per_m")
    std = _table_block(table, "stiffness_std_{}_n_per_m")
    if table_t is not None and stiffness is not None and std is not None:
        out.append(Series("stiffness", "plus_2sigma", table_t, stiffness + 2.0 * std, "band"))
        out.append(Series("stiffness", "minus_2sigma", table_t, stiffness - 2.0 * std, "band"))
    from_stream(Role.TRUTH_STIFFNESS, "stiffness", "truth", AXIS_NAMES, "truth")
    add_table("stiffness", "estimate", "stiffness_{}_n_per_m", "actual")

    from_stream(Role.TRUTH_DAMPING, "damping", "truth", AXIS_NAMES, "truth")
    add_table("damping", "estimate", "damping_{}_ns_per_m", "actual")
    return out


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
