"""The search on the ground station (STATUSTEXT): the line builder (length, content, edge
cases), the mission sending one line per estimate update and one at the end on the
in-process vehicle, and a failing send that changes nothing of the mission (lockstep clock:
the same mission bit for bit)."""

from __future__ import annotations

import math

import pytest

from agent.io import statustext as st
from agent.io.statustext import Estimate, end_line, update_line
from tests.helpers import fly, make_cfg, make_vehicle, of_type

LEAK = Estimate("leak_detected", 23.46, 41.04, 3.21, 0.974, None, 120)
NO_LEAK = Estimate("no_leak_detected", 10.0, 12.0, 30.0, 0.12, 0.623, 80)
LITTLE = Estimate("too_little_data", 0.0, 0.0, 40.0, 0.5, None, 3)


def test_lines_say_the_estimate_in_plain_words() -> None:
    assert update_line(3, LEAK) == st.StatusLine("#3 leak 23.5E 41.0N +-3.2 m p0.97", st.NOTICE)
    assert update_line(2, NO_LEAK) == st.StatusLine("#2 no leak seen, 62% of area cleared",
                                                    st.INFO)
    assert update_line(1, LITTLE).text == "#1 too little data (3 readings)"
    assert end_line("converged", LEAK).text == "end converged: leak 23.5E 41.0N +-3.2 m p0.97"
    # the word "end" gives way to the answer when both do not fit
    assert end_line("max_iterations", NO_LEAK).text == \
        "max iterations: no leak seen, 62% of area cleared"
    # 50 characters would fill STATUSTEXT's field (and MAVLink would add an empty chunk)
    assert end_line("flight_time", NO_LEAK).text == \
        "flight time: no leak seen, 62% of area cleared"
    assert end_line("signal", NO_LEAK).text == "end signal: no leak seen, 62% of area cleared"
    assert end_line("pilot_override", None).text == "end pilot override: no estimate yet"


def test_west_and_south_of_the_origin_read_w_and_s() -> None:
    e = Estimate("leak_detected", -7.26, -0.04, 2.0, 0.99, None, 50)
    assert update_line(1, e).text == "#1 leak 7.3W 0.0N +-2.0 m p0.99"  # -0.04 rounds to 0
    e = Estimate("leak_detected", 5.0, -12.5, 2.0, 0.99, None, 50)
    assert "5.0E 12.5S" in update_line(1, e).text


@pytest.mark.parametrize("reason", ["converged", "max_iterations", "flight_time", "signal",
                                    "pilot_override", "preflight", "battery", "on_ground"])
def test_a_planned_end_does_not_alarm(reason) -> None:
    for est in (LEAK, NO_LEAK, LITTLE, None):
        assert end_line(reason, est).severity in (st.INFO, st.NOTICE)


@pytest.mark.parametrize("reason", ["link_lost", "link_error", "command_failed",
                                    "sensor_dead", "fence_breach", "position_unreliable",
                                    "unsafe_command", "takeoff_timeout", "leg_timeout"])
def test_a_fault_end_is_a_warning(reason) -> None:
    line = end_line(reason, LEAK)
    assert line.severity == st.WARNING
    assert line.text.startswith(f"end {reason.replace('_', ' ')}") or \
        line.text.startswith(reason.replace("_", " "))
    assert end_line("internal_error", None).severity == st.ERROR


EXTREMES = [
    Estimate("leak_detected", -12345.678, 98765.4, 4321.0, 1.0, None, 10**7),
    Estimate("leak_detected", math.nan, math.inf, math.nan, math.nan, None, 0),
    Estimate("no_leak_detected", 0.0, 0.0, 0.0, 0.0, 1.0, 10**9),
    Estimate("no_leak_detected", 0.0, 0.0, 0.0, 1e-9, math.nan, 1),
    Estimate("too_little_data", 0.0, 0.0, 0.0, 0.5, None, 10**12),
    LEAK, NO_LEAK, LITTLE, None,
]


@pytest.mark.parametrize("est", EXTREMES)
def test_every_line_fits_one_statustext(est) -> None:
    reasons = ["converged", "position_unreliable", "takeoff_timeout", "internal_error",
               "x" * 80, "réserve_épuisée"]
    lines = [end_line(r, est) for r in reasons]
    if est is not None:
        lines += [update_line(n, est) for n in (1, 99, 123456)]
    for line in lines:
        assert len(line.text) <= st.MAX_CHARS == 49, line
        assert line.text.isascii() and line.text == line.text.strip(), line
    if est is not None and est.status == "leak_detected" and math.isfinite(est.east_m):
        # the coordinates survive the shortening, to the metre at least
        text = end_line("position_unreliable", est).text
        for x, pos, neg in ((est.east_m, "E", "W"), (est.north_m, "N", "S")):
            assert f"{abs(x):.0f}" in text and (neg if x < 0 else pos) in text, text


