"""Will the autopilot catch what the agent leaves to it? Pure rules over a dict of the
autopilot's parameters (name -> value, as read over MAVLink) and a few of the site's limits,
for `agent preflight` (docs/SAFETY.md, "Before the flight: agent preflight").

The agent hands the vehicle back, and commands nothing, when its link, the sensor or the
pilot say so; what happens then is the autopilot's own failsafes: link loss (ArduPilot
FS_GCS_ENABLE; PX4 NAV_DLL_ACT, and COM_OBL_RC_ACT for the agent's offboard stream), the
radio (FS_THR_ENABLE; COM_RC_IN_MODE for a pilot who can take over), the battery
(BATT_FS_*; COM_LOW_BAT_ACT) and its own fence (FENCE_*; GF_*), which must enclose the
agent's fence (else the agent's legal legs trip it) and which an RTL must not climb out of.

Each rule returns `Finding`s: `blocking` ones make the vehicle not ready (exit 2), each
naming the parameter, its value and the safe value; the others are advice. Parameter
values follow ArduCopter 4.7-dev (90700977) and PX4 v1.15.2, the shared SITL builds.
Distances in metres, altitudes above home, battery levels as fractions 0..1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

Params = Mapping[str, float]


@dataclass(frozen=True)
class Finding:
    check: str  # the parameter (or "gas", "autopilot") the finding is about
    blocking: bool  # True: not ready
    message: str  # plain words: the value, what it means, the safe value
    ok: bool = False  # a check that passed, said for the record

    def __str__(self) -> str:
        tag = "NOT READY" if self.blocking else "ok" if self.ok else "advice"
        return f"{tag:<9}  {self.check}: {self.message}"


@dataclass(frozen=True)
class SiteLimits:
    """What the autopilot's settings are judged against (from site.yaml and home).

    reach_m: the farthest point of the agent's fence from home (m); altitude_m: the search
    altitude; max_alt_m: the site's ceiling (fence.max_alt_m); min_battery: the battery
    fraction the agent lands with (flight.min_battery), its reserve's floor."""

    reach_m: float
    altitude_m: float
    max_alt_m: float
    min_battery: float


def site_limits(cfg, home_en: tuple[float, float]) -> SiteLimits:
    """`SiteLimits` of a Config with home at `home_en` (local east/north m)."""
    from agent.safety.rules import fence_vertices

    reach = max(math.hypot(e - home_en[0], n - home_en[1]) for e, n in fence_vertices(cfg))
    return SiteLimits(reach, cfg.flight.altitude_m, cfg.fence.max_alt_m, cfg.flight.min_battery)


# Margins of "close around": an autopilot fence wider than the agent's by more than this is
# reported (advice) -- a runaway vehicle flies that far before the autopilot acts.
LOOSE_HORIZONTAL_M = 100.0
LOOSE_VERTICAL_M = 30.0


def _fmt(v: float | None) -> str:
    if v is None:
        return "absent"
    return f"{v:g}" if not float(v).is_integer() else f"{int(v)}"


def _missing(name: str, what: str) -> Finding:
    return Finding(name, True, f"not found on the autopilot ({what}); check the firmware or "
                   "the parameter's name")


def _action(p: Params, name: str, names: Mapping[int, str], safe: Sequence[int],
            what: str, suggest: int) -> list[Finding]:
    """An enumerated failsafe action: blocking unless one of `safe`."""
    if name not in p:
        return [_missing(name, what)]
    v = int(p[name])
    if v in safe:
        return []
    said = names.get(v, "unknown value")
    ok = ", ".join(f"{s} ({names[s]})" for s in safe)
    return [Finding(name, True, f"{_fmt(p[name])} ({said}): {what} would not bring the vehicle "
                    f"back safely; set {name} {suggest} ({names[suggest]}); safe: {ok}")]


