"""Batches of encoded messages: many ROS messages in one numpy byte buffer, no object per message.

:class:`Packed` is what the chunk scanners cut out of MCAP chunks and ROS 1 bag chunks (one copy of a
channel's payloads), what :class:`~deftrack_cli.io.ros_messages.TopicData` keeps and what the
decoders of :mod:`deftrack_cli.io.fast.codec` and :mod:`deftrack_cli.io.ros_fields` read.
:class:`Templated` is what the encoders give the writers: N messages of one layout described by a
template, their stamps and their doubles (the chunk writer renders them straight into its records).
Both index like a list of ``bytes`` (``batch[i]``, ``len``, iteration), so any code that takes a list
of messages takes a batch too.  The byte-matrix helpers at the end view an ``(n, L)`` matrix of
messages of one length column by column.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, Literal

import numpy as np

from deftrack_cli.model import FloatArray, IntArray

Encoding = Literal["cdr", "ros1"]  # ROS 2 CDR (little-endian, aligned) or ROS 1 serialisation
U8Array = np.ndarray[Any, np.dtype[np.uint8]]


# A log file smaller than this is walked record by record in Python by the scanners (mcap_scan, bag1_scan):
# its ~0.1 s beats loading the compiled walks (numba and its cache, ~0.5 s), which a command like ``info``
# of a short log would otherwise spend most of its time on.
COMPILED_FROM_BYTES = 8 << 20


class Packed:
    """N raw messages in one byte buffer: message i is ``buf[start[i]:start[i] + size[i]]``.

    buf : (B,) uint8 ; start, size : (N,) int64.  A batch of N messages of one length L stored
    back to back keeps only ``width = L`` (no per-message arrays: 16 bytes a message saved).
    ``batch[i]`` is message i as bytes, so a batch stands where a list of messages did.
    """

    __slots__ = ("_size", "_start", "buf", "width")

    def __init__(self, buf: U8Array, start: IntArray | None, size: IntArray | None, width: int | None = None) -> None:
        self.buf, self._start, self._size, self.width = buf, start, size, width

    @property
    def start(self) -> IntArray:
        if self._start is None:
            return np.arange(len(self), dtype=np.int64) * int(self.width or 0)
        return self._start

    @property
    def size(self) -> IntArray:
        if self._size is None:
            return np.full(len(self), int(self.width or 0), np.int64)
        return self._size

    @classmethod
    def from_bytes(cls, raws: Sequence[bytes | memoryview]) -> Packed:
        n = len(raws)
        size = np.fromiter(map(len, raws), np.int64, n)
        buf = np.frombuffer(b"".join(raws), np.uint8)
        if n and int(size[0]) > 0 and bool((size == size[0]).all()):
            return cls(buf, None, None, int(size[0]))  # one length: the compiled decoders take it whole
        start = np.zeros(n, np.int64)
        if n:
            np.cumsum(size[:-1], out=start[1:])
        return cls(buf, start, size)

    @classmethod
    def gather(cls, source: U8Array, start: IntArray, size: IntArray) -> Packed:
        """Copy messages out of a larger buffer (a decompressed chunk) into a compact batch."""
        n = len(start)
        if n == 0:
            return cls(np.zeros(0, np.uint8), np.zeros(0, np.int64), np.zeros(0, np.int64))
        from deftrack_cli.io.fast.kernels import gather_bytes

        start, size = np.asarray(start, np.int64), np.asarray(size, np.int64)
        if int(start.min()) < 0 or int((start + size).max()) > len(source) or int(size.min()) < 0:
            raise ValueError("Packed.gather: a message lies outside the source buffer")
        buf = gather_bytes(np.ascontiguousarray(source), start, size)
        width = int(size[0])
        if width > 0 and bool((size == width).all()):
            return cls(buf, None, None, width)
        ends = np.cumsum(size)
        return cls(buf, ends - size, size)

    @classmethod
    def concat(cls, pieces: Sequence[Packed]) -> Packed:
        if len(pieces) == 1:
            return pieces[0]
        shift = np.cumsum([0] + [len(p.buf) for p in pieces[:-1]])
        return cls(np.concatenate([p.buf for p in pieces]) if pieces else np.zeros(0, np.uint8),
                   np.concatenate([p.start + s for p, s in zip(pieces, shift, strict=True)]).astype(np.int64),
                   np.concatenate([p.size for p in pieces]).astype(np.int64))

    def __len__(self) -> int:
        if self._start is None:
            return len(self.buf) // int(self.width or 1)
        return len(self._start)

    def message(self, i: int) -> bytes:
        if self._start is None:
            width = int(self.width or 0)
            return self.buf[i * width:(i + 1) * width].tobytes()
        a = int(self._start[i])
        return self.buf[a:a + int(self.size[i])].tobytes()

    def to_list(self) -> list[bytes]:
        flat = self.buf.tobytes()
        if self._start is None:
            width = int(self.width or 0)
            return [flat[a:a + width] for a in range(0, len(self) * width, width)]
        return [flat[a:a + s] for a, s in zip(self.start.tolist(), self.size.tolist(), strict=True)]

    def __getitem__(self, i: int) -> bytes:
        """Message ``i`` (negative counts from the end); a batch can stand where a list of messages did."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"message {i} of a batch of {n}")
        return self.message(i % n)

    def __iter__(self) -> Iterator[bytes]:
        return iter(self.to_list())

    def take(self, order: IntArray) -> Packed:
        return Packed(self.buf, self.start[order], self.size[order])

    def little_endian_cdr(self) -> bool:
        """Every message has a little-endian CDR encapsulation header."""
        if not len(self):
            return True
        if self.width is not None:
            return self.width >= 4 and bool((self.buf.reshape(-1, self.width)[:, 1] == 1).all())
        return bool((self.size >= 4).all()) and bool((self.buf[self.start + 1] == 1).all())

    def matrix(self, index: IntArray | None, width: int) -> U8Array:
        """(n, width) bytes of the messages ``index`` (all), which are all ``width`` long."""
        if index is None and self.width == width:
            out: U8Array = self.buf.reshape(-1, width)
            return out
        return gather_rows(self.buf, self.start if index is None else self.start[index], width)


