"""`agent plan`'s flight-time model (agent/flight/plan_time.py) against missions the agent
flew on real SITL (each mission's flight.jsonl: take-off command to the end event, the legs
between its goto targets, starting at the take-off point)."""

from __future__ import annotations

import pytest

from agent.flight import plan_time

# (legs m, hover_s, hovers, measured take-off -> end s); speed 4 m/s
FLOWN = {
    "PX4 SIH, real time": ([28.3, 40.0, 39.9, 39.3, 35.3, 39.1], 8.0, 6, 134.5),
    "ArduCopter SITL 5x, 8 hovers": ([14.1, 40.0, 40.0, 40.0, 40.0, 15.5, 6.5, 1.6], 15.0, 8,
                                     237.1),
    "ArduCopter SITL 5x, 12 hovers": ([14.1, 40.0, 40.0, 40.0, 33.5, 35.0, 40.0, 36.1, 18.0,
                                       25.0, 15.0, 11.8], 15.0, 12, 374.3),
}


@pytest.mark.parametrize("name", FLOWN)
def test_the_model_bounds_recorded_missions_from_above(name) -> None:
    legs, hover_s, n, flown = FLOWN[name]
    t = plan_time.pattern_s(legs, 4.0, hover_s, n)
    assert flown <= t <= 1.3 * flown, (name, t, flown)  # conservative, not absurdly so


def test_worst_case_adds_the_longest_legs_and_their_hovers() -> None:
    start = [40.0, 40.0, 40.0]
    base = plan_time.pattern_s(start, 4.0, 15.0, 4)
    worst = plan_time.worst_case_s(start, 4.0, 15.0, 4, 15, 40.0)
    per = 40.0 / 4.0 + plan_time.LEG_EXTRA_S + 15.0 + plan_time.UPDATE_S
    assert worst == pytest.approx(base + 15 * per)
    # the default site's 19 hovers: the old legs-and-hovers-only model said 465 s
    assert worst > 465.0 + 19 * plan_time.UPDATE_S