# ---------------------------------------------------------------------------- ArduCopter
AP_FENCE_ACTION = {0: "report only", 1: "RTL or land", 2: "always land",
                   3: "SmartRTL or RTL or land", 4: "brake or land", 5: "SmartRTL or land"}
AP_FS_GCS = {0: "disabled", 1: "RTL", 2: "continue mission in Auto, else RTL",
             3: "SmartRTL or RTL", 4: "SmartRTL or land", 5: "land",
             6: "Auto DO_LAND_START or RTL", 7: "brake or land"}
AP_FS_THR = {0: "disabled", 1: "RTL", 2: "continue mission in Auto, else RTL", 3: "land",
             4: "SmartRTL or RTL", 5: "SmartRTL or land", 6: "Auto DO_LAND_START or RTL",
             7: "brake or land"}
AP_BATT_FS = {0: "none", 1: "land", 2: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or land",
              5: "terminate (motors off)", 6: "Auto DO_LAND_START or RTL", 7: "brake or land"}
AP_FENCE_ALT_MAX, AP_FENCE_CIRCLE, AP_FENCE_POLYGON = 1, 2, 4


def ap_fence(p: Params, lim: SiteLimits) -> list[Finding]:
    """FENCE_ENABLE on, FENCE_ACTION that acts, FENCE_TYPE with a ceiling and a horizontal
    limit; the ceiling (FENCE_ALT_MAX) and the circle (FENCE_RADIUS, about home) enclose
    the agent's fence (site ceiling fence.max_alt_m; reach_m)."""
    out: list[Finding] = []
    if "FENCE_ENABLE" not in p:
        return [_missing("FENCE_ENABLE", "the autopilot's own geofence")]
    if int(p["FENCE_ENABLE"]) != 1:
        out.append(Finding("FENCE_ENABLE", True, f"{_fmt(p['FENCE_ENABLE'])} (off): nothing "
                           "stops a vehicle that leaves the site if the agent cannot; set "
                           "FENCE_ENABLE 1"))
    out += _action(p, "FENCE_ACTION", AP_FENCE_ACTION, (1, 2, 3, 4, 5),
                   "a fence breach", 1)
    kinds = int(p.get("FENCE_TYPE", 0))
    margin = float(p.get("FENCE_MARGIN", 0.0))
    if not kinds & AP_FENCE_ALT_MAX:
        out.append(Finding("FENCE_TYPE", True, f"{kinds}: no altitude ceiling (bit 1); set "
                           f"FENCE_TYPE {kinds | AP_FENCE_ALT_MAX}"))
    else:
        ceiling = float(p.get("FENCE_ALT_MAX", 0.0))
        if ceiling - margin < lim.max_alt_m:
            out.append(Finding("FENCE_ALT_MAX", True, f"{_fmt(ceiling)} m (less FENCE_MARGIN "
                               f"{_fmt(margin)} m) is under the site's ceiling fence.max_alt_m "
                               f"{lim.max_alt_m:g} m: the agent's own band would trip it; set "
                               f"FENCE_ALT_MAX {math.ceil(lim.max_alt_m + margin + 5):d}"))
        elif ceiling - lim.max_alt_m > LOOSE_VERTICAL_M:
            over = ceiling - lim.max_alt_m
            out.append(Finding("FENCE_ALT_MAX", False, f"{_fmt(ceiling)} m, {over:.0f} m over "
                               f"the site's ceiling {lim.max_alt_m:g} m: a climbing vehicle "
                               "goes that far before the autopilot acts; FENCE_ALT_MAX "
                               f"{math.ceil(lim.max_alt_m + margin + 5):d} is closer"))
    if not kinds & (AP_FENCE_CIRCLE | AP_FENCE_POLYGON):
        out.append(Finding("FENCE_TYPE", True, f"{kinds}: no horizontal fence (circle bit 2 or "
                           f"polygon bit 4); set FENCE_TYPE {kinds | AP_FENCE_CIRCLE}"))
    if kinds & AP_FENCE_CIRCLE:
        radius = float(p.get("FENCE_RADIUS", 0.0))
        need = lim.reach_m + margin
        if radius < need:
            out.append(Finding("FENCE_RADIUS", True, f"{_fmt(radius)} m about home does not "
                               f"enclose the agent's fence (its farthest point is "
                               f"{lim.reach_m:.0f} m from home, plus FENCE_MARGIN "
                               f"{_fmt(margin)} m): legs inside the site would trip it; set "
                               f"FENCE_RADIUS {math.ceil(need + 10):d}"))
        elif radius - lim.reach_m > LOOSE_HORIZONTAL_M:
            out.append(Finding("FENCE_RADIUS", False, f"{_fmt(radius)} m, "
                               f"{radius - lim.reach_m:.0f} m beyond the agent's fence: a "
                               "runaway goes that far before the autopilot acts; "
                               f"FENCE_RADIUS {math.ceil(lim.reach_m + margin + 10):d} is closer"))
    if kinds & AP_FENCE_POLYGON and float(p.get("FENCE_TOTAL", 0.0)) > 0:
        out.append(Finding("FENCE_TYPE", False, f"a polygon fence of "
                           f"{_fmt(p['FENCE_TOTAL'])} points is loaded: check in the ground "
                           "station that it encloses the agent's fence (`agent plan --qgc` "
                           "shows it); it is not read here"))
    return out


