"""Self-checks: findings that turn a doubtful number into a warning with a stable code.

Each finding is a :class:`Check`: a short code that scripts can match (``sliding``,
``rest-position-inconsistent``, ...), the axis it concerns (or None) and one sentence for people.
``estimate`` prints them on stderr and lists them under ``checks`` in the summary.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Check:
    """One self-check finding: ``code`` (stable, kebab-case), ``message`` (a sentence), ``axis`` (x/y/z or None)."""

    code: str
    message: str
    axis: str | None = None

    def as_dict(self) -> dict[str, str | None]:
        return {"code": self.code, "axis": self.axis, "message": self.message}
