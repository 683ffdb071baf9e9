"""A stiffness users can trust (issue 14): sensor offsets, filtered force, self-checks, the headline.

Each test builds a log that used to give a wrong number with no warning, and pins what deftrack says now.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sim_helpers import true_stiffness_on_pose
from typer.testing import CliRunner

from deftrack_cli.analysis import estimate_run
from deftrack_cli.cli.app import app
from deftrack_cli.commands.estimate import format_summary
from deftrack_cli.config import load_config
from deftrack_cli.contact import ContactConfig, detect_contacts, noise_floor
from deftrack_cli.errors import ConfigError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.model import Role
from deftrack_cli.synthetic import SyntheticSpec, generate

REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "real_logs"
runner = CliRunner()


def _worst_steady_error(summary: dict) -> float:  # type: ignore[type-arg]
    return max(seg["steady_state_error"] for seg in summary["truth_metrics"]["z"]["segments"])


def test_a_large_sensor_offset_is_bias_not_contact() -> None:
    """4.9 N of tool weight and bias in free space (as on the iiwa forearm logs): removed, said so, K right."""
    bias = (0.8, -1.2, 4.7)
    clean = estimate_run(generate(SyntheticSpec(seed=2)), load_config())
    biased = estimate_run(generate(SyntheticSpec(seed=2, force_bias_n=bias)), load_config())
    np.testing.assert_allclose(biased.summary["force_bias_removed_n"], bias, atol=0.03)
    assert abs(biased.summary["contact_onset_s"] - clean.summary["contact_onset_s"]) < 0.02
    assert _worst_steady_error(dict(biased.summary)) < 0.01
    assert "sensor offset removed" in format_summary(biased.summary)
    assert biased.summary["axes"]["z"]["identifiable"]


def test_a_force_that_follows_the_motion_at_the_start_is_contact() -> None:
    """A log that starts inside the environment: the force follows the motion, so no bias is removed."""
    run = generate(SyntheticSpec(duration_s=4.0, seed=1, rest_offset_m=-0.001))
    p, w = run.pose, run.wrench
    floor = noise_floor(w.t_ns, w.force_n, ContactConfig(), motion=(p.t_ns, p.position_m))
    assert floor.starts_in_contact and floor.bias_n == (0.0, 0.0, 0.0)
    assert "follows" in floor.bias_note or "varies with the tool's motion" in floor.bias_note
    (contact, *_) = detect_contacts(w.t_ns, w.force_n, ContactConfig(), motion=(p.t_ns, p.position_m))
    assert contact.start_ns - int(w.t_ns[0]) < 50_000_000


def test_a_still_tool_under_a_constant_force_is_an_offset_unless_told() -> None:
    t = np.arange(2000, dtype=np.int64) * 1_000_000
    rng = np.random.default_rng(0)
    force = rng.normal(0.0, 0.1, (2000, 3)) + np.array([0.5, -0.3, 6.0])
    position = np.tile([0.5, 0.0, 0.3], (2000, 1)) + rng.normal(0.0, 1e-5, (2000, 3))
    floor = noise_floor(t, force, ContactConfig(), motion=(t, position))
    assert not floor.starts_in_contact
    np.testing.assert_allclose(floor.bias_n, (0.5, -0.3, 6.0), atol=0.02)
    told = noise_floor(t, force, ContactConfig(force_bias_n=(0.0, 0.0, 0.0)), motion=(t, position))
    assert told.bias_n == (0.0, 0.0, 0.0) and "--force-bias" in told.bias_note
    window = noise_floor(t, force, ContactConfig(free_space_until_s=0.5), motion=(t, position))
    assert "--free-space-until" in window.bias_note
    with pytest.raises(ConfigError, match="force-bias"):
        ContactConfig.from_config({"force_bias_n": [1.0, 2.0]})


def test_noise_floor_comes_from_the_values_not_their_differences() -> None:
    """A low-pass filtered force: sample-to-sample differences shrink, the values' spread does not."""
    rng = np.random.default_rng(3)
    t = np.arange(4000, dtype=np.int64) * 1_000_000
    white = rng.normal(0.0, 0.15, (4000 + 20, 3))
    filtered = np.stack([np.convolve(white[:, a], np.ones(20) / 20, mode="valid")[:4000] for a in range(3)], axis=1)
    filtered *= 0.15 / filtered.std(axis=0)  # the same spread as the white noise
    floor = noise_floor(t, filtered, ContactConfig())
    expected = 0.15 * np.sqrt(3)
    assert 0.8 * expected < floor.noise_floor_n < 1.2 * expected
    assert detect_contacts(t, filtered, ContactConfig()) == ()


