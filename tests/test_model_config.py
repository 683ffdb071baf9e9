from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from deftrack_cli.config import load_config, to_toml
from deftrack_cli.errors import ConfigError, MissingStreamError
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, Role, Run, Stream, handed_over


def _pose(n: int = 5) -> Stream:
    values = np.zeros((n, 7))
    values[:, 6] = 1.0
    return Stream("/p", "geometry_msgs/msg/PoseStamped", Role.POSE, np.arange(n) * 1000, values,
                  POSE_COLUMNS, POSE_UNITS)


def test_stream_is_immutable_and_copies_input() -> None:
    values = np.zeros((3, 7))
    stream = Stream("/p", "t", Role.POSE, [1, 2, 3], values, POSE_COLUMNS, POSE_UNITS)
    values[0, 0] = 5.0
    assert stream.values[0, 0] == 0.0
    with pytest.raises(ValueError):
        stream.values[0, 0] = 1.0
    assert stream.t_ns.dtype == np.int64


def test_stream_shape_mismatch_is_a_bug() -> None:
    with pytest.raises(ValueError):
        Stream("/p", "t", Role.POSE, [1, 2], np.zeros((3, 7)), POSE_COLUMNS, POSE_UNITS)


def test_run_require_names_the_file() -> None:
    run = Run("/x.mcap", "mcap", (_pose(),))
    assert run.pose.topic == "/p"
    with pytest.raises(MissingStreamError, match=r"/x.mcap: no wrench"):
        _ = run.wrench


def test_run_rejects_two_streams_with_one_role() -> None:
    with pytest.raises(ValueError):
        Run("/x", "mcap", (_pose(), _pose()))


def test_run_pickles_whole_with_read_only_streams() -> None:
    """A run read in a forked child comes back pickled (commands.reading.read_warmed, with the highest protocol
    as forked.beside pickles): every field the same, the streams' arrays read-only again (numba compiles
    another specialisation for writable ones) and not sharing memory with the original."""
    labels = Stream("/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, [1, 2], [[0.0], [1.0]], ("phase",), ("",),
                    labels=("A", "B"), time_source="log", fields=("data",))
    run = Run("/x.mcap", "mcap", (_pose(), labels), "base", "tool", {"kp": "0.05"}, ("a note",))
    back = pickle.loads(pickle.dumps(run, protocol=pickle.HIGHEST_PROTOCOL))
    for f in dataclasses.fields(Run):  # every field, so that one added later is checked too
        theirs, mine = getattr(back, f.name), getattr(run, f.name)
        if f.name == "metadata":
            assert dict(theirs) == dict(mine)
        elif f.name != "streams":
            assert theirs == mine, f.name
    assert dict(back.metadata) == {"kp": "0.05"} and back.notes == ("a note",)
    with pytest.raises(TypeError):
        back.metadata["kp"] = "1"  # type: ignore[index]
    for mine, theirs in zip(run.streams, back.streams, strict=True):
        for f in dataclasses.fields(Stream):
            copy, original = getattr(theirs, f.name), getattr(mine, f.name)
            if isinstance(original, np.ndarray):
                np.testing.assert_array_equal(copy, original)
                assert copy.dtype == original.dtype and not copy.flags.writeable
                assert not np.shares_memory(copy, original)
            else:
                assert copy == original, f.name


def test_config_rejects_unknown_keys(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "c.toml"
    path.write_text("[nonsense]\na = 1\n")
    with pytest.raises(ConfigError, match="unknown configuration key nonsense"):
        load_config(path)


def test_config_toml_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = load_config()
    path = tmp_path / "c.toml"
    path.write_text(to_toml({k: v for k, v in config.items() if k != "preset"}))
    assert load_config(path) == config


def test_stream_keeps_handed_over_columns_and_copies_the_rest() -> None:
    t = np.arange(5, dtype=np.int64)
    values = np.zeros((5, 3))
    copied = Stream("/v", "t", Role.OTHER, t, values, ("x", "y", "z"), ("", "", ""))
    values[0, 0] = 1.0  # the caller's later writes do not reach a stream that copied
    assert copied.values[0, 0] == 0.0 and not copied.values.flags.writeable
    kept = Stream("/v", "t", Role.OTHER, handed_over(t), handed_over(values), ("x", "y", "z"), ("", "", ""))
    assert np.shares_memory(kept.values, values) and np.shares_memory(kept.t_ns, t)
    assert not kept.values.flags.writeable and values.flags.writeable  # a read-only view; the maker's own stays
    other_dtype = Stream("/v", "t", Role.OTHER, handed_over(t.astype(np.int32)), handed_over(values),
                         ("x", "y", "z"), ("", "", ""))
    assert other_dtype.t_ns.dtype == np.int64  # converted (a copy) when not of the stream's dtype
