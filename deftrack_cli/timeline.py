"""Searches on sorted int64 timelines in one linear pass (numba), for hour-long 1 kHz logs.

``np.searchsorted`` costs a binary search per key (~0.1 s for 3.6 M keys); when the keys are
sorted too (window ends around every stamp, one stream's stamps in another's), a two-pointer
merge gives the same indices ~20x faster.  Unsorted keys fall back to ``np.searchsorted``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from deftrack_cli.model import IntArray


@njit(cache=True, nogil=True)
def _sorted_keys(keys: Any) -> bool:  # pragma: no cover - compiled
    ordered = True
    for i in range(1, keys.shape[0]):
        if keys[i] < keys[i - 1]:
            ordered = False
            break
    return ordered


@njit(cache=True, nogil=True)
def _merge_search(stamps: Any, keys: Any, offset: int, right: bool, out: Any) -> None:  # pragma: no cover
    """out[i] = np.searchsorted(stamps, keys[i] + offset, side); keys sorted."""
    j = 0
    n = stamps.shape[0]
    for i in range(keys.shape[0]):
        key = keys[i] + offset
        if right:
            while j < n and stamps[j] <= key:
                j += 1
        else:
            while j < n and stamps[j] < key:
                j += 1
        out[i] = j


def search_sorted(stamps_ns: IntArray, keys_ns: IntArray, side: str = "left", offset_ns: int = 0) -> IntArray:
    """``np.searchsorted(stamps_ns, keys_ns + offset_ns, side)`` for sorted int64 ``stamps_ns``; (M,) int64.

    ``offset_ns`` shifts every key (window ends ``t ± half``) without an (M,) temporary.
    """
    stamps = np.ascontiguousarray(stamps_ns, dtype=np.int64)
    keys = np.ascontiguousarray(keys_ns, dtype=np.int64)
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    if not _sorted_keys(keys):
        out: IntArray = np.searchsorted(stamps, keys + offset_ns, side=side)  # type: ignore[call-overload]
        return out
    result = np.empty(len(keys), dtype=np.int64)
    _merge_search(stamps, keys, int(offset_ns), side == "right", result)
    return result
