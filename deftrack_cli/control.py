"""Deformation-tracking control law, eqs. (1)-(2) of the paper: step by step (the simulator) and replayed over a log.

Per estimated axis, in the deformation convention (positive into the environment)::

    f_d  = K̂_e x_d                      (1)  x_d: desired deformation (x_e^d - x_e)
    Δx⁰ = K_p K⁻¹ (f_d - f_e)           (2)

The law runs at its own period (10-20 ms in the paper), holding the latest estimate between
ticks (zero-order hold), and the reference pose x⁰ accumulates the updates.  Updates are returned
in the base frame: ``Δx⁰_base,a = s_a Δx⁰_a`` with ``s_a`` the sign of the normal on axis ``a``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, TypeVar

import numpy as np
from numba import njit

from deftrack_cli.config import vector3
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.timeline import first_finite_row

Value = TypeVar("Value", float, FloatArray)  # eqs. (1)-(2) on arrays, or on one axis as plain floats

METADATA_ROBOT_STIFFNESS = "deftrack.robot_stiffness_n_per_m"
METADATA_KP = "deftrack.kp"
METADATA_DEFORMATION = "deftrack.desired_deformation_m"


@dataclass(frozen=True, eq=False)
class ControlOverrides:
    """Values of the law given on the command line (``--deformation``, ``--kp``, ``--robot-stiffness``,
    ``--control-period``); None keeps the configuration / log metadata.

    Parameters
    ----------
    desired_deformation_m : x_d for every axis [m], or (3,) per axis
    kp : (3,) K_p of (2) [dimensionless]
    robot_stiffness_n_per_m : (3,) K of (2) [N/m]
    period_s : control-law period [s]
    """

    desired_deformation_m: float | Sequence[float] | None = None
    kp: Sequence[float] | None = None
    robot_stiffness_n_per_m: Sequence[float] | None = None
    period_s: float | None = None

    # field -> the option that sets it (the source the summary names)
    OPTIONS: ClassVar[dict[str, str]] = {"desired_deformation_m": "--deformation", "kp": "--kp",
               "robot_stiffness_n_per_m": "--robot-stiffness", "period_s": "--control-period"}


@dataclass(frozen=True, eq=False)
class ControlConfig:
    """Section ``[control]`` (resolved against the log's metadata by :meth:`resolve`).

    Parameters
    ----------
    period_s : control-law period [s] (the paper: 10-20 ms)
    kp : (3,) force-tracking gain K_p of (2) [dimensionless]
    robot_stiffness_n_per_m : (3,) diagonal robot stiffness K of (2) [N/m]
    desired_deformation_m : (3,) desired deformation x_d per axis, positive into the environment [m]
    sources : where each value came from (``config``, ``log metadata``, ``--deformation``)
    """

    period_s: float = 0.01
    kp: FloatArray = field(default_factory=lambda: np.ones(3))
    robot_stiffness_n_per_m: FloatArray = field(default_factory=lambda: np.full(3, 1000.0))
    desired_deformation_m: FloatArray = field(default_factory=lambda: np.full(3, 0.002))
    sources: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def resolve(cls, section: Mapping[str, Any], metadata: Mapping[str, str] | None = None,
                deformation_m: float | None = None, overrides: ControlOverrides | None = None) -> ControlConfig:
        """Build from ``[control]``; empty lists mean "from the log metadata, else the fallback".

        Keys: ``period_s``, ``kp``, ``robot_stiffness_n_per_m``, ``desired_deformation_m`` (each a
        number, 3 numbers, or ``[]``) and ``fallback_kp``, ``fallback_robot_stiffness_n_per_m``,
        ``fallback_desired_deformation_m``.  ``deformation_m`` and ``overrides`` (the command line)
        come first.
        """
        metadata = metadata or {}
        overrides = overrides or ControlOverrides()
        if deformation_m is not None:
            overrides = replace(overrides, desired_deformation_m=deformation_m)
        sources: dict[str, str] = {}
        if overrides.period_s is not None:
            period, sources["period_s"] = float(overrides.period_s), "--control-period"
        else:
            period, sources["period_s"] = float(section.get("period_s", 0.01)), "config"
        if not 0.001 <= period <= 1.0:
            where = "--control-period" if overrides.period_s is not None else "[control] period_s"
            raise ConfigError(f"{where} must be between 1 ms and 1 s (paper: 10-20 ms), got {period * 1e3:g} ms")
        values: dict[str, FloatArray] = {}
        for key, meta_key in (("kp", METADATA_KP), ("robot_stiffness_n_per_m", METADATA_ROBOT_STIFFNESS),
                              ("desired_deformation_m", METADATA_DEFORMATION)):
            configured = section.get(key, [])
            if configured not in ([], None, ""):
                values[key], sources[key] = vector3(configured, f"[control] {key}"), "config"
            elif meta_key in metadata:
                values[key] = vector3(metadata[meta_key], f"log metadata {meta_key}")
                sources[key] = f"log metadata {meta_key}"
            else:
                values[key] = vector3(section.get(f"fallback_{key}", cls._fallback(key)), f"[control] fallback_{key}")
                sources[key] = (f"default: not in the configuration or the log metadata; set it with "
                                f"{ControlOverrides.OPTIONS[key]}")
        for key in ("kp", "robot_stiffness_n_per_m", "desired_deformation_m"):
            given = getattr(overrides, key)
            if given is not None:
                option = ControlOverrides.OPTIONS[key]
                values[key], sources[key] = vector3(given, option), option
        if (values["robot_stiffness_n_per_m"] <= 0).any():
            where = sources["robot_stiffness_n_per_m"]
            raise ConfigError(f"the robot stiffness K must be > 0 on every axis (from {where})")
        return cls(period, values["kp"], values["robot_stiffness_n_per_m"], values["desired_deformation_m"],
                   sources)

    @staticmethod
    def _fallback(key: str) -> list[float]:
        return {"kp": [1.0] * 3, "robot_stiffness_n_per_m": [1000.0] * 3, "desired_deformation_m": [0.002] * 3}[key]


def force_setpoint(stiffness_n_per_m: Value, desired_deformation_m: Value) -> Value:
    """Eq. (1): f_d = K̂_e x_d, element-wise: (..., 3) arrays -> (..., 3) [N], or plain floats (one axis)."""
    return stiffness_n_per_m * desired_deformation_m  # type: ignore[return-value]


def reference_update(force_setpoint_n: Value, force_n: Value, kp: Value, robot_stiffness_n_per_m: Value) -> Value:
    """Eq. (2): Δx⁰ = K_p K⁻¹ (f_d - f_e), element-wise (diagonal gains): (..., 3) arrays [m], or plain
    floats (one axis)."""
    return kp / robot_stiffness_n_per_m * (force_setpoint_n - force_n)  # type: ignore[return-value]


class ControlLaw:
    """The law of (1)-(2) at its own period with zero-order hold of the latest estimate.

    ``step`` is called at every sample; it returns the base-frame update Δx⁰ (3,) [m] when a
    control tick is due and None otherwise.  NaN stiffness (axis not estimated) gives no update.
    """

    def __init__(self, config: ControlConfig, t0_ns: int | None = None) -> None:
        self.config = config
        self._next_ns = t0_ns
        self._period_ns = round(config.period_s * 1e9)
        self.force_setpoint_n = np.full(3, np.nan)
        self.last_update_m = np.zeros(3)
        # the gains and x_d per axis as plain floats: the law runs one axis at a time on floats (on
        # 3-vectors numpy's per-call overhead is most of a tick; the simulator calls this at 100 Hz)
        self._axis_gains = [tuple(float(v) for v in np.broadcast_to(np.asarray(g, dtype=np.float64), (3,)))
                            for g in (config.desired_deformation_m, config.kp, config.robot_stiffness_n_per_m)]

    def step(self, t_ns: int, stiffness_n_per_m: FloatArray, force_n: FloatArray,
             normal: FloatArray) -> FloatArray | None:
        """One call per sample.

        Parameters
        ----------
        t_ns : sample time
        stiffness_n_per_m : (3,) latest estimate K̂_e (NaN where not estimated)
        force_n : (3,) force on the environment per axis, positive into it [N]
        normal : (3,) direction into the environment; only the signs of its components are used
        """
        if self._next_ns is None:
            self._next_ns = int(t_ns)
        if t_ns < self._next_ns:
            return None
        while self._next_ns <= t_ns:
            self._next_ns += self._period_ns
        setpoint, update_m = [math.nan] * 3, [0.0] * 3
        measured = (np.asarray(v, dtype=np.float64).tolist() for v in (stiffness_n_per_m, force_n, normal))
        for a, (k_a, f_a, n_a, xd_a, kp_a, kr_a) in enumerate(zip(*measured, *self._axis_gains, strict=True)):
            if math.isfinite(k_a) and math.isfinite(f_a):
                setpoint[a] = f_d = force_setpoint(k_a, xd_a)
                dx = reference_update(f_d, f_a, kp_a, kr_a)
                update_m[a] = -dx if n_a < 0 else dx
        self.force_setpoint_n = np.array(setpoint)
        self.last_update_m = update = np.array(update_m)
        return update


@dataclass(frozen=True, eq=False)
class ControlReplay:
    """Replayed control law at the pose samples, (N, 3) each, NaN where not estimated.

    ``force_setpoint_n`` f_d held since the last tick; ``ref_update_m`` the Δx⁰ of the last tick
    (base frame); ``ref_pose_m`` the accumulated reference x⁰ (base frame); ``tick_t_ns`` the
    control ticks.
    """

    force_setpoint_n: FloatArray
    ref_update_m: FloatArray
    ref_pose_m: FloatArray
    tick_t_ns: IntArray


def replay_control(t_ns: IntArray, stiffness_n_per_m: FloatArray, force_n: FloatArray, normal: FloatArray,
                   config: ControlConfig, x0_start_m: FloatArray, start_ns: int | None = None) -> ControlReplay:
    """Replay :class:`ControlLaw` over pose-rate estimates (same results as stepping it, vectorised).

    Parameters
    ----------
    t_ns : (N,) int64 pose stamps; stiffness_n_per_m, force_n : (N, 3) estimates at those stamps
    normal : (3,) into the environment; x0_start_m : (3,) reference pose at the first tick [m]
    start_ns : first tick (default: first row with a finite estimate)
    """
    n = len(t_ns)
    found = first_finite_row(np.asarray(stiffness_n_per_m, dtype=np.float64))
    if found < 0:
        return ControlReplay(np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full((n, 3), np.nan),
                             np.zeros(0, np.int64))
    first = int(t_ns[found]) if start_ns is None else int(start_ns)
    i0 = int(np.searchsorted(t_ns, first))
    # rows from i0 on are all written below: NaN-fill only those before (an hour at 1 kHz: 3 x 86 MB)
    f_d, upd, ref = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for block in (f_d, upd, ref):
        block[:i0] = np.nan
    period_ns = round(config.period_s * 1e9)
    signs = np.where(np.asarray(normal) < 0, -1.0, 1.0)
    gain = np.asarray(config.kp, dtype=np.float64) / np.asarray(config.robot_stiffness_n_per_m, dtype=np.float64)
    desired = np.asarray(config.desired_deformation_m, dtype=np.float64)
    x0_start = np.asarray(x0_start_m, dtype=np.float64)
    # one compiled pass per axis (an hour at 1 kHz made ~20 temporaries of 29 MB in numpy): a tick
    # is due at the first sample of each period bin after ``first`` (what ControlLaw.step does)
    rows = replay_law(t_ns, stiffness_n_per_m, force_n, i0, first, period_ns, desired, gain, signs, x0_start,
                      f_d, upd, ref)
    return ControlReplay(f_d, upd, ref, np.asarray(t_ns[rows], dtype=np.int64))


@njit(cache=True, nogil=True)
def _replay_ticks(t: Any, i0: int, first: int, period: int, rows: Any, last_tick: Any) -> int:  # pragma: no cover
    """Control ticks: the first sample of each period bin after ``first``; returns their count."""
    count = 0
    prev = 0
    for j in range(i0, t.shape[0]):
        b = (t[j] - first) // period
        if j == i0 or b != prev:
            rows[count] = j
            count += 1
            prev = b
        last_tick[j - i0] = count - 1
    return count


@njit(cache=True, nogil=True)
def _replay_law(stiffness: Any, force: Any, rows: Any, n_ticks: int, last_tick: Any, i0: int, every: bool,
                desired: Any, gain: Any, signs: Any, x0_start: Any, f_d: Any, upd: Any,
                ref: Any) -> None:  # pragma: no cover - compiled
    """Eqs. (1)-(2) at the ticks, held to the samples (:func:`replay_control`; the same operations as
    :func:`force_setpoint` and :func:`reference_update`, tested against stepping :class:`ControlLaw`)."""
    nan = np.nan
    fd_t = np.empty(n_ticks)
    up_t = np.empty(n_ticks)
    x0_t = np.empty(n_ticks)
    for a in range(stiffness.shape[1]):
        cum = 0.0
        for m in range(n_ticks):
            r = rows[m]
            k = stiffness[r, a]
            f = force[r, a]
            valid = (k - k == 0.0) and (f - f == 0.0)
            if valid:
                fd = k * desired[a]  # eq. (1)
                dx = gain[a] * (fd - f)  # eq. (2)
                fd_t[m] = fd
                up_t[m] = dx * signs[a]
            else:
                fd_t[m] = nan
                up_t[m] = 0.0
            cum += up_t[m]
            x0_t[m] = x0_start[a] + cum
        for j in range(i0, stiffness.shape[0]):
            h = j - i0 if every else last_tick[j - i0]
            k = stiffness[j, a]
            if k - k == 0.0:
                f_d[j, a] = fd_t[h]
                upd[j, a] = up_t[h]
            else:
                f_d[j, a] = nan
                upd[j, a] = nan
            ref[j, a] = x0_t[h]


def replay_law(t_ns: IntArray, stiffness_n_per_m: FloatArray, force_n: FloatArray, i0: int, first_ns: int,
               period_ns: int, desired_m: FloatArray, gain: FloatArray, signs: FloatArray, x0_start_m: FloatArray,
               f_d: FloatArray, upd: FloatArray, ref: FloatArray) -> IntArray:
    """The compiled body of :func:`replay_control`: fills ``f_d``, ``upd``, ``ref``
    (N, 3) from row ``i0`` on and returns the tick rows."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    rows = np.empty(max(len(t) - i0, 0), dtype=np.int64)
    last_tick = np.empty(max(len(t) - i0, 0), dtype=np.int64)
    n_ticks = _replay_ticks(t, i0, first_ns, period_ns, rows, last_tick)
    every = n_ticks == len(t) - i0  # a tick at every sample (control period <= sample period)
    _replay_law(np.asarray(stiffness_n_per_m, dtype=np.float64), np.asarray(force_n, dtype=np.float64), rows,
                n_ticks, last_tick, i0, every, desired_m, gain, signs, x0_start_m, f_d, upd, ref)
    return rows[:n_ticks]


def warm_up_replay() -> None:
    """Call :func:`replay_law` once on a few samples laid out as in ``estimate`` (int64 stamps, contiguous
    (N, 3) estimates), so that numba loads its machine code from the cache now (analysis.warm_up, a
    background thread while the log is read) instead of at first use."""
    t = np.arange(0, 40_000_000, 1_000_000, dtype=np.int64)
    t.setflags(write=False)  # a Stream's stamps are read-only (a numba type of their own)
    estimate = np.linspace(0.0, 1.0, len(t) * 3).reshape(-1, 3)
    f_d, upd, ref = np.empty((len(t), 3)), np.empty((len(t), 3)), np.empty((len(t), 3))
    replay_law(t, estimate, estimate, 0, int(t[0]), 3_000_000, np.ones(3), np.ones(3), np.ones(3), np.zeros(3),
               f_d, upd, ref)


@dataclass(frozen=True)
class CommandComparison:
    """The replayed law against the logged command, tick by tick (:func:`compare_with_command`).

    ``ticks``: ticks compared; ``rms_difference_m``: RMS over them and the estimated axes of Δx⁰
    (replayed) minus the logged command's change over the same tick; ``rms_logged_change_m`` and
    ``rms_replayed_update_m``: the RMS of each, the scale to judge the difference by.
    ``disagreeing_ns``: stretches (start, end) where the two differ beyond noise over
    :data:`COMPARISON_WINDOW_TICKS` ticks (the logged controller ran another law there, or other
    gains); ``rms_difference_elsewhere_m``: the RMS difference outside them (None if none is left).
    """

    ticks: int
    rms_difference_m: float
    rms_logged_change_m: float
    rms_replayed_update_m: float
    disagreeing_ns: tuple[tuple[int, int], ...]
    rms_difference_elsewhere_m: float | None


COMPARISON_WINDOW_TICKS = 10  # sums over this many ticks decide agreement (the per-tick force noise averages out)


def compare_with_command(tick_t_ns: IntArray, tick_update_m: FloatArray, cmd_t_ns: IntArray,
                         cmd_position_m: FloatArray, axes: Sequence[int]) -> CommandComparison | None:
    """Each tick's replayed Δx⁰ against the change of the logged command over that tick.

    Integrating eq. (2) from one start (the replayed x⁰) drifts from the logged command by every
    difference of estimate, force or mode, summed over the run; one tick's update against the
    command's change over the same tick is what can be compared (a replay re-anchored on the
    logged command at every tick).  The change is taken between the midpoints of the neighbouring
    tick intervals, so a command logged one sample before or after its tick counts the same.

    Agreement is judged on sums over :data:`COMPARISON_WINDOW_TICKS` ticks: they disagree where
    the sums differ by more than half the larger one, by more than 3 robust standard deviations of
    the per-tick difference (its noise, from the force: the tick-to-tick jitter of each signal)
    times √window, and by more than a fifth of the RMS of the command's sums (a small steady
    offset of a settled law is agreement).

    Parameters
    ----------
    tick_t_ns : (M,) int64 control ticks of the replay
    tick_update_m : (M, 3) replayed Δx⁰ at those ticks, base frame [m] (NaN: not estimated)
    cmd_t_ns : (K,) int64 stamps of the logged commanded pose; cmd_position_m : (K, 3) [m]
    axes : the estimated axes to compare

    Returns
    -------
    CommandComparison, or None with fewer than three ticks or no finite pair
    """
    if len(tick_t_ns) < 3 or len(cmd_t_ns) == 0 or not len(axes):
        return None
    t = np.asarray(tick_t_ns, dtype=np.int64)
    mid = t[:-1] + (t[1:] - t[:-1]) // 2  # (M-1,) between ticks m and m+1
    held = np.clip(np.searchsorted(cmd_t_ns, mid, side="right") - 1, 0, len(cmd_t_ns) - 1)
    command = np.asarray(cmd_position_m, dtype=np.float64)[held][:, list(axes)]
    logged = command[1:] - command[:-1]  # (M-2, A): the change around ticks 1..M-2
    replayed = np.asarray(tick_update_m, dtype=np.float64)[1:-1][:, list(axes)]
    ok = np.isfinite(replayed) & np.isfinite(logged) & (mid[:-1] >= cmd_t_ns[0])[:, None]  # (M-2, A)
    if not ok.any():
        return None
    stamps = t[1:-1]
    diff = np.where(ok, replayed - logged, 0.0)
    disagree = np.zeros(len(stamps), dtype=bool)
    for a in range(ok.shape[1]):  # each axis over its own ticks (contacts estimate different axes)
        rows = np.flatnonzero(ok[:, a])
        if len(rows) == 0:
            continue
        r_a, l_a = replayed[rows, a], logged[rows, a]
        noise = math.hypot(_jitter(r_a), _jitter(l_a))  # of one tick's difference, from the force noise
        window = min(COMPARISON_WINDOW_TICKS, len(rows))
        sum_r, sum_l = _window_sums(r_a, window), _window_sums(l_a, window)
        gap = np.abs(sum_r - sum_l)
        floor = max(3.0 * noise * math.sqrt(window), 0.2 * float(np.sqrt(np.mean(sum_l ** 2))))
        apart = (gap > 0.5 * np.maximum(np.abs(sum_r), np.abs(sum_l))) & (gap > floor)
        marked = np.convolve(apart.astype(np.int64), np.ones(window, dtype=np.int64)) > 0  # a window marks its ticks
        disagree[rows[marked]] = True
    edges = np.flatnonzero(np.diff(np.r_[0, disagree.astype(np.int8), 0]))
    stretches = tuple((int(stamps[a]), int(stamps[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True))
    compared = ok.any(axis=1)
    rest = diff[ok & ~disagree[:, None]]
    return CommandComparison(ticks=int(compared.sum()), rms_difference_m=float(np.sqrt(np.mean(diff[ok] ** 2))),
                             rms_logged_change_m=float(np.sqrt(np.mean(logged[ok] ** 2))),
                             rms_replayed_update_m=float(np.sqrt(np.mean(replayed[ok] ** 2))),
                             disagreeing_ns=stretches,
                             rms_difference_elsewhere_m=float(np.sqrt(np.mean(rest ** 2))) if rest.size else None)


def _window_sums(values: FloatArray, window: int) -> FloatArray:
    """(N - window + 1,) sums of ``window`` consecutive values."""
    total = np.concatenate([[0.0], np.cumsum(values)])
    sums: FloatArray = total[window:] - total[:-window]
    return sums


def _jitter(values: FloatArray) -> float:
    """Robust standard deviation of the noise of a slowly varying signal, from its tick-to-tick changes."""
    if len(values) < 3:
        return 0.0
    steps = np.diff(values)
    return 1.4826 * float(np.median(np.abs(steps - np.median(steps)))) / math.sqrt(2.0)
