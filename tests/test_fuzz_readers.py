"""Property-based fuzzing of every reader with mutated valid files.

Small valid logs are written once by the project's own writers (MCAP, ROS 1 bag, ROS 2 bag, CSV);
hypothesis then flips bits, cuts, inserts, deletes and overwrites whole runs of bytes ("chunk
corruption").  The only outcomes allowed are a :class:`~deftrack_cli.model.Run` whose pose and
wrench streams keep the model's invariants, or a :class:`~deftrack_cli.errors.DeftrackError`.
Anything else (an IndexError, a RuntimeWarning, a hang) is a bug in the reader.

The quick test runs ~200 cases; the slow one (CI) 10,000, derandomised so CI is reproducible.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deftrack_cli.errors import DeftrackError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream

T0 = 1_700_000_000_000_000_000
FORMATS = ("mcap", "ros1bag", "ros2bag", "csv")
QUICK_PER_FORMAT = 50  # 200 cases in the quick test
SLOW_PER_FORMAT = 2_500  # 10,000 cases in the slow test


def seed_run(n: int = 60) -> Run:
    """A tiny run: pose, wrench and a truth stream at 1 kHz (a few kB per format)."""
    rng = np.random.default_rng(11)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Run("memory", "sim", (
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, np.c_[rng.normal(size=(n, 3)), quat],
               POSE_COLUMNS, POSE_UNITS, frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t, rng.normal(size=(n, 6)),
               WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
        Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_STIFFNESS, t[::10],
               np.full((len(t[::10]), 3), 1000.0), ("x", "y", "z"), ("N/m",) * 3, frame_id="base"),
    ), base_frame="base", metadata={"deftrack.kp": "1,1,1"})


@dataclass(frozen=True)
class Seed:
    fmt: str
    path: Path  # the file or the ROS 2 bag folder
    target: str  # name of the file that is mutated ("" for a single file)
    data: bytes  # the valid bytes of the mutated file


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Seed]:
    root = tmp_path_factory.mktemp("fuzz_seeds")
    run = seed_run()
    out: dict[str, Seed] = {}
    for fmt, name in (("mcap", "seed.mcap"), ("ros1bag", "seed.bag"), ("csv", "seed.csv"), ("ros2bag", "seed_bag2")):
        path = write_run(run, root / name)
        if fmt == "ros2bag":
            storage = next(p for p in sorted(path.iterdir()) if p.name != "metadata.yaml")
            out[fmt] = Seed(fmt, path, storage.name, storage.read_bytes())
        else:
            out[fmt] = Seed(fmt, path, "", path.read_bytes())
        read_run(path)  # the seed itself reads
    return out


# A mutation is (kind, position in [0, 1) of the file, argument).
Mutation = tuple[str, float, bytes | int]
mutation = st.one_of(
    st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(0, 7)),
    st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True), st.just(0)),
    st.tuples(st.just("insert"), st.floats(0, 1, exclude_max=True), st.binary(min_size=1, max_size=32)),
    st.tuples(st.just("delete"), st.floats(0, 1, exclude_max=True), st.integers(1, 256)),
    st.tuples(st.just("overwrite"), st.floats(0, 1, exclude_max=True), st.binary(min_size=16, max_size=512)),
    st.tuples(st.just("zero"), st.floats(0, 1, exclude_max=True), st.integers(16, 1024)),
)
mutations = st.lists(mutation, min_size=1, max_size=4)


def mutate(data: bytes, steps: list[Mutation]) -> bytes:
    """Apply the mutations in order; positions are fractions of the current length."""
    buf = bytearray(data)
    for kind, where, arg in steps:
        pos = int(where * len(buf)) if buf else 0
        if kind == "flip" and buf:
            buf[pos] ^= 1 << int(arg)  # type: ignore[arg-type]
        elif kind == "truncate":
            del buf[pos:]
        elif kind == "insert":
            buf[pos:pos] = arg  # type: ignore[assignment]
        elif kind == "delete":
            del buf[pos : pos + int(arg)]  # type: ignore[arg-type]
        elif kind == "overwrite":
            chunk = bytes(arg)  # type: ignore[arg-type]
            buf[pos : pos + len(chunk)] = chunk
        elif kind == "zero":
            end = min(len(buf), pos + int(arg))  # type: ignore[arg-type]
            buf[pos:end] = bytes(end - pos)
    return bytes(buf)


def _materialise(seed: Seed, data: bytes, folder: Path) -> Path:
    """Write the mutated bytes where a reader expects them; returns the path to read."""
    if seed.fmt == "ros2bag":
        bag = folder / seed.path.name
        shutil.copytree(seed.path, bag)
        (bag / seed.target).write_bytes(data)
        return bag
    path = folder / seed.path.name
    path.write_bytes(data)
    return path


def check_outcome(path: Path, options: ReadOptions) -> None:
    """A Run with valid pose/wrench streams, or a user-facing error; anything else propagates."""
    try:
        run = read_run(path, options)
    except DeftrackError as err:
        message = str(err)
        assert message and "\n" not in message, message  # one sentence
        return
    for stream in run.streams:
        assert stream.values.shape[0] == stream.t_ns.shape[0]
    for role in (Role.POSE, Role.WRENCH):
        stream = run.get(role)
        if stream is None or len(stream) == 0:
            continue
        assert (np.diff(stream.t_ns) > 0).all(), f"{role}: stamps not strictly increasing"
        assert np.isfinite(stream.values).all(), f"{role}: non-finite values"
        if role is Role.POSE:
            np.testing.assert_allclose(np.linalg.norm(stream.quaternion_xyzw, axis=1), 1.0, atol=1e-6)


def _fuzz(seed: Seed, steps: list[Mutation], allow_jumps: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="deftrack_fuzz_") as tmp:
        path = _materialise(seed, mutate(seed.data, steps), Path(tmp))
        check_outcome(path, ReadOptions(allow_clock_jumps=allow_jumps))


def _settings(n: int) -> settings:
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("fmt", FORMATS)
def test_fuzz_quick(seeds: dict[str, Seed], fmt: str) -> None:
    @_settings(QUICK_PER_FORMAT)
    @given(steps=mutations, allow_jumps=st.booleans())
    def run(steps: list[Mutation], allow_jumps: bool) -> None:
        _fuzz(seeds[fmt], steps, allow_jumps)

    run()


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_fuzz_10k(seeds: dict[str, Seed], fmt: str) -> None:
    @_settings(SLOW_PER_FORMAT)
    @given(steps=mutations, allow_jumps=st.booleans())
    def run(steps: list[Mutation], allow_jumps: bool) -> None:
        _fuzz(seeds[fmt], steps, allow_jumps)

    run()


def test_mutations_do_what_they_say() -> None:
    data = bytes(range(10))
    assert mutate(data, [("truncate", 0.5, 0)]) == data[:5]
    assert mutate(data, [("flip", 0.0, 0)])[0] == 1
    assert mutate(data, [("insert", 0.2, b"xy")]) == data[:2] + b"xy" + data[2:]
    assert mutate(data, [("delete", 0.2, 3)]) == data[:2] + data[5:]
    assert mutate(data, [("zero", 0.5, 100)]) == data[:5] + bytes(5)


def test_seeds_are_small(seeds: dict[str, Seed]) -> None:
    assert all(len(s.data) < 64_000 for s in seeds.values())
