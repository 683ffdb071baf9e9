"""CSV / TSV / ``;``-separated logs -> canonical :class:`~deftrack_cli.model.Run`.

A CSV carries no schema, so this reader guesses, and every guess and every unit conversion goes
into ``Run.notes`` (``deftrack info`` prints them):

* delimiter sniffed among ``,``, tab, ``;`` and runs of whitespace (the one that splits the rows and the
  header alike); ``;`` files with decimal commas (``0,25``) are read as such; leading ``# key=value``
  lines are metadata (what :mod:`deftrack_cli.io.csv_writer` writes); a free-text first line (one that
  is not a header of the rest) is skipped, and a ``... Features: a; b; c`` description line gives the
  column names; a file without a header names its columns ``column_0`` .. (``--columns 0=time,7=x``
  maps them by position); a row of units under the header (``s; mm; mm; N``) gives the columns' units;
* column names are split into tokens (``objectRightFx (N)`` -> group ``object_right``, force x,
  unit N; ``current_orientation_w`` -> group ``current``, quaternion w; ``pos_x_mm`` -> position
  x in mm) and grouped; groups named ``goal`` / ``desired`` / ``cmd`` / ... become the commanded
  pose, the unprefixed or ``current`` / ``measured`` group the measured pose and wrench;
* units come from the names (``_mm``, ``_m``, ``_N``, ``_ns``, ``(radian)``); a time column with no
  unit is guessed from its magnitude and steps; ``options.columns`` / ``options.units`` override.

Everything is converted once to SI (m, N, N·m, rad, int64 ns) and quaternions to x, y, z, w.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import ConfigError, LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.cleanup import (
    NON_PHYSICAL,
    clean_samples,
    euler_to_quaternion,
    express_wrench_in_base,
    normalise_quaternions,
    pose_stream,
)
from deftrack_cli.io.units import OVERRIDE_FAMILY as _OVERRIDE_FAMILY
from deftrack_cli.io.units import SI_NAMES as _SI_NAMES
from deftrack_cli.io.units import UNITS as _UNITS
from deftrack_cli.io.units import unit_override
from deftrack_cli.model import (
    PHASE_LABELS,
    POSE_COLUMNS,
    POSE_UNITS,
    VECTOR_COLUMNS,
    WRENCH_COLUMNS,
    WRENCH_UNITS,
    FloatArray,
    IntArray,
    Role,
    Run,
    Stream,
)

WHITESPACE = r"\s+"  # the delimiter of whitespace-aligned tables (pandas' regular expression for it)
DELIMITERS = (",", "\t", ";", WHITESPACE)
_DELIMITER_NAMES = {",": "comma", "\t": "tab", ";": "';'", WHITESPACE: "whitespace"}
META_PREFIX = "csv."  # metadata keys the writer uses for the run's own fields (frames, topics)

POSE_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw", "roll", "pitch", "yaw")
WRENCH_KEYS = WRENCH_COLUMNS
COLUMN_KEYS = ("time", *POSE_KEYS, *WRENCH_KEYS, *(f"cmd_{k}" for k in POSE_KEYS))

_QUANTITY_FAMILY = {"position": "length", "force": "force", "torque": "torque", "euler": "angle", "quat": ""}

_POSITION_WORDS = {"pos", "position", "positions", "p", "pose", "translation", "trans", "xyz", "location", "loc"}
_QUAT_WORDS = {"orientation", "orient", "ori", "quat", "quaternion", "q", "rot", "rotation"}
_FORCE_WORDS = {"force", "forces", "f", "wrench", "ft"}
_TORQUE_WORDS = {"torque", "torques", "moment", "moments", "tau", "wrench"}
_MEASURED_GROUPS = {"", "current", "measured", "meas", "actual", "act", "robot", "tcp", "ee", "tool", "sensor",
                    "state", "cur", "real", "field"}  # field: rostopic echo -p (field.pose.position.x)
_COMMAND_WORDS = {"goal", "desired", "des", "cmd", "command", "commanded", "target", "ref", "reference",
                  "setpoint", "sp"}
_TOOL_HINTS = {"right", "left", "object", "tool", "arm", "hand", "ee", "tcp", "effector", "gripper", "robot"}
_TIME_NAMES = {"time", "timestamp", "timestamps", "t", "stamp", "header_stamp", "time_stamp", "rostime",
               "elapsed_time", "time_elapsed", "field_header_stamp"}


@dataclass
class _Layout:
    delimiter: str
    decimal: str
    skiprows: int
    names: list[str]
    metadata: dict[str, str]
    description: str
    notes: list[str] = field(default_factory=list)
    units: dict[str, str] = field(default_factory=dict)  # column -> unit token from a units row under the header
    headerless: bool = False

    def unit_of(self, column: str) -> str:
        """The unit token of a column: from the units row, else from its name ("" when neither says)."""
        return self.units.get(column) or _tokens(column)[1]

    @property
    def description_rate_hz(self) -> float | None:
        match = re.search(r"(?:freq(?:uency)?|rate)\s*[:=]?\s*(\d+(?:\.\d+)?)", self.description, re.I) or \
            re.search(r"(\d+(?:\.\d+)?)\s*hz\b", self.description, re.I)
        return float(match.group(1)) if match else None


@dataclass(frozen=True)
class _Col:
    name: str
    group: str  # "", "current", "goal", "object_right", ...
    quantity: str  # position, quat, euler, force, torque, "" (unclassified)
    axis: str  # x, y, z, w, 0..3, roll, pitch, yaw
    unit: str  # unit token from the name, "" when none


def _unescape(text: str) -> str:
    return re.sub(r"\\(.)", lambda m: {"n": "\n", "r": "\r"}.get(m.group(1), m.group(1)), text)


def _is_number(text: str) -> bool:
    try:
        float(text.strip().replace(",", "."))
    except ValueError:
        return False
    return True


def _split(line: str, delimiter: str) -> list[str]:
    if delimiter == WHITESPACE:
        return line.split()
    return next(csv.reader([line], delimiter=delimiter), [])


def _mostly_numbers(lines: Sequence[str]) -> bool:
    """At least half of the whitespace-separated cells of ``lines`` are numbers."""
    cells = [c for ln in lines for c in ln.split()]
    return bool(cells) and sum(_is_number(c) for c in cells) * 2 >= len(cells)


_UNITLESS_MARKS = {"", "-", "1", "none", "unitless", "[]", "()", "[-]", "(-)", "[1]", "(1)"}


def _unit_token(text: str) -> str | None:
    """The unit token a units-row cell names (``mm``, ``[N]``, ``(N·m)``), "" for a unitless mark, None if the
    cell is not a unit."""
    cell = text.strip()
    if cell.lower() in _UNITLESS_MARKS:
        return ""
    inner = re.fullmatch(r"[(\[](.*)[)\]]", cell)
    token = re.sub(r"[\s·*.]+", "", inner.group(1) if inner else cell).lower()
    return token if token in _UNITS else None


def _sniff_layout(path: Path) -> _Layout:
    """Delimiter, metadata comments, free-text line and header of ``path`` from its first lines."""
    try:
        with path.open("r", encoding="utf-8-sig", newline="") as handle:
            lines = [handle.readline() for _ in range(200)]
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a UTF-8 text file, so not a CSV deftrack can read") from None
    lines = [ln.rstrip("\r\n") for ln in lines if ln]
    metadata: dict[str, str] = {}
    index = 0
    while index < len(lines) and (lines[index].startswith("#") or not lines[index].strip()):
        key, sep, value = lines[index].lstrip("#").strip().partition("=")
        if sep and key.strip():
            metadata[key.strip()] = _unescape(value)
        index += 1
    body = [(i, ln) for i, ln in enumerate(lines) if i >= index and ln.strip()]
    if not body:
        raise LogError(f"{path}: no header or data rows (only comments or blank lines)")
    if len(body) < 2:
        raise LogError(f"{path}: only one line of text, no data rows below it")
    # The delimiter is the one that splits (nearly) all lines after the first into the same number (>1) of
    # fields; a short or long row here and there (a truncated last line) is pandas' to report or fill.
    # A delimiter that also splits the first line (the header) that way wins over one that does not: a ';' file
    # with decimal commas splits consistently at the commas too, but its header does not.
    best: tuple[float, bool, int, str] | None = None
    sample = [ln for _, ln in body[1:60]]
    for delimiter in DELIMITERS:
        counts = [len(_split(ln, delimiter)) for ln in sample]
        n = max(set(counts), key=counts.count)
        share = counts.count(n) / len(counts)
        header_fits = len(_split(body[0][1], delimiter)) == n
        if delimiter == WHITESPACE and not _mostly_numbers(sample):
            continue  # any prose splits at its spaces: a whitespace table must hold numbers
        if n > 1 and (share >= 0.8 or len(counts) - counts.count(n) <= 1) and (
                best is None or (share, header_fits, n) > best[:3]):
            best = (share, header_fits, n, delimiter)
    if best is None:
        raise LogError(f"{path}: cannot tell the delimiter (tried comma, tab, ';' and whitespace); the rows do not "
                       "split into a consistent number of columns")
    _, _, ncols, delimiter = best
    data_fields = [f for _, ln in body[1:6] for f in _split(ln, delimiter)]
    decimal = "," if delimiter in (";", "\t", WHITESPACE) and any(
        re.fullmatch(r"[+-]?\d+,\d+(?:[eE][+-]?\d+)?", f.strip()) for f in data_fields) and not any(
        re.fullmatch(r"[+-]?\d*\.\d+(?:[eE][+-]?\d+)?", f.strip()) for f in data_fields) else "."
    notes: list[str] = []
    if delimiter == WHITESPACE:
        notes.append("columns separated by whitespace")
    if decimal == ",":
        notes.append(f"decimal commas (0,5 = 0.5) in a table delimited by {_DELIMITER_NAMES[delimiter]}")
    description = ""
    first_no, first = body[0]
    first_fields = [f.strip() for f in _split(first, delimiter)]
    if len(first_fields) != ncols:
        description = first
        notes.append(f"line {first_no + 1} is free text, not a header ({_shorten(first)!r}); skipped")
        if len(body) < 3:
            raise LogError(f"{path}: no data rows below the header")
        first_no, first = body[1]
        first_fields = [f.strip() for f in _split(first, delimiter)]
    units: dict[str, str] = {}
    headerless = all(_is_number(f) for f in first_fields if f)
    if headerless:
        names = [f"column_{i}" for i in range(ncols)]
        notes.append(f"no header line: {ncols} columns named column_0..column_{ncols - 1}; map them by position "
                     "with --columns, e.g. --columns 0=time,1=x,2=y,3=z,4=fx,5=fy,6=fz (0 is the first column)")
        skiprows = first_no
    else:
        head, sep, tail = first_fields[0].rpartition(":")
        if sep and tail.strip() and (" " in head or "-->" in head):
            # A description line that ends with the column names: 'Freq 1000 --> Features: time; x(m); ...'.
            description = head
            first_fields[0] = tail.strip()
            notes.append(f"line {first_no + 1} is a description ({_shorten(head)!r}) followed by the column "
                         "names; names taken from it")
        names = _unique([f or f"column_{i}" for i, f in enumerate(first_fields)])
        skiprows = first_no + 1
        below = next(((i, ln) for i, ln in body if i > first_no), None)
        cells = [c.strip() for c in _split(below[1], delimiter)] if below is not None else []
        tokens = [_unit_token(c) for c in cells]
        if len(cells) == ncols and not any(_is_number(c) for c in cells) and sum(t is not None for t in tokens) \
                >= max(1, len(cells) // 2) and any(tokens):
            assert below is not None
            units = {name: token for name, token in zip(names, tokens, strict=True) if token}
            skiprows = below[0] + 1
            shown = ", ".join(f"{name} [{cell}]" for name, cell, t in zip(names, cells, tokens, strict=True) if t)
            notes.append(f"line {below[0] + 1} under the header gives the columns' units ({_shorten(shown, 120)})")
            ignored = [c for c, t in zip(cells, tokens, strict=True) if t is None]
            if ignored:
                notes.append(f"units row: {', '.join(repr(c) for c in ignored[:6])} not understood as units; those "
                             "columns are taken as unitless (override with --units)")
    return _Layout(delimiter, decimal, skiprows, names, metadata, description, notes, units, headerless)


def _shorten(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _unique(names: Sequence[str]) -> list[str]:
    out: list[str] = []
    for name in names:
        candidate, k = name, 2
        while candidate in out:
            candidate, k = f"{name}.{k}", k + 1
        out.append(candidate)
    return out


def _tokens(name: str) -> tuple[list[str], str]:
    """Split a column name into lower-case tokens and a unit token (``""`` when none)."""
    unit = ""
    bracket = re.search(r"[(\[]([^)\]]*)[)\]]", name)
    if bracket:
        unit = re.sub(r"[\s·*.]+", "", bracket.group(1)).lower()
        name = name[: bracket.start()] + name[bracket.end():]
    spaced = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name.strip())
    tokens = [t for t in re.split(r"[^A-Za-z0-9]+", spaced.lower()) if t]
    if not unit and len(tokens) >= 2:
        if len(tokens) >= 3 and f"{tokens[-2]}_{tokens[-1]}" in _UNITS:
            unit, tokens = f"{tokens[-2]}_{tokens[-1]}", tokens[:-2]
        elif tokens[-1] in _UNITS:
            unit, tokens = tokens[-1], tokens[:-1]
    return tokens, unit


def _classify(name: str) -> _Col:
    tokens, unit = _tokens(name)
    if not tokens:
        return _Col(name, "", "", "", unit)
    last, before = tokens[-1], tokens[:-1]
    quantity, axis = "", ""
    if last in ("x", "y", "z", "w"):
        prev = before[-1] if before else ""
        if prev in _QUAT_WORDS:
            quantity, axis = "quat", last
        elif prev in _FORCE_WORDS - {"wrench"}:
            quantity, axis = "force", last
        elif prev in _TORQUE_WORDS - {"wrench"}:
            quantity, axis = "torque", last
        elif last != "w":
            quantity, axis = "position", last
    elif re.fullmatch(r"q[xyzw]", last):
        quantity, axis = "quat", last[1]
    elif re.fullmatch(r"f[xyz]", last):
        quantity, axis = "force", last[1]
    elif re.fullmatch(r"[tm][xyz]", last):
        quantity, axis = "torque", last[1]
    elif last in ("roll", "pitch", "yaw"):
        quantity, axis = "euler", last
    elif last in ("0", "1", "2", "3") and before and before[-1] in _QUAT_WORDS:
        quantity, axis = "quat", last
    if not quantity:
        return _Col(name, "_".join(tokens), "", "", unit)
    group = [t for t in before if t not in _POSITION_WORDS | _QUAT_WORDS | _FORCE_WORDS | _TORQUE_WORDS]
    return _Col(name, "_".join(group), quantity, axis, unit)


def _group_kind(group: str) -> str:
    words = set(group.split("_")) if group else set()
    if words & _COMMAND_WORDS:
        return "command"
    if group in _MEASURED_GROUPS:
        return "measured"
    return "tool" if words & _TOOL_HINTS else "other"


@dataclass
class _Plan:
    """Which CSV column feeds which stream field (role key -> column name)."""

    time: str | None = None
    pose: dict[str, str] = field(default_factory=dict)
    wrench: dict[str, str] = field(default_factory=dict)
    cmd: dict[str, str] = field(default_factory=dict)
    joints: dict[str, str] = field(default_factory=dict)  # "<joint>/position" -> column
    truth: dict[str, dict[str, str]] = field(default_factory=dict)  # "stiffness" -> {"x": column}
    phase: str | None = None
    extra: dict[str, list[tuple[str, str]]] = field(default_factory=dict)  # OTHER key -> (column, name)
    notes: list[str] = field(default_factory=list)

    def used(self) -> set[str]:
        cols = {*self.pose.values(), *self.wrench.values(), *self.cmd.values(), *self.joints.values()}
        cols |= {c for d in self.truth.values() for c in d.values()}
        cols |= {c for members in self.extra.values() for c, _ in members}
        return cols | {c for c in (self.time, self.phase) if c}


def _fields_of(cols: Iterable[_Col], group: str) -> dict[str, _Col]:
    """Role keys (x, qx, roll, fx, ...) of one group's columns; quat_0..3 map to qx..qw (xyzw assumed)."""
    out: dict[str, _Col] = {}
    for col in cols:
        if col.group != group:
            continue
        if col.quantity == "position":
            key = col.axis
        elif col.quantity == "quat":
            key = "q" + ("xyzw"[int(col.axis)] if col.axis.isdigit() else col.axis)
        elif col.quantity == "euler":
            key = col.axis
        elif col.quantity == "force":
            key = "f" + col.axis
        else:
            key = "t" + col.axis
        out.setdefault(key, col)
    return out


