"""Profile grammar of `deftrack simulate --stiffness-profile/--damping-profile` (deftrack_cli.sim.profiles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.errors import ConfigError
from deftrack_cli.sim.profiles import GRAMMAR, parse_profile

T = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 10.0])


def test_const_is_constant_on_every_axis() -> None:
    out = parse_profile("const:1200")(T)
    assert out.shape == (len(T), 3)
    assert np.all(out == 1200.0)


def test_step_changes_at_the_given_times() -> None:
    out = parse_profile("step:1000,2000@1,500@3")(T)[:, 0]
    np.testing.assert_array_equal(out, [1000, 1000, 2000, 2000, 2000, 500, 500])


def test_ramp_interpolates_then_holds() -> None:
    out = parse_profile("ramp:1000,3000@1-2,2000@3-10")(T)[:, 1]
    np.testing.assert_allclose(out, [1000, 1000, 1000, 2000, 3000, 3000, 2000])


def test_sine_mean_amplitude_frequency() -> None:
    prof = parse_profile("sine:2000,500,0.5")
    np.testing.assert_allclose(prof(np.array([0.0, 0.5, 1.0, 1.5]))[:, 2], [2000, 2500, 2000, 1500], atol=1e-9)


def test_operator_is_band_limited_positive_and_seeded() -> None:
    t = np.arange(0.0, 60.0, 0.001)
    a = parse_profile("operator:7,2000,0.4")(t)[:, 0]
    b = parse_profile("operator:7,2000,0.4")(t)[:, 0]
    c = parse_profile("operator:8,2000,0.4")(t)[:, 0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.min() > 2000 * 0.6 - 1e-9 and a.max() < 2000 * 1.4 + 1e-9
    assert a.std() > 50  # it really varies
    spectrum = np.abs(np.fft.rfft((a - a.mean()) * np.hanning(len(a)))) ** 2
    freqs = np.fft.rfftfreq(len(a), 0.001)
    assert spectrum[freqs > 1.0].sum() < 0.01 * spectrum.sum()  # nothing above the operator's band


def test_per_axis_form_and_defaults() -> None:
    out = parse_profile("x=const:800;z=step:1000,3000@1")(T)
    assert np.all(out[:, 0] == 800)
    assert np.all(out[:, 1] == 2000)  # an axis left out gets the default level
    assert out[0, 2] == 1000 and out[-1, 2] == 3000
    assert np.all(parse_profile("y=const:5", "damping")(T)[:, 0] == 20.0)


def test_csv_single_column_and_per_axis(tmp_path: Path) -> None:
    one = tmp_path / "k.csv"
    one.write_text("time_s,stiffness_n_per_m\n0,1000\n2,3000\n", encoding="utf-8")
    np.testing.assert_allclose(parse_profile(str(one))(np.array([-1.0, 1.0, 5.0]))[:, 2], [1000, 2000, 3000])
    axes = tmp_path / "axes.csv"
    axes.write_text("# operator recording\ntime_s,x,y,z\n0,1,2,3\n1,10,20,30\n", encoding="utf-8")
    np.testing.assert_allclose(parse_profile("axes.csv", base_dir=tmp_path).at(0.5), [5.5, 11, 16.5])


def test_damping_may_be_zero_stiffness_may_not() -> None:
    assert np.all(parse_profile("const:0", "damping")(T) == 0)
    with pytest.raises(ConfigError):
        parse_profile("const:0", "stiffness")


@pytest.mark.parametrize("text", [
    "", "foo", "const:", "const:abc", "const:1,2", "step:1000", "step:1000,2000", "step:1000,2000@2,3000@1",
    "ramp:1000,2000@3", "ramp:1000,2000@3-2", "sine:1000,2000,1", "sine:1000,10", "operator:-1",
    "operator:1.5", "operator:1,1000,2", "x=const:1;x=const:2", "q=const:1", "x=nonsense", "const:nan",
    "step:-5,100@1", "missing_file.csv",
])
def test_bad_profile_is_one_sentence_with_the_grammar(text: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_profile(text)
    message = str(err.value)
    assert "\n" not in message
    assert GRAMMAR in message or "missing_file.csv" in message


def test_bad_csv_content(tmp_path: Path) -> None:
    for name, content in {"nohead.csv": "1,2\n3,4\n", "notime.csv": "t,k\n0,1\n",
                          "text.csv": "time_s,k\n0,abc\n", "back.csv": "time_s,k\n1,5\n0,6\n",
                          "neg.csv": "time_s,k\n0,-5\n"}.items():
        path = tmp_path / name
        path.write_text(content, encoding="utf-8")
        with pytest.raises(ConfigError, match=name):
            parse_profile(str(path))
