"""The search on the ground station: a STATUSTEXT line (`agent.io.statustext`) at each
estimate update and one at the end, sent through the vehicle link's `send_status_text`.

Never blocking and never raising: the link queues the line and returns at once; a line it
could not queue (link down, queue full, no such method) is recorded as not sent and the
mission goes on. Each line is also written to the flight log (``statustext`` records:
``text``, ``severity`` (MAV_SEVERITY), ``queued``), so the crew's screen can be checked
against what was recorded. STATUSTEXT is a broadcast text message: it changes nothing on
the vehicle (no fence, rally point, mission item or parameter).
"""

from __future__ import annotations

import logging

from agent.io import statustext
from agent.io.flightlog import FlightLog

log = logging.getLogger(__name__)


class GroundStatus:
    def __init__(self, link, flight_log: FlightLog) -> None:
        self.link = link
        self.log = flight_log
        self.updates = 0
        self.sent = 0
        self.failed = 0

    def update(self, post, t_s: float | None) -> statustext.StatusLine | None:
        """After estimate update (posterior `post`): '#n leak ...' / '#n no leak seen ...'."""
        self.updates += 1
        n = self.updates
        return self._say(lambda: statustext.update_line(n, statustext.estimate_of(post)), t_s)

    def end(self, reason: str, post, t_s: float | None) -> statustext.StatusLine | None:
        """At the end (reason as in result.json; post None without an estimate)."""
        return self._say(lambda: statustext.end_line(
            reason, None if post is None else statustext.estimate_of(post)), t_s)

    def _say(self, build, t_s: float | None) -> statustext.StatusLine | None:
        """Build the line and queue it; whatever fails (a bug included) is logged and the
        mission goes on: the end action must never wait on, or be lost to, a text."""
        try:
            line = build()
        except Exception as e:  # noqa: BLE001 - see above
            log.warning("status text not built: %s", e)
            self.failed += 1
            self.log.append("statustext", t_s, text=None, severity=None, queued=False,
                            error=f"{type(e).__name__}: {e}")
            return None
        try:
            queued = bool(self.link.send_status_text(line.text, line.severity))
        except Exception as e:  # noqa: BLE001 - a text for the crew never stops the mission
            log.warning("status text not sent: %s", e)
            queued = False
        if queued:
            self.sent += 1
        else:
            self.failed += 1
        self.log.append("statustext", t_s, text=line.text, severity=line.severity,
                        queued=queued)
        return line
