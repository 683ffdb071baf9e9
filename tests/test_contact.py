from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from sim_helpers import true_stiffness_on_pose

from deftrack_cli.contact import (
    ContactConfig,
    ContactGeometry,
    detect_contacts,
    estimated_axes,
    locate_environment,
    parse_normal,
)
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import Role
from deftrack_cli.synthetic import SyntheticSpec, generate


def _truth_rest(run) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([float(v) for v in run.metadata["deftrack.truth.rest_position_m"].split(",")])


def test_single_contact_with_evidence() -> None:
    run = generate(SyntheticSpec(duration_s=3.0, seed=3))
    w = run.wrench
    contacts = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    assert len(contacts) == 1
    c = contacts[0]
    assert c.end_ns is None
    assert 0.3 < (c.start_ns - w.t_ns[0]) * 1e-9 < 1.0
    assert "rose above" in c.evidence and "noise floor" in c.evidence and "ms" in c.evidence
    assert c.threshold_n > c.release_threshold_n > 0


def test_contact_lost_and_regained_gives_two_intervals() -> None:
    run = generate(SyntheticSpec(duration_s=6.0, lift_intervals=((2.5, 3.2),), seed=1))
    w = run.wrench
    contacts = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    assert len(contacts) == 2
    assert contacts[0].end_ns is not None and contacts[0].end_ns < contacts[1].start_ns
    assert "fell below" in contacts[0].evidence


def test_no_contact_and_configured_threshold() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(2000, dtype=np.int64) * 2_000_000
    f = rng.normal(0, 0.15, (2000, 3))
    assert detect_contacts(t, f, ContactConfig()) == ()
    f[1000:] += [0, 0, 3.0]
    (c,) = detect_contacts(t, f, ContactConfig(), threshold_n=1.5)
    assert "configured" in c.evidence and c.start_ns == t[1000]


def test_short_spike_is_debounced() -> None:
    t = np.arange(1000, dtype=np.int64) * 2_000_000
    f = np.zeros((1000, 3))
    f[500:503, 2] = 5.0  # 6 ms spike, debounce 20 ms
    assert detect_contacts(t, f, ContactConfig(min_threshold_n=0.5)) == ()


@pytest.mark.parametrize("on_environment", [False, True])
def test_either_sign_convention_gives_the_same_geometry(on_environment: bool) -> None:
    run = generate(SyntheticSpec(duration_s=3.0, force_on_environment=on_environment, seed=2))
    p, w = run.pose, run.wrench
    cfg = ContactConfig()
    (c,) = detect_contacts(w.t_ns, w.force_n, cfg)
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, cfg)
    assert g.axes == (2,)
    np.testing.assert_allclose(g.normal, [0, 0, -1], atol=0.1)
    assert g.force_sign == (1.0 if on_environment else -1.0)
    env = g.environment_force_n(w.force_n)[-100:, 2]
    assert env.mean() > 1.0  # force on the environment is positive into it


def test_rest_position_refined_beyond_threshold_crossing() -> None:
    """The log does not tell the rest position; the fit gets much closer than the onset position."""
    errors_fit, errors_onset = [], []
    for seed in range(4):
        run = generate(SyntheticSpec(duration_s=3.0, seed=seed))
        p, w = run.pose, run.wrench
        cfg = ContactConfig()
        (c,) = detect_contacts(w.t_ns, w.force_n, cfg)
        g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, cfg)
        truth = _truth_rest(run)[2]
        errors_fit.append(abs(g.rest_position_m[2] - truth))
        onset_z = np.interp(c.start_ns, p.t_ns, p.position_m[:, 2])
        errors_onset.append(abs(onset_z - truth))
    assert np.median(errors_onset) > 3e-4  # the threshold crossing is ~0.5 mm off
    # limited by 0.15 N force noise at K_e = 1000 N/m: ~0.1 mm, against ~0.5-0.9 mm at the crossing
    assert np.median(errors_fit) < 0.3 * np.median(errors_onset)
    assert max(errors_fit) < 2.5e-4


def test_normal_override_and_parse() -> None:
    np.testing.assert_array_equal(parse_normal("-z"), [0, 0, -1])
    np.testing.assert_allclose(parse_normal("1,1,0"), [2**-0.5, 2**-0.5, 0])
    with pytest.raises(ConfigError, match="--normal"):
        parse_normal("up")
    with pytest.raises(ConfigError):
        ContactConfig.from_config({"axes": "xq"})