def _plan_columns(path: Path, names: Sequence[str], options: ReadOptions) -> _Plan:
    plan = _Plan()
    free = list(names)
    for name in names:  # the project's own names first: exact, no guessing needed
        low = name.lower()
        if m := re.fullmatch(r"joint_(.+)_(position|velocity|effort)(?:_[a-z_]+)?", low):
            plan.joints[f"{name[6:6 + len(m.group(1))]}/{m.group(2)}"] = name
        elif m := re.fullmatch(r"truth_(stiffness|damping)_([xyz])(?:_[a-z_]+)?", low):
            plan.truth.setdefault(m.group(1), {})[m.group(2)] = name
        elif low in ("truth_phase", "phase", "truth_phase_label"):
            plan.phase = name
        elif name.startswith("other_") and "__" in name:  # written by csv_writer: never a role
            key, _, column = name.partition("__")
            plan.extra.setdefault(key, []).append((name, column))
        elif m := re.fullmatch(r"joint_?(\d+)(?:_(?:pos|position|rad))?", low):
            plan.joints[f"joint_{m.group(1)}/position"] = name
        else:
            continue
        free.remove(name)
    plain = [c for c in plan.joints.values() if re.fullmatch(r"joint_?\d+(?:_pos|_position)?", c.lower())]
    if plain:
        plan.notes.append(f"joint columns {', '.join(plain)}: read as joint positions in rad (no unit in the names)")
    cols = [_classify(n) for n in free]
    for col in cols:
        tokens, _ = _tokens(col.name)
        if plan.time is None and "_".join(tokens) in _TIME_NAMES:
            plan.time = col.name
    groups = list(dict.fromkeys(c.group for c in cols if c.quantity))
    position_groups = [g for g in groups if {"x", "y", "z"} <= _fields_of(cols, g).keys()]
    force_groups = [g for g in groups if {"fx", "fy", "fz"} <= _fields_of(cols, g).keys()]

    measured = [g for g in position_groups if _group_kind(g) == "measured"]
    tools = [g for g in position_groups if _group_kind(g) == "tool"]
    commands = [g for g in position_groups if _group_kind(g) == "command"]
    pose_group: str | None = None
    if measured:
        pose_group = measured[0]
    elif tools:
        pose_group = next((g for g in tools if "right" in g.split("_")), tools[0])
        if len(tools) > 1:
            plan.notes.append(f"{len(tools)} objects with a pose ({', '.join(tools)}): {pose_group} taken as "
                              "the tool; choose another with --columns x=...,y=...,z=...")
    if pose_group is not None:
        plan.pose = _orientation_fields(_fields_of(cols, pose_group), plan.notes, "pose")
    if commands:
        plan.cmd = _orientation_fields(_fields_of(cols, commands[0]), plan.notes, "commanded pose")
    if force_groups:
        wrench_group = pose_group if pose_group in force_groups else next(
            (g for g in force_groups if _group_kind(g) == "measured"),
            next((g for g in force_groups if "right" in g.split("_")), force_groups[0]))
        fields = _fields_of(cols, wrench_group)
        plan.wrench = {k: fields[k].name for k in WRENCH_KEYS if k in fields}
        if len(force_groups) > 1:
            plan.notes.append(f"wrench taken from {wrench_group or 'the unprefixed'} force columns; others "
                              f"({', '.join(g or '-' for g in force_groups if g != wrench_group)}) kept as "
                              "extra streams")
    _apply_overrides(path, names, options, plan)
    return plan


