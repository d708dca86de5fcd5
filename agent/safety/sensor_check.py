"""Gas-reading validation: every reading is accepted or rejected with a reason, counted.

Rejected: another sensor's name (``name``), NaN or infinite (``not_finite``), under
``sensor.min_value`` or over ``sensor.max_value`` (``out_of_range``, negative included with
the default min 0), or the same value ``sensor.stuck_count`` times in a row and after
(``stuck``: the first readings of a frozen run look like real ones and are kept), or from
another sender than the first one seen (``other_sender``: two sensors of one name would
be one garbled series; the first sender's readings are used, the other's refused). Stale:
no new reading for ``sensor.stale_timeout_s`` of vehicle time; dead: stale for
``sensor.dead_timeout_s``. Pure: no I/O, the caller logs.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field


@dataclass
class SensorCheck:
    name: str
    min_value: float
    max_value: float
    stuck_count: int
    stale_timeout_s: float
    dead_timeout_s: float
    rejected: Counter = field(default_factory=Counter)
    accepted: int = 0
    _last_value: float | None = None
    _run: int = 0
    _last_t: float | None = None  # vehicle time of the last reading of this sensor
    source: str | None = None  # the sender whose readings are used (the first one seen)
    ignored: Counter = field(default_factory=Counter)  # other senders' readings, by sender

    @classmethod
    def from_config(cls, sen) -> SensorCheck:
        return cls(sen.name, sen.min_value, sen.max_value, sen.stuck_count,
                   sen.stale_timeout_s, sen.dead_timeout_s)

    def note_source(self, name: str, source: str) -> bool:
        """Take note of a reading's sender (the first one of this name is the sensor); True
        the first time a reading of this name comes from another sender."""
        if name != self.name:
            return False
        if self.source is None:
            self.source = source
        if source == self.source:
            return False
        self.ignored[source] += 1
        return self.ignored[source] == 1

    def check(self, t_s: float, name: str, value: float, source: str = "") -> str | None:
        """None = valid, else the reason it is rejected (also counted)."""
        reason = self._reason(t_s, name, value, source)
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] += 1
        return reason

    def _reason(self, t_s: float, name: str, value: float, source: str) -> str | None:
        if name != self.name:
            return "name"
        if self.source is None:
            self.source = source
        if source != self.source:
            return "other_sender"
        self._last_t = t_s if self._last_t is None else max(self._last_t, t_s)
        if not math.isfinite(value):
            self._last_value, self._run = None, 0
            return "not_finite"
        if value == self._last_value:
            self._run += 1
        else:
            self._last_value, self._run = value, 1
        if self._run >= self.stuck_count:
            return "stuck"
        if not self.min_value <= value <= self.max_value:
            return "out_of_range"
        return None

    def seen(self, t_s: float, name: str, source: str = "") -> None:
        """A reading that is not checked (in transit) still shows the sensor is alive."""
        if name == self.name and self.source is None:
            self.source = source
        if name == self.name and source == self.source:
            self._last_t = t_s if self._last_t is None else max(self._last_t, t_s)

    def restart(self, t_s: float) -> None:
        """Restart the staleness clock (at connection, after a link outage: readings that
        never reached us say nothing about the sensor)."""
        self._last_t = t_s

    def silent_s(self, now_s: float) -> float:
        """Vehicle seconds since the last reading of this sensor (valid or not)."""
        return 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)

    def stale(self, now_s: float) -> bool:
        return self.silent_s(now_s) > self.stale_timeout_s

    def dead(self, now_s: float) -> bool:
        return self.silent_s(now_s) > self.dead_timeout_s

    def counts(self) -> dict:
        return {"accepted": self.accepted, **dict(self.rejected)}