def test_sliding_is_not_a_spring() -> None:
    """The tool slides 100 mm along the surface while pressing 2 mm: a 'sliding' finding, no stiffness."""
    run = generate(SyntheticSpec(seed=1))
    pose = run.pose
    t_s = (pose.t_ns - run.start_ns) * 1e-9
    values = pose.values.copy()
    values[:, 0] += np.clip((t_s - 1.0) / 7.0, 0.0, 1.0) * 0.1
    slid = replace(run, streams=tuple(replace(s, values=values) if s is pose else s for s in run.streams))
    summary = estimate_run(slid, load_config()).summary
    assert "sliding" in [c["code"] for c in summary["checks"]]
    assert not summary["axes"]["z"]["identifiable"] and summary["axes"]["z"]["stiffness_n_per_m"] is None
    assert all(c["mean_stiffness_n_per_m"] is None for c in summary["axes"]["z"]["per_contact"])
    row = next(line for line in format_summary(summary).splitlines() if line.startswith("z "))
    assert "n/a" in row and "not identifiable" in row and "sliding" in row


def test_wrong_normal_gives_implausible_deformation() -> None:
    """A normal forced the wrong way: the tool is 'outside' what it presses on; warned, not reported."""
    result = estimate_run(generate(SyntheticSpec(seed=0)), load_config(), normal=np.array([0.0, 0.0, 1.0]))
    codes = {c["code"] for c in result.summary["checks"]}
    assert codes & {"implausible-deformation", "rest-position-unlocated", "stiffness-at-bound"}
    assert not result.summary["axes"]["z"]["identifiable"]


def test_headline_is_the_steady_median_with_the_rest_position_in_its_spread() -> None:
    summary = estimate_run(generate(SyntheticSpec(seed=0)), load_config()).summary
    z = summary["axes"]["z"]
    (contact,) = z["per_contact"]
    assert contact["basis"] == "steady stretches" and len(contact["stretches"]) >= 3
    truth = [seg["truth"] for seg in summary["truth_metrics"]["z"]["segments"]]
    for stretch in contact["stretches"]:  # each steady stretch: the filter and least squares both near a truth level
        nearest = min(truth, key=lambda k: abs(k - stretch["least_squares_n_per_m"]))
        assert abs(stretch["filter_median_n_per_m"] - nearest) < 0.02 * nearest
        assert abs(stretch["least_squares_n_per_m"] - nearest) < 0.02 * nearest
    assert z["stiffness_n_per_m"] == contact["stiffness_n_per_m"]
    assert contact["stiffness_std_from_rest_position_n_per_m"] > 0
    assert contact["stiffness_std_n_per_m"] >= contact["stiffness_std_from_rest_position_n_per_m"]
    assert summary["rest_position_std_m"][2] is not None and summary["rest_position_std_m"][2] < 3e-5
    assert not summary["checks"]


@pytest.mark.parametrize("seed", [1, 4])
def test_interpolated_wrench_csv_press(tmp_path: Path, seed: int) -> None:
    """A 500 Hz wrench interpolated to 1 kHz pose stamps in a CSV: no contact in free space, K within 1 %."""
    from tests.sim_helpers import interpolated_wrench_press_csv

    path = interpolated_wrench_press_csv(tmp_path / "press.csv", seed)
    run = read_run(path)
    surface = float(run.metadata["deftrack.truth.rest_position_z_m"])
    touch_ns = int(run.pose.t_ns[np.argmax(run.pose.position_m[:, 2] < surface)])
    result = estimate_run(run, load_config())
    (contact,) = result.contacts
    assert abs(contact.start_ns - touch_ns) < 50_000_000
    assert _worst_steady_error(dict(result.summary)) < 0.01
    assert result.summary["axes"]["z"]["identifiable"]


