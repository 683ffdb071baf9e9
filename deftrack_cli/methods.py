"""Second opinions: independent estimators beside the EKF, on the same contact geometry (no I/O).

``estimate --method rls|window-ls|hunt-crossley`` reports one of them instead of the EKF and
``--compare`` runs them all; :func:`second_opinions` computes them for every contact and estimated
axis, with the contact's rest position, normal, sign conventions and force bias as located for the
filter, so that the methods differ in the estimator only:

* ``rls``: recursive least squares of eq. (6) with exponential forgetting
  (:func:`deftrack_cli.observer.recursive.rls_kelvin_voigt`);
* ``window-ls``: least squares of eq. (6) over a sliding window
  (:func:`deftrack_cli.observer.recursive.window_kelvin_voigt`);
* ``hunt-crossley``: k, n, λ of ``f = k δⁿ + λ δⁿ δ̇`` by nonlinear least squares over each
  contact (:func:`deftrack_cli.observer.hunt_crossley.fit_hunt_crossley`), reported as the
  Kelvin-Voigt-equivalent stiffness ``dF/dδ`` at each sample's depth.

All work on the wrench stamps with δ interpolated from the pose and δ̇ the local slope of the
pose (:func:`deftrack_cli.observer.recursive.local_rate`); their series are interpolated back to
the pose stamps for the table.  Per contact, each method's stiffness is the mean over the last
60 % of the contact (as the EKF's ``per_contact``); a disagreement of more than
``disagreement_sigma`` combined standard errors between a method and the EKF is a warning.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from deftrack_cli.checks import Check, estimators_disagree
from deftrack_cli.config import known_fields
from deftrack_cli.contact import AXIS_NAMES, ContactGeometry, ContactInterval, estimated_axes
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import FloatArray, IntArray, Role, Run
from deftrack_cli.observer import ObserverResult
from deftrack_cli.observer.hunt_crossley import HuntCrossleyFit
from deftrack_cli.observer.least_squares import KelvinVoigtFit
from deftrack_cli.timeline import sorted_range

METHODS = ("ekf", "rls", "window-ls", "hunt-crossley")
COLUMN_PREFIXES = {"rls": "rls", "window-ls": "window_ls", "hunt-crossley": "hc"}
_TAIL = 0.4  # per-contact values: the mean over the contact after this fraction (the EKF's rule)


@dataclass(frozen=True)
class MethodsConfig:
    """Section ``[methods]``: the estimators beside the EKF (SI units).

    rls_memory_s : RLS forgetting time constant [s]: a sample Δt old weighs exp(-Δt / memory)
    rls_forgetting : fixed forgetting factor per sample instead (0 < λ <= 1); 0 uses the memory
    window_s : length of the sliding least-squares window [s]
    rate_half_window_s : δ̇ is the slope of a parabola fitted to the pose within ± this [s]
    fit_window_s : window of the means the Hunt-Crossley and Kelvin-Voigt fits average over [s]
    disagreement_sigma : warn when a method and the EKF differ by more than this many combined
        standard errors
    """

    rls_memory_s: float = 0.5
    rls_forgetting: float = 0.0
    window_s: float = 0.5
    rate_half_window_s: float = 0.02
    fit_window_s: float = 0.02
    disagreement_sigma: float = 3.0

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> MethodsConfig:
        try:
            config = cls(**{k: float(v) for k, v in known_fields(cls, section).items()})
        except (TypeError, ValueError) as err:
            raise ConfigError(f"[methods]: {err}") from None
        positive = ("rls_memory_s", "window_s", "rate_half_window_s", "fit_window_s", "disagreement_sigma")
        for name in positive:
            if not getattr(config, name) > 0:
                raise ConfigError(f"[methods] {name} must be positive, got {getattr(config, name):g}")
        if not 0 <= config.rls_forgetting <= 1:
            raise ConfigError(f"[methods] rls_forgetting must be between 0 and 1, got {config.rls_forgetting:g}")
        return config


def parse_methods(method: str, compare: bool) -> tuple[str, ...]:
    """The methods to run besides the EKF: all with ``compare``, else ``method`` (none for ``ekf``)."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if compare:
        return METHODS[1:]
    return () if method == "ekf" else (method,)


