"""`deftrack simulate` output: canonical topics and metadata, read back by every reader; the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sim_helpers import fast_config, online_estimate
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.io import read_run, write_run
from deftrack_cli.model import Role, Run
from deftrack_cli.sim.loop import SimParams, simulate

TOPICS = {Role.POSE: "/robot/tcp_pose", Role.WRENCH: "/robot/wrench", Role.CMD_POSE: "/robot/cmd_pose",
          Role.JOINT_STATES: "/robot/joint_states", Role.TRUTH_STIFFNESS: "/deftrack/truth/stiffness",
          Role.TRUTH_DAMPING: "/deftrack/truth/damping", Role.TRUTH_PHASE: "/deftrack/truth/phase"}
METADATA_KEYS = ("deftrack.robot_stiffness_n_per_m", "deftrack.kp", "deftrack.scenario", "deftrack.stiffness_profile",
                 "deftrack.damping_profile", "deftrack.seed", "deftrack.desired_deformation_m",
                 "deftrack.force_noise_n", "deftrack.control_period_s")


@pytest.fixture(scope="module")
def run() -> Run:
    return simulate(SimParams(duration_s=2.0, seed=1, stiffness_profile="const:1800", config=fast_config()))


def test_run_has_the_canonical_streams(run: Run) -> None:
    for role, topic in TOPICS.items():
        stream = run.require(role)
        assert stream.topic == topic
    assert len(run.pose) == 2000 and np.all(np.diff(run.pose.t_ns) == 1_000_000)  # 1 kHz
    assert len(run.require(Role.JOINT_STATES).columns) == 21
    for key in METADATA_KEYS:
        assert key in run.metadata
    assert run.metadata["deftrack.stiffness_profile"] == "const:1800"


@pytest.mark.parametrize("name", ["sim.mcap", "sim.bag", "sim_ros2", "sim.csv"])
def test_every_reader_reads_it_back(run: Run, tmp_path: Path, name: str) -> None:
    path = write_run(run, tmp_path / name)
    back = read_run(path)
    for role in TOPICS:
        assert back.get(role) is not None, f"{name}: {role} lost"
    np.testing.assert_allclose(back.pose.values, run.pose.values, atol=1e-9)
    np.testing.assert_allclose(back.wrench.values, run.wrench.values, atol=1e-9)
    np.testing.assert_allclose(back.require(Role.TRUTH_STIFFNESS).values, 1800.0)
    phase = back.require(Role.TRUTH_PHASE)
    original = run.require(Role.TRUTH_PHASE)
    assert [phase.label_at(i) for i in range(len(phase))] == [original.label_at(i) for i in range(len(original))]
    assert back.metadata.get("deftrack.scenario") == "press"


def test_cli_writes_and_refuses_to_overwrite(tmp_path: Path) -> None:
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[sim]\napproach_clearance_m = 0.012\nrest_position_jitter_m = 0.002\n", encoding="utf-8")
    out = tmp_path / "press.mcap"
    runner = CliRunner()
    args = ["simulate", "--out", str(out), "--duration", "1.5", "--seed", "2", "--config", str(cfg),
            "--stiffness-profile", "const:2500"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and out.is_file()
    assert read_run(out).metadata["deftrack.seed"] == "2"
    again = runner.invoke(app, args)
    assert again.exit_code == 1 and "--force" in again.output
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0
    bad = runner.invoke(app, ["simulate", "--out", str(tmp_path / "x.mcap"), "--stiffness-profile", "wobble"])
    assert bad.exit_code == 1 and "grammar" in bad.output and "Traceback" not in bad.output


def test_wrench_rate_is_configurable_and_the_pose_stays_at_1khz() -> None:
    run = simulate(SimParams(duration_s=1.0, seed=1, config=fast_config(**{"sim.wrench_rate_hz": 500.0})))
    assert len(run.pose) == 1000 and len(run.wrench) == 500
    assert np.all(np.diff(run.wrench.t_ns) == 2_000_000)


def test_slower_sensor_and_truth_rates() -> None:
    """A 500 Hz F/T sensor: contact found from its own samples (the held values in between would fake
    a noise-free start and a contact at once); truth K_e, D_e at 100 Hz, the true phase at every step."""
    config = fast_config(**{"sim.wrench_rate_hz": 500.0, "sim.truth_rate_hz": 100.0})
    run = simulate(SimParams(duration_s=3.0, seed=1, stiffness_profile="const:1800", config=config))
    assert len(run.require(Role.TRUTH_STIFFNESS)) == 300 and len(run.require(Role.TRUTH_DAMPING)) == 300
    phase = run.require(Role.TRUTH_PHASE)
    assert len(phase) == 3000
    touch_ns = run.pose.t_ns[[phase.label_at(i) for i in range(len(phase))].index("B")]
    t_ns, est, _ = online_estimate(run)
    assert t_ns[0] > touch_ns  # the observer started after the real touch
    assert abs(est[-1, 2] / 1800.0 - 1.0) < 0.05


SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"


@pytest.mark.parametrize("name,scenario,phases", [("press.mcap", "press", {"A", "B", "D"}),
                                                  ("assembly.bag", "assembly", {"A", "B", "C", "D"}),
                                                  ("press.csv", "press", {"A", "B", "D"})])
def test_bundled_sample_logs_are_small_simulator_outputs(name: str, scenario: str, phases: set[str]) -> None:
    path = SAMPLES / name
    assert path.stat().st_size < 2_000_000
    run = read_run(path)
    assert run.metadata["deftrack.scenario"] == scenario
    phase = run.require(Role.TRUTH_PHASE)
    assert {phase.label_at(i) for i in range(len(phase))} == phases
    assert run.get(Role.TRUTH_STIFFNESS) is not None and run.get(Role.TRUTH_DAMPING) is not None