def ap_rtl_alt(p: Params, lim: SiteLimits) -> list[Finding]:
    """RTL_ALT (cm): an RTL climbs to it first; over the site's ceiling or into the
    autopilot's own fence ceiling is not a safe way home."""
    if "RTL_ALT" not in p:
        return [_missing("RTL_ALT", "the altitude of a return to launch")]
    alt = float(p["RTL_ALT"]) / 100.0
    out = []
    if alt > lim.max_alt_m:
        out.append(Finding("RTL_ALT", True, f"{_fmt(p['RTL_ALT'])} cm: an RTL climbs to "
                           f"{alt:g} m, over the site's ceiling fence.max_alt_m "
                           f"{lim.max_alt_m:g} m; set RTL_ALT "
                           f"{int(100 * lim.max_alt_m)} or less"))
    if int(p.get("FENCE_TYPE", 0)) & AP_FENCE_ALT_MAX and int(p.get("FENCE_ENABLE", 0)) == 1:
        ceiling = float(p.get("FENCE_ALT_MAX", math.inf)) - float(p.get("FENCE_MARGIN", 0.0))
        if alt > ceiling:
            out.append(Finding("RTL_ALT", True, f"{alt:g} m is above the autopilot's fence "
                               f"ceiling (FENCE_ALT_MAX less FENCE_MARGIN, {ceiling:g} m): "
                               f"the way home breaches its own fence; set RTL_ALT "
                               f"{int(100 * min(ceiling, lim.max_alt_m))} or less"))
    if alt <= 0:
        out.append(Finding("RTL_ALT", False, "0: an RTL returns at the altitude it is at "
                           f"(the search flies at {lim.altitude_m:g} m); check the way home is "
                           "clear at that height"))
    return out


def ap_link_failsafes(p: Params, lim: SiteLimits) -> list[Finding]:
    """FS_GCS_ENABLE (the ground station's link) and FS_THR_ENABLE (the pilot's radio):
    not disabled."""
    out = _action(p, "FS_GCS_ENABLE", AP_FS_GCS, (1, 2, 3, 4, 5, 6, 7),
                  "losing the ground station's link", 1)
    out += _action(p, "FS_THR_ENABLE", AP_FS_THR, (1, 2, 3, 4, 5, 6, 7),
                   "losing the pilot's radio", 1)
    return out


