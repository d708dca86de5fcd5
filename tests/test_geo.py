"""agent/io/geo.py: the site origin and the local east/north frame."""

from __future__ import annotations

import math

import pytest

from agent.io.config import config_from_dict
from agent.io.geo import EARTH_RADIUS_M, Origin


def test_origin_of_a_site_config_and_its_local_frame() -> None:
    cfg = config_from_dict({"site": {"origin": {"lat": 55.9445, "lon": -3.1892}}})
    o = Origin.of(cfg.site.origin)
    assert o == Origin(55.9445, -3.1892)
    e, n = o.to_local(55.9445 + math.degrees(100.0 / EARTH_RADIUS_M), -3.1892)
    assert (e, n) == pytest.approx((0.0, 100.0), abs=1e-9)  # due north, 100 m
    lat, lon = o.to_wgs84(30.0, -20.0)
    assert o.to_local(lat, lon) == pytest.approx((30.0, -20.0), abs=1e-6)
    assert lon > -3.1892 and lat < 55.9445  # east is +lon, south is -lat
