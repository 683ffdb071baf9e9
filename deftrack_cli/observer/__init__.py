"""The environment observer: per-axis EKF of the paper, section II-C, eqs. (6)-(15).

``run_observer`` processes a whole log offline (numba kernel, or the numpy reference with
``backend="numpy"``); ``OnlineObserver`` is the step-wise form the simulator calls every sample.
Both use the same compiled functions of :mod:`deftrack_cli.observer.kernel`.

Pose and wrench samples each update the filter at their own timestamp (asynchronous sequential
scalar updates, merged in time order, a pose sample first on equal stamps); the covariance is
propagated over the exact interval between consecutive samples.  Axes that are not estimated,
and times outside contact, give NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from deftrack_cli.config import known_fields, vector3
from deftrack_cli.contact import ContactGeometry
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import FloatArray, IntArray, median_period

__all__ = ["ObserverConfig", "ObserverResult", "OnlineObserver", "merge_events", "run_observer", "warm_up_kernel"]


@dataclass(frozen=True, eq=False)
class ObserverConfig:
    """Section ``[observer]``; all SI.

    Parameters
    ----------
    position_variance_m2 : variance of the position (deformation) measurement, W_p of (11) [m²]
    force_variance_n2 : variance of the force measurement, W_f of (11) [N²]
    process_psd : (4,) diagonal of V in (15): ν_x [N²/s], ν_K [(N/m)²/s], ν_D [(N·s/m)²/s], ν_f [N²/s]
    initial_stiffness_n_per_m : (3,) K_e at filter start when the rest-position fit gives none
    initial_damping_ns_per_m : (3,) D_e at filter start
    initial_stiffness_std_n_per_m, initial_damping_std_ns_per_m : prior spreads at start
    min_stiffness_n_per_m, min_damping_ns_per_m : projection bounds (K_e, D_e stay positive)
    start_from_fit : start K_e and D_e from the onset / whole-contact fits when available
    rest_offset_std_m : prior spread of the rest-position offset state b [m]; 0 fixes the rest
        position where the contact detector put it (the paper's four-state filter)
    rest_offset_psd_m2_per_s : random-walk density of b [m²/s] (0: constant rest position)
    relative_stiffness_noise : ν_K multiplies K_e (dK_e/dt = K_e ν_K, G_a[1,1] = K_e in eq. 14), so
        ``process_psd[1]`` is in 1/s: stiffness changes are relative, as between 500 and 5000 N/m
    stiffness_noise_floor_n_per_m : G_a[1,1] = max(K_e, this) with relative noise, so that K̂_e at
        its projection bound still moves [N/m]
    step_nis_ratio : step detection (0 = off, the paper's filter): when the mean NIS over
        ``step_short_s`` exceeds this × its mean over ``step_long_s``, the stiffness variance is
        raised to at least (``step_stiffness_fraction`` K̂_e)², at most once per ``step_hold_s``
    smoothing : offline, also run the filter backwards in time and report the variance-weighted mean
        of both passes as the stiffness (two-filter smoothing: no lag; the forward, causal estimate is
        kept as ``ObserverResult.stiffness_causal_n_per_m`` for the control-law replay)
    """

    position_variance_m2: float = 4e-10
    force_variance_n2: float = 0.0225
    process_psd: FloatArray = field(default_factory=lambda: np.array([0.01, 0.2, 0.0, 10.0]))
    initial_stiffness_n_per_m: FloatArray = field(default_factory=lambda: np.full(3, 1000.0))
    initial_damping_ns_per_m: FloatArray = field(default_factory=lambda: np.full(3, 20.0))
    initial_stiffness_std_n_per_m: float = 2000.0
    initial_damping_std_ns_per_m: float = 0.01
    min_stiffness_n_per_m: float = 1.0
    min_damping_ns_per_m: float = 0.1
    start_from_fit: bool = True
    rest_offset_std_m: float = 0.0
    rest_offset_psd_m2_per_s: float = 0.0
    relative_stiffness_noise: bool = True
    stiffness_noise_floor_n_per_m: float = 100.0
    step_nis_ratio: float = 4.0
    step_short_s: float = 0.02
    step_long_s: float = 1.0
    step_stiffness_fraction: float = 0.3
    step_hold_s: float = 0.1
    smoothing: bool = True

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> ObserverConfig:
        values = dict(section)
        try:
            psd = np.asarray(values.pop("process_psd", [0.01, 0.2, 0.0, 10.0]), dtype=np.float64)
            if psd.shape != (4,) or not np.isfinite(psd).all() or (psd < 0).any():
                raise ValueError
        except (TypeError, ValueError):
            raise ConfigError("[observer] process_psd must be 4 non-negative numbers "
                              "[ν_x, ν_K, ν_D, ν_f]") from None
        kwargs: dict[str, Any] = known_fields(cls, values)
        for key in ("initial_stiffness_n_per_m", "initial_damping_ns_per_m"):
            if key in kwargs:
                kwargs[key] = vector3(kwargs[key], f"[observer] {key}")
        config = cls(process_psd=psd, **kwargs)
        scalars = (config.position_variance_m2, config.force_variance_n2, config.initial_stiffness_std_n_per_m,
                   config.initial_damping_std_ns_per_m, config.min_stiffness_n_per_m, config.min_damping_ns_per_m)
        if not all(np.isfinite(v) and v > 0 for v in scalars):
            raise ConfigError("[observer] variances, initial spreads and minimum stiffness/damping must be > 0")
        if config.step_nis_ratio < 0 or config.stiffness_noise_floor_n_per_m < 0 or not all(
                v > 0 for v in (config.step_short_s, config.step_long_s, config.step_stiffness_fraction)) \
                or config.step_hold_s < 0:
            raise ConfigError("[observer] step_nis_ratio, stiffness_noise_floor_n_per_m and step_hold_s must be "
                              ">= 0, step_short_s, step_long_s and step_stiffness_fraction > 0")
        if config.rest_offset_std_m < 0 or config.rest_offset_psd_m2_per_s < 0:
            raise ConfigError("[observer] rest_offset_std_m and rest_offset_psd_m2_per_s must be >= 0")
        if (config.initial_stiffness_n_per_m <= 0).any() or (config.initial_damping_ns_per_m <= 0).any():
            raise ConfigError("[observer] initial stiffness and damping must be > 0")
        return config

    def params(self, axis: int, stiffness0_n_per_m: float | None = None,
               damping0_ns_per_m: float | None = None) -> FloatArray:
        """Kernel parameter vector of one axis (see :mod:`deftrack_cli.observer.kernel`)."""
        k0 = float(self.initial_stiffness_n_per_m[axis])
        if stiffness0_n_per_m is not None and np.isfinite(stiffness0_n_per_m) and stiffness0_n_per_m > 0:
            k0 = float(stiffness0_n_per_m)
        d0 = float(self.initial_damping_ns_per_m[axis])
        if damping0_ns_per_m is not None and np.isfinite(damping0_ns_per_m) and damping0_ns_per_m > 0:
            d0 = float(damping0_ns_per_m)
        return np.array([self.position_variance_m2, self.force_variance_n2, *self.process_psd, k0,
                         d0, self.initial_stiffness_std_n_per_m,
                         self.initial_damping_std_ns_per_m, self.min_stiffness_n_per_m,
                         self.min_damping_ns_per_m, self.rest_offset_std_m, self.rest_offset_psd_m2_per_s,
                         1.0 if self.relative_stiffness_noise else 0.0, self.stiffness_noise_floor_n_per_m,
                         self.step_nis_ratio, self.step_short_s, self.step_long_s, self.step_stiffness_fraction,
                         self.step_hold_s],
                        dtype=np.float64)

    @staticmethod
    def time_reversed(params: FloatArray) -> FloatArray:
        """:meth:`params` for the filter on time-reversed streams: eq. (6)'s damping force D_e ẋ_e turns
        into -D_e ẋ_e there, so the initial damping is negated and its lower bound lifted."""
        out = params.copy()
        out[7] = -params[7]      # initial D_e (see the order in params)
        out[11] = -np.inf        # min_damping_ns_per_m
        return out

    def params_for(self, geometry: ContactGeometry, axis: int) -> FloatArray:
        """:meth:`params` of one axis, started from the located environment's fits when configured."""
        if not self.start_from_fit:
            return self.params(axis)
        return self.params(axis, geometry.fitted_stiffness_n_per_m[axis], geometry.fitted_damping_ns_per_m[axis])


@dataclass(frozen=True, eq=False)
class Restart:
    """A (re)start of one axis' filter: at contact onset or after a numerical breakdown."""

    t_ns: int
    axis: int
    reason: str  # "contact" or "breakdown"


@dataclass(frozen=True, eq=False)
class ObserverResult:
    """Posterior estimates after each pose sample, shape (N, 3) per quantity (NaN: not estimated).

    ``stiffness_n_per_m``, ``stiffness_std_n_per_m``, ``damping_ns_per_m``, ``damping_std_ns_per_m``,
    ``deformation_m`` (Δx̂_e, positive into the environment), ``force_n`` (f̂, on the environment,
    positive into it), ``rest_offset_m`` (b̂: add ``axis_signs * b̂`` to the located rest position to
    get the refined one).  ``nis_position`` / ``nis_force``: normalised innovations squared of every
    update, per estimated axis (1-D arrays, dimensionless).
    """

    t_ns: IntArray
    stiffness_n_per_m: FloatArray
    stiffness_std_n_per_m: FloatArray
    damping_ns_per_m: FloatArray
    damping_std_ns_per_m: FloatArray
    deformation_m: FloatArray
    force_n: FloatArray
    rest_offset_m: FloatArray
    nis_position: dict[int, FloatArray]
    nis_force: dict[int, FloatArray]
    restarts: tuple[Restart, ...]
    saturated_intervals: tuple[tuple[int, int], ...] = ()  # (first_ns, last_ns) of force plateaus skipped
    saturated_samples: int = 0  # wrench samples left out because the sensor was clipping
    nonfinite_samples: int = 0  # pose/wrench samples with NaN/inf treated as missing measurements
    # the forward pass's K̂_e (what a controller running the filter had) when ``stiffness_n_per_m`` is smoothed
    stiffness_causal_n_per_m: FloatArray | None = None


def merge_events(pose_t_ns: IntArray, wrench_t_ns: IntArray) -> tuple[IntArray, Any, IntArray, IntArray]:
    """Time-ordered merge of pose and wrench stamps (a pose first on equal stamps).

    Returns
    -------
    t_ns : (M,) int64; kind : (M,) int8 (0 pose, 1 wrench); index : (M,) row in its own stream;
    pose_row : (M,) the pose row for pose events, -1 for wrench events.
    """
    n_p, n_w = len(pose_t_ns), len(wrench_t_ns)
    pose_t_ns, wrench_t_ns = np.asarray(pose_t_ns, np.int64), np.asarray(wrench_t_ns, np.int64)
    if (pose_t_ns[1:] >= pose_t_ns[:-1]).all() and (wrench_t_ns[1:] >= wrench_t_ns[:-1]).all():
        # both sorted (what the readers give): place each stream by binary search, no sort of the union
        at_p = np.arange(n_p) + np.searchsorted(wrench_t_ns, pose_t_ns, side="left")  # pose first on ties
        at_w = np.arange(n_w) + np.searchsorted(pose_t_ns, wrench_t_ns, side="right")
        t_merged = np.empty(n_p + n_w, dtype=np.int64)
        t_merged[at_p], t_merged[at_w] = pose_t_ns, wrench_t_ns
        kind_merged = np.ones(n_p + n_w, dtype=np.int8)
        kind_merged[at_p] = 0
        index_merged = np.empty(n_p + n_w, dtype=np.int64)
        index_merged[at_p], index_merged[at_w] = np.arange(n_p), np.arange(n_w)
        row = np.full(n_p + n_w, -1, dtype=np.int64)
        row[at_p] = np.arange(n_p)
        return t_merged, kind_merged, index_merged, row
    t_all = np.concatenate([pose_t_ns, wrench_t_ns])
    kind = np.concatenate([np.zeros(n_p, np.int8), np.ones(n_w, np.int8)])
    index = np.concatenate([np.arange(n_p), np.arange(n_w)])
    order = np.lexsort((kind, t_all))
    kind = kind[order]
    index = index[order]
    pose_row = np.where(kind == 0, index, -1).astype(np.int64, copy=False)
    return t_all[order], kind, index.astype(np.int64, copy=False), pose_row


def _active_mask(t_ns: IntArray, windows: Sequence[tuple[int, int | None]] | None) -> Any:
    if windows is None:
        return np.ones(len(t_ns), dtype=np.bool_)
    active = np.zeros(len(t_ns), dtype=np.bool_)
    for start, end in windows:
        sel = t_ns >= start
        if end is not None:
            sel &= t_ns < end
        active |= sel
    return active


AxisRunner = Callable[[int, FloatArray, FloatArray, ContactGeometry, FloatArray, list[FloatArray]],
                      tuple[FloatArray, FloatArray, list[Restart]]]


def _streams_runner(pose_t_ns: IntArray, wrench_t_ns: IntArray,
                    windows: Sequence[tuple[int, int | None]] | None) -> AxisRunner:
    """Per-axis runs of the compiled kernel on the two streams, merged inside the kernel.

    The runner takes (axis, position (N, 3), force (M, 3), geometry, params, output columns
    [x, k, d, f, b, var_k, var_d]) and returns the finite NIS of the pose and wrench updates and the
    restarts.  Unsorted streams are sorted here (stably: the order of :func:`merge_events`).
    """
    from deftrack_cli.observer import kernel

    def order(t_ns: IntArray) -> Any:
        return None if (t_ns[1:] >= t_ns[:-1]).all() else np.argsort(t_ns, kind="stable")

    order_p, order_w = order(pose_t_ns), order(wrench_t_ns)
    # contiguous stamps (a thinned stream is a strided view) and read-only inputs (a Stream's arrays
    # are; numba types writable ones apart): one compiled specialisation for every call
    pose_t = _readonly(np.ascontiguousarray(pose_t_ns if order_p is None else pose_t_ns[order_p]))
    wrench_t = _readonly(np.ascontiguousarray(wrench_t_ns if order_w is None else wrench_t_ns[order_w]))
    rows = np.zeros(0, np.int64) if order_p is None else order_p.astype(np.int64)
    spans = [(np.iinfo(np.int64).min, None)] if windows is None else list(windows)
    starts = np.array([w[0] for w in spans], dtype=np.int64)
    ends = np.array([np.iinfo(np.int64).max if w[1] is None else w[1] for w in spans], dtype=np.int64)
    run: Any = kernel.run_axis_streams  # numba's Dispatcher hides the signature from mypy

    def runner(axis: int, position_m: FloatArray, force_n: FloatArray, geometry: ContactGeometry,
               params: FloatArray, columns: list[FloatArray]) -> tuple[FloatArray, FloatArray, list[Restart]]:
        position = _readonly(position_m[:, axis] if order_p is None else position_m[order_p, axis])
        force = _readonly(force_n[:, axis] if order_w is None else force_n[order_w, axis])
        nis_pose, nis_wrench = np.empty(len(pose_t)), np.empty(len(wrench_t))
        codes_pose, codes_wrench = np.empty(len(pose_t), np.int8), np.empty(len(wrench_t), np.int8)
        run(pose_t, position, float(geometry.rest_position_m[axis]), float(geometry.axis_signs[axis]), wrench_t,
            force, float(geometry.bias_n[axis]), float(geometry.force_sign * geometry.axis_signs[axis]), starts,
            ends, params, rows, *columns, nis_pose, nis_wrench, codes_pose, codes_wrench)
        restarts = [Restart(int(stamps[i]), axis, "contact" if codes[i] == 1 else "breakdown")
                    for stamps, codes in ((pose_t, codes_pose), (wrench_t, codes_wrench))
                    for i in np.flatnonzero(codes)]
        return nis_pose[np.isfinite(nis_pose)], nis_wrench[np.isfinite(nis_wrench)], restarts

    return runner


def _readonly(values: Any) -> Any:
    """A read-only view of ``values`` (no copy)."""
    view = values.view()
    view.flags.writeable = False
    return view


def warm_up_kernel() -> None:
    """Load the offline kernel from numba's cache (~1-2 s in a fresh process) on a tiny input of the
    array layouts :func:`run_observer` passes; ``estimate`` calls it in a thread while the log is read."""
    from deftrack_cli.observer import kernel

    stamps = _readonly(np.arange(2, dtype=np.int64))
    samples = np.zeros((2, 3))
    columns = [np.full((2, 3), np.nan)[:, 0] for _ in range(7)]
    no_window = np.zeros(0, dtype=np.int64)
    run: Any = kernel.run_axis_streams
    run(stamps, _readonly(samples[:, 0]), 0.0, 1.0, stamps, _readonly(samples[:, 1]), 0.0, 1.0, no_window, no_window,
        ObserverConfig().params(0), np.zeros(0, np.int64), *columns, np.empty(2), np.empty(2), np.empty(2, np.int8),
        np.empty(2, np.int8))


def _merged_runner(pose_t_ns: IntArray, wrench_t_ns: IntArray,
                   windows: Sequence[tuple[int, int | None]] | None) -> AxisRunner:
    """:func:`_streams_runner` for the numpy reference, on the merged event sequence (one axis at a time)."""
    from deftrack_cli.observer import model

    t_all, kind, index, pose_row = merge_events(pose_t_ns, wrench_t_ns)
    active = _active_mask(t_all, windows)
    is_pose = kind == 0
    pose_ev, wrench_ev = np.flatnonzero(is_pose), np.flatnonzero(~is_pose)
    pose_idx, wrench_idx = index[pose_ev], index[wrench_ev]
    z = np.empty(len(t_all), dtype=np.float64)

    def runner(axis: int, position_m: FloatArray, force_n: FloatArray, geometry: ContactGeometry,
               params: FloatArray, columns: list[FloatArray]) -> tuple[FloatArray, FloatArray, list[Restart]]:
        # ContactGeometry.deformation_m / environment_force_n, one axis at a time (no (N, 3) copies)
        with np.errstate(over="ignore", invalid="ignore"):
            z[pose_ev] = (position_m[pose_idx, axis] - geometry.rest_position_m[axis]) * geometry.axis_signs[axis]
            z[wrench_ev] = (force_n[wrench_idx, axis] - geometry.bias_n[axis]) * (
                geometry.force_sign * geometry.axis_signs[axis])
        states, variances, nis, codes = model.run_axis(t_all, kind, z, active, pose_row, len(pose_t_ns), params)
        for j, column in enumerate(columns[:5]):
            column[:] = states[:, j]
        columns[5][:], columns[6][:] = variances[:, 1], variances[:, 2]
        restarts = [Restart(int(t_all[i]), axis, "contact" if codes[i] == 1 else "breakdown")
                    for i in np.flatnonzero(codes)]
        return nis[pose_ev][np.isfinite(nis[pose_ev])], nis[wrench_ev][np.isfinite(nis[wrench_ev])], restarts

    return runner


def run_observer(pose_t_ns: IntArray, position_m: FloatArray, wrench_t_ns: IntArray, force_n: FloatArray,
                 geometry: ContactGeometry, config: ObserverConfig, *,
                 windows: Sequence[tuple[int, int | None]] | None = None,
                 backend: str = "numba", skip_saturated: bool = True, smooth: bool | None = None) -> ObserverResult:
    """Run the EKF over a whole log.

    Parameters
    ----------
    pose_t_ns : (N,) int64; position_m : (N, 3) m — measured tool position
    wrench_t_ns : (M,) int64; force_n : (M, 3) N — logged force (converted with ``geometry``)
    geometry : rest position, axes, signs (from :func:`deftrack_cli.contact.locate_environment`)
    windows : (start_ns, end_ns | None) contact windows; the filter (re)starts at each start and
        gives NaN outside; None = active over the whole log
    backend : ``"numba"`` (default) or ``"numpy"`` (the readable reference, slow)
    skip_saturated : leave out wrench samples on a saturation plateau
        (:func:`deftrack_cli.contact.saturation_mask`) and the pose samples during them (the filter
        holds its estimate there); they are counted in the result
    smooth : run the backward pass too (two-filter smoothing); None: ``config.smoothing``

    NaN/inf samples are missing measurements (the filter only predicts over them); a numerical
    breakdown restarts the filter (``Restart.reason == "breakdown"``), so estimates stay finite.
    """
    from deftrack_cli.contact import flagged_intervals, saturation_mask

    pose_t_ns = np.asarray(pose_t_ns, dtype=np.int64)
    wrench_t_ns = np.asarray(wrench_t_ns, dtype=np.int64)
    position_m = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    force_n = np.asarray(force_n, dtype=np.float64).reshape(-1, 3)
    nonfinite = int((~np.isfinite(position_m).all(axis=1)).sum() + (~np.isfinite(force_n).all(axis=1)).sum())
    saturated = (saturation_mask(force_n[:, list(geometry.axes)]) if skip_saturated and geometry.axes
                 else np.zeros(len(force_n), dtype=np.bool_))  # only the estimated axes' components matter
    saturated_intervals = flagged_intervals(wrench_t_ns, saturated)
    if saturated.any():
        # missing measurements for the kernel (predict only); the pose samples of a clipped stretch
        # go too: with the force unknown, position updates alone drag K_e through P's correlations
        force_n = force_n.copy()
        force_n[saturated] = np.nan
        position_m = position_m.copy()
        for first, last in saturated_intervals:
            position_m[(pose_t_ns >= first) & (pose_t_ns <= last)] = np.nan
    if backend not in ("numba", "numpy"):
        raise ValueError(f"unknown backend {backend!r}")
    axes = list(geometry.axes)
    params = {a: config.params_for(geometry, a) for a in axes}
    out, done = _filter_pass(pose_t_ns, position_m, wrench_t_ns, force_n, geometry, params, windows, backend)
    nis_p = {axis: d[0] for axis, d in zip(axes, done, strict=True)}
    nis_f = {axis: d[1] for axis, d in zip(axes, done, strict=True)}
    restarts = [r for d in done for r in d[2]]
    restarts.sort(key=lambda r: (r.t_ns, r.axis))
    causal = None
    if (config.smoothing if smooth is None else smooth) and axes and len(pose_t_ns) > 1:
        causal = out["k"].copy()
        _smooth_backwards(out, pose_t_ns, position_m, wrench_t_ns, force_n, geometry, config, params, windows,
                          backend)
    return ObserverResult(pose_t_ns, out["k"], out["ks"], out["d"], out["ds"], out["x"], out["f"], out["b"], nis_p,
                          nis_f, tuple(restarts), saturated_intervals, int(saturated.sum()), nonfinite, causal)




def _filter_pass(pose_t_ns: IntArray, position_m: FloatArray, wrench_t_ns: IntArray, force_n: FloatArray,
                 geometry: ContactGeometry, params: dict[int, FloatArray],
                 windows: Sequence[tuple[int, int | None]] | None,
                 backend: str) -> tuple[dict[str, FloatArray], list[tuple[FloatArray, FloatArray, list[Restart]]]]:
    """One run of the filter over the streams: (N, 3) columns x, k, d, f, b and the standard deviations
    ks, ds, and per estimated axis (NIS of pose updates, NIS of wrench updates, restarts)."""
    n = len(pose_t_ns)
    out = {name: np.full((n, 3), np.nan) for name in ("k", "ks", "d", "ds", "x", "f", "b")}
    runner = (_streams_runner if backend == "numba" else _merged_runner)(pose_t_ns, wrench_t_ns, windows)

    def one_axis(axis: int) -> tuple[FloatArray, FloatArray, list[Restart]]:
        columns = [out[name][:, axis] for name in ("x", "k", "d", "f", "b", "ks", "ds")]
        done = runner(axis, position_m, force_n, geometry, params[axis], columns)
        np.sqrt(columns[5], out=columns[5])  # variances -> standard deviations, in place
        np.sqrt(columns[6], out=columns[6])
        return done

    axes = list(geometry.axes)
    if backend == "numba" and len(axes) > 1:
        # the compiled kernel releases the GIL: the axes are independent filters, one thread each
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(axes)) as pool:
            done = list(pool.map(one_axis, axes))
    else:
        done = [one_axis(axis) for axis in axes]
    return out, done


def _smooth_backwards(out: dict[str, FloatArray], pose_t_ns: IntArray, position_m: FloatArray, wrench_t_ns: IntArray,
                      force_n: FloatArray, geometry: ContactGeometry, config: ObserverConfig,
                      params: dict[int, FloatArray], windows: Sequence[tuple[int, int | None]] | None,
                      backend: str) -> None:
    """Replace ``out``'s stiffness by the two-filter smoothed one, in place.

    The same filter runs on the time-reversed streams: reversing time turns eq. (6)'s damping force
    D_e ẋ_e into -D_e ẋ_e, so the backward pass holds -D_e (no lower bound on D there) and is
    otherwise the same model.  At each pose sample the forward and backward K̂_e are averaged with
    weights inverse to their variances: the lag of each pass cancels, and after a detected step the
    pass that has just inflated its variance gives way to the other.
    """
    end = int(max(pose_t_ns[-1], wrench_t_ns[-1] if len(wrench_t_ns) else pose_t_ns[-1])) + 1
    mirror = int(pose_t_ns[0]) + end  # t -> mirror - t keeps the stamps positive and in the same span
    spans = [(None, None)] if windows is None else list(windows)
    # [s, e) forwards is (mirror - e, mirror - s] backwards: in half-open integer ranges,
    # [mirror - e + 1, mirror - s + 1)
    reversed_windows: list[tuple[int, int | None]] = [
        (mirror - (end if e is None else int(e)) + 1, None if s is None else mirror - int(s) + 1) for s, e in spans]
    if windows is None:
        reversed_windows = [(mirror - end + 1, None)]
    back_params = {a: ObserverConfig.time_reversed(p) for a, p in params.items()}
    back, _ = _filter_pass(mirror - pose_t_ns[::-1], position_m[::-1], mirror - wrench_t_ns[::-1], force_n[::-1],
                           geometry, back_params, reversed_windows[::-1], backend)
    # each pass starts where its contact window starts in its own time: the forward one at the onset,
    # the backward one at the contact's end; a pass in its first _START_UP_S has not converged yet
    trust_f, trust_b = _start_up_trust(pose_t_ns, spans, end)
    deformation = geometry.deformation_m(position_m)
    force_at_pose = geometry.environment_force_n(np.column_stack(
        [np.interp(pose_t_ns.astype(np.float64), wrench_t_ns.astype(np.float64), force_n[:, a]) if len(wrench_t_ns)
         else np.full(len(pose_t_ns), np.nan) for a in range(3)]))
    for a in geometry.axes:
        kf, sf = out["k"][:, a], out["ks"][:, a]
        kb, sb = back["k"][::-1, a], back["ks"][::-1, a]
        vf, vb = sf * sf, sb * sb
        both = np.isfinite(kf) & np.isfinite(kb) & (vf > 0) & (vb > 0)
        weight = np.where(both, vb / np.where(both, vf + vb, 1.0), 1.0)
        # right after a step each pass lags until its step detector fires, its variance not yet raised:
        # the pass whose K̂ explains the local force better weighs more (the squared misfit of eq. 6 over
        # 10 ms); in steady stretches and on a smooth change both explain it alike and are averaged
        floor = 0.01 * config.force_variance_n2  # keeps a noiseless log's misfits apart from zero
        misfit_f = _local_misfit(pose_t_ns, deformation[:, a], force_at_pose[:, a], kf, out["d"][:, a]) + floor
        misfit_b = _local_misfit(pose_t_ns, deformation[:, a], force_at_pose[:, a], kb, out["d"][:, a]) + floor
        ok = both & np.isfinite(misfit_f) & np.isfinite(misfit_b)
        inv_f = np.where(ok, trust_f / np.where(ok, vf * misfit_f * misfit_f, 1.0), 0.0)
        inv_b = np.where(ok, trust_b / np.where(ok, vb * misfit_b * misfit_b, 1.0), 0.0)
        weight = np.where(ok, inv_f / np.where(ok, inv_f + inv_b, 1.0), weight)
        weight = _moving_mean(pose_t_ns, weight)  # no single-sample flips between the passes
        out["k"][:, a] = np.where(both, weight * kf + (1.0 - weight) * kb, kf)
        out["ks"][:, a] = np.where(both, np.sqrt(weight * weight * vf + (1.0 - weight) ** 2 * vb), sf)


_MISFIT_S = 0.03  # the local force misfit of a pass is averaged over this long


_START_UP_S = 0.5  # a pass is trusted fully this long after its (re)start (the paper's estimation delay)


def _start_up_trust(t_ns: IntArray, spans: Sequence[tuple[int | None, int | None]],
                    end_ns: int) -> tuple[FloatArray, FloatArray]:
    """(N,) weights in [0.01, 1] of the forward and the backward pass: how long each has been running
    at each pose sample, relative to ``_START_UP_S`` (squared: a young pass gives way quickly)."""
    age_f = np.full(len(t_ns), np.inf)
    age_b = np.full(len(t_ns), np.inf)
    for s, e in spans:
        lo = int(t_ns[0]) if s is None else int(s)
        hi = end_ns if e is None else int(e)
        inside = (t_ns >= lo) & (t_ns < hi)
        age_f[inside] = (t_ns[inside] - lo) * 1e-9
        age_b[inside] = (hi - t_ns[inside]) * 1e-9
    trust_f = np.clip(age_f / _START_UP_S, 0.1, 1.0) ** 2
    trust_b = np.clip(age_b / _START_UP_S, 0.1, 1.0) ** 2
    return trust_f, trust_b


def _moving_mean(t_ns: IntArray, values: FloatArray) -> FloatArray:
    """(N,) mean of ``values`` over ``_MISFIT_S`` around each sample."""
    dt = median_period(t_ns) * 1e-9 if len(t_ns) > 1 else 1.0
    width = max(1, round(_MISFIT_S / max(dt, 1e-9)) | 1)
    if width >= len(values):
        return values
    out = _box_mean(values, width)
    out[: width // 2] = values[: width // 2]
    out[len(values) - width // 2:] = values[len(values) - width // 2:]
    return out


def _local_misfit(t_ns: IntArray, deformation_m: FloatArray, force_n: FloatArray, stiffness_n_per_m: FloatArray,
                  damping_ns_per_m: FloatArray) -> FloatArray:
    """(N,) mean squared force residual of eq. (6), f - K̂ δ - D δ̇, over ``_MISFIT_S`` around each pose sample [N²]."""
    t_s = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
    dt = median_period(t_s) if len(t_s) > 1 else 1.0
    width = min(max(3, round(_MISFIT_S / max(dt, 1e-9)) | 1), max(1, len(t_s)) | 1)
    if width > len(t_s):
        width = 1
    rate = np.gradient(deformation_m, t_s) if len(t_s) > 1 else np.zeros(len(t_s))
    rate = _box_mean(np.nan_to_num(rate), width)
    residual = force_n - stiffness_n_per_m * deformation_m - np.nan_to_num(damping_ns_per_m) * rate
    squared = np.where(np.isfinite(residual), residual * residual, 0.0)
    counts = _box_mean(np.isfinite(residual).astype(np.float64), width)
    # (a running sum's rounding can leave a hair below zero after large residuals)
    out: FloatArray = np.maximum(_box_mean(squared, width), 0.0) / np.maximum(counts, 1e-12)
    return out


def _box_mean(values: FloatArray, width: int) -> FloatArray:
    """(N,) centred mean of ``values`` (N,) over an odd ``width`` of samples, zeros beyond the ends:
    ``np.convolve(values, np.ones(width) / width, mode="same")``, from a running sum (one pass, not
    one per sample of the window)."""
    pad = np.zeros(width // 2)
    running = np.concatenate([[0.0], np.cumsum(np.concatenate([pad, values, pad]))])
    out: FloatArray = (running[width:] - running[:-width]) / width
    return out


class OnlineObserver:
    """Step-wise EKF for a running loop (the simulator): give it the samples as they arrive.

    Samples go through the compiled kernel in batches, one call per axis
    (:func:`deftrack_cli.observer.kernel.run_online_rows`): :meth:`update_rows` runs rows of
    recorded samples at once; single samples (:meth:`update_position`, :meth:`update_force`) are
    buffered until an estimate is read, :meth:`flush` is called or the buffer is full.  The result
    is the same as one filter step per sample.

    Parameters
    ----------
    config : ObserverConfig
    geometry : where deformation is measured from and which axes are estimated
    t0_ns : time the filter may start (contact onset); samples before it are only remembered
    """

    _BUFFER_SAMPLES = 4096  # buffered single samples go through the kernel at least this often

    def __init__(self, config: ObserverConfig, geometry: ContactGeometry, t0_ns: int) -> None:
        from deftrack_cli.observer import kernel

        self._k = kernel
        self.config, self.geometry, self.t0_ns = config, geometry, int(t0_ns)
        self._params = {a: config.params_for(geometry, a) for a in geometry.axes}
        self._state = {a: np.zeros(kernel.N) for a in geometry.axes}
        self._cov = {a: np.zeros((kernel.N, kernel.N)) for a in geometry.axes}
        # carried between batches, per axis: running, have deformation, have force, previous stamp;
        # and the latest deformation and force (what a restart starts from), then the step detector's means
        self._clock = {a: np.zeros(4, dtype=np.int64) for a in geometry.axes}
        self._last = {a: np.zeros(9) for a in geometry.axes}
        # ContactGeometry.deformation_m / environment_force_n of one axis, as the kernel applies them
        g = geometry
        self._geometry = {a: np.array([g.rest_position_m[a], g.axis_signs[a], g.bias_n[a],
                                       g.force_sign * g.axis_signs[a]], dtype=np.float64) for a in g.axes}
        self._ones = np.ones(0, dtype=np.bool_)
        self._pending_t: list[int] = []
        self._pending_pose: list[bool] = []
        self._pending_values: list[FloatArray] = []
        self.restarts: list[Restart] = []

    @property
    def running(self) -> bool:
        """The filter has started (and not been restarted since)."""
        self.flush()
        return any(bool(self._clock[a][0]) for a in self.geometry.axes)

    def update_position(self, t_ns: int, position_m: FloatArray) -> None:
        """Pose sample: (3,) measured tool position [m] at ``t_ns`` (a non-finite one is skipped)."""
        self._buffer(t_ns, True, position_m)

    def update_force(self, t_ns: int, force_n: FloatArray) -> None:
        """Wrench sample: (3,) logged force [N] at ``t_ns`` (same sign convention as the log)."""
        self._buffer(t_ns, False, force_n)

    def _buffer(self, t_ns: int, pose: bool, values: FloatArray) -> None:
        self._pending_t.append(int(t_ns))
        self._pending_pose.append(pose)
        self._pending_values.append(np.asarray(values, dtype=np.float64).reshape(3))
        if len(self._pending_t) >= self._BUFFER_SAMPLES:
            self.flush()

    def update_rows(self, t_ns: IntArray, position_m: FloatArray, force_n: FloatArray, position_valid: Any = None,
                    force_valid: Any = None, start: int = 0, stop: int | None = None) -> None:
        """Rows ``start`` to ``stop - 1`` of recorded samples: each a pose, then a wrench sample, at its stamp.

        t_ns : (R,) int64; position_m : (R, >=3) m; force_n : (R, >=3) N (log's sign convention), only
        the first three columns used (a recorder's pose and wrench arrays can be passed as they are);
        position_valid, force_valid : (R,) bool, False where a row has no such sample (None: all have).
        Non-finite samples are skipped, as missing measurements.
        """
        self.flush()
        stop = len(t_ns) if stop is None else stop
        if stop <= start:
            return
        if position_valid is None or force_valid is None:
            if len(self._ones) < stop:
                self._ones = np.ones(stop, dtype=np.bool_)
            position_valid = self._ones if position_valid is None else position_valid
            force_valid = self._ones if force_valid is None else force_valid
        self._run(t_ns, position_m, position_valid, force_n, force_valid, start, stop)

    def flush(self) -> None:
        """Run the buffered single samples through the filter now."""
        if not self._pending_t:
            return
        t = np.array(self._pending_t, dtype=np.int64)
        pose = np.array(self._pending_pose, dtype=np.bool_)
        values = np.array(self._pending_values, dtype=np.float64).reshape(-1, 3)
        self._pending_t, self._pending_pose, self._pending_values = [], [], []
        self._run(t, values, pose, values, ~pose, 0, len(t))

    def _run(self, t_ns: IntArray, position_m: FloatArray, position_valid: Any, force_n: FloatArray,
             force_valid: Any, start: int, stop: int) -> None:
        k = self._k
        codes = np.empty((stop - start, 2), dtype=np.int8)
        found: list[tuple[int, int, int, int]] = []  # (sample, axis order, axis, code)
        run_rows: Any = k.run_online_rows  # numba's Dispatcher hides the signature from mypy
        for order, a in enumerate(self.geometry.axes):
            if run_rows(t_ns, position_m, position_valid, force_n, force_valid, start, stop, a, self._geometry[a],
                        self.t0_ns, self._state[a], self._cov[a], self._params[a], self._clock[a], self._last[a],
                        codes):
                flat = codes.reshape(-1)
                found.extend((int(i), order, a, int(flat[i])) for i in np.flatnonzero(flat))
        for i, _, a, code in sorted(found):  # in time order (a row's pose sample first), then by axis
            reason = "contact" if code == k.RESTART_CONTACT else "breakdown"
            self.restarts.append(Restart(int(t_ns[start + i // 2]), a, reason))

    def restart(self) -> None:
        """Forget the state; the filter starts again at the next sample (contact regained)."""
        self.flush()
        for a in self.geometry.axes:
            self._clock[a][0] = 0

    def _component(self, i: int, variance: bool = False) -> FloatArray:
        self.flush()
        out = np.full(3, np.nan)
        for a in self.geometry.axes:
            if self._clock[a][0]:
                out[a] = np.sqrt(self._cov[a][i, i]) if variance else self._state[a][i]
        return out

    @property
    def stiffness_n_per_m(self) -> FloatArray:
        return self._component(1)

    @property
    def stiffness_std_n_per_m(self) -> FloatArray:
        return self._component(1, variance=True)

    @property
    def damping_ns_per_m(self) -> FloatArray:
        return self._component(2)

    @property
    def deformation_m(self) -> FloatArray:
        return self._component(0)

    @property
    def rest_offset_m(self) -> FloatArray:
        """(3,) refinement b̂ of the rest position along each axis' deformation direction [m]."""
        return self._component(4)

    @property
    def force_n(self) -> FloatArray:
        """(3,) estimated force on the environment per axis, positive into it [N]."""
        return self._component(3)