def ap_battery(p: Params, lim: SiteLimits) -> list[Finding]:
    """A battery monitor, low and critical failsafes that act (BATT_FS_LOW_ACT,
    BATT_FS_CRT_ACT) at levels that are set (BATT_LOW_VOLT / BATT_LOW_MAH, BATT_CRT_*), the
    low level under the agent's own floor flight.min_battery (so the agent ends first)."""
    if "BATT_MONITOR" in p and int(p["BATT_MONITOR"]) == 0:
        return [Finding("BATT_MONITOR", True, "0 (no battery monitor): no battery failsafe "
                        "and no battery level for the agent's reserve; set BATT_MONITOR to "
                        "the vehicle's monitor (e.g. 4, analog voltage and current)")]
    safe = (1, 2, 3, 4, 6, 7)
    out = _action(p, "BATT_FS_LOW_ACT", AP_BATT_FS, safe, "a low battery", 2)
    out += _action(p, "BATT_FS_CRT_ACT", AP_BATT_FS, safe, "a critical battery", 1)
    cap = float(p.get("BATT_CAPACITY", 0.0))
    for level, word in (("LOW", "low"), ("CRT", "critical")):
        volt, mah = float(p.get(f"BATT_{level}_VOLT", 0.0)), float(p.get(f"BATT_{level}_MAH", 0.0))
        if volt <= 0 and mah <= 0:
            frac = 0.15 if level == "LOW" else 0.08
            hint = f"BATT_{level}_MAH {int(frac * cap)}" if cap > 0 else f"BATT_{level}_VOLT"
            out.append(Finding(f"BATT_{level}_VOLT/MAH", True, f"both 0: the {word} "
                               f"battery failsafe never fires; set {hint} "
                               f"({frac:.0%} of BATT_CAPACITY {_fmt(cap)} mAh)"))
    low = float(p.get("BATT_LOW_MAH", 0.0))
    if low > 0 and cap > 0 and low / cap >= lim.min_battery:
        out.append(Finding("BATT_LOW_MAH", False, f"{_fmt(low)} mAh is {low / cap:.0%} of "
                           f"BATT_CAPACITY, at or over the agent's floor flight.min_battery "
                           f"{lim.min_battery:.0%}: the autopilot's failsafe ends the search "
                           "before the agent's reserve does (safe, but the agent's own end "
                           "never comes); lower BATT_LOW_MAH or raise flight.min_battery"))
    return out


def check_ardupilot(p: Params, lim: SiteLimits) -> list[Finding]:
    return ap_fence(p, lim) + ap_rtl_alt(p, lim) + ap_link_failsafes(p, lim) \
        + ap_battery(p, lim)


# ---------------------------------------------------------------------------- PX4
PX4_OBL = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land",
           5: "Hold", 6: "Terminate", 7: "Disarm"}
