"""What a contact's stiffness is, how sure it is, and whether to trust it (pure; no I/O).

Per contact and axis: the median of the filter's K̂_e over the steady stretches of the contact (or,
where the stiffness never stays constant, after a settling allowance), its uncertainty — the
least-squares spread of the steady stretches and the rest position's, K σ_x_eq / δ̄, combined — and
the self-checks of :mod:`deftrack_cli.checks`.  An axis of a contact with a fatal finding reports no
stiffness ("not identifiable").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from deftrack_cli.checks import (
    FATAL,
    Check,
    ChecksConfig,
    estimators_disagree,
    force_follows_deformation,
    implausible_deformation,
    sliding,
)
from deftrack_cli.contact import AXIS_NAMES, ContactGeometry, ContactInterval, estimated_axes
from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.observer import ObserverConfig, ObserverResult
from deftrack_cli.timeline import sorted_range

SETTLING_ALLOWANCE_S = 0.5  # the paper's estimation delay (section III)
_CORRELATION_TIME_S = 0.05  # the filter's estimate decorrelates over about this long (for a median's standard error)


def contact_findings(contacts: Sequence[ContactInterval], geometries: Sequence[ContactGeometry],
                     result: ObserverResult, pose_t_ns: IntArray, position_m: FloatArray, origin_ns: int,
                     observer: ObserverConfig, config: ChecksConfig,
                     ) -> tuple[list[Check], dict[int, list[dict[str, Any]]]]:
    """Self-checks and the per-contact headline of every estimated axis.

    Parameters
    ----------
    contacts, geometries : one geometry per contact (the same order)
    result : the filter's output on the pose timeline (N, 3) per quantity
    pose_t_ns : (N,) int64; position_m : (N, 3) measured tool position [m]
    origin_ns : time origin of the reported times

    Returns the findings (each once, with the contact's time in its sentence) and, per axis index,
    one JSON-ready dict per contact (see :func:`_contact_axis`).
    """
    estimated = estimated_axes(geometries)
    findings: list[Check] = []
    per_axis: dict[int, list[dict[str, Any]]] = {a: [] for a in estimated}
    tolerance_m = 5.0 * float(np.sqrt(observer.position_variance_m2))
    for contact, geometry in zip(contacts, geometries, strict=True):
        rows = sorted_range(pose_t_ns, contact.start_ns, contact.end_ns)
        when = f"contact at {(contact.start_ns - origin_ns) * 1e-9:.3f} s"
        contact_checks = [c for c in geometry.checks if c.axis is None]
        slid = sliding(position_m[rows], geometry.normal, result.deformation_m[rows][:, list(geometry.axes)],
                       ratio=config.sliding_ratio, min_travel_m=config.sliding_min_travel_m,
                       max_deformation_m=config.max_deformation_m)
        if slid is not None:
            contact_checks.append(slid)
        findings.extend(_at(c, when) for c in contact_checks)
        for a in estimated:
            if a not in geometry.axes:
                per_axis[a].append(_not_estimated(contact, origin_ns))
                continue
            axis_checks = [c for c in geometry.checks if c.axis == AXIS_NAMES[a]]
            entry, more = _contact_axis(contact, geometry, a, result, pose_t_ns, rows, origin_ns, observer, config,
                                        tolerance_m)
            axis_checks.extend(more)
            findings.extend(_at(c, when) for c in axis_checks)
            codes = [c.code for c in (*contact_checks, *axis_checks)]
            entry["checks"] = codes
            entry["identifiable"] = entry["stiffness_estimate_n_per_m"] is not None and not (set(codes) & FATAL)
            if not entry["identifiable"]:
                entry["stiffness_n_per_m"] = entry["stiffness_std_n_per_m"] = entry["mean_stiffness_n_per_m"] = None
            per_axis[a].append(entry)
    return findings, per_axis


def _at(check: Check, when: str) -> Check:
    return Check(check.code, f"{when}: {check.message}", check.axis)


def _not_estimated(contact: ContactInterval, origin_ns: int) -> dict[str, Any]:
    return {"start_s": (contact.start_ns - origin_ns) * 1e-9,
            "end_s": None if contact.end_ns is None else (contact.end_ns - origin_ns) * 1e-9,
            "identifiable": False, "stiffness_n_per_m": None, "stiffness_std_n_per_m": None,
            "mean_stiffness_n_per_m": None,
            "stiffness_estimate_n_per_m": None, "checks": ["not-estimated"], "basis": "axis not estimated here"}


def _contact_axis(contact: ContactInterval, geometry: ContactGeometry, a: int, result: ObserverResult,
                  pose_t_ns: IntArray, rows: slice, origin_ns: int, observer: ObserverConfig, config: ChecksConfig,
                  tolerance_m: float) -> tuple[dict[str, Any], list[Check]]:
    """The headline of one axis of one contact and its own findings.

    Keys: start_s, end_s, stiffness_n_per_m (median of K̂_e over the steady part; None when not
    identifiable), mean_stiffness_n_per_m (its mean over the same samples), stiffness_std_n_per_m,
    stiffness_estimate_n_per_m (the median whatever the checks say), basis (which samples), steady_s,
    rest_position_m, rest_position_std_m, mean_deformation_m, damping_ns_per_m, stretches (per steady
    stretch: the filter's median and the least-squares K).
    """
    name = AXIS_NAMES[a]
    t = pose_t_ns[rows]
    k = result.stiffness_n_per_m[rows, a]
    std = result.stiffness_std_n_per_m[rows, a]
    deformation = result.deformation_m[rows, a]
    force = result.force_n[rows, a]
    pieces = geometry.steady_pieces.get(a, ())
    # the stamps are sorted: each stretch is a slice (a long contact has hundreds of stretches)
    steady = np.zeros(len(t), dtype=np.bool_)
    for s, e in pieces:
        steady[sorted_range(t, s, e, inclusive=True)] = True
    basis = "steady stretches"
    if (steady & np.isfinite(k)).sum() < 10:
        steady = t >= contact.start_ns + int(SETTLING_ALLOWANCE_S * 1e9)
        basis = f"after the first {SETTLING_ALLOWANCE_S:g} s (the stiffness is never steady)"
        if (steady & np.isfinite(k)).sum() < 10:
            steady = np.ones(len(t), dtype=np.bool_)
            basis = "the whole contact (too short to settle)"
    settled = t >= contact.start_ns + int(0.2e9)
    findings, episodes = _coherence(contact, t, settled, deformation, force, pieces, name, config)
    for s, e in episodes:  # where the force did not follow the deformation there is no spring to report
        steady[sorted_range(t, s, e, inclusive=True)] = False
    use = steady & np.isfinite(k)
    entry: dict[str, Any] = {
        "start_s": (contact.start_ns - origin_ns) * 1e-9,
        "end_s": None if contact.end_ns is None else (contact.end_ns - origin_ns) * 1e-9,
        "basis": basis,
        "steady_s": float(sum((e - s) * 1e-9 for s, e in pieces)),
        "rest_position_m": float(geometry.rest_position_m[a]),
        "rest_position_std_m": _finite_or_none(geometry.rest_position_std_m[a]),
    }
    if not use.any():
        entry.update(stiffness_n_per_m=None, stiffness_std_n_per_m=None, stiffness_estimate_n_per_m=None,
                     mean_stiffness_n_per_m=None,
                     mean_deformation_m=None, damping_ns_per_m=None, stretches=[])
        return entry, findings
    k_median = float(np.median(k[use]))
    mean_deformation = float(np.mean(deformation[use][np.isfinite(deformation[use])])) \
        if np.isfinite(deformation[use]).any() else float("nan")
    fit = geometry.rest_fits.get(a)
    stretches = []
    if fit is not None and len(fit.stiffness_n_per_m) == len(pieces):
        relative = []
        for (s, e), k_ls, k_ls_std in zip(pieces, fit.stiffness_n_per_m, fit.stiffness_std_n_per_m, strict=True):
            k_in = k[sorted_range(t, s, e, inclusive=True)]
            k_in = k_in[np.isfinite(k_in)]
            if len(k_in) < 10:
                continue
            k_ekf = float(np.median(k_in))
            spread = 1.4826 * float(np.median(np.abs(k_in - k_ekf)))
            n_eff = max((e - s) * 1e-9 / _CORRELATION_TIME_S, 1.0)
            ekf_se = 1.2533 * spread / np.sqrt(n_eff)
            stretches.append({"start_s": (s - origin_ns) * 1e-9, "end_s": (e - origin_ns) * 1e-9,
                              "filter_median_n_per_m": k_ekf, "filter_median_std_n_per_m": ekf_se,
                              "least_squares_n_per_m": k_ls, "least_squares_std_n_per_m": k_ls_std})
            relative.append(k_ls_std / k_ls if k_ls > 0 else np.nan)
            disagree = estimators_disagree(name, f"steady {(s - origin_ns) * 1e-9:.2f}-{(e - origin_ns) * 1e-9:.2f} s",
                                           k_ekf, ekf_se, k_ls, k_ls_std, sigmas=config.disagreement_sigmas)
            if disagree is not None:
                findings.append(disagree)
        statistical = float(np.nanmedian(relative)) * k_median if relative else float(np.median(std[use]))
    else:
        statistical = float(np.median(std[use][np.isfinite(std[use])])) if np.isfinite(std[use]).any() \
            else float("nan")
    rest_std = geometry.rest_position_std_m[a]
    from_rest = k_median * rest_std / mean_deformation if (np.isfinite(rest_std) and mean_deformation > 0) \
        else float("nan")
    combined = float(np.hypot(statistical, from_rest)) if np.isfinite(from_rest) else statistical
    entry.update(stiffness_n_per_m=k_median, stiffness_std_n_per_m=_finite_or_none(combined),
                 stiffness_estimate_n_per_m=k_median, mean_stiffness_n_per_m=float(np.mean(k[use])),
                 stiffness_std_from_rest_position_n_per_m=_finite_or_none(from_rest),
                 mean_deformation_m=_finite_or_none(mean_deformation),
                 damping_ns_per_m=_finite_or_none(float(np.nanmedian(result.damping_ns_per_m[rows, a][use]))),
                 stretches=stretches)
    implausible = implausible_deformation(deformation[settled], name, max_m=config.max_deformation_m,
                                          tolerance_m=tolerance_m)
    if implausible is not None:
        findings.append(implausible)
    if np.isfinite(rest_std) and mean_deformation > 0 and rest_std > config.max_rest_std_fraction * mean_deformation:
        findings.append(Check("rest-position-uncertain", f"along {name} the environment's rest position is only "
                              f"known to ± {rest_std * 1e6:.0f} µm, {rest_std / mean_deformation:.0%} of the mean "
                              f"deformation ({mean_deformation * 1e3:.2f} mm): the stiffness could be off by as much; "
                              "not identifiable", name))
    if k_median <= 1.5 * observer.min_stiffness_n_per_m or not np.median(std[use]) < k_median:
        findings.append(Check("stiffness-at-bound", f"along {name} the estimate sits at its bound or never left its "
                              f"prior (K̂ = {k_median:.3g} N/m, ± {float(np.median(std[use])):.3g}): too little "
                              "deformation or force", name))
    return entry, findings


_EPISODE_SHARE = 0.3  # not following the deformation over more than this share of a contact: no spring


def _coherence(contact: ContactInterval, t: IntArray, settled: Any, deformation: FloatArray, force: FloatArray,
               pieces: Sequence[tuple[int, int]], name: str, config: ChecksConfig,
               ) -> tuple[list[Check], list[tuple[int, int]]]:
    """Where the force should follow the deformation (each steady stretch, else each 1 s window): the
    stretches where it does not.  Over more than ``_EPISODE_SHARE`` of the contact that is the finding
    ``force-does-not-follow-deformation``; shorter episodes (an arm that moves, tissue that yields) are
    the warning ``not-a-spring-briefly``; creep is its own warning.  Returns the findings and the
    (start_ns, end_ns) of the stretches that failed (left out of the median)."""
    if not len(t):
        return [], []
    spans = list(pieces) or [(int(s), int(s) + int(1e9)) for s in range(contact.start_ns + int(0.2e9), int(t[-1]),
                                                                       int(1e9))]
    failed: list[tuple[int, int, Check]] = []
    creep: Check | None = None
    for s, e in spans:
        rows = sorted_range(t, s, e, inclusive=True)  # sorted stamps: a slice, not a mask of the whole contact
        inside = settled[rows] & np.isfinite(deformation[rows])
        if inside.sum() < 20:
            continue
        found = force_follows_deformation(deformation[rows][inside], force[rows][inside], name,
                                          min_correlation=config.min_correlation)
        if found is None:
            continue
        if found.code == "creep":
            creep = creep or found
        else:
            failed.append((s, min(e, int(t[-1])), found))
    out: list[Check] = [creep] if creep is not None else []
    if not failed:
        return out, []
    length = max(int(t[-1]) - contact.start_ns, 1)
    share = sum(e - s for s, e, _ in failed) / length
    if share > _EPISODE_SHARE:
        out.append(failed[0][2] if len(failed) == 1 else Check(
            failed[0][2].code, f"{failed[0][2].message} (and in {len(failed) - 1} more stretches, {share:.0%} of the "
            "contact)", name))
    else:
        when = ", ".join(f"{(s - contact.start_ns) * 1e-9:.1f}-{(e - contact.start_ns) * 1e-9:.1f} s" for s, e, _ in
                         failed[:4])
        out.append(Check("not-a-spring-briefly", f"along {name} the force did not follow the deformation for "
                         f"{share:.0%} of the contact ({when} after its onset: the environment moved or yielded); "
                         "the stiffness is the median over the rest", name))
    return out, [(s, e) for s, e, _ in failed]


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def axis_headline(per_contact: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The axis' headline from its identifiable contacts: the median of their stiffness and of their spreads."""
    reported = [p for p in per_contact if p["identifiable"]]
    if not reported:
        return {"stiffness_n_per_m": None, "stiffness_std_n_per_m": None, "contacts_reported": 0}
    values = np.array([p["stiffness_n_per_m"] for p in reported], dtype=np.float64)
    spreads = np.array([np.nan if p["stiffness_std_n_per_m"] is None else p["stiffness_std_n_per_m"]
                        for p in reported], dtype=np.float64)
    return {"stiffness_n_per_m": float(np.median(values)),
            "stiffness_std_n_per_m": float(np.nanmedian(spreads)) if np.isfinite(spreads).any() else None,
            "contacts_reported": len(reported)}
