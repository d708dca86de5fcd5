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

    def update(self, post, t_s: float | None) -> statustext.StatusLine:
        """After estimate update (posterior `post`): '#n leak ...' / '#n no leak seen ...'."""
        self.updates += 1
        line = statustext.update_line(self.updates, statustext.estimate_of(post))
        self._send(line, t_s)
        return line

    def end(self, reason: str, post, t_s: float | None) -> statustext.StatusLine:
        """At the end (reason as in result.json; post None without an estimate)."""
        est = None if post is None else statustext.estimate_of(post)
        line = statustext.end_line(reason, est)
        self._send(line, t_s)
        return line

    def _send(self, line: statustext.StatusLine, t_s: float | None) -> None:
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
