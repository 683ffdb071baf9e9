"""``deftrack segment`` as a library call: read a log, estimate, segment it (:func:`deftrack_cli.segment.segment_run`),
write the intervals atomically and render the table."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from deftrack_cli.errors import DataError, OutputError
from deftrack_cli.io.base import LogPath, ReadOptions
from deftrack_cli.segment import OUT_COLUMNS, SegmentResult, render_table, segment_run, segments_json
from deftrack_cli.viz.sinks import ResultSinks, sink_session

OUT_SUFFIXES = (".csv", ".json")
STDOUT = "-"  # --out - prints the intervals as JSON (the text table then goes to stderr)


def check_output(path: Path | None, force: bool) -> None:
    if path is None:
        return
    if path.suffix.lower() not in OUT_SUFFIXES:
        raise OutputError(f"{path}: unsupported output extension {path.suffix!r}; use .csv or .json")
    if path.exists() and not force:
        raise OutputError(f"{path}: already exists; pass --force to overwrite it")


def write_segments(result: SegmentResult, path: Path, *, force: bool = False) -> None:
    """Write the intervals as CSV (one row per interval) or JSON (intervals, notes, truth agreement)."""
    from deftrack_cli.io.atomic import atomic_output

    check_output(path, force)
    with atomic_output(path, force=force) as tmp:
        if path.suffix.lower() == ".json":
            tmp.write_text(segments_json(result) + "\n", encoding="utf-8")
        else:
            import pandas as pd

            pd.DataFrame(list(result.rows), columns=list(OUT_COLUMNS)).to_csv(tmp, index=False)


def segment_log(log: LogPath, options: Any = None, *, config_path: str | Path | None = None,
                preset: str | None = None, out: str | Path | None = None, force: bool = False,
                with_estimate: bool = True, warn: Callable[[str], None] | None = None,
                sinks: ResultSinks | None = None, progress: bool | None = None,
                overrides: Mapping[str, Any] | None = None) -> tuple[SegmentResult, str]:
    """Read a log, segment it (with the estimate for per-phase stiffness), write ``out``, return the table.

    ``out`` ``-`` writes nothing (the caller prints :func:`segments_json` of the result).  The reader's
    notes that change the result go to ``warn``.  ``sinks``
    (:class:`deftrack_cli.viz.sinks.ResultSinks`): Rerun recording / viewer and Fig. 8 plot;
    ``overrides``: dotted configuration keys applied over the file and preset.
    """
    from deftrack_cli.analysis import ANALYSIS_STAGES, estimate_run
    from deftrack_cli.commands.reading import read_warmed
    from deftrack_cli.config import load_config
    from deftrack_cli.io.reading_notes import notes_that_matter
    from deftrack_cli.progress import StageBar

    out_path = Path(out) if out is not None and str(out) != STDOUT else None
    check_output(out_path, force)
    config = load_config(config_path, preset, overrides)
    with StageBar("segment", ANALYSIS_STAGES, enabled=progress) as bar, \
            sink_session(sinks, force=force, warn=warn) as session:
        with bar.reading():
            run = read_warmed(log, options or ReadOptions())
        for message in notes_that_matter(run.notes):
            if warn is not None:
                warn(message)
        _ = run.pose, run.wrench  # a log with no pose or no force stops here with one sentence
        estimate = None
        if with_estimate:
            try:
                estimate = estimate_run(run, config, stage=bar.stage)
            except DataError as err:
                if warn is not None:
                    warn(f"no stiffness estimate per phase: {err}")
        bar.stage("phases")
        result = segment_run(run, config, estimate=estimate)
        if out_path is not None:
            write_segments(result, out_path, force=force)
        if session is not None:
            session.send(run, estimate)
    text = render_table(result)
    if session is not None and session.lines:
        text += "\n\n" + "\n".join(session.lines)
    return result, text
