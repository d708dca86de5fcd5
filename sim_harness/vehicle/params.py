"""Parameters of the scripted vehicle (PX4 or ArduPilot names), echoed on PARAM_SET; the few
that change its behaviour are applied to the flight controller."""

from __future__ import annotations

import logging
from typing import Any

from .autopilot import FlightController
from .spec import PX4_OBL_ACTIONS

log = logging.getLogger(__name__)


class Params:
    def __init__(self, fc: FlightController) -> None:
        self.fc = fc
        c = fc.cfg
        if fc.px4:
            self.values: dict[str, float] = {
                "MIS_TAKEOFF_ALT": c.takeoff_alt_m,
                "RTL_RETURN_ALT": c.rtl_alt_m,
                "MPC_XY_CRUISE": c.cruise_mps,
                "NAV_ACC_RAD": 2.0,
                "COM_OF_LOSS_T": c.offboard_loss_timeout_s,
                "COM_OBL_RC_ACT": float(PX4_OBL_ACTIONS.index(c.offboard_loss_action)),
            }
        else:
            self.values = {
                "RTL_ALT": c.rtl_alt_m * 100.0,
                "WPNAV_SPEED": c.cruise_mps * 100.0,
                "PILOT_TKOFF_ALT": c.takeoff_alt_m * 100.0,
            }

    def handle(self, m: Any) -> list[tuple[str, int]]:
        """PARAM_SET / PARAM_REQUEST_READ / PARAM_REQUEST_LIST -> the (name, index) to send."""
        names = list(self.values)
        mtype = m.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            return list(zip(names, range(len(names)), strict=True))
        name = m.param_id.rstrip("\x00")
        if mtype == "PARAM_SET":
            if name not in self.values:
                log.info("PARAM_SET of unknown %s accepted", name)
            self.values[name] = float(m.param_value)
            self._apply(name, float(m.param_value))
            return [(name, list(self.values).index(name))]
        if 0 <= m.param_index < len(names):
            name = names[m.param_index]
        return [(name, names.index(name))] if name in self.values else []

    def _apply(self, name: str, v: float) -> None:
        fc, c = self.fc, self.fc.cfg
        if name == "MIS_TAKEOFF_ALT":
            fc.takeoff_alt = v
        elif name == "RTL_RETURN_ALT":
            fc.rtl_alt = v
        elif name == "RTL_ALT":
            fc.rtl_alt = v / 100.0
        elif name == "PILOT_TKOFF_ALT":
            fc.takeoff_alt = v / 100.0
        elif name in ("WPNAV_SPEED", "MPC_XY_CRUISE"):
            fc.wpnav_speed = v / 100.0 if name == "WPNAV_SPEED" else v
            if fc.px4:
                fc.set_speed = fc.wpnav_speed
        elif name == "COM_OF_LOSS_T":
            c.offboard_loss_timeout_s = v
        elif name == "COM_OBL_RC_ACT" and 0 <= int(v) < len(PX4_OBL_ACTIONS):
            c.offboard_loss_action = PX4_OBL_ACTIONS[int(v)]
