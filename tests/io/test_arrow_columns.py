"""Arrow arrays from numpy buffers equal pyarrow.array()'s, and writing a table does not import pandas."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from deftrack_cli.io.arrow_columns import labelled, numbers, strings
from tests.startup_helpers import modules_loaded_by

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def same(made: pa.Array, reference: pa.Array) -> bool:
    """Equal type, nulls and values, NaN equal to NaN and -0.0 told from 0.0 (Arrow's equals() has NaN != NaN)."""
    return made.type == reference.type and made.null_count == reference.null_count \
        and repr(made.to_pylist()) == repr(reference.to_pylist())


@pytest.mark.parametrize("values", [
    np.array([1.5, np.nan, -0.0, np.inf, 3.0]),
    np.arange(20, dtype=np.int64) * 10**15,
    np.array([0, 3, -1, 2], dtype=np.int8),
    np.array([True, False, True, True, False, False, True, False, True]),
    np.zeros(0),
])
def test_numbers_equal_pyarrow_array(values: np.ndarray) -> None:
    assert same(numbers(values), pa.array(values))


def test_nan_rows_and_a_mask_become_nulls() -> None:
    values = np.array([1.0, np.nan, 2.0, np.nan, 4.0, 5.0, 6.0, 7.0, 8.0, np.nan])
    assert same(numbers(values, nan_as_null=True), pa.array(values, from_pandas=True))
    assert numbers(values, nan_as_null=True).null_count == 3
    gaps = np.array([False, True, False, False, False, False, False, False, True, False])
    masked = numbers(values, missing=gaps)
    assert same(masked, pa.array(values, mask=gaps))
    assert masked.to_pylist()[1] is None and np.isnan(masked.to_pylist()[3])  # a recorded NaN stays NaN
    assert numbers(np.arange(3), nan_as_null=True).null_count == 0  # integers have no NaN


def test_a_strided_column_view_is_read_by_its_values() -> None:
    block = np.arange(30, dtype=np.float64).reshape(10, 3)
    assert numbers(block[:, 1]).to_pylist() == list(block[:, 1])
    with pytest.raises(ValueError, match="one-dimensional"):
        numbers(block)


def test_strings_and_labels() -> None:
    texts = ["A", "", "Phase D", "µ-Kontakt"]
    assert same(strings(texts), pa.array(texts, pa.string()))
    codes = np.array([0, 2, 2, 1, 3], dtype=np.int8)
    column = labelled(codes, texts, missing=np.array([False, False, True, False, False]))
    assert column.to_pylist() == ["A", "Phase D", None, "", "µ-Kontakt"]
    assert column.type == pa.dictionary(pa.int8(), pa.string())


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_writing_the_table_does_not_import_pandas(suffix: str, tmp_path: Path) -> None:
    out = tmp_path / f"table{suffix}"
    assert "pandas" not in modules_loaded_by(["estimate", str(SAMPLES / "press.mcap"), "--out", str(out)])
    assert out.stat().st_size > 0