def _orientation_fields(fields: Mapping[str, _Col], notes: list[str], what: str) -> dict[str, str]:
    out = {k: fields[k].name for k in ("x", "y", "z")}
    quat = [k for k in ("qx", "qy", "qz", "qw") if k in fields]
    order = [c.name for c in fields.values()]
    euler = [k for k in ("roll", "pitch", "yaw") if k in fields]
    if len(quat) == 4:
        out |= {k: fields[k].name for k in quat}
        if fields["qx"].axis.isdigit():
            names = [fields[k].name for k in ("qx", "qy", "qz", "qw")]
            notes.append(f"{what}: the quaternion columns {', '.join(names)} do not say their order; assumed "
                         f"x, y, z, w (ROS order); if w comes first pass --columns "
                         f"qw={names[0]},qx={names[1]},qy={names[2]},qz={names[3]}")
        elif order.index(fields["qw"].name) < order.index(fields["qx"].name):
            notes.append(f"{what}: quaternion stored w first ({fields['qw'].name} before {fields['qx'].name}); "
                         "reordered to x, y, z, w by column name")
    elif len(euler) == 3:
        out |= {k: fields[k].name for k in euler}
    return out


def _column_overrides(path: Path, names: Sequence[str], columns: Mapping[str, str]) -> list[tuple[str, str]]:
    """``--columns`` as (role key, column name) pairs: ``time=stamp`` by name, ``0=time`` by position (0 is the
    first column).

    Raises
    ------
    ConfigError
        A position past the last column.
    """
    out = []
    for key, value in columns.items():
        if key.strip().isdigit() and value in COLUMN_KEYS:
            index = int(key)
            if index >= len(names):
                raise ConfigError(f"--columns {key}={value}: {path} has {len(names)} columns, so positions 0 to "
                                  f"{len(names) - 1}")
            out.append((value, names[index]))
        else:
            out.append((key, value))
    return out


