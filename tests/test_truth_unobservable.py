"""The simulator's truth is NaN where the contact is not a spring (issue 14): the pure labelling,
every writer and reader keeping those NaN, and the metrics and the figure skipping them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.io import read_run, write_run
from deftrack_cli.metrics import constant_segments, segment_metrics, truth_at
from deftrack_cli.model import Role, Run
from deftrack_cli.sim.scenarios import spring_observable
from deftrack_cli.synthetic import SyntheticSpec, generate
from deftrack_cli.timeline import relative_errors


def _contact(n: int = 3000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1 kHz: the tool presses the substrate down 2 mm along z over 1 s, then holds, K = 2000 N/m."""
    depth = np.clip(np.arange(n) / 1000.0, 0.0, 1.0) * 0.002
    substrate = np.zeros((n, 3))
    substrate[:, 2] = -depth
    tool = np.array([0.6, 0.0, 0.3]) + substrate  # the contact point rides on the substrate
    return tool, substrate, 2000.0 * substrate


def test_a_spring_deflection_is_observable_everywhere() -> None:
    tool, substrate, force = _contact()
    assert spring_observable(tool, substrate, force).all()


def test_sinking_into_the_substrate_while_loading_it_is_not() -> None:
    tool, substrate, force = _contact()
    # from 2 s the tool sinks 0.5 mm relative to the loaded substrate (the rim inside the hole)
    sink = np.clip((np.arange(len(tool)) - 2000) / 1000.0, 0.0, 1.0) * 0.0005
    tool[:, 2] -= sink
    observable = spring_observable(tool, substrate, force)
    assert observable[:, :2].all()  # x and y carry no load
    z = observable[:, 2]
    # F / Δx is off by more than 5 % once the slip exceeds 5 % of the displacement (+10 µm):
    # |slip| > 0.05 (2 mm + slip) + 10 µm, from a slip of 0.116 mm on (0.5 mm/s: at 2.232 s)
    assert z[:2231].all() and not z[2233:].any()


def test_sliding_without_load_is_observable_and_a_new_load_anchors_again() -> None:
    n = 4000
    substrate = np.zeros((n, 3))
    tool = np.zeros((n, 3))
    tool[:, 0] = np.arange(n) * 8e-6  # sliding along x at 8 mm/s
    force = np.zeros((n, 3))
    # x loaded by friction between 1 s and 2 s: the tool slides relative to the substrate then
    force[1000:2000, 0] = 0.5
    substrate[1000:2000, 0] = 0.5 / 3000
    observable = spring_observable(tool, substrate, force)
    assert observable[:1000, 0].all() and observable[2000:, 0].all()
    assert not observable[1010:2000, 0].any()
    # a second load on a sticking contact (tool and substrate move together): a spring again
    tool[3000:, 1] = substrate[3000:, 1] = -np.arange(1000) * 1e-6
    force[3000:, 1] = 3000 * substrate[3000:, 1]
    assert spring_observable(tool, substrate, force)[:, 1].all()


def _with_nan_truth(run: Run) -> tuple[Run, np.ndarray]:
    truth = run.require(Role.TRUTH_STIFFNESS)
    values = truth.values.copy()
    n = len(values)
    values[n // 5:n // 4, 2] = np.nan  # one axis unobservable
    values[n // 2:n // 2 + n // 50] = np.nan  # every axis (the row must stay a sample, not become a gap)
    streams = [replace(s, values=values) if s is truth else s for s in run.streams]
    return run.with_streams(streams), values


@pytest.mark.parametrize("name", ["run.mcap", "run.bag", "run_ros2", "run.csv"])
def test_nan_truth_round_trips_through_every_format(tmp_path: Path, name: str) -> None:
    run, values = _with_nan_truth(generate(SyntheticSpec(duration_s=5.0, seed=4)))
    fmt = "ros2bag" if name == "run_ros2" else None
    back = read_run(write_run(run, tmp_path / name, fmt)).require(Role.TRUTH_STIFFNESS)
    truth = run.require(Role.TRUTH_STIFFNESS)
    assert np.array_equal(back.t_ns, truth.t_ns)
    assert np.array_equal(np.isnan(back.values), np.isnan(values))
    np.testing.assert_array_equal(back.values[~np.isnan(values)], values[~np.isnan(values)])


def test_csv_empty_truth_cells_are_still_gaps(tmp_path: Path) -> None:
    """Telling ``nan`` from an empty cell must not turn the rows where the truth has no sample into samples."""
    run, _ = _with_nan_truth(generate(SyntheticSpec(duration_s=3.0, seed=5, truth_rate_hz=100.0)))
    back = read_run(write_run(run, tmp_path / "run.csv"))
    truth = back.require(Role.TRUTH_STIFFNESS)
    assert np.array_equal(truth.t_ns, run.require(Role.TRUTH_STIFFNESS).t_ns)
    assert np.isnan(truth.values).all(axis=1).sum() == 6
    assert len(back.pose) == len(run.pose)  # 1 kHz rows, truth on every tenth


def test_metrics_skip_nan_truth() -> None:
    t = np.arange(0, 4, 0.001)
    truth = np.where(t < 2, 1000.0, 3000.0)
    truth[(t > 2.5) & (t < 3.0)] = np.nan  # not observable there
    est = np.where(t < 2, 1010.0, 3030.0)
    est[(t > 2.5) & (t < 3.0)] = 100.0  # whatever the estimate does there is not scored
    errors = relative_errors(est, truth)
    assert len(errors) == np.isfinite(truth).sum() and np.allclose(errors, 0.01)
    segments = segment_metrics(t, est, truth)
    assert [s.truth for s in segments] == [1000.0, 3000.0, 3000.0]  # NaN splits the segment
    assert all(abs(s.steady_state_error - 0.01) < 1e-9 for s in segments)
    assert all(np.isfinite(truth[a:b]).all() for a, b in constant_segments(t, truth))
    held = truth_at(np.array([2_700_000_000]), (t * 1e9).astype(np.int64), truth[:, None])
    assert np.isnan(held).all()
