"""Compose contact detection, observer, control-law replay and metrics for one run (no I/O).

``estimate_run(run, config)`` is what ``deftrack estimate`` computes; the simulator's tests and
batch runs call it too.  The result is immutable: a per-pose-sample table and a JSON-ready summary.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from deftrack_cli import forked
from deftrack_cli.checks import ChecksConfig
from deftrack_cli.config import Config, section
from deftrack_cli.contact import (
    AXIS_NAMES,
    ContactConfig,
    ContactGeometry,
    ContactInterval,
    detect_contacts,
    estimated_axes,
    locate_environment,
    refine_rest_position,
)
from deftrack_cli.control import ControlConfig, ControlOverrides, ControlReplay, compare_with_command, replay_control
from deftrack_cli.errors import DataError
from deftrack_cli.headline import SETTLING_ALLOWANCE_S, axis_headline, contact_findings
from deftrack_cli.io import trim_heap
from deftrack_cli.methods import SecondOpinions, compute_second_opinions
from deftrack_cli.metrics import (
    constant_segments,
    lag_s,
    nis_statistics,
    segment_metrics,
    summary_of,
    tracking_error,
)
from deftrack_cli.model import PHASE_LABELS, FloatArray, IntArray, Role, Run, median_period
from deftrack_cli.observer import ObserverConfig, ObserverResult, run_observer
from deftrack_cli.phases import label_codes
from deftrack_cli.rest_position import FREE_SPACE_S
from deftrack_cli.segment import SegmentResult, motion_of, normal_force_of, segment_parts, summary_of_segments
from deftrack_cli.timeline import (
    all_finite,
    held_column,
    interp_at,
    last_finite,
    relative_errors,
    search_sorted,
    sorted_range,
)

if TYPE_CHECKING:
    import pandas as pd

TABLE_QUANTITIES = ("stiffness_{a}_n_per_m", "stiffness_std_{a}_n_per_m", "damping_{a}_ns_per_m",
                    "deformation_{a}_m", "force_{a}_n", "force_setpoint_{a}_n", "ref_update_{a}_m", "ref_pose_{a}_m")
# The stages of a command reading a log and analysing it (``stage`` of estimate_run is called with each
# after "read"), with their usual shares of the time (a 300 s log at 1 kHz: reading half, the filter a fifth)
ANALYSIS_STAGES: dict[str, float] = {"read": 5.0, "contact": 0.3, "observer": 2.0, "control": 0.4,
                                     "metrics": 0.4, "phases": 0.6}
TABLE_COLUMNS = ("stamp_ns", "time_s", "phase", *(q.format(a=a) for q in TABLE_QUANTITIES for a in AXIS_NAMES))


@dataclass(frozen=True, eq=False)
class EstimateResult:
    """What ``estimate`` produced for a run.

    ``table``: one row per pose sample, columns :data:`TABLE_COLUMNS` (SI, NaN where not estimated;
    deformation, force and set-point positive into the environment, ``ref_*`` in the base frame),
    made from ``columns`` (the same (N,) arrays; ``phase`` as int8 codes into ``PHASE_LABELS`` + "")
    when first asked for, so that a command that writes no table never loads pandas.
    ``summary``: JSON-ready mapping.  ``warnings``: sentences for stderr.
    """

    columns: Mapping[str, Any]
    summary: Mapping[str, Any]
    warnings: tuple[str, ...]
    contacts: tuple[ContactInterval, ...]
    geometries: tuple[ContactGeometry, ...]  # every contact's, in the order of ``contacts``
    observer: ObserverResult
    segments: SegmentResult
    opinions: SecondOpinions | None = None  # the other estimators (--method / --compare)

    @property
    def geometry(self) -> ContactGeometry:
        """The first contact's geometry (what the control-law replay and the segmentation use)."""
        return self.geometries[0]

    @functools.cached_property
    def table(self) -> pd.DataFrame:
        """The per-pose-sample table (see the class docstring), its columns not copied."""
        import pandas as pd

        columns = dict(self.columns)
        columns["phase"] = pd.Categorical.from_codes(columns["phase"], dtype=pd.CategoricalDtype([*PHASE_LABELS, ""]))
        return pd.DataFrame(columns, columns=list(columns), copy=False)


MIN_SAMPLES = 10  # per stream: fewer cannot show a contact, let alone a stiffness


