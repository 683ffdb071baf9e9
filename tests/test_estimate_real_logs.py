from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "real_logs"
pytestmark = [pytest.mark.real_logs,
              pytest.mark.skipif(not REAL.is_dir(), reason="../shared/real_logs is not present (fresh clone)")]
runner = CliRunner()


def test_dvrk_palpation_always_in_contact(tmp_path: Path) -> None:
    import pandas as pd

    out = tmp_path / "e.parquet"
    result = runner.invoke(app, ["estimate", str(REAL / "dvrk_palpation" / "ContPalpRAL18T1.csv"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_parquet(out)
    k = table["stiffness_z_n_per_m"].to_numpy()
    assert np.isfinite(k).mean() > 0.9
    assert 10 < np.nanmedian(k) < 20000  # a soft silicone phantom, N/m


def test_dvrk_contact_lost_at_times_is_reported() -> None:
    result = runner.invoke(app, ["estimate", str(REAL / "dvrk_palpation" / "ContPalpTrial4.csv")])
    assert result.exit_code == 0, result.output
    assert "contact lost and regained" in result.output and "observer restarted" in result.output


def test_log_without_pose_is_one_sentence() -> None:
    bag = next((REAL / "pr2_2010_bag").glob("*.bag"))
    result = runner.invoke(app, ["estimate", str(bag)])
    assert result.exit_code == 1 and "error:" in result.output and "Traceback" not in result.output