# ---- the mission on the in-process vehicle ---------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """The same mission (lockstep clock) three times: texts received, refused, raising."""
    cfg = make_cfg(flight={"max_iterations": 1, "min_iterations": 5})
    out = {}
    for fault in (None, "refuse", "raise"):
        vehicle = make_vehicle(cfg)
        vehicle.text_fault = fault
        result, records, _ = fly(cfg, vehicle, tmp_path_factory.mktemp(f"t_{fault}"))
        out[fault] = {"vehicle": vehicle, "result": result, "records": records}
    return out


def test_one_line_per_estimate_update_and_one_at_the_end(runs) -> None:
    r = runs[None]
    posts = of_type(r["records"], "posterior")
    texts = r["vehicle"].status_texts
    assert len(posts) >= 3 and len(texts) == len(posts) + 1
    for i, (post, (_, sev, text)) in enumerate(zip(posts, texts, strict=False), start=1):
        assert text.startswith(f"#{i} ") and len(text) <= st.MAX_CHARS
        if post["status"] == "leak_detected":
            assert sev == st.NOTICE and f"p{post['p_leak']:.2f}" in text
            assert f"{abs(post['map_east_m']):.1f}" in text
            assert f"{abs(post['map_north_m']):.1f}" in text
        else:
            assert sev == st.INFO and "no leak" in text or "too little" in text
    _, sev, last = texts[-1]
    words = r["result"]["end_reason"].replace("_", " ")
    assert last.startswith((f"end {words}: ", f"{words}: "))
    assert sev in (st.INFO, st.NOTICE)
    # and the flight log has them all, as sent
    logged = of_type(r["records"], "statustext")
    assert [(x["severity"], x["text"]) for x in logged] == [(s, t) for _, s, t in texts]
    assert all(x["queued"] for x in logged)


@pytest.mark.parametrize("fault", ["refuse", "raise"])
def test_a_failed_send_changes_nothing_of_the_mission(runs, fault) -> None:
    ok, bad = runs[None], runs[fault]
    assert bad["vehicle"].status_texts == []
    keys = ("end_reason", "iterations", "status", "p_leak", "most_likely_if_leak",
            "distance_flown_m", "flight_time_s", "waypoints")
    assert {k: bad["result"][k] for k in keys} == {k: ok["result"][k] for k in keys}
    assert bad["vehicle"].commands == ok["vehicle"].commands
    logged = of_type(bad["records"], "statustext")
    assert len(logged) == len(ok["vehicle"].status_texts)
    assert not any(x["queued"] for x in logged)


class _BrokenPost:
    """A posterior whose exclusion map fails (a bug in the science): the line is lost, not
    the mission."""

    status = "no_leak_detected"
    map_east_m = map_north_m = 0.0
    area95_m2 = p_leak = 0.1
    n_readings = 10

    def excluded_fraction(self, p: float) -> float:
        raise FloatingPointError("exclusion map failed")


class _Link:
    def __init__(self) -> None:
        self.sent: list[tuple[str, int]] = []

    def send_status_text(self, text: str, severity: int) -> bool:
        self.sent.append((text, severity))
        return True


def test_a_line_that_cannot_be_built_is_logged_and_skipped(tmp_path) -> None:
    from agent.flight.groundstation import GroundStatus
    from agent.io.flightlog import FlightLog, read_flightlog

    link, log = _Link(), FlightLog(tmp_path / "flight.jsonl")
    g = GroundStatus(link, log)
    assert g.update(_BrokenPost(), 1.0) is None  # no exception
    assert g.end("converged", _BrokenPost(), 2.0) is None
    assert g.end("converged", None, 3.0).text == "end converged: no estimate yet"
    log.close()
    recs = [r for r in read_flightlog(tmp_path / "flight.jsonl")[0] if r["type"] == "statustext"]
    assert [r["queued"] for r in recs] == [False, False, True]
    assert "FloatingPointError" in recs[0]["error"]
    assert link.sent == [("end converged: no estimate yet", st.NOTICE)]
    assert (g.sent, g.failed) == (1, 2)