def test_cli_contact_options_and_checks_in_the_summary(tmp_path: Path) -> None:
    log = tmp_path / "press.mcap"
    write_run(generate(SyntheticSpec(seed=3, duration_s=5.0)), log, "mcap")
    bad = runner.invoke(app, ["estimate", str(log), "--force-bias", "0,0"])
    assert bad.exit_code == 2 and "FX,FY,FZ" in bad.output
    assert runner.invoke(app, ["estimate", str(log), "--free-space-until", "-1"]).exit_code == 2
    config = tmp_path / "c.toml"
    config.write_text("[contact]\nsubtract_bias = true\n", encoding="utf-8")
    summary_path = tmp_path / "s.json"
    ok = runner.invoke(app, ["estimate", str(log), "--config", str(config), "--free-space-until", "0.4",
                             "--summary", str(summary_path)])
    assert ok.exit_code == 0, ok.output
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    assert isinstance(summary["checks"], list)
    assert summary["axes"]["z"]["per_contact"][0]["stiffness_n_per_m"] > 0
    assert "--free-space-until" in summary["force_bias_source"]
    segment = runner.invoke(app, ["segment", str(log), "--force-bias", "0,0,0"])
    assert segment.exit_code == 0, segment.output


needs_real_logs = pytest.mark.skipif(not REAL_LOGS.is_dir(), reason=f"{REAL_LOGS} is absent (real recordings are "
                                     "not shipped)")


@pytest.mark.real_logs
@needs_real_logs
def test_abb_push_is_sliding_and_nothing_is_identifiable() -> None:
    result = estimate_run(read_run(REAL_LOGS / "abb_push" / "Test_st_1.bag"), load_config())
    assert "sliding" in {c["code"] for c in result.summary["checks"]}
    assert not any(axis["identifiable"] for axis in result.summary["axes"].values())
    assert any("[sliding]" in w for w in result.warnings)



@pytest.mark.real_logs
@needs_real_logs
@pytest.mark.parametrize(("name", "rise_s"), [("forearm_r2.bag", 3.3), ("wrist_1.bag", 2.6)])
def test_iiwa_forearm_offset_onset_and_stiffness(name: str, rise_s: float) -> None:
    """4.9 N of tool weight and bias in free space: removed; contact where the force rises; the contact's
    stiffness within 0.6-1.4x the secant |Δf|/|Δx| from the force rise to the deepest press."""
    run = read_run(REAL_LOGS / "iiwa_forearm" / name)
    result = estimate_run(run, load_config())
    summary = result.summary
    assert np.linalg.norm(summary["force_bias_removed_n"]) > 4.0
    assert "sensor offset removed" in format_summary(summary)
    (first, *_) = result.contacts
    assert abs((first.start_ns - run.start_ns) * 1e-9 - rise_s) < 0.3
    pose, wrench = run.pose, run.wrench
    onset = np.array([np.interp(first.start_ns, pose.t_ns, pose.position_m[:, a]) for a in range(3)])
    travel = np.linalg.norm(pose.position_m - onset, axis=1)
    deepest = int(np.argmax(np.where(pose.t_ns >= first.start_ns, travel, 0.0)))
    force = np.array([np.interp(pose.t_ns[deepest], wrench.t_ns, wrench.force_n[:, a]) for a in range(3)])
    secant = np.linalg.norm(force - np.asarray(summary["force_bias_removed_n"])) / travel[deepest]
    axis = summary["axes"]["z"]
    assert axis["identifiable"]
    contact = axis["per_contact"][0]
    assert 0.6 * secant < contact["stiffness_n_per_m"] < 1.4 * secant
    assert 0.6 * secant < contact["mean_stiffness_n_per_m"] < 1.4 * secant
    # the table's per-contact column carries the same number (what a script reading stdout sees)
    row = next(line for line in format_summary(summary).splitlines() if line.startswith("z "))
    assert row.split()[-1] == f"{contact['stiffness_n_per_m']:.0f}"


