"""Canonical :class:`~deftrack_cli.model.Run` -> one wide CSV that :mod:`csv_reader` reads back exactly.

Layout::

    # deftrack CSV: one row per timestamp; an empty cell means that stream has no sample then
    # csv.base_frame=base
    # deftrack.scenario=step            <- Run.metadata, one ``# key=value`` line each
    t_ns,pose_x_m,...,pose_qw,wrench_fx_n,...,wrench_tz_nm,truth_phase
    1000000,0.5,...

Rows are the union of every stream's stamps (outer join); a stream's cells are empty on rows where
it has no sample.  Floats are written in their shortest round-trip form (Arrow's CSV writer), so
parsing them back gives the same float64 bits; ``t_ns`` is written as an integer.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from deftrack_cli.errors import OutputError
from deftrack_cli.io.csv_reader import META_PREFIX
from deftrack_cli.model import POSE_COLUMNS, WRENCH_COLUMNS, FloatArray, Role, Run, Stream

# stream key (also the reader's key for topic/frame metadata), CSV column prefix
_ROLE_KEYS = {
    Role.POSE: "pose", Role.CMD_POSE: "cmd_pose", Role.WRENCH: "wrench", Role.JOINT_STATES: "joint_states",
    Role.TRUTH_STIFFNESS: "truth_stiffness", Role.TRUTH_DAMPING: "truth_damping", Role.TRUTH_PHASE: "truth_phase",
}
_POSE_NAMES = ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
_WRENCH_NAMES = ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")
_JOINT_SUFFIX = {"position": "position_rad", "velocity": "velocity_rad_per_s", "effort": "effort_nm"}
_TRUTH_SUFFIX = {Role.TRUTH_STIFFNESS: "n_per_m", Role.TRUTH_DAMPING: "ns_per_m"}


def _escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("\n", "\\n").replace("\r", "\\r")


def _sanitise(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_") or "stream"


def _column_names(stream: Stream) -> list[str]:
    """CSV column names of one stream, units in the names."""
    role = stream.role
    if role in (Role.POSE, Role.CMD_POSE):
        _check_columns(stream, POSE_COLUMNS)
        return [f"{_ROLE_KEYS[role]}_{n}" for n in _POSE_NAMES]
    if role is Role.WRENCH:
        _check_columns(stream, WRENCH_COLUMNS)
        return [f"wrench_{n}" for n in _WRENCH_NAMES]
    if role is Role.JOINT_STATES:
        out = []
        for column in stream.columns:
            joint, _, kind = column.rpartition("/")
            if kind not in _JOINT_SUFFIX or not joint:
                raise ValueError(f"joint column {column!r} is not <joint>/position|velocity|effort")
            out.append(f"joint_{joint}_{_JOINT_SUFFIX[kind]}")
        return out
    if role in _TRUTH_SUFFIX:
        _check_columns(stream, ("x", "y", "z"))
        return [f"{_ROLE_KEYS[role]}_{axis}_{_TRUTH_SUFFIX[role]}" for axis in ("x", "y", "z")]
    if role is Role.TRUTH_PHASE:
        return ["truth_phase"]
    return [f"other_{_sanitise(stream.topic)}__{_sanitise(c)}" for c in stream.columns]


def _check_columns(stream: Stream, expected: tuple[str, ...]) -> None:
    if tuple(stream.columns) != expected:
        raise ValueError(f"stream {stream.topic}: columns {stream.columns}, expected {expected}")


def write_csv(run: Run, path: Path) -> None:
    """Write ``run`` to ``path`` as one wide CSV (see the module docstring).

    Streams of role OTHER are written as ``other_<topic>__<column>`` (numbers only; string-valued
    ones are left out).  Floats are formatted by Arrow's shortest round-trip representation
    (exact, and not formatted float by float in Python as ``to_csv(float_format='%.17g')`` does).
    """
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    from deftrack_cli.io.arrow_columns import labelled, numbers

    streams = [s for s in run.streams if len(s) and not (s.role is Role.OTHER and s.labels)]
    t_ns = np.unique(np.concatenate([s.t_ns for s in streams])) if streams else np.zeros(0, dtype=np.int64)
    data: dict[str, object] = {"t_ns": numbers(t_ns.astype(np.int64, copy=False))}
    meta: dict[str, str] = {}
    if run.base_frame:
        meta[f"{META_PREFIX}base_frame"] = run.base_frame
    if run.tool_frame:
        meta[f"{META_PREFIX}tool_frame"] = run.tool_frame
    for stream in streams:
        names = _column_names(stream)
        key = _ROLE_KEYS.get(stream.role) or names[0].partition("__")[0]
        if stream.topic != f"csv:{key}":
            meta[f"{META_PREFIX}topic.{key}"] = stream.topic
        if stream.frame_id:
            meta[f"{META_PREFIX}frame.{key}"] = stream.frame_id
        rows = np.searchsorted(t_ns, stream.t_ns)
        present = np.zeros(len(t_ns), dtype=bool)
        present[rows] = True
        if any(name in data for name in names):
            raise OutputError(f"{path}: two streams would write the CSV column {names[0]!r}; rename one topic")
        if stream.role is Role.TRUTH_PHASE:
            codes = np.zeros(len(t_ns), dtype=np.int32)
            codes[rows] = stream.values[:, 0]
            data[names[0]] = labelled(codes, stream.labels, missing=~present).dictionary_decode()
            continue
        block: FloatArray = np.zeros((len(t_ns), len(names)))
        block[rows] = stream.values
        for i, name in enumerate(names):
            # empty cell = no sample; a recorded NaN stays "nan" so that it is not mistaken for a gap
            data[name] = numbers(block[:, i], missing=~present)
    for key, value in run.metadata.items():
        if "=" in key or "\n" in key or key.startswith(META_PREFIX):
            raise OutputError(f"{path}: metadata key {key!r} cannot be stored in a CSV comment line")
        meta[key] = value
    table = pa.Table.from_arrays(list(data.values()), names=list(data))
    with Path(path).open("w", encoding="utf-8", newline="") as handle:
        handle.write("# deftrack CSV: one row per timestamp; an empty cell means that stream has no sample then\n")
        for key, value in meta.items():
            handle.write(f"# {key}={_escape(value)}\n")
        csv.writer(handle, lineterminator="\n").writerow(table.column_names)
    needs_quotes = any(re.search(r'[,"\r\n]', label) for s in streams for label in s.labels)
    with Path(path).open("ab") as binary:
        pa_csv.write_csv(table, binary, pa_csv.WriteOptions(include_header=False,
                                                            quoting_style="needed" if needs_quotes else "none"))
