"""Phase segmentation A-D on constructed runs whose phases are known by construction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deftrack_cli.contact import ContactConfig, detect_contacts
from deftrack_cli.phases import (
    PhaseConfig,
    angular_speed_rad_s,
    compare_with_truth,
    label_samples,
    linear_speed_m_s,
    noise_speed,
    phase_statistics,
    rotation_increments,
    segment_phases,
)

RATE_HZ = 1000.0
T0_NS = 1_700_000_000_000_000_000


def _construct(seed: int = 0, *, rotate: bool = True, lift: tuple[float, float] | None = None,
               start_in_contact: bool = False) -> dict[str, np.ndarray]:
    """A 6 s run: approach until 1.0 s, slide 1.0-2.5 s, rotate 2.5-3.5 s, hold after.

    Returns stamps, position (m), quaternion, force (N, on the tool: +z when pressing down along -z)
    and the true label of every sample.
    """
    rng = np.random.default_rng(seed)
    t_s = np.arange(0, 6.0, 1 / RATE_HZ)
    t_ns = T0_NS + np.round(t_s * 1e9).astype(np.int64) + rng.integers(-20_000, 20_000, len(t_s))
    t_ns.sort()
    surface_z = 0.2
    z = np.where(t_s < 1.0, surface_z + 0.01 * (1.0 - t_s), surface_z - 0.002 * np.clip((t_s - 1.0) / 0.3, 0, 1))
    if start_in_contact:
        z = np.full_like(t_s, surface_z - 0.002)
    x = 0.5 + np.where((t_s > 1.0) & (t_s < 2.5), 0.01 * (t_s - 1.0), 0.015 * (t_s >= 2.5))
    if not rotate:  # a press: no exploration slide
        x = np.full_like(t_s, 0.5)
    y = np.full_like(t_s, 0.1)
    if lift is not None:
        up = (t_s >= lift[0]) & (t_s < lift[1])
        z = np.where(up, surface_z + 0.003, z)
    angle = np.zeros_like(t_s)
    if rotate:
        s = np.clip((t_s - 2.5) / 1.0, 0, 1)
        angle = 0.2 * (3 * s**2 - 2 * s**3)  # smooth 0.2 rad turn between 2.5 and 3.5 s
    quat = Rotation.from_rotvec(np.column_stack([angle, np.zeros_like(angle), np.zeros_like(angle)])).as_quat()
    depth = np.clip(surface_z - z, 0, None)
    force = np.zeros((len(t_s), 3))
    force[:, 2] = 2000.0 * depth
    position = np.column_stack([x, y, z]) + rng.normal(0, 20e-6, (len(t_s), 3))
    force += rng.normal(0, 0.15, force.shape)
    quat = (Rotation.from_quat(quat) * Rotation.from_rotvec(rng.normal(0, 1e-4, (len(t_s), 3)))).as_quat()
    truth = np.where(depth <= 0, "A", np.where(t_s < 2.5, "B", np.where(t_s < 3.5, "C", "D")))
    if not rotate:
        truth = np.where(depth <= 0, "A", np.where(t_s < 1.3, "B", "D"))
    return {"t_ns": t_ns, "position": position, "quat": quat, "force": force, "truth": truth}


def _segment(data: dict[str, np.ndarray], orientation: bool = True):  # type: ignore[no-untyped-def]
    contacts = detect_contacts(data["t_ns"], data["force"], ContactConfig())
    return segment_phases(data["t_ns"], data["position"], data["quat"] if orientation else None, contacts,
                          PhaseConfig(), origin_ns=int(data["t_ns"][0]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_full_assembly_shape_gives_abcd(seed: int) -> None:
    data = _construct(seed)
    seg = _segment(data)
    assert [iv.phase for iv in seg.intervals] == ["A", "B", "C", "D"]
    labels = label_samples(seg.intervals, data["t_ns"])
    agreement = compare_with_truth(labels, data["truth"], data["t_ns"])
    assert agreement.framewise_agreement >= 0.97
    assert agreement.matched_boundaries == 3
    # the C -> D boundary is where the rotation settles (3.5 s), within the smoothing window
    c_end = (seg.intervals[2].end_ns - data["t_ns"][0]) * 1e-9
    assert 3.3 < c_end < 3.6
    assert "rose above" in seg.intervals[0 + 1].evidence
    assert "rad/s" in seg.intervals[2].evidence and "steady" in seg.intervals[3].evidence


def test_intervals_cover_the_run_without_gaps() -> None:
    data = _construct(3)
    seg = _segment(data)
    assert seg.intervals[0].start_ns == data["t_ns"][0]
    assert seg.intervals[-1].end_ns == data["t_ns"][-1]
    for prev, nxt in zip(seg.intervals, seg.intervals[1:], strict=False):
        assert prev.end_ns == nxt.start_ns


def test_press_without_rotation_is_a_b_d() -> None:
    data = _construct(4, rotate=False)
    seg = _segment(data)
    assert seg.phases_found() == "ABD"
    d_start = (seg.intervals[2].start_ns - data["t_ns"][0]) * 1e-9
    assert 1.25 < d_start < 1.45  # the press reaches its depth at 1.3 s


def test_contact_lost_and_regained_starts_a_new_a() -> None:
    data = _construct(5, rotate=False, lift=(3.0, 3.6))
    seg = _segment(data)
    phases = [iv.phase for iv in seg.intervals]
    assert phases.count("A") == 2
    second_a = [iv for iv in seg.intervals if iv.phase == "A"][1]
    assert "contact lost" in second_a.evidence
    assert abs((second_a.start_ns - data["t_ns"][0]) * 1e-9 - 3.0) < 0.05


def test_run_starting_in_contact_has_no_a() -> None:
    """A tool standing still under a constant force: a static press and a sensor offset look the same, so
    the force is taken as bias unless the user says the sensor is tared (--force-bias 0,0,0)."""
    data = _construct(6, rotate=False, start_in_contact=True)
    assert _segment(data).phases_found() == "A"
    contacts = detect_contacts(data["t_ns"], data["force"], ContactConfig(force_bias_n=(0.0, 0.0, 0.0)))
    seg = segment_phases(data["t_ns"], data["position"], None, contacts, PhaseConfig(), origin_ns=int(data["t_ns"][0]))
    assert seg.intervals[0].phase in ("B", "D")
    assert "A" not in seg.phases_found()


def test_no_orientation_reports_no_c_and_says_why() -> None:
    data = _construct(7)
    seg = _segment(data, orientation=False)
    assert "C" not in seg.phases_found()
    assert any("phase C" in n for n in seg.notes)


def test_speed_estimators_measure_known_motion() -> None:
    t_ns = T0_NS + np.arange(2000) * 1_000_000
    t_s = (t_ns - T0_NS) * 1e-9
    position = np.column_stack([0.01 * t_s, np.zeros_like(t_s), np.zeros_like(t_s)])  # 10 mm/s
    assert np.allclose(linear_speed_m_s(t_ns, position, 0.05)[100:-100], 0.01, rtol=1e-6)
    quat = Rotation.from_rotvec(np.column_stack([0.5 * t_s, 0 * t_s, 0 * t_s])).as_quat()  # 0.5 rad/s
    assert np.allclose(angular_speed_rad_s(t_ns, quat, 0.05)[100:-100], 0.5, rtol=1e-6)
    assert np.allclose(np.linalg.norm(rotation_increments(quat), axis=1), 0.5e-3, rtol=1e-6)


def test_noise_speed_is_independent_of_steady_motion() -> None:
    rng = np.random.default_rng(0)
    t_ns = T0_NS + np.arange(5000) * 1_000_000
    still = rng.normal(0, 20e-6, (5000, 3))
    moving = still + np.column_stack([np.arange(5000) * 1e-5, np.zeros(5000), np.zeros(5000)])
    a = noise_speed(t_ns, np.diff(still, axis=0), 0.05)
    b = noise_speed(t_ns, np.diff(moving, axis=0), 0.05)
    assert a > 0 and abs(a - b) / a < 1e-6
    # the estimator's speed on still data is of the order of the predicted noise speed
    measured = float(np.median(linear_speed_m_s(t_ns, still, 0.05)))
    assert 0.3 * a < measured < 3 * a


def test_phase_statistics_per_interval() -> None:
    data = _construct(8)
    seg = _segment(data)
    normal_force = data["force"][:, 2]
    depth = np.clip(0.2 - data["position"][:, 2], 0, None)
    stiffness = np.full(len(depth), 2000.0)
    stats = phase_statistics(seg.intervals, data["t_ns"], normal_force, depth, stiffness, data["quat"])
    by_phase = dict(zip([iv.phase for iv in seg.intervals], stats, strict=True))
    assert abs(by_phase["D"]["mean_normal_force_n"] - 4.0) < 0.1
    assert abs(by_phase["D"]["mean_deformation_m"] - 0.002) < 1e-4
    assert abs(by_phase["C"]["angular_travel_rad"] - 0.2) < 0.03
    assert by_phase["A"]["peak_normal_force_n"] < 1.0


def test_truth_comparison_counts_unmatched_boundaries() -> None:
    t_ns = np.arange(10) * 100_000_000
    truth = np.array(list("AAAABBBBDD"))
    predicted = np.array(list("AAABBBBBBB"))
    cmp = compare_with_truth(predicted, truth, t_ns)
    assert cmp.framewise_agreement == pytest.approx(0.7)
    assert cmp.true_boundaries == 2 and cmp.matched_boundaries == 1
    assert cmp.boundary_errors_s[0] == pytest.approx(0.1)


def test_snap_ends_the_insertion_even_while_rotations_go_on() -> None:
    """A snap-fit: the force builds up to 12 N while the part turns, then drops to 4 N at 3.0 s."""
    rng = np.random.default_rng(9)
    t_s = np.arange(0, 5.0, 1 / RATE_HZ)
    t_ns = T0_NS + np.round(t_s * 1e9).astype(np.int64)
    position = np.column_stack([np.full_like(t_s, 0.5), np.full_like(t_s, 0.1), 0.2 - 0.002 * (t_s > 1.0)])
    position += rng.normal(0, 20e-6, position.shape)
    angle = 0.3 * np.sin(2 * np.pi * 0.7 * t_s) * (t_s > 1.2)  # a hand that never holds still
    quat = Rotation.from_rotvec(np.column_stack([angle, 0 * t_s, 0 * t_s])).as_quat()
    force = np.zeros((len(t_s), 3))
    force[:, 2] = np.where(t_s < 1.0, 0.0, np.where(t_s < 3.0, 1.0 + 5.5 * (t_s - 1.0), 4.0))
    force += rng.normal(0, 0.05, force.shape)
    contacts = detect_contacts(t_ns, force, ContactConfig())
    seg = segment_phases(t_ns, position, quat, contacts, PhaseConfig(), wrench_t_ns=t_ns, force_n=force)
    phases = {iv.phase: iv for iv in seg.intervals}
    assert "C" in phases and "D" in phases
    snap_s = (phases["D"].start_ns - T0_NS) * 1e-9
    assert abs(snap_s - 3.0) < 0.02
    assert "snap" in phases["D"].evidence


def test_press_holding_at_the_edge_of_the_deformation_band_is_d_promptly() -> None:
    """The deformation creeps to 2.71 mm (band 2.7-3.3 mm) with 15 um noise: D from where it enters."""
    rng = np.random.default_rng(4)
    t_s = np.arange(0, 5.0, 1 / RATE_HZ)
    t_ns = T0_NS + np.round(t_s * 1e9).astype(np.int64)
    deformation = np.where(t_s < 1.0, np.nan, np.clip(2.6e-3 + 0.05e-3 * (t_s - 2.0), 0.0, 2.71e-3))
    deformation = deformation + rng.normal(0, 15e-6, len(t_s))
    enters_s = 2.0 + 0.1 / 0.05  # 2.6 mm + 0.05 mm/s reaches 2.7 mm at 4.0 s
    position = np.column_stack([np.full_like(t_s, 0.5), np.full_like(t_s, 0.1),
                                0.2 - np.nan_to_num(deformation)]) + rng.normal(0, 5e-6, (len(t_s), 3))
    force = np.zeros((len(t_s), 3))
    force[:, 2] = np.where(t_s < 1.0, 0.0, 3.0) + rng.normal(0, 0.05, len(t_s))
    contacts = detect_contacts(t_ns, force, ContactConfig())
    seg = segment_phases(t_ns, position, None, contacts, PhaseConfig(), wrench_t_ns=t_ns, force_n=force,
                         deformation_m=deformation, desired_deformation_m=3e-3)
    phases = {iv.phase: iv for iv in seg.intervals}
    assert "D" in phases, seg.intervals
    assert abs((phases["D"].start_ns - T0_NS) * 1e-9 - enters_s) < 0.1