@dataclass(frozen=True, eq=False)
class MethodSeries:
    """One method's estimates at the pose stamps, (N,) per estimated axis (NaN outside contact).

    ``exponent``: the Hunt-Crossley n per axis (constant over a contact), empty for the others.
    """

    stiffness_n_per_m: Mapping[int, FloatArray]
    stiffness_std_n_per_m: Mapping[int, FloatArray]
    damping_ns_per_m: Mapping[int, FloatArray]
    exponent: Mapping[int, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class SecondOpinions:
    """What :func:`second_opinions` computed: series per method, the summary's ``methods`` and
    ``models`` entries, and the disagreement warnings."""

    methods: tuple[str, ...]
    series: Mapping[str, MethodSeries]
    summary: Mapping[str, Any]
    models: tuple[Mapping[str, Any], ...]
    warnings: tuple[str, ...]
    reported: str = "ekf"
    disagreement_sigma: float = 3.0

    def columns(self) -> dict[str, FloatArray]:
        """The extra ``--out`` columns: ``{prefix}_stiffness_{axis}_n_per_m``, ``..._stiffness_std_...``,
        ``..._damping_{axis}_ns_per_m`` (and ``hc_exponent_{axis}``) per method and estimated axis."""
        out: dict[str, FloatArray] = {}
        for method in self.methods:
            s, prefix = self.series[method], COLUMN_PREFIXES[method]
            for a in sorted(s.stiffness_n_per_m):
                name = AXIS_NAMES[a]
                out[f"{prefix}_stiffness_{name}_n_per_m"] = s.stiffness_n_per_m[a]
                out[f"{prefix}_stiffness_std_{name}_n_per_m"] = s.stiffness_std_n_per_m[a]
                out[f"{prefix}_damping_{name}_ns_per_m"] = s.damping_ns_per_m[a]
                if a in s.exponent:
                    out[f"{prefix}_exponent_{name}"] = s.exponent[a]
        return out

    def add_to(self, summary: dict[str, Any], warnings: list[str]) -> None:
        """Put ``method`` (the one reported), ``methods`` and ``models`` into an estimate summary, and the
        disagreements with the EKF into its warnings (and ``warnings``).

        With the EKF reported, its entry is the summary's headline per contact (the median over the
        steady stretches and its uncertainty; none where a check found it not identifiable), else the
        filter's mean over the contact's last 60 %."""
        methods = {m: {name: {"per_contact": [dict(e) for e in axis["per_contact"]]} for name, axis in axes.items()}
                   for m, axes in self.summary.items()}
        if self.reported == "ekf":
            for name, axis in methods["ekf"].items():
                headline = summary.get("axes", {}).get(name, {}).get("per_contact", [])
                for mine, theirs in zip(axis["per_contact"], headline, strict=False):
                    for key in ("stiffness_n_per_m", "stiffness_std_n_per_m", "damping_ns_per_m"):
                        mine[key] = theirs.get(key)
        found = _disagreements({m: {name: axis["per_contact"] for name, axis in axes.items()}
                                for m, axes in methods.items()}, self.methods, self.disagreement_sigma)
        messages = [f"{c.message} [{c.code}]" for c in found]
        warnings.extend(messages)
        summary.setdefault("warnings", []).extend(messages)
        summary.setdefault("checks", []).extend(c.as_dict() for c in found)
        summary["method"] = self.reported
        summary["methods"] = methods
        summary["models"] = [dict(m) for m in self.models]

    def as_observer(self, method: str, ekf: ObserverResult) -> ObserverResult:
        """The EKF's result with its stiffness, damping and their errors replaced by ``method``'s
        (what ``--method`` reports); the EKF's NIS and restarts are dropped (they are the filter's)."""
        s = self.series[method]
        stiffness, stiffness_std, damping, damping_std = (np.full_like(ekf.stiffness_n_per_m, np.nan)
                                                          for _ in range(4))
        for a in s.stiffness_n_per_m:
            stiffness[:, a] = s.stiffness_n_per_m[a]
            stiffness_std[:, a] = s.stiffness_std_n_per_m[a]
            damping[:, a] = s.damping_ns_per_m[a]
        return replace(ekf, stiffness_n_per_m=stiffness, stiffness_std_n_per_m=stiffness_std, damping_ns_per_m=damping,
                       damping_std_ns_per_m=damping_std, nis_position={}, nis_force={}, restarts=())


@dataclass
class _AxisData:
    """One contact's samples along one axis at the wrench stamps (M,)."""

    t_ns: IntArray
    deformation_m: FloatArray
    rate_m_s: FloatArray
    force_n: FloatArray


def _axis_data(pose_t: IntArray, position: FloatArray, wrench_t: IntArray, force: FloatArray, start: int,
               end: int | None, geometry: ContactGeometry, axis: int, half_window_s: float) -> _AxisData:
    from deftrack_cli.observer.recursive import local_rate

    margin = int(2 * half_window_s * 1e9)
    p_ctx = sorted_range(pose_t, start - margin, None if end is None else end + margin)
    w_rows = sorted_range(wrench_t, start, end)
    pt = pose_t[p_ctx]
    sign = float(geometry.axis_signs[axis])
    depth = sign * (position[p_ctx, axis] - geometry.rest_position_m[axis])
    rate = local_rate(pt, depth, half_window_s)
    wt = wrench_t[w_rows]
    ptf, wtf = pt.astype(np.float64), wt.astype(np.float64)
    env_force = (force[w_rows, axis] - geometry.bias_n[axis]) * (geometry.force_sign * sign)
    if len(pt) < 2:
        nothing = np.full(len(wt), np.nan)
        return _AxisData(wt, nothing, nothing, env_force)
    return _AxisData(wt, np.interp(wtf, ptf, depth), np.interp(wtf, ptf, rate), env_force)


def _to_pose(pose_t: IntArray, rows: slice, t_ns: IntArray, values: FloatArray, out: FloatArray) -> None:
    if len(t_ns) and rows.stop > rows.start:
        out[rows] = np.interp(pose_t[rows].astype(np.float64), t_ns.astype(np.float64), values)


def _tail_mean(values: FloatArray, rows: slice) -> tuple[float, int]:
    """Mean of the finite values in ``rows`` after the first 40 % of them; and the index of the tail start."""
    idx = rows.start + np.flatnonzero(np.isfinite(values[rows]))
    tail = idx[int(_TAIL * len(idx)):]
    return (float(np.mean(values[tail])) if len(tail) else math.nan), (int(tail[0]) if len(tail) else -1)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def compute_second_opinions(run: Run, config: Mapping[str, Any], method: str, compare: bool, pose_t: IntArray,
                            position: FloatArray, wrench_t: IntArray, force: FloatArray,
                            contacts: Sequence[ContactInterval], windows: Sequence[tuple[int, int | None]],
                            geometries: Sequence[ContactGeometry], ekf: ObserverResult,
                            warnings: list[str]) -> SecondOpinions | None:
    """What ``estimate_run`` calls: None for the EKF alone, else :func:`second_opinions` of the
    requested methods (``[methods]`` section of ``config``); its warnings are appended to ``warnings``."""
    from deftrack_cli.config import section

    methods = parse_methods(method, compare)
    if not methods:
        return None
    opinions = second_opinions(run, pose_t, position, wrench_t, force, contacts, windows, geometries, ekf,
                               MethodsConfig.from_config(section(config, "methods")), methods)
    warnings.extend(opinions.warnings)
    return replace(opinions, reported=method)


def second_opinions(run: Run, pose_t: IntArray, position: FloatArray, wrench_t: IntArray, force: FloatArray,
                    contacts: Sequence[ContactInterval], windows: Sequence[tuple[int, int | None]],
                    geometries: Sequence[ContactGeometry], ekf: ObserverResult, config: MethodsConfig,
                    methods: Sequence[str]) -> SecondOpinions:
    """Run ``methods`` (names of :data:`METHODS` but ``ekf``) on every contact and estimated axis.

    Parameters
    ----------
    run : the log (its metadata and truth streams give the true k, n, λ of a simulated
        Hunt-Crossley contact)
    pose_t, position : (N,) int64, (N, 3) m — the finite pose samples the EKF used
    wrench_t, force : (M,) int64, (M, 3) N — the finite wrench samples
    contacts, windows : the contacts and their estimation windows (start_ns, end_ns or None)
    geometries : the located environment of each contact (rest position, signs, bias)
    ekf : the filter's result at the pose stamps (for the comparison)
    """
    from deftrack_cli.observer.hunt_crossley import fit_hunt_crossley
    from deftrack_cli.observer.least_squares import fit_kelvin_voigt
    from deftrack_cli.observer.recursive import rls_kelvin_voigt, window_kelvin_voigt

    origin = run.start_ns
    axes = estimated_axes(geometries)
    n = len(pose_t)
    series = {m: {q: {a: np.full(n, np.nan) for a in axes} for q in ("k", "std", "d", "n")} for m in methods}
    entries: dict[str, dict[str, list[dict[str, Any]]]] = {m: {AXIS_NAMES[a]: [] for a in axes}
                                                         for m in ("ekf", *methods)}
    models: list[dict[str, Any]] = []
    hc_truth = _hunt_crossley_truth(run)
    for index, (contact, (start, end), geometry) in enumerate(zip(contacts, windows, geometries, strict=True)):
        rows = sorted_range(pose_t, start, end)
        base = {"contact": index, "start_s": (contact.start_ns - origin) * 1e-9,
                "end_s": None if contact.end_ns is None else (contact.end_ns - origin) * 1e-9}
        for a in axes:
            name = AXIS_NAMES[a]
            k_ekf, first = _tail_mean(ekf.stiffness_n_per_m[:, a], rows)
            tail = slice(first, rows.stop) if first >= 0 else slice(0, 0)
            entries["ekf"][name].append({**base, "stiffness_n_per_m": _finite(k_ekf),
                                         "stiffness_std_n_per_m": _finite(_mean(ekf.stiffness_std_n_per_m[tail, a])),
                                         "damping_ns_per_m": _finite(_mean(ekf.damping_ns_per_m[tail, a]))})
            if a not in geometry.axes:
                for m in methods:
                    entries[m][name].append({**base, "stiffness_n_per_m": None, "stiffness_std_n_per_m": None,
                                             "damping_ns_per_m": None})
                continue
            data = _axis_data(pose_t, position, wrench_t, force, start, end, geometry, a, config.rate_half_window_s)
            window_fit = None  # the sliding-window fit: a method, and what the steady stretches are cut by
            for m in methods:
                out = series[m]
                entry: dict[str, Any] = dict(base)
                if m in ("rls", "window-ls"):
                    if m == "rls":
                        k0, d0 = geometry.fitted_stiffness_n_per_m[a], geometry.fitted_damping_ns_per_m[a]
                        fit = rls_kelvin_voigt(data.t_ns, data.deformation_m, data.rate_m_s, data.force_n,
                                               memory_s=config.rls_memory_s, forgetting=config.rls_forgetting,
                                               initial_stiffness_n_per_m=float(k0) if math.isfinite(k0) else 0.0,
                                               initial_damping_ns_per_m=float(d0) if math.isfinite(d0) else 0.0)
                    else:
                        fit = window_fit = window_kelvin_voigt(data.t_ns, data.deformation_m, data.rate_m_s,
                                                               data.force_n, window_s=config.window_s)
                    for q, values in (("k", fit.stiffness_n_per_m), ("std", fit.stiffness_std_n_per_m),
                                      ("d", fit.damping_ns_per_m)):
                        _to_pose(pose_t, rows, data.t_ns, values, out[q][a])
                else:
                    if window_fit is None:
                        window_fit = window_kelvin_voigt(data.t_ns, data.deformation_m, data.rate_m_s, data.force_n,
                                                         window_s=config.window_s)
                    stretch_entries = []
                    for stretch in steady_stretches(data.t_ns, data.deformation_m, window_fit.stiffness_n_per_m,
                                                    window_fit.stiffness_std_n_per_m, config.window_s):
                        t_st, y_st, f_st = data.t_ns[stretch], data.deformation_m[stretch], data.force_n[stretch]
                        hc = fit_hunt_crossley(t_st, y_st, f_st, window_s=config.fit_window_s)
                        # eq. (6) on the same windows, for the residuals (the offset is its rest shift)
                        kv = fit_kelvin_voigt(t_st, y_st, f_st, window_s=config.fit_window_s, adapt_window=False)
                        span = {"start_s": (int(t_st[0]) - origin) * 1e-9, "end_s": (int(t_st[-1]) - origin) * 1e-9}
                        stretch_entries.append({**span, **_hc_entry(hc, kv, hc_truth, run, contact, a)})
                        models.append({**base, "axis": name, "stretch": span, **_model_comparison(hc, kv)})
                        if hc.converged and math.isfinite(hc.equivalent_stiffness_n_per_m):
                            _hunt_crossley_series(out, a, sorted_range(pose_t, int(t_st[0]), int(t_st[-1]),
                                                                       inclusive=True), position, geometry, hc)
                    # the contact's values: the last stretch's fit (the one its tail lies in), and every stretch
                    last = stretch_entries[-1] if stretch_entries else _hc_entry(
                        fit_hunt_crossley(data.t_ns[:0], data.deformation_m[:0], data.force_n[:0]),
                        fit_kelvin_voigt(data.t_ns[:0], data.deformation_m[:0], data.force_n[:0]), hc_truth, run,
                        contact, a)
                    entry.update({k: v for k, v in last.items() if k not in ("start_s", "end_s")})
                    entry["stretches"] = stretch_entries
                k_m, first_m = _tail_mean(out["k"][a], rows)
                tail_m = slice(first_m, rows.stop) if first_m >= 0 else slice(0, 0)
                entry["stiffness_n_per_m"] = _finite(k_m)
                if m == "hunt-crossley":
                    entry["stiffness_std_n_per_m"] = _finite(entry["equivalent_stiffness_std_n_per_m"] or math.nan)
                else:
                    entry["stiffness_std_n_per_m"] = _finite(_median(out["std"][a][tail_m]))
                entry["damping_ns_per_m"] = _finite(_mean(out["d"][a][tail_m]))
                entries[m][name].append(entry)
    warnings: list[str] = []
    if hc_truth is not None and methods:
        warnings.append("the simulated contact is Hunt-Crossley: the log's true stiffness is k in N/m^"
                        f"{hc_truth:g}, so truth_metrics compare unlike quantities; see methods.hunt-crossley "
                        "(its truth entries)")
    series_out = {m: MethodSeries(series[m]["k"], series[m]["std"], series[m]["d"],
                                  series[m]["n"] if m == "hunt-crossley" else {}) for m in methods}
    summary = {m: {name: {"per_contact": per} for name, per in entries[m].items()} for m in ("ekf", *methods)}
    return SecondOpinions(tuple(methods), series_out, summary, tuple(models), tuple(warnings),
                          disagreement_sigma=config.disagreement_sigma)


def _hunt_crossley_series(out: dict[str, dict[int, FloatArray]], axis: int, rows: slice, position: FloatArray,
                          geometry: ContactGeometry, hc: HuntCrossleyFit) -> None:
    """The fit's dF/dδ, its error and λ δⁿ at the depth of each pose sample of ``rows`` (and n)."""
    from deftrack_cli.observer.hunt_crossley import equivalent_stiffness

    # the depth below the fitted surface
    depth = geometry.axis_signs[axis] * (position[rows, axis] - geometry.rest_position_m[axis]) - hc.rest_shift_m
    out["k"][axis][rows] = equivalent_stiffness(depth, hc.k, hc.exponent)
    # the slope's standard error at the working point, scaled with the slope itself
    out["std"][axis][rows] = out["k"][axis][rows] * (hc.equivalent_stiffness_std_n_per_m
                                                     / hc.equivalent_stiffness_n_per_m)
    with np.errstate(invalid="ignore"):
        out["d"][axis][rows] = np.where(depth > 0, hc.damping * np.maximum(depth, 0.0) ** hc.exponent, np.nan)
    out["n"][axis][rows] = hc.exponent


def steady_stretches(t_ns: IntArray, depth_m: FloatArray, stiffness_n_per_m: FloatArray,
                     stiffness_std_n_per_m: FloatArray, window_s: float, *, significance: float = 5.0,
                     min_length_s: float = 1.0, step_fraction: float = 0.25, max_slope: float = 1.0,
                     release_fraction: float = 0.15) -> list[slice]:
    """Stretches of one contact over which the environment is taken as constant (for the per-stretch fits).

    Parameters
    ----------
    t_ns : (M,) sorted stamps [ns]; depth_m : (M,) deformation [m]
    stiffness_n_per_m, stiffness_std_n_per_m : (M,) the sliding-window Kelvin-Voigt stiffness over
        ``window_s`` [s] (trailing) and its standard error [N/m]
    significance : a change must also exceed this many combined standard errors (noise in the
        approach, where the window sees little depth, is no change of the environment)
    min_length_s : shorter stretches are dropped
    step_fraction, max_slope : a change of the environment: over one window the window stiffness
        changes by more than a factor ``1 + step_fraction``, and against the depth's change or by more
        than ``max_slope`` times its relative change (a stiffening Hunt-Crossley body has
        ``d ln K / d ln δ = n - 1 >= 0``, up to 1 for n = 2; after a step of the environment the
        controller moves the other way: softer, deeper); the window before such a change and the
        change itself belong to no stretch; nothing counts in the contact's first window
    release_fraction : unloading: after the last sample deeper than (1 - this) × the deepest one, the
        rest of the contact (the release, another branch of a hysteretic body) is left out
    """
    n = len(t_ns)
    if n < 2:
        return []
    depth = np.asarray(depth_m, dtype=np.float64)
    finite = np.isfinite(depth)
    if not finite.any() or not float(np.max(depth[finite])) > 0:  # never in the body
        return []
    deep = np.flatnonzero(finite & (depth >= (1.0 - release_fraction) * float(np.max(depth[finite]))))
    end = int(deep[-1]) + 1  # the release at the end of the contact is left out
    window_ns = int(window_s * 1e9)
    then = np.searchsorted(t_ns, t_ns - window_ns, side="left")
    with np.errstate(invalid="ignore", divide="ignore"):
        log_k = np.log(np.where(stiffness_n_per_m > 0, stiffness_n_per_m, np.nan))
        log_d = np.log(np.where(depth > 0, depth, np.nan))
        k_change, d_change = log_k - log_k[then], log_d - log_d[then]
        std = np.hypot(stiffness_std_n_per_m, stiffness_std_n_per_m[then])
        changed = ((np.abs(k_change) > math.log1p(step_fraction))
                   & (np.abs(stiffness_n_per_m - stiffness_n_per_m[then]) > significance * std)
                   & ((k_change * d_change < 0) | (np.abs(k_change) > max_slope * np.abs(d_change))))
    changed[: int(np.searchsorted(t_ns, t_ns[0] + window_ns))] = False  # the first window is not full yet
    changed[end:] = False
    flagged = np.flatnonzero(changed)
    cuts: list[tuple[int, int]] = []   # [first, last) sample ranges left out
    if len(flagged):
        breaks = np.flatnonzero(np.diff(flagged) > 1)
        for a, b in zip(np.concatenate([[0], breaks + 1]), np.concatenate([breaks, [len(flagged) - 1]]), strict=True):
            first, last = int(flagged[a]), int(flagged[b]) + 1
            cuts.append((int(np.searchsorted(t_ns, t_ns[first] - window_ns)), last))
    out: list[slice] = []
    begin = 0
    for first, last in [*cuts, (end, end)]:
        stop = min(first, end)
        if stop > begin and (t_ns[stop - 1] - t_ns[begin]) * 1e-9 >= min_length_s:
            out.append(slice(begin, stop))
        begin = max(begin, last)
    return out


def _mean(values: FloatArray) -> float:
    ok = values[np.isfinite(values)]
    return float(np.mean(ok)) if len(ok) else math.nan


def _median(values: FloatArray) -> float:
    ok = values[np.isfinite(values)]
    return float(np.median(ok)) if len(ok) else math.nan


def _hunt_crossley_truth(run: Run) -> float | None:
    """The true exponent of a simulated Hunt-Crossley contact (log metadata), else None."""
    if run.metadata.get("deftrack.contact_model") != "hunt-crossley":
        return None
    try:
        return float(run.metadata["deftrack.truth.hc_exponent"])
    except (KeyError, ValueError):
        return None


def _truth_over(run: Run, role: Role, contact: ContactInterval, axis: int) -> float | None:
    stream = run.get(role)
    if stream is None or not len(stream):
        return None
    rows = sorted_range(stream.t_ns, contact.start_ns, contact.end_ns)
    values = stream.values[rows, axis]
    return float(np.median(values)) if len(values) else None


def _hc_entry(hc: HuntCrossleyFit, kv: KelvinVoigtFit, truth_exponent: float | None, run: Run, contact: ContactInterval,
              axis: int) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "k": _finite(hc.k), "k_std": _finite(hc.k_std), "exponent": _finite(hc.exponent),
        "exponent_std": _finite(hc.exponent_std), "lambda": _finite(hc.damping), "lambda_std": _finite(hc.damping_std),
        "rest_shift_m": _finite(hc.rest_shift_m), "rest_shift_std_m": _finite(hc.rest_shift_std_m),
        "working_deformation_m": _finite(hc.working_deformation_m),
        "equivalent_stiffness_n_per_m": _finite(hc.equivalent_stiffness_n_per_m),
        "equivalent_stiffness_std_n_per_m": _finite(hc.equivalent_stiffness_std_n_per_m),
        "equivalent_damping_ns_per_m": _finite(hc.equivalent_damping_ns_per_m),
        "residual_rms_n": _finite(hc.residual_rms_n), "kelvin_voigt_residual_rms_n": _finite(kv.window_residual_rms_n),
        "converged": hc.converged, "units": {"k": f"N/m^{hc.exponent:.3g}", "lambda": f"N·s/m^{hc.exponent + 1:.3g}"},
    }
    if truth_exponent is not None:
        k_true = _truth_over(run, Role.TRUTH_STIFFNESS, contact, axis)
        lam_true = _truth_over(run, Role.TRUTH_DAMPING, contact, axis)
        depth = hc.working_deformation_m
        entry["truth"] = {"k": k_true, "exponent": truth_exponent, "lambda": lam_true,
                          "equivalent_stiffness_n_per_m": None if k_true is None or not depth > 0 else
                          truth_exponent * k_true * depth ** (truth_exponent - 1.0)}
    return entry


