"""Units a log may be recorded in, their factors to SI, and the ``--units`` overrides (CSV and bag fields).

Shared by the CSV reader (units from column names, ``--units``) and the fields named with
``--pose-topic TOPIC:FIELDS`` / ``--wrench-topic TOPIC:FIELDS`` (``--units``), and by the options
that take a number with a unit (``--deformation 3mm``, ``--duration 2min``: :func:`parse_quantity`).
Standard library only (the command line parses its options with it).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

from deftrack_cli.errors import ConfigError

# unit token -> (quantity family, factor to SI)
UNITS: dict[str, tuple[str, float]] = {
    "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2), "um": ("length", 1e-6),
    "n": ("force", 1.0), "kn": ("force", 1e3), "mn": ("force", 1e-3),
    "nm": ("torque", 1.0), "n_m": ("torque", 1.0), "nmm": ("torque", 1e-3), "n_mm": ("torque", 1e-3),
    "rad": ("angle", 1.0), "radian": ("angle", 1.0), "radians": ("angle", 1.0),
    "deg": ("angle", math.pi / 180), "degree": ("angle", math.pi / 180), "degrees": ("angle", math.pi / 180),
    "s": ("time", 1.0), "sec": ("time", 1.0), "ms": ("time", 1e-3), "us": ("time", 1e-6), "ns": ("time", 1e-9),
}
SI_NAMES = {"length": "m", "force": "N", "torque": "N·m", "angle": "rad", "time": "s"}
OVERRIDE_FAMILY = {"position": "length", "force": "force", "torque": "torque", "angle": "angle", "time": "time"}


def unit_override(units: Mapping[str, str], family: str) -> tuple[float, str] | None:
    """Factor to SI and the unit as given, when ``--units`` names one for ``family``; else None.

    Raises
    ------
    ConfigError
        The unit given is not a unit of that quantity.
    """
    override = next((v for k, v in units.items() if OVERRIDE_FAMILY.get(k) == family), None)
    if override is None:
        return None
    token = re.sub(r"[\s·*.]+", "", override).lower()
    if token not in UNITS or UNITS[token][0] != family:
        raise ConfigError(f"--units: {override!r} is not a unit of {family}")
    return UNITS[token][1], override


# Units a number on the command line may carry besides those of a log (same token rules: lower case)
COMMAND_LINE_UNITS: dict[str, tuple[str, float]] = {
    "µm": ("length", 1e-6), "in": ("length", 0.0254), "µs": ("time", 1e-6), "min": ("time", 60.0),
    "n/m": ("stiffness", 1.0), "kn/m": ("stiffness", 1e3), "n/mm": ("stiffness", 1e3),
}
# quantity -> (SI unit, units to offer in a message, an example)
QUANTITIES: dict[str, tuple[str, str, str]] = {
    "length": ("m", "m, cm, mm, um", "0.003 or 3mm"),
    "force": ("N", "N, mN, kN", "0.5 or 0.5N or 500mN"),
    "time": ("s", "s, ms, us, min", "0.01 or 10ms"),
    "stiffness": ("N/m", "N/m, kN/m, N/mm", "1000 or 1000N/m or 1kN/m"),
    "gain": ("1", "", "0.05"),
}

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def parse_quantity(text: str, quantity: str) -> float:
    """``text`` (a number, optionally followed by a unit of ``quantity``) in SI units.

    Parameters
    ----------
    text : e.g. ``"3mm"``, ``"3 mm"``, ``"0.003"`` (a bare number is SI), ``"1e-3 m"``
    quantity : a key of :data:`QUANTITIES`

    Raises
    ------
    ValueError
        Not a finite number, or a unit that is not one of ``quantity``'s (the message says which are).
    """
    unit_si, offered, example = QUANTITIES[quantity]
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(f"{text!r} is not a number (for example {example})")
    number, unit = float(match.group(1)), match.group(2).replace(" ", "")
    factor = 1.0
    if unit:
        family, factor = UNITS.get(unit.lower()) or COMMAND_LINE_UNITS.get(unit.lower()) or ("", math.nan)
        if family != quantity:
            hint = f"(use {offered}, or a bare number in {unit_si})" if offered else "(give a bare number)"
            raise ValueError(f"{text!r}: {unit!r} is not a unit of {quantity} {hint}")
    value = number * factor
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite number")
    return value


def parse_vector3(text: str, quantity: str) -> tuple[float, float, float]:
    """One value for all three axes (``"0.05"``) or three separated by commas (``"800,800,1.2kN/m"``)."""
    parts = text.split(",")
    if len(parts) not in (1, 3) or any(not p.strip() for p in parts):
        raise ValueError(f"{text!r}: give one value for x, y and z, or three separated by commas "
                         f"(for example {QUANTITIES[quantity][2]})")
    values = [parse_quantity(p, quantity) for p in parts]
    x, y, z = values * 3 if len(values) == 1 else values
    return x, y, z
