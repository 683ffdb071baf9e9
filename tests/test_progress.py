"""Progress bars: the reading stage follows the bytes read; an interrupted bar never shows 100 %."""

from __future__ import annotations

from pathlib import Path

import pytest

from deftrack_cli import progress
from deftrack_cli.io import read_run, write_run
from deftrack_cli.progress import Progress, StageBar, bytes_read, listening_to_bytes
from deftrack_cli.synthetic import SyntheticSpec, generate


class _Stderr:
    def __init__(self, capsys: pytest.CaptureFixture[str]) -> None:
        self.capsys, self.text = capsys, ""

    def getvalue(self) -> str:
        self.text += self.capsys.readouterr().err
        return self.text


@pytest.fixture
def stderr(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> _Stderr:
    monkeypatch.setattr(progress.time, "perf_counter", _clock())  # every update is drawn
    return _Stderr(capsys)


def _clock() -> object:
    now = [0.0]

    def tick() -> float:
        now[0] += 1.0
        return now[0]

    return tick


def _percentages(text: str) -> list[float]:
    return [float(part.split("]")[1].split("%")[0]) for part in text.split("\r") if "%" in part]


@pytest.mark.parametrize("fmt", ["mcap", "ros1bag"])
def test_readers_report_the_bytes_they_got_through(tmp_path: Path, fmt: str) -> None:
    suffix = "bag" if fmt == "ros1bag" else fmt
    path = write_run(generate(SyntheticSpec(duration_s=20.0, seed=0)), tmp_path / f"run.{suffix}", fmt)
    seen: list[tuple[int, int]] = []
    with listening_to_bytes(lambda done, total: seen.append((done, total))):
        read_run(path)
    size = path.stat().st_size
    assert len(seen) >= 5 and {total for _, total in seen} == {size}
    done = [d for d, _ in seen]
    assert done == sorted(done) and done[-1] > 0.8 * size


def test_the_reading_stage_advances_with_the_bytes(stderr: _Stderr) -> None:
    with StageBar("estimate", {"read": 5.0, "observer": 5.0}, enabled=True) as bar:
        with bar.reading():
            for done in range(0, 101, 25):
                bytes_read(done, 100)
        bar.stage("observer")
    shown = _percentages(stderr.getvalue())
    # reading is half the bar, the scan of the file its first SCAN_SHARE
    assert shown[:6] == pytest.approx([0.0, 0.0, *(50.0 * progress.SCAN_SHARE * f for f in (0.25, 0.5, 0.75, 1.0))])
    assert shown[-1] == 100.0
    bytes_read(50, 100)  # nobody listens any more: nothing drawn, nothing raised
    assert _percentages(stderr.getvalue())[-1] == 100.0


def test_an_interrupted_bar_stays_where_it_stopped(stderr: _Stderr) -> None:
    with pytest.raises(KeyboardInterrupt), StageBar("view", {"read": 1.0, "show": 1.0}, enabled=True) as bar:
        bar.stage("show")
        raise KeyboardInterrupt
    text = stderr.getvalue()
    assert "100.0%" not in text and "(stopped)" in text and text.endswith("\n")
    shown = _percentages(text)
    assert shown[-1] == 50.0


def test_a_plain_bar_closes_at_100_only_when_finished(stderr: _Stderr) -> None:
    bar = Progress("simulate", 10.0, enabled=True)
    bar.update(3.0)
    bar.close(finished=False)
    assert _percentages(stderr.getvalue())[-1] == 30.0
    bar.close()  # already closed: nothing more
    assert _percentages(stderr.getvalue())[-1] == 30.0
    with Progress("simulate", 10.0, enabled=True) as done:
        done.update(3.0)
    assert _percentages(stderr.getvalue())[-1] == 100.0


def test_a_disabled_bar_does_not_listen() -> None:
    with StageBar("estimate", {"read": 1.0}, enabled=False) as bar, bar.reading():
        assert progress._byte_listener is None


def test_decoding_advances_the_second_part_of_the_reading_stage(stderr: _Stderr) -> None:
    from deftrack_cli.progress import SCAN_SHARE, decoding_topic, decoding_within

    with StageBar("estimate", {"read": 1.0, "observer": 1.0}, enabled=True) as bar, bar.reading():
        bytes_read(100, 100)  # the file is scanned
        decoding_topic(0, 600, 1000)  # a slow topic of 600 of the 1000 messages
        decoding_within(300, 600)
        decoding_topic(600, 400, 1000)
    shown = _percentages(stderr.getvalue())
    scanned = 50.0 * SCAN_SHARE
    assert shown[1:5] == pytest.approx([scanned, scanned, scanned + 50.0 * (1 - SCAN_SHARE) * 0.3,
                                        scanned + 50.0 * (1 - SCAN_SHARE) * 0.6]), shown


def test_slow_decoding_reports_its_blocks(tmp_path: Path) -> None:
    from deftrack_cli.io.fast.codec import encode_fixed
    from deftrack_cli.io.ros_objects import _DESERIALIZE_BLOCK, deserialize_all
    from deftrack_cli.progress import decoding_topic

    n = 2 * _DESERIALIZE_BLOCK + 10
    import numpy as np

    raws = encode_fixed("geometry_msgs/msg/Vector3Stamped", "cdr", np.arange(n, dtype=np.int64),
                        np.zeros((n, 3)))
    seen: list[tuple[int, int]] = []
    with listening_to_bytes(lambda _d, _t: None, lambda done, total: seen.append((done, total))):
        decoding_topic(0, n, n)
        assert len(deserialize_all(raws, "geometry_msgs/msg/Vector3Stamped", "cdr")) == n
    assert [done for done, _ in seen] == [0, _DESERIALIZE_BLOCK, 2 * _DESERIALIZE_BLOCK, n]
