"""Every recording in ../shared/real_logs through info, estimate and segment (CLI): a result or one sentence.

What each file must give is written down here (exit code and a fragment), so a change in behaviour on
real data shows up as a test failure rather than as a surprise for a user.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app

REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "real_logs"
runner = CliRunner()

pytestmark = [
    pytest.mark.real_logs,
    pytest.mark.skipif(not REAL_LOGS.is_dir(), reason=f"{REAL_LOGS} is absent (real recordings are not shipped)"),
]

# (file, command) -> (exit code, fragment of the output)
EXPECTED = {
    ("dvrk_palpation/ContPalpRAL18T1.csv", "info"): (0, "pos_x_mm, pos_y_mm, pos_z_mm in mm, converted to m"),
    ("dvrk_palpation/ContPalpRAL18T1.csv", "estimate"): (0, "stiffness N/m"),
    ("dvrk_palpation/ContPalpRAL18T1.csv", "segment"): (0, "phases found"),
    ("dvrk_palpation/ContPalpTrial4.csv", "info"): (0, "csv:wrench"),
    ("dvrk_palpation/ContPalpTrial4.csv", "estimate"): (0, "contact lost and regained"),
    ("dvrk_palpation/ContPalpTrial4.csv", "segment"): (0, "phases found"),
    ("dvrk_palpation/probingRAL2018_T1_probes.csv", "info"): (1, "no time column"),
    ("dvrk_palpation/probingRAL2018_T1_probes.csv", "estimate"): (1, "--rate HZ"),
    ("dvrk_palpation/probingRAL2018_T1_probes.csv", "segment"): (1, "--columns time=NAME"),
    ("franka_taskboard/data_trial1_with_time.csv", "info"): (0, "samples with a duplicated stamp dropped"),
    ("franka_taskboard/data_trial1_with_time.csv", "estimate"): (0, "stiffness N/m"),  # was an IndexError
    ("franka_taskboard/data_trial1_with_time.csv", "segment"): (0, "phases found"),
    ("sarafun_snapfit/Trial_3.csv", "info"): (0, "1000 Hz taken from the description line"),
    ("sarafun_snapfit/Trial_3.csv", "estimate"): (0, "stiffness N/m"),
    ("sarafun_snapfit/Trial_3.csv", "segment"): (0, "phases found"),
    ("json_mcap/trajectory_20250527_003442_00m02s.mcap", "info"): (0, "/joint_states"),
    # its /tf holds two identity transforms that never change: no tool pose (issue 15)
    ("json_mcap/trajectory_20250527_003442_00m02s.mcap", "estimate"): (1, "no measured pose stream found"),
    ("json_mcap/trajectory_20250527_003442_00m02s.mcap", "segment"): (1, "--pose-topic"),
    ("pr2_2010_bag/joints_2010-08-17-19-51-09.bag", "info"): (0, "r_arm_controller/state"),
    ("pr2_2010_bag/joints_2010-08-17-19-51-09.bag", "estimate"): (1, "no measured pose stream found"),
    ("pr2_2010_bag/joints_2010-08-17-19-51-09.bag", "segment"): (1, "--pose-topic"),
    ("iiwa_forearm/forearm_r2.bag", "info"): (0, "/tool_link_ee_pose"),
    ("iiwa_forearm/forearm_r2.bag", "estimate"): (0, "sensor offset removed"),
    ("iiwa_forearm/forearm_r2.bag", "segment"): (0, "phases found"),
    ("iiwa_forearm/wrist_1.bag", "info"): (0, "/cartesian_wrench_tool"),
    ("iiwa_forearm/wrist_1.bag", "estimate"): (0, "sensor offset removed"),
    ("iiwa_forearm/wrist_1.bag", "segment"): (0, "phases found"),
    ("abb_push/Test_st_1.bag", "info"): (0, "/forcetorque"),
    # pushing a block: with link_ft rotated through /tf the tool moves along the force (sliding); nothing identifiable
    ("abb_push/Test_st_1.bag", "estimate"): (0, "[sliding]"),
    ("abb_push/Test_st_1.bag", "segment"): (0, "phases found"),
    ("franka_state/calib_0108.bag", "info"): (0, "franka_msgs/msg/FrankaState"),
    # FrankaState read as pose and wrench (issue 15); the robot touches nothing in this second
    ("franka_state/calib_0108.bag", "estimate"): (1, "no contact found in /franka_state_controller/franka_states"),
    ("franka_state/calib_0108.bag", "segment"): (0, "no contact found: the whole run is approach (A)"),
    # headerless, whitespace-aligned: the time's position is needed (tests/test_text_tables.py maps them all)
    ("ur5_netft/max_force_Fz.txt", "info"): (1, "give its position with --columns 0=time"),
    ("ur5_netft/max_force_Fz.txt", "estimate"): (1, "--columns 0=time"),
    ("ur5_netft/max_force_Fz.txt", "segment"): (1, "--rate HZ"),
}


def test_every_real_log_is_listed() -> None:
    present = {str(p.relative_to(REAL_LOGS)) for p in REAL_LOGS.rglob("*") if p.is_file() and p.name != "README.md"}
    assert present == {name for name, _ in EXPECTED}


@pytest.mark.parametrize(("name", "command"), list(EXPECTED), ids=[f"{n.split('/')[0]}-{c}" for n, c in EXPECTED])
def test_real_log(name: str, command: str) -> None:
    code, fragment = EXPECTED[(name, command)]
    result = runner.invoke(app, [command, str(REAL_LOGS / name)])
    assert result.exit_code == code, result.output
    assert fragment in result.output
    assert "Traceback" not in result.output
    if code == 1:  # one error sentence, after the reading notes that matter (warnings)
        lines = result.stderr.splitlines()
        assert lines[-1].startswith("error: ") and all(line.startswith("warning: ") for line in lines[:-1]), lines
