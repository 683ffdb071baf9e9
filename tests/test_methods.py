"""estimate --method / --compare: the estimators beside the EKF on simulated Kelvin-Voigt and Hunt-Crossley presses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sim_helpers import fast_config
from typer.testing import CliRunner

from deftrack_cli.analysis import TABLE_COLUMNS, EstimateResult, estimate_run
from deftrack_cli.cli.app import app
from deftrack_cli.config import load_config
from deftrack_cli.errors import ConfigError
from deftrack_cli.io import write_run
from deftrack_cli.methods import METHODS, MethodsConfig, _disagreements, parse_methods
from deftrack_cli.model import Run
from deftrack_cli.sim.loop import SimParams, simulate

KV_METHODS = ("ekf", "rls", "window-ls")


@pytest.fixture(scope="module")
def kv_press() -> tuple[Run, EstimateResult]:
    run = simulate(SimParams(duration_s=5.0, seed=1, stiffness_profile="const:1800", config=fast_config()))
    return run, estimate_run(run, load_config(), compare=True)


@pytest.fixture(scope="module")
def hc_press() -> tuple[Run, EstimateResult]:
    run = simulate(SimParams(duration_s=5.0, seed=2, stiffness_profile="const:200000", contact_model="hunt-crossley",
                             hc_exponent=1.5, config=fast_config()))
    return run, estimate_run(run, load_config(), compare=True)


def _per_contact(result: EstimateResult, method: str, axis: str = "z") -> dict:
    return result.summary["methods"][method][axis]["per_contact"][0]


def test_every_method_agrees_with_the_ekf_on_a_kelvin_voigt_press(kv_press: tuple[Run, EstimateResult]) -> None:
    _, result = kv_press
    ekf = _per_contact(result, "ekf")["stiffness_n_per_m"]
    assert ekf == pytest.approx(1800.0, rel=0.02)
    for method in METHODS[1:]:
        entry = _per_contact(result, method)
        assert entry["stiffness_n_per_m"] == pytest.approx(ekf, rel=0.01), method
        assert entry["stiffness_std_n_per_m"] > 0 and entry["damping_ns_per_m"] is not None, method
    hc = _per_contact(result, "hunt-crossley")
    assert hc["exponent"] == pytest.approx(1.0, abs=0.03)
    assert hc["equivalent_stiffness_n_per_m"] == pytest.approx(ekf, rel=0.01)
    assert result.summary["models"][0]["better_model"] == "kelvin-voigt"
    assert not [w for w in result.warnings if "combined standard errors" in w]
    assert result.summary["method"] == "ekf"


def test_hunt_crossley_press_recovers_k_and_n_and_kv_stiffness_rises(hc_press: tuple[Run, EstimateResult]) -> None:
    run, result = hc_press
    assert run.metadata["deftrack.contact_model"] == "hunt-crossley"
    assert run.metadata["deftrack.truth.hc_exponent"] == "1.5"
    hc = _per_contact(result, "hunt-crossley")
    assert abs(hc["exponent"] - 1.5) <= 0.075
    assert hc["k"] == pytest.approx(200000.0, rel=0.1)
    assert hc["truth"]["exponent"] == 1.5 and hc["truth"]["k"] == 200000.0
    assert hc["equivalent_stiffness_n_per_m"] == pytest.approx(hc["truth"]["equivalent_stiffness_n_per_m"], rel=0.05)
    assert result.summary["models"][0]["better_model"] == "hunt-crossley"
    # the Kelvin-Voigt estimators' stiffness rises with the depth (the approach into the body)
    table = result.table
    depth = table["deformation_z_m"].to_numpy()
    for column in ("stiffness_z_n_per_m", "rls_stiffness_z_n_per_m", "window_ls_stiffness_z_n_per_m"):
        k = table[column].to_numpy()
        medians = [np.nanmedian(k[(depth >= lo) & (depth < lo + 5e-4)]) for lo in (0.001, 0.0015, 0.002, 0.0025)]
        assert np.all(np.diff(medians) > 0), (column, medians)
        assert medians[-1] > 1.3 * medians[0], (column, medians)
    # the user is told that the EKF's Kelvin-Voigt stiffness is not this body's: either its headline is not
    # identifiable (the contact is no spring at one rest position) or it disagrees with the Hunt-Crossley slope
    assert any("[rest-position-inconsistent]" in w or ("[estimators-disagree]" in w and "hunt-crossley" in w)
               for w in result.warnings)
    assert any("truth_metrics compare unlike quantities" in w for w in result.warnings)


def test_compare_adds_columns_per_method_and_axis(kv_press: tuple[Run, EstimateResult]) -> None:
    _, result = kv_press
    extra = [c for c in result.table.columns if c not in TABLE_COLUMNS]
    assert list(result.table.columns[:len(TABLE_COLUMNS)]) == list(TABLE_COLUMNS)
    expected = {f"{p}_{q}_z_{u}" for p in ("rls", "window_ls", "hc")
                for q, u in (("stiffness", "n_per_m"), ("stiffness_std", "n_per_m"), ("damping", "ns_per_m"))}
    assert set(extra) == expected | {"hc_exponent_z"}
    in_contact = result.table["time_s"] > result.summary["contact_onset_s"] + 1.0
    for column in extra:
        assert result.table.loc[in_contact, column].notna().all(), column
    assert result.table.loc[~in_contact & (result.table["time_s"] < result.summary["contact_onset_s"]),
                            "rls_stiffness_z_n_per_m"].isna().all()


def test_method_option_reports_the_chosen_estimator(kv_press: tuple[Run, EstimateResult]) -> None:
    run, compared = kv_press
    result = estimate_run(run, load_config(), method="rls")
    assert result.summary["method"] == "rls" and set(result.summary["methods"]) == {"ekf", "rls"}
    np.testing.assert_array_equal(result.table["stiffness_z_n_per_m"], compared.table["rls_stiffness_z_n_per_m"])
    # the headline (median over the steady stretches) is RLS's too
    assert result.summary["axes"]["z"]["per_contact"][0]["stiffness_n_per_m"] == pytest.approx(
        _per_contact(compared, "rls")["stiffness_n_per_m"], rel=0.005)
    plain = estimate_run(run, load_config())
    assert "methods" not in plain.summary and list(plain.table.columns) == list(TABLE_COLUMNS)


def test_disagreement_rule() -> None:
    def entry(k: float | None, std: float | None) -> dict:
        return {"start_s": 1.0, "stiffness_n_per_m": k, "stiffness_std_n_per_m": std}

    entries = {"ekf": {"z": [entry(1000.0, 30.0), entry(1000.0, 30.0), entry(None, None)]},
               "rls": {"z": [entry(1100.0, 40.0), entry(1300.0, 40.0), entry(900.0, 5.0)]}}
    warnings = _disagreements(entries, ["rls"], 3.0)
    # 100 N/m is 2 combined standard errors (50 N/m), 300 N/m is 6; no EKF value, no comparison
    assert len(warnings) == 1 and warnings[0].code == "estimators-disagree" and warnings[0].axis == "z"
    assert "the EKF gives 1000 ± 30 N/m, rls 1300 ± 40 N/m (6.0 combined" in warnings[0].message
    assert len(_disagreements(entries, ["rls"], 1.5)) == 2


def test_methods_configuration_is_checked() -> None:
    with pytest.raises(ConfigError, match="rls_memory_s must be positive"):
        MethodsConfig.from_config({"rls_memory_s": 0.0})
    with pytest.raises(ConfigError, match="rls_forgetting"):
        MethodsConfig.from_config({"rls_forgetting": 1.5})
    with pytest.raises(ConfigError, match="unknown method"):
        parse_methods("kalman", False)
    assert parse_methods("ekf", False) == () and parse_methods("ekf", True) == METHODS[1:]


def test_cli_compare_writes_summary_and_table(tmp_path: Path, kv_press: tuple[Run, EstimateResult]) -> None:
    run, _ = kv_press
    log = tmp_path / "press.mcap"
    write_run(run, log)
    summary, table = tmp_path / "s.json", tmp_path / "t.csv"
    out = CliRunner().invoke(app, ["estimate", str(log), "--compare", "--summary", str(summary), "--out", str(table)])
    assert out.exit_code == 0, out.output
    assert "methods (same contact geometry; reported: ekf)" in out.output
    assert "hunt-crossley z" in out.output and "kelvin-voigt fits better" in out.output
    data = json.loads(summary.read_text())
    assert set(data["methods"]) == set(METHODS)
    assert "hc_exponent_z" in pd.read_csv(table, nrows=5).columns
    bad = CliRunner().invoke(app, ["estimate", str(log), "--method", "kalman"])
    assert bad.exit_code == 2 and "--method" in bad.output


def test_simulate_rejects_bad_contact_models(tmp_path: Path) -> None:
    runner = CliRunner()
    out = runner.invoke(app, ["simulate", "-o", str(tmp_path / "a.mcap"), "--contact-model", "hertz"])
    assert out.exit_code == 2 and "'hertz' is not one of 'kelvin-voigt', 'hunt-crossley'" in out.output  # usage
    out = runner.invoke(app, ["simulate", "-o", str(tmp_path / "a.mcap"), "--contact-model", "hunt-crossley",
                              "--hc-exponent", "7"])
    assert out.exit_code == 1 and "--hc-exponent must be between 0.5 and 3" in out.output
    out = runner.invoke(app, ["simulate", "-o", str(tmp_path / "a.mcap"), "--scenario", "assembly",
                              "--contact-model", "hunt-crossley"])
    assert out.exit_code == 1 and "press scenario only" in out.output
    assert not list(tmp_path.iterdir())


def test_a_wrong_normal_is_called_out(kv_press: tuple[Run, EstimateResult]) -> None:
    run, _ = kv_press
    result = estimate_run(run, load_config(), normal=np.array([0.0, 0.0, 1.0]), compare=True)
    assert result.summary["axes"]["z"]["per_contact"][0]["stiffness_n_per_m"] is None  # the checks reject it
    assert not any("combined standard errors" in w for w in result.warnings)  # no EKF stiffness to disagree with
    hc = _per_contact(result, "hunt-crossley")
    assert hc["exponent"] is None and hc["stiffness_n_per_m"] is None
    assert all(m["better_model"] is None for m in result.summary["models"])
