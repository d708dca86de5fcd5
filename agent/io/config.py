"""Site configuration (`site.yaml`): schema, defaults and validation.

Each key is marked user-facing (the ~20 a crew sets for a site: `agent config`) or tuning
(the model's parameters: `agent config --all`); `agent.io.config_doc` writes both.

Every section is a frozen dataclass; `load_config` checks every key against it and
raises `ConfigError` naming the key path, the bad value and what is allowed. Unknown
keys are errors (a typo must not silently fall back to a default).

Units: metres, seconds, m/s, m^2/s. Positions are local east/north metres about
`site.origin` (WGS84). Wind vectors point where the air moves TOWARD.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from agent.io.config_retired import RETIRED, split_retired


class ConfigError(ValueError):
    """A bad site config. The message names the key, the value and the fix."""


def _spec(doc: str, *, lo: float | None = None, hi: float | None = None,
          choices: tuple | None = None, lo_open: bool = False, user: bool = False) -> dict:
    """A field's metadata: meaning and unit, bounds, choices; `user`: a key a crew sets for
    a site (written by `agent config`), else a tuning key (`agent config --all`)."""
    return {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open,
            "user": user}


def _f(default, doc, **kw):
    if isinstance(default, list | dict):
        # deep copy: nested lists (start_waypoints) must not be shared between instances
        return field(default_factory=lambda: copy.deepcopy(typing.cast(Any, default)),
                     metadata=_spec(doc, **kw))
    return field(default=default, metadata=_spec(doc, **kw))


@dataclass(frozen=True)
class OriginCfg:
    lat: float = _f(55.9445, "WGS84 latitude of local (0, 0), degrees", lo=-90, hi=90, user=True)
    lon: float = _f(-3.1892, "WGS84 longitude of local (0, 0), degrees", lo=-180, hi=180, user=True)
    alt_m: float = _f(0.0, "ground height of local (0, 0) above mean sea level, m (the "
                      "planned home of `agent plan --qgc`; flight altitudes stay above home)",
                      lo=-500.0, hi=9000.0)


@dataclass(frozen=True)
class SiteCfg:
    origin: OriginCfg = field(default_factory=OriginCfg, metadata=_spec("site origin"))
    east_m: list = _f([0.0, 80.0], "search area east range [min, max], local metres", user=True)
    north_m: list = _f([0.0, 80.0], "search area north range [min, max], local metres", user=True)


@dataclass(frozen=True)
class ResponseCfg:
    """The sensor's own first-order response (agent.science.sensor_response)."""

    rise_s: float = _f(0.0, "time constant of the reading rising toward more gas, s (MOX "
                       "TGS2620 ~3; 0 = instant)", lo=0.0, hi=600.0, user=True)
    decay_s: float = _f(0.0, "time constant of the reading decaying toward less gas, s "
                        "(MOX TGS2620 ~16; 0 = instant)", lo=0.0, hi=600.0, user=True)


@dataclass(frozen=True)
class SensorCfg:
    name: str = _f("CO2", "NAMED_VALUE_FLOAT name of the gas reading", user=True)
    source: str = _f("mavlink", "where readings come from: mavlink (NAMED_VALUE_FLOAT "
                     "`name` from the vehicle: the autopilot, e.g. contrib/ardupilot/"
                     "gas_sensor.lua, or any of its components) or a serial sensor on this "
                     "computer, serial:///dev/ttyUSB0:9600 (one ASCII number per line)", user=True)
    units: str = _f("ppm", "sensor units (display only)")
    ambient: Any = _f("auto", "ambient background in sensor units, or 'auto' (low quantile)",
                      user=True)
    ambient_quantile: float = _f(0.1, "quantile of the readings used as ambient when 'auto'",
                                 lo=0.0, hi=0.5)
    noise_fraction: float = _f(0.1, "multiplicative sensor noise (fraction of the reading)",
                               lo=0.0, hi=2.0)
    noise_floor: float = _f(2.0, "additive sensor noise floor, sensor units (1 sigma)",
                            lo=0.0, lo_open=True, user=True)
    min_value: float = _f(0.0, "lowest plausible reading, sensor units (a gas reading is "
                          "never negative)")
    max_value: float = _f(1e9, "highest plausible reading, sensor units")
    stale_timeout_s: float = _f(5.0, "no new reading for this long = sensor stale, s",
                                lo=0.0, lo_open=True)
    dead_timeout_s: float = _f(30.0, "stale for this long = sensor dead (ends the mission), "
                               "s (vehicle clock)", lo=0.0, lo_open=True)
    stuck_count: int = _f(10, "the same value this many times in a row = stuck; those "
                          "readings are rejected", lo=2)
    response: ResponseCfg = field(default_factory=ResponseCfg, metadata=_spec(
        "the sensor's lag: the model passes its prediction along the path flown through "
        "it (both 0 = an ideal sensor)"))