def _apply_overrides(path: Path, names: Sequence[str], options: ReadOptions, plan: _Plan) -> None:
    if not options.columns:
        return
    lookup = {n.lower(): n for n in names}
    for key, wanted in _column_overrides(path, names, options.columns):
        if key not in COLUMN_KEYS:
            raise ConfigError(f"--columns: unknown key {key!r}; use time, {', '.join(POSE_KEYS)}, "
                              f"{', '.join(WRENCH_KEYS)} or cmd_<pose key> (KEY=COLUMN, or POSITION=KEY as in 0=time)")
        column = wanted if wanted in names else lookup.get(wanted.lower())
        if column is None:
            raise ConfigError(f"--columns {key}={wanted}: {path} has no column {wanted!r} "
                              f"(it has {', '.join(names[:30])}{', ...' if len(names) > 30 else ''})")
        if key == "time":
            plan.time = column
            continue
        target = plan.cmd if key.startswith("cmd_") else plan.wrench if key in WRENCH_KEYS else plan.pose
        field_key = key.removeprefix("cmd_")
        if field_key in ("qx", "qy", "qz", "qw"):
            for k in ("roll", "pitch", "yaw"):
                target.pop(k, None)
        elif field_key in ("roll", "pitch", "yaw"):
            for k in ("qx", "qy", "qz", "qw"):
                target.pop(k, None)
        for other in (plan.pose, plan.wrench, plan.cmd):
            for k in [k for k, v in other.items() if v == column]:
                del other[k]
        target[field_key] = column
        plan.notes.append(f"{'commanded pose' if key.startswith('cmd_') else 'column'} {field_key} read from "
                          f"{column!r} (--columns)")


def _unit_factor(path: Path, column: str, quantity: str, options: ReadOptions, notes: list[str],
                 layout: _Layout | None = None) -> tuple[float, str]:
    """Factor to SI for one column and the unit it was read in ('' for unitless); ``layout``: its units row."""
    family = _QUANTITY_FAMILY.get(quantity, "")
    if not family:
        return 1.0, ""
    override = unit_override(options.units, family)
    if override is not None:
        return override
    unit = layout.unit_of(column) if layout is not None else _tokens(column)[1]
    if unit in _UNITS and _UNITS[unit][0] == family:
        return _UNITS[unit][1], unit
    notes.append(f"{family} columns without a unit in their names: {_SI_NAMES[family]} assumed (override with "
                 f"--units {next(k for k, v in _OVERRIDE_FAMILY.items() if v == family)}=...)")
    return 1.0, _SI_NAMES[family]


