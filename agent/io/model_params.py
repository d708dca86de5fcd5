"""Config -> the science's parameter objects (`agent.science.params`), and the cost checks
of the commands with the config's error type. The one place a Config becomes params."""

from __future__ import annotations

from dataclasses import fields

from agent.io.config import ConfigError, memory_budget_mb
from agent.science import cost as _cost
from agent.science.params import (
    FenceParams,
    FlightParams,
    ModelParams,
    OGSParams,
    ResponseParams,
    SensorParams,
)


def model_params(cfg) -> OGSParams:
    """The estimate's parameters from a Config (`agent.io.config.Config`; the memory
    budget 'auto' resolved to MB here)."""
    m, s = cfg.model, cfg.sensor
    model = ModelParams(**{f.name: getattr(m, f.name) for f in fields(ModelParams)
                           if f.name != "physics_members"},
                       physics_members=tuple(tuple(float(x) for x in p)
                                             for p in m.physics_members))
    sensor = SensorParams(noise_floor=s.noise_floor, noise_fraction=s.noise_fraction,
                          ambient=s.ambient, ambient_quantile=s.ambient_quantile,
                          response=ResponseParams(s.response.rise_s, s.response.decay_s))
    return OGSParams(east_range=tuple(cfg.east_range), north_range=tuple(cfg.north_range),
                     model=model, sensor=sensor, fence=FenceParams(cfg.fence.margin_m),
                     flight=FlightParams(cfg.flight.max_flight_s),
                     memory_budget_mb=memory_budget_mb(cfg))


def check_cost(params: OGSParams, n_windows: int, budget_mb: float | None = None,
               refine: bool = False) -> _cost.Cost:
    """`agent.science.cost.check_cost`, its refusal a ConfigError (exit code 2)."""
    try:
        return _cost.check_cost(params, n_windows, budget_mb, refine)
    except _cost.CostError as e:
        raise ConfigError(str(e)) from None


def check_time(params: OGSParams, n_windows: int, duration_s: float,
               n_readings: int | None = None, refine: bool = False,
               wind_speed_mps: float = 0.5) -> _cost.TimeCost:
    """`agent.science.cost.check_time`, its refusal a ConfigError (exit code 2)."""
    try:
        return _cost.check_time(params, n_windows, duration_s, n_readings, refine,
                                wind_speed_mps)
    except _cost.CostError as e:
        raise ConfigError(str(e)) from None
