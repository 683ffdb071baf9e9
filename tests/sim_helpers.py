"""Shared helpers of the simulator tests: short runs and error measures against the logged truth."""

from __future__ import annotations

import itertools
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
