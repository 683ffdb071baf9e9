from __future__ import annotations

import numpy as np
import pytest

from deftrack_cli.contact import ContactConfig, detect_contacts, locate_environment, parse_normal
from deftrack_cli.errors import ConfigError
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
