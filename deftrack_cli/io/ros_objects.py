"""ROS messages as rosbags objects: the typestore of the standard types and per-message (de)serialisation.

This is the reference path: one rosbags object per message.  The readers take it for what the
column-wise decoders of :mod:`deftrack_cli.io.fast` do not decode (big-endian CDR, joint names that
change, unusual layouts, ``ros_messages._SLOW`` in the tests), and the tests compare every fast path
with it.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

from deftrack_cli.io.fast.batches import Encoding
from deftrack_cli.progress import decoding_within


@functools.cache
def typestore(encoding: Encoding) -> Any:
    """rosbags typestore with the standard message types (layouts stable across distros)."""
    from rosbags.typesys import Stores, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    if encoding == "cdr":
        return ros2
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    # Noetic's store lacks tf2_msgs; its layout is the same array of TransformStamped as in ROS 2.
    missing = {k: v for k, v in ros2.fielddefs.items() if k.startswith("tf2_msgs/") and k not in ros1.fielddefs}
    if missing:
        ros1.register(missing)
    return ros1


def deserialize_all(raws: Sequence[bytes | memoryview], msg_type: str, encoding: Encoding) -> list[Any]:
    """Deserialize with rosbags' typestore (one object per message, the slow part of reading such a
    topic: the progress bar hears of every block of them)."""
    store = typestore(encoding)
    func = store.deserialize_cdr if encoding == "cdr" else store.deserialize_ros1
    out: list[Any] = []
    for start in range(0, len(raws), _DESERIALIZE_BLOCK):
        out += [func(raw, msg_type) for raw in raws[start:start + _DESERIALIZE_BLOCK]]
        decoding_within(len(out), len(raws))
    return out


_DESERIALIZE_BLOCK = 20_000


def serialize(obj: Any, msg_type: str, encoding: Encoding) -> bytes:
    store = typestore(encoding)
    func = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
    return bytes(func(obj, msg_type))
