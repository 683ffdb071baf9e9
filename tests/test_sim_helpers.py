"""The test-data helpers of sim_helpers.py do what they say (the benchmarks and other tests rely on them)."""

from __future__ import annotations

import numpy as np
from sim_helpers import wrench_interpolated_to_pose

from deftrack_cli.model import Role
from deftrack_cli.synthetic import SyntheticSpec, generate


def test_wrench_interpolated_to_pose_is_linear_between_the_sensor_samples() -> None:
    run = generate(SyntheticSpec(duration_s=2.0, jitter_s=0.0, seed=1))
    wrench = run.wrench
    out = wrench_interpolated_to_pose(run, wrench_delay_s=0.2e-3)
    pose, interpolated = out.pose, out.wrench
    assert np.array_equal(interpolated.t_ns, pose.t_ns)
    assert interpolated.columns == wrench.columns and interpolated.topic == wrench.topic
    # a pose stamp between two sensor samples (stamped 0.2 ms late) gets their weighted mean
    i = 1000
    t = float(pose.t_ns[i])
    stamps = wrench.t_ns.astype(np.float64) + 0.2e6
    j = int(np.searchsorted(stamps, t)) - 1
    w = (t - stamps[j]) / (stamps[j + 1] - stamps[j])
    assert 0.0 < w < 1.0
    np.testing.assert_allclose(interpolated.values[i], (1 - w) * wrench.values[j] + w * wrench.values[j + 1])
    # everything else is untouched, and a note says what was done
    assert out.require(Role.TRUTH_STIFFNESS) is run.require(Role.TRUTH_STIFFNESS)
    assert any("interpolated to the pose stamps" in note for note in out.notes)


def test_interpolation_shrinks_the_differences_more_than_the_spread() -> None:
    """What makes the interpolated export hard for a noise floor taken from differences (issue 14)."""
    run = generate(SyntheticSpec(duration_s=2.0, seed=2))
    free_space = slice(0, 200)  # the tool touches after 0.5 s
    raw = run.wrench.force_n[free_space, 2]
    out = wrench_interpolated_to_pose(run, wrench_delay_s=0.37e-3).wrench.force_n[: 2 * 200, 2]
    ratio_of_differences = np.std(np.diff(out)) / np.std(np.diff(raw))
    ratio_of_spread = np.std(out) / np.std(raw)
    assert ratio_of_differences < 0.5 < 0.7 < ratio_of_spread