def _units_note(names: Sequence[str], units: Sequence[str], si: str) -> str:
    """``x_mm, y_mm, z_mm in mm, converted to m``; columns in different units are each named with theirs."""
    shown = [si if _is_si(u) else u for u in units]
    if len(set(shown)) > 1:
        each = ", ".join(f"{n} in {u}" for n, u in zip(names, shown, strict=True))
        return f"columns in mixed units ({each}), each converted to {si}; check the column names"
    if shown[0] != si:
        return f"{', '.join(names)} in {shown[0]}, converted to {si}"
    return f"{', '.join(names)} in {si}"


def _is_si(unit: str) -> bool:
    """True for units that need no conversion (m, N, N·m, rad, s, or none)."""
    token = re.sub(r"[\s·*.]+", "", unit).lower()
    return token in ("", "1") or _UNITS.get(token, ("", 0.0))[1] == 1.0


def _check_units_keys(options: ReadOptions) -> None:
    for key in options.units:
        if key not in _OVERRIDE_FAMILY:
            raise ConfigError(f"--units: unknown quantity {key!r}; use {', '.join(_OVERRIDE_FAMILY)}")


def _load_table(path: Path, layout: _Layout, time_col: str | None, phase_col: str | None) -> Any:
    import pandas as pd

    dtype: dict[str, Any] = {}
    if time_col:
        dtype[time_col] = str
    if phase_col:
        dtype[phase_col] = str
    # pandas >= 3 parses floats exactly (round trip) by default: the writer's %.17g comes back bit-exact.
    def read(**extra: Any) -> Any:
        return pd.read_csv(path, sep=layout.delimiter, decimal=layout.decimal, header=None, names=layout.names,
                           skiprows=layout.skiprows, dtype=dtype or None, encoding="utf-8-sig", skipinitialspace=True,
                           comment=None, keep_default_na=True, low_memory=False, **extra)

    # A first row longer than the header makes pandas take its extra leading cells as the index (a later long
    # row is a ParserError).  That is told from the index, not from the ParserWarning pandas gives with
    # index_col=False, whose filter is process-wide state that threads (a Dask worker's tasks) would change
    # under each other.  One empty field more at the end (a trailing delimiter) is no damage: then the last
    # column, shifted, is empty throughout, and index_col=False drops that field without a warning.
    try:
        table = read()
        if isinstance(table.index, pd.RangeIndex):
            return table
        if table.index.nlevels == 1 and table[layout.names[-1]].isna().all():
            return read(index_col=False)
        raise LogError(f"{path}: some rows have more fields than the {len(layout.names)} column names of the "
                       "header, so the header or those rows are damaged; fix the header line or the rows")
    except pd.errors.EmptyDataError:
        raise LogError(f"{path}: no data rows below the header") from None
    except (pd.errors.ParserError, ValueError, UnicodeDecodeError) as err:
        message = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        raise LogError(f"{path}: cannot parse the CSV ({message}); check the delimiter and the number of fields "
                       "on that line") from None


def _numeric(path: Path, table: Any, column: str, layout: _Layout) -> FloatArray:
    import pandas as pd

    series = table[column]
    if series.dtype.kind in "fiub":
        return np.asarray(series, dtype=np.float64)
    cleaned = series.astype(str).str.strip()
    if layout.decimal == ",":
        cleaned = cleaned.str.replace(",", ".", regex=False)
    converted = pd.to_numeric(cleaned.where(series.notna()), errors="coerce")
    bad = converted.isna() & series.notna() & (cleaned != "")
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise LogError(f"{path}: column {column!r} has a non-numeric value {series.iloc[row]!r} at line "
                       f"{layout.skiprows + row + 1}; fix the file or map another column with --columns")
    return np.asarray(converted, dtype=np.float64)


def _decimal_to_ns(path: Path, text: Any, factor_s: float, column: str, layout: _Layout) -> IntArray:
    """Exact int64 ns from decimal strings (no float rounding for 19-digit ns stamps)."""
    import pandas as pd

    strings = text.astype(str).str.strip()
    approx_ns = np.abs(pd.to_numeric(strings, errors="coerce").to_numpy(dtype=np.float64)) * (factor_s * 1e9)
    out_of_range = approx_ns >= 9.2e18  # int64 ns reach year 2262; beyond, the arithmetic would wrap silently
    if out_of_range.any():
        row = int(np.flatnonzero(out_of_range)[0])
        raise LogError(f"{path}: column {column!r} has the time {strings.iloc[row]!r} at line "
                       f"{layout.skiprows + row + 1}, too large for a timestamp; fix the file or give its unit with "
                       "--units time=...")
    if strings.str.fullmatch(r"[+-]?\d+").all():
        ints = np.asarray(strings.to_numpy(dtype=str)).astype(np.int64)
        scale_ns = factor_s * 1e9
        if scale_ns >= 1 and float(scale_ns).is_integer():
            out: IntArray = ints * np.int64(round(scale_ns))
            return out
        return np.round(ints.astype(np.float64) * scale_ns).astype(np.int64)
    if strings.str.fullmatch(r"[+-]?\d*\.\d+|[+-]?\d+\.?").all() and factor_s >= 1e-9:
        digits = round(-math.log10(factor_s)) if factor_s < 1 else 0
        if math.isclose(factor_s, 10.0 ** -digits):
            neg = strings.str.startswith("-").to_numpy()
            body = strings.str.lstrip("+-")
            whole = body.str.partition(".")[0].replace("", "0").astype(np.int64).to_numpy()
            frac_digits = 9 - digits
            frac = body.str.partition(".")[2].str.ljust(frac_digits, "0")
            rest = frac.str[frac_digits:].replace("", "0")
            frac_ns = frac.str[:frac_digits].replace("", "0").astype(np.int64).to_numpy()
            round_up = rest.str[0].astype(np.int64).to_numpy() >= 5
            value = whole * 10 ** frac_digits + frac_ns + round_up
            exact: IntArray = np.where(neg, -value, value).astype(np.int64)
            return exact
    values = _numeric(path, strings.to_frame(column), column, layout)
    return np.round(values * factor_s * 1e9).astype(np.int64)