def _require_enough_data(source: str, pose_t: IntArray, wrench_t: IntArray, debounce_s: float) -> None:
    """Refuse, saying how much there is and how much is needed, a log too short for any estimate: at least
    :data:`MIN_SAMPLES` valid pose and wrench samples each, over at least twice the contact debounce (a contact
    must hold for the debounce time after the free space it is told from).

    Raises
    ------
    DataError
        Too few samples, or too short a time span.
    """
    need_s = 2 * debounce_s

    def span_s(t: IntArray) -> float:
        return float(t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0

    if min(len(pose_t), len(wrench_t)) >= MIN_SAMPLES and min(span_s(pose_t), span_s(wrench_t)) >= need_s:
        return
    raise DataError(f"{source}: too little data to estimate: {len(pose_t)} valid pose samples over "
                    f"{span_s(pose_t) * 1e3:.0f} ms and {len(wrench_t)} valid wrench samples over "
                    f"{span_s(wrench_t) * 1e3:.0f} ms; an estimate needs at least {MIN_SAMPLES} of each over at least "
                    f"{need_s * 1e3:.0f} ms (twice the contact debounce, [contact] debounce_s)")


def _finite_rows(t_ns: IntArray, values: FloatArray, what: str, warnings: list[str]) -> tuple[IntArray, FloatArray]:
    if all_finite(values):  # the usual case (readers drop non-finite rows): no mask, no copy
        return t_ns, values
    ok = np.isfinite(values).all(axis=1)
    warnings.append(f"{int((~ok).sum())} {what} samples with NaN/inf values ignored")
    return t_ns[ok], values[ok]


def _blas_on_one_thread(func: Callable[..., EstimateResult]) -> Callable[..., EstimateResult]:
    """Run ``func`` with the BLAS libraries loaded (numpy's OpenBLAS or MKL) on the calling thread only.

    The analysis' matrix products are the fits' small systems, where BLAS's own threads cost more than
    they compute and spin beside the forked child (here: 40 % more CPU per contact in one process,
    twice as much with the child).  The deftrack command sets ``OPENBLAS_NUM_THREADS=1`` before numpy
    loads; a program calling this library may not have, so the limit is set for the call.
    """
    @functools.wraps(func)
    def limited(*args: Any, **kwargs: Any) -> EstimateResult:
        if os.environ.get("OPENBLAS_NUM_THREADS") == "1":  # (the command: already so)
            return func(*args, **kwargs)
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return limited


@_blas_on_one_thread
def estimate_run(run: Run, config: Config, *, normal: FloatArray | None = None,
                 control: ControlOverrides | None = None, backend: str = "numba",
                 stage: Callable[[str], None] | None = None, method: str = "ekf",
                 compare: bool = False) -> EstimateResult:
    """Contact, rest position, EKF, control-law replay and (with truth) metrics for ``run``.

    Parameters
    ----------
    run : the log
    config : effective configuration (:func:`deftrack_cli.config.load_config`)
    normal : (3,) override of the contact normal, into the environment
    control : values of the control law overriding the configuration / log metadata (the options
        ``--deformation``, ``--kp``, ``--robot-stiffness``, ``--control-period``)
    backend : observer backend, ``numba`` or ``numpy``
    stage : called with a short label before each stage (progress reporting)
    method : the estimator reported (:data:`deftrack_cli.methods.METHODS`); the EKF always runs
    compare : run every method beside the EKF (summary ``methods``, extra table columns)

    Raises
    ------
    DataError : no contact in the log, or too little data.
    """
    def tell(label: str) -> None:
        trim_heap()  # each stage frees large temporaries; give their pages back (long logs)
        if stage is not None:
            stage(label)

    warnings: list[str] = list(run.read_warnings)  # what the reader doubts comes first
    pose, wrench = run.pose, run.wrench
    pose_t, position = _finite_rows(pose.t_ns, pose.position_m, f"{pose.topic}", warnings)
    wrench_t, force = _finite_rows(wrench.t_ns, wrench.force_n, f"{wrench.topic}", warnings)
    contact_cfg = ContactConfig.from_config(section(config, "contact"))
    _require_enough_data(run.source, pose_t, wrench_t, contact_cfg.debounce_s)
    origin = run.start_ns
    tell("contact")
    with _naming(run.source):
        contacts = detect_contacts(wrench_t, force, contact_cfg, origin_ns=origin, motion=(pose_t, position))
    if not contacts:
        floor = contact_cfg.threshold_n or max(contact_cfg.min_threshold_n, contact_cfg.threshold_factor * float(
            np.linalg.norm(np.std(force[: max(2, len(force) // 10)], axis=0))))
        raise DataError(f"{run.source}: no contact found in {wrench.topic} (the force never stayed above about "
                        f"{floor:.2g} N for {contact_cfg.debounce_s * 1e3:.0f} ms); set [contact] threshold_n "
                        f"lower or check --wrench-topic")
    windows: list[tuple[int, int | None]] = [(c.start_ns, c.end_ns) for c in contacts]
    # the median gap (a partition of an hour of steps) only matters when the wrench ends 50 ms early
    ends_early = pose_t[-1] - wrench_t[-1] > 0.05e9
    wrench_gap = median_period(wrench_t) if len(wrench_t) > 1 and ends_early else 0.0
    if ends_early and pose_t[-1] - wrench_t[-1] > max(10 * wrench_gap, 0.05e9):
        end = int(wrench_t[-1])
        warnings.append(f"the wrench stream {wrench.topic} ends at {(end - origin) * 1e-9:.3f} s, "
                        f"{(pose_t[-1] - end) * 1e-9:.3f} s before the pose; estimates after it are NaN "
                        "(partial result)")
        windows = [(s, end if e is None else min(e, end)) for s, e in windows if s < end]
    regained = [f"{((prev.end_ns or 0) - origin) * 1e-9:.3f} s -> {(nxt.start_ns - origin) * 1e-9:.3f} s"
                for prev, nxt in itertools.pairwise(contacts)]
    if len(regained) == 1:
        warnings.append(f"contact lost and regained ({regained[0]}): the observer restarted")
    elif regained:
        shown = ", ".join(regained[:5]) + (f" and {len(regained) - 5} more" if len(regained) > 5 else "")
        warnings.append(f"contact lost and regained {len(regained)} times ({shown}): the observer restarted "
                        "each time")
    tell("observer")
    obs_cfg = ObserverConfig.from_config(section(config, "observer"))
    # the compiled filter releases the GIL: the tool speeds of the segmentation and the truth lookups of
    # the metrics, which need neither the contacts nor the filter, are computed meanwhile on the other core
    # the time column and the metrics' time base; divided, not times 1e-9: 9 ms is then 0.009 in a CSV,
    # not 0.009000000000000001
    time_s = np.asarray((pose_t - origin) / 1e9, dtype=np.float64)
    pool = ThreadPoolExecutor(max_workers=1)
    located: Future[ContactGeometry] = Future()  # the first contact's final geometry, before the last pass
    try:
        with _naming(run.source):
            observing = pool.submit(_observe_contacts, pose_t, position, wrench_t, force, contacts, windows,
                                    contact_cfg, obs_cfg, normal, backend, located.set_result)
            normal_force = None
            try:
                motion = motion_of(run, config)
                truth = _TruthOnPose(run, pose_t)
                # the segmentation's normal force needs the geometry only: computed during the filter's last pass
                pending: list[Future[Any]] = [located, observing]
                wait(pending, return_when=FIRST_COMPLETED)
                if located.done():
                    normal_force = normal_force_of(run, located.result())
                    truth.prepare(located.result().axes, time_s)  # the metrics' truth columns and segments
            finally:
                geometries, result = observing.result()
        opinions = compute_second_opinions(run, config, method, compare, pose_t, position, wrench_t, force, contacts,
                                           windows, geometries, result, warnings)
        if opinions is not None and method != "ekf":
            result = opinions.as_observer(method, result)
        return _after_observer(run, config, pose_t, position, origin, time_s, contacts, geometries, result, motion,
                               truth, normal_force, obs_cfg, control, warnings, tell, pool, opinions)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _after_observer(run: Run, config: Config, pose_t: IntArray, position: FloatArray, origin: int, time_s: FloatArray,
                    contacts: tuple[ContactInterval, ...], geometries: list[ContactGeometry], result: ObserverResult,
                    motion: Any, truth: _TruthOnPose, normal_force: FloatArray | None, obs_cfg: ObserverConfig,
                    control: ControlOverrides | None,
                    warnings: list[str], tell: Callable[[str], None], pool: ThreadPoolExecutor,
                    opinions: SecondOpinions | None = None) -> EstimateResult:
    """Control-law replay, table, phases and summary once the filter has run (estimate_run's second half).

    The summary needs only the filter's result: its checks of every contact are computed on the other core
    (numpy leaves the GIL in its loops over an hour of samples) while this thread replays the control law,
    segments the phases and then compares the estimate with the logged truth.
    """
    wrench = run.wrench
    geometry = geometries[0]
    if result.saturated_samples:
        first_s = (result.saturated_intervals[0][0] - origin) * 1e-9
        warnings.append(f"{wrench.topic}: the force sat at its limit in {result.saturated_samples} samples "
                        f"({len(result.saturated_intervals)} stretches, first at {first_s:.3f} s); they were left "
                        "out of the estimation")
    breakdowns = [r for r in result.restarts if r.reason == "breakdown"]
    if breakdowns:
        warnings.append(f"the filter broke down numerically {len(breakdowns)} times (first at "
                        f"{(breakdowns[0].t_ns - origin) * 1e-9:.3f} s) and was restarted each time")
    tell("control")
    ctrl_cfg = ControlConfig.resolve(section(config, "control"), run.metadata, overrides=control)
    summarising = pool.submit(_summary, run, config, contacts, geometries, result, ctrl_cfg, pose_t, position,
                              origin, obs_cfg, warnings)
    cmd = run.get(Role.CMD_POSE)
    onset = contacts[0].start_ns
    if cmd is not None and len(cmd):
        x0 = np.array([interp_at(float(onset), cmd.t_ns, cmd.position_m[:, a]) for a in range(3)])
        x0_source = f"commanded pose {cmd.topic} at contact onset"
    else:
        x0 = np.array([interp_at(float(onset), pose_t, position[:, a]) for a in range(3)])
        x0_source = "measured pose at contact onset"
    # the law is replayed with the filter's causal estimate: the K̂_e a controller running it had
    causal = result.stiffness_n_per_m if result.stiffness_causal_n_per_m is None else result.stiffness_causal_n_per_m
    replay = replay_control(pose_t, causal, result.force_n, geometry.axis_signs, ctrl_cfg, x0,
                            start_ns=onset)
    tell("metrics")
    versus_command = _replay_vs_command(run, pose_t, geometries, replay)
    columns: dict[str, Any] = {"stamp_ns": pose_t, "time_s": time_s}
    blocks = (result.stiffness_n_per_m, result.stiffness_std_n_per_m, result.damping_ns_per_m, result.deformation_m,
              result.force_n, replay.force_setpoint_n, replay.ref_update_m, replay.ref_pose_m)
    for template, block in zip(TABLE_QUANTITIES, blocks, strict=True):
        for a, name in enumerate(AXIS_NAMES):
            columns[template.format(a=name)] = block[:, a]
    tell("phases")
    segments = segment_parts(run, config, contacts=contacts, geometry=geometry, table=columns, motion=motion,
                             normal_force=normal_force, control=ctrl_cfg)
    del motion, normal_force
    columns["phase"] = label_codes(segments.segmentation.intervals, pose_t)
    trim_heap()
    # the table's columns in its order; the table is made from them without copying (an hour at 1 kHz is
    # ~0.7 GB of columns) when it is first used
    extra = opinions.columns() if opinions is not None else {}
    table = {name: (columns | extra)[name] for name in (*TABLE_COLUMNS, *extra)}
    # the truth metrics here, while the other thread still checks the contacts: that half of the summary is
    # the longer one (a log of many contacts), and this thread is done with the phases
    truth_metrics = _truth_metrics(result, truth, time_s, pose_t, contacts,
                                   estimated_axes(geometries))
    summary = summarising.result()
    summary["truth_metrics"] = truth_metrics
    if opinions is not None:
        opinions.add_to(summary, warnings)
    summary["control"]["reference_start"] = x0_source
    summary["control"]["replay_vs_command"] = versus_command
    summary["phases"] = summary_of_segments(segments)
    return EstimateResult(table, MappingProxyType(summary), tuple(warnings), contacts, tuple(geometries), result,
                          segments, opinions)


_FIRST_PASS_RATE_HZ = 200.0
_FULL_RATE_FIRST_PASS_S = 120.0  # contacts longer than this get a thinned first pass


def warm_up() -> None:
    """Load the compiled parts (numba's cache: observer kernel, timeline, control replay and contact passes) before
    they are needed.

    Meant for a background thread while a log is read; a failure here only means the first real
    call loads them itself.
    """
    from deftrack_cli.contact import warm_up_contact
    from deftrack_cli.control import warm_up_replay
    from deftrack_cli.observer import warm_up_kernel
    from deftrack_cli.timeline import warm_up_kernels

    try:
        warm_up_kernels()
        warm_up_replay()
        warm_up_contact()
        warm_up_kernel()
    except Exception:  # best effort: the real call reports any problem
        return


@contextlib.contextmanager
def _naming(source: str) -> Iterator[None]:
    """Prefix data errors raised by the pure parts (contact, observer) with the log they came from."""
    try:
        yield
    except DataError as err:
        if source in str(err):
            raise
        raise DataError(f"{source}: {err}") from None


def _thinning(t_ns: IntArray, rate_hz: float) -> slice:
    """Every k-th sample so that a stream runs at about ``rate_hz`` (all samples when it is slower)."""
    if len(t_ns) < 2:
        return slice(None)
    dt_s = float(t_ns[-1] - t_ns[0]) * 1e-9 / (len(t_ns) - 1)
    return slice(None, None, max(1, int(1.0 / (rate_hz * max(dt_s, 1e-12)))))


def _observe_contacts(pose_t: IntArray, position: FloatArray, wrench_t: IntArray, force: FloatArray,
                      contacts: Sequence[ContactInterval], windows: Sequence[tuple[int, int | None]],
                      contact_cfg: ContactConfig, obs_cfg: ObserverConfig, normal: FloatArray | None,
                      backend: str, on_first_geometry: Callable[[ContactGeometry], Any] | None = None,
                      ) -> tuple[list[ContactGeometry], ObserverResult]:
    """Locate the environment and run the EKF separately for every contact, then stitch the results.

    ``on_first_geometry`` is called with the first contact's geometry as soon as it is final (located
    and refined; for a single contact before the filter's last pass over it).

    Each new contact is a new environment location (the tool may touch another face, a hole's wall
    after an insertion): its own normal, axes and rest position, located at its onset and refined
    over the contact (eqs. (6)-(8) with x_e,eq of that contact).  The filter restarts at each onset.
    The contacts share nothing but the log: from ``_FORK_MIN_CONTACTS`` on, the contacts after the first
    are split in two halves of about equal cost, one processed in a forked child process meanwhile
    (:func:`deftrack_cli.forked.beside`).
    """
    n = len(pose_t)
    ends = [None, *(end for _, end in windows[:-1])]  # the free space before a contact starts at the previous end
    slices = [(sorted_range(pose_t, *w), sorted_range(wrench_t, *w)) for w in windows]
    too_short = [p.stop - p.start < 2 or w.stop - w.start < 2 for p, w in slices]

    def locate(i: int) -> ContactGeometry:
        return _locate_contact(pose_t, position, wrench_t, force, contacts[i], windows[i], ends[i], contact_cfg,
                               obs_cfg, normal, backend)

    if len(contacts) == 1:  # the usual long log: the whole log through the filter, no stitching copy
        geometry = locate(0)
        if on_first_geometry is not None:
            on_first_geometry(geometry)
        if too_short[0]:
            return [geometry], _stitch(pose_t, {name: np.full((n, 3), np.nan) for name in _STITCHED}, [])
        return [geometry], run_observer(pose_t, position, wrench_t, force, geometry, obs_cfg, windows=[windows[0]],
                                        backend=backend)

    parallel = forked.can_fork() and (len(contacts) >= _FORK_MIN_CONTACTS
                                      or sum(p.stop - p.start for p, _ in slices) >= _FORK_MIN_SAMPLES)
    # every contact's filter writes all rows of its slice, once: only the rows no filter writes are set to NaN
    # here, so that the rest of each column is first touched by the process filtering it (a shared page is
    # taken from the system when first written: an hour's eight (N, 3) columns are 0.7 GB)
    columns = {name: forked.shared_zeros((n, 3)) if parallel else np.empty((n, 3)) for name in _STITCHED}
    for rows in _unwritten([p for (p, _), short in zip(slices, too_short, strict=True) if not short], n):
        for column in columns.values():
            column[rows] = np.nan

    def observe(indices: Sequence[int]) -> list[_ContactPart]:
        """Geometry and filter of the contacts ``indices``: estimates into ``columns``, the rest returned."""
        parts = []
        for i in indices:
            geometry = locate(i)
            p_sel, w_sel = slices[i]
            if too_short[i]:
                parts.append(_ContactPart(i, geometry))
                continue
            result = run_observer(pose_t[p_sel], position[p_sel], wrench_t[w_sel], force[w_sel], geometry, obs_cfg,
                                  windows=[windows[i]], backend=backend)
            for name in _STITCHED:
                value = getattr(result, name)
                columns[name][p_sel] = result.stiffness_n_per_m if value is None else value  # unsmoothed: causal = K̂
            parts.append(_ContactPart(i, geometry, result.nis_position, result.nis_force, result.restarts,
                                      result.saturated_intervals, result.saturated_samples, result.nonfinite_samples))
        return parts

    first = observe([0])
    if on_first_geometry is not None:
        on_first_geometry(first[0].geometry)
    rest = range(1, len(contacts))
    if parallel:
        mine, theirs = _halves(rest, [slices[i][0].stop - slices[i][0].start + _CONTACT_COST_SAMPLES for i in rest])
        own, other = forked.beside(lambda: observe(mine), lambda: observe(theirs))
        parts = first + sorted(own + other, key=lambda part: part.index)
    else:
        parts = first + observe(rest)
    return [part.geometry for part in parts], _stitch(pose_t, columns, parts)


def _unwritten(written: Sequence[slice], n: int) -> list[slice]:
    """The row ranges of ``[0, n)`` outside the ``written`` slices (in time order, not overlapping)."""
    gaps, at = [], 0
    for rows in sorted(written, key=lambda r: r.start):
        if rows.start > at:
            gaps.append(slice(at, rows.start))
        at = max(at, rows.stop)
    if at < n:
        gaps.append(slice(at, n))
    return gaps


# a forked child is worth its start (a few ms) from this many contacts (each costs tens of ms of fits
# however short) or this many pose samples in contacts
_FORK_MIN_CONTACTS, _FORK_MIN_SAMPLES = 3, 200_000
_CONTACT_COST_SAMPLES = 25_000  # what a contact costs besides its samples (its fits), in pose samples


def _halves(indices: Sequence[int], costs: Sequence[float]) -> tuple[list[int], list[int]]:
    """``indices`` split into two lists of about equal total cost (the costliest first, each to the lighter side)."""
    sides: tuple[list[int], list[int]] = ([], [])
    loads = [0.0, 0.0]
    for cost, index in sorted(zip(costs, indices, strict=True), reverse=True):
        lighter = int(loads[1] < loads[0])
        sides[lighter].append(index)
        loads[lighter] += cost
    return sorted(sides[0]), sorted(sides[1])


@dataclass(frozen=True, eq=False)
class _ContactPart:
    """What the filter's run over one contact adds to the stitched result besides its estimate columns."""

    index: int
    geometry: ContactGeometry
    nis_position: Mapping[int, FloatArray] = field(default_factory=dict)  # (a child's part is pickled)
    nis_force: Mapping[int, FloatArray] = field(default_factory=dict)
    restarts: tuple[Any, ...] = ()
    saturated_intervals: tuple[tuple[int, int], ...] = ()
    saturated_samples: int = 0
    nonfinite_samples: int = 0


_STITCHED = ("stiffness_n_per_m", "stiffness_std_n_per_m", "damping_ns_per_m", "damping_std_ns_per_m",
             "deformation_m", "force_n", "rest_offset_m", "stiffness_causal_n_per_m")


def _locate_contact(pose_t: IntArray, position: FloatArray, wrench_t: IntArray, force: FloatArray,
                    contact: ContactInterval, window: tuple[int, int | None], previous_end: int | None,
                    contact_cfg: ContactConfig, obs_cfg: ObserverConfig, normal: FloatArray | None,
                    backend: str) -> ContactGeometry:
    """The geometry of one contact: located at its onset, then the rest position refined over the contact."""
    start, end = window
    # the stamps are sorted: each window is a slice (views, not masks and copies of an hour of samples)
    p_sel = sorted_range(pose_t, start, end)
    w_sel = sorted_range(wrench_t, start, end)
    # the locator looks back at the approach motion, so it gets the stretch before the onset too
    lookback = max(int(contact_cfg.approach_window_s * 2e9), int((FREE_SPACE_S + 0.1) * 1e9))
    p_ctx = sorted_range(pose_t, start - lookback, end)
    geometry = locate_environment(pose_t[p_ctx], position[p_ctx], wrench_t, force, contact, contact_cfg,
                                  normal=normal, free_from_ns=previous_end)
    if p_sel.stop - p_sel.start < 2 or w_sel.stop - w_sel.start < 2:
        return geometry
    pt, pp, wt, wf = pose_t[p_sel], position[p_sel], wrench_t[w_sel], force[w_sel]
    # a first pass gives K̂_e(t); the rest position is then fitted over the steady stretches of the
    # contact jointly with their stiffness and the filter run again (contact.refine_rest_position).
    # The first pass only has to say where K̂_e is steady: a long contact's runs on the streams
    # thinned to about 200 Hz; a short one's at the full rate, where a step shows at once.
    long_contact = (wt[-1] - wt[0]) * 1e-9 > _FULL_RATE_FIRST_PASS_S
    ps = _thinning(pt, _FIRST_PASS_RATE_HZ) if long_contact else slice(None)
    ws = _thinning(wt, _FIRST_PASS_RATE_HZ) if long_contact else slice(None)
    for _ in range(contact_cfg.refine_passes):
        first = run_observer(pt[ps], pp[ps], wt[ws], wf[ws], geometry, obs_cfg, windows=[(start, end)],
                             backend=backend, smooth=False)
        refined = refine_rest_position(geometry, pose_t[p_ctx], position[p_ctx], wrench_t, force, pt[ps],
                                       first.stiffness_n_per_m, end)
        depth = _mean_depth_m(first.deformation_m)
        del first  # a long contact's first pass is ~120 MB of estimates
        settled = _rest_settled(geometry, refined, depth)
        geometry = refined
        if settled:
            break
    return geometry


def _mean_depth_m(deformation_m: FloatArray) -> FloatArray:
    """(3,) mean |deformation| [m] of each axis over its finite samples of ``deformation_m`` (N, 3); NaN for an
    axis never in contact.

    Not np.nanmean: its all-NaN warning could only be silenced through the process-wide warning filters,
    which threads change under each other (batch runs estimates on a Dask worker's threads).
    """
    finite = np.isfinite(deformation_m)
    total = np.where(finite, np.abs(deformation_m), 0.0).sum(axis=0)
    with np.errstate(invalid="ignore"):  # (0 / 0: NaN; numpy's error state is per thread)
        mean: FloatArray = total / finite.sum(axis=0)
    return mean


_SETTLED_FRACTION = 0.01  # of the mean deformation: a rest position moved less changes K̂_e by less than 1 %


def _rest_settled(before: ContactGeometry, after: ContactGeometry, depth_m: FloatArray | None = None) -> bool:
    """Whether a refinement pass left every axis's rest position within its standard error, or within
    ``_SETTLED_FRACTION`` of the mean deformation ``depth_m`` (3,) [m], of where it was.

    Another pass would run the filter with a K̂_e(t) changed by less than that (against the 8 % by which
    :func:`~deftrack_cli.rest_position.steady_pieces` tells a change), find the same steady stretches and
    fit the same rest position: it is skipped.
    """
    shift = np.abs(after.rest_position_m - before.rest_position_m)
    allowed = after.rest_position_std_m.copy()
    if depth_m is not None:
        allowed = np.fmax(allowed, _SETTLED_FRACTION * depth_m)
    return all(shift[a] == 0.0 or shift[a] <= allowed[a] for a in after.axes)


def _stitch(pose_t: IntArray, columns: Mapping[str, FloatArray], parts: Sequence[_ContactPart]) -> ObserverResult:
    """One ObserverResult over the whole log from the (N, 3) estimate ``columns`` (:data:`_STITCHED`, NaN between
    contacts) and what the filter's runs over the contacts returned, in contact order."""
    nis_p: dict[int, list[FloatArray]] = {}
    nis_f: dict[int, list[FloatArray]] = {}
    for part in parts:
        for axis, values in part.nis_position.items():
            nis_p.setdefault(axis, []).append(values)
        for axis, values in part.nis_force.items():
            nis_f.setdefault(axis, []).append(values)
    return ObserverResult(pose_t, columns["stiffness_n_per_m"], columns["stiffness_std_n_per_m"],
                          columns["damping_ns_per_m"], columns["damping_std_ns_per_m"], columns["deformation_m"],
                          columns["force_n"], columns["rest_offset_m"],
                          {a: np.concatenate(v) for a, v in nis_p.items()},
                          {a: np.concatenate(v) for a, v in nis_f.items()},
                          tuple(r for part in parts for r in part.restarts),
                          tuple(s for part in parts for s in part.saturated_intervals),
                          sum(part.saturated_samples for part in parts),
                          sum(part.nonfinite_samples for part in parts), columns["stiffness_causal_n_per_m"])


class _TruthOnPose:
    """The logged true stiffness / damping held at the pose stamps (zero-order hold, metrics.truth_at).

    Made while the filter runs: the searches of the pose stamps in the truth stamps are done once
    (shared by both streams when they have the same stamps); :meth:`column` gathers one axis.
    """

    def __init__(self, run: Run, pose_t: IntArray) -> None:
        self.stiffness = run.get(Role.TRUTH_STIFFNESS)
        self.damping = run.get(Role.TRUTH_DAMPING)
        self._rows: list[tuple[IntArray, IntArray]] = []
        for stream in (self.stiffness, self.damping):
            if stream is not None and len(stream) and not any(t is stream.t_ns for t, _ in self._rows):
                same = [r for t, r in self._rows if len(t) == len(stream) and np.array_equal(t, stream.t_ns)]
                self._rows.append((stream.t_ns, same[0] if same else search_sorted(stream.t_ns, pose_t, "right") - 1))

        self._columns: dict[tuple[int, int], FloatArray] = {}
        self._segments: dict[int, list[tuple[int, int]]] = {}

    def column(self, stream: Any, axis: int) -> FloatArray:
        """(N,) truth of ``stream`` (its column ``axis``) at the pose stamps, NaN before its first sample."""
        key = (id(stream), axis)
        if key not in self._columns:
            rows = next(r for t, r in self._rows if t is stream.t_ns or np.array_equal(t, stream.t_ns))
            self._columns[key] = held_column(rows, stream.values, axis)  # metrics.truth_at for one column
        return self._columns[key]

    def segments(self, axis: int, t_s: FloatArray) -> list[tuple[int, int]]:
        """metrics.constant_segments of the true stiffness along ``axis``."""
        if axis not in self._segments:
            self._segments[axis] = constant_segments(t_s, self.column(self.stiffness, axis))
        return self._segments[axis]

    def prepare(self, axes: Sequence[int], t_s: FloatArray) -> None:
        """Compute the columns and segments of ``axes`` now (while the filter runs: they need only the log)."""
        for axis in axes:
            if self.stiffness is not None and len(self.stiffness):
                self.segments(axis, t_s)
            if self.damping is not None and len(self.damping):
                self.column(self.damping, axis)


def _replay_vs_command(run: Run, pose_t: IntArray, geometries: Sequence[ContactGeometry],
                       replay: ControlReplay) -> dict[str, Any] | None:
    """The replayed law's Δx⁰ against the logged command's change, tick by tick, on the estimated axes
    (:func:`deftrack_cli.control.compare_with_command`); None without a logged command."""
    cmd = run.get(Role.CMD_POSE)
    if cmd is None or not len(cmd):
        return None
    est_axes = estimated_axes(geometries)
    rows = np.searchsorted(pose_t, replay.tick_t_ns)
    found = compare_with_command(replay.tick_t_ns, replay.ref_update_m[rows], cmd.t_ns, cmd.position_m, est_axes)
    if found is None:
        return None
    origin = run.start_ns
    return {"ticks": found.ticks, "axes": [AXIS_NAMES[a] for a in est_axes],
            "rms_difference_m": found.rms_difference_m, "rms_logged_change_m": found.rms_logged_change_m,
            "rms_replayed_update_m": found.rms_replayed_update_m,
            "disagreeing_s": [[(a - origin) / 1e9, (b - origin) / 1e9] for a, b in found.disagreeing_ns],
            "rms_difference_elsewhere_m": found.rms_difference_elsewhere_m}


def _truth_metrics(result: ObserverResult, truth: _TruthOnPose, t_s: FloatArray, pose_t: IntArray,
                   contacts: Sequence[ContactInterval], axes: Sequence[int]) -> dict[str, Any] | None:
    """The summary's ``truth_metrics``: per estimated axis, K̂_e against the logged truth (steady segments,
    lag, relative errors over the contacts, the damping's); None without a true stiffness."""
    truth_k, truth_d = truth.stiffness, truth.damping
    if truth_k is None or not len(truth_k):
        return None
    metrics: dict[str, Any] = {}
    for a in axes:
        k = result.stiffness_n_per_m[:, a]
        tk = truth.column(truth_k, a)
        segs = segment_metrics(t_s, k, tk, segments=truth.segments(a, t_s))
        entry = summary_of(segs)
        entry["lag_s"] = lag_s(t_s, k, tk)
        # for truth that never stays constant (operator, sine): error over the whole contact, after
        # a settling allowance at each (re)start of the filter
        # |K̂ - K| / K where both are known (K > 0), outside those allowances, in one pass
        allowances = [sorted_range(pose_t, c.start_ns, c.start_ns + int(SETTLING_ALLOWANCE_S * 1e9))
                      for c in contacts]
        relative = relative_errors(k, tk, [(r.start, r.stop) for r in allowances])
        entry["mean_relative_error"] = float(np.mean(relative)) if len(relative) else None
        entry["median_relative_error"] = float(np.median(relative, overwrite_input=True)) if len(relative) \
            else None
        del relative
        if truth_d is not None and len(truth_d):
            td = truth.column(truth_d, a)
            damping_errors = relative_errors(result.damping_ns_per_m[:, a], td)
            entry["damping_mean_relative_error"] = float(np.mean(damping_errors)) if len(damping_errors) \
                else None
        metrics[AXIS_NAMES[a]] = entry
    return metrics or None


def _summary(run: Run, config: Config, contacts: tuple[ContactInterval, ...], geometries: Sequence[ContactGeometry],
             result: ObserverResult, ctrl: ControlConfig, pose_t: IntArray, position: FloatArray,
             origin: int, obs_cfg: ObserverConfig, warnings: list[str]) -> dict[str, Any]:
    """The JSON-ready summary; ``control.reference_start``, ``control.replay_vs_command`` and ``truth_metrics``
    are filled in by the caller (computed meanwhile: the first two need the control-law replay)."""
    geometry = geometries[0]
    estimated = estimated_axes(geometries)
    axes: dict[str, Any] = {}
    checks_cfg = ChecksConfig.from_config(section(config, "checks"))
    checks, per_contact_by_axis = contact_findings(contacts, geometries, result, pose_t, position, origin, obs_cfg,
                                                   checks_cfg)
    warnings.extend(f"{c.message} [{c.code}]" for c in checks)
    for a in estimated:
        name = AXIS_NAMES[a]
        k = result.stiffness_n_per_m[:, a]
        last = last_finite(k)  # the last finite row (-1: none)
        per_contact = per_contact_by_axis[a]
        final_k = float(k[last]) if last >= 0 else None
        headline = axis_headline(per_contact)
        identifiable = headline["contacts_reported"] > 0
        axes[name] = {
            "identifiable": identifiable,
            **headline,
            "final_stiffness_n_per_m": final_k,
            "final_stiffness_std_n_per_m": float(result.stiffness_std_n_per_m[last, a]) if last >= 0 else None,
            "final_damping_ns_per_m": float(result.damping_ns_per_m[last, a]) if last >= 0 else None,
            "final_damping_std_ns_per_m": float(result.damping_std_ns_per_m[last, a]) if last >= 0 else None,
            "per_contact": per_contact,
            "nis_position": nis_statistics(result.nis_position.get(a, np.zeros(0))),
            "nis_force": nis_statistics(result.nis_force.get(a, np.zeros(0))),
            # a constant desired deformation: a broadcast view, not an hour of copies of one number
            "deformation_tracking": tracking_error(result.deformation_m[:, a],
                                                   np.broadcast_to(ctrl.desired_deformation_m[a], len(k))),
        }
    x0_source = ""  # filled in by the caller
    return {
        "source": run.source,
        "format": run.format,
        "contacts": [{"start_s": (c.start_ns - origin) / 1e9,
                      "end_s": None if c.end_ns is None else (c.end_ns - origin) / 1e9,
                      "threshold_n": c.threshold_n, "evidence": c.evidence} for c in contacts],
        "contact_onset_s": (contacts[0].start_ns - origin) / 1e9,
        "surface_position_m": [float(v) for v in geometry.rest_position_m],
        "rest_position_std_m": [float(v) if np.isfinite(v) else None for v in geometry.rest_position_std_m],
        "normal": [float(v) for v in geometry.normal],
        "estimated_axes": [AXIS_NAMES[a] for a in estimated],
        "contact_geometries": [{"onset_s": (g.onset_ns - origin) / 1e9,
                                "surface_position_m": [float(v) for v in g.rest_position_m],
                                "rest_position_std_m": [float(v) if np.isfinite(v) else None
                                                        for v in g.rest_position_std_m],
                                "normal": [float(v) for v in g.normal],
                                "estimated_axes": [AXIS_NAMES[a] for a in g.axes]} for g in geometries],
        "force_sign_convention": "force on the environment" if geometry.force_sign > 0 else "force on the tool",
        "force_bias_removed_n": [float(v) for v in geometry.bias_n],
        "force_bias_source": contacts[0].bias_source,
        "geometry_notes": list(geometry.notes),
        "axes": axes,
        "observer": {"position_variance_m2": obs_cfg.position_variance_m2,
                     "force_variance_n2": obs_cfg.force_variance_n2,
                     "process_psd": [float(v) for v in obs_cfg.process_psd],
                     "restarts": [{"t_s": (r.t_ns - origin) / 1e9, "axis": AXIS_NAMES[r.axis], "reason": r.reason}
                                  for r in result.restarts]},
        "control": {"period_s": ctrl.period_s, "kp": [float(v) for v in ctrl.kp],
                    "robot_stiffness_n_per_m": [float(v) for v in ctrl.robot_stiffness_n_per_m],
                    "desired_deformation_m": [float(v) for v in ctrl.desired_deformation_m],
                    "sources": dict(ctrl.sources), "reference_start": x0_source,
                    "replay_vs_command": None},  # filled in by the caller (_replay_vs_command)
        "truth_metrics": None,  # filled in by the caller (_truth_metrics)
        "checks": [c.as_dict() for c in checks],
        "warnings": list(warnings),
        "notes": list(run.notes),
    }
