"""Byte-level codecs: our fast encoders/decoders agree with rosbags' serializers for any frame id."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deftrack_cli.io.fast.codec import LAYOUTS, decode_fixed, encode_fixed
from deftrack_cli.io.ros_objects import typestore

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)

FIXED_TYPES = ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Vector3Stamped",
               "geometry_msgs/msg/Pose", "geometry_msgs/msg/Wrench", "std_msgs/msg/Float64"]
frames = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
stamps = st.lists(st.integers(min_value=0, max_value=2**31 * 10**9 - 1), min_size=1, max_size=8)


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@pytest.mark.parametrize("msg_type", FIXED_TYPES)
@settings(max_examples=30, deadline=None)
@given(t_ns=stamps, frame=frames, data=st.data())
def test_encode_matches_rosbags_and_decodes_back(encoding: str, msg_type: str, t_ns: list[int], frame: str,
                                                 data: st.DataObject) -> None:
    k = LAYOUTS[msg_type].n_doubles
    values = np.array(data.draw(st.lists(st.lists(st.floats(allow_nan=False, width=64), min_size=k, max_size=k),
                                         min_size=len(t_ns), max_size=len(t_ns))))
    t = np.array(t_ns, dtype=np.int64)
    raws = encode_fixed(msg_type, encoding, t, values, frame)  # type: ignore[arg-type]
    store = typestore(encoding)  # type: ignore[arg-type]
    deserialize = store.deserialize_cdr if encoding == "cdr" else store.deserialize_ros1
    first = deserialize(raws[0], msg_type)
    if LAYOUTS[msg_type].has_header:
        assert first.header.frame_id == frame
        assert first.header.stamp.sec * 10**9 + first.header.stamp.nanosec == t_ns[0]
    decoded = decode_fixed(raws, msg_type, encoding)  # type: ignore[arg-type]
    np.testing.assert_array_equal(decoded.values, values)
    if LAYOUTS[msg_type].has_header:
        np.testing.assert_array_equal(decoded.stamp_ns, t)
        assert decoded.frame_id == frame


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@settings(max_examples=30, deadline=None)
@given(frames_=st.lists(frames, min_size=2, max_size=6))
def test_decode_with_changing_frame_ids(encoding: str, frames_: list[str]) -> None:
    """Messages of different lengths (frame ids change) take the per-message path with the same result."""
    store = typestore(encoding)  # type: ignore[arg-type]
    types = store.types
    serialize = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
    raws = []
    for i, frame in enumerate(frames_):
        stamp = types["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=i)
        header = (types["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=frame) if encoding == "ros1"
                  else types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))
        vec = types["geometry_msgs/msg/Vector3"]
        wrench = types["geometry_msgs/msg/Wrench"](force=vec(x=i, y=2.0, z=3.0), torque=vec(x=4.0, y=5.0, z=-i))
        msg = types["geometry_msgs/msg/WrenchStamped"](header=header, wrench=wrench)
        raws.append(bytes(serialize(msg, "geometry_msgs/msg/WrenchStamped")))
    decoded = decode_fixed(raws, "geometry_msgs/msg/WrenchStamped", encoding)  # type: ignore[arg-type]
    n = len(frames_)
    np.testing.assert_array_equal(decoded.values[:, 0], np.arange(n))
    np.testing.assert_array_equal(decoded.values[:, 5], -np.arange(n))
    np.testing.assert_array_equal(decoded.stamp_ns, (100 + np.arange(n)) * 10**9 + np.arange(n))
    assert decoded.frame_id == frames_[0]
    assert decoded.frame_ids_vary == (len(set(frames_)) > 1)


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@settings(max_examples=30, deadline=None)
@given(names=st.lists(frames, min_size=0, max_size=4, unique=True), frame=frames,
       with_velocity=st.booleans(), n=st.integers(1, 5))
def test_joint_state_fast_path_matches_rosbags(encoding: str, names: list[str], frame: str, with_velocity: bool,
                                               n: int) -> None:
    from deftrack_cli.io.fast.codec import decode_joint_states_fixed
    from deftrack_cli.io.ros_messages import JOINT_STATE, _joint_states_from_arrays, decode_objects
    from deftrack_cli.io.ros_objects import deserialize_all

    store = typestore(encoding)  # type: ignore[arg-type]
    types = store.types
    serialize = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
    raws = []
    for i in range(n):
        stamp = types["builtin_interfaces/msg/Time"](sec=50 + i, nanosec=7)
        header = (types["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=frame) if encoding == "ros1"
                  else types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))
        j = len(names)
        msg = types[JOINT_STATE](header=header, name=names, position=np.arange(j, dtype=float) + i,
                                 velocity=-np.arange(j, dtype=float) if with_velocity else np.zeros(0),
                                 effort=np.zeros(0))
        raws.append(bytes(serialize(msg, JOINT_STATE)))
    fast = decode_joint_states_fixed(raws, encoding)  # type: ignore[arg-type]
    assert fast is not None
    got = _joint_states_from_arrays(fast)
    want = decode_objects(JOINT_STATE, deserialize_all(raws, JOINT_STATE, encoding))  # type: ignore[arg-type]
    assert got.columns == want.columns and got.units == want.units and got.frame_id == want.frame_id
    np.testing.assert_array_equal(got.values, want.values)
    np.testing.assert_array_equal(got.stamp_ns, want.stamp_ns)


@pytest.mark.parametrize("msg_type", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/Wrench"])
def test_big_endian_cdr_is_left_to_rosbags_with_the_same_columns(msg_type: str) -> None:
    """The column-wise decoder declines big-endian CDR (None) and the reader decodes rosbags' objects
    instead: the same stamps, values and frame as the little-endian messages give."""
    from deftrack_cli.io.ros_messages import TopicData, decode_topic

    k = LAYOUTS[msg_type].n_doubles
    t = np.array([1_700_000_000_000_000_000 + i * 1_000_000 for i in range(5)], dtype=np.int64)
    values = np.arange(5.0 * k).reshape(5, k) - 3.5
    little = encode_fixed(msg_type, "cdr", t, values, "base")
    store = typestore("cdr")
    big = [bytes(store.serialize_cdr(store.deserialize_cdr(raw, msg_type), msg_type, little_endian=False))
           for raw in little]
    assert big[0][:2] == b"\x00\x00" and decode_fixed(big, msg_type, "cdr") is None
    decoded = [decode_topic(TopicData("/t", msg_type, log_ns=list(t), raws=raws, encoding="cdr"))
               for raws in (little, big)]
    assert not isinstance(decoded[0], dict) and not isinstance(decoded[1], dict)
    np.testing.assert_array_equal(decoded[1].values, decoded[0].values)
    np.testing.assert_array_equal(decoded[1].stamp_ns, decoded[0].stamp_ns)
    assert (decoded[1].frame_id, decoded[1].has_header, decoded[1].columns) == \
        (decoded[0].frame_id, decoded[0].has_header, decoded[0].columns)


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@settings(max_examples=40, deadline=None)
@given(texts=st.lists(frames, min_size=1, max_size=6))
def test_strings_fast_path_matches_rosbags(encoding: str, texts: list[str]) -> None:
    from deftrack_cli.io.fast.codec import decode_strings

    store = typestore(encoding)  # type: ignore[arg-type]
    serialize = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
    deserialize = store.deserialize_cdr if encoding == "cdr" else store.deserialize_ros1
    string = store.types["std_msgs/msg/String"]
    raws = [bytes(serialize(string(data=text), "std_msgs/msg/String")) for text in texts]
    assert decode_strings(raws, encoding) == [deserialize(raw, "std_msgs/msg/String").data  # type: ignore[arg-type]
                                              for raw in raws] == texts


@pytest.mark.parametrize(("encoding", "raw"), [
    ("cdr", b"\x00\x00\x00\x00\x00\x00\x00\x02A\x00"),      # big-endian CDR
    ("cdr", b"\x00\x01\x00\x00\x05\x00\x00\x00AB\x00"),     # shorter than its length says
    ("cdr", b"\x00\x01\x00\x00\x02\x00\x00\x00AB"),         # no closing NUL
    ("cdr", b"\x00\x01\x00\x00\x02\x00\x00\x00A\x00junk"),  # bytes after the string
    ("ros1", b"\x03\x00\x00\x00AB"),                         # shorter than its length says
    ("ros1", b"\x02\x00\x00\x00\xff\xfe"),                   # not UTF-8
])
def test_strings_fast_path_leaves_odd_messages_to_rosbags(encoding: str, raw: bytes) -> None:
    from deftrack_cli.io.fast.codec import decode_strings

    assert decode_strings([encode_one(encoding), raw], encoding) is None  # type: ignore[arg-type]


def encode_one(encoding: str) -> bytes:
    from deftrack_cli.io.fast.codec import encode_string

    return encode_string("B", encoding)  # type: ignore[arg-type]