class Templated:
    """N messages of one layout, described rather than written out: copies of ``template`` (W bytes)
    with, per message i, its header stamp ``t_ns[i]`` (u32 sec, u32 nanosec at ``stamp_at``; -1: no
    header), in ROS 1 the seq = i (u32 at ``stamp_at - 4``) and doubles: ``bits`` (N, K) float64 bits,
    split in order into runs of ``block_len`` (B,) written at ``block_at`` (B,).

    The MCAP chunk writer renders the messages straight into its chunk records
    (:func:`~deftrack_cli.io.fast.kernels.mcap_templated_records`); :meth:`packed` writes them out once
    (:func:`~deftrack_cli.io.fast.kernels.fill_from_template`) for indexing and the other writers.
    """

    __slots__ = ("_packed", "bits", "block_at", "block_len", "seq_at", "stamp_at", "t_ns", "template")

    def __init__(self, template: bytes, t_ns: IntArray, stamp_at: int, encoding: Encoding,
                 blocks: Sequence[tuple[int, FloatArray]]) -> None:
        n, width = len(t_ns), len(template)
        blocks = [(at, arr) for at, arr in blocks if np.shape(arr)[1]]
        if any(np.shape(arr)[0] != n for _at, arr in blocks) \
                or any(at < 0 or at + 8 * np.shape(arr)[1] > width for at, arr in blocks) \
                or stamp_at + 8 > width or (encoding == "ros1" and 0 <= stamp_at < 4):
            raise ValueError("a message block lies outside the template")
        values = blocks[0][1] if len(blocks) == 1 else \
            np.hstack([np.asarray(arr, np.float64) for _at, arr in blocks]) if blocks else np.zeros((n, 0))
        self.template = read_only(np.frombuffer(template, np.uint8), np.uint8)
        self.t_ns = read_only(t_ns, np.int64)
        self.stamp_at = stamp_at
        self.seq_at = stamp_at - 4 if encoding == "ros1" and stamp_at >= 0 else -1
        self.bits = read_only(values, np.float64).view(np.uint64)  # bit copies (NaN payloads kept)
        self.block_at = read_only(np.array([at for at, _arr in blocks], np.int64), np.int64)
        self.block_len = read_only(np.array([np.shape(arr)[1] for _at, arr in blocks], np.int64), np.int64)
        self._packed: Packed | None = None

    @property
    def width(self) -> int:
        return len(self.template)

    def __len__(self) -> int:
        return len(self.t_ns)

    def packed(self) -> Packed:
        """The messages written out back to back (once; kept)."""
        if self._packed is None:
            from deftrack_cli.io.fast.kernels import fill_from_template

            out = np.empty(len(self) * self.width, np.uint8)
            fill_from_template(out, self.template, self.t_ns, self.stamp_at, self.seq_at, self.bits, self.block_at,
                               self.block_len)
            self._packed = Packed(out, None, None, self.width)
        return self._packed

    def to_list(self) -> list[bytes]:
        return self.packed().to_list()

    def __getitem__(self, i: int) -> bytes:
        return self.packed()[i]

    def __iter__(self) -> Iterator[bytes]:
        return iter(self.to_list())