@dataclass(frozen=True)
class ModelCfg:
    cell_m: float = _f(1.0, "simulation cell size, m", lo=0.05, hi=20.0)
    candidate_spacing_m: float = _f(1.0, "spacing of candidate source locations, m",
                                    lo=0.05, hi=50.0)
    diffusivity_m2ps: float = _f(1.5, "eddy diffusivity of the gas, m^2/s", lo=0.0,
                                 lo_open=True, hi=100.0)
    dt_s: Any = _f("auto", "simulation time step, s, or 'auto' (from the accuracy target)")
    courant: float = _f(0.5, "accuracy target for 'auto' dt: cells moved per step",
                        lo=0.05, hi=1.0)
    diffusion: str = _f("explicit", "diffusion scheme: explicit (separable, fast) or "
                        "implicit (Stam's Jacobi solve)", choices=("explicit", "implicit"))
    diffusion_tol: float = _f(1e-5, "implicit diffusion solved to this fraction of the "
                              "field's maximum (model.diffusion: implicit)", lo=1e-12, hi=1e-2)
    max_wind_mps: float = _f(6.0, "wind speed the 'auto' dt is sized for, m/s", lo=0.1)
    spinup_s: Any = _f("auto", "how long the leak is simulated before the first reading, s")
    model_error: float = _f(0.5, "model discrepancy of an observation's mean: standard "
                            "deviation on the log (asinh) scale, ~ a factor exp(0.8)", lo=0.0,
                            hi=10.0)
    model_error_max: float = _f(2.0, "largest model discrepancy marginalised over: the "
                                "likelihood averages model_error_levels scales from "
                                "model_error to this (geometric), so data a narrow error "
                                "cannot explain (an intermittent plume) widen it", lo=0.0,
                                hi=10.0)
    model_error_levels: int = _f(3, "discrepancy scales averaged (1: model_error only)",
                                 lo=1, hi=9)
    fluctuation_max: float = _f(1.0, "fluctuation intensity the error models are built "
                                "for: where the plume was seen (windows 2 sensor floors "
                                "above ambient), the median std/mean of its readings less "
                                "the sensor noise; above it (an intermittent plume) the "
                                "sharp regime is left out and each window weighs "
                                "(fluctuation_max / intensity)^2", lo=0.0, lo_open=True)
    fluctuation_spikes: bool = _f(False, "count as 'seen' also the windows whose readings "
                                  "spread over 2 floors about a small positive mean (a thin "
                                  "plume's few spikes), when measuring the fluctuation "
                                  "intensity")
    tail_dof: float = _f(3.0, "degrees of freedom of the Student-t model error (heavy "
                         "tails: a missed or unexpected plume is not impossible)", lo=0.5,
                         hi=1e6)
    direction_sd_deg: float = _f(0.0, "spread of the plume's direction about the modelled "
                                 "wind's (meander, wind error), degrees: each prediction is "
                                 "the mean over the field rotated about the source (0: off)",
                                 lo=0.0, hi=60.0)
    physics_members: list = _f([[1.0, 0.0]], "plume physics marginalised over: [diffusivity "
                               "factor, direction spread deg] pairs, one simulation each "
                               "(agent.science.physics); the first is the configured "
                               "physics, more average the likelihood over a meander-widened "
                               "or direction-spread plume")
    meander_sd_deg: float = _f(0.0, "direction bias of a meandering plume, marginalised "
                               "per observation window (agent.science.meander): its normal "
                               "sd, degrees (0: off; else one simulation per bias node)",
                               lo=0.0, hi=60.0)
    meander_always: bool = _f(False, "score the windows' means with the meander "
                              "marginalised too (the hits of a plume of filaments and the "
                              "exclusion map always use it)")
    background_error: float = _f(0.25, "model error where the model predicts no gas, on the "
                                 "asinh scale (units of the sensor floor): how readily gas "
                                 "off the modelled plume is excused", lo=0.0, lo_open=True,
                                 hi=10.0)
    miss_probability: float = _f(0.3, "chance that an observation inside the modelled plume "
                                 "sees none of it (intermittency); such a miss costs a "
                                 "candidate at most -log of this", lo=0.0, hi=0.95)
    encounter: str = _f("off", "where the leak is from hits and misses "
                        "(agent.science.encounter) instead of the windows' means: "
                        "'filaments' (where the plume came as filaments, "
                        "filament_max_s), 'intermittent' (that, or where the readings "
                        "show an intermittent plume, fluctuation_max), 'always' or 'off'",
                        choices=("off", "filaments", "intermittent", "always"))
    filament_max_s: float = _f(2.0, "a plume whose hits (encounter_level) last less than "
                               "this on average came as filaments (a thin plume's passing "
                               "spikes), s (0: never)", lo=0.0)
    encounter_evidence: bool = _f(True, "p_leak (is there a leak?) from the encounter "
                                  "likelihood's hits and misses rather than the windows' "
                                  "means: a thin plume's few spikes are strong evidence a "
                                  "mean dilutes")
    encounter_level: float = _f(4.0, "a reading this many sensor floors above ambient is a "
                                "hit (encounter likelihood)", lo=0.5)
    encounter_time_s: float = _f(2.0, "one independent look per this long of a window "
                                 "(filaments last a few seconds; 10 s with encounter "
                                 "'filaments': hits cluster over the seconds the meander "
                                 "takes to move the plume across the sensor), s", lo=0.0)
    encounter_false_rate: float = _f(1e-3, "chance a look hits with no source there (noise, "
                                     "an ambient estimate off)", lo=1e-9, hi=0.5)
    encounter_miss: float = _f(0.6, "the encounter likelihood's chance that a window inside "
                               "a source's modelled plume met none of its filaments (the "
                               "meander carried them elsewhere for the whole hover)",
                               lo=0.0, hi=0.95)
    encounter_near_m: float = _f(0.0, "the encounter likelihood takes a look d m from a "
                                 "candidate source to meet its filaments with the mean "
                                 "plume's chance times 1 - exp(-(d / this)^2): near a source "
                                 "the real plume is a thin meandering line a hover rarely "
                                 "meets, m (0: off)", lo=0.0)
    encounter_far_m: float = _f(0.0, "and times exp(-d / this): far downwind the filaments "
                                "are too dilute to read as hits, m (0: off)", lo=0.0)
    encounter_weigh_windows: bool = _f(True, "the encounter likelihood also weighs each "
                                       "window by min(1, its duration / 15 s), as the "
                                       "concentration likelihood does (false: its looks "
                                       "alone count, so a hit in a leg's sub-second window "
                                       "is one look that hit)")
    exclusion_miss: float = _f(0.8, "the exclusion map's chance that a silent hover inside "
                               "a source's modelled plume missed it (at least "
                               "miss_probability): how cautious 'a leak here would have been "
                               "seen' is on thin, meandering plumes", lo=0.0, hi=0.95)
    exclusion_time_s: float = _f(30.0, "the exclusion map counts the silent observations "
                                 "of one such block of the flight as one look (a thin "
                                 "plume's path decorrelates over the meander time), s (0: "
                                 "each observation its own look)", lo=0.0)
    window_s: float = _f(32.0, "readings of one hover are pooled into observations of at "
                         "most this long, s (a hover at one place is one look at the "
                         "plume there: its readings share the model's error)", lo=0.1)
    min_release_rate: Any = _f("auto", "smallest release the search is for, sensor "
                               "units*m^2/s, or 'auto' (its mean plume reads 2 noise "
                               "floors 10 m downwind in the first wind)")
    release_levels: int = _f(16, "release rates marginalised over, log-spaced from "
                             "min_release_rate to max_release_rate", lo=2, hi=256)
    prior_leak: float = _f(0.5, "prior probability that a leak above min_release_rate is "
                           "in the search area", lo=0.0, lo_open=True, hi=0.999)
    plume_missed: float = _f(0.0, "chance that the plume met none of the readings wherever "
                             "the leak is (a thin plume the meander kept off every hover "
                             "and leg): each candidate's likelihood is at least this times "
                             "no source's, so readings that met nothing rule no place out "
                             "by more than -log of it (0: off)", lo=0.0, hi=0.5)
    detect_p: float = _f(0.95, "posterior leak probability at which a leak is declared "
                         "detected", lo=0.5, hi=0.999999)
    min_readings: int = _f(5, "fewer readings than this: too little data to answer", lo=1)
    max_release_rate: float = _f(1e5, "upper bound of the release rate, sensor units*m^2/s",
                                 lo=0.0, lo_open=True)
    memory_budget_mb: Any = _f("auto", "largest memory one estimate may hold, MB, or "
                               "'auto' (half the machine's RAM): a site, grid or flight "
                               "over it is refused before work starts, naming the fix")
    coarse_to_fine: str = _f("auto", "offline localization of more candidates than "
                             "model.coarse_to_fine_candidates: 'auto' scores a coarse grid "
                             "first, then the fine one only where the coarse posterior lives "
                             "(a second simulation); 'off' scores every fine candidate",
                             choices=("auto", "off"))
    coarse_to_fine_candidates: int = _f(250_000, "candidate count above which "
                                        "model.coarse_to_fine applies; also the most "
                                        "candidates each of its passes scores", lo=16)
    online_candidates: int = _f(65_536, "in flight (and plan --log, resume, the harness) "
                                "a site with more candidates than this is scored on f x "
                                "model.candidate_spacing_m, f the smallest integer leaving at "
                                "most this many (500 m at 1 m: 2 m); agent localize keeps "
                                "the fine grid", lo=16)
    time_budget_s: Any = _f("auto", "longest one estimate (agent localize) may take on this "
                            "machine, s, or 'auto' (600 s): a site, grid or flight over it by "
                            "the cost model is refused before work starts, naming the fix")


