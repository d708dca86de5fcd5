"""Before the search: connect, wait for a healthy vehicle with a fix, the checks before
arming. Nothing here sends a command; a refusal ends the mission with nothing sent."""

from __future__ import annotations

import asyncio
import time

from agent.flight.cockpit import Cockpit
from agent.flight.interrupts import MissionEnd
from agent.safety.preflight import preflight_problem


async def connect(cockpit: Cockpit) -> None:
    """Connect (a stop request cancels it), wait (wall clock, link.connect_timeout_s) for
    a healthy vehicle with a position, and take home from it."""
    cfg = cockpit.cfg
    connecting = asyncio.ensure_future(cockpit.link.connect(cfg.link.connect_timeout_s))
    stop = asyncio.ensure_future(cockpit.stopped.wait())
    await asyncio.wait({connecting, stop}, return_when=asyncio.FIRST_COMPLETED)
    stop.cancel()
    if not connecting.done():
        connecting.cancel()
        await asyncio.gather(connecting, return_exceptions=True)
        raise MissionEnd("signal", f"stopped by {cockpit.stop_request} while connecting; "
                         "nothing was sent", command_end=False)
    connecting.result()  # LinkError if it failed
    deadline = time.monotonic() + cfg.link.connect_timeout_s

    def ready() -> bool:
        if cockpit.link.state().healthy and cockpit.link.state().position is not None:
            return True
        if cockpit.stop_request is not None:
            raise MissionEnd("signal", f"stopped by {cockpit.stop_request} while waiting for "
                             "the vehicle's health; nothing was sent", command_end=False)
        if time.monotonic() > deadline:
            raise MissionEnd("not_healthy", "vehicle connected but not healthy (GPS/home/"
                             f"sensors) within {cfg.link.connect_timeout_s} s",
                             command_end=False)
        return False

    async for _ in cockpit.poll(cockpit.poll_s, ready, sense=None, guard=None, wind=False):
        pass
    snap = cockpit.snapshot()
    st = snap.state
    home = st.home or st.position
    cockpit.take_home(snap)
    cockpit.log.append("event", st.time_s, kind="connected", mode=snap.mode,
                       autopilot=None if st.mode is None else st.mode.autopilot,
                       in_air=st.in_air, home_lat=home.lat_deg, home_lon=home.lon_deg,
                       home_abs_alt_m=cockpit.home_abs_alt)


async def preflight(cockpit: Cockpit) -> None:
    """Checks before arming (`agent.safety.preflight`), then a valid gas reading within
    sensor.dead_timeout_s (vehicle clock); a refusal ends the mission (exit 2)."""
    cfg = cockpit.cfg
    st = cockpit.link.state()

    def refuse(check: str, message: str) -> MissionEnd:
        cockpit.log.append("event", cockpit.now(), kind="preflight_refused", check=check,
                           message=message)
        return MissionEnd("preflight", f"pre-flight check '{check}' failed: {message}; "
                          "the vehicle was not armed", command_end=False)

    here = cockpit.here()
    problem = preflight_problem(cfg, cockpit.fence, st, here)
    if problem is not None:
        raise refuse(*problem)
    t_end = cockpit.now() + cfg.sensor.dead_timeout_s
    readings = cockpit.drain_gas()

    def valid_reading() -> bool:
        if any(cockpit.sensor.check(r.t_s, r.name, r.value, r.source) is None
               for r in readings):
            return True
        if cockpit.now() > t_end:
            how = ("MAVLink NAMED_VALUE_FLOAT" if cfg.sensor.source == "mavlink"
                   else f"sensor.source {cfg.sensor.source}")
            raise refuse("sensor", f"no valid {cfg.sensor.name!r} reading ({how}) "
                         f"within sensor.dead_timeout_s "
                         f"{cfg.sensor.dead_timeout_s:g} s; check the sensor and "
                         "sensor.name")
        if cockpit.stop_request is not None:
            raise MissionEnd("signal", f"stopped by {cockpit.stop_request} before take-off",
                             command_end=False)
        return False

    async for tick in cockpit.poll(cockpit.poll_s, valid_reading, sense="gas", guard=None,
                                   wind=False):
        readings = tick.gas
    cockpit.sensor.restart(cockpit.now())
    cockpit.log.append("event", cockpit.now(), kind="preflight_ok", east_m=here[0],
                       north_m=here[1], battery=st.battery_remaining)
