"""The gas sensor of the scripted vehicle: samples the environment on the vehicle clock at a
fixed rate and applies the gas faults. Sent as NAMED_VALUE_FLOAT by the protocol layer."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from .fault_schedule import FaultSchedule

log = logging.getLogger(__name__)


class SensorLag:
    """The sensing element's own lag (a MOX sensor's): its value relaxes toward the gas
    concentration it meets with time constant rise_s (s) while the gas is above it and
    decay_s (s) while below (0 = at once). Fed the true, noise-free concentration along
    the vehicle's path (`track`, legs included) at rate_hz of vehicle time, each sample held
    until the next (exact for a held input). The vehicle's own code: it shares nothing with
    the agent's model of the response (agent.science.sensor_response)."""

    def __init__(self, rise_s: float, decay_s: float, rate_hz: float = 10.0) -> None:
        if not (rise_s >= 0 and decay_s >= 0 and rate_hz > 0):
            raise ValueError(f"sensor lag: rise_s {rise_s}, decay_s {decay_s} must be >= 0 "
                             f"and rate_hz {rate_hz} > 0")
        self.rise_s, self.decay_s = float(rise_s), float(decay_s)
        self.period_s = 1.0 / float(rate_hz)
        self.value = math.nan  # the element's value (concentration units)
        self._t = -math.inf  # the last sample's time (s)
        self._held = 0.0  # the last sample's concentration

    def due(self, t_s: float) -> bool:
        """Time for the next sample along the path?"""
        return t_s >= self._t + self.period_s - 1e-9

    def due_times(self, t_s: float, max_catch_up: int = 50) -> list[float]:
        """The sample times (s) due by t_s on the rate's schedule (at most max_catch_up,
        the latest): a late caller still samples at the scheduled times."""
        if math.isnan(self.value):
            return [t_s]
        k = int(math.floor((t_s - self._t) / self.period_s + 1e-9))
        return [self._t + i * self.period_s for i in range(max(1, k - max_catch_up + 1),
                                                            k + 1)]

    def track(self, t_s: float, concentration: float) -> float:
        """The concentration met at t_s (s; non-decreasing); returns the element's value."""
        if math.isnan(self.value):
            self.value = concentration  # switched on settled
        elif t_s < self._t:  # out of order: keep the later sample
            return self.value
        elif t_s > self._t:
            tau = self.rise_s if self._held > self.value else self.decay_s
            a = math.exp(-(t_s - self._t) / tau) if tau > 0 else 0.0
            self.value = self._held + (self.value - self._held) * a
        self._t, self._held = t_s, float(concentration)
        return self.value

    def at(self, t_s: float) -> float:
        """The element's value at t_s (s), the last sample held since."""
        if math.isnan(self.value) or t_s <= self._t:
            return self.value
        tau = self.rise_s if self._held > self.value else self.decay_s
        a = math.exp(-(t_s - self._t) / tau) if tau > 0 else 0.0
        return self._held + (self.value - self._held) * a


def lagged_reading(env, lag: SensorLag, t_s: float, east_m: float, north_m: float) -> float:
    """The raw reading of a lagged sensor at t_s: the element's value (tracked by the
    vehicle up to t_s; its first sample here), then the environment's sensor noise and
    ambient (`env.noisy`; the noise is the electronics', after the element)."""
    if math.isnan(lag.value):
        lag.track(t_s, float(env.concentration(t_s, [east_m], [north_m])[0]))
    return float(env.noisy(lag.at(t_s)))


class GasSensor:
    """Fixed-rate sampler. ``due(t)`` gives the sample times due by vehicle time t: up to
    ``max_catch_up`` late ones (a short stall of the sim thread loses nothing; each is
    stamped with its own time), the rest are dropped and counted; ``read`` samples and
    applies faults.
    """

    def __init__(self, rate_hz: float, boot_s: float, max_catch_up: int = 4,
                 lag: SensorLag | None = None) -> None:
        self.lag = lag  # None: an ideal sensor (the environment's reading as it is)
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