@dataclass(frozen=True)
class WindCfg:
    k: float = _f(15.3, "speed = k * tan(tilt)^p, m/s", lo=0.0, lo_open=True)
    p: float = _f(0.73, "exponent of the tilt law", lo=0.1, hi=3.0)
    roll_bias_deg: float = _f(0.15, "roll read at zero wind, degrees", lo=-10, hi=10)
    pitch_bias_deg: float = _f(0.0, "pitch read at zero wind, degrees", lo=-10, hi=10)
    table_tilt_deg: list = _f([], "optional monotone calibration table: tilts, degrees")
    table_speed_mps: list = _f([], "optional monotone calibration table: speeds, m/s")
    max_tilt_deg: float = _f(35.0, "tilts above this are implausible and rejected, degrees",
                             lo=1.0, hi=80.0)
    max_accel_mps2: float = _f(0.5, "samples taken while accelerating more are rejected, m/s^2",
                               lo=0.0, lo_open=True)
    window_s: float = _f(5.0, "wind is estimated continuously, one value per window, s",
                         lo=0.5, hi=120.0)
    autopilot: str = _f("record", "use of the autopilot's own wind: record, prefer, fuse",
                        choices=("record", "prefer", "fuse"))
    max_disagreement_mps: float = _f(2.0, "our wind this far from the autopilot's own is "
                                     "flagged in the log, m/s", lo=0.0, lo_open=True)
    settle_speed_mps: float = _f(0.3, "a hover sample counts for the wind only once the "
                                 "ground speed is under this, m/s", lo=0.0, lo_open=True)
    settle_tilt_rate_dps: float = _f(3.0, "... and the tilt changes slower than this, deg/s "
                                     "(both held for wind.settle_s)", lo=0.0, lo_open=True)
    settle_s: float = _f(1.0, "how long a hovering vehicle must have been steady (speed, "
                         "acceleration and tilt rate) before its samples count, s", lo=0.0,
                         hi=30.0)
    self_calibrate: bool = _f(True, "fly with the in-flight fit of k, p and the attitude "
                              "bias (legs between two slow windows that agree on the wind, "
                              "and the autopilot's wind) once it is determined and consistent; "
                              "false: fit, log and flag a mismatch only")
    calibration_pattern: bool = _f(False, "fly a short triangle (3 legs 120 deg apart, "
                                   "inside the fence) after take-off to calibrate at once")
    calibration_leg_m: float = _f(25.0, "leg length of the calibration pattern, m", lo=3.0,
                                  hi=200.0)
    calibration_group_s: float = _f(90.0, "longest group (slow window, legs, slow window) "
                                    "whose wind is taken as one in the calibration fit, s",
                                    lo=10.0, hi=3600.0)
    noise_mps: float = _f(0.2, "1-sigma error of a window's wind per component once the "
                          "law is fitted (measured: PX4 SIH in zero wind 0.14-0.25, "
                          "ArduCopter SITL 0.10-0.14); the model uses each window's speed "
                          "debiased for it, so a wind within its noise is calm, m/s (0: off)",
                          lo=0.0)
    rederive_mps: float = _f(0.25, "a refit of the tilt law that moves some past wind "
                             "window by more than this re-derives the whole wind history "
                             "with it and re-runs the estimate over every reading (the "
                             "windows before the first fit were derived with the configured "
                             "law), m/s", lo=0.0)


