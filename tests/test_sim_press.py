"""Closed-loop `press` runs (section III): the online estimate and the deformation tracking vs the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sim_helpers import deformation_m, fast_config, online_estimate, segment_errors

from deftrack_cli.errors import ConfigError, SimError
from deftrack_cli.model import Role, Run
from deftrack_cli.sim.loop import SimParams, simulate

DESIRED_M = 0.003


def _press(profile: str, duration_s: float, tmp: Path | None = None, seed: int = 3) -> Run:
    return simulate(SimParams(duration_s=duration_s, seed=seed, stiffness_profile=profile,
                              desired_deformation_m=DESIRED_M, config=fast_config(), profile_dir=tmp))


def _assert_tracking_settled(run: Run, tolerance: float = 0.05) -> None:
    last = deformation_m(run)[-1000:]
    assert abs(float(last.mean()) - DESIRED_M) < tolerance * DESIRED_M
    assert float(last.std()) < 0.1 * DESIRED_M


@pytest.mark.parametrize("profile,duration_s", [
    ("const:2000", 4.0),
    ("step:1500,3000@2.5,1000@4.5", 6.5),
    ("ramp:1500,3000@2-3", 5.0),
])
def test_piecewise_constant_profiles_meet_the_paper_accuracy(profile: str, duration_s: float) -> None:
    run = _press(profile, duration_s)
    segments = segment_errors(run)
    assert segments, "the observer never ran"
    for truth, rel_error, settling_s in segments:
        assert rel_error < 0.01, f"K_e = {truth:.0f} N/m: steady-state error {rel_error:.2%}"
        assert settling_s < 0.5, f"K_e = {truth:.0f} N/m: settling {settling_s:.2f} s"
    _assert_tracking_settled(run)


def test_step_down_settles_within_half_a_second_on_a_smoothed_estimate() -> None:
    run = _press("step:3000,1000@2.5", 4.0)
    t_ns, est, truth = online_estimate(run)
    smooth = np.convolve(est[:, 2], np.ones(5) / 5, mode="same")  # 50 ms at the 100 Hz control rate
    after = np.flatnonzero(truth[:, 2] == 1000.0)
    outside = np.flatnonzero(np.abs(smooth[after[:-3]] / 1000.0 - 1) > 0.05)
    settle_s = float(t_ns[after[outside[-1]]] - t_ns[after[0]]) * 1e-9 if len(outside) else 0.0
    assert settle_s < 0.5


@pytest.mark.parametrize("profile,median_limit,tracking", [
    ("sine:2000,400,0.2", 0.02, 0.1),
    ("operator:4,2000,0.3", 0.08, 0.2),  # the law follows a moving K_e with the observer's ~0.5 s lag
])
def test_time_varying_profiles_are_followed(profile: str, median_limit: float, tracking: float) -> None:
    run = _press(profile, 5.0)
    t_ns, est, truth = online_estimate(run)
    settled = t_ns > t_ns[0] + 500_000_000  # after the observer's first 0.5 s
    rel = np.abs(est[settled, 2] / truth[settled, 2] - 1.0)
    assert float(np.median(rel)) < median_limit
    _assert_tracking_settled(run, tracking)


def test_csv_and_per_axis_profiles(tmp_path: Path) -> None:
    (tmp_path / "k.csv").write_text("time_s,stiffness_n_per_m\n0,2500\n2.5,2500\n3,1500\n", encoding="utf-8")
    run = _press("x=const:700;z=k.csv", 4.5, tmp_path)
    truth = run.require(Role.TRUTH_STIFFNESS)
    assert np.all(truth.values[:, 0] == 700) and np.all(truth.values[:, 1] == 2000)
    assert truth.values[0, 2] == 2500 and truth.values[-1, 2] == 1500
    for _, rel_error, _ in segment_errors(run):
        assert rel_error < 0.01
    _assert_tracking_settled(run)


def test_phases_and_same_seed_same_data() -> None:
    a = _press("const:2000", 2.5, seed=5)
    b = _press("const:2000", 2.5, seed=5)
    c = _press("const:2000", 2.5, seed=6)
    np.testing.assert_array_equal(a.pose.values, b.pose.values)
    np.testing.assert_array_equal(a.wrench.values, b.wrench.values)
    assert not np.array_equal(a.pose.values, c.pose.values)
    assert a.metadata["deftrack.truth.rest_position_z_m"] != c.metadata["deftrack.truth.rest_position_z_m"]
    # phase B starts when the tool really touches the surface (ground truth, not the detector); the
    # recorded pose carries 10 µm of noise, more than the 20 µm the tool moves per step: look at a
    # noise-free one
    exact = simulate(SimParams(duration_s=2.5, seed=5, stiffness_profile="const:2000", desired_deformation_m=DESIRED_M,
                               config=fast_config(**{"sim.position_noise_m": 0.0})))
    for run in (a, exact):
        phase = run.require(Role.TRUTH_PHASE)
        labels = [phase.label_at(i) for i in range(len(phase))]
        assert labels[0] == "A"
        assert set(labels) <= {"A", "B", "D"}
    first_b = labels.index("B")
    assert deformation_m(exact)[first_b] > 0 >= deformation_m(exact)[first_b - 1]


def test_bad_parameters_are_one_sentence() -> None:
    with pytest.raises(ConfigError, match="scenario"):
        simulate(SimParams(scenario="juggle"))
    with pytest.raises(ConfigError, match="duration"):
        simulate(SimParams(duration_s=-1))
    with pytest.raises(ConfigError, match="grammar"):
        simulate(SimParams(stiffness_profile="const:x"))
    with pytest.raises(SimError, match="display"):
        import os

        old = os.environ.pop("DISPLAY", None)
        try:
            simulate(SimParams(duration_s=0.1, gui=True, config=fast_config()))
        finally:
            if old is not None:
                os.environ["DISPLAY"] = old
