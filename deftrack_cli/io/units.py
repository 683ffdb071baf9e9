"""Units a log may be recorded in, their factors to SI, and the ``--units`` overrides (CSV and bag fields).

Shared by the CSV reader (units from column names, ``--units``) and the fields named with
``--pose-topic TOPIC:FIELDS`` / ``--wrench-topic TOPIC:FIELDS`` (``--units``).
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
