"""Closed-loop `assembly` (section IV): a real peg-in-hole through pybullet's contact, phases A-D."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from sim_helpers import online_estimate

from deftrack_cli.config import load_config
from deftrack_cli.model import Role
from deftrack_cli.sim.loop import SimParams, simulate


@pytest.mark.slow
def test_assembly_reaches_phase_d_with_the_peg_in_the_hole() -> None:
    run = simulate(SimParams(scenario="assembly", duration_s=13.0, seed=0, config=load_config()))
    phase = run.require(Role.TRUTH_PHASE)
    labels = [phase.label_at(i) for i in range(len(phase))]
    # the phases come in order, each one present
    order = [labels[0]] + [b for a, b in itertools.pairwise(labels) if a != b]
    assert order == ["A", "B", "C", "D"]
    hole = np.array([float(v) for v in run.metadata["deftrack.truth.hole_center_m"].split(",")])
    tip = run.pose.values[-1000:, :3].mean(axis=0)
    # in the hole: within the hole's radius of its axis (the substrate moves by a few mm at most) and
    # well below the mouth; the peg is upright again
    assert np.linalg.norm(tip[:2] - hole[:2]) < 0.005
    assert hole[2] - tip[2] > 0.010
    def tool_axis_z(q: np.ndarray) -> float:  # z component of the tool's z axis (peg axis)
        x, y = q[0], q[1]
        return float(1.0 - 2.0 * (x * x + y * y))

    assert abs(tool_axis_z(run.pose.values[0, 3:])) < 0.995  # it started tilted (the edge touches first)
    assert abs(tool_axis_z(run.pose.values[-1, 3:])) > 0.9995  # and ended upright in the hole
    # the truth says where the contact is not a spring: z from where the rim enters the hole in phase B
    # (the tool sinks while the substrate springs back), never at the first touch
    truth_k = run.require(Role.TRUTH_STIFFNESS)
    truth_phase = np.array(labels)[np.searchsorted(phase.t_ns, truth_k.t_ns).clip(0, len(phase) - 1)]
    z_in_b = truth_k.values[truth_phase == "B", 2]
    assert np.isfinite(z_in_b[: len(z_in_b) // 4]).all() and np.isnan(z_in_b).mean() > 0.1
    assert any("NaN where the contact is not a spring" in note for note in run.notes)
    # phase D estimates every axis while the stiffness varies (operator profiles)
    t_ns, est, truth = online_estimate(run)
    d_start = run.pose.t_ns[labels.index("D")]
    late = t_ns > max(d_start, t_ns[-1] - 2_000_000_000)
    assert late.any()
    # the truth is NaN where the peg slides along an axis it loads (on seed 0, y over the last ~0.6 s: how
    # long depends on the controller's contact location); compared where it is a spring, most of the hold
    assert np.isfinite(truth[late]).mean(axis=0).min() > 0.6
    rel = np.abs(est[late] / truth[late] - 1.0)
    # median errors over seeds 0-11, bias and noise learnt from the quiet end of the release (2026-12-21):
    # x 0.4-13.3 % (12.2 % on seed 0), y 0.7-6.0 %, z 0.7-8.4 %; before, with the free space found from the
    # force and growing with the push, x 0.9-15.8 %, y 0.7-10.3 %, z 0.9-4.4 %
    assert np.all(np.nanmedian(rel, axis=0) < (0.15, 0.10, 0.10)), np.nanmedian(rel, axis=0)
    assert (np.nanmax(truth[late], axis=0) - np.nanmin(truth[late], axis=0)).min() > 50  # it varied on every axis
    # and the substrate is held at the desired deformation: |f| / K_e (eq. (6) at rest) per axis
    k_true = run.require(Role.TRUTH_STIFFNESS)
    last_s = run.wrench.t_ns > run.wrench.t_ns[-1] - 1_000_000_000
    k_at = k_true.values[np.searchsorted(k_true.t_ns, run.wrench.t_ns[last_s]).clip(0, len(k_true) - 1)]
    deformation = np.abs(run.wrench.force_n[last_s]) / k_at
    desired = np.array([float(v) for v in run.metadata["deftrack.hold_deformation_m"].split(",")])
    # within 20 % (y: 30 %, the friction along y is in its force too: 1.21 mm for 1 mm on seed 0)
    ratio = np.nanmean(deformation, axis=0) / desired
    assert np.all(np.abs(ratio - 1.0) < (0.2, 0.3, 0.2)), ratio


@pytest.mark.slow
def test_phase_d_runs_the_detector_only_where_it_can_find_a_contact(monkeypatch: pytest.MonkeyPatch) -> None:
    """The push looks at each control period's new F/T samples; the detector runs on an axis only once fit_window_s
    follow its first rise (or its detected onset).  The run is the one the detector at every period gives."""
    import deftrack_cli.contact as contact
    from deftrack_cli.sim import loop

    calls: list[int] = []
    real_detect = contact.detect_contacts

    def counted(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return real_detect(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(contact, "detect_contacts", counted)
    params = SimParams(scenario="assembly", duration_s=12.0, seed=0, progress=False)
    skipping = simulate(params)
    skipped_calls = len(calls)

    # the earliest onsets always the first sample, none remembered: the detector at every period
    monkeypatch.setattr(loop.Tracker, "_earliest_onsets", lambda self, *args: [0, 0, 0])
    calls.clear()
    every_period = simulate(params)
    assert len(calls) > 2 * skipped_calls, (skipped_calls, len(calls))  # (186 and 471 on seed 0; 70 are phase A's)
    for fast, slow in zip(skipping.streams, every_period.streams, strict=True):
        np.testing.assert_array_equal(fast.t_ns, slow.t_ns)
        np.testing.assert_array_equal(fast.values, slow.values)
    assert [n for n in skipping.notes if "phase D" in n] == [n for n in every_period.notes if "phase D" in n]
