"""The science's parameter objects: small frozen dataclasses the estimator takes instead of
a configuration (built from one by `agent.io.model_params`). SI units; sensor units for
concentrations; local east/north metres for positions. Derived settings (a coarser grid, a
physics member) are `dataclasses.replace` of these."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ResponseParams:
    """The sensor's first-order response: rise and decay time constants (s, 0 = instant)."""

    rise_s: float = 0.0
    decay_s: float = 0.0


@dataclass(frozen=True)
class SensorParams:
    """What the likelihood needs of the sensor: noise floor (sensor units) and fraction
    (of the reading), the ambient ('auto' or sensor units) and the quantile 'auto' takes,
    the response."""

    noise_floor: float
    noise_fraction: float
    ambient: Any
    ambient_quantile: float
    response: ResponseParams = ResponseParams()


@dataclass(frozen=True)
class ModelParams:
    """The OGS model: simulation (cell_m m, dt_s s or 'auto', diffusivity_m2ps m^2/s,
    courant, diffusion scheme and tolerance, max_wind_mps m/s, spinup_s s or 'auto'),
    candidates (candidate_spacing_m m), the error models (model_error*, tail_dof,
    background_error, miss_probability in asinh units and probabilities), the plume's
    direction (direction_sd_deg, meander_sd_deg deg; physics_members (diffusivity factor,
    spread deg) pairs), the encounter likelihood, the exclusion map (exclusion_miss,
    exclusion_time_s s), windows (window_s s), the release prior
    (min_release_rate 'auto' or and max_release_rate sensor units * m^2/s, release_levels),
    the decision (prior_leak, plume_missed, detect_p, min_readings), the large-site paths
    (coarse_to_fine, *_candidates) and time_budget_s (s or 'auto')."""

    cell_m: float
    candidate_spacing_m: float
    diffusivity_m2ps: float
    dt_s: Any
    courant: float
    diffusion: str
    diffusion_tol: float
    max_wind_mps: float
    spinup_s: Any
    model_error: float
    model_error_max: float
    model_error_levels: int
    fluctuation_max: float
    fluctuation_spikes: bool
    tail_dof: float
    direction_sd_deg: float
    physics_members: tuple
    meander_sd_deg: float
    meander_always: bool
    background_error: float
    miss_probability: float
    encounter: str
    encounter_evidence: bool
    encounter_level: float
    encounter_time_s: float
    encounter_false_rate: float
    encounter_miss: float
    encounter_near_m: float
    encounter_far_m: float
    encounter_weigh_windows: bool
    filament_max_s: float
    exclusion_miss: float
    exclusion_time_s: float
    window_s: float
    min_release_rate: Any
    release_levels: int
    prior_leak: float
    plume_missed: float
    detect_p: float
    min_readings: int
    max_release_rate: float
    coarse_to_fine: str
    coarse_to_fine_candidates: int
    online_candidates: int
    time_budget_s: Any


@dataclass(frozen=True)
class FenceParams:
    """The geofence's margin beyond the search area (m): the simulation domain covers it."""

    margin_m: float


@dataclass(frozen=True)
class FlightParams:
    """The flight's length limit (s): the 'auto' time budget of an estimate."""

    max_flight_s: float


@dataclass(frozen=True)
class OGSParams:
    """Everything one estimate needs: the search area (east_range, north_range: (min, max)
    local m), the model, the sensor, the fence margin, the flight's length, and the memory
    budget of one estimate (MB)."""

    east_range: tuple[float, float]
    north_range: tuple[float, float]
    model: ModelParams
    sensor: SensorParams
    fence: FenceParams
    flight: FlightParams
    memory_budget_mb: float = 4096.0
