"""The vehicle link: the interface the mission talks to, its MAVSDK implementation,
autopilot modes."""
