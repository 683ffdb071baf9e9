"""Phases A-D of a run with their statistics and evidence (pure: no I/O); ``segment_parts`` is what
:func:`deftrack_cli.analysis.estimate_run` segments with, :func:`segment_run` what ``deftrack segment``
reports (its library call is :func:`deftrack_cli.commands.segment.segment_log`)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from deftrack_cli.config import Config, section
from deftrack_cli.contact import AXIS_NAMES, ContactConfig, ContactGeometry, ContactInterval, detect_contacts
from deftrack_cli.model import FloatArray, IntArray, Role, Run
from deftrack_cli.phases import (
    STAT_COLUMNS,
    MotionSignals,
    PhaseConfig,
    Segmentation,
    compare_with_truth,
    label_samples,
    motion_signals,
    phase_statistics,
    segment_phases,
)
from deftrack_cli.timeline import all_finite, column_ptp, pick_strongest_axis

if TYPE_CHECKING:
    from deftrack_cli.control import ControlConfig

OUT_COLUMNS = ("phase", "start_ns", "end_ns", "start_s", "end_s", "duration_s", *STAT_COLUMNS, "evidence")


@dataclass(frozen=True, eq=False)
class SegmentResult:
    """Segmentation of one run: intervals, one statistics row per interval, notes and truth agreement."""

    segmentation: Segmentation
    rows: tuple[dict[str, Any], ...]
    notes: tuple[str, ...]
    truth_agreement: dict[str, float] | None


def has_orientation(run: Run) -> bool:
    """False when the pose carries no real orientation (a reader filled in identity quaternions)."""
    pose = run.pose
    if any("no orientation" in n for n in run.notes):
        return False
    # np.ptp(q, axis=0).max() > 0 in one compiled pass (np.ptp made ~6 temporaries of an hour's samples)
    return bool(len(pose) > 1 and column_ptp(pose.quaternion_xyzw).max() > 0)


def truth_labels(run: Run, t_ns: Any) -> Any:
    """The logged true phase at each stamp (zero-order hold), or None when the log has none."""
    truth = run.get(Role.TRUTH_PHASE)
    if truth is None or len(truth) == 0:
        return None
    idx = np.clip(np.searchsorted(truth.t_ns, t_ns, side="right") - 1, 0, len(truth) - 1)
    labels = np.array((*truth.labels, ""), dtype="<U1")
    codes = truth.values[idx, 0].astype(np.int64)
    return labels[np.where((codes >= 0) & (codes < len(truth.labels)), codes, len(truth.labels))]


def segment_run(run: Run, config: Config, *, estimate: Any = None) -> SegmentResult:
    """Segment ``run`` into phases.

    ``estimate`` (an :class:`~deftrack_cli.analysis.EstimateResult`) already carries its
    segmentation, which is returned as is: ``estimate`` and ``segment`` agree by construction.

    Raises
    ------
    MissingStreamError : the log has no pose or no force.
    """
    if estimate is not None and getattr(estimate, "segments", None) is not None:
        segments: SegmentResult = estimate.segments
        return segments
    return segment_parts(run, config)


def motion_of(run: Run, config: Config) -> MotionSignals:
    """The tool speeds and thresholds the segmentation of ``run`` judges motion by.

    They need neither the contacts nor the observer, so ``estimate`` computes them while the
    observer runs and passes them to :func:`segment_parts`.
    """
    pose = run.pose
    oriented = has_orientation(run)
    cmd = run.get(Role.CMD_POSE) if oriented else None
    return motion_signals(pose.t_ns, pose.position_m, pose.quaternion_xyzw if oriented else None,
                          PhaseConfig.from_config(section(config, "phases")),
                          cmd_t_ns=cmd.t_ns if cmd is not None else None,
                          cmd_quat_xyzw=cmd.quaternion_xyzw if cmd is not None else None)


def segment_parts(run: Run, config: Config, *, contacts: Sequence[ContactInterval] | None = None,
                  geometry: ContactGeometry | None = None, table: Any = None,
                  motion: MotionSignals | None = None, normal_force: FloatArray | None = None,
                  control: ControlConfig | None = None) -> SegmentResult:
    """Segmentation from the pieces an estimate already computed (contacts, geometry, table, motion).

    ``table``: the estimate's per-sample columns (a DataFrame or a mapping of column name -> array);
    ``motion``: :func:`motion_of` the run; ``normal_force``: :func:`normal_force_of` the run and
    ``geometry`` (``estimate`` computes both while the observer runs); ``control``: the control law
    the estimate replayed (its desired deformation marks D), resolved here from ``config`` otherwise.

    Without them the contacts are detected here and the statistics use the force magnitude only.
    """
    pose = run.pose
    phase_cfg = PhaseConfig.from_config(section(config, "phases"))
    wrench_t, force = _finite_force(run)
    if contacts is None:
        contact_cfg = ContactConfig.from_config(section(config, "contact"))
        contacts = detect_contacts(wrench_t, force, contact_cfg, origin_ns=run.start_ns,
                                   motion=(pose.t_ns, pose.position_m))
    oriented = has_orientation(run)
    cmd = run.get(Role.CMD_POSE)
    t_ns, position, quat = pose.t_ns, pose.position_m, pose.quaternion_xyzw
    normal_force, deformation, stiffness = _normal_signals(run, geometry, table, t_ns, wrench_t, force,
                                                           normal_force=normal_force)
    desired = _known_desired_deformation(run, config, geometry, control)
    seg = segment_phases(t_ns, position, quat if oriented else None, contacts, phase_cfg,
                         cmd_t_ns=cmd.t_ns if (cmd is not None and oriented) else None,
                         cmd_quat_xyzw=cmd.quaternion_xyzw if (cmd is not None and oriented) else None,
                         origin_ns=run.start_ns, wrench_t_ns=wrench_t, force_n=force,
                         deformation_m=deformation if desired is not None else None, desired_deformation_m=desired,
                         motion=motion)
    stats = phase_statistics(seg.intervals, t_ns, normal_force, deformation, stiffness, quat if oriented else None)
    rows = []
    for iv, st in zip(seg.intervals, stats, strict=True):
        rows.append({"phase": iv.phase, "start_ns": iv.start_ns, "end_ns": iv.end_ns,
                     "start_s": (iv.start_ns - run.start_ns) / 1e9, "end_s": (iv.end_ns - run.start_ns) / 1e9,
                     "duration_s": (iv.end_ns - iv.start_ns) / 1e9, **st, "evidence": iv.evidence})
    notes = list(seg.notes)
    if not contacts:
        notes.append("no contact found: the whole run is approach (A)")
    agreement = None
    truth = truth_labels(run, pose.t_ns)
    if truth is not None:
        cmp = compare_with_truth(label_samples(seg.intervals, pose.t_ns), truth, pose.t_ns)
        agreement = {"framewise_agreement": cmp.framewise_agreement,
                     "median_boundary_error_s": cmp.median_boundary_error_s,
                     "matched_boundaries": float(cmp.matched_boundaries), "true_boundaries": float(cmp.true_boundaries)}
    return SegmentResult(seg, tuple(rows), tuple(notes), agreement)


def _known_desired_deformation(run: Run, config: Config, geometry: ContactGeometry | None,
                               control: ControlConfig | None = None) -> float | None:
    """Desired deformation along the normal [m] when the options, the log metadata or the configuration give it."""
    if geometry is None:
        return None
    from deftrack_cli.control import ControlConfig

    if control is None:
        control = ControlConfig.resolve(section(config, "control"), run.metadata)
    if control.sources.get("desired_deformation_m", "").startswith("default"):
        return None
    return float(control.desired_deformation_m[int(np.argmax(np.abs(geometry.normal)))])


def summary_of_segments(result: SegmentResult) -> dict[str, Any]:
    """JSON-ready per-phase part of the ``estimate`` summary."""
    return {"found": result.segmentation.phases_found(), "intervals": [_jsonable(r) for r in result.rows],
            "notes": list(result.notes), "truth_agreement": result.truth_agreement}


def _finite_force(run: Run) -> tuple[IntArray, FloatArray]:
    """The wrench stream's stamps and force without rows holding NaN/inf (no copy when there are none)."""
    wrench = run.wrench
    if all_finite(wrench.force_n):  # the usual case, checked without an (N, 3) mask
        return wrench.t_ns, wrench.force_n
    ok = np.isfinite(wrench.force_n).all(axis=1)
    return wrench.t_ns[ok], wrench.force_n[ok]


