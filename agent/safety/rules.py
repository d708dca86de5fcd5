"""Safety checks, as pure functions: the geofence (convex polygon or rectangle), the
altitude band, the leg and speed limits, position jumps, and the battery / time reserve.

Positions are local east/north metres about `site.origin`; altitudes metres above home;
speeds m/s; battery as a fraction 0..1. Nothing here does I/O or talks to a vehicle: the
mission loop (`agent.mission`) calls these and acts on the answers.

The fence is convex (checked in the config), so a straight leg between two points inside
stays inside: checking a goto's end point is enough to keep the whole leg inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Point = tuple[float, float]
_EPS = 1e-6


class UnsafeCommand(RuntimeError):
    """A command that would break a safety rule was about to be sent (a bug upstream)."""


@dataclass(frozen=True)
class Fence:
    """A convex polygon (counter-clockwise vertices), an altitude band and the limits."""

    vertices: tuple[Point, ...]
    min_alt_m: float
    max_alt_m: float
    max_leg_m: float
    max_speed_mps: float

    @property
    def box(self) -> tuple[tuple[float, float], tuple[float, float]]:
        es = [v[0] for v in self.vertices]
        ns = [v[1] for v in self.vertices]
        return (min(es), max(es)), (min(ns), max(ns))


def rectangle(east: tuple[float, float], north: tuple[float, float]) -> tuple[Point, ...]:
    (e0, e1), (n0, n1) = east, north
    return ((e0, n0), (e1, n0), (e1, n1), (e0, n1))


def _signed_area(vs) -> float:
    return 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(vs, vs[1:] + vs[:1],
                                                                strict=True))


def _cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def is_convex(vs) -> bool:
    """True for a simple convex polygon with non-zero area (either orientation)."""
    vs = list(vs)
    if len(vs) < 3 or abs(_signed_area(vs)) < _EPS:
        return False
    signs = set()
    for i in range(len(vs)):
        c = _cross(vs[i], vs[(i + 1) % len(vs)], vs[(i + 2) % len(vs)])
        if abs(c) > _EPS:
            signs.add(c > 0)
    if len(signs) != 1:
        return False
    # convex turns alone allow a star that winds twice: the turning must total 360 deg
    turn = 0.0
    for i in range(len(vs)):
        a, b, c = vs[i], vs[(i + 1) % len(vs)], vs[(i + 2) % len(vs)]
        h1 = math.atan2(b[1] - a[1], b[0] - a[0])
        h2 = math.atan2(c[1] - b[1], c[0] - b[0])
        turn += (h2 - h1 + math.pi) % (2 * math.pi) - math.pi
    return abs(abs(turn) - 2 * math.pi) < 1e-6


def fence_vertices(cfg) -> tuple[Point, ...]:
    """The configured fence polygon, counter-clockwise: fence.polygon, or the search area
    grown by fence.margin_m."""
    poly = cfg.fence.polygon
    if poly:
        vs = [(float(p[0]), float(p[1])) for p in poly]
        if _signed_area(vs) < 0:
            vs.reverse()
        return tuple(vs)
    m = cfg.fence.margin_m
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    return rectangle((e0 - m, e1 + m), (n0 - m, n1 + m))


def fence_from_config(cfg) -> Fence:
    return Fence(fence_vertices(cfg), cfg.fence.min_alt_m, cfg.fence.max_alt_m,
                 cfg.flight.max_leg_m, cfg.fence.max_speed_mps)


def contains(fence: Fence | tuple, p: Point, tol_m: float = 1e-6) -> bool:
    """Inside or on the boundary (within tol_m) of the convex fence."""
    vs = fence.vertices if isinstance(fence, Fence) else fence
    for a, b in zip(vs, vs[1:] + vs[:1], strict=True):
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        if _cross(a, b, p) / length < -tol_m:
            return False
    return True


def _closest_on_segment(a: Point, b: Point, p: Point) -> Point:
    dx, dy = b[0] - a[0], b[1] - a[1]
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / L2))
    return (a[0] + t * dx, a[1] + t * dy)


def distance_outside(fence: Fence, p: Point) -> float:
    """How far p lies outside the fence, m (0 inside)."""
    if contains(fence, p, tol_m=0.0):
        return 0.0
    q = nearest_inside(fence, p)
    return math.hypot(q[0] - p[0], q[1] - p[1])


def nearest_inside(fence: Fence, p: Point, inset_m: float = 0.0) -> Point:
    """p itself if inside; else the nearest fence point, moved `inset_m` toward the fence's
    centroid (so a vehicle sent there is clearly inside, not on the line)."""
    if contains(fence, p):
        return (float(p[0]), float(p[1]))
    vs = fence.vertices
    best = min((_closest_on_segment(a, b, p) for a, b in zip(vs, vs[1:] + vs[:1],
                                                             strict=True)),
               key=lambda q: math.hypot(q[0] - p[0], q[1] - p[1]))
    if inset_m > 0:
        ce = sum(v[0] for v in vs) / len(vs)
        cn = sum(v[1] for v in vs) / len(vs)
        d = math.hypot(ce - best[0], cn - best[1])
        if d > 0:
            f = min(inset_m, d) / d
            best = (best[0] + f * (ce - best[0]), best[1] + f * (cn - best[1]))
    return best


def constrain_target(fence: Fence, cur: Point, target: Point, same_m: float = 1e-6
                     ) -> tuple[Point, bool]:
    """The point to send for `target` from `cur`: inside the fence (the nearest fence point)
    and at most one leg from `cur` (shortened along the line). From inside the fence the
    result and the whole leg are inside (convexity). Returns (point, changed): changed when
    the point moved by over `same_m` (a mission passes flight.arrive_tol_m: a 40 m leg
    planned from a waypoint, flown from where the vehicle hovers a few cm off it, is cut by
    those cm and still reaches the same waypoint; that is no clip to report)."""
    t = nearest_inside(fence, target)
    d = math.hypot(t[0] - cur[0], t[1] - cur[1])
    if d > fence.max_leg_m:
        f = fence.max_leg_m / d
        t = (cur[0] + f * (t[0] - cur[0]), cur[1] + f * (t[1] - cur[1]))
        t = nearest_inside(fence, t)  # only moves it when cur was outside
    changed = math.hypot(t[0] - target[0], t[1] - target[1]) > same_m
    return (float(t[0]), float(t[1])), changed


def goto_violations(fence: Fence, cur: Point, target: Point, alt_m: float,
                    returning: bool = False) -> list[str]:
    """Every rule a goto to `target` at `alt_m` (above home) from `cur` breaks; [] = safe.
    A return into the fence (`returning`) may be longer than one leg."""
    bad = []
    if not all(math.isfinite(x) for x in (*target, alt_m)):
        bad.append(f"target {target} / altitude {alt_m} not finite")
        return bad
    if not contains(fence, target, tol_m=1e-3):
        bad.append(f"target ({target[0]:.2f}, {target[1]:.2f}) outside the fence")
    if not fence.min_alt_m <= alt_m <= fence.max_alt_m:
        bad.append(f"altitude {alt_m:.1f} m outside [{fence.min_alt_m}, {fence.max_alt_m}] m")
    leg = math.hypot(target[0] - cur[0], target[1] - cur[1])
    if not returning and leg > fence.max_leg_m + 1e-3:
        bad.append(f"leg {leg:.1f} m longer than {fence.max_leg_m} m")
    return bad


def assert_safe_goto(fence: Fence, cur: Point, target: Point, alt_m: float,
                     returning: bool = False) -> None:
    """Raise UnsafeCommand if the goto breaks a rule (never stripped, unlike `assert`)."""
    bad = goto_violations(fence, cur, target, alt_m, returning)
    if bad:
        raise UnsafeCommand("refused to send goto: " + "; ".join(bad))


def overspeed(v_east_mps: float, v_north_mps: float, max_speed_mps: float,
              tolerance: float = 1.0) -> bool:
    """Ground speed over `tolerance * max_speed_mps` (the fence's limit is a hard one; the
    caller asks for a few samples in a row, which absorbs a single noisy one)."""
    return math.hypot(v_east_mps, v_north_mps) > tolerance * max_speed_mps


def position_jump(prev: tuple[float, Point], cur: tuple[float, Point], max_speed_mps: float,
                  slack_m: float = 3.0) -> float | None:
    """Distance jumped (m) if going from prev (t_s, point) to cur needs more than twice the
    speed limit plus `slack_m` (GPS noise); else None."""
    (t0, p0), (t1, p1) = prev, cur
    d = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    allowed = 2.0 * max_speed_mps * max(t1 - t0, 0.0) + slack_m
    return d if d > allowed else None


def return_time_s(dist_home_m: float, alt_m: float, speed_mps: float,
                  descent_mps: float = 1.0) -> float:
    """Time to fly home and land: horizontal at cruise speed, then descend."""
    return dist_home_m / speed_mps + alt_m / descent_mps


def battery_used(seconds: float, use_per_min: float) -> float:
    """The battery fraction `seconds` of flight use at `use_per_min` (fraction per minute)."""
    return seconds * use_per_min / 60.0


def battery_reserve(dist_home_m: float, alt_m: float, *, speed_mps: float,
                    use_per_min: float, min_battery: float, factor: float) -> float:
    """The battery fraction needed to get home and land with `min_battery` left:
    min_battery + factor * (return time) * use_per_min / 60."""
    return min_battery + battery_used(factor * return_time_s(dist_home_m, alt_m, speed_mps),
                                      use_per_min)


def time_left_s(elapsed_s: float, budget_s: float, dist_home_m: float, alt_m: float,
                speed_mps: float, factor: float) -> float:
    """Flight time left after keeping enough (times `factor`) to fly home and land."""
    return budget_s - elapsed_s - factor * return_time_s(dist_home_m, alt_m, speed_mps)


def check_fence_config(cfg) -> str | None:
    """Why this config's fence is unsafe, or None: the polygon must be convex and contain
    the whole search area and the start waypoints."""
    poly = cfg.fence.polygon
    if poly:
        ok = isinstance(poly, list) and all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in p) for p in poly)
        if not ok:
            return (f"fence.polygon: got {poly!r}; expected a list of [east_m, north_m] "
                    "pairs of finite numbers")
        vs = [(float(p[0]), float(p[1])) for p in poly]
        if not is_convex(vs):
            return (f"fence.polygon: {vs} is not a convex polygon with 3 or more corners; "
                    "a straight leg between two points inside must stay inside")
    vs = fence_vertices(cfg)
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    for corner in rectangle((e0, e1), (n0, n1)):
        if not contains(vs, corner):
            return (f"fence: the fence is smaller than the search area (corner {corner} of "
                    f"site.east_m/site.north_m is outside it); grow the fence or shrink the "
                    "area")
    for i, wp in enumerate(cfg.flight.start_waypoints if poly else []):  # rectangle: config.py
        if not contains(vs, (float(wp[0]), float(wp[1]))):
            return (f"flight.start_waypoints[{i}]: ({wp[0]}, {wp[1]}) is outside the geofence; "
                    "move it inside the site")
    return None
