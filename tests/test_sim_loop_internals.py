"""What the fast 1 kHz loop relies on: the garbage collector handed back as it was, the recorder's
row conversion, plain floats in the reference, the all-true pose mask given to the observer."""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pytest
from sim_helpers import fast_config

from deftrack_cli.errors import SimError
from deftrack_cli.sim.loop import Recorder, SimParams, _rows, simulate


def short(**overrides: object) -> SimParams:
    return SimParams(scenario="press", duration_s=0.3, seed=2, progress=False, config=fast_config(**overrides))


@pytest.mark.parametrize("enabled", [True, False])
def test_the_garbage_collector_is_left_as_it_was(enabled: bool) -> None:
    was = gc.isenabled()
    try:
        gc.enable() if enabled else gc.disable()
        simulate(short())
        assert gc.isenabled() is enabled
    finally:
        gc.enable() if was else gc.disable()


def test_the_garbage_collector_comes_back_after_a_failed_run(monkeypatch: pytest.MonkeyPatch) -> None:
    from deftrack_cli.sim.robot import SimWorld

    original = SimWorld.step
    calls = [0]

    def step(self: SimWorld, *args: object, **kwargs: object) -> object:
        calls[0] += 1
        if calls[0] == 100:
            raise SimError("the simulation became unstable (test)")
        return original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(SimWorld, "step", step)
    assert gc.isenabled()
    with pytest.raises(SimError, match="unstable"):
        simulate(short())
    assert gc.isenabled()


def test_rows_are_the_plain_array_conversion() -> None:
    rng = np.random.default_rng(0)
    rows = [tuple(r) for r in rng.normal(size=(50, 4)).tolist()]
    for a, n in ((0, 50), (7, 19), (49, 50), (10, 10)):
        got = _rows(rows, a, n, 4)
        assert got.shape == (n - a, 4)
        np.testing.assert_array_equal(got, np.asarray(rows[a:n], dtype=np.float64).reshape(n - a, 4))


def test_sync_adds_the_noise_to_the_recorded_rows_and_holds_the_ft_sample() -> None:
    rec = Recorder(6, 7, 0.001)
    position_noise = np.arange(18, dtype=np.float64).reshape(6, 3) * 1e-3
    wrench_noise = np.arange(36, dtype=np.float64).reshape(6, 6)
    rec.set_sensors(position_noise, wrench_noise, 2)
    for i in range(6):
        rec.position_cells[3 * i] = float(i)
        if i % 2 == 0:  # the loop writes the F/T samples only
            rec.wrench_cells[6 * i + 2] = float(i)
    rec.sync(4)
    rec.sync(6)
    np.testing.assert_array_equal(rec.pose[:, 0], np.arange(6) + position_noise[:, 0])
    held = np.array([0, 0, 2, 2, 4, 4])  # between F/T samples the sensor's noise is the held sample's
    np.testing.assert_array_equal(rec.wrench[:, 2], held + wrench_noise[held, 2])
    assert rec.pose_valid.all() and rec.wrench_valid.tolist() == [True, False] * 3


def test_the_reference_stays_in_plain_floats() -> None:
    """A numpy scalar in x⁰ would turn every later torque into numpy scalar arithmetic (slow)."""
    from deftrack_cli.sim import loop

    seen: list[tuple[float, ...]] = []
    original = loop.Recorder.finish

    def finish(self: Recorder, n: int) -> None:
        seen.extend(self.cmd_position_rows[::97])
        original(self, n)

    run_params = SimParams(scenario="press", duration_s=2.0, seed=1, progress=False, config=fast_config())
    monkey = pytest.MonkeyPatch()
    monkey.setattr(loop.Recorder, "finish", finish)
    try:
        run = simulate(run_params)
    finally:
        monkey.undo()
    assert any(s.topic == "/deftrack/sim/online_stiffness" and len(s) for s in run.streams)  # tracking ran
    assert seen and all(type(v) is float for row in seen for v in row)


def test_the_cyclic_collector_is_back_on_after_a_run_and_after_an_error(tmp_path: Path) -> None:
    from deftrack_cli.commands.simulate import simulate_to_file
    from deftrack_cli.errors import ConfigError

    assert gc.isenabled()
    simulate_to_file(SimParams(scenario="press", duration_s=0.3, seed=1, progress=False, config=fast_config()),
                     tmp_path / "a.mcap")
    assert gc.isenabled()
    with pytest.raises(ConfigError):
        simulate_to_file(SimParams(scenario="press", duration_s=0.3, stiffness_profile="bogus:1", progress=False,
                                   config=fast_config()), tmp_path / "b.mcap")
    assert gc.isenabled()
    gc.disable()  # and left off when it was off
    try:
        simulate(SimParams(scenario="press", duration_s=0.2, seed=1, progress=False, config=fast_config()))
        assert not gc.isenabled()
    finally:
        gc.enable()
