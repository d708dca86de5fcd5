"""Scheduled faults of the scripted vehicle: what they are and when they are active."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

FAULT_KINDS = ("link_drop", "pilot_mode", "deny_command", "ignore_command", "battery_drain",
               "gps_jump", "gas_freeze", "gas_spike", "gas_nan", "gas_stop")


@dataclass
class Fault:
    """A scheduled fault, active for vehicle time ``[t_s, t_s + duration_s)``.

    Kinds and params:
      - ``link_drop``: nothing sent or received.
      - ``pilot_mode``: at ``t_s`` switch to ``params["mode"]`` (native name, e.g. "POSCTL",
        "LOITER"), as a pilot with a transmitter would (one shot).
      - ``deny_command`` / ``ignore_command``: ``params["command"]`` (MAV_CMD id) is DENIED /
        not acknowledged at all.
      - ``battery_drain``: at ``t_s`` drop the battery by ``params["pct"]`` (one shot).
      - ``gps_jump``: reported position offset by ``params["east_m"]``, ``params["north_m"]``;
        the controller steers the reported position (as an autopilot trusting a bad GPS
        does), so the vehicle itself moves by minus the offset.
      - ``gas_freeze`` (repeat the last value), ``gas_spike`` (add ``params["value"]``),
        ``gas_nan`` (report NaN), ``gas_stop`` (send nothing).

    ``relative_to: takeoff`` counts ``t_s`` from the first take-off, ``goto:N`` from the N-th
    accepted goto (the agent's start time on the vehicle clock is not known in advance).
    """

    kind: str
    t_s: float
    duration_s: float = math.inf
    params: dict[str, Any] = field(default_factory=dict)
    # "boot": t_s on the vehicle clock; "takeoff": after the first take-off; "goto:N": after
    # the N-th goto (DO_REPOSITION) the vehicle accepted
    relative_to: str = "boot"

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {self.kind!r}: use one of {', '.join(FAULT_KINDS)}")

    def start(self, marks: dict[str, float] | None = None) -> float:
        """Vehicle time the fault starts (inf while its reference event has not happened)."""
        if self.relative_to == "boot":
            return self.t_s
        ok = self.relative_to == "takeoff" or (self.relative_to.startswith("goto:")
                                               and self.relative_to[5:].isdigit())
        if not ok:
            raise ValueError(f"fault relative_to {self.relative_to!r}: use boot, takeoff or "
                             "goto:N")
        t0 = (marks or {}).get(self.relative_to)
        return math.inf if t0 is None else t0 + self.t_s

    def active(self, t_s: float, marks: dict[str, float] | None = None) -> bool:
        t0 = self.start(marks)
        return t0 <= t_s < t0 + self.duration_s


class FaultSchedule:
    """The faults of one vehicle and the reference events (take-off, N-th goto) they count
    from. Not thread-safe: the vehicle calls it under its own lock."""

    def __init__(self, faults: list[Fault] | None = None) -> None:
        self.faults: list[Fault] = list(faults or [])
        self.marks: dict[str, float] = {}
        self.n_goto = 0
        self._fired: set[int] = set()

    def add(self, fault: Fault) -> None:
        self.faults.append(fault)

    def mark_takeoff(self, t_s: float) -> None:
        self.marks.setdefault("takeoff", t_s)

    def mark_goto(self, t_s: float) -> None:
        self.n_goto += 1
        self.marks[f"goto:{self.n_goto}"] = t_s

    def active(self, kind: str, t_s: float) -> Fault | None:
        """The first fault of this kind active at t_s, or None."""
        for f in self.faults:
            if f.kind == kind and f.active(t_s, self.marks):
                return f
        return None

    def command_fault(self, command: int, t_s: float) -> Fault | None:
        """An active deny_command / ignore_command fault for this MAV_CMD id, or None."""
        for f in self.faults:
            if (f.kind in ("deny_command", "ignore_command") and f.params.get("command") == command
                    and f.active(t_s, self.marks)):
                return f
        return None

    def due_one_shots(self, t_s: float) -> list[Fault]:
        """pilot_mode and battery_drain faults whose time has come, each returned once."""
        due = []
        for i, f in enumerate(self.faults):
            if f.kind in ("pilot_mode", "battery_drain") and i not in self._fired \
                    and t_s >= f.start(self.marks):
                self._fired.add(i)
                due.append(f)
        return due

    def gps_offset(self, t_s: float) -> tuple[float, float]:
        """(east, north) m added to the reported position by an active gps_jump."""
        f = self.active("gps_jump", t_s)
        if f is None:
            return 0.0, 0.0
        return float(f.params.get("east_m", 0.0)), float(f.params.get("north_m", 0.0))
