"""Tests against real autopilot SITL builds (ArduCopter here; the gas injector is shared with
PX4): the SITL process, gas readings from the project's own truth plume over MAVLink, a
pilot that switches modes, and one mission run in a private network namespace."""
