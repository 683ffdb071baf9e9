"""The fast writers against the per-message paths they replaced, byte for byte.

JointState from a template against rosbags' serialiser, String from a table of the labels against
one message at a time, the fixed layouts against rosbags objects, batches (Packed, Templated)
against lists of bytes in the MCAP chunk writer, the stored schemas against rosbags'
generate_msgdef, whole MCAP / ROS 1 bag / ROS 2 bag files written with the fast and the
per-message encoders, the ROS 1 bag against rosbags' Writer (any sizes, times and chunking) and the
ROS 2 bag's chunked messages against rosbags' Writer.write one message at a time.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deftrack_cli.io import ros_messages, ros_objects
from deftrack_cli.io.fast import batches, codec
from deftrack_cli.io.fast.batches import Packed, Templated
from deftrack_cli.io.fast.chunk_writer import ChannelMessages, write_chunked
from deftrack_cli.io.mcap_writer import write_mcap
from deftrack_cli.io.ros_messages import (
    JOINT_STATE,
    encode_joint_states,
    encode_joint_states_reference,
    encode_labels,
    encode_run,
    encode_strings,
)
from deftrack_cli.io.ros_objects import typestore
from deftrack_cli.io.rosbag1_writer import write_rosbag1
from deftrack_cli.io.rosbag2_writer import write_rosbag2
from deftrack_cli.model import Role, Run, Stream

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)

ENCODINGS = ["cdr", "ros1"]
NO_SURROGATES: tuple[Literal["Cs"]] = ("Cs",)
texts = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=NO_SURROGATES), max_size=6)
stamps = st.integers(min_value=0, max_value=2**31 * 10**9 - 1)
FIELDS = ("position", "velocity", "effort")


def joint_stream(names: list[str], fields: list[list[str]], t_ns: list[int], values: np.ndarray[Any, Any],
                 order: list[int], frame: str = "") -> Stream:
    columns = [f"{name}/{fld}" for name, flds in zip(names, fields, strict=True) for fld in flds]
    columns = [columns[i] for i in order]
    units = ("",) * len(columns)
    return Stream("/robot/joint_states", JOINT_STATE, Role.JOINT_STATES, np.array(t_ns, np.int64),
                  values.reshape(len(t_ns), len(columns)), tuple(columns), units, frame_id=frame)


@st.composite
def joint_streams(draw: st.DrawFn) -> tuple[Stream, str]:
    names = draw(st.lists(texts, max_size=3, unique=True))
    # per joint a subset of the fields: a field missing for one joint is left out of every message
    fields = [draw(st.lists(st.sampled_from(FIELDS), unique=True, max_size=3)) for _ in names]
    n_cols = sum(len(f) for f in fields)
    t_ns = draw(st.lists(stamps, max_size=5))
    floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
    values = np.array(draw(st.lists(floats, min_size=len(t_ns) * n_cols, max_size=len(t_ns) * n_cols)),
                      np.float64)
    order = draw(st.permutations(list(range(n_cols))))
    return joint_stream(names, fields, t_ns, values, order), draw(texts)


@pytest.mark.parametrize("encoding", ENCODINGS)
@settings(max_examples=60, deadline=None)
@given(case=joint_streams())
def test_joint_states_from_a_template_are_rosbags_messages(encoding: str, case: tuple[Stream, str]) -> None:
    stream, frame = case
    fast = encode_joint_states(stream, frame, encoding)  # type: ignore[arg-type]
    assert list(fast) == encode_joint_states_reference(stream, frame, encoding)  # type: ignore[arg-type]
    assert len(fast) == len(stream)


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_joint_states_of_the_simulator_layout_are_rosbags_messages(encoding: str) -> None:
    """Seven joints, all three fields, NaN payloads and the ROS 1 seq of many messages."""
    rng = np.random.default_rng(0)
    n, names = 300, [f"panda_joint{k}" for k in range(1, 8)]
    values = rng.normal(size=(n, 21))
    values[5, 3] = np.frombuffer(np.uint64(0x7FF8_0000_DEAD_BEEF).tobytes(), np.float64)[0]  # a NaN payload
    t_ns = (1_700_000_000 * 10**9 + np.arange(n) * 10_000_000).tolist()
    stream = joint_stream(names, [list(FIELDS)] * 7, t_ns, values, list(range(21)))
    fast = encode_joint_states(stream, "world", encoding)  # type: ignore[arg-type]
    assert fast.width is not None
    assert fast.to_list() == encode_joint_states_reference(stream, "world", encoding)  # type: ignore[arg-type]


@pytest.mark.parametrize("encoding", ENCODINGS)
@settings(max_examples=60, deadline=None)
@given(labels=st.lists(texts, min_size=1, max_size=4, unique=True), data=st.data())
def test_strings_from_a_table_are_the_messages_one_by_one(encoding: str, labels: list[str],
                                                          data: st.DataObject) -> None:
    codes = data.draw(st.lists(st.integers(0, len(labels) - 1), max_size=20))
    stream = Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE,
                    np.arange(len(codes), dtype=np.int64), np.array(codes, float).reshape(-1, 1), ("label",), ("",),
                    labels=tuple(labels))
    fast = encode_labels(stream, encoding)  # type: ignore[arg-type]
    assert isinstance(fast, Packed)
    assert list(fast) == encode_strings([stream.label_at(i) for i in range(len(stream))], encoding)  # type: ignore[arg-type]


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("code", [-1.0, -4.0, 1.5, 2.0, np.nan])
def test_strings_with_codes_outside_the_labels_behave_as_label_at(encoding: str, code: float) -> None:
    """Negative codes wrap, others raise, as ``label_at`` does (the per-message path is kept for them)."""
    stream = Stream("/operator/event", "std_msgs/msg/String", Role.OTHER, np.arange(3, dtype=np.int64),
                    np.array([[0.0], [code], [1.0]]), ("label",), ("",), labels=("start", "stop"))
    try:
        expected = encode_strings([stream.label_at(i) for i in range(3)], encoding)  # type: ignore[arg-type]
    except (IndexError, ValueError) as err:
        with pytest.raises(type(err)):
            encode_labels(stream, encoding)  # type: ignore[arg-type]
        return
    assert list(encode_labels(stream, encoding)) == expected  # type: ignore[arg-type]


def _rosbags_fixed(msg_type: str, encoding: str, t_ns: Any, values: Any, frame_id: str = "") -> list[bytes]:
    """Fixed-layout messages built as rosbags objects and serialised one by one (the reference)."""
    store = typestore(encoding)  # type: ignore[arg-type]
    types = store.types
    out = []
    for i, (t, row) in enumerate(zip(np.asarray(t_ns).tolist(), np.asarray(values).tolist(), strict=True)):
        stamp = types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        header = types["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=frame_id) if encoding == "ros1" else \
            types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
        vec, point = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Point"]
        msg: Any
        if len(row) == 7:
            msg = types["geometry_msgs/msg/Pose"](position=point(*row[:3]),
                                                  orientation=types["geometry_msgs/msg/Quaternion"](*row[3:7]))
        elif len(row) == 6:
            msg = types["geometry_msgs/msg/Wrench"](force=vec(*row[:3]), torque=vec(*row[3:6]))
        elif len(row) == 3:
            msg = vec(*row)
        else:
            msg = types[msg_type](data=row[0])
        if msg_type.endswith("Stamped"):
            field = {"geometry_msgs/msg/PoseStamped": "pose", "geometry_msgs/msg/WrenchStamped": "wrench",
                     "geometry_msgs/msg/Vector3Stamped": "vector"}[msg_type]
            msg = types[msg_type](header=header, **{field: msg})
        out.append(ros_objects.serialize(msg, msg_type, encoding))  # type: ignore[arg-type]
    return out


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("msg_type", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped",
                                      "geometry_msgs/msg/Vector3Stamped", "geometry_msgs/msg/Pose",
                                      "geometry_msgs/msg/Wrench", "std_msgs/msg/Float64"])
@settings(max_examples=20, deadline=None)
@given(t_ns=st.lists(stamps, max_size=6), frame=texts, data=st.data())
def test_fixed_layouts_are_rosbags_messages(encoding: str, msg_type: str, t_ns: list[int], frame: str,
                                            data: st.DataObject) -> None:
    k = codec.LAYOUTS[msg_type].n_doubles
    values = np.array(data.draw(st.lists(st.floats(width=64), min_size=k * len(t_ns), max_size=k * len(t_ns))),
                      np.float64).reshape(len(t_ns), k)
    t = np.array(t_ns, np.int64)
    packed = codec.encode_fixed_batch(msg_type, encoding, t, values, frame)  # type: ignore[arg-type]
    assert list(packed) == _rosbags_fixed(msg_type, encoding, t, values, frame)
    assert codec.encode_fixed(msg_type, encoding, t, values, frame) == list(packed)  # type: ignore[arg-type]


def test_packed_batches_index_like_lists() -> None:
    raws = [b"ab", b"", b"cde"]
    for packed in (Packed.from_bytes(raws), Packed.from_bytes([b"xy", b"zw"])):
        as_list = packed.to_list()
        assert list(packed) == as_list == [packed[i] for i in range(len(packed))]
        assert packed[-1] == as_list[-1]
        with pytest.raises(IndexError):
            packed[len(packed)]
        with pytest.raises(IndexError):
            packed[-len(packed) - 1]
        assert batches.as_pieces(packed) == [packed]
    assert Packed.from_bytes(raws).to_list() == raws


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_templated_batches_index_like_lists_and_decode(encoding: str) -> None:
    t = np.array([0, 1_500_000_001, 2**31 * 10**9 - 1], np.int64)
    values = np.arange(21, dtype=float).reshape(3, 7)
    batch = codec.encode_fixed_batch("geometry_msgs/msg/PoseStamped", encoding, t, values, "base")  # type: ignore[arg-type]
    assert isinstance(batch, Templated) and len(batch) == 3
    as_list = batch.to_list()
    assert list(batch) == as_list == [batch[i] for i in range(3)] and batch[-1] == as_list[2]
    assert {len(m) for m in as_list} == {batch.width}
    with pytest.raises(IndexError):
        batch[3]
    decoded = codec.decode_fixed(batch, "geometry_msgs/msg/PoseStamped", encoding)  # type: ignore[arg-type]
    np.testing.assert_array_equal(decoded.stamp_ns, t)
    np.testing.assert_array_equal(decoded.values, values)
    with pytest.raises(ValueError, match="values of shape"):
        codec.encode_fixed_batch("geometry_msgs/msg/PoseStamped", encoding, t, values[:, :6])  # type: ignore[arg-type]


def _sim_like_run(n: int = 3000) -> Run:
    from test_ros_roundtrip import full_run

    return full_run(n)


@pytest.mark.parametrize("chunk_size", [300, 20_000, 1 << 30])
def test_chunk_writer_takes_batches_and_lists_alike(chunk_size: int) -> None:
    """Packed batches and lists of bytes give the same file, in one chunk (no worker thread) or many."""
    from test_mcap_chunks import reference_mcap

    run = _sim_like_run(400)
    topics = encode_run(run, "cdr")
    assert {type(t.raws) for t in topics} == {Packed, Templated}  # strings packed, the others templated
    store = typestore("cdr")

    def chunked(as_lists: bool) -> bytes:
        channels = [ChannelMessages(t.topic, "cdr", t.msg_type, "ros2msg",
                                    store.generate_msgdef(t.msg_type, ros_version=2)[0].encode("utf-8"), t.t_ns,
                                    t.messages() if as_lists else t.raws) for t in topics]
        handle = io.BytesIO()
        write_chunked(handle, channels, [("deftrack", {"a": "b"})], profile="ros2", library="deftrack",
                      chunk_size=chunk_size)
        return handle.getvalue()

    data = chunked(False)
    assert data == chunked(True) == reference_mcap(topics, {"a": "b"}, chunk_size)


def _files(path: Path) -> dict[str, bytes]:
    if path.is_dir():
        return {p.name: p.read_bytes() for p in sorted(path.iterdir())}
    return {path.name: path.read_bytes()}


def _write_all(run: Run, folder: Path) -> dict[str, dict[str, bytes]]:
    folder.mkdir()
    write_mcap(run, folder / "run.mcap")
    write_rosbag1(run, folder / "run.bag")
    write_rosbag2(run, folder / "run_ros2")
    return {name: _files(folder / name) for name in ("run.mcap", "run.bag", "run_ros2")}


def test_written_files_are_those_of_the_per_message_encoders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = _sim_like_run(1500)
    fast = _write_all(run, tmp_path / "fast")
    with monkeypatch.context() as patch:
        patch.setattr(ros_messages, "encode_joint_states", encode_joint_states_reference)
        patch.setattr(ros_messages, "encode_labels", lambda stream, encoding: encode_strings(
            [stream.label_at(i) for i in range(len(stream))], encoding))
        patch.setattr(codec, "encode_fixed_batch", _rosbags_fixed)
        assert all(isinstance(t.raws, list) for t in encode_run(run, "cdr"))
        slow = _write_all(run, tmp_path / "slow")
    assert fast.keys() == slow.keys()
    for name in fast:
        assert fast[name] == slow[name], name


@pytest.mark.parametrize("msg_type", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped",
                                      "geometry_msgs/msg/Vector3Stamped", "sensor_msgs/msg/JointState",
                                      "std_msgs/msg/String", "std_msgs/msg/Float64", "nav_msgs/msg/Odometry"])
def test_schemas_are_those_rosbags_generates(msg_type: str) -> None:
    expected = typestore("cdr").generate_msgdef(msg_type, ros_version=2)[0].encode("utf-8")
    assert ros_messages.ros2_schema(msg_type) == expected


def test_written_types_have_stored_schemas() -> None:
    """Every type encode_run writes has its schema stored (the MCAP writer loads no typestore)."""
    run = _sim_like_run(20)
    assert {t.msg_type for t in encode_run(run, "cdr")} <= set(ros_messages._SCHEMAS)


def _rosbags_bag1(path: Path, topics: list[ros_messages.OutTopic], chunk_threshold: int) -> bytes:
    """The ROS 1 bag rosbags' Writer writes for the same topics, message by message (what write_rosbag1 did)."""
    from rosbags.rosbag1 import Writer

    store = typestore("ros1")
    writer = Writer(path)
    writer.chunk_threshold = chunk_threshold
    writer.open()
    conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
    raws = [t.messages() for t in topics]
    for which, index in ros_messages.merged_order(topics):
        writer.write(conns[which], int(topics[which].t_ns[index]), raws[which][index])
    writer.close()
    return path.read_bytes()


