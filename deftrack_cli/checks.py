"""Self-checks: findings that turn a doubtful number into a warning with a stable code.

Each finding is a :class:`Check`: a short code that scripts can match (``sliding``,
``rest-position-inconsistent``, ...), the axis it concerns (or None) and one sentence for people.
``estimate`` prints them on stderr and lists them under ``checks`` in the summary.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from deftrack_cli.config import known_fields
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import FloatArray


@dataclass(frozen=True)
class Check:
    """One self-check finding: ``code`` (stable, kebab-case), ``message`` (a sentence), ``axis`` (x/y/z or None)."""

    code: str
    message: str
    axis: str | None = None

    def as_dict(self) -> dict[str, str | None]:
        return {"code": self.code, "axis": self.axis, "message": self.message}


@dataclass(frozen=True)
class ChecksConfig:
    """Section ``[checks]``: thresholds of the self-checks (SI)."""

    max_deformation_m: float = 0.05
    sliding_ratio: float = 20.0
    sliding_min_travel_m: float = 0.03
    min_correlation: float = 0.5
    disagreement_sigmas: float = 3.0
    max_rest_std_fraction: float = 0.05

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> ChecksConfig:
        config = cls(**known_fields(cls, section))
        if not all(v > 0 for v in (config.max_deformation_m, config.sliding_ratio, config.sliding_min_travel_m,
                                   config.disagreement_sigmas, config.max_rest_std_fraction)) \
                or not -1 <= config.min_correlation <= 1:
            raise ConfigError("[checks] thresholds must be > 0 and min_correlation in [-1, 1]")
        return config


# codes after which an axis of a contact has no stiffness to report
FATAL = frozenset({"sliding", "force-does-not-follow-deformation", "implausible-deformation",
                   "rest-position-unlocated", "rest-position-inconsistent", "rest-position-uncertain",
                   "stiffness-at-bound"})


def sliding(position_m: FloatArray, normal: FloatArray, deformation_m: FloatArray, *, ratio: float = 20.0,
            min_travel_m: float = 0.03, max_deformation_m: float = 0.05) -> Check | None:
    """The tool travels along the surface far more than it presses into it (sliding, pushing, wiping).

    Parameters
    ----------
    position_m : (n, 3) measured tool position over the contact [m]; normal : (3,) unit, into the environment
    deformation_m : (n, k) deformation along each estimated axis [m]

    A spring at one rest position needs the tool to stay over it: more than ``min_travel_m`` of
    travel across the normal and more than ``ratio`` times the largest range of the deformation
    (2-98 % quantiles) is a finding; so is travel along the normal, into the force, of more than
    ``max_deformation_m`` (pushing an object along).
    """
    ok = np.isfinite(position_m).all(axis=1)
    if ok.sum() < 10:
        return None
    rel = position_m[ok] - position_m[ok][0]
    tangential = rel - np.outer(rel @ normal, normal)
    travel = float(np.max(np.linalg.norm(tangential, axis=1)))
    depth = np.asarray(deformation_m, dtype=np.float64).reshape(len(deformation_m), -1)
    ranges = [float(np.ptp(np.quantile(col[np.isfinite(col)], [0.02, 0.98]))) for col in depth.T
              if np.isfinite(col).sum() > 10]
    depth_range = max(ranges, default=0.0)
    along = float(np.ptp(np.quantile(rel @ normal, [0.02, 0.98])))
    if along > max_deformation_m and along > travel:
        return Check("sliding", f"the tool moved {along * 1e3:.0f} mm along the force while in contact (pushing "
                     "something along rather than deforming it): not a spring at one place, no stiffness is reported")
    if travel >= min_travel_m and travel >= ratio * max(depth_range, 1e-3):
        return Check("sliding", f"the tool moved {travel * 1e3:.0f} mm along the surface while pressing "
                     f"{depth_range * 1e3:.1f} mm into it (sliding, pushing or wiping): not a spring at one place, "
                     "no stiffness is reported")
    return None


def force_follows_deformation(deformation_m: FloatArray, force_n: FloatArray, axis: str, *,
                              min_range_m: float = 1e-3, min_correlation: float = 0.5,
                              creep_fraction: float = 0.5, max_creep_m: float = 0.02) -> Check | None:
    """The force does not rise and fall with the deformation although the deformation varies.

    deformation_m, force_n : (n,) along one axis over a stretch where the stiffness is steady [m], [N].
    Only tested when the deformation spans more than ``min_range_m`` (2-98 % quantiles); a spring's
    force then follows it (correlation >= ``min_correlation``).  A force that falls as the tool goes
    deeper (the tool sinking into a hole, a wrong frame), or that stays put while the tool travels more
    than ``creep_fraction`` of its mean depth or ``max_creep_m`` (pushing a block along), is no spring:
    ``force-does-not-follow-deformation``.  A smaller drift at nearly constant force is creep (soft
    tissue, foam relaxing): ``creep``, a warning that the stiffness depends on the time scale.
    """
    ok = np.isfinite(deformation_m) & np.isfinite(force_n)
    if ok.sum() < 20:
        return None
    d, f = deformation_m[ok], force_n[ok]
    low, high = np.quantile(d, [0.02, 0.98])
    if high - low < min_range_m or np.std(f) <= 0:
        return None
    r = float(np.corrcoef(d, f)[0, 1])
    if r >= min_correlation:
        return None
    depth = float(np.mean(d))
    if r < -min_correlation or depth <= 0 or high - low > creep_fraction * depth or high - low > max_creep_m:
        return Check("force-does-not-follow-deformation", f"along {axis} the deformation varies by "
                     f"{(high - low) * 1e3:.1f} mm but the force does not follow it (correlation {r:+.2f}): not a "
                     "spring, no stiffness is reported", axis)
    return Check("creep", f"along {axis} the tool sinks {(high - low) * 1e3:.1f} mm further at nearly constant force "
                 f"(correlation {r:+.2f}; creep of a viscoelastic material): the stiffness of eq. (6) depends on how "
                 "long the press lasted", axis)


def implausible_deformation(deformation_m: FloatArray, axis: str, *, max_m: float,
                            tolerance_m: float) -> Check | None:
    """The deformation is negative (the tool outside what it presses on) or larger than ``max_m``.

    deformation_m : (n,) along one axis over a contact [m]; tolerance_m : noise allowance [m]."""
    d = deformation_m[np.isfinite(deformation_m)]
    if len(d) < 10:
        return None
    median = float(np.median(d))
    if median < -tolerance_m:
        return Check("implausible-deformation", f"along {axis} the tool is {-median * 1e3:.2f} mm outside the surface "
                     "it presses on (median deformation negative): the frames or the normal are wrong (--normal, "
                     "--wrench-frame), no stiffness is reported", axis)
    top = float(np.quantile(d, 0.98))
    if top > max_m:
        return Check("implausible-deformation", f"along {axis} the deformation reaches {top * 1e3:.0f} mm, more than "
                     f"the {max_m * 1e3:.0f} mm an environment plausibly gives ([checks] max_deformation_m): "
                     "no stiffness is reported", axis)
    return None


def estimators_disagree(axis: str, what: str, ekf_n_per_m: float, ekf_std_n_per_m: float, other_n_per_m: float,
                        other_std_n_per_m: float, *, sigmas: float = 3.0, floor: float = 0.01,
                        other: str = "a least-squares fit of eq. (6)") -> Check | None:
    """The EKF and an independent estimate (``other`` names it) differ by more than their combined
    uncertainty: ``sigmas`` combined standard errors, and at least ``floor`` (relative) apart."""
    if not all(np.isfinite(v) for v in (ekf_n_per_m, other_n_per_m)):
        return None
    combined = float(np.hypot(ekf_std_n_per_m if np.isfinite(ekf_std_n_per_m) else 0.0,
                              other_std_n_per_m if np.isfinite(other_std_n_per_m) else 0.0))
    gap = abs(ekf_n_per_m - other_n_per_m)
    if gap > sigmas * combined and gap > floor * abs(other_n_per_m):
        apart = gap / max(combined, 1e-9)
        return Check("estimators-disagree", f"along {axis} {what}: the EKF gives {ekf_n_per_m:.0f} ± "
                     f"{ekf_std_n_per_m:.2g} N/m, {other} {other_n_per_m:.0f} ± {other_std_n_per_m:.2g} N/m "
                     f"({apart:.1f} combined standard errors apart, more than {sigmas:g})", axis)
    return None