def _time_ns(path: Path, table: Any, plan: _Plan, layout: _Layout, options: ReadOptions,
             notes: list[str]) -> tuple[IntArray, str]:
    n = len(table)
    if plan.time is None:
        if options.rate_hz is None:
            if layout.headerless:
                raise LogError(f"{path}: no header line, so no column is known to be the time; give its position "
                               f"with --columns 0=time (0 is the first of the {len(layout.names)} columns) or the "
                               "sample rate with --rate HZ")
            shown = ", ".join(layout.names[:12]) + (", ..." if len(layout.names) > 12 else "")
            raise LogError(f"{path}: no time column (looked for time, timestamp, time_s, t_ns, stamp_ns; the "
                           f"columns are {shown}); name it with --columns time=NAME or give the sample rate "
                           "with --rate HZ")
        notes.append(f"no time column: rows taken as samples at {options.rate_hz:g} Hz (--rate)")
        return np.round(np.arange(n) * (1e9 / options.rate_hz)).astype(np.int64), "rate"
    column = plan.time
    raw = table[column]
    present = raw.notna() & (raw.astype(str).str.strip() != "")
    if not present.all():
        notes.append(f"time column {column!r}: {int((~present).sum())} rows without a time dropped")
    unit = layout.unit_of(column)
    override = options.units.get("time")
    rate_used = False
    if override is not None:
        token = override.strip().lower()
        if token not in _UNITS or _UNITS[token][0] != "time":
            raise ConfigError(f"--units: {override!r} is not a unit of time; use s, ms, us or ns")
        factor = _UNITS[token][1]
        notes.append(f"time column {column!r} in {token} (--units)")
    elif unit in _UNITS and _UNITS[unit][0] == "time":
        factor = _UNITS[unit][1]
        origin = "units row" if column in layout.units else "name"
        notes.append(f"time from column {column!r} in {unit} (from its {origin})")
    else:
        values = _numeric(path, table.loc[present], column, layout)
        factor, rate_used = _guess_time_factor(column, values, layout, options.rate_hz, notes)
    if options.rate_hz is not None and not rate_used:
        notes.append(f"--rate {options.rate_hz:g} ignored: the time comes from column {column!r}")
    t = np.full(n, np.iinfo(np.int64).min, dtype=np.int64)
    t[present.to_numpy()] = _decimal_to_ns(path, raw[present], factor, column, layout)
    return t, "column"


def _guess_time_factor(column: str, values: FloatArray, layout: _Layout, rate_hz: float | None,
                       notes: list[str]) -> tuple[float, bool]:
    """Seconds per unit of a time column whose name has no unit, from its magnitude and steps.

    Returns the factor and whether ``rate_hz`` (``--rate``) was used (for a sample-counter column).
    """
    if len(values) < 2:
        notes.append(f"time column {column!r} has no unit; s assumed (override with --units time=...)")
        return 1.0, False
    steps = np.diff(values)
    step = float(np.median(steps))
    peak = float(np.nanmax(np.abs(values)))
    counter = bool(np.all(values == np.round(values))) and step == 1.0
    if counter and rate_hz:
        notes.append(f"time column {column!r} counts samples (steps of 1); {rate_hz:g} Hz from --rate")
        return 1.0 / rate_hz, True
    if counter and (rate := layout.description_rate_hz):
        notes.append(f"time column {column!r} counts samples (steps of 1); {rate:g} Hz taken from the "
                     f"description line {_shorten(layout.description)!r}")
        return 1.0 / rate, False
    for limit, factor, unit in ((1e17, 1e-9, "ns"), (1e14, 1e-6, "us"), (1e11, 1e-3, "ms")):
        if peak > limit:
            notes.append(f"time column {column!r} has no unit; {unit} since the epoch guessed from its magnitude "
                         f"({peak:.3g}); override with --units time=...")
            return factor, False
    if step < 0.5:
        factor, unit = 1.0, "s"
    elif step < 500:
        factor, unit = 1e-3, "ms"
    elif step < 5e5:
        factor, unit = 1e-6, "us"
    else:
        factor, unit = 1e-9, "ns"
    notes.append(f"time column {column!r} has no unit; {unit} guessed from its median step {step:g} "
                 f"({1.0 / (step * factor):.4g} Hz); override with --units time=...")
    return factor, False


_TRUTH_ROLES = (Role.TRUTH_STIFFNESS, Role.TRUTH_DAMPING)


def _truth_rows(path: Path, layout: _Layout, columns: Sequence[str], values: FloatArray) -> Any:
    """Rows holding a truth sample: any cell filled, or all three written as ``nan``.

    The simulator's truth is NaN where it is not observable, and the writer writes a recorded NaN
    as ``nan`` (an empty cell is no sample); pandas parses both as NaN, so when the file holds the
    text at all the truth columns are read again as text to tell them apart.
    """
    rows = _rows(values)
    if rows.all() or not _contains(path, b"nan"):
        return rows
    import pandas as pd

    text = pd.read_csv(path, sep=layout.delimiter, header=None, names=layout.names, skiprows=layout.skiprows,
                       usecols=list(columns), dtype=str, na_filter=False, encoding="utf-8-sig",
                       skipinitialspace=True, index_col=False)
    written = (text.apply(lambda c: c.str.strip().str.lower()) == "nan").all(axis=1).to_numpy()
    return rows | written


def _contains(path: Path, needle: bytes, block: int = 1 << 24) -> bool:
    """Whether the file's bytes contain ``needle`` (read in blocks: files of an hour are GBs)."""
    tail = b""
    with path.open("rb") as handle:
        while chunk := handle.read(block):
            if needle in tail + chunk:
                return True
            tail = chunk[-(len(needle) - 1):]
    return False


def _rows(values: FloatArray) -> Any:
    """Rows where a stream has a sample: any of its cells is filled (the writer leaves others empty)."""
    return ~np.isnan(values).all(axis=1) if values.shape[1] else np.zeros(len(values), dtype=bool)


