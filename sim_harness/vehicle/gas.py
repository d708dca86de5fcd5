"""The gas sensor of the scripted vehicle: samples the environment on the vehicle clock at a
fixed rate and applies the gas faults. Sent as NAMED_VALUE_FLOAT by the protocol layer."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from .faults import FaultSchedule

log = logging.getLogger(__name__)


class GasSensor:
    """Fixed-rate sampler. ``due(t)`` says whether a sample is due at vehicle time t (and
    counts the samples it had to skip when called late); ``read`` samples and applies faults.
    """

    def __init__(self, rate_hz: float, boot_s: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.next_t = boot_s
        self.last_value = math.nan
        self.dropped = 0
        self.sent = 0

    def due(self, t_s: float) -> bool:
        if t_s < self.next_t:
            return False
        n = int((t_s - self.next_t) / self.period_s) + 1
        if n > 1:
            self.dropped += n - 1
            if self.dropped == n - 1 or self.dropped % 100 < n - 1:
                log.warning("gas sensor behind: dropped %d sample(s) (total %d)", n - 1,
                            self.dropped)
        self.next_t += n * self.period_s
        return True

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