Batch = Packed | Templated  # N encoded messages in one object (index it for message i)


def as_pieces(raws: Sequence[Any] | Batch) -> list[Packed]:
    """A list of Packed batches, one batch, or raw messages (bytes) -> a list of batches."""
    if isinstance(raws, Packed):
        return [raws]
    if isinstance(raws, Templated):
        return [raws.packed()]
    if raws and isinstance(raws[0], Packed):
        return list(raws)
    return [Packed.from_bytes(raws)]


def as_batch(raws: Sequence[bytes] | Batch, *, templated: bool = True) -> Batch:
    """Messages as one batch for the compiled writers: a :class:`Templated` one as is (``templated``) or
    written out, else packed with start and size arrays; read-only arrays throughout (:func:`read_only`)."""
    if isinstance(raws, Templated):
        if templated:
            return raws
        raws = raws.packed()
    batch = raws if isinstance(raws, Packed) else Packed.from_bytes(list(raws))
    return Packed(read_only(batch.buf), read_only(batch.start, np.int64), read_only(batch.size, np.int64))


def read_only(arr: Any, dtype: Any = None) -> Any:
    """A read-only C-contiguous view of ``arr`` (as ``dtype``; a copy only when the layout needs one): the
    compiled writers always get read-only inputs, so numba compiles and caches one specialisation."""
    out = np.ascontiguousarray(arr, dtype=dtype).view()
    out.setflags(write=False)
    return out


def gather_rows(source: U8Array, start: IntArray, width: int) -> U8Array:
    """``source[start[i]:start[i] + width]`` for every i as one (n, width) copy (rows must lie inside)."""
    n = len(start)
    if width == 0 or n == 0:
        return np.zeros((n, width), np.uint8)
    # One width-byte item at every byte offset: fancy indexing then copies whole items, not single bytes
    # of an (offsets, width) uint8 view.
    items = np.ndarray((len(source) - width + 1,), dtype=np.dtype((np.void, width)),
                       buffer=np.ascontiguousarray(source), strides=(1,))
    out: U8Array = items[start].view(np.uint8).reshape(n, width)
    return out


def column(mat: U8Array, at: int, dtype: str, k: int | None = None) -> Any:
    """(n,) (no k) or (n, k) values of ``dtype`` starting at byte ``at`` of every row: a strided view, no copy."""
    mat = np.ascontiguousarray(mat)
    item = np.dtype(dtype).itemsize
    shape, strides = ((len(mat),), (mat.shape[1],)) if k is None else ((len(mat), k), (mat.shape[1], item))
    return np.ndarray(shape, dtype, buffer=mat, offset=at, strides=strides) if len(mat) else np.zeros(shape, dtype)


def equal_ranges(mat: U8Array, reference: bytes, ranges: Sequence[tuple[int, int]]) -> Any:
    """(n,) bool: the rows of ``mat`` (n, L) whose bytes in ``ranges`` equal those of ``reference``."""
    ok = np.ones(len(mat), bool)
    for a, b in ranges:
        pos = a
        while pos < b:  # compared as integers of up to 8 bytes: fewer passes than a byte-wise all(axis=1)
            size = next(s for s in (8, 4, 2, 1) if s <= b - pos)
            dtype = {8: "<u8", 4: "<u4", 2: "<u2", 1: "u1"}[size]
            ok &= column(mat, pos, dtype) == np.frombuffer(reference, dtype, count=1, offset=pos)[0]
            pos += size
    return ok
