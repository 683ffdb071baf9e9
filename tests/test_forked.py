"""deftrack_cli.forked: a part of the work in a forked child, the same result whatever happens to the child."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
import pytest

from deftrack_cli import forked
from deftrack_cli.config import load_config
from deftrack_cli.errors import DataError
from deftrack_cli.synthetic import SyntheticSpec, generate

pytestmark = pytest.mark.skipif(not forked.can_fork(), reason="forks only on Linux with more than one core")


def test_the_child_computes_its_part_and_writes_shared_arrays() -> None:
    parent = os.getpid()
    shared = forked.shared_zeros((4, 3))

    def there() -> int:
        shared[2] = [1.0, 2.0, 3.0]
        return os.getpid()

    mine, theirs = forked.beside(lambda: os.getpid(), there)
    assert mine == parent and theirs != parent  # really another process
    np.testing.assert_array_equal(shared[2], [1.0, 2.0, 3.0])
    assert not shared[[0, 1, 3]].any()  # untouched: still zeros


def test_an_error_in_the_child_is_raised_here() -> None:
    def there() -> None:
        raise DataError(f"bad contact (raised in {'the child' if os.getpid() != parent else 'this process'})")

    parent = os.getpid()
    with pytest.raises(DataError, match="raised in this process"):  # the part is run again here
        forked.beside(lambda: 1, there)


def test_a_crashed_or_stuck_child_costs_time_not_the_result(monkeypatch: pytest.MonkeyPatch) -> None:
    parent = os.getpid()

    def crash() -> str:
        if os.getpid() != parent:
            os._exit(3)
        return "done here"

    assert forked.beside(lambda: 1, crash) == (1, "done here")
    monkeypatch.setattr(forked, "MIN_PATIENCE_S", 0.2)

    def stuck() -> str:
        if os.getpid() != parent:
            import time

            time.sleep(60)
        return "done here"

    assert forked.beside(lambda: 1, stuck) == (1, "done here")


def test_contacts_in_a_child_give_the_same_estimate(monkeypatch: pytest.MonkeyPatch) -> None:
    """Three contacts, two of them processed by the child: table and summary as all in this process."""
    import deftrack_cli.analysis as analysis

    run = generate(SyntheticSpec(duration_s=9.0, lift_intervals=((2.5, 3.2), (5.5, 6.2)), seed=2))
    monkeypatch.setattr(analysis, "_FORK_MIN_CONTACTS", 2)
    children: list[int] = []
    real_beside = forked.beside

    def counted(here: Any, there: Any) -> Any:
        children.append(1)
        return real_beside(here, there)

    monkeypatch.setattr(forked, "beside", counted)
    together = analysis.estimate_run(run, load_config())
    assert children and len(together.summary["contacts"]) == 3
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    alone = analysis.estimate_run(run, load_config())
    assert together.table.equals(alone.table)
    assert json.dumps(together.summary, default=dict) == json.dumps(alone.summary, default=dict)  # NaN too
    # the rows no contact's filter covers are NaN (they are the only ones set before the filters write theirs)
    stamps = together.columns["stamp_ns"]
    inside = np.zeros(len(stamps), dtype=bool)
    for contact in together.contacts:
        inside |= (stamps >= contact.start_ns) & ((stamps < contact.end_ns) if contact.end_ns is not None else True)
    assert (~inside).sum() > 500 and inside.sum() > 500
    for result in (together, alone):
        for name in ("stiffness_n_per_m", "stiffness_std_n_per_m", "damping_ns_per_m", "deformation_m", "force_n"):
            values = getattr(result.observer, name)
            assert np.isnan(values[~inside]).all(), name
            assert np.isfinite(values[inside, 2]).mean() > 0.9, name


def test_the_rows_outside_the_written_slices() -> None:
    from deftrack_cli.analysis import _unwritten

    assert _unwritten([slice(2, 5), slice(7, 9)], 12) == [slice(0, 2), slice(5, 7), slice(9, 12)]
    assert _unwritten([slice(7, 9), slice(0, 3)], 9) == [slice(3, 7)]  # in any order; none after the last
    assert _unwritten([slice(0, 4), slice(4, 6)], 6) == []
    assert _unwritten([], 3) == [slice(0, 3)]
    zeros = forked.shared_zeros((5, 3))
    assert zeros.shape == (5, 3) and not zeros.any()


def test_contacts_are_split_by_cost() -> None:
    """Every contact on one side; a long contact alone against many short ones."""
    from deftrack_cli.analysis import _halves

    mine, theirs = _halves([1, 2, 3, 4, 5], [100.0, 10.0, 20.0, 30.0, 35.0])
    assert sorted(mine + theirs) == [1, 2, 3, 4, 5] and not set(mine) & set(theirs)
    assert {tuple(mine), tuple(theirs)} == {(1,), (2, 3, 4, 5)}