def _model_comparison(hc: HuntCrossleyFit, kv: KelvinVoigtFit) -> dict[str, Any]:
    """Which contact model fits the window means better: residuals and BIC (B ln(RSS/B) + p ln B)."""
    windows = hc.windows

    def bic(rms: float, params: int) -> float:
        return windows * math.log(max(rms, 1e-300) ** 2) + params * math.log(max(windows, 1))

    out: dict[str, Any] = {"windows": windows, "kelvin_voigt_residual_rms_n": _finite(kv.window_residual_rms_n),
                           "hunt_crossley_residual_rms_n": _finite(hc.residual_rms_n), "better_model": None}
    if math.isfinite(kv.window_residual_rms_n) and math.isfinite(hc.residual_rms_n) and windows > 0:
        # parameters: K, D, c against k, n, λ (and the rest shift when it was fitted)
        kv_bic, hc_bic = bic(kv.window_residual_rms_n, 3), bic(hc.residual_rms_n, 4 if hc.rest_shift_std_m > 0 else 3)
        out["bic_difference"] = kv_bic - hc_bic   # > 0: Hunt-Crossley better
        out["better_model"] = "hunt-crossley" if hc_bic < kv_bic else "kelvin-voigt"
    return out


def _disagreements(entries: Mapping[str, Mapping[str, list[dict[str, Any]]]], methods: Sequence[str],
                   sigma: float) -> list[Check]:
    """Each method's per-contact stiffness against the EKF's (:func:`deftrack_cli.checks.estimators_disagree`)."""
    out: list[Check] = []
    for m in methods:
        for name, per in entries[m].items():
            for mine, ekf in zip(per, entries["ekf"][name], strict=True):
                values = (mine.get("stiffness_n_per_m"), mine.get("stiffness_std_n_per_m"),
                          ekf.get("stiffness_n_per_m"), ekf.get("stiffness_std_n_per_m"))
                if any(v is None for v in values):
                    continue
                k_m, u_m, k_e, u_e = (float(v) for v in values if v is not None)
                found = estimators_disagree(name, f"in the contact at {mine['start_s']:.3f} s", k_e, u_e, k_m, u_m,
                                            sigmas=sigma, floor=0.0, other=m)
                if found is not None:
                    out.append(found)
    return out


