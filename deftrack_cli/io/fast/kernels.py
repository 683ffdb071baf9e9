"""Compiled (numba) loops of the readers: walking MCAP chunk records, gathering payloads, decoding fixed layouts.

Each replaces several numpy passes (and their temporaries) over the same bytes with one loop.  They
only look; every decision about bad input stays with the Python callers, which fall back to their
record-by-record paths (and error messages) whenever a kernel reports anything unusual.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

WALK_OK, WALK_TRUNCATED, WALK_UNUSUAL, WALK_SPECIAL = 0, 1, 2, 3
NO_CHANNEL = 65536  # channel of the records that are not messages (past every u16 id)
_OP_MESSAGE = 0x05
_MESSAGE_FIXED = 22  # channel u16, sequence u32, log time u64, publish time u64


@njit(cache=True, nogil=True, inline="always")
def _u64(data: Any, at: Any) -> Any:  # pragma: no cover - compiled
    value = np.uint64(0)
    for k in range(8):
        value |= np.uint64(data[at + np.uint64(k)]) << np.uint64(8 * k)
    return value


@njit(cache=True, nogil=True, inline="always")
def _u32(data: Any, at: Any) -> Any:  # pragma: no cover - compiled
    # at: uint64; the value as int64 (numba's int() of a uint8 is unsigned, and unsigned with signed is float64)
    return (np.int64(data[at]) | (np.int64(data[at + np.uint64(1)]) << np.int64(8))
            | (np.int64(data[at + np.uint64(2)]) << np.int64(16)) | (np.int64(data[at + np.uint64(3)]) << np.int64(24)))


@njit(cache=True, nogil=True)
def walk_mcap_records(data: Any, special: Any) -> Any:  # pragma: no cover - compiled
    """The records of a decompressed MCAP chunk, (n,) each: record start, content length, channel id (NO_CHANNEL
    for other records), log time (0 for other records).

    ``special`` : (256,) bool, the opcodes the caller handles itself (schema, channel, ...); their positions in
    the output are returned too.  Returns ``(status, start, length, channel, log_ns, special_at)``; status
    WALK_TRUNCATED: a record runs past the end; WALK_UNUSUAL: a message record shorter than its fixed fields
    or with a log time beyond int64 (the caller's record walk reports both).
    """
    size = np.uint64(data.shape[0])
    cap = data.shape[0] // 9 + 1
    start = np.empty(cap, np.int64)
    length = np.empty(cap, np.int64)
    channel = np.empty(cap, np.int32)
    log_ns = np.empty(cap, np.int64)
    special_at = np.empty(cap, np.int64)
    n = 0
    n_special = 0
    pos = np.uint64(0)
    status = WALK_OK
    while pos < size:
        if pos + np.uint64(9) > size:
            status = WALK_TRUNCATED
            break
        rec_len = _u64(data, pos + np.uint64(1))
        if rec_len > size - pos - np.uint64(9):
            status = WALK_TRUNCATED
            break
        op = data[pos]
        start[n] = np.int64(pos)
        length[n] = np.int64(rec_len)
        channel[n] = NO_CHANNEL
        log_ns[n] = 0
        if op == _OP_MESSAGE:
            log = _u64(data, pos + np.uint64(15))
            if rec_len < np.uint64(_MESSAGE_FIXED) or (log >> np.uint64(63)) != np.uint64(0):
                status = WALK_UNUSUAL
                break
            channel[n] = np.int32(data[pos + np.uint64(9)]) | (np.int32(data[pos + np.uint64(10)]) << np.int32(8))
            log_ns[n] = np.int64(log)
        elif special[op]:
            special_at[n_special] = n
            n_special += 1
        n += 1
        pos += np.uint64(9) + rec_len
    return status, start[:n], length[:n], channel[:n], log_ns[:n], special_at[:n_special]


@njit(cache=True, nogil=True)
def _group(data: Any, group: Any, log_all: Any, begin: Any, size: Any, keep: Any) -> Any:  # pragma: no cover
    """Messages (n,) each: group (-1: not taken), log time, payload begin and size in ``data`` -> ``(groups,
    log_ns, payload, sizes)`` as :func:`split_mcap_chunk` returns them."""
    k = keep.shape[0]
    groups = np.zeros((k, 5), np.int64)
    counts = np.zeros(k, np.int64)
    nbytes = np.zeros(k, np.int64)
    width = np.full(k, -2, np.int64)  # -2: no message yet
    n = group.shape[0]
    for i in range(n):
        g = group[i]
        if g < 0:
            continue
        counts[g] += 1
        if keep[g]:
            nbytes[g] += size[i]
            if width[g] == -2:
                width[g] = size[i]
            elif width[g] != size[i]:
                width[g] = -1
    next_msg = np.zeros(k, np.int64)
    next_byte = np.zeros(k, np.int64)
    msg_at = 0
    byte_at = 0
    for g in range(k):
        groups[g, 0] = msg_at
        groups[g, 1] = msg_at + counts[g]
        groups[g, 2] = byte_at
        groups[g, 3] = byte_at + nbytes[g]
        groups[g, 4] = width[g] if width[g] > 0 else -1
        next_msg[g] = msg_at
        next_byte[g] = byte_at
        msg_at += counts[g]
        byte_at += nbytes[g]
    log_ns = np.empty(msg_at, np.int64)
    sizes = np.zeros(msg_at, np.int64)
    payload = np.empty(byte_at, np.uint8)
    for i in range(n):
        g = group[i]
        if g < 0:
            continue
        m = next_msg[g]
        next_msg[g] = m + 1
        log_ns[m] = log_all[i]
        if keep[g]:
            sizes[m] = size[i]
            dst = np.uint64(next_byte[g])
            src = np.uint64(begin[i])
            for j in range(np.uint64(size[i])):
                payload[dst + j] = data[src + j]
            next_byte[g] += size[i]
    return groups, log_ns, payload, sizes


@njit(cache=True, nogil=True)
def split_mcap_chunk(data: Any, slot: Any, keep: Any, special: Any) -> Any:  # pragma: no cover - compiled
    """A decompressed MCAP chunk's messages grouped by channel, in one pass over the records (plus the copy).

    slot : (65537,) int32 per channel id its group (-1: no channel record, its messages are ignored; entry
    NO_CHANNEL is -1); keep : (K,) bool per group, whether its payloads are wanted.  Returns ``(status,
    groups, log_ns, payload, sizes)``: groups (K, 5) int64 rows ``first message, end message, first payload
    byte, end payload byte, width`` (width: the common payload length, or -1 when lengths differ or are 0);
    log_ns (M,) and sizes (M,) of the accepted messages grouped so (file order within a group); payload the
    kept groups' payloads back to back in the same order.  status WALK_TRUNCATED / WALK_UNUSUAL as in
    :func:`walk_mcap_records`, and WALK_SPECIAL when a record of the ``special`` opcodes occurs (the caller
    then walks the chunk with :func:`walk_mcap_records`); the arrays are empty then.
    """
    status, start, length, channel, log_all, special_at = walk_mcap_records(data, special)
    if status != WALK_OK or special_at.shape[0]:
        empty = np.zeros(0, np.int64)
        return ((WALK_SPECIAL if status == WALK_OK else status), np.zeros((keep.shape[0], 5), np.int64), empty,
                np.zeros(0, np.uint8), empty)
    group = np.empty(channel.shape[0], np.int64)
    for i in range(channel.shape[0]):
        group[i] = slot[channel[i]]
    groups, log_ns, payload, sizes = _group(data, group, log_all, start + (9 + _MESSAGE_FIXED),
                                            length - _MESSAGE_FIXED, keep)
    return WALK_OK, groups, log_ns, payload, sizes


@njit(cache=True, nogil=True, inline="always")
def _is(data: Any, at: int, text: Any) -> bool:  # pragma: no cover - compiled
    for k in range(text.shape[0]):  # noqa: SIM110 (numba: no generators)
        if data[at + k] != text[k]:
            return False
    return True


_OP2 = np.frombuffer(b"op=\x02", np.uint8).copy()
_CONN_EQ = np.frombuffer(b"conn=", np.uint8).copy()
_TIME_EQ = np.frombuffer(b"time=", np.uint8).copy()


@njit(cache=True, nogil=True)
def split_bag1_chunk(data: Any, conn_ids: Any, keep: Any) -> Any:  # pragma: no cover - compiled
    """A decompressed ROS 1 bag chunk's message data records grouped by connection (as :func:`split_mcap_chunk`).

    conn_ids : (K,) int64 sorted connection ids known so far; keep : (K,) bool.  Only chunks of plain message
    records are taken (header = the fields ``op=2``, ``conn``, ``time`` in any order, nothing else): any other
    record (a connection record, other header fields) gives WALK_SPECIAL, a record running past the end
    WALK_TRUNCATED and a message of an unknown connection WALK_UNUSUAL; the caller's record walk then reads
    the chunk (and reports what is wrong).
    """
    size = data.shape[0]
    cap = size // 16 + 1
    group = np.empty(cap, np.int64)
    log_all = np.empty(cap, np.int64)
    begin = np.empty(cap, np.int64)
    length = np.empty(cap, np.int64)
    k = keep.shape[0]
    n = 0
    pos = 0
    status = WALK_OK
    while pos < size:
        if pos + 4 > size:
            status = WALK_TRUNCATED
            break
        hlen = _u32(data, np.uint64(pos))
        hstart = pos + 4
        if hstart + hlen + 4 > size:
            status = WALK_TRUNCATED
            break
        dlen = _u32(data, np.uint64(hstart + hlen))
        dstart = hstart + hlen + 4
        if dstart + dlen > size:
            status = WALK_TRUNCATED
            break
        hend = hstart + hlen
        p = hstart
        got_op = False
        cid = -1
        log = -1
        while p < hend:
            if p + 4 > hend:
                break
            flen = _u32(data, np.uint64(p))
            q = p + 4
            if q + flen > hend:
                break
            if flen == 4 and _is(data, q, _OP2):
                got_op = True
            elif flen == 9 and _is(data, q, _CONN_EQ):
                cid = _u32(data, np.uint64(q + 5))
            elif flen == 13 and _is(data, q, _TIME_EQ):
                log = _u32(data, np.uint64(q + 5)) * np.int64(1_000_000_000) + _u32(data, np.uint64(q + 9))
            else:
                break
            p = q + flen
        if p != hend or not got_op or cid < 0 or log < 0:
            status = WALK_SPECIAL
            break
        lo, hi = 0, k  # binary search of the connection
        while lo < hi:
            mid = (lo + hi) // 2
            if conn_ids[mid] < cid:
                lo = mid + 1
            else:
                hi = mid
        if lo == k or conn_ids[lo] != cid:
            status = WALK_UNUSUAL
            break
        if n == cap:
            status = WALK_SPECIAL  # (cannot happen: a record has at least 16 bytes)
            break
        group[n] = lo
        log_all[n] = log
        begin[n] = dstart
        length[n] = dlen
        n += 1
        pos = dstart + dlen
    if status != WALK_OK:
        empty = np.zeros(0, np.int64)
        return status, np.zeros((k, 5), np.int64), empty, np.zeros(0, np.uint8), empty
    groups, log_ns, payload, sizes = _group(data, group[:n], log_all[:n], begin[:n], length[:n], keep)
    return WALK_OK, groups, log_ns, payload, sizes


@njit(cache=True, nogil=True)
def gather_bytes(data: Any, begin: Any, size: Any) -> Any:  # pragma: no cover - compiled
    """``data[begin[i]:begin[i] + size[i]]`` for every i, back to back in one new (sum(size),) array.

    Indices are unsigned: numba then skips its negative-index wraparound and the copy loop vectorises.
    The caller checks that every range lies inside ``data``.
    """
    total = 0
    for i in range(begin.shape[0]):
        total += size[i]
    out = np.empty(total, np.uint8)
    at = np.uint64(0)
    for i in range(begin.shape[0]):
        b = np.uint64(begin[i])
        s = np.uint64(size[i])
        for j in range(s):
            out[at + j] = data[b + j]
        at += s
    return out


def fixed_words(template: Any, fixed: Any) -> tuple[Any, Any, Any]:
    """The fixed byte ranges of a template as 8-byte words for :func:`decode_fixed_rows`: (M,) uint64 each of
    byte offset, mask and masked template value (the last word may overlap the one before; width >= 8)."""
    width = len(template)
    mask = np.zeros(width, np.uint8)
    for a, b in fixed:
        mask[a:b] = 0xFF
    at = [min(p, width - 8) for p in range(0, width, 8)]
    keep = [p for p in at if mask[p:p + 8].any()]
    offsets = np.array(keep, np.int64)
    masks = np.array([int.from_bytes(mask[p:p + 8].tobytes(), "little") for p in keep], np.uint64)
    values = np.array([int.from_bytes(template[p:p + 8].tobytes(), "little") for p in keep], np.uint64) & masks
    return offsets.astype(np.uint64), masks, values


@njit(cache=True, nogil=True)
def decode_fixed_rows(buf: Any, width: int, word_at: Any, word_mask: Any, word_value: Any, stamp_at: int,
                      signed_sec: bool, block_at: int, n_doubles: int, stamp_out: Any, values_u64: Any,
                      offset: int) -> int:  # pragma: no cover - compiled
    """Stamps and doubles of the ``len(buf) // width`` messages of one layout, checked against its template.

    buf : (n * width,) uint8 messages back to back; word_at, word_mask, word_value : (M,) uint64 from
    :func:`fixed_words`, the bytes every message must share with the template (encapsulation, string
    lengths, frame ids, padding).  Writes ``stamp_out[offset + i]`` (sec * 1e9 + nanosec; skipped when
    ``stamp_at < 0``) and the ``n_doubles`` float64 at ``block_at`` into row ``offset + i`` of
    ``values_u64`` (the (N, n_doubles) float64 output viewed as uint64: bit copies).  Returns the number of
    messages whose fixed bytes differ (their rows are left partly written: the caller decodes the batch
    again).  Unsigned indices and 8-byte loads (LLVM merges the byte loads), as in :func:`gather_bytes`;
    the caller checks the shapes.
    """
    n = buf.shape[0] // width
    w = np.uint64(width)
    k = np.uint64(n_doubles)
    block = np.uint64(block_at)
    first = np.uint64(offset)
    bad = 0
    for i in range(np.uint64(n)):
        row = i * w
        same = True
        for m in range(word_at.shape[0]):
            if (_u64(buf, row + word_at[m]) & word_mask[m]) != word_value[m]:
                same = False
                break
        if not same:
            bad += 1
            continue
        if stamp_at >= 0:
            at = row + np.uint64(stamp_at)
            sec = _u32(buf, at)
            if signed_sec and sec >= np.int64(1 << 31):
                sec -= np.int64(1 << 32)
            stamp_out[first + i] = sec * np.int64(1_000_000_000) + _u32(buf, at + np.uint64(4))
        dst = (first + i) * k
        src = row + block
        for j in range(k):
            values_u64[dst + j] = _u64(buf, src + j * np.uint64(8))
    return bad


_EXPONENT = np.uint64(0x7FF0000000000000)
_MAGNITUDE = np.uint64(0x7FFFFFFFFFFFFFFF)


@njit(cache=True, nogil=True)
def needs_cleaning(t_ns: Any, value_bits: Any, max_abs_bits: Any) -> bool:  # pragma: no cover - compiled
    """Whether :func:`~deftrack_cli.io.cleanup.clean_samples` has anything to repair: a stamp not above the one
    before, a NaN / inf, or a magnitude beyond ``max_abs`` (given as the bits of the float64, 2**64 - 1 for
    none).  ``value_bits`` : the (N * C,) float64 values viewed as uint64.  Integer reductions that
    vectorise: a double is finite iff its exponent bits are not all set, and the magnitudes of finite
    doubles order as their bits do.
    """
    step = False
    for i in range(1, t_ns.shape[0]):
        step |= t_ns[i] <= t_ns[i - 1]
    peak = np.uint64(0)
    for i in range(value_bits.shape[0]):
        peak = max(peak, value_bits[i] & _MAGNITUDE)
    return bool(step or peak >= _EXPONENT or peak > max_abs_bits)


@njit(cache=True, nogil=True, inline="always")
def _put_le(out: Any, at: Any, value: Any, size: int) -> None:  # pragma: no cover - compiled
    v = np.uint64(value)
    for k in range(size):
        out[at + np.uint64(k)] = np.uint8((v >> np.uint64(8 * k)) & np.uint64(0xFF))


@njit(cache=True, nogil=True)
def mcap_message_records(out: Any, record_at: Any, rows: Any, first_row: int, channel_id: int, log_ns: Any,
                         payload: Any, begin: Any, size: Any, numbered: bool) -> None:  # pragma: no cover - compiled
    """MCAP message records of one channel written into a chunk's records ``out``.

    record_at : (m,) int64 where each record starts in ``out``; rows : (m,) int64 the messages, as
    indices into the (N,) ``log_ns`` of all channels concatenated, whose channel starts at
    ``first_row`` (sequence = row - first_row, the message's index in its channel, when ``numbered``, else
    0 as rosbags' ROS 2 bag writer has it); payload, begin,
    size : the channel's messages, ``payload[begin[k]:begin[k] + size[k]]`` for sequence k.  A record:
    opcode 0x05, u64 length (22 + size), u16 channel id, u32 sequence, u64 log time, u64 publish time
    (= log time), the payload; little-endian.  The caller sizes ``out`` and places the records.
    """
    for i in range(rows.shape[0]):
        r = rows[i]
        k = r - first_row
        s = np.uint64(size[k])
        pos = np.uint64(record_at[i])
        out[pos] = np.uint8(0x05)
        _put_le(out, pos + np.uint64(1), s + np.uint64(22), 8)
        _put_le(out, pos + np.uint64(9), channel_id, 2)
        _put_le(out, pos + np.uint64(11), k if numbered else 0, 4)
        _put_le(out, pos + np.uint64(15), log_ns[r], 8)
        _put_le(out, pos + np.uint64(23), log_ns[r], 8)
        pos += np.uint64(31)
        b = np.uint64(begin[k])
        for j in range(s):
            out[pos + j] = payload[b + j]


@njit(cache=True, nogil=True)
def fill_from_template(out: Any, template: Any, t_ns: Any, stamp_at: int, seq_at: int, bits: Any,
                       block_at: Any, block_len: Any) -> None:  # pragma: no cover - compiled
    """N messages of one layout, each a copy of ``template`` (W,) uint8 with its own stamp, seq and doubles.

    out : (N * W,) uint8; t_ns : (N,) int64 header stamps [ns], written at byte ``stamp_at`` as u32
    sec (floor of t / 1e9, low 32 bits: int32 in CDR, uint32 in ROS 1) and u32 nanosec (skipped when
    ``stamp_at < 0``); the ROS 1 seq (= message index) as u32 at ``seq_at`` (skipped when < 0);
    bits : (N, K) float64 bits, split in order into runs of ``block_len`` (B,) doubles written at
    ``block_at`` (B,).  Little-endian; the caller checks the shapes.  (The message loop is written out
    here and in :func:`mcap_templated_records`: as a shared inlined helper it ran 3x slower.)
    """
    width = np.uint64(template.shape[0])
    for i in range(t_ns.shape[0]):
        row = np.uint64(i) * width
        for j in range(width):
            out[row + j] = template[j]
        if seq_at >= 0:
            _put_le(out, row + np.uint64(seq_at), i, 4)
        if stamp_at >= 0:
            t = t_ns[i]
            sec = t // 1_000_000_000
            _put_le(out, row + np.uint64(stamp_at), sec & 0xFFFFFFFF, 4)
            _put_le(out, row + np.uint64(stamp_at + 4), t - sec * 1_000_000_000, 4)
        col = 0
        for b in range(block_at.shape[0]):
            at = row + np.uint64(block_at[b])
            for k in range(block_len[b]):
                _put_le(out, at + np.uint64(8 * k), bits[i, col], 8)
                col += 1


@njit(cache=True, nogil=True)
def mcap_templated_records(out: Any, record_at: Any, rows: Any, first_row: int, channel_id: int, log_ns: Any,
                           template: Any, t_ns: Any, stamp_at: int, seq_at: int, bits: Any, block_at: Any,
                           block_len: Any, numbered: bool) -> None:  # pragma: no cover - compiled
    """:func:`mcap_message_records` for a channel whose messages are a templated batch (the arguments
    of :func:`fill_from_template`): each message is rendered straight into its record."""
    width = np.uint64(template.shape[0])
    for i in range(rows.shape[0]):
        r = rows[i]
        k = r - first_row
        pos = np.uint64(record_at[i])
        out[pos] = np.uint8(0x05)
        _put_le(out, pos + np.uint64(1), width + np.uint64(22), 8)
        _put_le(out, pos + np.uint64(9), channel_id, 2)
        _put_le(out, pos + np.uint64(11), k if numbered else 0, 4)
        _put_le(out, pos + np.uint64(15), log_ns[r], 8)
        _put_le(out, pos + np.uint64(23), log_ns[r], 8)
        row = pos + np.uint64(31)
        for j in range(width):
            out[row + j] = template[j]
        if seq_at >= 0:
            _put_le(out, row + np.uint64(seq_at), k, 4)
        if stamp_at >= 0:
            t = t_ns[k]
            sec = t // 1_000_000_000
            _put_le(out, row + np.uint64(stamp_at), sec & 0xFFFFFFFF, 4)
            _put_le(out, row + np.uint64(stamp_at + 4), t - sec * 1_000_000_000, 4)
        col = 0
        for b in range(block_at.shape[0]):
            at = row + np.uint64(block_at[b])
            for q in range(block_len[b]):
                _put_le(out, at + np.uint64(8 * q), bits[k, col], 8)
                col += 1


@njit(cache=True, nogil=True)
def bag1_message_records(out: Any, record_at: Any, rows: Any, first_row: int, conn_id: int, log_ns: Any,
                         payload: Any, begin: Any, size: Any) -> None:  # pragma: no cover - compiled
    """ROS 1 bag (v2.0) message data records of one connection written into a chunk's data ``out``.

    Arguments as :func:`mcap_message_records`.  A record: u32 header length 38; the header fields
    ``op=\\x02``, ``conn=<u32>``, ``time=<u32 sec><u32 nsec>`` each after its u32 length (4, 9, 13),
    in that order, as rosbags writes them; u32 data length; the message.  Little-endian.
    """
    for i in range(rows.shape[0]):
        r = rows[i]
        k = r - first_row
        s = np.uint64(size[k])
        pos = np.uint64(record_at[i])
        t = log_ns[r]
        _put_le(out, pos, 38, 4)
        _put_le(out, pos + np.uint64(4), 4, 4)
        for j, c in enumerate((0x6F, 0x70, 0x3D, 0x02)):  # op=\x02
            out[pos + np.uint64(8 + j)] = np.uint8(c)
        _put_le(out, pos + np.uint64(12), 9, 4)
        for j, c in enumerate((0x63, 0x6F, 0x6E, 0x6E, 0x3D)):  # conn=
            out[pos + np.uint64(16 + j)] = np.uint8(c)
        _put_le(out, pos + np.uint64(21), conn_id, 4)
        _put_le(out, pos + np.uint64(25), 13, 4)
        for j, c in enumerate((0x74, 0x69, 0x6D, 0x65, 0x3D)):  # time=
            out[pos + np.uint64(29 + j)] = np.uint8(c)
        _put_le(out, pos + np.uint64(34), t // 1_000_000_000, 4)
        _put_le(out, pos + np.uint64(38), t % 1_000_000_000, 4)
        _put_le(out, pos + np.uint64(42), s, 4)
        pos += np.uint64(46)
        b = np.uint64(begin[k])
        for j in range(s):
            out[pos + j] = payload[b + j]