@dataclass(frozen=True)
class FlightCfg:
    altitude_m: float = _f(4.0, "flight altitude above home, m", lo=0.5, user=True)
    speed_mps: float = _f(3.0, "cruise speed between waypoints, m/s", lo=0.1, hi=20.0, user=True)
    hover_s: float = _f(20.0, "hover time at each waypoint, s", lo=1.0, user=True)
    min_valid_readings: int = _f(5, "a hover with fewer valid readings is short (see "
                                 "flight.short_hover)", lo=1)
    short_hover: str = _f("repeat", "a short hover is repeated at the same point, or "
                          "skipped (no update, on to the next point)",
                          choices=("repeat", "skip"))
    max_short_hovers: int = _f(2, "this many short hovers in a row = the sensor is dead "
                               "(ends the mission)", lo=1)
    transit_readings: bool = _f(False, "keep the valid gas readings taken on the legs "
                                "between hovers, each at its place on the leg, and score them "
                                "with the next hover's (false: hover readings only)")
    start_waypoints: list = _f([[20.0, 20.0], [60.0, 20.0]],
                               "first waypoints, [[east_m, north_m], ...] local metres", user=True)
    planner: str = _f("info", "next-waypoint rule: info (entropy) or map (most likely source)",
                      choices=("info", "map"))
    max_leg_m: float = _f(40.0, "longest single leg, m", lo=0.0, lo_open=True)
    acquire_miss: float = _f(0.5, "before the plume is met: the chance a hover inside a "
                             "candidate's modelled plume misses it (thin, meandering "
                             "plumes), so a silent hover rules a candidate out by at most "
                             "-log of this", lo=1e-6, hi=0.99)
    cast_spacing_m: float = _f(8.0, "before the plume is met: points within about this of "
                               "an earlier hover are discounted, so the search casts "
                               "across the plume's likely path, m (0: off)", lo=0.0)
    acquire_reach_m: float = _f(10.0, "before the plume is met: a candidate's plume is "
                                "looked for near it, its mean plume's hit rate d m away "
                                "scaled by exp(-d / this) (a filament far downwind is too "
                                "dilute to read as a hit), m (0: the mean plume's)", lo=0.0)
    surge_m: float = _f(0.0, "before the plume is detected: after a hover that met it (a "
                        "reading over 4 noise floors), the next hover this far upwind of it "
                        "(a moth's surge), m (0: off)", lo=0.0)
    takeoff: bool = _f(True, "take off if on the ground (else the vehicle must be airborne)")
    end_action: str = _f("land", "after the mission (and after a fault): land, rtl or hold",
                         choices=("land", "rtl", "hold"), user=True)
    reserve_action: str = _f("rtl", "when the battery reserve or the flight-time budget "
                             "runs out: rtl, land or hold", choices=("land", "rtl", "hold"))
    signal_action: str = _f("hold", "on SIGINT/SIGTERM during `agent fly`: hold, land or rtl",
                            choices=("land", "rtl", "hold"))
    max_iterations: int = _f(20, "most hovers after the start waypoints", lo=1)
    min_iterations: int = _f(3, "fewest hovers after the start waypoints before converging",
                             lo=0)
    max_flight_s: float = _f(900.0, "flight-time budget, s (vehicle clock)", lo=10.0, user=True)
    battery_use_per_min: float = _f(0.03, "battery fraction used per minute of flight (the "
                                    "least the reserve assumes; in flight the drain measured "
                                    "over the last 60 s counts when it is faster; `agent "
                                    "plan` uses this)",
                                    lo=0.0, hi=1.0)
    min_battery: float = _f(0.25, "battery fraction to land with; the reserve is this plus "
                            "the return home", lo=0.0, hi=1.0)
    reserve_factor: float = _f(1.5, "safety factor on the battery and time to fly home",
                               lo=1.0, hi=10.0)
    converge_radius_m: float = _f(5.0, "convergence needs the posterior to put "
                                  "converge_mass within this of the MAP, m (the answer's "
                                  "stated accuracy)", lo=0.0, lo_open=True)
    converge_mass: float = _f(0.95, "posterior probability within converge_radius_m of the "
                              "MAP that convergence needs (0: no such test)", lo=0.0, hi=1.0)
    converge_tol_m: float = _f(3.0, "MAP moved less than this = stable, m", lo=0.0)
    converge_updates: int = _f(3, "stable for this many updates = converged", lo=1)
    converge_area95_m2: float = _f(25.0, "or: 95% credible area under this = converged, m^2",
                                   lo=0.0)
    converge_max_area95_m2: float = _f(250.0, "a stable MAP counts only with the 95% area "
                                       "under this, m^2", lo=0.0)
    converge_visit_m: float = _f(10.0, "convergence counts only once a hover was this close "
                                 "to the estimate; until then the next waypoint is the "
                                 "estimate itself, m (0: off)", lo=0.0)
    converge_upwind_m: float = _f(0.0, "convergence counts only once a hover about this far "
                                  "upwind of the estimate saw clean air (the search flies "
                                  "there to look), m (0: off)", lo=0.0)
    arrive_tol_m: float = _f(1.5, "a waypoint is reached within this distance, m", lo=0.1)
    leg_timeout_s: float = _f(120.0, "a leg not reached in this time ends the mission, s",
                              lo=1.0)
    speed_tolerance: float = _f(0.15, "ground speed over flight.speed_mps by more than this "
                                "fraction (plus 0.5 m/s) for flight.overspeed_s = the vehicle "
                                "ignores the commanded speed: stop and hold", lo=0.0, hi=2.0)
    overspeed_s: float = _f(3.0, "how long an overspeed must last to end the mission, s "
                            "(vehicle clock)", lo=0.1)
    min_takeoff_battery: float = _f(0.5, "pre-flight: the battery fraction needed to arm and "
                                    "take off", lo=0.0, hi=1.0)
    mode_lag_s: float = _f(3.0, "after a command, the mode it replaces is accepted this long "
                           "(vehicle clock) until the new mode is reported, s", lo=0.1,
                           hi=30.0)


