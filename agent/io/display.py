"""Live terminal display while flying: a status line (link, phase, position, last reading,
estimate) and event lines (waypoint chosen, target clipped, estimate updated, converged,
faults, the end and its reason).

On a terminal the status line is redrawn in place (at most 5 times a second of wall time)
and events print above it; when output is not a terminal the status prints every few
seconds and events as they happen. Events come from the mission's own flight log (the
records appended since the last update), so what the crew sees is what was recorded.
"""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING

from agent.io.flightlog import LogTail

if TYPE_CHECKING:
    from agent.io.config import Config


def _xy(e, n) -> str:
    return f"({float(e):.1f}, {float(n):.1f}) m"


def event_text(rec: dict) -> str | None:
    """One line for a flight-log record worth showing live, else None."""
    typ, kind = rec.get("type"), rec.get("kind")
    if typ == "plan":
        gain = rec.get("expected_gain_nats")
        g = f", expected gain {gain:.2f} nats" if isinstance(gain, int | float) else ""
        clip = " (clipped to the fence / leg limit)" if rec.get("clipped") else ""
        return f"next waypoint {_xy(rec['east_m'], rec['north_m'])} by rule {rec.get('rule')}" \
               f"{g}{clip}"
    if typ == "posterior":
        return (f"estimate {_xy(rec['map_east_m'], rec['map_north_m'])}, 95% area "
                f"{rec['area95_m2']:.0f} m^2 (update {rec.get('iteration')}, "
                f"{rec.get('n_readings')} readings)")
    if typ != "event":
        return None
    if kind == "clipped":
        a, s = rec.get("asked") or [0, 0], rec.get("sent") or [0, 0]
        return f"target clipped: asked {_xy(*a)}, flying to {_xy(*s)} (fence / max leg)"
    if kind == "confirm":
        return (f"estimate looks settled ({rec.get('reason')}); flying there to confirm, "
                f"nearest reading {rec.get('nearest_reading_m', float('nan')):.1f} m away")
    if kind == "end":
        reason, msg = rec.get("reason"), rec.get("message") or ""
        head = "CONVERGED" if reason == "converged" else f"mission ended: {reason}"
        return f"{head}: {msg}" if msg and msg != reason else head
    if kind == "connected":
        return f"connected; vehicle in {rec.get('mode')}"
    if kind in ("link_lost", "link_restored", "sensor_stale", "sensor_recovered",
                "fence_return", "fence_breach", "position_jump", "hover_skipped",
                "command_failed", "end_action_failed", "wind_disagrees", "readings_rejected",
                "resumed"):
        detail = rec.get("message") or ""
        return f"{kind.replace('_', ' ')}" + (f": {detail}" if detail else "")
    return None


class TerminalDisplay:
    def __init__(self, enabled: bool = True, stream=None, every_s: float | None = None):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s = every_s if every_s is not None else (0.2 if self.tty else 5.0)
        self._last = 0.0
        self._last_phase = None
        self._tail: LogTail | None = None  # the flight log's new records (event lines)
        self._status_shown = False

    def line(self, mission) -> str:
        st = mission.link.state()
        s = mission.progress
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

    def events(self) -> None:
        """Print the event lines of the records logged since the last call."""
        for rec in ([] if self._tail is None else self._tail.read()):
            text = event_text(rec)
            if text is None:
                continue
            t = rec.get("t_s")
            stamp = f"[{t:7.1f}s] " if isinstance(t, int | float) else ""
            if self.tty and self._status_shown:
                self.stream.write("\r\x1b[2K")
                self._status_shown = False
            self.stream.write(f"{stamp}{text}\n")
        self.stream.flush()

    def update(self, mission) -> None:
        if not self.enabled:
            return
        if self._tail is None and getattr(mission, "log", None) is not None:
            # from now on: a resumed mission's earlier records are not news
            self._tail = LogTail(mission.log.path, from_end=True)
        self.events()
        now = time.monotonic()
        changed = mission.progress.phase != self._last_phase
        if now - self._last < self.every_s and not (changed and self.tty):
            return
        self._last, self._last_phase = now, mission.progress.phase
        text = self.line(mission)
        if self.tty:
            self.stream.write("\r\x1b[2K" + text[:200])
            self._status_shown = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if not self.enabled:
            return
        if self.tty and self._status_shown:
            self.stream.write("\n")
            self._status_shown = False
        self.events()  # the end and its reason, logged after the last update


def result_summary(result: dict, cfg: Config, report=None) -> str:
    """The terminal summary of a localize result (result.json's dict): the answer (leak,
    no leak or too little data), its estimate or exclusion, the plume, and with a CSV's
    read `report` the rows read, used and skipped."""
    s = result["source"]
    a = result["credible_area_m2"]
    units = f"{cfg.sensor.units}*m^2/s"
    status = result.get("status", "leak_detected")
    seen = (f"a leak of {result.get('min_release_rate', 0):.3g} {units} or more would have "
            f"been seen (p >= 0.9) over {result.get('excluded_area_fraction_90', 0):.0%} of "
            "the search area (map.png, purple)")
    if status == "too_little_data":
        lines = [f"too little data   {result['n_readings']} reading(s): not enough to say "
                 f"whether or where there is a leak (need {cfg.model.min_readings} or more)"]
    elif status == "no_leak_detected":
        lines = [f"no leak detected  p_leak {result['p_leak']:.2f} (a leak is declared at "
                 f">= {result['detect_threshold']:.2f})", f"exclusion         {seen}",
                 f"ambient           {result['ambient']:.1f} {cfg.sensor.units}   readings "
                 f"used: {result['n_readings']}"]
    else:
        lines = [
            f"leak detected   p_leak {result['p_leak']:.3f}",
            f"leak estimate   east {s['east_m']:.1f} m, north {s['north_m']:.1f} m "
            f"(lat {s['lat']:.6f}, lon {s['lon']:.6f})",
            f"credible area   50%: {a['50']:.0f} m^2   95%: {a['95']:.0f} m^2"
            f"  (~ +-{math.sqrt(a['95'] / math.pi):.1f} m)",
            f"release rate    {result['release_rate']:.3g} {result['release_rate_units']}",
            f"ambient         {result['ambient']:.1f} {cfg.sensor.units}   "
            f"readings used: {result['n_readings']}",
        ]
    plume = result.get("plume") or {}
    if plume.get("intermittent"):
        lines.append(f"plume           intermittent (readings fluctuate "
                     f"{plume['fluctuation_intensity']:.1f}x their mean where it was seen, "
                     f"over model.fluctuation_max {cfg.model.fluctuation_max:g}): each hover "
                     "weighs less and the regions are wider")
    if report is not None:
        lines.append(f"rows read {report.rows_read}, used {report.rows_used}, skipped "
                     f"{len(report.skipped)}")
        for line, why in report.skipped[:5]:
            lines.append(f"  skipped line {line}: {why}")
        if len(report.skipped) > 5:
            lines.append(f"  ... and {len(report.skipped) - 5} more")
    return "\n".join(lines)
