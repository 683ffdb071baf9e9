"""``deftrack info`` on real recordings of other groups (../shared/real_logs, see its README).

Skipped when the folder is absent (a user's fresh clone has no ``../shared``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import read_run
from deftrack_cli.model import Role

REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "real_logs"

pytestmark = [
    pytest.mark.real_logs,
    pytest.mark.skipif(not REAL_LOGS.is_dir(), reason=f"real recordings not available ({REAL_LOGS} is absent)"),
]

runner = CliRunner()


def info_json(path: Path, *args: str) -> dict[str, Any]:
    if not path.exists():
        pytest.skip(f"{path} is absent")
    result = runner.invoke(app, ["info", str(path), "--json", *args])
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads(result.stdout)
    return data


def by_role(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {s["role"]: s for s in data["streams"] if s["role"] != "other"}


def notes(data: dict[str, Any]) -> str:
    return "\n".join(data["notes"])


@pytest.mark.parametrize(("name", "rate_hz"), [("ContPalpRAL18T1.csv", 66.2), ("ContPalpTrial4.csv", 65.2)])
def test_dvrk_continuous_palpation(name: str, rate_hz: float) -> None:
    path = REAL_LOGS / "dvrk_palpation" / name
    data = info_json(path)
    roles = by_role(data)
    assert set(roles) == {"pose", "wrench"}
    pose = roles["pose"]
    assert pose["rate_hz"] == pytest.approx(rate_hz, abs=0.1)  # ~67 Hz
    assert 0.030 < pose["largest_gap_s"] < 0.050  # 14-48 ms intervals
    assert pose["units"][:3] == ["m", "m", "m"]
    text = notes(data)
    assert "pos_x_mm, pos_y_mm, pos_z_mm in mm, converted to m" in text
    assert "force_x_N, force_y_N, force_z_N in N" in text
    assert "quat_0, quat_1, quat_2, quat_3 do not say their order; assumed x, y, z, w" in text
    assert "no torque columns" in text
    # mm really converted: the tool sits ~0.13 m from the origin, not 130 m
    run = read_run(path)
    assert 0.05 < float(np.abs(run.pose.position_m[:, 2]).max()) < 0.3


def test_dvrk_probing_table_needs_a_rate() -> None:
    path = REAL_LOGS / "dvrk_palpation" / "probingRAL2018_T1_probes.csv"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.output
    assert "no time column" in result.stderr and "--rate HZ" in result.stderr and "desired_x_mm" in result.stderr
    data = info_json(path, "--rate", "1")
    roles = by_role(data)
    assert set(roles) == {"pose", "cmd_pose", "wrench"}
    assert roles["pose"]["count"] == 7280  # 728 locations x 10 steps
    text = notes(data)
    assert "current_x_mm, current_y_mm, current_z_mm in mm, converted to m" in text
    assert "desired_x_mm, desired_y_mm, desired_z_mm in mm" in text
    assert "csv:deformed" in {s["topic"] for s in data["streams"]}


def test_sarafun_snapfit() -> None:
    path = REAL_LOGS / "sarafun_snapfit" / "Trial_3.csv"
    data = info_json(path)
    roles = by_role(data)
    assert set(roles) == {"pose", "wrench"}
    assert roles["pose"]["count"] == 7606 and roles["pose"]["rate_hz"] == pytest.approx(1000.0)
    assert data["duration_s"] == pytest.approx(7.605)
    text = notes(data)
    assert "line 1 is a description" in text
    assert "1000 Hz taken from the description line" in text
    assert "object_right taken as the tool" in text
    assert "roll/pitch/yaw" in text and "extrinsic x-y-z" in text
    assert "csv:object_left_force: identical to the wrench's force columns" in text
    assert "csv:object_left_torque: identical to the wrench's torque columns" in text
    run = read_run(path)
    np.testing.assert_allclose(np.linalg.norm(run.pose.quaternion_xyzw, axis=1), 1.0)


def test_franka_taskboard() -> None:
    path = REAL_LOGS / "franka_taskboard" / "data_trial1_with_time.csv"
    data = info_json(path)
    roles = by_role(data)
    assert set(roles) == {"pose", "cmd_pose", "wrench", "joint_states"}
    assert roles["pose"]["rate_hz"] == pytest.approx(20.1, abs=0.1)
    assert roles["joint_states"]["columns"] == [f"joint_{i}/position" for i in range(1, 8)]
    text = notes(data)
    assert "quaternion stored w first (current_orientation_w before current_orientation_x)" in text
    assert "goal_pos_x, goal_pos_y, goal_pos_z" in text
    assert "csv:pose: 1 samples with a duplicated stamp dropped" in text
    assert "length columns without a unit in their names: m assumed" in text
    run = read_run(path)
    # the robot starts pointing down: qx ~ 1 once reordered from w-first
    assert run.pose.quaternion_xyzw[0, 0] == pytest.approx(1.0, abs=1e-3)
    assert run.require(Role.WRENCH).force_n[0, 2] == pytest.approx(-1.4, abs=0.05)  # the documented bias at rest
