"""Which MAVLink connection URLs MAVSDK 4 can open (`link.url`, `--url`)."""

from __future__ import annotations

URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


def url_problem(url: str) -> str | None:
    """Why MAVSDK 4 could not open `url`, or None."""
    if not url.strip():
        return "empty; give e.g. udpin://127.0.0.1:14540 (PX4 SITL) or tcpout://127.0.0.1:5760"
    if url.startswith("udp://"):
        return "udp:// does not connect in MAVSDK 4; use udpin://HOST:PORT to listen"
    if not url.startswith(URL_SCHEMES):
        return f"unknown scheme; use one of {', '.join(URL_SCHEMES)}"
    rest = url.split("://", 1)[1]
    if url.startswith("serial://"):
        return None if rest.startswith("/") else "give the device path, serial:///dev/ttyACM0:921600"
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        return "expected HOST:PORT after the scheme, e.g. udpin://127.0.0.1:14540"
    return None