def _fast_bag1(topics: list[ros_messages.OutTopic], chunk_threshold: int) -> bytes:
    from deftrack_cli.io.rosbag1_writer import write_bag1_chunked

    store = typestore("ros1")
    handle = io.BytesIO()
    write_bag1_chunked(handle, topics, [store.generate_msgdef(t.msg_type) for t in topics], chunk_threshold)
    return handle.getvalue()


@pytest.mark.parametrize("n", [3, 300, 6000])
def test_rosbag1_file_is_the_one_rosbags_writes(tmp_path: Path, n: int) -> None:
    run = _sim_like_run(n)
    write_rosbag1(run, tmp_path / "fast.bag")
    topics = encode_run(run, "ros1")
    meta = ros_messages.output_metadata(run)
    text = __import__("json").dumps(meta, sort_keys=True)
    topics.append(ros_messages.OutTopic(ros_messages.METADATA_TOPIC, ros_messages.STRING,
                                        np.array([run.start_ns], np.int64), encode_strings([text], "ros1")))
    assert (tmp_path / "fast.bag").read_bytes() == _rosbags_bag1(tmp_path / "ref.bag", topics, 1 << 20)


@pytest.mark.parametrize("chunk_threshold", [1, 700, 50_000])
def test_rosbag1_of_every_written_type_and_chunking_is_rosbags(tmp_path: Path, chunk_threshold: int) -> None:
    topics = encode_run(_sim_like_run(300), "ros1")
    assert _fast_bag1(topics, chunk_threshold) == _rosbags_bag1(tmp_path / "ref.bag", topics, chunk_threshold)