class _Builder:
    def __init__(self, path: Path, table: Any, layout: _Layout, options: ReadOptions, t_ns: IntArray,
                 time_source: str, notes: list[str]) -> None:
        self.path, self.table, self.layout, self.options = path, table, layout, options
        self.t_ns, self.time_source, self.notes = t_ns, time_source, notes
        self.valid_time = t_ns != np.iinfo(np.int64).min
        self.topics = {k.removeprefix(f"{META_PREFIX}topic."): v for k, v in layout.metadata.items()
                       if k.startswith(f"{META_PREFIX}topic.")}
        self.frames = {k.removeprefix(f"{META_PREFIX}frame."): v for k, v in layout.metadata.items()
                       if k.startswith(f"{META_PREFIX}frame.")}

    def column(self, name: str, quantity: str) -> tuple[FloatArray, str]:
        factor, unit = _unit_factor(self.path, name, quantity, self.options, self.notes, self.layout)
        values = _numeric(self.path, self.table, name, self.layout)
        return values * factor if factor != 1.0 else values, unit

    def stream(self, key: str, role: Role, values: FloatArray, columns: Sequence[str], units: Sequence[str],
               labels: tuple[str, ...] = (), rows: Any = None) -> Stream | None:
        topic = self.topics.get(key, f"csv:{key}")
        keep = (_rows(values) if rows is None else rows) & self.valid_time
        if not keep.any():
            return None
        measured = role in (Role.POSE, Role.CMD_POSE, Role.WRENCH)
        t, v, notes = clean_samples(str(self.path), topic, self.t_ns[keep], values[keep], self.options,
                                    max_abs=NON_PHYSICAL if measured else None, keep_nan=role in _TRUTH_ROLES)
        self.notes.extend(notes)
        return Stream(topic, "csv", role, t, v, tuple(columns), tuple(units), frame_id=self.frames.get(key, ""),
                      labels=labels, time_source=self.time_source)

    def pose(self, key: str, role: Role, fields: Mapping[str, str], what: str) -> Stream | None:
        if not {"x", "y", "z"} <= fields.keys():
            if fields:
                missing = sorted({"x", "y", "z"} - fields.keys())
                raise LogError(f"{self.path}: the {what} has no {', '.join(missing)} column; map it with "
                               f"--columns {'cmd_' if role is Role.CMD_POSE else ''}{missing[0]}=NAME")
            return None
        read = [self.column(fields[k], "position") for k in ("x", "y", "z")]
        position = np.column_stack([r[0] for r in read])
        self.notes.append(f"{what}: position from " + _units_note([fields[k] for k in "xyz"], [r[1] for r in read],
                                                                "m"))
        rows = _rows(position) & self.valid_time
        unitless = [fields[k] for k in "xyz" if self.layout.unit_of(fields[k]) not in _UNITS]
        plausible = np.abs(position[np.isfinite(position)])
        plausible = plausible[plausible <= NON_PHYSICAL]  # a corrupted sample is not a unit hint
        peak_m = float(plausible.max()) if plausible.size else 0.0
        if unitless and "position" not in self.options.units and peak_m > 5.0:
            self.notes.append(f"{what}: positions reach {peak_m:.4g} m, large for a robot; if the columns are in "
                              "mm pass --units position=mm")
        if {"qx", "qy", "qz", "qw"} <= fields.keys():
            quat = np.column_stack([self.column(fields[k], "quat")[0] for k in ("qx", "qy", "qz", "qw")])
        elif {"roll", "pitch", "yaw"} <= fields.keys():
            angles = np.column_stack([self.column(fields[k], "euler")[0] for k in ("roll", "pitch", "yaw")])
            quat = np.full((len(angles), 4), np.nan)
            finite = np.isfinite(angles).all(axis=1)
            quat[finite] = euler_to_quaternion(angles[finite])
            used = ", ".join(fields[k] for k in ("roll", "pitch", "yaw"))
            self.notes.append(f"{what}: orientation from roll/pitch/yaw ({used}) "
                              "as extrinsic x-y-z angles (ROS RPY, R = Rz(yaw)·Ry(pitch)·Rx(roll); scipy "
                              "from_euler('xyz')), converted to quaternions")
        else:
            quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(position), 1))
            self.notes.append(f"{what}: no orientation columns; identity orientation assumed")
        stream = self.stream(key, role, np.concatenate([position, quat], axis=1), POSE_COLUMNS, POSE_UNITS,
                             rows=rows)
        if stream is None:
            return None
        quat_xyzw = stream.values[:, 3:7]
        unit_q = normalise_quaternions(str(self.path), stream.topic, quat_xyzw)  # refuses zero quaternions
        norm_error = float(np.abs(np.linalg.norm(quat_xyzw, axis=1) - 1.0).max())
        if norm_error < 1e-12:
            unit_q = quat_xyzw  # already unit: keep the exact values (CSV round trips stay bit-exact)
        elif norm_error > 1e-3:
            self.notes.append(f"{what}: quaternions normalised (norms off by up to {norm_error:.3g})")
        return pose_stream(stream.topic, "csv", role, stream.t_ns, stream.values[:, :3], unit_q,
                           frame_id=stream.frame_id, time_source=self.time_source)


def read_csv(path: Path, options: ReadOptions) -> Run:
    """Read a CSV/TSV log into a :class:`Run` (see the module docstring for the mapping rules).

    Raises
    ------
    LogError
        Unreadable file, no data rows, no time column (without ``options.rate_hz``), unparsable row.
    ConfigError
        Bad ``options.columns`` / ``options.units``.
    """
    path = Path(path)
    _check_units_keys(options)
    layout = _sniff_layout(path)
    plan = _plan_columns(path, layout.names, options)
    notes: list[str] = [*layout.notes]
    table = _load_table(path, layout, plan.time, plan.phase)
    if len(table) == 0:
        raise LogError(f"{path}: no data rows below the header")
    t_ns, time_source = _time_ns(path, table, plan, layout, options, notes)
    notes.extend(plan.notes)
    build = _Builder(path, table, layout, options, t_ns, time_source, notes)
    streams: list[Stream] = []
    for key, role, fields, what in (("pose", Role.POSE, plan.pose, "pose"),
                                    ("cmd_pose", Role.CMD_POSE, plan.cmd, "commanded pose")):
        if (s := build.pose(key, role, fields, what)) is not None:
            streams.append(s)
    if plan.wrench:
        streams.extend(_wrench(build, plan.wrench))
    if plan.joints:
        streams.extend(_joints(build, plan.joints))
    for kind, role, unit in (("stiffness", Role.TRUTH_STIFFNESS, "N/m"), ("damping", Role.TRUTH_DAMPING, "N·s/m")):
        cols = plan.truth.get(kind, {})
        if set(cols) == set(VECTOR_COLUMNS):
            values = np.column_stack([_numeric(path, table, cols[a], layout) for a in VECTOR_COLUMNS])
            rows = _truth_rows(path, layout, [cols[a] for a in VECTOR_COLUMNS], values)
            if (s := build.stream(f"truth_{kind}", role, values, VECTOR_COLUMNS, (unit,) * 3, rows=rows)) is not None:
                streams.append(s)
    if plan.phase:
        streams.extend(_phase(build, plan.phase))
    for key, members in plan.extra.items():
        values = np.column_stack([_numeric(path, table, c, layout) for c, _ in members])
        if (s := build.stream(key, Role.OTHER, values, [n for _, n in members], [""] * len(members))) is not None:
            streams.append(s)
    streams.extend(_others(build, [n for n in layout.names if n not in plan.used()]))
    _note_duplicates(streams, notes)
    metadata = {k: v for k, v in layout.metadata.items() if not k.startswith(META_PREFIX)}
    run = Run(str(path), "csv", tuple(streams), base_frame=layout.metadata.get(f"{META_PREFIX}base_frame", ""),
              tool_frame=layout.metadata.get(f"{META_PREFIX}tool_frame", ""), metadata=metadata,
              notes=tuple(dict.fromkeys(notes)))
    return express_wrench_in_base(run, options)


