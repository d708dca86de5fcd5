"""The pure safety checks (`agent.safety.rules`, `agent.safety.sensor_check`,
`agent.io.checkpoint`) and the
refusal of unsafe configs before any connection."""

from __future__ import annotations

import contextlib
import io
import json
import math

import pytest

from agent.cli import main as cli_main
from agent.io.checkpoint import read_checkpoint, write_checkpoint
from agent.io.config import ConfigError, config_from_dict
from agent.safety import rules as safety
from agent.safety.sensor_check import SensorCheck

SITE = {"east_m": [0, 40], "north_m": [0, 40]}
HEX = [[-20, 20], [10, -20], [30, -20], [60, 20], [30, 60], [10, 60]]  # contains the site


def cfg(**sections):
    data = {"site": dict(SITE), "fence": {"margin_m": 5},
            "flight": {"start_waypoints": [[10, 10], [30, 30]]}}
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return config_from_dict(data)


# --- the fence ------------------------------------------------------------------------------


def test_rectangle_fence_is_the_area_plus_margin() -> None:
    f = safety.fence_from_config(cfg())
    assert f.box == ((-5.0, 45.0), (-5.0, 45.0))
    assert safety.contains(f, (45.0, -5.0)) and not safety.contains(f, (45.1, 0.0))


def test_polygon_fence_from_config_either_orientation() -> None:
    for poly in (HEX, HEX[::-1]):
        f = safety.fence_from_config(cfg(fence={"polygon": poly}))
        assert safety.contains(f, (0.0, 0.0)) and safety.contains(f, (40.0, 40.0))
        # a corner of the bounding box that is outside the hexagon
        assert not safety.contains(f, (-19.0, -19.0))


def test_nearest_inside_and_inset() -> None:
    f = safety.fence_from_config(cfg())
    assert safety.nearest_inside(f, (10.0, 10.0)) == (10.0, 10.0)
    assert safety.nearest_inside(f, (60.0, 10.0)) == pytest.approx((45.0, 10.0))
    e, n = safety.nearest_inside(f, (60.0, 20.0), inset_m=1.0)
    assert safety.contains(f, (e, n)) and 43.9 < e < 44.1


@pytest.mark.parametrize("target", [(200.0, 20.0), (-100.0, -100.0), (20.0, 500.0),
                                    (1e9, -1e9), (44.0, 44.0)])
@pytest.mark.parametrize("poly", [None, HEX])
def test_constrained_target_is_inside_and_within_a_leg(target, poly) -> None:
    c = cfg(fence={"polygon": poly} if poly else {}, flight={"max_leg_m": 12.0})
    f = safety.fence_from_config(c)
    for cur in [(0.0, 0.0), (20.0, 20.0), (40.0, 40.0)]:
        t, _ = safety.constrain_target(f, cur, target)
        assert safety.goto_violations(f, cur, t, c.flight.altitude_m) == []


def test_a_leg_cut_by_centimetres_is_no_clip_to_report() -> None:
    """`make sitl` printed "target clipped: asked (60.0, 60.0) m, flying to (60.0, 60.0)":
    a 40 m leg planned from a waypoint, flown from 5 cm off it. Within flight.arrive_tol_m
    the shortened target is still sent (the leg limit holds) but is not a clip; a real one
    still is."""
    c = cfg(flight={"max_leg_m": 40.0})
    f = safety.fence_from_config(c)
    cur = (40.0, -0.05)
    t, changed = safety.constrain_target(f, cur, (40.0, 40.0), same_m=c.flight.arrive_tol_m)
    assert not changed and math.hypot(t[0] - cur[0], t[1] - cur[1]) == pytest.approx(40.0)
    assert safety.goto_violations(f, cur, t, c.flight.altitude_m) == []
    assert safety.constrain_target(f, cur, (40.0, 40.0))[1]  # by default: any change
    assert safety.constrain_target(f, cur, (40.0, 43.0), same_m=c.flight.arrive_tol_m)[1]


def test_unsafe_gotos_are_refused_with_the_reason() -> None:
    f = safety.fence_from_config(cfg(flight={"max_leg_m": 12.0}))
    with pytest.raises(safety.UnsafeCommand, match="outside the fence"):
        safety.assert_safe_goto(f, (40.0, 20.0), (50.0, 20.0), 4.0)
    with pytest.raises(safety.UnsafeCommand, match="altitude"):
        safety.assert_safe_goto(f, (20.0, 20.0), (22.0, 20.0), 31.0)
    with pytest.raises(safety.UnsafeCommand, match="leg"):
        safety.assert_safe_goto(f, (0.0, 0.0), (20.0, 20.0), 4.0)
    with pytest.raises(safety.UnsafeCommand, match="not finite"):
        safety.assert_safe_goto(f, (0.0, 0.0), (math.nan, 0.0), 4.0)
    # a return into the fence may be longer than a leg, never end outside
    safety.assert_safe_goto(f, (70.0, 20.0), (44.0, 20.0), 4.0, returning=True)
    with pytest.raises(safety.UnsafeCommand):
        safety.assert_safe_goto(f, (70.0, 20.0), (46.0, 20.0), 4.0, returning=True)


