"""The mission's own state: what it has done (counters, path, the latest posterior) and its
plan (the start waypoints still to fly, the target being flown). `Mission` owns one
`MissionState`; it is checkpointed as one object (`to_checkpoint` / `restore`), with the
cockpit's own part (`agent.flight.cockpit.CockpitState`) beside it. Local east/north m,
vehicle-clock s."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from agent.science.ogs import Posterior


@dataclass
class MissionState:
    """Shown by the display, written to the result, checkpointed after every step.

    `queue`: the start waypoints still to fly; `pending`: the target being flown and whether
    it was planned (an iteration = a planned hover); `short`: short hovers in a row;
    `confirm` is not checkpointed (a resumed mission starts without it, as its search)."""

    phase: str = "connect"
    iteration: int = 0
    distance_m: float = 0.0
    t_takeoff_s: float | None = None
    last_gas: float | None = None
    post: Posterior | None = None
    path: list = field(default_factory=list)  # positions after each leg (local m)
    waypoints: list = field(default_factory=list)  # targets sent (local m)
    queue: list = field(default_factory=list)
    pending: tuple[tuple[float, float], bool] | None = None
    short: int = 0
    confirm: bool = False  # the last assessment asked the next plan to test the estimate

    def to_checkpoint(self) -> dict:
        """The checkpoint.json keys of this state (JSON types)."""
        return {
            "iteration": self.iteration, "distance_m": self.distance_m,
            "t_takeoff_s": self.t_takeoff_s, "path": [list(x) for x in self.path],
            "waypoints": [list(x) for x in self.waypoints],
            "queue": [list(x) for x in self.queue],
            "pending": (None if self.pending is None
                        else [list(self.pending[0]), self.pending[1]]),
        }

    def restore(self, cp: dict, now_s: float, here: Callable[[], tuple[float, float]]) -> None:
        """Take the counters and plan from a checkpoint dict (`to_checkpoint`); `now_s` and
        `here()` stand in for a take-off time and path the checkpoint lacks."""
        self.iteration = int(cp.get("iteration", 0))
        self.distance_m = float(cp.get("distance_m", 0.0))
        self.t_takeoff_s = cp.get("t_takeoff_s", now_s)
        self.path = [tuple(x) for x in cp.get("path", [])] or [here()]
        self.waypoints = [tuple(x) for x in cp.get("waypoints", [])]
        if "queue" in cp:
            self.queue = [tuple(x) for x in cp["queue"]]
        pend = cp.get("pending")
        self.pending = None if pend is None else (tuple(pend[0]), bool(pend[1]))
