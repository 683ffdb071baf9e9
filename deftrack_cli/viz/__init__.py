"""Visual output: Rerun recordings (``rerun_view``) and the static Fig. 8 figure (``plot``).

This package module holds only what both share — colours and the phase interval shape — so
that the Rerun viewer and the matplotlib figure look the same.  It imports neither rerun nor
matplotlib; the two submodules import them lazily, inside their functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from deftrack_cli.io.units import parse_quantity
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


@dataclass(frozen=True)
class FigureOptions:
    """How the Fig. 8 figure is drawn: ``--plot-size`` and ``--time-window``.

    Parameters
    ----------
    size_in : (width, height) in inches, or None for the default size
    time_window_s : (start, end) in s since the run's first sample, either None for open, or None
        for the whole run
    """

    size_in: tuple[float, float] | None = None
    time_window_s: tuple[float | None, float | None] | None = None


def parse_plot_size(text: str) -> tuple[float, float]:
    """``WIDTHxHEIGHT`` in inches, or with a unit on either (``3.5x2.6``, ``88mmx70mm``, ``17cmx12cm``).

    Raises ValueError saying what was expected.
    """
    width, sep, height = text.lower().partition("x")
    if not sep or not width.strip() or not height.strip():
        raise ValueError(f"{text!r}: give the size as WIDTHxHEIGHT, in inches or with a unit "
                         "(3.5x2.6, 88mmx66mm)")
    sizes = []
    for part in (width, height):
        part = part.strip()
        value_m = parse_quantity(part, "length")
        inches = float(part) if _bare_number(part) else value_m / 0.0254
        if not 0.5 <= inches <= 50:
            raise ValueError(f"{text!r}: each side must be between 0.5 and 50 inches (1.3-127 cm)")
        sizes.append(inches)
    return sizes[0], sizes[1]


def parse_time_window(text: str) -> tuple[float | None, float | None]:
    """``START:END`` in s since the start of the run, a unit allowed, either side empty for open
    (``2:6``, ``2s:6.5s``, ``:10``, ``1500ms:``).

    Raises ValueError saying what was expected.
    """
    start_text, sep, end_text = text.partition(":")
    if not sep or not (start_text.strip() or end_text.strip()):
        raise ValueError(f"{text!r}: give the window as START:END in s since the start of the run (2:6, :10, 3:)")
    start = parse_quantity(start_text, "time") if start_text.strip() else None
    end = parse_quantity(end_text, "time") if end_text.strip() else None
    if start is not None and end is not None and not end > start:
        raise ValueError(f"{text!r}: the end of the window must come after its start")
    return start, end


def _bare_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