def test_convexity() -> None:
    assert safety.is_convex([(0, 0), (1, 0), (1, 1), (0, 1)])
    assert not safety.is_convex([(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)])  # dent
    assert not safety.is_convex([(0, 0), (1, 0), (2, 0)])  # no area
    star = [(math.cos(a), math.sin(a)) for a in [i * 4 * math.pi / 5 for i in range(5)]]
    assert not safety.is_convex(star)


def test_jump_speed_and_reserves() -> None:
    assert safety.position_jump((0.0, (0.0, 0.0)), (1.0, (5.0, 0.0)), 5.0) is None
    assert safety.position_jump((0.0, (0.0, 0.0)), (0.2, (30.0, 0.0)), 5.0) == 30.0
    assert not safety.overspeed(4.9, 0.0, 5.0) and safety.overspeed(5.2, 0.0, 5.0)
    assert not safety.overspeed(6.0, 0.0, 5.0, tolerance=1.25)
    near = safety.battery_reserve(0.0, 4.0, speed_mps=4.0, use_per_min=0.03,
                                  min_battery=0.25, factor=1.5)
    far = safety.battery_reserve(400.0, 4.0, speed_mps=4.0, use_per_min=0.03,
                                 min_battery=0.25, factor=1.5)
    assert 0.25 < near < far
    assert far == pytest.approx(0.25 + 1.5 * (100.0 + 4.0) * 0.03 / 60.0)
    assert safety.time_left_s(100.0, 900.0, 400.0, 4.0, 4.0, 1.5) == pytest.approx(
        900.0 - 100.0 - 1.5 * 104.0)


# --- unsafe configs -------------------------------------------------------------------------


@pytest.mark.parametrize("sections,words", [
    ({"fence": {"polygon": [[0, 0], [40, 0], [40, 30], [0, 30]]}}, "smaller than the search"),
    ({"fence": {"polygon": [[-5, -5], [45, -5], [20, 10], [45, 45], [-5, 45]]}}, "convex"),
    ({"fence": {"polygon": [[0, 0], [1, 1]]}}, "convex"),
    ({"fence": {"polygon": [[0, "a"]]}}, "pairs of finite numbers"),
    ({"flight": {"altitude_m": 40}}, "altitude band"),
    ({"flight": {"max_leg_m": 0}}, "flight.max_leg_m"),
    ({"flight": {"max_leg_m": 1.0}}, "flight.arrive_tol_m"),
    ({"flight": {"speed_mps": 9.0}}, "fence.max_speed_mps"),
    ({"flight": {"min_battery": 1.0}}, "flight.min_battery"),
    ({"fence": {"polygon": HEX}, "flight": {"start_waypoints": [[-19, -19]]}},
     "start_waypoints[0]"),
])
def test_unsafe_configs_are_refused_with_the_reason(sections, words) -> None:
    with pytest.raises(ConfigError, match=None) as e:
        cfg(**sections)
    assert words in str(e.value)


def test_agent_fly_refuses_an_unsafe_config_before_connecting(tmp_path) -> None:
    bad = tmp_path / "site.yaml"
    bad.write_text(json.dumps({"site": SITE, "fence": {"polygon": [[0, 0], [40, 0], [40, 30],
                                                                   [0, 30]]}}))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        # nothing listens on port 9 of loopback: connecting would fail after a timeout
        rc = cli_main(["fly", "--config", str(bad), "--url", "udpin://127.0.0.1:9",
                       "--run-dir", str(tmp_path / "run")])
    assert rc == 2
    assert "smaller than the search area" in err.getvalue()
    assert not (tmp_path / "run").exists()


# --- sensor checks -------------------------------------------------------------------------