def test_onset_fit_locates_the_kink_far_better_than_the_crossing() -> None:
    """eq. (6) switched on at the surface, fitted through the approach: microns, not 0.5 mm."""
    from deftrack_cli.rest_position import fit_rest_position

    errors = []
    for seed in range(6):
        run = generate(SyntheticSpec(duration_s=2.0, seed=seed, damping_knots=((0.0, 5.0 + 9.0 * seed),)))
        p, w = run.pose, run.wrench
        (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
        on = float(np.interp(c.start_ns, p.t_ns, p.position_m[:, 2]))
        fit = fit_rest_position(p.t_ns, p.position_m[:, 2], w.t_ns, w.force_n[:, 2], -1.0, c.start_ns, None, on)
        assert fit is not None and not fit.on_edge
        errors.append(abs(fit.rest_m - _truth_rest(run)[2]))
        assert 900.0 < fit.stiffness_n_per_m[0] < 1100.0  # K_e = 1000 N/m
        assert abs(fit.damping_ns_per_m - (5.0 + 9.0 * seed)) < 6.0
        assert 0 < fit.rest_std_m < 1e-4
    assert max(errors) < 6e-5 and np.median(errors) < 3e-5
    assert abs(on - _truth_rest(run)[2]) > 2e-4  # the crossing itself is far off


def test_onset_fit_models_a_stiffness_that_changes_during_the_onset() -> None:
    """A stiffness ramping 40 %/s through the onset: K(t) linear or quadratic in time keeps the rest position."""
    from deftrack_cli.rest_position import fit_rest_position

    run = generate(SyntheticSpec(duration_s=2.5, seed=4, stiffness_knots=((0.0, 800.0), (2.5, 1600.0))))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    on = float(np.interp(c.start_ns, p.t_ns, p.position_m[:, 2]))
    varying = fit_rest_position(p.t_ns, p.position_m[:, 2], w.t_ns, w.force_n[:, 2], -1.0, c.start_ns, None, on)
    constant = fit_rest_position(p.t_ns, p.position_m[:, 2], w.t_ns, w.force_n[:, 2], -1.0, c.start_ns, None, on,
                                 onset_degree=0)
    assert varying is not None and constant is not None
    assert varying.onset_model != "constant"
    truth = _truth_rest(run)[2]
    assert abs(varying.rest_m - truth) < abs(constant.rest_m - truth)
    assert abs(varying.rest_m - truth) < 4e-5


def test_rest_position_without_free_space_comes_from_the_ramp_or_not_at_all() -> None:
    """A log that starts inside the contact: no kink to see; the search edge says so instead of a number."""
    from deftrack_cli.rest_position import fit_rest_position

    run = generate(SyntheticSpec(duration_s=2.0, seed=0))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    inside = p.t_ns >= c.start_ns + 50_000_000
    w_in = w.t_ns >= c.start_ns + 50_000_000
    fit = fit_rest_position(p.t_ns[inside], p.position_m[inside, 2], w.t_ns[w_in], w.force_n[w_in, 2], -1.0,
                            c.start_ns + 50_000_000, None, float(p.position_m[inside, 2][0]))
    assert fit is None or fit.on_edge or abs(fit.rest_m - _truth_rest(run)[2]) < 3 * fit.rest_std_m + 2e-5


def test_rest_fit_normal_equations_match_the_explicit_design() -> None:
    """The per-trial sums of _Layout (samples binned by how many trials they touch) are X'WX and X'Wf of
    the design built sample by sample for each trial, and the arrow solve is the plain solve."""
    from deftrack_cli.rest_position import _Layout, _Samples, _solve

    rng = np.random.default_rng(3)
    n = 400
    tau = np.sort(rng.uniform(-0.3, 3.0, n))
    piece = np.where(tau < 0.6, -1, np.where(tau < 1.8, 0, np.where(tau < 2.2, -2, 1)))
    keep = piece > -2
    y = np.where(tau < 0, -1e-3 + 1e-4 * tau, 2e-3 * np.tanh(tau)) + rng.normal(0, 2e-5, n)
    data = _Samples(tau[keep], y[keep], rng.normal(0, 1e-3, n)[keep], rng.normal(2.0, 1.0, n)[keep], piece[keep])
    trials = np.linspace(-1.2e-3, 1.0e-3, 37)
    for degree in (-1, 0, 2):
        samples = data if degree >= 0 else _Samples(data.tau_s, data.y_m, data.v_m_s, data.f_n,
                                                    np.maximum(data.piece, 0))
        layout = _Layout(samples, 2, degree, 1.0e-3)  # samples deeper than 1 mm: the deep sums
        layout.reweight(rng.uniform(0.2, 1.0, len(samples.f_n)))
        ne = layout.normal_equations(trials)
        onset_terms = degree + 1
        for g, y_eq in enumerate(trials):
            u = samples.y_m - y_eq
            contact = u > 0
            x = np.zeros((len(u), 1 + onset_terms + 2))
            x[:, 0] = np.where(contact, samples.v_m_s, 0.0)
            for k in range(onset_terms):
                x[:, 1 + k] = np.where(contact & (samples.piece == -1), u * samples.tau_s ** k, 0.0)
            for j in range(2):
                x[:, 1 + onset_terms + j] = np.where(contact & (samples.piece == j), u, 0.0)
            normal, rhs = ne.dense(g)
            w = layout.weights
            np.testing.assert_allclose(normal, x.T @ (w[:, None] * x), rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(rhs, x.T @ (w * samples.f_n), rtol=1e-9, atol=1e-15)
        coef, rss = _solve(ne)
        for g in (0, 18, 36):
            normal, rhs = ne.dense(g)
            best = np.linalg.lstsq(normal, rhs, rcond=None)[0]
            rss_direct, rss_best = (float(ne.ff - 2 * c @ rhs + c @ normal @ c) for c in (coef[g], best))
            np.testing.assert_allclose(rss[g], rss_direct, rtol=1e-9)
            if coef[g, 0] > 0:  # D inside its bound: as good as the unconstrained least squares
                np.testing.assert_allclose(rss[g], rss_best, rtol=1e-6)


def test_steady_pieces_split_at_a_step_and_skip_a_sine() -> None:
    from deftrack_cli.rest_position import steady_pieces

    t = np.arange(0, 10_000_000_000, 1_000_000, dtype=np.int64)
    t_s = t * 1e-9
    step = np.where(t_s < 5.0, 1500.0, 3000.0) * (1 + 0.002 * np.sin(40 * t_s))
    pieces = steady_pieces(t, np.column_stack([step])[:, 0], 0, None)
    assert len(pieces) == 2
    assert pieces[0][1] < 4.9e9 and pieces[1][0] > 5.1e9  # data near the step left out
    assert pieces[0][0] >= 0.2e9  # and the filter's start-up
    sine = 2000.0 + 500.0 * np.sin(2 * np.pi * 0.5 * t_s)
    assert steady_pieces(t, sine, 0, None) == []


def test_whole_contact_fit_uses_the_holds_and_ramps() -> None:
    """Two steady stretches (a step between): the joint fit beats the onset fit and reports its spread."""
    from deftrack_cli.contact import refine_rest_position

    errors_onset, errors_joint = [], []
    for seed in range(4):
        run = generate(SyntheticSpec(duration_s=9.0, seed=seed))
        p, w = run.pose, run.wrench
        (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
        g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, ContactConfig())
        k = true_stiffness_on_pose(run, c.start_ns)
        refined = refine_rest_position(g, p.t_ns, p.position_m, w.t_ns, w.force_n, p.t_ns, k, None)
        assert len(refined.steady_pieces[2]) >= 2
        assert np.isfinite(refined.rest_position_std_m[2]) and refined.rest_position_std_m[2] < 2e-5
        assert not refined.checks
        errors_onset.append(abs(g.rest_position_m[2] - _truth_rest(run)[2]))
        errors_joint.append(abs(refined.rest_position_m[2] - _truth_rest(run)[2]))
    assert np.mean(errors_joint) < np.mean(errors_onset) and max(errors_joint) < 2e-5


def test_force_bias_removed_only_when_significant() -> None:
    from deftrack_cli.contact import noise_floor

    tared = generate(SyntheticSpec(duration_s=1.5, seed=2))
    biased = generate(SyntheticSpec(duration_s=1.5, seed=2, force_bias_n=(0.4, -0.25, 0.1)))
    auto = ContactConfig()
    assert auto.subtract_bias == "auto"
    floor = noise_floor(tared.wrench.t_ns, tared.wrench.force_n, auto)
    assert floor.bias_n == (0.0, 0.0, 0.0) and "not significant" in floor.bias_note
    floor = noise_floor(biased.wrench.t_ns, biased.wrench.force_n, auto)
    np.testing.assert_allclose(floor.bias_n, (0.4, -0.25, 0.1), atol=0.04)
    assert "not significant" not in floor.bias_note
    # always / never, as configured; and the note reaches the geometry
    always = ContactConfig.from_config({"subtract_bias": True})
    assert all(b != 0.0 for b in noise_floor(tared.wrench.t_ns, tared.wrench.force_n, always).bias_n)
    never = ContactConfig.from_config({"subtract_bias": False})
    assert noise_floor(biased.wrench.t_ns, biased.wrench.force_n, never).bias_n == (0.0, 0.0, 0.0)
    (c,) = detect_contacts(biased.wrench.t_ns, biased.wrench.force_n, auto)
    g = locate_environment(biased.pose.t_ns, biased.pose.position_m, biased.wrench.t_ns, biased.wrench.force_n, c,
                           auto)
    assert any("free-space force bias" in n for n in g.notes)
    with pytest.raises(ConfigError, match="subtract_bias"):
        ContactConfig.from_config({"subtract_bias": "sometimes"})


def test_light_contact_near_the_release_threshold_is_not_split() -> None:
    """A force hovering just above the release threshold dips below it with the noise: one contact."""
    rng = np.random.default_rng(1)
    t = np.arange(3000, dtype=np.int64) * 2_000_000  # 500 Hz, 6 s
    true = np.zeros(3000)
    true[500:2500] = 0.65  # on 1.0 N, off 0.5 N
    true[500:550] = 2.0    # a firm touch first
    f = rng.normal(0.0, 0.1, (3000, 3))
    f[:, 2] += true
    cfg = ContactConfig.from_config({"threshold_n": 1.0})
    contacts = detect_contacts(t, f, cfg)
    assert len(contacts) == 1, [c.evidence for c in contacts]
    assert contacts[0].end_ns is not None and abs(contacts[0].end_ns - int(t[2500])) < 40_000_000
    assert "averaged" in contacts[0].evidence


@pytest.mark.parametrize("window", [5, 21, 31])
def test_savitzky_golay_matches_scipy(window: int) -> None:
    from scipy.signal import savgol_filter

    from deftrack_cli.rest_position import savgol2

    y = np.cumsum(np.random.default_rng(window).normal(size=400))
    value, rate = savgol2(y, window, 1e-3)
    m = window // 2
    np.testing.assert_allclose(value[m:-m], savgol_filter(y, window, 2)[m:-m], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(rate[m:-m], savgol_filter(y, window, 2, deriv=1, delta=1e-3)[m:-m], rtol=1e-9,
                               atol=1e-7)
    assert np.isnan(value[:m]).all() and np.isnan(rate[-m:]).all()


def test_onset_fit_at_a_high_force_rate() -> None:
    """A 5 kHz F/T sensor: the same fit."""
    from deftrack_cli.rest_position import fit_rest_position

    run = generate(SyntheticSpec(duration_s=2.0, seed=1, wrench_rate_hz=5000.0))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    fit = fit_rest_position(p.t_ns, p.position_m[:, 2], w.t_ns, w.force_n[:, 2], -1.0, c.start_ns, None,
                            float(np.interp(c.start_ns, p.t_ns, p.position_m[:, 2])))
    assert fit is not None
    assert abs(fit.rest_m - _truth_rest(run)[2]) < 4e-5
    assert 900.0 < fit.stiffness_n_per_m[0] < 1100.0


def test_contact_levels_equal_the_numpy_form() -> None:
    from deftrack_cli.contact import _contact_levels

    rng = np.random.default_rng(31)
    for _ in range(100):
        n = int(rng.integers(1, 300))
        wrench = rng.standard_normal((n, 6)) * rng.choice([0.1, 1.0, 10.0])
        wrench[rng.random((n, 6)) < 0.02] = np.nan
        force, bias = wrench[:, :3], rng.standard_normal(3) * 0.1
        on, off = 1.0, 0.5
        magnitude = np.linalg.norm(force - bias, axis=1)
        level, cumulative = np.empty(n, dtype=np.int8), np.empty(n + 1)
        _contact_levels(force, bias, on, off, level, cumulative)
        np.testing.assert_array_equal(level, np.where(magnitude > on, 2, np.where(magnitude < off, 0, 1)))
        assert cumulative.tobytes() == np.concatenate([[0.0], np.cumsum(magnitude)]).tobytes()


def test_has_orientation_is_the_peak_to_peak_test() -> None:
    from deftrack_cli.model import Run, Stream
    from deftrack_cli.segment import has_orientation

    def run_with(quaternions: np.ndarray) -> Run:
        n = len(quaternions)
        values = np.column_stack([np.zeros((n, 3)), quaternions])
        pose = Stream("/pose", "x", Role.POSE, np.arange(n, dtype=np.int64), values,
                      ("x", "y", "z", "qx", "qy", "qz", "qw"), ("m", "m", "m", "", "", "", ""))
        return Run("log", "mcap", (pose,))

    identity = np.tile([0.0, 0.0, 0.0, 1.0], (50, 1))
    assert not has_orientation(run_with(identity))
    turned = identity.copy()
    turned[30] = [0.0, 0.0, np.sin(0.01), np.cos(0.01)]
    assert has_orientation(run_with(turned))
    turned[10, 0] = np.nan  # np.ptp propagates NaN, and NaN > 0 is False
    assert not has_orientation(run_with(turned))


def test_whole_contact_fit_keeps_the_onset_fits_model_of_k(monkeypatch: pytest.MonkeyPatch) -> None:
    """K ramping through the onset, then two holds: the whole-contact fit models K(t) at the onset as the onset
    fit chose it (linear or quadratic, not constant; that model alone is fitted), and still places the surface."""
    import deftrack_cli.contact as contact
    from deftrack_cli.contact import refine_rest_position

    run = generate(SyntheticSpec(duration_s=9.0, seed=2, stiffness_knots=(
        (0.0, 800.0), (2.5, 1600.0), (5.5, 1600.0), (5.5, 2400.0), (9.0, 2400.0))))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, ContactConfig())
    k = true_stiffness_on_pose(run, c.start_ns)
    asked: list[int | None] = []
    real = contact.fit_rest_position

    def spy(*args: Any, **kwargs: Any) -> Any:
        asked.append(kwargs.get("onset_degree"))
        return real(*args, **kwargs)

    monkeypatch.setattr(contact, "fit_rest_position", spy)
    refined = refine_rest_position(g, p.t_ns, p.position_m, w.t_ns, w.force_n, p.t_ns, k, None)
    onset, whole = g.onset_fits[2], refined.rest_fits[2]
    assert asked == [onset.onset_degree]
    assert onset.onset_degree > 0 and onset.onset_model != "constant"
    assert (whole.onset_degree, whole.onset_model) == (onset.onset_degree, onset.onset_model)
    assert abs(refined.rest_position_m[2] - _truth_rest(run)[2]) < 4e-5


def test_step_time_finds_a_jump_of_k_from_running_sums() -> None:
    from deftrack_cli.rest_position import _Samples, _step_time

    rng = np.random.default_rng(0)
    tau = np.arange(-0.3, 0.6, 0.002)
    y = 0.01 * np.maximum(tau + 0.1, 0.0)  # in contact from 0.1 s before the crossing, 10 mm/s
    k = np.where(tau < 0.137, 600.0, 4500.0)
    f = k * y + 15.0 * 0.01 * (y > 0) + rng.normal(0.0, 0.05, len(tau))
    data = _Samples(tau, y, np.full(len(tau), 0.01), f, np.full(len(tau), -1, dtype=np.int64))
    assert abs(_step_time(data, 0.0) - 0.137) < 0.004
    assert _step_time(data, 0.01) is None  # in contact for less than 20 ms on one side


def test_estimated_axes_of_several_contacts() -> None:
    def along(*axes: int) -> ContactGeometry:
        return ContactGeometry(np.zeros(3), np.array([0.0, 0.0, -1.0]), axes)

    assert estimated_axes([along(2), along(2, 0), along(1)]) == [0, 1, 2]
    assert estimated_axes([along(2)]) == [2]
    assert estimated_axes([]) == []
