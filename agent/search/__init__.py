"""The search layer: wind history, estimate, convergence and the next target, with no
vehicle (`Search`), and the OGS runs over readings it and the offline path share."""

from agent.search.core import Assessment, Planner, Search
from agent.search.estimator import Estimator
from agent.search.record import Record
from agent.search.run import coarse_to_fine, estimate, feed, start_ogs
from agent.search.wind_history import WindHistory, _series, _windows_from_log, wind_from_log

__all__ = ["Assessment", "Estimator", "Planner", "Record", "Search", "WindHistory", "_series",
           "_windows_from_log", "coarse_to_fine", "estimate", "feed", "start_ogs",
           "wind_from_log"]