def test_sensor_check_rejects_and_counts() -> None:
    s = SensorCheck("CO2", 0.0, 5000.0, stuck_count=3, stale_timeout_s=5.0,
                    dead_timeout_s=30.0)
    got = [s.check(t, n, v) for t, n, v in [
        (1.0, "CO2", 420.0), (1.5, "CO2", math.nan), (2.0, "CO2", math.inf),
        (2.5, "CO2", -1.0), (3.0, "CO2", 6000.0), (3.5, "VOC", 1.0),
        (4.0, "CO2", 430.0), (4.5, "CO2", 430.0), (5.0, "CO2", 430.0), (5.5, "CO2", 430.0),
        (6.0, "CO2", 431.0)]]
    assert got == [None, "not_finite", "not_finite", "out_of_range", "out_of_range", "name",
                   None, None, "stuck", "stuck", None]
    assert s.counts() == {"accepted": 4, "not_finite": 2, "out_of_range": 2, "name": 1,
                          "stuck": 2}
    assert not s.stale(10.0) and s.stale(11.5) and not s.dead(35.0) and s.dead(36.5)
    s.seen(40.0, "CO2")  # a transit reading: alive, not judged
    assert not s.stale(44.0) and s.counts()["accepted"] == 4
    s.restart(100.0)  # after a link outage
    assert not s.stale(104.0)


# --- checkpoint -----------------------------------------------------------------------------


def test_checkpoint_round_trip_and_atomic_replace(tmp_path) -> None:
    assert read_checkpoint(tmp_path) is None
    write_checkpoint(tmp_path, {"iteration": 1, "queue": [[1.0, 2.0]]})
    write_checkpoint(tmp_path, {"iteration": 2, "queue": []})
    assert read_checkpoint(tmp_path) == {"version": 1, "iteration": 2, "queue": []}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.json"]


# --- the battery reserve measured in flight -------------------------------------------------


def _state(t_s: float, battery: float):
    from agent.vehicle.link import VehicleState
    return VehicleState(connected=True, armed=True, in_air=True, flight_mode="HOLD",
                        healthy=True, battery_remaining=battery, position=None, home=None,
                        attitude=None, velocity=None, time_s=t_s)


def test_battery_reserve_uses_the_measured_drain_when_it_is_faster() -> None:
    """A pack draining at 20 %/min (the configured model says 3 %/min) must end the mission
    when the way home at the measured rate no longer fits, not at the configured one."""
    from agent.safety.guards import BATTERY_WINDOW_S, Guards

    c = cfg(flight={"battery_use_per_min": 0.03, "min_battery": 0.25})
    f = c.flight
    dist = 150.0
    drain_per_s = 0.20 / 60.0

    def reserve(use: float) -> float:
        return safety.battery_reserve(dist, f.altitude_m, speed_mps=f.speed_mps,
                                      use_per_min=use, min_battery=f.min_battery,
                                      factor=f.reserve_factor)

    slow, fast = reserve(0.03), reserve(0.20)
    assert slow < fast - 0.02  # the case separates the two rates
    guards = Guards(f, safety.fence_from_config(c))
    b0, t, found = 0.9, 0.0, None
    while found is None and t < 600.0:
        found = guards.check(_state(t, b0 - drain_per_s * t), None, dist)
        t += 1.0
    assert found is not None and found.kind == "battery" and found.end
    battery_then = b0 - drain_per_s * (t - 1.0)
    assert slow < battery_then <= fast + 1e-9  # the measured rate decided, not the model
    assert found.fields["use_per_min"] == pytest.approx(0.20, rel=1e-6)
    assert t - 1.0 >= BATTERY_WINDOW_S


def test_battery_reserve_keeps_the_configured_rate_until_a_window_is_measured() -> None:
    from agent.safety.guards import BATTERY_WINDOW_S, Guards

    c = cfg(flight={"battery_use_per_min": 0.05})
    guards = Guards(c.flight, safety.fence_from_config(c))
    # a step down of 10% in 5 s (a voltage sag, say) is not a 120 %/min drain yet
    for t, b in [(0.0, 0.9), (5.0, 0.8)]:
        guards.check(_state(t, b), None, 10.0)
    assert guards.battery_use_per_min() == pytest.approx(0.05)
    # a pack draining slower than the model never lowers the configured rate
    for t in range(6, int(BATTERY_WINDOW_S) + 30):
        guards.check(_state(float(t), 0.8 - 0.001 * t / 60.0), None, 10.0)
    assert guards.battery_use_per_min() == pytest.approx(0.05)


def test_plan_and_flight_share_one_battery_model() -> None:
    """`agent plan`'s battery figure and the flight's reserve are one model: the reserve is
    min_battery plus the battery its (factor x) return time uses."""
    assert safety.battery_used(60.0, 0.03) == pytest.approx(0.03)
    assert safety.battery_used(90.0, 0.04) == pytest.approx(0.06)
    t = safety.return_time_s(120.0, 20.0, 4.0)
    assert t == pytest.approx(50.0)
    got = safety.battery_reserve(120.0, 20.0, speed_mps=4.0, use_per_min=0.05,
                                min_battery=0.2, factor=1.5)
    assert got == 0.2 + safety.battery_used(1.5 * t, 0.05)
    assert got == pytest.approx(0.2 + 1.5 * 50.0 * 0.05 / 60.0)
