"""Tests against real autopilot SITL builds (ArduCopter, PX4), each in a private network
namespace: the SITL process, gas readings from the project's own truth plume over MAVLink,
a pilot that switches modes, and one mission run (`ardupilot`, `run`; PX4: `px4`)."""