def test_rosbag1_without_messages_or_topics_is_rosbags(tmp_path: Path) -> None:
    topics = [ros_messages.OutTopic(t.topic, t.msg_type, t.t_ns[:0], []) for t in encode_run(_sim_like_run(5), "ros1")]
    assert _fast_bag1(topics, 1 << 20) == _rosbags_bag1(tmp_path / "empty.bag", topics, 1 << 20)
    assert _fast_bag1([], 1 << 20) == _rosbags_bag1(tmp_path / "none.bag", [], 1 << 20)


@settings(max_examples=30, deadline=None)
@given(sizes=st.lists(st.lists(st.integers(0, 300), max_size=25), min_size=1, max_size=4),
       chunk_threshold=st.integers(1, 3000), seed=st.integers(0, 1000))
def test_rosbag1_of_any_sizes_times_and_chunking_is_rosbags(tmp_path_factory: pytest.TempPathFactory,
                                                            sizes: list[list[int]], chunk_threshold: int,
                                                            seed: int) -> None:
    """Messages of any length, interleaved times with ties, chunks closed at any message."""
    rng = np.random.default_rng(seed)
    topics = []
    for c, lengths in enumerate(sizes):
        t = np.sort(rng.integers(0, 50, len(lengths))).astype(np.int64) * 1000 + 10**18
        topics.append(ros_messages.OutTopic(f"/t{c}", "std_msgs/msg/String" if c % 2 else
                                            "geometry_msgs/msg/Vector3Stamped", t, [rng.bytes(n) for n in lengths]))
    path = tmp_path_factory.mktemp("bag") / "ref.bag"
    assert _fast_bag1(topics, chunk_threshold) == _rosbags_bag1(path, topics, chunk_threshold)