PX4_DLL = {0: "disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
PX4_GF = {0: "none", 1: "warning only", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}
PX4_RC_IN = {0: "RC transmitter only", 1: "MAVLink joystick only",
             2: "RC and joystick, with fallback", 3: "RC or joystick, first kept",
             4: "stick input disabled"}
PX4_LOW_BAT = {0: "warning only", 1: "Return", 2: "Land",
               3: "Return at critical, Land at emergency"}


def offboard_loss_param(p: Params) -> str:
    """The offboard-loss action's name in this PX4 build: COM_OBL_RC_ACT (v1.14 and later),
    COM_OBL_ACT in older builds without it."""
    return "COM_OBL_ACT" if "COM_OBL_RC_ACT" not in p and "COM_OBL_ACT" in p \
        else "COM_OBL_RC_ACT"


def px4_offboard_loss(p: Params, lim: SiteLimits) -> list[Finding]:
    """What PX4 does when the agent's offboard setpoints stop (the agent died or lost its
    link): Position (a pilot with sticks takes it; without RC PX4 falls back to Hold),
    Return, Land or Hold; never a drifting Altitude / Manual mode, Terminate or Disarm."""
    name = offboard_loss_param(p)
    out = _action(p, name, PX4_OBL, (0, 3, 4, 5), "losing the agent's offboard stream", 3)
    t = p.get("COM_OF_LOSS_T")
    if t is not None and float(t) > 5.0:
        out.append(Finding("COM_OF_LOSS_T", False, f"{_fmt(t)} s: the vehicle holds the "
                           "agent's last setpoint that long after the agent is gone; 1 s is "
                           "the default"))
    return out


def px4_link_and_rc(p: Params, lim: SiteLimits) -> list[Finding]:
    """NAV_DLL_ACT (the ground link lost, agent's included): Hold, Return or Land;
    COM_RC_IN_MODE: some stick input, so the pilot can take over."""
    out = _action(p, "NAV_DLL_ACT", PX4_DLL, (1, 2, 3), "losing the ground link", 2)
    if "COM_RC_IN_MODE" not in p:
        return out + [_missing("COM_RC_IN_MODE", "the pilot's stick input")]
    mode = int(p["COM_RC_IN_MODE"])
    if mode == 4:
        out.append(Finding("COM_RC_IN_MODE", True, "4 (stick input disabled): the pilot "
                           "cannot take over; set COM_RC_IN_MODE 0 (RC transmitter), 2 or 3"))
    elif mode == 1:
        out.append(Finding("COM_RC_IN_MODE", False, "1 (MAVLink joystick only): a radio "
                           "transmitter is ignored; the pilot needs a joystick on the ground "
                           "station (set 0, 2 or 3 for a transmitter)"))
    return out


def px4_fence(p: Params, lim: SiteLimits) -> list[Finding]:
    """GF_ACTION that acts; GF_MAX_HOR_DIST / GF_MAX_VER_DIST (about home, 0 = off)
    enclosing the agent's fence; RTL_RETURN_ALT under the site's ceiling and the fence."""
    out = _action(p, "GF_ACTION", PX4_GF, (2, 3, 5), "a geofence breach", 3)
    hor, ver = float(p.get("GF_MAX_HOR_DIST", 0.0)), float(p.get("GF_MAX_VER_DIST", 0.0))
    if hor <= 0:
        out.append(Finding("GF_MAX_HOR_DIST", True, "0 (no horizontal limit): nothing stops a "
                           "vehicle that leaves the site if the agent cannot; set "
                           f"GF_MAX_HOR_DIST {math.ceil(lim.reach_m + 10):d} (the agent's "
                           f"fence reaches {lim.reach_m:.0f} m from home)"))
    elif hor < lim.reach_m:
        out.append(Finding("GF_MAX_HOR_DIST", True, f"{_fmt(hor)} m does not enclose the "
                           f"agent's fence ({lim.reach_m:.0f} m from home at its farthest): "
                           f"legs inside the site would trip it; set GF_MAX_HOR_DIST "
                           f"{math.ceil(lim.reach_m + 10):d}"))
    elif hor - lim.reach_m > LOOSE_HORIZONTAL_M:
        out.append(Finding("GF_MAX_HOR_DIST", False, f"{_fmt(hor)} m, {hor - lim.reach_m:.0f} m "
                           "beyond the agent's fence: a runaway goes that far first"))
    if ver <= 0:
        out.append(Finding("GF_MAX_VER_DIST", True, "0 (no ceiling): set GF_MAX_VER_DIST "
                           f"{math.ceil(lim.max_alt_m + 5):d} (the site's ceiling "
                           f"fence.max_alt_m is {lim.max_alt_m:g} m)"))
    elif ver < lim.max_alt_m:
        out.append(Finding("GF_MAX_VER_DIST", True, f"{_fmt(ver)} m is under the site's ceiling "
                           f"fence.max_alt_m {lim.max_alt_m:g} m; set GF_MAX_VER_DIST "
                           f"{math.ceil(lim.max_alt_m + 5):d}"))
    if "RTL_RETURN_ALT" in p:
        rtl = float(p["RTL_RETURN_ALT"])
        top = min(lim.max_alt_m, ver if ver > 0 else math.inf)
        if rtl > top:
            out.append(Finding("RTL_RETURN_ALT", True, f"{_fmt(rtl)} m: a Return climbs over "
                               f"the site's ceiling / the geofence ({top:g} m); set "
                               f"RTL_RETURN_ALT {math.floor(top):d} or less"))
    return out


def px4_battery(p: Params, lim: SiteLimits) -> list[Finding]:
    """COM_LOW_BAT_ACT acts (not warning only); BAT_LOW_THR under flight.min_battery."""
    out = _action(p, "COM_LOW_BAT_ACT", PX4_LOW_BAT, (1, 2, 3), "a low battery", 3) \
        if "COM_LOW_BAT_ACT" in p else []
    low = p.get("BAT_LOW_THR")
    if low is not None and float(low) >= lim.min_battery:
        out.append(Finding("BAT_LOW_THR", False, f"{float(low):.0%}, at or over the agent's "
                           f"floor flight.min_battery {lim.min_battery:.0%}: PX4 acts before "
                           "the agent's own reserve does"))
    return out


def check_px4(p: Params, lim: SiteLimits) -> list[Finding]:
    return px4_offboard_loss(p, lim) + px4_link_and_rc(p, lim) + px4_fence(p, lim) \
        + px4_battery(p, lim)


# ---------------------------------------------------------------------------- the sensor
@dataclass(frozen=True)
class GasSample:
    """NAMED_VALUE_FLOAT seen while listening: `times_s` / `values` of the configured name
    (vehicle clock s, sensor units), `other_names` (name -> count) of every other name."""

    name: str
    times_s: Sequence[float]
    values: Sequence[float]
    other_names: Mapping[str, int]
    listened_s: float  # vehicle seconds listened


def check_gas(g: GasSample, *, hover_s: float, min_valid_readings: int, min_value: float,
              max_value: float, stuck_count: int) -> list[Finding]:
    """Gas readings of the configured name arrive, at a rate that fills a hover
    (rate x flight.hover_s >= flight.min_valid_readings), with values the agent accepts
    (finite, within sensor.min_value..max_value, not all identical)."""
    n = len(g.times_s)
    if n == 0:
        seen = ", ".join(f"{k!r} x{v}" for k, v in sorted(g.other_names.items())) or "none"
        return [Finding("gas", True, f"no NAMED_VALUE_FLOAT named {g.name!r} in "
                        f"{g.listened_s:.0f} s (other names seen: {seen}); check the sensor "
                        "and sensor.name")]
    span = max(g.times_s) - min(g.times_s)
    rate = (n - 1) / span if n > 1 and span > 0 else 0.0
    per_hover = rate * hover_s
    out = []
    if per_hover < min_valid_readings:
        out.append(Finding("gas", True, f"{n} {g.name!r} readings in {g.listened_s:.0f} s "
                           f"({rate:.2f} Hz): a hover of flight.hover_s {hover_s:g} s gets "
                           f"~{per_hover:.0f}, under flight.min_valid_readings "
                           f"{min_valid_readings}; raise the sensor's rate or hover_s"))
    bad = [v for v in g.values if not (math.isfinite(v) and min_value <= v <= max_value)]
    if bad:
        out.append(Finding("gas", len(bad) == n, f"{len(bad)} of {n} readings are NaN or "
                           f"outside sensor.min_value..max_value [{min_value:g}, "
                           f"{max_value:g}] (e.g. {bad[0]:g}); the agent rejects them"))
    if n >= stuck_count and not bad and len(set(g.values)) == 1:
        out.append(Finding("gas", True, f"all {n} readings are {g.values[0]:g}: a stuck "
                           "sensor; the agent rejects repeated values"))
    if not out:
        out.append(Finding("gas", False, f"{g.name!r} at {rate:.2f} Hz (~{per_hover:.0f} "
                           f"readings a hover), {min(g.values):g}..{max(g.values):g}",
                           ok=True))
    return out


def ready(findings: Sequence[Finding]) -> bool:
    return not any(f.blocking for f in findings)
