"""agent/vehicle/urls.py: which connection URLs MAVSDK 4 can open."""

from __future__ import annotations

import pytest

from agent.vehicle.urls import url_problem


@pytest.mark.parametrize("url", ["udpin://0.0.0.0:14540", "tcpout://127.0.0.1:5760",
                                 "udpout://10.0.0.2:14550", "serial:///dev/ttyACM0:921600"])
def test_urls_mavsdk_opens(url) -> None:
    assert url_problem(url) is None


@pytest.mark.parametrize("url, why", [
    ("", "empty"), ("  ", "empty"), ("udp://:14540", "udpin://"),
    ("127.0.0.1:14540", "unknown scheme"), ("tcpout://127.0.0.1", "HOST:PORT"),
    ("udpin://127.0.0.1:0", "HOST:PORT"), ("udpin://127.0.0.1:65536", "HOST:PORT"),
    ("udpin://:14540", "HOST:PORT"), ("serial://ttyACM0", "device path")])
def test_urls_it_cannot_open_say_why(url, why) -> None:
    assert why in url_problem(url)
