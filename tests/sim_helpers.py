"""Shared helpers of the simulator tests: short runs and error measures against the logged truth."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.config import load_config
from deftrack_cli.model import FloatArray, Role, Run

ONLINE_TOPIC = "/deftrack/sim/online_stiffness"

# Short runs: the surface 12 ± 2 mm below the start, found after ~0.6 s of free space; the online
# rest-position fit uses 0.4 s of contact before tracking starts.
FAST = {"sim.approach_clearance_m": 0.012, "sim.rest_position_jitter_m": 0.002, "contact.fit_window_s": 0.4}


def fast_config(**extra: Any) -> dict[str, Any]:
    return load_config(overrides={**FAST, **extra})


def online_estimate(run: Run) -> tuple[np.ndarray, FloatArray, FloatArray]:
    """Stamps, online K̂_e (N, 3) and the truth at those stamps (N, 3)."""
    online = next(s for s in run.streams if s.topic == ONLINE_TOPIC)
    truth = run.require(Role.TRUTH_STIFFNESS)
    idx = np.searchsorted(truth.t_ns, online.t_ns).clip(0, len(truth) - 1)
    return online.t_ns, online.values, truth.values[idx]


def segment_errors(run: Run, axis: int = 2) -> list[tuple[float, float, float]]:
    """Per constant-truth segment after the observer started: (truth, steady-state rel. error, settling s).

    Steady state: mean over the last 60 % of the segment.  Settling: time after the segment's start
    until the estimate stays within ±5 % of the truth.
    """
    t_ns, est, truth = online_estimate(run)
    k, e = truth[:, axis], est[:, axis]
    change = np.flatnonzero(np.diff(k) != 0) + 1
    bounds = [0, *change.tolist(), len(k)]
    out = []
    for a, b in itertools.pairwise(bounds):
        if b - a < 2 or t_ns[b - 1] - t_ns[a] < 500_000_000:  # segments shorter than 0.5 s
            continue
        tail = slice(a + int(0.4 * (b - a)), b)
        rel = abs(float(e[tail].mean()) / float(k[a]) - 1.0)
        outside = np.flatnonzero(np.abs(e[a:b] / k[a] - 1.0) > 0.05)
        settle = 0.0 if len(outside) == 0 else float(t_ns[a + outside[-1]] - t_ns[a]) * 1e-9
        out.append((float(k[a]), rel, settle))
    return out


def deformation_m(run: Run) -> FloatArray:
    """True deformation of the press surface along the normal, (N,) m, at the pose stamps."""
    rest = float(run.metadata["deftrack.truth.rest_position_z_m"])
    return rest - run.pose.values[:, 2]


def wrench_interpolated_to_pose(run: Run, wrench_delay_s: float = 0.0) -> Run:
    """``run`` as a table export writes it: the wrench linearly interpolated to the pose stamps.

    ``wrench_delay_s``: the F/T sensor stamps its samples this much after the pose clock's (a sensor
    has its own clock and latency; the simulator samples both on its 1 ms steps), shifted before the
    interpolation.  A bag exported to one row per pose sample does this to a slower F/T stream; the
    interpolation averages neighbouring samples, so the force's sample-to-sample differences shrink
    (a low-pass filter, as every F/T sensor has) much more than its noise about the mean; with a
    delay that is not a whole number of pose periods every row is such an average.  Beyond the
    wrench's first / last sample the value is held.
    """
    from dataclasses import replace

    pose, wrench = run.pose, run.wrench
    t = pose.t_ns.astype(np.float64)
    tw = wrench.t_ns.astype(np.float64) + wrench_delay_s * 1e9
    values = np.column_stack([np.interp(t, tw, wrench.values[:, c]) for c in range(wrench.values.shape[1])])
    interpolated = replace(wrench, t_ns=pose.t_ns, values=values)
    streams = [interpolated if s is wrench else s for s in run.streams]
    delay = f", its stamps {wrench_delay_s * 1e3:g} ms after the pose clock's" if wrench_delay_s else ""
    return run.with_streams(streams, [f"wrench {wrench.topic}: linearly interpolated to the pose stamps{delay} "
                                      "(tests/sim_helpers.wrench_interpolated_to_pose)"])


def interpolated_wrench_press_csv(path: Path, seed: int, *, duration_s: float = 10.0,
                                  stiffness_profile: str = "const:2000", wrench_rate_hz: float = 500.0,
                                  wrench_delay_s: float = 0.37e-3, config: dict[str, Any] | None = None) -> Path:
    """Simulate a 1 kHz press whose F/T sensor samples at ``wrench_rate_hz`` (stamped ``wrench_delay_s``
    after the pose clock) and write it as a CSV with the wrench interpolated to the pose stamps
    (issue 14: contact detection on filtered force; see :func:`wrench_interpolated_to_pose`).

    ``config``: the configuration to simulate with (default: the built-in one); its
    ``[sim] wrench_rate_hz`` is set to ``wrench_rate_hz``.  Returns ``path``.
    """
    from deftrack_cli.io import write_run
    from deftrack_cli.sim.loop import SimParams, simulate

    config = dict(config) if config is not None else load_config()
    config["sim"] = {**config.get("sim", {}), "wrench_rate_hz": wrench_rate_hz}
    run = simulate(SimParams(scenario="press", duration_s=duration_s, seed=seed,
                             stiffness_profile=stiffness_profile, config=config, progress=False))
    write_run(wrench_interpolated_to_pose(run, wrench_delay_s), path, "csv")
    return path


def true_stiffness_on_pose(run: Run, start_ns: int, axis: int = 2) -> FloatArray:
    """(N, 3) the run's true K_e along ``axis`` at its pose stamps from ``start_ns`` on, NaN elsewhere: a perfect
    first pass of the filter, for :func:`deftrack_cli.contact.refine_rest_position`."""
    pose, truth = run.pose, run.require(Role.TRUTH_STIFFNESS)
    k = np.full((len(pose.t_ns), 3), np.nan)
    inside = pose.t_ns >= start_ns
    k[inside, axis] = np.interp(pose.t_ns[inside], truth.t_ns, truth.values[:, axis])
    return k