@dataclass(frozen=True)
class FenceCfg:
    margin_m: float = _f(10.0, "geofence = search area grown by this margin, m", lo=0.0, user=True)
    polygon: list = _f([], "optional convex fence polygon [[east_m, north_m], ...] (local "
                       "metres; replaces the rectangle of margin_m; must contain the area)")
    min_alt_m: float = _f(2.0, "lowest flight altitude above home, m", lo=0.0, user=True)
    max_alt_m: float = _f(30.0, "highest flight altitude above home, m", lo=0.5, user=True)
    max_speed_mps: float = _f(8.0, "fastest ground speed allowed, m/s (flight.speed_mps must "
                              "be under it; faster in flight = stop and hold)", lo=0.1)
    outside_action: str = _f("return", "vehicle found outside the fence: return (fly to the "
                             "nearest fence point) or end (the mission, end action)",
                             choices=("return", "end"))
    return_inset_m: float = _f(1.0, "return to this far inside the fence, m", lo=0.0)
    max_returns: int = _f(3, "more breaches than this in one mission end it", lo=0)


@dataclass(frozen=True)
class LinkCfg:
    url: str = _f("udpin://127.0.0.1:14540", "MAVLink connection URL (udpin://, tcpout://, "
                  "serial:///dev/ttyUSB0:57600)", user=True)
    connect_timeout_s: float = _f(30.0, "give up connecting after this long, s",
                                  lo=0.0, lo_open=True)
    reconnect_timeout_s: float = _f(10.0, "link lost: wait this long (wall clock) for it to "
                                    "come back before ending the mission, s", lo=0.0)
    command_retries: int = _f(3, "a denied or unanswered command is retried this many times",
                              lo=0, hi=10)
    command_backoff_s: float = _f(1.0, "wait before the first retry, doubled each retry, s "
                                  "(wall clock)", lo=0.0, hi=60.0)


