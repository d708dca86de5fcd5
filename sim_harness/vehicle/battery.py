"""A flight battery: charge drawn by the current the thrust needs, and the pack voltage.

Defaults are ArduCopter SITL's (3300 mAh, 3S): hovering draws ~29 A, so the pack is at
~25% after 5 min of flight and empty after ~6.8 min (measured on SITL: ~25% after ~5 min).
The current scales with thrust^1.5 (momentum theory: induced power ~ T^1.5), so a fast or
tilted leg costs more than a hover.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BatterySpec:
    capacity_mah: float = 3300.0
    cells: int = 3
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5
    hover_current_a: float = 29.0
    armed_ground_current_a: float = 2.0
    idle_current_a: float = 0.3
    resistance_ohm: float = 0.02  # pack internal resistance: the voltage sags under load


class Battery:
    """State of charge. ``remaining_pct`` 0..100; ``current_a`` the latest draw."""

    def __init__(self, spec: BatterySpec, start_pct: float = 100.0) -> None:
        self.spec = spec
        self.remaining_pct = float(start_pct)
        self.used_mah = 0.0
        self.current_a = 0.0

    def step(self, dt: float, armed: bool, in_air: bool, thrust_ratio: float = 1.0) -> None:
        """Draw for dt s. thrust_ratio = thrust / weight (1 in a steady hover)."""
        s = self.spec
        if not armed:
            amps = s.idle_current_a
        elif not in_air:
            amps = s.armed_ground_current_a
        else:
            amps = s.hover_current_a * max(thrust_ratio, 0.0) ** 1.5
        self.current_a = amps
        mah = amps * dt / 3.6
        self.used_mah += mah
        self.remaining_pct = max(0.0, self.remaining_pct - 100.0 * mah / s.capacity_mah)

    def drain(self, pct: float) -> None:
        """Lose pct points at once (a fault: a cell failing, a cold pack)."""
        self.remaining_pct = max(0.0, self.remaining_pct - pct)

    def voltage_v(self) -> float:
        """Pack voltage: linear in charge between empty and full, minus the load sag."""
        s = self.spec
        ocv = s.cells * (s.cell_empty_v + (s.cell_full_v - s.cell_empty_v)
                         * self.remaining_pct / 100.0)
        return ocv - self.current_a * s.resistance_ohm