def _empty_run() -> Run:
    from dataclasses import replace

    run = _sim_like_run(5)
    return replace(run, streams=tuple(replace(s, t_ns=s.t_ns[:0], values=s.values[:0]) for s in run.streams))


@pytest.mark.parametrize("n", [3, 300, 6000, 0])
def test_rosbag2_chunks_are_the_bag_of_per_message_writes(tmp_path: Path, n: int) -> None:
    """The messages written a chunk at a time into rosbags' MCAP storage: the bag its Writer.write gives."""
    run = _sim_like_run(n) if n else _empty_run()
    (tmp_path / "fast").mkdir()
    (tmp_path / "slow").mkdir()
    write_rosbag2(run, tmp_path / "fast" / "bag")
    write_rosbag2(run, tmp_path / "slow" / "bag", per_message=True)
    fast, slow = _files(tmp_path / "fast" / "bag"), _files(tmp_path / "slow" / "bag")
    assert list(fast) == list(slow) == ["bag.mcap", "metadata.yaml"]
    for name in fast:
        assert fast[name] == slow[name], name


def test_rosbag2_takes_the_per_message_path_for_another_storage(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from deftrack_cli.io import rosbag2_writer

    writer = Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.SQLITE3)
    writer.open()
    try:
        topics = encode_run(_sim_like_run(3), "cdr")
        conns = [writer.add_connection(t.topic, t.msg_type, typestore=typestore("cdr")) for t in topics]
        assert not rosbag2_writer._write_chunks(writer, conns, topics)
    finally:
        writer.close()
