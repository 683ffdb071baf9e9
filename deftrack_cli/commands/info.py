"""What ``deftrack info`` reports: a plain, JSON-ready description of a run.

:func:`describe_run` turns a :class:`~deftrack_cli.model.Run` into nested dicts, lists, strs,
ints and floats (no numpy); :func:`format_description` renders that as the aligned text table
``info`` prints.  The CLI only chooses between ``json.dumps`` and the table.
"""

from __future__ import annotations

import datetime as _dt
from typing import Any

import numpy as np

from deftrack_cli.io.base import LogPath, ReadOptions
from deftrack_cli.model import Run, Stream

Description = dict[str, Any]


def describe_stream(stream: Stream) -> Description:
    """Counts, timing and units of one stream.

    Returns
    -------
    dict
        ``topic``, ``type``, ``role``, ``count``, ``rate_hz`` (mean, ``None`` below 2 samples),
        ``start_ns``, ``end_ns``, ``duration_s``, ``jitter_s`` (std of the sample intervals),
        ``largest_gap_s``, ``columns``, ``units`` (one per column), ``frame_id``, ``time_source``
        and ``labels`` for string-valued streams.
    """
    count = len(stream)
    out: Description = {
        "topic": stream.topic,
        "type": stream.msg_type,
        "role": stream.role.value,
        "count": count,
        "rate_hz": None,
        "start_ns": int(stream.t_ns[0]) if count else None,
        "end_ns": int(stream.t_ns[-1]) if count else None,
        "duration_s": stream.duration_s,
        "jitter_s": None,
        "largest_gap_s": None,
        "columns": list(stream.columns),
        "units": list(stream.units),
        "frame_id": stream.frame_id,
        "time_source": stream.time_source,
    }
    if count > 1:
        dt_s = np.diff(stream.t_ns).astype(np.float64) * 1e-9
        duration_s = float(stream.t_ns[-1] - stream.t_ns[0]) * 1e-9
        out["rate_hz"] = (count - 1) / duration_s if duration_s > 0 else None
        out["jitter_s"] = float(dt_s.std())
        out["largest_gap_s"] = float(dt_s.max())
    if stream.labels:
        out["labels"] = list(stream.labels)
    if stream.fields:
        out["fields"] = list(stream.fields)
    return out


def describe_run(run: Run) -> Description:
    """Everything ``deftrack info`` shows about a run, as plain JSON-ready values.

    Returns
    -------
    dict
        ``source``, ``format``, ``start_ns``, ``end_ns``, ``duration_s``, ``base_frame``,
        ``tool_frame``, ``roles`` (role -> topic), ``streams`` (see :func:`describe_stream`),
        ``notes`` (every assumption the reader made) and ``metadata``.
    """
    streams = [describe_stream(s) for s in run.streams]
    return {
        "source": run.source,
        "format": run.format,
        "start_ns": run.start_ns,
        "end_ns": run.end_ns,
        "duration_s": float(run.end_ns - run.start_ns) * 1e-9,
        "base_frame": run.base_frame,
        "tool_frame": run.tool_frame,
        "roles": {s.role.value: s.topic for s in run.streams if s.role.value != "other"},
        "streams": streams,
        "notes": list(run.notes),
        "metadata": dict(run.metadata),
    }


def describe_log(path: LogPath, options: ReadOptions | None = None) -> Description:
    """Read ``path`` (any supported format) and describe it; user-facing problems raise DeftrackError."""
    from deftrack_cli.io import read_run

    return describe_run(read_run(path, options))


def _time_text(t_ns: int) -> str:
    if t_ns > 10**17:  # an epoch stamp: show it as a date
        stamp = _dt.datetime.fromtimestamp(t_ns / 1e9, tz=_dt.UTC)
        return stamp.isoformat(timespec="milliseconds").replace("+00:00", " UTC")
    return f"{t_ns * 1e-9:.6f} s"


def _num(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None else f"{value * scale:.{digits}f}"


def _units_text(columns: list[str], units: list[str]) -> str:
    groups: dict[str, list[str]] = {}
    for column, unit in zip(columns, units, strict=True):
        groups.setdefault(unit or "1", []).append(column)
    # long groups (joints) as a count, short ones (x y z) by name
    return "; ".join(f"{' '.join(cols)} [{unit}]" if len(cols) <= 4 else f"{len(cols)} × [{unit}]"
                     for unit, cols in groups.items())


def format_description(desc: Description) -> str:
    """Render :func:`describe_run`'s dict as the aligned text ``deftrack info`` prints."""
    lines = [
        f"source     {desc['source']}",
        f"format     {desc['format']}",
        f"duration   {desc['duration_s']:.3f} s (from {_time_text(desc['start_ns'])})",
        f"frames     base: {desc['base_frame'] or '(not given)'}   tool: {desc['tool_frame'] or '(not given)'}",
        "",
    ]
    header = ["topic", "type", "role", "count", "rate [Hz]", "jitter [ms]", "max gap [ms]", "time", "units"]
    rows = [header]
    for s in desc["streams"]:
        rows.append([s["topic"], s["type"], s["role"], str(s["count"]), _num(s["rate_hz"]),
                     _num(s["jitter_s"], 1e3), _num(s["largest_gap_s"], 1e3, 1), s["time_source"],
                     _units_text(s["columns"], s["units"])])
    numeric = {3, 4, 5, 6}
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    for row in rows:
        cells = [cell.rjust(w) if i in numeric else cell.ljust(w)
                 for i, (cell, w) in enumerate(zip(row, widths, strict=True))]
        lines.append("  ".join(cells).rstrip())
    if not desc["streams"]:
        lines.append("(no streams)")
    with_fields = [s for s in desc["streams"] if s.get("fields")]
    if with_fields:
        lines += ["", "numeric fields of the other topics (read them with --pose-topic / --wrench-topic TOPIC:FIELDS)"]
        for s in with_fields:
            shown = s["fields"][:24]
            more = f", ... ({len(s['fields']) - len(shown)} more; --json lists all)" if len(s["fields"]) > 24 else ""
            lines.append(f"  {s['topic']}: {', '.join(shown)}{more}")
    if desc["notes"]:
        lines += ["", "notes (what was assumed or repaired while reading)"]
        lines += [f"  - {note}" for note in desc["notes"]]
    if desc["metadata"]:
        lines += ["", "metadata"]
        width = max(len(k) for k in desc["metadata"])
        lines += [f"  {key.ljust(width)} = {value}" for key, value in sorted(desc["metadata"].items())]
    return "\n".join(lines)
