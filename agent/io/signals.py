"""SIGINT/SIGTERM during `agent fly`: the first asks the mission to end with
`flight.signal_action` (hold by default); a second SIGINT exits the process at once."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}


class StopOnSignal:
    """Call with the signal's name (from `loop.add_signal_handler`). `request_stop(name)`
    is the mission's; `exit_now(code)` defaults to os._exit (no cleanup: every log record
    is already fsynced)."""

    def __init__(self, request_stop: Callable[[str], None], action: str, log_path,
                 exit_now: Callable[[int], None] = os._exit, out=None):
        self.request_stop = request_stop
        self.action = action
        self.log_path = log_path
        self.exit_now = exit_now
        self.out = out
        self.got: list[str] = []

    def __call__(self, name: str) -> None:
        out = self.out or sys.stderr
        if self.got and name == "SIGINT":
            print(f"\nagent fly: second SIGINT: exiting at once (no end action); flight log "
                  f"{self.log_path} is complete up to now", file=out, flush=True)
            self.exit_now(EXIT_CODES["SIGINT"])
            return
        self.got.append(name)
        print(f"\nagent fly: {name}: ending the mission with flight.signal_action "
              f"({self.action}); SIGINT again to exit at once", file=out, flush=True)
        self.request_stop(name)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.got[0], 1) if self.got else 1