@dataclass(frozen=True)
class Config:
    site: SiteCfg = field(default_factory=SiteCfg, metadata=_spec("search site"))
    sensor: SensorCfg = field(default_factory=SensorCfg, metadata=_spec("gas sensor"))
    model: ModelCfg = field(default_factory=ModelCfg, metadata=_spec("fluid model"))
    wind: WindCfg = field(default_factory=WindCfg, metadata=_spec("wind from attitude"))
    flight: FlightCfg = field(default_factory=FlightCfg, metadata=_spec("flight"))
    fence: FenceCfg = field(default_factory=FenceCfg, metadata=_spec("geofence"))
    link: LinkCfg = field(default_factory=LinkCfg, metadata=_spec("vehicle link"))

    # Derived views -------------------------------------------------------------
    @property
    def east_range(self) -> tuple[float, float]:
        return (float(self.site.east_m[0]), float(self.site.east_m[1]))

    @property
    def north_range(self) -> tuple[float, float]:
        return (float(self.site.north_m[0]), float(self.site.north_m[1]))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _type_of(cls, name: str):
    hints = typing.get_type_hints(cls)
    return hints[name]


def _convert(value, typ, path: str, meta: dict):
    """Convert a YAML value to the field's type, or raise ConfigError."""
    if dataclasses.is_dataclass(typ):
        return _build(typ, value, path)
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: got {value!r}; expected true or false")
        return value
    if typ is int:
        if (isinstance(value, bool) or not isinstance(value, int | float)
                or not math.isfinite(value) or value != int(value)):
            raise ConfigError(f"{path}: got {value!r}; expected a whole number")
        value = int(value)
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            raise ConfigError(f"{path}: got {value!r}; expected a finite number")
        value = float(value)
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: got {value!r}; expected text")
    elif typ is list:
        if not isinstance(value, list):
            raise ConfigError(f"{path}: got {value!r}; expected a list")
        return value
    choices, lo, hi = meta.get("choices"), meta.get("lo"), meta.get("hi")
    if choices is not None and value not in choices:
        raise ConfigError(f"{path}: got {value!r}; allowed: {', '.join(map(str, choices))}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            op = ">" if meta.get("lo_open") else ">="
            raise ConfigError(f"{path}: got {value!r}; must be {op} {lo}")
        if hi is not None and value > hi:
            raise ConfigError(f"{path}: got {value!r}; must be <= {hi}")
    return value


def _build(cls, data, path: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: got {data!r}; expected a mapping of keys")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        where = path or "top level"
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                          f"allowed: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            typ = _type_of(cls, name)
            if typ is Any or isinstance(typ, types.UnionType):
                kwargs[name] = data[name]
            else:
                kwargs[name] = _convert(data[name], typ, f"{path}.{name}".lstrip("."),
                                        dict(f.metadata))
    return cls(**kwargs)


def _number_list(value, path: str, n: int | None = None) -> list[float]:
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in value)
    if not ok or (n is not None and len(value) != n):
        size = f"{n} " if n else ""
        raise ConfigError(f"{path}: got {value!r}; expected a list of {size}finite numbers")
    return [float(v) for v in value]


def _auto_or_number(value, path: str, lo_open: float = 0.0) -> None:
    if value == "auto":
        return
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value > lo_open):
        raise ConfigError(f"{path}: got {value!r}; expected 'auto' or a number > {lo_open}")


