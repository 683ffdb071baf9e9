"""A log too short for an estimate is refused with how much there is and how much is needed (issue 16)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import write_run
from deftrack_cli.synthetic import SyntheticSpec, generate
from tests.io.container_helpers import time_slice

runner = CliRunner()


@pytest.mark.parametrize(("span_s", "pose", "wrench"), [(0.0021, 2, 1), (0.02, 20, 10)])
def test_estimate_refuses_too_little_data_and_writes_nothing(tmp_path: Path, span_s: float, pose: int,
                                                              wrench: int) -> None:
    """In contact from the first sample (the case that printed 'contact: 0.029 s -> end of log' and wrote its
    outputs): 2 pose samples, or 20 ms of data, are not enough."""
    press = generate(SyntheticSpec(duration_s=9.0, seed=2))
    log = write_run(time_slice(press, 5.0, 5.0 + span_s), tmp_path / "tiny.mcap")
    out, summary = tmp_path / "est.csv", tmp_path / "est.json"
    result = runner.invoke(app, ["estimate", str(log), "--out", str(out), "--summary", str(summary)])
    assert result.exit_code == 1, result.output
    assert f"too little data to estimate: {pose} valid pose samples over" in result.output
    assert f"and {wrench} valid wrench samples over" in result.output
    assert "an estimate needs at least 10 of each over at least 40 ms" in result.output
    assert not out.exists() and not summary.exists()
    assert "contact:" not in result.stdout


def test_enough_data_is_not_refused(tmp_path: Path) -> None:
    press = generate(SyntheticSpec(duration_s=3.0, seed=2))
    result = runner.invoke(app, ["estimate", str(write_run(press, tmp_path / "ok.mcap"))])
    assert result.exit_code == 0, result.output
    assert "too little data" not in result.output
