"""The lines the ground station shows of the search (MAVLink STATUSTEXT): one at each
estimate update and one at the end, each at most 49 characters (STATUSTEXT's `text` field
holds 50; QGroundControl's and Mission Planner's message panes show it as one line).

Pure functions: the estimate (local east/north metres about site.origin, written "23.5E
41.0N", negative as W/S), its 95% credible radius (sqrt(area95 / pi), m), `p_leak`, and for
no detection the share of the search area where a leak of `model.min_release_rate` would
have been seen (p >= 0.9; "cleared"). Severities are MAVLink's MAV_SEVERITY: the search
itself is INFO (a detection NOTICE); WARNING or worse only for an end on a fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# STATUSTEXT.text is char[50]. A text of exactly 50 has no NUL terminator, so MAVLink's
# chunking (MAVSDK) sends an empty closing chunk after it, a blank second line on the ground;
# 49 keeps one line one message.
MAX_CHARS = 49

# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)

# End reasons that are not faults: the search ended as planned, was stopped by the crew or
# the pilot, or never started. Any other reason is a fault (WARNING; internal_error ERROR).
NORMAL_ENDS = frozenset({"converged", "max_iterations", "flight_time", "signal",
                         "pilot_override", "on_ground", "preflight", "battery"})


@dataclass(frozen=True)
class StatusLine:
    text: str  # ASCII, <= MAX_CHARS
    severity: int  # MAV_SEVERITY


@dataclass(frozen=True)
class Estimate:
    """What a line says of the posterior. east_m/north_m: the most likely leak cell (local
    m); radius_m: the 95% credible radius (m); cleared: fraction 0..1 of the search area
    excluded at p >= 0.9, or None if not computed; status: leak_detected |
    no_leak_detected | too_little_data; n_readings: readings used."""

    status: str
    east_m: float
    north_m: float
    radius_m: float
    p_leak: float
    cleared: float | None
    n_readings: int


def estimate_of(post) -> Estimate:
    """The `Estimate` of an `agent.science.ogs.Posterior` (computes its exclusion map when
    no leak is detected: the share cleared)."""
    cleared = None
    if post.status == "no_leak_detected":
        cleared = post.excluded_fraction(0.9)
    return Estimate(post.status, post.map_east_m, post.map_north_m,
                    math.sqrt(max(post.area95_m2, 0.0) / math.pi), post.p_leak, cleared,
                    post.n_readings)


def _num(x: float, digits: int) -> str:
    return f"{abs(x):.{digits}f}" if math.isfinite(x) else "?"


def _en(east_m: float, north_m: float, digits: int = 1) -> str:
    """ "23.5E 41.0N"; a negative east (north) reads W (S); what rounds to 0 is E (N)."""
    def one(x: float, pos: str, neg: str) -> str:
        below = math.isfinite(x) and float(f"{x:.{digits}f}") < 0
        return f"{_num(x, digits)}{neg if below else pos}"
    return f"{one(east_m, 'E', 'W')} {one(north_m, 'N', 'S')}"


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "p?"
    return f"p{min(max(p, 0.0), 1.0):.2f}"


def _pct(x: float | None) -> str | None:
    if x is None or not math.isfinite(x):
        return None
    return f"{min(max(x, 0.0), 1.0):.0%}"


def _variants(est: Estimate | None) -> list[str]:
    """What to say of an estimate, most to least wordy (the caller takes the first that
    fits)."""
    if est is None:
        return ["no estimate yet", "no estimate"]
    if est.status == "leak_detected":
        out = []
        for d in (1, 0):
            en, r = _en(est.east_m, est.north_m, d), _num(est.radius_m, d)
            out += [f"leak {en} +-{r} m {_p(est.p_leak)}", f"leak {en} +-{r}m {_p(est.p_leak)}",
                    f"{en} +-{r}m {_p(est.p_leak)}"]
        return out + [f"leak {_p(est.p_leak)}"]
    if est.status == "no_leak_detected":
        c = _pct(est.cleared)
        if c is None:
            return [f"no leak seen {_p(est.p_leak)}", "no leak seen"]
        return [f"no leak seen, {c} of area cleared", f"no leak seen {_p(est.p_leak)}, {c} "
                "cleared", f"no leak seen, {c} cleared", f"no leak, {c} cleared",
                "no leak seen"]
    return [f"too little data ({est.n_readings} readings)", "too little data"]


def _ascii(text: str) -> str:
    return text.encode("ascii", "replace").decode("ascii")


def _first_fit(candidates: list[str]) -> str:
    """The first candidate (made ASCII) of at most MAX_CHARS; else the last one, cut."""
    lines = [_ascii(c) for c in candidates]
    return next((x for x in lines if len(x) <= MAX_CHARS), lines[-1][:MAX_CHARS])


def update_line(n: int, est: Estimate) -> StatusLine:
    """The line for estimate update number `n` (1-based), e.g.
    "#3 leak 23.5E 41.0N +-3.2 m p0.97" or "#2 no leak seen, 62% of area cleared"."""
    sev = NOTICE if est.status == "leak_detected" else INFO
    return StatusLine(_first_fit([f"#{n} {v}" for v in _variants(est)]), sev)


def end_line(reason: str, est: Estimate | None) -> StatusLine:
    """The line at the end of the mission: the end reason and the answer, e.g. "end
    converged: leak 23.5E 41.0N +-3.2 m p0.97"; WARNING (internal_error: ERROR) when the
    reason is a fault."""
    if reason in NORMAL_ENDS:
        sev = NOTICE
    else:
        sev = ERROR if reason == "internal_error" else WARNING
    words = reason.replace("_", " ")
    prefixes, said = (f"end {words}: ", f"{words}: "), _variants(est)
    # the answer's detail before the word "end"; its last resort only after both prefixes
    return StatusLine(_first_fit([p + v for v in said[:-1] for p in prefixes]
                                 + [p + said[-1] for p in prefixes]), sev)