def normal_force_of(run: Run, geometry: ContactGeometry | None) -> FloatArray:
    """(N,) force on the environment along the contact normal [N] at the pose stamps (the force magnitude
    without a geometry), from the finite wrench samples: what :func:`segment_parts` reports per phase."""
    wrench_t, force = _finite_force(run)
    return _normal_force(geometry, run.pose.t_ns, wrench_t, force)


def _normal_force(geometry: ContactGeometry | None, t_ns: Any, wrench_t: IntArray, force: FloatArray) -> FloatArray:
    wt = wrench_t.astype(np.float64)
    t_float = t_ns.astype(np.float64)
    # the force on the pose stamps, reduced axis by axis and in place (no (N, 3) temporaries on long logs)
    normal_force = np.zeros(len(t_ns))
    for a in range(3):
        if geometry is not None and geometry.normal[a] == 0.0:
            continue  # a finite force times 0 adds nothing
        f_a = np.interp(t_float, wt, force[:, a])
        if geometry is None:  # no geometry: the magnitude of the force is the best "normal force"
            f_a *= f_a
        else:
            f_a -= geometry.bias_n[a]
            f_a *= geometry.force_sign
            f_a *= geometry.normal[a]
        normal_force += f_a
        del f_a
    del wt, t_float
    return np.sqrt(normal_force) if geometry is None else normal_force


