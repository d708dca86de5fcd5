"""Flight modes from the raw HEARTBEAT, and the agent's ownership of the vehicle."""

from __future__ import annotations

import pytest

from agent.safety.ownership import ModeOwnership
from agent.vehicle import modes


def px4(main: int, sub: int = 0) -> int:
    return main << 16 | sub << 24


@pytest.mark.parametrize("custom,name", [(4, "GUIDED"), (5, "LOITER"), (16, "POSHOLD"),
                                         (17, "BRAKE"), (2, "ALT_HOLD"), (9, "LAND"),
                                         (6, "RTL"), (22, "FLOWHOLD"), (99, "CUSTOM(99)")])
def test_arducopter_modes_by_number(custom, name):
    m = modes.decode(modes.AUTOPILOT_ARDUPILOTMEGA, 89, custom)
    assert (m.autopilot, m.name) == ("ARDUPILOT", name)


@pytest.mark.parametrize("custom,name", [(px4(6), "OFFBOARD"), (px4(3), "POSCTL"),
                                         (px4(2), "ALTCTL"), (px4(4, 3), "AUTO.LOITER"),
                                         (px4(4, 2), "AUTO.TAKEOFF"), (px4(4, 5), "AUTO.RTL"),
                                         (px4(4, 6), "AUTO.LAND")])
def test_px4_modes_by_main_and_sub_mode(custom, name):
    m = modes.decode(modes.AUTOPILOT_PX4, 157, custom)
    assert (m.autopilot, m.name) == ("PX4", name)


def test_modes_mavsdk_folds_together_are_distinct_here():
    """MAVSDK names ArduCopter LOITER and FLOWHOLD both HOLD, and GUIDED OFFBOARD."""
    ap = modes.AUTOPILOT_ARDUPILOTMEGA
    names = {modes.decode(ap, 0, c).name for c in (4, 5, 17, 22)}
    assert names == {"GUIDED", "LOITER", "BRAKE", "FLOWHOLD"}
    assert modes.search_mode("ARDUPILOT") == "GUIDED" and modes.search_mode("PX4") == "OFFBOARD"
    assert modes.modes_after("OTHER", "search") == frozenset()


def test_ownership_tolerates_the_old_mode_only_for_the_lag():
    own = ModeOwnership(lag_s=3.0)
    assert own.check("STABILIZE", 0.0) is None  # nothing is ours before the first command
    own.commanded(frozenset({"GUIDED"}), 10.0, current="STABILIZE")  # takeoff from STABILIZE
    assert own.check("STABILIZE", 12.0) is None  # telemetry lag
    assert own.check("GUIDED", 12.5) is None
    # once GUIDED was seen, the old mode is no longer ours
    assert "STABILIZE" in own.check("STABILIZE", 12.6)


def test_ownership_old_mode_past_the_lag_is_not_ours():
    own = ModeOwnership(lag_s=3.0)
    own.commanded(frozenset({"GUIDED"}), 10.0, current="STABILIZE")
    assert "stayed in STABILIZE" in own.check("STABILIZE", 13.5)


@pytest.mark.parametrize("pilot", ["LOITER", "POSHOLD", "ALT_HOLD", "BRAKE", "LAND", "RTL"])
def test_any_mode_the_agent_did_not_command_is_the_pilots(pilot):
    own = ModeOwnership(lag_s=3.0)
    own.commanded(frozenset({"GUIDED"}), 10.0, current="STABILIZE")
    assert own.check("GUIDED", 11.0) is None
    own.commanded(frozenset({"GUIDED"}), 20.0)  # the next goto: still GUIDED
    assert own.check(pilot, 20.1) is not None  # even within the lag: not a mode we had


def test_end_action_mode_follows_the_search_mode():
    own = ModeOwnership(lag_s=3.0)
    own.commanded(frozenset({"OFFBOARD"}), 5.0, current="AUTO.LOITER")
    assert own.check("OFFBOARD", 5.5) is None
    own.commanded(frozenset({"AUTO.LAND"}), 30.0)
    assert own.check("OFFBOARD", 30.5) is None  # lag
    assert own.check("AUTO.LAND", 31.0) is None
    assert own.check("AUTO.LOITER", 31.5) is not None  # a pilot's Hold after our land


def test_old_mode_past_the_lag_is_refused_only_after_heartbeats_show_it():
    """A busy machine delays the link: 3 s of vehicle time passed but only one heartbeat
    arrived since the ack (it may predate the change), so the old mode is still accepted;
    the second heartbeat that still shows it is a refusal (or someone else's mode)."""
    own = ModeOwnership(lag_s=3.0)
    own.commanded(frozenset({"GUIDED"}), 10.0, current="STABILIZE", heartbeats=40)
    assert own.check("STABILIZE", 13.5, heartbeats=41) is None
    assert "stayed in STABILIZE" in own.check("STABILIZE", 13.6, heartbeats=42)
    # within the lag, heartbeats alone do not decide: the old mode is accepted
    own.commanded(frozenset({"GUIDED"}), 20.0, current="STABILIZE", heartbeats=50)
    own.before = frozenset({"STABILIZE"})
    assert own.check("STABILIZE", 21.0, heartbeats=55) is None
    # a mode the agent never had is the pilot's at once, heartbeats or not
    assert own.check("LOITER", 21.0, heartbeats=50) is not None
