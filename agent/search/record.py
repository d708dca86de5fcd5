"""A flight-log record the search returns for its caller to append."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Record:
    """A flight-log record for the caller to append: `type`, vehicle time, fields."""

    type: str
    t_s: float
    fields: dict = field(default_factory=dict)
