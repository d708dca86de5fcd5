"""The gas sensor of the scripted vehicle: samples the environment on the vehicle clock at a
fixed rate and applies the gas faults. Sent as NAMED_VALUE_FLOAT by the protocol layer."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from .faults import FaultSchedule

log = logging.getLogger(__name__)


class GasSensor:
    """Fixed-rate sampler. ``due(t)`` gives the sample times due by vehicle time t: up to
    ``max_catch_up`` late ones (a short stall of the sim thread loses nothing; each is
    stamped with its own time), the rest are dropped and counted; ``read`` samples and
    applies faults.
    """

    def __init__(self, rate_hz: float, boot_s: float, max_catch_up: int = 4) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.next_t = boot_s
        self.max_catch_up = max_catch_up
        self.last_value = math.nan
        self.dropped = 0
        self.sent = 0

    def due(self, t_s: float) -> list[float]:
        if t_s < self.next_t:
            return []
        n = int((t_s - self.next_t) / self.period_s) + 1
        skip = max(0, n - self.max_catch_up)
        if skip:
            self.dropped += skip
            if self.dropped == skip or self.dropped % 100 < skip:
                log.warning("gas sensor behind: dropped %d sample(s) (total %d)", skip,
                            self.dropped)
        times = [self.next_t + k * self.period_s for k in range(skip, n)]
        self.next_t += n * self.period_s
        return times

    def read(self, t_s: float, east_m: float, north_m: float,
             gas: Callable[[float, float, float], float], faults: FaultSchedule
             ) -> float | None:
        """The reading to send at t_s, or None (sensor silent or the environment failed)."""
        try:
            value = float(gas(t_s, east_m, north_m))
        except Exception:
            log.warning("environment gas() failed; sample skipped", exc_info=True)
            return None
        if faults.active("gas_stop", t_s) is not None:
            return None
        if faults.active("gas_freeze", t_s) is not None and math.isfinite(self.last_value):
            value = self.last_value
        spike = faults.active("gas_spike", t_s)
        if spike is not None:
            value += float(spike.params.get("value", 1000.0))
        if faults.active("gas_nan", t_s) is not None:
            value = math.nan
        if math.isfinite(value):
            self.last_value = value
        return value
