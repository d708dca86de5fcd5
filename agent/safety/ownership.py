"""Whose vehicle is it: the agent's, or the pilot's (pure; vehicle clock).

The agent knows exactly which modes its last command leads to (`expect`). Until the vehicle
first reports one of them, the modes that were the agent's before the command are still
accepted for `lag_s` of vehicle time after the command was acknowledged (mode telemetry
lags commands), and until at least `MIN_HEARTBEATS` autopilot HEARTBEATs arrived after
the acknowledgement still showing it (a heartbeat sent after the change shows the new
mode; counting them keeps a link delayed by a busy machine from reading as a refusal).
Any other mode, at any time, is someone else's: the pilot (or the
autopilot's own failsafe) has the vehicle, and the agent sends nothing more.
"""

from __future__ import annotations

from dataclasses import dataclass

MIN_HEARTBEATS = 2  # heartbeats after the ack that must still show the old mode


@dataclass
class ModeOwnership:
    lag_s: float = 3.0
    own: frozenset[str] = frozenset()  # the modes the last command leads to
    before: frozenset[str] = frozenset()  # accepted until one of `own` is seen (bounded)
    t_ack_s: float | None = None  # vehicle time the last command was acknowledged
    hb_ack: int | None = None  # heartbeats received by then (None: not counted)
    active: bool = False  # False before arming: nothing is the agent's yet

    def commanded(self, expect: frozenset[str], t_ack_s: float,
                  current: str | None = None, heartbeats: int | None = None) -> None:
        """A command leading to one of `expect` was acknowledged at `t_ack_s`. `current`
        (the mode at that moment) is carried over only while nothing was the agent's yet
        (arming and taking off from a mode the agent never set)."""
        carried = self.own | self.before if self.active else frozenset(
            {current} if current else ())
        self.before = carried - expect
        self.own = frozenset(expect)
        self.t_ack_s = t_ack_s
        self.hb_ack = heartbeats
        self.active = True

    def check(self, mode: str | None, t_s: float, heartbeats: int | None = None
              ) -> str | None:
        """None while `mode` (at vehicle time `t_s`, `heartbeats` received so far) is the
        agent's; else the reason it is not. An unknown mode (no heartbeat yet) is not
        judged."""
        if not self.active or mode is None:
            return None
        if mode in self.own:
            self.before = frozenset()
            return None
        if mode in self.before and self.t_ack_s is not None and (
                t_s - self.t_ack_s <= self.lag_s or (
                    heartbeats is not None and self.hb_ack is not None
                    and heartbeats - self.hb_ack < MIN_HEARTBEATS)):
            return None
        if mode in self.before:
            return (f"the vehicle stayed in {mode} for over {self.lag_s:.0f} s (and "
                    f"{MIN_HEARTBEATS} heartbeats) after the agent asked for "
                    f"{'/'.join(sorted(self.own))}")
        return (f"flight mode changed to {mode}, which the agent did not command (its mode: "
                f"{'/'.join(sorted(self.own))})")