def _normal_signals(run: Run, geometry: ContactGeometry | None, table: Any, t_ns: Any, wrench_t: IntArray,
                    force: FloatArray, *, normal_force: FloatArray | None = None) -> tuple[FloatArray, FloatArray,
                                                                                           FloatArray]:
    """Normal force, deformation and stiffness on the pose timeline (NaN when unknown).

    ``wrench_t``, ``force``: the finite wrench samples (:func:`_finite_force`); ``normal_force``: the
    first of the three when computed beforehand (:func:`normal_force_of`).
    """
    if normal_force is None:
        normal_force = _normal_force(geometry, t_ns, wrench_t, force)
    if geometry is None or table is None:
        nan = np.full(len(t_ns), np.nan)
        return normal_force, nan, nan.copy()
    stamps = np.asarray(table["stamp_ns"])
    if stamps is t_ns or (len(stamps) == len(t_ns) and np.array_equal(stamps, t_ns)):
        idx: Any = slice(None)  # the table is on this very timeline (the usual case): no search
    else:
        idx = np.clip(np.searchsorted(stamps, t_ns), 0, len(stamps) - 1)

    def col(name: str) -> FloatArray:
        out: FloatArray = np.asarray(table[name], dtype=np.float64)[idx]
        return out

    # each contact has its own estimated axes: take, per sample, the estimated axis carrying the most
    # force (one compiled pass, no (N, 3) temporaries or masks of an hour at 1 kHz)
    picked_x, picked_k = pick_strongest_axis(tuple(col(f"stiffness_{a}_n_per_m") for a in AXIS_NAMES),
                                             tuple(col(f"force_{a}_n") for a in AXIS_NAMES),
                                             tuple(col(f"deformation_{a}_m") for a in AXIS_NAMES))
    return normal_force, picked_x, picked_k


def segments_json(result: SegmentResult) -> str:
    """The intervals, notes and truth agreement as JSON text (what ``--out FILE.json`` and ``--out -`` write)."""
    doc = {"intervals": [_jsonable(r) for r in result.rows], "notes": list(result.notes),
           "truth_agreement": result.truth_agreement}
    return json.dumps(doc, indent=2)


def _jsonable(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def render_table(result: SegmentResult) -> str:
    """Aligned text table of the intervals with their evidence, for stdout."""

    def fmt(value: float, scale: float = 1.0, digits: int = 2, missing: str = "unknown") -> str:
        return missing if not math.isfinite(value) else f"{value * scale:.{digits}f}"

    head = ("phase", "start [s]", "end [s]", "dur [s]", "F mean [N]", "F peak [N]", "defo [mm]", "K median [N/m]",
            "rot [deg]")
    lines = [head]
    for r in result.rows:
        lines.append((r["phase"], fmt(r["start_s"], digits=3), fmt(r["end_s"], digits=3),
                      fmt(r["duration_s"], digits=3), fmt(r["mean_normal_force_n"]), fmt(r["peak_normal_force_n"]),
                      fmt(r["mean_deformation_m"], 1e3, 3, "none"),
                      fmt(r["median_stiffness_n_per_m"], digits=0, missing="none"),
                      fmt(r["angular_travel_rad"], 180 / math.pi, 1, "no orientation")))
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    text = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in lines]
    found = result.segmentation.phases_found() or "none"
    text.append("")
    text.append(f"phases found: {' '.join(found)}")
    for r in result.rows:
        text.append(f"  {r['phase']} from {r['start_s']:.3f} s: {r['evidence']}")
    for n in result.notes:
        text.append(f"note: {n}")
    if result.truth_agreement is not None:
        ag = result.truth_agreement
        median_s = ag["median_boundary_error_s"]
        error = (f"median boundary error {median_s * 1e3:.0f} ms" if math.isfinite(median_s)
                 else "no boundary to compare")
        text.append(f"against the logged true phase: {ag['framewise_agreement'] * 100:.2f} % of samples agree, "
                    f"{error} ({int(ag['matched_boundaries'])}/{int(ag['true_boundaries'])} boundaries matched)")
    return "\n".join(text)


def intervals_of(rows: Sequence[dict[str, Any]]) -> list[tuple[str, float, float]]:
    """(phase, start_s, end_s) triples, handy for tests and notes."""
    return [(str(r["phase"]), float(r["start_s"]), float(r["end_s"])) for r in rows]
