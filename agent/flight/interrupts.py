"""Control-flow signals of the mission loop (exceptions, not errors)."""

from __future__ import annotations


class MissionEnd(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Ends the search; `reason` goes to result.json, `command_end` says whether the end
    action may still be sent (not after the pilot took over or the link died); `action`
    overrides `flight.end_action` (land, rtl, hold)."""

    def __init__(self, reason: str, message: str, command_end: bool = True,
                 action: str | None = None):
        super().__init__(message)
        self.reason = reason
        self.command_end = command_end
        self.action = action


class LinkDown(Exception):  # noqa: N818
    """The vehicle stopped answering (handled by `Cockpit.await_link`)."""


class Disturbance(Exception):  # noqa: N818
    """The vehicle is outside the fence or its position jumped: the hover in progress is
    discarded (handled by `faults.recover`)."""

    def __init__(self, kind: str, message: str, **fields):
        super().__init__(message)
        self.kind = kind
        self.fields = fields