def _note_duplicates(streams: Sequence[Stream], notes: list[str]) -> None:
    """Say when an extra force/torque group repeats the wrench (SARAFun's left and right objects)."""
    wrench = next((s for s in streams if s.role is Role.WRENCH), None)
    if wrench is None:
        return
    for s in streams:
        if s.role is Role.OTHER and s.values.shape[1] == 3 and len(s) == len(wrench):
            part = wrench.force_n if s.topic.endswith("force") else wrench.torque_nm if s.topic.endswith(
                "torque") else None
            if part is not None and np.array_equal(part, s.values) and np.array_equal(s.t_ns, wrench.t_ns):
                notes.append(f"{s.topic}: identical to the wrench's {s.topic.rpartition('_')[2]} columns")


def _wrench(build: _Builder, fields: Mapping[str, str]) -> list[Stream]:
    missing = [k for k in ("fx", "fy", "fz") if k not in fields]
    if missing:
        raise LogError(f"{build.path}: the wrench has no {', '.join(missing)} column; map it with "
                       f"--columns {missing[0]}=NAME")
    force = [build.column(fields[k], "force") for k in ("fx", "fy", "fz")]
    build.notes.append("wrench: force from " + _units_note([fields[k] for k in ("fx", "fy", "fz")],
                                                          [u for _, u in force], "N"))
    columns = [f[0] for f in force]
    if all(k in fields for k in ("tx", "ty", "tz")):
        torque = [build.column(fields[k], "torque") for k in ("tx", "ty", "tz")]
        if any(not _is_si(u) for _, u in torque):
            build.notes.append("wrench: torque from " + _units_note([fields[k] for k in ("tx", "ty", "tz")],
                                                                   [u for _, u in torque], "N·m"))
        columns += [t[0] for t in torque]
        values = np.column_stack(columns)
        rows = _rows(values[:, :3])
    else:
        values = np.column_stack([*columns, *(np.zeros(len(columns[0])),) * 3])
        rows = _rows(values[:, :3])
        build.notes.append("wrench: no torque columns; torque set to zero")
    stream = build.stream("wrench", Role.WRENCH, values, WRENCH_COLUMNS, WRENCH_UNITS, rows=rows)
    return [stream] if stream is not None else []


def _joints(build: _Builder, joints: Mapping[str, str]) -> list[Stream]:
    units = {"position": "rad", "velocity": "rad/s", "effort": "N·m"}
    names = list(joints)
    values = np.column_stack([_numeric(build.path, build.table, joints[n], build.layout) for n in names])
    stream = build.stream("joint_states", Role.JOINT_STATES, values, names,
                          [units[n.rpartition("/")[2]] for n in names])
    return [stream] if stream is not None else []


def _phase(build: _Builder, column: str) -> list[Stream]:
    text = build.table[column]
    present = text.notna().to_numpy()
    seen = [str(v).strip() for v in text[present]]
    labels = tuple(PHASE_LABELS) + tuple(sorted({s for s in seen if s and s not in PHASE_LABELS}))
    index = {label: float(i) for i, label in enumerate(labels)}
    values = np.full((len(text), 1), np.nan)
    values[present, 0] = [index.get(s, np.nan) for s in seen]
    stream = build.stream("truth_phase", Role.TRUTH_PHASE, values, ("label",), ("",), labels=labels)
    return [stream] if stream is not None else []


def _others(build: _Builder, names: Sequence[str]) -> list[Stream]:
    """Leftover numeric columns, grouped by name prefix (``deformed_x_mm`` .. -> ``csv:deformed``)."""
    groups: dict[str, list[tuple[str, str]]] = {}
    skipped: list[str] = []
    for name in names:
        series = build.table[name]
        if series.dtype.kind not in "fiub":
            skipped.append(name)
            continue
        col = _classify(name)
        if col.quantity:
            # deformed_x_mm -> csv:deformed; objectLeftFx -> csv:object_left_force
            key = col.group if col.quantity == "position" and col.group else "_".join(
                x for x in (col.group, col.quantity) if x)
            label = col.axis
        else:
            key, label = col.group or name, "data"
        groups.setdefault(key, []).append((name, label))
    if skipped:
        build.notes.append(f"non-numeric columns ignored: {', '.join(skipped)}")
    out: list[Stream] = []
    for key, members in groups.items():
        labels = [label for _, label in members]
        if len(set(labels)) != len(labels):
            members = [(n, n) for n, _ in members]
        values, units, converted = [], [], []
        for name, _ in members:
            col = _classify(name)
            quantity = col.quantity if col.quantity and col.unit else ""
            factor, unit = (_unit_factor(build.path, name, quantity, build.options, []) if quantity
                            else (1.0, col.unit))
            values.append(_numeric(build.path, build.table, name, build.layout) * factor)
            units.append(_SI_NAMES.get(_UNITS[unit][0], unit) if unit in _UNITS else unit)
            if factor != 1.0:
                converted.append(f"{name} ({unit} -> {units[-1]})")
        stream = build.stream(key, Role.OTHER, np.column_stack(values), [m[1] for m in members], units)
        if stream is not None:
            out.append(stream)
            if converted:
                build.notes.append(f"{stream.topic}: converted to SI: {', '.join(converted)}")
    return out
