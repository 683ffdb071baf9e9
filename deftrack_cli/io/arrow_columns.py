"""Arrow arrays made from numpy columns' buffers, for the CSV and Parquet writers.

``pyarrow.array()`` first asks its pandas shim whether the input is a pandas object, and that
imports pandas (about half a second, more than writing a short log's table) in a command that
never uses it.  An array assembled from its buffers (validity bitmap, values, string offsets)
skips that question; the result is the same Arrow array.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def numbers(values: Any, *, missing: Any = None, nan_as_null: bool = False) -> Any:
    """A ``pyarrow.Array`` of the numbers ``values`` (N,) (bool, int or float; a strided view is copied), with
    the rows where the (N,) bool ``missing`` is true as nulls (an empty CSV field), or with ``nan_as_null``
    the NaN rows."""
    import pyarrow as pa

    column = np.ascontiguousarray(values)
    if column.ndim != 1:
        raise ValueError(f"a column must be one-dimensional, got shape {column.shape}")
    if nan_as_null and column.dtype.kind == "f":
        missing = np.isnan(column)
    nulls = 0 if missing is None else int(np.count_nonzero(missing))
    # Arrow's validity bitmap: bit i (least significant first) set when row i holds a value
    validity = pa.py_buffer(np.packbits(~np.asarray(missing, dtype=bool), bitorder="little")) if nulls else None
    if column.dtype == np.bool_:  # Arrow packs booleans into bits too
        data = pa.py_buffer(np.packbits(column, bitorder="little"))
        return pa.Array.from_buffers(pa.bool_(), len(column), [validity, data], null_count=nulls)
    return pa.Array.from_buffers(pa.from_numpy_dtype(column.dtype), len(column), [validity, pa.py_buffer(column)],
                                 null_count=nulls)


def strings(texts: Sequence[str]) -> Any:
    """A ``pyarrow.Array`` of the strings ``texts`` (UTF-8)."""
    import pyarrow as pa

    encoded = [text.encode("utf-8") for text in texts]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int32)
    offsets[1:] = np.cumsum([len(e) for e in encoded])
    buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))]
    return pa.Array.from_buffers(pa.string(), len(encoded), buffers)


def labelled(codes: Any, labels: Sequence[str], *, missing: Any = None) -> Any:
    """A dictionary-encoded ``pyarrow.Array``: row i is ``labels[codes[i]]`` (codes (N,) ints), null where the
    (N,) bool ``missing`` is true."""
    import pyarrow as pa

    return pa.DictionaryArray.from_arrays(numbers(codes, missing=missing), strings(labels))
