"""Live terminal display while flying: link, phase, position, last reading, estimate.

On a terminal it redraws one status line in place (at most 5 times a second of wall
time); when output is not a terminal it prints a line every few seconds instead.
"""

from __future__ import annotations

import sys
import time


class TerminalDisplay:
    def __init__(self, enabled: bool = True, stream=None, every_s: float | None = None):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s = every_s if every_s is not None else (0.2 if self.tty else 5.0)
        self._last = 0.0
        self._last_phase = None

    def line(self, mission) -> str:
        st = mission.link.state()
        s = mission.s
        link = "up" if st.connected else "DOWN"
        pos = "?"
        if st.position is not None:
            e, n = mission.origin.to_local(st.position.lat_deg, st.position.lon_deg)
            pos = f"({e:6.1f},{n:6.1f}) {st.position.rel_alt_m:4.1f}m"
        gas = "-" if s.last_gas is None else f"{s.last_gas:.1f}"
        est = "-"
        if s.post is not None:
            est = (f"({s.post.map_east_m:.0f},{s.post.map_north_m:.0f}) "
                   f"95%:{s.post.area95_m2:.0f}m2")
        t = "-" if st.time_s is None else f"{st.time_s:7.1f}s"
        bat = "-" if st.battery_remaining is None else f"{st.battery_remaining:.0%}"
        return (f"[{t}] link {link} {st.flight_mode or '?':>8} | {s.phase:<10} | pos {pos} | "
                f"gas {gas} | est {est} | it {s.iteration} | bat {bat}")

    def update(self, mission) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        changed = mission.s.phase != self._last_phase
        if now - self._last < self.every_s and not (changed and self.tty):
            return
        self._last, self._last_phase = now, mission.s.phase
        text = self.line(mission)
        if self.tty:
            self.stream.write("\r\x1b[2K" + text[:200])
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
