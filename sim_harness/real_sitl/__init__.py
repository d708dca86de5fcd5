"""Real autopilot SITL (ArduCopter, PX4) for the tests, on loopback in private network
namespaces."""
