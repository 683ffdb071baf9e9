"""Numbers with a unit, as typed on the command line: ``3mm``, ``0.5N``, ``10ms``, ``2kN/m`` -> SI floats.

Pure standard library (the CLI parses options with it before anything heavy is imported).  A bare
number is read in the quantity's SI unit, so ``--deformation 0.003`` and ``--deformation 3mm``
are the same; a unit of another quantity (``3N`` for a length) is refused.
"""

from __future__ import annotations

import math
import re

# quantity -> (SI unit, {unit as shown -> factor to the SI unit}, an example for messages);
# units are matched without regard to case (no two units of one quantity differ only in case)
QUANTITIES: dict[str, tuple[str, dict[str, float], str]] = {
    "length": ("m", {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "in": 0.0254}, "0.003 or 3mm"),
    "force": ("N", {"N": 1.0, "mN": 1e-3, "kN": 1e3}, "0.5 or 0.5N or 500mN"),
    "time": ("s", {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "min": 60.0}, "0.01 or 10ms"),
    "stiffness": ("N/m", {"N/m": 1.0, "kN/m": 1e3, "N/mm": 1e3}, "1000 or 1000N/m or 1kN/m"),
    "gain": ("1", {}, "0.05"),
}

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def parse_quantity(text: str, quantity: str) -> float:
    """``text`` (a number, optionally followed by a unit of ``quantity``) in SI units.

    Parameters
    ----------
    text : e.g. ``"3mm"``, ``"3 mm"``, ``"0.003"`` (SI), ``"1e-3 m"``
    quantity : a key of :data:`QUANTITIES`

    Raises
    ------
    ValueError
        Not a finite number, or a unit that is not one of ``quantity``'s (the message says which are).
    """
    unit_si, factors, example = QUANTITIES[quantity]
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(f"{text!r} is not a number (for example {example})")
    number, unit = float(match.group(1)), match.group(2).replace(" ", "")
    factor = 1.0 if not unit else {u.lower(): f for u, f in factors.items()}.get(unit.lower())
    if factor is None:
        known = ", ".join(dict.fromkeys(u for u in factors if u != "µs" and u != "µm"))
        raise ValueError(f"{text!r}: {unit!r} is not a unit of {quantity} "
                         + (f"(use {known}, or a bare number in {unit_si})" if known else "(give a bare number)"))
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
