"""The library is safe to call from several threads at once, as a Dask worker's threads run batch's tasks.

The warning filters are process-wide: ``warnings.catch_warnings`` saves and restores the whole list, so two
threads inside it restore each other's state.  A CI run once failed so: one thread's exit dropped the other's
"ignore" under pytest's "error", and a log's row became an error.  The package therefore never touches the
filters; where it once silenced a warning, it now avoids the warning.
"""

from __future__ import annotations

import ast
import json
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.analysis import _mean_depth_m, estimate_run
from deftrack_cli.config import load_config
from deftrack_cli.errors import LogError
from deftrack_cli.io import read_run
from deftrack_cli.synthetic import SyntheticSpec, generate

PACKAGE = Path(__file__).resolve().parents[1] / "deftrack_cli"
FILTER_CHANGES = {"catch_warnings", "simplefilter", "filterwarnings", "resetwarnings"}


def filter_changes(source: str) -> list[tuple[int, str]]:
    """(line, name) of every use of a function that changes the warning filters in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        name = node.attr if isinstance(node, ast.Attribute) else node.name if isinstance(node, ast.alias) else None
        if name in FILTER_CHANGES:
            found.append((getattr(node, "lineno", 0), name))
    return sorted(found)


def test_the_package_never_changes_the_warning_filters() -> None:
    found = [f"{path.relative_to(PACKAGE.parent)}:{line} {name}" for path in sorted(PACKAGE.rglob("*.py"))
             for line, name in filter_changes(path.read_text(encoding="utf-8"))]
    assert not found, found


def test_the_walk_finds_a_filter_change() -> None:
    source = ("import warnings\nwith warnings.catch_warnings():\n    pass\n"
              "from warnings import simplefilter as quiet\nwarnings.warn('x')\n")
    assert filter_changes(source) == [(2, "catch_warnings"), (4, "simplefilter")]


def test_mean_depth_of_an_axis_never_in_contact_is_nan_without_a_warning() -> None:
    deformation = np.full((50, 3), np.nan)
    deformation[10:, 2] = np.linspace(-0.004, 0.006, 40)
    deformation[[12, 30], 2] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        depth = _mean_depth_m(deformation)
    assert np.isnan(depth[:2]).all()
    assert depth[2] == pytest.approx(np.nanmean(np.abs(deformation[:, 2])), rel=1e-15)


def test_estimates_on_two_threads_under_warnings_as_errors() -> None:
    """Estimates of three contacts each (the refinement runs on the analysis' own pool thread), two at a
    time, with every warning an error: each equals the one computed alone."""
    runs = [generate(SyntheticSpec(duration_s=7.0, lift_intervals=((2.5, 3.0), (4.5, 5.0)), seed=s))
            for s in (1, 2)]
    config = load_config()
    alone = [json.dumps(estimate_run(r, config).summary, default=dict) for r in runs]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with ThreadPoolExecutor(max_workers=2) as pool:
            for _ in range(3):
                together = list(pool.map(lambda r: json.dumps(estimate_run(r, config).summary, default=dict), runs))
                assert together == alone


def test_csv_first_row_longer_than_the_header_on_two_threads(tmp_path: Path) -> None:
    """The damaged first row is told from the table itself, whatever another thread does with warnings."""
    rows = b"".join(b"%.2f,1,2,3\n" % (i / 100) for i in range(1, 40))
    long_first = tmp_path / "long.csv"
    long_first.write_bytes(b"time_s,x,y,z\n0,1,2,3,4,5\n" + rows)
    good = tmp_path / "good.csv"
    good.write_bytes(b"time_s,x,y,z,fx,fy,fz\n" + b"".join(b"%.2f,1,2,3,0,0,%d\n" % (i / 100, i) for i in range(99)))

    def read(path: Path) -> str:
        try:
            return f"{len(read_run(path).pose)} poses"
        except LogError as err:
            return str(err)

    with ThreadPoolExecutor(max_workers=2) as pool:
        for long_message, good_message in [pool.map(read, (long_first, good)) for _ in range(5)]:
            assert "more fields than the 4 column names" in long_message
            assert good_message == "99 poses"
