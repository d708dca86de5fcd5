"""The flight-time model of `agent plan`: how long the start pattern and the worst case take,
from the take-off command to the end of the last hover's update (the end action, landing or
return, comes after and is not counted; flight.max_flight_s counts the same span).

    time = TAKEOFF_S + sum over legs (leg_m / speed + LEG_EXTRA_S)
           + hovers * (hover_s + UPDATE_S)

The constants are conservative bounds on what recorded SITL missions of the agent flew
(flight.jsonl: from each goto command to the first reading of its hover, the readings'
span, the time after the last reading until the next goto; speed 4 m/s):
  take-off to the first goto: ArduCopter SITL 6.8 and 7.0 s, PX4 SIH 9.2 s (4 m)  -> 10 s;
  leg to the first reading: ArduCopter d/v + 1.3..1.8 s, PX4 SIH (real time) 0.85 d/v
    + 3.9 s (12.1-12.4 s for 40 m legs, 10 s at speed)                             -> +3 s;
  a hover's readings: hover_s - 0.5 s;
  after the last reading (update, plan; the companion computer's time): PX4 SIH real
    time 0.6-2.7 s, ArduCopter SITL at 5x speed-up median 5.5 s vehicle time (1.1 s
    wall, max 21 s = 4.2 s wall), on a 2-core machine shared with other work       -> 6 s.
With these the model bounds the recorded missions from above (tests/test_plan_time.py:
PX4 SIH 6 hovers 134 s, model 168; ArduCopter SITL 8 hovers 237 s, model 251; 12 hovers
374 s, model 385). The old model (legs at speed, hovers of hover_s, nothing else) said
~465 s for the default site's 19 hovers (this one: ~643 s). A SITL run at speed-up k
spends k times its computing in vehicle time (`make sitl` at 10x: 18 hovers in 795 s),
which a real flight does not.
"""

from __future__ import annotations

from collections.abc import Sequence

TAKEOFF_S = 10.0
LEG_EXTRA_S = 3.0
UPDATE_S = 6.0


def pattern_s(legs_m: Sequence[float], speed_mps: float, hover_s: float,
              n_hovers: int, takeoff: bool = True) -> float:
    """Seconds to fly `legs_m` (m each) at `speed_mps` and hover `n_hovers` times for
    `hover_s` each, with the measured overheads above (and the take-off if `takeoff`)."""
    legs = [float(d) for d in legs_m if d > 0]
    return ((TAKEOFF_S if takeoff else 0.0)
            + sum(d / speed_mps + LEG_EXTRA_S for d in legs)
            + n_hovers * (hover_s + UPDATE_S))


def worst_case_s(start_legs_m: Sequence[float], speed_mps: float, hover_s: float,
                 n_start: int, max_iterations: int, max_leg_m: float) -> float:
    """The start pattern, then `max_iterations` more hovers each after a leg of
    `max_leg_m` (the longest the agent flies)."""
    more = [max_leg_m] * max_iterations
    return pattern_s(list(start_legs_m) + more, speed_mps, hover_s, n_start + max_iterations)