def test_smoothing_removes_the_lag_on_a_varying_stiffness() -> None:
    """[observer] smoothing: forward and backward passes averaged; a stiffness ramping up and down is
    followed far closer than by the causal filter, which still drives the control-law replay."""
    knots = ((0.0, 1500.0), (2.0, 1500.0), (4.0, 3000.0), (6.0, 1200.0), (8.0, 2500.0), (9.0, 2500.0))
    run = generate(SyntheticSpec(seed=5, stiffness_knots=knots))
    causal = estimate_run(run, load_config(overrides={"observer.smoothing": False}))
    smooth = estimate_run(run, load_config(overrides={"observer.smoothing": True}))
    assert smooth.observer.stiffness_causal_n_per_m is not None
    np.testing.assert_allclose(smooth.observer.stiffness_causal_n_per_m[:, 2], causal.observer.stiffness_n_per_m[:, 2],
                               equal_nan=True)
    error_causal = causal.summary["truth_metrics"]["z"]["mean_relative_error"]
    error_smooth = smooth.summary["truth_metrics"]["z"]["mean_relative_error"]
    assert error_smooth < 0.6 * error_causal
    # the replay uses the causal estimate: the same set-points either way
    np.testing.assert_allclose(smooth.table["force_setpoint_z_n"], causal.table["force_setpoint_z_n"], equal_nan=True)


@pytest.mark.parametrize("n", [2, 3, 50])
def test_smoothing_on_tiny_inputs_stays_finite(n: int) -> None:
    from deftrack_cli.contact import ContactGeometry
    from deftrack_cli.observer import ObserverConfig, run_observer

    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    position = np.zeros((n, 3))
    position[:, 2] = -np.linspace(0.0, 1e-3, n)
    force = np.zeros((n, 3))
    force[:, 2] = np.linspace(0.0, 1.0, n)
    geometry = ContactGeometry(np.zeros(3), np.array([0.0, 0.0, -1.0]), (2,), np.array([1.0, 1.0, -1.0]))
    plain = run_observer(t, position, t, force, geometry, ObserverConfig()).stiffness_n_per_m[:, 2]
    k = run_observer(t, position, t, force, geometry, ObserverConfig(smoothing=True)).stiffness_n_per_m[:, 2]
    assert (np.isfinite(k) == np.isfinite(plain)).all() and (k[np.isfinite(k)] > 0).all()


def test_a_re_touch_just_before_a_stiffness_step_is_located() -> None:
    """Presses every 30 s (lifted off for 1 s), the stiffness stepping every 5 s: the fourth touch comes
    0.12 s before a 600 -> 4500 N/m step, and a K(t) polynomial over the onset put its surface 0.7 mm
    off (then: rest-position-uncertain, no stiffness).  The onset fit now models the step: every contact
    is reported, at the median of its 1000..4500 N/m steady stretches (2000)."""
    levels = (1000.0, 3000.0, 600.0, 4500.0, 2000.0)
    knots: list[tuple[float, float]] = [(0.0, 1000.0)]
    for i in range(1, 24):
        knots += [(5.0 * i, levels[(i - 1) % 5]), (5.0 * i, levels[i % 5])]
    lifts = tuple((30.0 * (i + 1) - 4.0, 30.0 * (i + 1) - 3.0) for i in range(4))
    run = generate(SyntheticSpec(duration_s=118.0, stiffness_knots=tuple(knots), lift_intervals=lifts,
                                 truth_rate_hz=50.0, with_cmd_pose=False))
    result = estimate_run(run, load_config())
    per_contact = result.summary["axes"]["z"]["per_contact"]
    assert len(per_contact) == 4
    assert 89.0 < per_contact[3]["start_s"] < 90.0
    assert all(c["identifiable"] and abs(c["stiffness_n_per_m"] - 2000.0) < 20.0 for c in per_contact)
    onset = result.geometries[3].onset_fits[2]
    assert onset.onset_step_s is not None and 0.05 < onset.onset_step_s < 0.2


def test_time_reversed_parameters_negate_the_damping_only() -> None:
    from deftrack_cli.observer import ObserverConfig

    config = ObserverConfig(initial_damping_ns_per_m=np.full(3, 37.0), min_damping_ns_per_m=0.3)
    forward = config.params(2)
    backward = ObserverConfig.time_reversed(forward)
    changed = np.flatnonzero(forward != backward)
    assert list(changed) == [7, 11]
    assert backward[7] == -37.0 and backward[11] == -np.inf


def test_true_runs() -> None:
    from deftrack_cli.timeline import true_runs

    starts, stops = true_runs(np.array([True, True, False, True, False, False, True]))
    assert list(starts) == [0, 3, 6] and list(stops) == [2, 4, 7]
    assert [len(x) for x in true_runs(np.zeros(4, dtype=bool))] == [0, 0]


