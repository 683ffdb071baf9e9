"""Small logs are read without the compiled paths (no numba to load), to the same result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.io import read_run
from deftrack_cli.io.fast import batches
from deftrack_cli.model import Run
from tests.startup_helpers import modules_loaded_by

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def _assert_same_run(a: Run, b: Run) -> None:
    assert [(s.topic, s.role, s.columns, s.frame_id, s.labels, s.time_source) for s in a.streams] == \
        [(s.topic, s.role, s.columns, s.frame_id, s.labels, s.time_source) for s in b.streams]
    for x, y in zip(a.streams, b.streams, strict=True):
        np.testing.assert_array_equal(x.t_ns, y.t_ns)
        np.testing.assert_array_equal(x.values, y.values)
    assert a.read_warnings == b.read_warnings
    assert dict(a.metadata) == dict(b.metadata)


@pytest.mark.parametrize("name", ["press.mcap", "assembly.bag"])
def test_small_log_reads_the_same_without_the_compiled_paths(name: str, request: pytest.FixtureRequest) -> None:
    path = SAMPLES / name
    assert path.stat().st_size < batches.COMPILED_FROM_BYTES
    plain = read_run(path)
    request.getfixturevalue("compiled_paths")  # from here on: every path compiled
    _assert_same_run(plain, read_run(path))


@pytest.mark.parametrize("name", ["press.mcap", "assembly.bag", "press.csv"])
def test_info_of_a_small_log_does_not_load_numba(name: str) -> None:
    # nor pydantic: typer 0.29 builds a pydantic adapter for every option (pyproject keeps typer below it)
    assert not modules_loaded_by(["info", str(SAMPLES / name)]) & {"numba", "scipy", "pydantic"}
