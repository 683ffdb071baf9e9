"""A corrupted MCAP chunk is never read back as data: its CRC fails and the loss is said."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.io import read_run, write_run
from deftrack_cli.synthetic import SyntheticSpec, generate

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)


def _chunk_offsets(data: bytes) -> list[int]:
    offsets, pos = [], 8
    while pos < len(data) - 9:
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            offsets.append(pos)
        if op == 0x0F or (length == 0 and op == 0):  # footer / padding
            break
        pos += 9 + length
    return offsets


def test_corrupted_chunk_bytes_fail_the_crc_and_are_reported(tmp_path: Path) -> None:
    good = write_run(generate(SyntheticSpec(duration_s=20.0, seed=3)), tmp_path / "good.mcap")
    data = bytearray(good.read_bytes())
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) >= 3
    target = chunks[len(chunks) // 2] + 9 + 40 + 5000  # inside the compressed records of a middle chunk
    data[target:target + 256] = np.random.default_rng(0).bytes(256)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    run = read_run(bad)
    reference = read_run(good)
    # zstd notices some corruptions itself; the others decompress and are caught by the chunk CRC
    assert any(("CRC" in note or "corrupt" in note) and "lost" in note for note in run.notes), run.notes
    # the bad chunk is skipped and the chunks after it read: the true data less one chunk, never altered values
    n = len(run.pose)
    assert 0 < n < len(reference.pose)
    index = np.searchsorted(reference.pose.t_ns, run.pose.t_ns)
    assert (reference.pose.t_ns[index] == run.pose.t_ns).all()
    assert (reference.pose.values[index] == run.pose.values).all()
    assert run.pose.t_ns[-1] == reference.pose.t_ns[-1]


def test_header_only_files_say_so(tmp_path: Path) -> None:
    import pytest

    from deftrack_cli.errors import LogError

    for name, head in (("h.mcap", b"\x89MCAP0\r\n"), ("h.bag", b"#ROSBAG V2.0\n")):
        path = tmp_path / name
        path.write_bytes(head)
        with pytest.raises(LogError, match=r"ends after its .*header; no message was recorded"):
            read_run(path)