def test_check_rules_one_by_one() -> None:
    """Each self-check on hand-made signals: what fires, with which code, and what stays quiet."""
    from deftrack_cli.checks import force_follows_deformation, implausible_deformation, sliding

    rng = np.random.default_rng(0)
    n = 2000
    normal = np.array([0.0, 0.0, -1.0])
    press = np.zeros((n, 3))
    press[:, 2] = -np.linspace(0.0, 0.003, n)
    depth = np.linspace(0.0, 0.003, n)[:, None]
    assert sliding(press, normal, depth) is None
    wipe = press.copy()
    wipe[:, 0] = np.linspace(0.0, 0.1, n)  # 100 mm across while pressing 3 mm
    assert sliding(wipe, normal, depth).code == "sliding"  # type: ignore[union-attr]
    push = np.zeros((n, 3))
    push[:, 2] = -np.linspace(0.0, 0.2, n)  # 200 mm along the force
    assert sliding(push, normal, np.linspace(0.0, 0.2, n)[:, None]).code == "sliding"  # type: ignore[union-attr]

    d = np.linspace(0.002, 0.006, n)
    spring = 1500.0 * d + rng.normal(0.0, 0.15, n)
    assert force_follows_deformation(d, spring, "z") is None
    sinking = 8.0 - 1000.0 * d + rng.normal(0.0, 0.15, n)  # the force falls as the tool goes deeper
    assert force_follows_deformation(d, sinking, "z").code == "force-does-not-follow-deformation"  # type: ignore[union-attr]
    creeping = np.linspace(0.010, 0.012, n)  # 2 mm further at a constant force: creep
    assert force_follows_deformation(creeping, 5.0 + rng.normal(0.0, 0.15, n), "z").code == "creep"  # type: ignore[union-attr]
    pushing = np.linspace(0.002, 0.030, n)  # 28 mm further at a constant force: no spring
    assert force_follows_deformation(pushing, 5.0 + rng.normal(0.0, 0.15, n),
                                     "z").code == "force-does-not-follow-deformation"  # type: ignore[union-attr]

    assert implausible_deformation(d, "z", max_m=0.05, tolerance_m=1e-4) is None
    assert implausible_deformation(-d, "z", max_m=0.05, tolerance_m=1e-4).code == "implausible-deformation"  # type: ignore[union-attr]
    assert implausible_deformation(d * 20, "z", max_m=0.05, tolerance_m=1e-4).code == "implausible-deformation"  # type: ignore[union-attr]


def test_a_surface_the_whole_contact_cannot_agree_with_is_refused() -> None:
    """An onset fit claiming ±1 µm, 150 µm from where the whole contact puts the surface: the refinement
    keeps the onset fit and says rest-position-inconsistent, which makes the axis not identifiable."""
    from deftrack_cli.checks import FATAL
    from deftrack_cli.contact import locate_environment, refine_rest_position

    run = generate(SyntheticSpec(duration_s=9.0, seed=0))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, ContactConfig())
    rest = g.rest_position_m.copy()
    rest[2] += 1.5e-4
    std = g.rest_position_std_m.copy()
    std[2] = 1e-6
    overconfident = replace(g, rest_position_m=rest, rest_position_std_m=std)
    k = np.full((len(p.t_ns), 3), np.nan)
    inside = p.t_ns >= c.start_ns
    truth = run.require(Role.TRUTH_STIFFNESS)
    k[inside, 2] = np.interp(p.t_ns[inside], truth.t_ns, truth.values[:, 2])
    refined = refine_rest_position(overconfident, p.t_ns, p.position_m, w.t_ns, w.force_n, p.t_ns, k, None)
    assert [ch.code for ch in refined.checks] == ["rest-position-inconsistent"]
    assert refined.rest_position_m[2] == rest[2]  # the surface was not moved silently
    assert "rest-position-inconsistent" in FATAL


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_touch_right_before_a_stiffness_jump_is_modelled_as_a_step(seed: int) -> None:
    """Lifted off, touched again 0.03-0.06 s before the stiffness jumps 600 -> 4500 N/m: no polynomial K(t)
    bends that fast (the surface was put 0.7 mm off, the stiffness reported 50 % high); the onset fit's step
    at the time that explains the force best places it, and the stiffness is right."""
    run = generate(SyntheticSpec(duration_s=18.0, seed=seed, lift_intervals=((8.0, 9.0),), stiffness_knots=(
        (0.0, 600.0), (11.9, 600.0), (11.9, 4500.0), (18.0, 4500.0))))
    result = estimate_run(run, load_config())
    last = result.summary["axes"]["z"]["per_contact"][-1]
    assert 11.8 < last["start_s"] < 11.9
    assert last["identifiable"] and abs(last["stiffness_n_per_m"] - 4500.0) < 45.0
    onset = result.geometries[-1].onset_fits[2]
    step_at = 11.9 - (result.contacts[-1].start_ns - run.start_ns) * 1e-9
    assert onset.onset_step_s is not None and abs(onset.onset_step_s - step_at) < 0.01
    assert abs(onset.rest_m - _truth_rest_z(run)) < 5e-5