def _num(value: Any, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, fmt)


def format_methods(summary: Mapping[str, Any]) -> list[str]:
    """Lines of the short summary for the ``methods`` and ``models`` entries (none when absent)."""
    methods = summary.get("methods")
    if not methods:
        return []
    lines = ["", f"methods (same contact geometry; reported: {summary.get('method', 'ekf')}):",
             f"  {'method':<14}{'axis':<5}{'contact s':>10}{'stiffness N/m':>15}{'± std':>10}{'damping N·s/m':>15}"]
    for method, axes in methods.items():
        for name, axis in axes.items():
            for entry in axis["per_contact"][:4]:
                line = (f"  {method:<14}{name:<5}{_num(entry['start_s'], '.3f'):>10}"
                        f"{_num(entry['stiffness_n_per_m'], '.1f'):>15}"
                        f"{_num(entry['stiffness_std_n_per_m'], '.1f'):>10}"
                        f"{_num(entry['damping_ns_per_m'], '.2f'):>15}")
                if method == "hunt-crossley" and entry.get("exponent") is not None:
                    line += (f"   k {_num(entry['k'], '.4g')} ± {_num(entry['k_std'], '.2g')} "
                             f"{entry['units']['k']}, n {_num(entry['exponent'], '.3f')} ± "
                             f"{_num(entry['exponent_std'], '.3f')}, λ {_num(entry['lambda'], '.3g')} ± "
                             f"{_num(entry['lambda_std'], '.2g')} (dF/dδ at δ = "
                             f"{_num(entry['working_deformation_m'] * 1e3, '.2f')} mm)")
                lines.append(line)
    for model in summary.get("models") or []:
        span = model.get("stretch") or {"start_s": model["start_s"], "end_s": None}
        lines.append(f"  contact model, axis {model['axis']}, {span['start_s']:.3f}-{_num(span['end_s'], '.3f')} s: "
                     "residual Kelvin-Voigt "
                     f"{_num(model['kelvin_voigt_residual_rms_n'], '.4f')} N, Hunt-Crossley "
                     f"{_num(model['hunt_crossley_residual_rms_n'], '.4f')} N (window means): "
                     + (f"{model['better_model']} fits better" if model["better_model"] else "no comparison"))
    return lines
