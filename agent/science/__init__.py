"""The science: fluid model, wind from attitude, OGS posterior, waypoint rules (pure
functions over arrays and dataclasses)."""
