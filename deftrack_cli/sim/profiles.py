"""Time profiles of the simulated environment's stiffness K_e(t) and damping D_e(t) (eq. (6)).

A profile string is parsed once into a :class:`Profile`; evaluating it is pure and vectorised:
``profile(t_s)`` with ``t_s`` of shape (N,) seconds returns an (N, 3) array, one column per base
axis x, y, z (N/m for stiffness, N·s/m for damping).

Grammar (``K`` values in N/m or N·s/m, ``T`` in s since the start of the run)::

    const:K                      constant
    step:K0,K1@T1,K2@T2,...      K0, then K1 from T1, K2 from T2, ... (increasing times)
    ramp:K0,K1@T1-T2,...         K0, linear to K1 between T1 and T2, then held, ...
    sine:K0,AMP,FREQ_HZ          K0 + AMP·sin(2π·FREQ_HZ·t), AMP < K0
    operator:SEED[,K0[,REL]]     band-limited random variation (0.05-0.6 Hz) of relative size
                                 REL (default 0.3) around K0, like a person holding the part
    FILE.csv                     columns time_s and one value column (or x, y, z), interpolated
    x=...;y=...;z=...            one of the above per axis (an axis left out gets the default)
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import numpy as np
import numpy.typing as npt

from deftrack_cli.errors import ConfigError

FloatArray = npt.NDArray[np.float64]
AxisFunction = Callable[[FloatArray], FloatArray]

GRAMMAR = ("const:K, step:K0,K1@T1,K2@T2..., ramp:K0,K1@T1-T2..., sine:K0,AMP,FREQ_HZ, "
           "operator:SEED[,K0[,REL]], a CSV file with time_s and value (or x,y,z) columns, "
           "or per axis x=...;y=...;z=...")

# Levels used by `operator:` without K0 and by axes left out of a per-axis profile.
DEFAULT_LEVEL = {"stiffness": 2000.0, "damping": 20.0}
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Profile:
    """A parsed per-axis profile; call it with times (N,) s to get values (N, 3)."""

    text: str
    quantity: str
    axis_functions: tuple[AxisFunction, AxisFunction, AxisFunction]

    def __call__(self, t_s: npt.ArrayLike) -> FloatArray:
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        out = np.empty((t.shape[0], 3))
        for axis, func in enumerate(self.axis_functions):
            out[:, axis] = func(t)
        return out

    def at(self, t_s: float) -> FloatArray:
        """Value at one time, shape (3,)."""
        row: FloatArray = self(np.array([t_s]))[0]
        return row


def parse_profile(text: str, quantity: str = "stiffness", *, base_dir: Path | None = None) -> Profile:
    """Parse a profile string (grammar in the module docstring).

    Parameters
    ----------
    text : str
        The profile, e.g. ``"step:1000,3000@2"`` or ``"x=const:800;z=operator:3"``.
    quantity : "stiffness" or "damping"
        Chooses the default level and whether zero is allowed (damping may be 0).
    base_dir : Path, optional
        Directory relative CSV paths are resolved against (current directory by default).

    Raises
    ------
    ConfigError
        The string does not follow the grammar, or a value is out of range.
    """
    if quantity not in DEFAULT_LEVEL:
        raise ValueError(f"unknown quantity {quantity!r}")
    text = text.strip()
    default = _const(DEFAULT_LEVEL[quantity])
    funcs: list[AxisFunction]
    if "=" in text and re.match(r"^\s*[xyzXYZ]\s*=", text):
        funcs = [default, default, default]
        seen: set[str] = set()
        for part in filter(None, (p.strip() for p in text.split(";"))):
            axis, sep, spec = part.partition("=")
            axis = axis.strip().lower()
            if not sep or axis not in AXES or axis in seen:
                _fail(text, quantity, f"per-axis items must be x=..., y=..., z=... each at most once (got {part!r})")
            seen.add(axis)
            funcs[AXES.index(axis)] = _parse_axis(spec.strip(), text, quantity, base_dir)[0]
        if not seen:
            _fail(text, quantity, "no axis given")
    else:
        funcs = _parse_axis(text, text, quantity, base_dir)
    return Profile(text=text, quantity=quantity, axis_functions=(funcs[0], funcs[1], funcs[2]))


def _fail(text: str, quantity: str, why: str) -> NoReturn:
    raise ConfigError(f"bad {quantity} profile {text!r}: {why}; the grammar is {GRAMMAR}")


def _numbers(args: str, text: str, quantity: str) -> list[float]:
    try:
        values = [float(a) for a in args.split(",")]
    except ValueError:
        _fail(text, quantity, f"{args!r} is not a comma-separated list of numbers")
    if not all(math.isfinite(v) for v in values):
        _fail(text, quantity, "values must be finite")
    return values


def _check_level(value: float, text: str, quantity: str) -> float:
    if quantity == "stiffness" and not value > 0:
        _fail(text, quantity, f"stiffness must be positive, got {value:g}")
    if quantity == "damping" and value < 0:
        _fail(text, quantity, f"damping must not be negative, got {value:g}")
    return value


def _const(value: float) -> AxisFunction:
    return lambda t: np.full(t.shape, value)


def _parse_axis(spec: str, text: str, quantity: str, base_dir: Path | None) -> list[AxisFunction]:
    """One profile (not per-axis); returns the function for x, y, z (CSVs may differ per axis)."""
    kind, sep, args = spec.partition(":")
    kind = kind.strip().lower()
    if not sep:
        path = Path(spec)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        if spec.lower().endswith((".csv", ".tsv", ".txt")) or path.is_file():
            return _csv_profile(path, text, quantity)
        _fail(text, quantity, f"{spec!r} has no kind: prefix and is not an existing CSV file")
    if kind == "const":
        values = _numbers(args, text, quantity)
        if len(values) != 1:
            _fail(text, quantity, "const takes one value")
        f = _const(_check_level(values[0], text, quantity))
    elif kind == "step":
        f = _step(args, text, quantity)
    elif kind == "ramp":
        f = _ramp(args, text, quantity)
    elif kind == "sine":
        values = _numbers(args, text, quantity)
        if len(values) != 3:
            _fail(text, quantity, "sine takes K0,AMP,FREQ_HZ")
        level, amp, freq = values
        _check_level(level, text, quantity)
        if (abs(amp) >= level and quantity == "stiffness") or abs(amp) > level:
            _fail(text, quantity, f"the amplitude {amp:g} must be smaller than the mean {level:g}")
        if freq < 0:
            _fail(text, quantity, "the frequency must not be negative")
        f = _sine(level, amp, freq)
    elif kind == "operator":
        f = _operator(args, text, quantity)
    else:
        _fail(text, quantity, f"unknown kind {kind!r}")
    return [f, f, f]


def _step(args: str, text: str, quantity: str) -> AxisFunction:
    items = [a.strip() for a in args.split(",")]
    level0 = _check_level(_numbers(items[0], text, quantity)[0], text, quantity)
    levels, times = [level0], []
    for item in items[1:]:
        value, at, when = item.partition("@")
        if not at:
            _fail(text, quantity, f"step items after K0 must be K@T (got {item!r})")
        levels.append(_check_level(_numbers(value, text, quantity)[0], text, quantity))
        times.append(_numbers(when, text, quantity)[0])
    if len(levels) < 2:
        _fail(text, quantity, "step needs at least one K@T change")
    if bool(np.any(np.diff(times) <= 0)) or times[0] < 0:
        _fail(text, quantity, "step times must be non-negative and increasing")
    t_arr, k_arr = np.array(times), np.array(levels)
    return lambda t: k_arr[np.searchsorted(t_arr, t, side="right")]


def _ramp(args: str, text: str, quantity: str) -> AxisFunction:
    items = [a.strip() for a in args.split(",")]
    level0 = _check_level(_numbers(items[0], text, quantity)[0], text, quantity)
    knots_t, knots_k = [], []
    previous = level0
    for item in items[1:]:
        value, at, span = item.partition("@")
        start, dash, end = span.partition("-")
        if not at or not dash:
            _fail(text, quantity, f"ramp items after K0 must be K@T1-T2 (got {item!r})")
        level = _check_level(_numbers(value, text, quantity)[0], text, quantity)
        t1, t2 = _numbers(start, text, quantity)[0], _numbers(end, text, quantity)[0]
        knots_t += [t1, t2]
        knots_k += [previous, level]
        previous = level
    if not knots_t:
        _fail(text, quantity, "ramp needs at least one K@T1-T2 segment")
    if knots_t[0] < 0 or bool(np.any(np.diff(knots_t) <= 0)):
        _fail(text, quantity, "ramp times must be non-negative, each T2 after its T1 and segments in order")
    t_arr, k_arr = np.array(knots_t), np.array(knots_k)
    return lambda t: np.interp(t, t_arr, k_arr)


def _sine(level: float, amp: float, freq_hz: float) -> AxisFunction:
    omega = 2.0 * math.pi * freq_hz
    return lambda t: level + amp * np.sin(omega * t)


def _operator(args: str, text: str, quantity: str) -> AxisFunction:
    """Band-limited random variation: a sum of sines with random frequencies in 0.05-0.6 Hz."""
    values = _numbers(args, text, quantity)
    if not 1 <= len(values) <= 3 or values[0] != int(values[0]) or values[0] < 0:
        _fail(text, quantity, "operator takes a non-negative integer SEED, then optionally K0 and REL")
    seed = int(values[0])
    level = _check_level(values[1], text, quantity) if len(values) > 1 else DEFAULT_LEVEL[quantity]
    rel = values[2] if len(values) > 2 else 0.3
    if not 0 <= rel < 0.9:
        _fail(text, quantity, f"the relative variation REL must be in [0, 0.9), got {rel:g}")
    rng = np.random.default_rng(seed)
    n = 6
    freqs = rng.uniform(0.05, 0.6, n)
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    weights = rng.uniform(0.5, 1.0, n) / np.arange(1, n + 1) ** 0.5
    weights *= rel / weights.sum()  # |variation| <= rel: the value stays positive
    omegas = 2.0 * math.pi * freqs

    def func(t: FloatArray) -> FloatArray:
        wave: FloatArray = np.sin(np.multiply.outer(t, omegas) + phases) @ weights
        return level * (1.0 + wave)

    return func


def _csv_profile(path: Path, text: str, quantity: str) -> list[AxisFunction]:
    """Read ``time_s`` plus one value column (or x, y, z columns); linear interpolation, ends held."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = [r for r in csv.reader(handle) if r and not r[0].lstrip().startswith("#")]
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the {quantity} profile CSV ({err.strerror}); the grammar is "
                          f"{GRAMMAR}") from None
    if len(rows) < 2:
        raise ConfigError(f"{path}: the {quantity} profile CSV needs a header (time_s and a value column, or "
                          "x,y,z) and at least one row")
    header = [h.strip().lower() for h in rows[0]]
    if "time_s" not in header:
        raise ConfigError(f"{path}: the {quantity} profile CSV has no time_s column (header: {', '.join(header)})")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=np.float64)
    except ValueError:
        raise ConfigError(f"{path}: the {quantity} profile CSV has a non-numeric value; every row after the "
                          "header must be numbers") from None
    if data.ndim != 2 or data.shape[1] != len(header) or not np.isfinite(data).all():
        raise ConfigError(f"{path}: every row of the {quantity} profile CSV must have {len(header)} finite numbers")
    t_col = data[:, header.index("time_s")]
    if np.any(np.diff(t_col) <= 0):
        raise ConfigError(f"{path}: time_s in the {quantity} profile CSV must be strictly increasing")
    others = [h for h in header if h != "time_s"]
    if all(a in header for a in AXES):
        columns = [data[:, header.index(a)] for a in AXES]
    elif len(others) == 1:
        columns = [data[:, header.index(others[0])]] * 3
    else:
        raise ConfigError(f"{path}: the {quantity} profile CSV must have time_s and one value column "
                          f"(e.g. {quantity}_n_per_m) or columns x, y, z; found {', '.join(header)}")
    for col in columns:
        _check_level(float(col.min()), str(path), quantity)

    def interp(col: FloatArray) -> AxisFunction:
        return lambda t: np.interp(t, t_col, col)

    return [interp(columns[0]), interp(columns[1]), interp(columns[2])]