def flight_windows(cfg: Config) -> int:
    """The most observation windows a flight can make: its time budget split into
    model.window_s windows, plus one per hover."""
    f = cfg.flight
    n_wps = len(f.start_waypoints) if isinstance(f.start_waypoints, list) else 0
    return math.ceil(f.max_flight_s / cfg.model.window_s) + f.max_iterations + n_wps


def memory_budget_mb(cfg: Config) -> float:
    """model.memory_budget_mb in MB ('auto': half the physical memory; 4096 if unknown)."""
    b = cfg.model.memory_budget_mb
    if b != "auto":
        return float(b)
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20 / 2
    except (ValueError, OSError, AttributeError):
        return 4096.0


def validate(cfg: Config) -> Config:
    """Cross-field checks, including the safety ones. Returns cfg or raises ConfigError.
    Whether the site fits the machine (memory, time) is the commands' check,
    `agent.budget.check_budget`."""
    for key in ("east_m", "north_m"):
        lo, hi = _number_list(getattr(cfg.site, key), f"site.{key}", 2)
        if not hi > lo:
            raise ConfigError(f"site.{key}: got [{lo}, {hi}]; expected [min, max] with max > min")
    amb = cfg.sensor.ambient
    if amb != "auto" and (isinstance(amb, bool) or not isinstance(amb, int | float)):
        raise ConfigError(f"sensor.ambient: got {amb!r}; expected 'auto' or a number")
    from agent.vehicle.serial_sensor import parse_source

    try:
        parse_source(cfg.sensor.source)
    except ValueError as e:
        raise ConfigError(f"sensor.source: {e}") from None
    if cfg.sensor.max_value <= cfg.sensor.min_value:
        raise ConfigError(f"sensor.max_value: got {cfg.sensor.max_value!r}; must be greater than "
                          f"sensor.min_value ({cfg.sensor.min_value!r})")
    _auto_or_number(cfg.model.dt_s, "model.dt_s")
    mem = cfg.model.physics_members
    if not isinstance(mem, list) or not mem:
        raise ConfigError(f"model.physics_members: got {mem!r}; expected a non-empty list of "
                          "[diffusivity factor, direction spread deg], e.g. [[1, 0], [4, 0]]")
    for i, pair in enumerate(mem):
        f, sd = _number_list(pair, f"model.physics_members[{i}]", 2)
        if not (0.05 <= f <= 50.0 and 0.0 <= sd <= 60.0):
            raise ConfigError(f"model.physics_members[{i}]: got {pair!r}; the factor must be "
                              "0.05-50 and the spread 0-60 degrees")
    if cfg.model.spinup_s != "auto":
        _auto_or_number(cfg.model.spinup_s, "model.spinup_s", -1e-9)
    if cfg.model.min_release_rate != "auto":
        _auto_or_number(cfg.model.min_release_rate, "model.min_release_rate", 0.0)
        if not 0 < cfg.model.min_release_rate < cfg.model.max_release_rate:
            raise ConfigError(f"model.min_release_rate: got {cfg.model.min_release_rate!r}; "
                              "expected 'auto' or a number over 0 and under "
                              f"model.max_release_rate ({cfg.model.max_release_rate})")
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    if cfg.model.candidate_spacing_m > min(e1 - e0, n1 - n0) / 2:
        raise ConfigError(f"model.candidate_spacing_m: {cfg.model.candidate_spacing_m} m leaves "
                          "fewer than 2 candidates across the site; make it smaller")
    if (e1 - e0) / cfg.model.cell_m * (n1 - n0) / cfg.model.cell_m > 4e6:
        raise ConfigError(f"model.cell_m: {cfg.model.cell_m} m gives over 4 million cells on "
                          "this site; use a larger cell")
    if cfg.model.memory_budget_mb != "auto":
        _auto_or_number(cfg.model.memory_budget_mb, "model.memory_budget_mb", 0.0)
    if cfg.model.time_budget_s != "auto":
        _auto_or_number(cfg.model.time_budget_s, "model.time_budget_s", 0.0)
    tilts, speeds = cfg.wind.table_tilt_deg, cfg.wind.table_speed_mps
    if tilts or speeds:
        t = _number_list(tilts, "wind.table_tilt_deg")
        s = _number_list(speeds, "wind.table_speed_mps")
        if len(t) != len(s) or len(t) < 2:
            raise ConfigError(f"wind.table_tilt_deg and wind.table_speed_mps: got {t} and {s}; "
                              "need two or more entries each, of equal length")
        if any(b <= a for a, b in zip(t, t[1:], strict=False)) or any(
                b < a for a, b in zip(s, s[1:], strict=False)):
            raise ConfigError(f"wind.table_tilt_deg / wind.table_speed_mps: got {t} and {s}; "
                              "tilts must increase and speeds must not decrease")
    wps = cfg.flight.start_waypoints
    if not isinstance(wps, list) or not wps:
        raise ConfigError(f"flight.start_waypoints: got {wps!r}; expected a non-empty list of "
                          "[east_m, north_m]")
    for i, wp in enumerate(wps):
        _number_list(wp, f"flight.start_waypoints[{i}]", 2)
    fence = cfg.fence
    if fence.max_alt_m <= fence.min_alt_m:
        raise ConfigError(f"fence.max_alt_m ({fence.max_alt_m}) must exceed fence.min_alt_m "
                          f"({fence.min_alt_m})")
    if not fence.min_alt_m <= cfg.flight.altitude_m <= fence.max_alt_m:
        raise ConfigError(f"flight.altitude_m: {cfg.flight.altitude_m} m is outside the fence's "
                          f"altitude band [{fence.min_alt_m}, {fence.max_alt_m}] m")
    if cfg.flight.speed_mps > fence.max_speed_mps:
        raise ConfigError(f"flight.speed_mps: {cfg.flight.speed_mps} m/s is over "
                          f"fence.max_speed_mps ({fence.max_speed_mps} m/s)")
    if cfg.flight.arrive_tol_m >= cfg.flight.max_leg_m:
        raise ConfigError(f"flight.max_leg_m: {cfg.flight.max_leg_m} m is not longer than "
                          f"flight.arrive_tol_m ({cfg.flight.arrive_tol_m} m): no leg could "
                          "be flown")
    if cfg.flight.min_battery >= 1.0:
        raise ConfigError(f"flight.min_battery: {cfg.flight.min_battery} leaves no battery to "
                          "fly with; use a fraction under 1")
    if cfg.flight.min_takeoff_battery <= cfg.flight.min_battery and cfg.flight.takeoff:
        raise ConfigError(f"flight.min_takeoff_battery: {cfg.flight.min_takeoff_battery} is not "
                          f"over flight.min_battery ({cfg.flight.min_battery}): the mission "
                          "would end on the reserve at once; raise it or lower min_battery")
    from agent.safety.rules import check_fence_config  # late: safety imports this module

    problem = check_fence_config(cfg)
    if problem:
        raise ConfigError(problem)
    fe, fn = fence_box(cfg)
    for i, (e, n) in enumerate(wps):
        if not (fe[0] <= e <= fe[1] and fn[0] <= n <= fn[1]):
            raise ConfigError(f"flight.start_waypoints[{i}]: ({e}, {n}) is outside the geofence "
                              f"east {fe} north {fn}; move it inside the site")
    return cfg


