"""Which of a reader's notes change a result, so that every command shows them (``info`` shows all).

The readers note everything they assumed or repaired (``Run.notes``).  Most is bookkeeping ("time
from column 't_ns' in ns (from its name)"); some decides what the numbers mean: a unit or a frame
guessed, a value range no robot reaches, a file cut short, an option that had no effect, one
candidate stream taken among several.  A stiffness computed from millimetres read as metres is
wrong by 10³, so those notes go to stderr from ``estimate``, ``segment``, ``view`` and ``batch`` too.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from deftrack_cli.model import WARNING_PREFIX

# What makes a note matter, matched anywhere in it (the readers' wording; tests pin each kind)
_MATTERS = re.compile("|".join((
    r"\bassumed\b",  # a unit, quaternion order or orientation the log does not state
    r"\bguessed\b",  # a time unit from the magnitude or step of the values
    r"large for a robot",  # positions beyond any arm's reach: probably mm read as m
    r"\btruncated\b",  # part of the file could not be read
    r"^--[a-z-]+\b.*\bignored\b",  # an option that had no effect
    r"\bmetadata ignored\b",
    r"because the log does not say",  # the wrench frame
    r"\btaken as the tool\b|\bbut \S+ is used\b|\bchosen because\b",  # one candidate among several
    r"non-physical values",  # corrupted samples dropped
)))


def notes_that_matter(notes: Sequence[str]) -> list[str]:
    """The notes of :attr:`deftrack_cli.model.Run.notes` that change what a command computes, in order:
    those a reader marked as warnings (:data:`~deftrack_cli.model.WARNING_PREFIX`, without it) and those
    of the kinds above."""
    return [note.removeprefix(WARNING_PREFIX) for note in notes
            if note.startswith(WARNING_PREFIX) or _MATTERS.search(note)]
