"""Whether a site's estimate fits this machine: the cost check each command that
estimates runs once, after reading its config and before any work or connection.

`agent.io.config.validate` checks the config itself; this adds the cost model's verdict
(`agent.science.cost`): memory within model.memory_budget_mb and the time to localize
the longest flight within model.time_budget_s.
"""

from __future__ import annotations

from agent.io.config import Config, flight_windows
from agent.io.model_params import check_cost, check_time, model_params
from agent.science.coarse_to_fine import online_params


def check_budget(cfg: Config, *, online: bool = False) -> None:
    """Refuse (ConfigError naming the field and the value that fits) a config whose
    estimate would not fit: offline localization of the longest flight (`flight_windows`,
    coarse-to-fine where it applies) in memory and time; `online` (`agent fly`): also
    every candidate of the flight's grid scored in one pass, in memory."""
    n_windows, params = flight_windows(cfg), model_params(cfg)
    check_cost(params, n_windows, refine=True)
    check_time(params, n_windows, cfg.flight.max_flight_s, refine=True)
    if online:
        check_cost(online_params(params), n_windows)