def _truth_rest_z(run: Any) -> float:
    return float(run.metadata["deftrack.truth.rest_position_m"].split(",")[2])


def test_polynomial_onsets_stay_polynomial_without_a_jump() -> None:
    """Presses without a jump near the touch (constant, a slow sine): the searched step never wins."""
    sine = tuple((t, 2000.0 + 500.0 * float(np.sin(2.0 * np.pi * 0.5 * t))) for t in np.arange(0.0, 9.01, 0.05))
    for knots in (((0.0, 1500.0), (9.0, 1500.0)), sine):
        for seed in range(3):
            result = estimate_run(generate(SyntheticSpec(seed=seed, stiffness_knots=knots)), load_config())
            assert result.geometries and all(g.onset_fits[2].onset_step_s is None for g in result.geometries)


def test_an_onset_fit_where_the_tool_already_pressed_is_not_located(monkeypatch: pytest.MonkeyPatch) -> None:
    """An onset fit whose surface is the tool's position at the threshold crossing (no deformation under a
    force above threshold) contradicts eq. (6): rest-position-unlocated, no stiffness."""
    import deftrack_cli.contact as contact

    real = contact.fit_rest_position

    def pinned(pose_t: Any, x: Any, wrench_t: Any, f: Any, sign: float, onset: int, *args: Any, **kwargs: Any) -> Any:
        fit = real(pose_t, x, wrench_t, f, sign, onset, *args, **kwargs)
        if fit is None or (len(args) > 2 and args[2]):  # whole-contact fits as they are
            return fit
        return replace(fit, rest_m=float(np.interp(onset, pose_t, x)), on_bound=True)

    monkeypatch.setattr(contact, "fit_rest_position", pinned)
    result = estimate_run(generate(SyntheticSpec(duration_s=6.0, seed=1)), load_config())
    (only,) = result.summary["axes"]["z"]["per_contact"]
    assert not only["identifiable"] and "rest-position-unlocated" in only["checks"]
    assert any("where the tool already pressed" in check["message"] for check in result.summary["checks"])


def test_a_whole_contact_fit_on_its_bound_keeps_the_onset_fit() -> None:
    """A whole-contact fit whose best rest position is on a physical bound has no standard error of its own:
    the onset fit (and its larger one) is kept."""
    import deftrack_cli.contact as contact
    from deftrack_cli.contact import locate_environment, refine_rest_position

    run = generate(SyntheticSpec(duration_s=9.0, seed=1))
    p, w = run.pose, run.wrench
    (c,) = detect_contacts(w.t_ns, w.force_n, ContactConfig())
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, c, ContactConfig())
    k = true_stiffness_on_pose(run, c.start_ns)
    free = refine_rest_position(g, p.t_ns, p.position_m, w.t_ns, w.force_n, p.t_ns, k, None)
    assert 2 in free.rest_fits  # the joint fit is taken when it is free ...
    real = contact.fit_rest_position

    def pinned(*args: Any, **kwargs: Any) -> Any:
        fit = real(*args, **kwargs)
        return None if fit is None else replace(fit, on_bound=True)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(contact, "fit_rest_position", pinned)
        kept = refine_rest_position(g, p.t_ns, p.position_m, w.t_ns, w.force_n, p.t_ns, k, None)
    assert 2 not in kept.rest_fits  # ... and refused on a bound
    assert kept.rest_position_m[2] == g.rest_position_m[2] and kept.rest_position_std_m[2] == g.rest_position_std_m[2]
    assert any("on the limit of where it can be" in n for n in kept.notes)