def fence_box(cfg: Config) -> tuple[tuple[float, float], tuple[float, float]]:
    """The geofence's bounding rectangle (east range, north range), local metres: the search
    area grown by fence.margin_m, or the bounding box of fence.polygon. The fence itself is
    defined in one place, `agent.safety.rules.fence_vertices`."""
    from agent.safety.rules import fence_from_config  # late: safety imports this module

    return fence_from_config(cfg).box


def _is_field(path: str) -> bool:
    """Whether the key path (e.g. "model.cell_m") is a field of the schema."""
    cls = Config
    for part in path.split("."):
        if not dataclasses.is_dataclass(cls) or part not in {
                f.name for f in dataclasses.fields(cls)}:
            return False
        cls = _type_of(cls, part)
    return True


def config_from_dict(data: dict | None, *, strict: bool = False) -> Config:
    """Build and validate a Config from a parsed YAML mapping. A key that is no longer a
    setting (`config_retired.RETIRED`) is dropped (a flight log's config record), or with
    `strict` (a user's file) refused, naming the key."""
    data, retired = split_retired(data, _is_field)
    if strict and retired:
        raise ConfigError(f"{retired[0]}: no longer a setting ({RETIRED[retired[0]]}); "
                          "delete it")
    return validate(_build(Config, data, ""))


def load_config(path: str | Path) -> Config:
    """Read and validate `site.yaml`. Raises ConfigError with the file name in the message."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        line = f" at line {where.line + 1}" if where is not None else ""
        what = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(f"{path}: not valid YAML{line} ({what}); check the indentation and "
                          "the colons") from None
    if data is None:
        # An empty file silently meaning the built-in example site would fly the wrong place.
        raise ConfigError(f"{path}: the config is empty; write one with `agent config > "
                          f"{path.name}` and set site.origin, site.east_m and site.north_m")
    try:
        return config_from_dict(data, strict=True)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc

