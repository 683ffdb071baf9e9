"""Visual output: Rerun recordings (``rerun_view``) and the static Fig. 8 figure (``plot``).

This package module holds only what both share — colours and the phase interval shape — so
that the Rerun viewer and the matplotlib figure look the same.  It imports neither rerun nor
matplotlib; the two submodules import them lazily, inside their functions.
"""

from __future__ import annotations

from typing import Protocol

from deftrack_cli.model import PHASE_LABELS

RGB = tuple[int, int, int]

# Task phases A-D (paper Sec. IV).  C is grey like the "gray lines" of the paper's Fig. 8, where
# the roto-translation makes the estimate unreliable.
PHASE_COLORS: dict[str, RGB] = {
    "A": (76, 114, 176),  # approach in free space: blue
    "B": (85, 168, 104),  # exploration + stiffness estimation: green
    "C": (140, 140, 140),  # insertion: grey
    "D": (221, 132, 82),  # after assembly, tracking: orange
}
UNKNOWN_PHASE_COLOR: RGB = (200, 200, 200)

# Base-frame axes x, y, z: the usual red, green, blue.
AXIS_NAMES: tuple[str, str, str] = ("x", "y", "z")
AXIS_COLORS: dict[str, RGB] = {"x": (214, 39, 40), "y": (44, 160, 44), "z": (31, 119, 180)}

# Commanded / desired / truth lines: the axis colour blended towards white (rerun has no dashes).
LIGHT_BLEND = 0.55

assert tuple(PHASE_COLORS) == PHASE_LABELS


class PhaseLike(Protocol):
    """What the viewers need of a phase interval (deftrack_cli.phases produces these)."""

    @property
    def phase(self) -> str: ...  # "A".."D"

    @property
    def start_ns(self) -> int: ...

    @property
    def end_ns(self) -> int | None: ...  # None: still running at the end of the log

    @property
    def evidence(self) -> str: ...


def phase_color(label: str) -> RGB:
    """RGB 0-255 of a phase label, a light grey for labels other than A-D."""
    return PHASE_COLORS.get(label, UNKNOWN_PHASE_COLOR)


def lighten(color: RGB, amount: float = LIGHT_BLEND) -> RGB:
    """Blend ``color`` towards white by ``amount`` in [0, 1]."""
    r, g, b = (round(c + (255 - c) * amount) for c in color)
    return (r, g, b)


def darken(color: RGB, amount: float = 0.45) -> RGB:
    """Blend ``color`` towards black by ``amount`` in [0, 1]."""
    r, g, b = (round(c * (1.0 - amount)) for c in color)
    return (r, g, b)


def hex_color(color: RGB) -> str:
    """``#rrggbb`` for matplotlib."""
    return "#{:02x}{:02x}{:02x}".format(*color)
