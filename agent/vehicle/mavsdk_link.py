"""`agent.vehicle.link.VehicleLink` over MAVSDK 4.x (the native ctypes binding, no mavsdk_server).

Sources:
  - MAVSDK Telemetry callbacks: flight mode (MAVSDK FlightMode name), armed, in-air, health,
    battery, connection state.
  - MAVSDK MavlinkDirect subscriptions for everything that needs the vehicle clock or is not
    in Telemetry: ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED (velocity), HOME_POSITION,
    NAMED_VALUE_FLOAT (the gas sensor), ArduPilot's WIND and PX4's WIND_COV. Every sample
    carries ``t_s = time_boot_ms / 1000`` of its own message (HOME_POSITION, WIND_COV:
    ``time_usec``; WIND has no stamp and takes the latest vehicle time seen).
  - MAVSDK Action for arm / takeoff / goto / hold / land / RTL; on PX4, goto flies in
    OFFBOARD with position setpoints the link streams itself (`px4_offboard`), so that a
    pilot's Hold (AUTO.LOITER) is not the agent's mode.

The link requests the message rates it needs itself (MAV_CMD_SET_MESSAGE_INTERVAL through
MavlinkDirect; REQUEST_DATA_STREAM as a fallback for ArduPilot) and never blocks on
HOME_POSITION: it requests it once, takes it if it comes, else uses the first position as home.

MAVSDK calls block, so they run on a small private thread pool; MAVSDK callbacks run on
MAVSDK's own thread and only update state under a lock.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from mavsdk import Autopilot, ComponentType, Configuration, LogLevel, Mavsdk, log_subscribe
from mavsdk.exceptions import MavsdkError
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import (
    AccelerationNed,
    Offboard,
    OffboardError,
    PositionGlobalYaw,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.param import Param
from mavsdk.plugins.server_utility import ServerUtility, StatusTextType
from mavsdk.plugins.telemetry import Telemetry

from agent.vehicle import modes
from agent.vehicle.link import LinkError
from agent.vehicle.mavsdk_telemetry import MavsdkTelemetry
from agent.vehicle.px4_offboard import Px4Offboard, Setpoint, setpoint_local_ned

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")

MSG_SYS_STATUS = 1
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_ATTITUDE = 30
MSG_BATTERY_STATUS = 147
MSG_WIND = 168
MSG_WIND_COV = 231
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
CMD_DO_CHANGE_SPEED = 178
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512

_LOG_LEVELS = {
    LogLevel.DEBUG: logging.DEBUG,
    LogLevel.INFO: logging.INFO,
    LogLevel.WARN: logging.WARNING,
    LogLevel.ERROR: logging.ERROR,
}
_log_bridge_installed = False


def install_mavsdk_log_bridge() -> None:
    """Send MAVSDK's own log lines to the Python logger "mavsdk" (process-wide, idempotent)."""
    global _log_bridge_installed
    if _log_bridge_installed:
        return

    def on_log(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        _mavsdk_log.log(_LOG_LEVELS.get(level, logging.INFO), "%s", message)
        return True  # suppress MAVSDK's own stdout printing

    log_subscribe(on_log)
    _log_bridge_installed = True


class MavsdkLink(MavsdkTelemetry):
    """A `VehicleLink` to one autopilot over MAVSDK 4.x.

    url: MAVSDK connection URL; use an explicit ``udpin://127.0.0.1:PORT`` (or
    ``udpin://0.0.0.0:14540``); ``udp://`` does not connect in 4.x.
    gas_name: the NAMED_VALUE_FLOAT name of the gas sensor (e.g. "CO2").
    """

    def __init__(
        self,
        url: str,
        gas_name: str,
        *,
        attitude_rate_hz: float = 10.0,
        position_rate_hz: float = 5.0,
        status_rate_hz: float = 2.0,
        battery_rate_hz: float = 1.0,
        wind_rate_hz: float = 1.0,
        command_timeout_s: float = 10.0,
        buffer_len: int = 20_000,
        bridge_mavsdk_log: bool = True,
    ) -> None:
        self.url = url
        self.gas_name = gas_name
        self.command_timeout_s = command_timeout_s
        self._rates = {
            MSG_ATTITUDE: attitude_rate_hz,
            MSG_GLOBAL_POSITION_INT: position_rate_hz,
            MSG_LOCAL_POSITION_NED: position_rate_hz,
            MSG_SYS_STATUS: status_rate_hz,
            MSG_EXTENDED_SYS_STATE: status_rate_hz,
            MSG_BATTERY_STATUS: battery_rate_hz,
        }
        self._wind_rate_hz = wind_rate_hz
        if bridge_mavsdk_log:
            install_mavsdk_log_bridge()
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=8, thread_name_prefix="mavsdk-call")
        # STATUSTEXT for the ground station: its own thread, a few lines queued at most
        self._status_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mavsdk-text")
        self._status_pending = 0
        self.status_texts_sent = 0
        self.status_texts_failed = 0
        self._utility: ServerUtility | None = None
        self._inflight: set[asyncio.Future[Any]] = set()
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._telemetry: Telemetry | None = None
        self._action: Action | None = None
        self._direct: MavlinkDirect | None = None
        self._closed = False
        self.autopilot: str | None = None  # "PX4" | "ARDUPILOT" | ...
        self._init_telemetry(buffer_len)
        self._offboard: Px4Offboard | None = None  # PX4 only, created on the first goto
        self._ob_plugin: Offboard | None = None  # MAVSDK's, which resends the setpoint

    # ------------------------------------------------------------------ connect / close
    async def connect(self, timeout_s: float) -> None:
        """Open the connection, wait for the autopilot, request rates, wait for a position."""
        if self._mavsdk is not None:
            raise LinkError("already connected (a MavsdkLink connects once)")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(
            ComponentType.GROUND_STATION))
        try:
            try:
                self._mavsdk.add_any_connection_with_handle(self.url)
            except MavsdkError as e:
                raise LinkError(f"cannot open MAVLink connection {self.url!r}: {e}") from e
            system = await self._first_autopilot(max(0.1, deadline - loop.time()))
            if system is None:
                raise LinkError(
                    f"no autopilot heartbeat on {self.url} within {timeout_s:.1f} s")
            self._system = system
            self._connected = True
            self.autopilot = Autopilot(system.autopilot_type()).name
            self._subscribe(system)
            await self._request_rates(max(0.5, deadline - loop.time()))
            remaining = deadline - loop.time()
            ok = await loop.run_in_executor(
                self._pool, self._first_position.wait, max(0.0, remaining))
            if not ok:
                raise LinkError(
                    f"autopilot on {self.url} sends no GLOBAL_POSITION_INT "
                    f"(waited {timeout_s:.1f} s in total)")
            log.info("connected to %s autopilot on %s", self.autopilot, self.url)
        except BaseException:
            await self.close()
            raise

    async def _first_autopilot(self, timeout_s: float) -> Any:
        assert self._mavsdk is not None
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def on_result(system: Any) -> None:
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(system))

        handle = self._mavsdk.first_autopilot_async(timeout_s, on_result)
        try:
            return await asyncio.wait_for(fut, timeout_s + 1.0)
        except TimeoutError:
            return None
        finally:
            self._mavsdk.cancel_first_autopilot(handle)

    def _subscribe(self, system: Any) -> None:
        self._telemetry = Telemetry(system)
        self._action = Action(system)
        self._direct = MavlinkDirect(system)
        self._utility = ServerUtility(system)
        tel = self._telemetry
        system.subscribe_is_connected(self._on_connected)
        tel.subscribe_flight_mode(lambda m, _ud: self._set(_flight_mode=m.name))
        tel.subscribe_armed(lambda a, _ud: self._set(_armed=bool(a)))
        tel.subscribe_in_air(lambda a, _ud: self._set(_in_air=bool(a)))
        tel.subscribe_health(lambda h, _ud: self._set(_health=h))
        tel.subscribe_battery(self._on_battery)
        handlers: dict[str, Callable[[dict[str, Any]], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "ATTITUDE": self._on_attitude,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "LOCAL_POSITION_NED": self._on_local_position,
            "HOME_POSITION": self._on_home,
            "NAMED_VALUE_FLOAT": self._on_named_value,
            "WIND": self._on_wind,
            "WIND_COV": self._on_wind_cov,
        }
        for name, handler in handlers.items():
            # the gas sensor may be its own component (a companion computer, e.g. 158)
            self._direct.subscribe_message(name, self._direct_cb(
                handler, any_component=name == "NAMED_VALUE_FLOAT"))

    def _direct_cb(self, handler: Callable[..., None], any_component: bool = False):
        sysid = self._system.get_system_id()

        def cb(msg: MavlinkMessage, _ud: Any) -> None:
            if msg.system_id != sysid or not (any_component or msg.component_id in (0, 1)):
                return  # only the vehicle's system; else only the autopilot component
            try:
                fields = json.loads(msg.fields_json)
                if any_component:
                    handler(fields, msg.component_id)
                else:
                    handler(fields)
            except Exception:
                log.exception("bad %s message", msg.message_name)

        return cb

    async def close(self) -> None:
        """Stop callbacks and release MAVSDK. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop_offboard()
        if self._inflight:  # MAVSDK calls still blocking in the pool: let them finish first
            await asyncio.wait(list(self._inflight), timeout=5.0)
        self._connected = False
        self._halt_offboard()
        for plugin in (self._utility, self._direct, self._action, self._telemetry):
            if plugin is not None:
                try:
                    plugin.destroy()
                except Exception:
                    log.debug("plugin destroy failed", exc_info=True)
        self._utility = self._direct = self._action = self._telemetry = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._system = None
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._status_pool.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------------ rates
    async def _request_rates(self, timeout_s: float) -> None:
        """SET_MESSAGE_INTERVAL for each stream we need; ArduPilot falls back to data streams."""
        rates = dict(self._rates)
        if self.autopilot == "ARDUPILOT":
            rates[MSG_WIND] = self._wind_rate_hz
        elif self.autopilot == "PX4":
            rates[MSG_WIND_COV] = self._wind_rate_hz
        loop = asyncio.get_running_loop()
        calls = {mid: self._track(loop.run_in_executor(self._pool, self._set_interval, mid, hz))
                 for mid, hz in rates.items() if hz > 0}
        done, pending = await asyncio.wait(list(calls.values()), timeout=timeout_s)
        failed = [mid for mid, f in calls.items()
                  if f in pending or f.exception() is not None or f.result() != 0]
        # the autopilot's own wind is optional (PX4 SIH has no WIND_COV; the scripted
        # vehicle refuses it likewise): without it the agent uses the tilt alone
        optional = {MSG_WIND, MSG_WIND_COV}
        if set(failed) & optional:
            log.info("the autopilot streams no wind estimate (ids %s): wind from the tilt only",
                     sorted(set(failed) & optional))
        needed = [mid for mid in failed if mid not in optional]
        if needed:
            log.warning("message interval requests not accepted for ids %s", needed)
        if failed and self.autopilot == "ARDUPILOT":  # its data streams carry WIND too
            self._request_data_streams()
        # HOME_POSITION: ask once, do not wait for it (ArduPilot sends it only on request).
        self._track(loop.run_in_executor(self._pool, self._request_message, MSG_HOME_POSITION))

    def _command_long(self, command: int, *params: float) -> int:
        """Send a COMMAND_LONG via MavlinkDirect; returns MAV_RESULT, or -1 without final ACK."""
        direct = self._direct
        if direct is None:
            return -1
        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": self._system.get_system_id(), "target_component": 1,
                  "command": command, "confirmation": 0}
        fields.update({f"param{i + 1}": float(v) for i, v in enumerate(p)})
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, fields["target_system"], 1,
                             json.dumps(fields))
        try:
            ack = direct.send_command(msg)
        except MavsdkError as e:
            log.debug("command %d: %s", command, e)
            return -1
        try:
            return int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, AttributeError):
            return -1

    def _set_interval(self, msg_id: int, rate_hz: float) -> int:
        return self._command_long(CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def _request_message(self, msg_id: int) -> int:
        return self._command_long(CMD_REQUEST_MESSAGE, msg_id)

    def _request_data_streams(self) -> None:
        """ArduPilot REQUEST_DATA_STREAM fallback (EXTENDED_STATUS, POSITION, EXTRA1, EXTRA3)."""
        direct = self._direct
        if direct is None:
            return
        sysid = self._system.get_system_id()
        streams = ((2, self._rates[MSG_SYS_STATUS]), (6, self._rates[MSG_GLOBAL_POSITION_INT]),
                   (10, self._rates[MSG_ATTITUDE]), (12, max(self._wind_rate_hz, 1.0)))
        for stream_id, hz in streams:
            fields = {"target_system": sysid, "target_component": 1, "req_stream_id": stream_id,
                      "req_message_rate": max(1, int(round(hz))), "start_stop": 1}
            try:
                direct.send_message(MavlinkMessage("REQUEST_DATA_STREAM", 0, 0, sysid, 1,
                                                   json.dumps(fields)))
            except MavsdkError as e:
                log.warning("REQUEST_DATA_STREAM %d failed: %s", stream_id, e)

    # ------------------------------------------------------------------ actions
    def _track(self, fut: asyncio.Future[Any]) -> asyncio.Future[Any]:
        self._inflight.add(fut)
        fut.add_done_callback(self._inflight.discard)
        return fut

    async def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        if self._action is None or self._closed:
            raise LinkError(f"{what}: not connected (call connect() first)")
        if not self._connected:
            raise LinkError(f"{what}: vehicle link lost (no heartbeat)")
        loop = asyncio.get_running_loop()
        fut = self._track(loop.run_in_executor(self._pool, fn, *args))
        try:
            return await asyncio.wait_for(asyncio.shield(fut), self.command_timeout_s)
        except TimeoutError:
            raise LinkError(f"{what}: no result within {self.command_timeout_s:.1f} s") from None
        except ActionError as e:
            raise LinkError(f"{what} failed: {e.result.name}") from e
        except MavsdkError as e:
            raise LinkError(f"{what} failed: {e}") from e

    async def arm(self) -> None:
        action = self._action
        await self._call("arm", lambda: action.arm())

    async def takeoff(self, rel_alt_m: float) -> None:
        """Set the takeoff altitude (PX4: MIS_TAKEOFF_ALT) and take off. Returns on ACK."""
        action = self._action
        await self._call(f"set takeoff altitude {rel_alt_m:.1f} m",
                         lambda: action.set_takeoff_altitude(float(rel_alt_m)))
        await self._call("takeoff", lambda: action.takeoff())

    def modes_after(self, command: str) -> frozenset[str]:
        # PX4 "search" is OFFBOARD: goto streams offboard setpoints (px4_offboard)
        return modes.modes_after(self.autopilot or "", command)

    async def set_speed(self, speed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED (ground speed): ArduCopter's GUIDED legs fly at it
        instead of WPNAV_SPEED. Raises LinkError unless accepted."""
        result = await self._call(f"set speed {speed_mps:.1f} m/s", self._command_long,
                                  CMD_DO_CHANGE_SPEED, 1.0, float(speed_mps), -1.0)
        if result != 0:
            raise LinkError(f"set speed {speed_mps:.1f} m/s: not accepted (MAV_RESULT "
                            f"{result})")

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float,
                   speed_mps: float, yaw_deg: float = 0.0) -> None:
        """Fly to a point (WGS84, AMSL) at `speed_mps` and hold there. Returns once
        commanded.

        PX4: in OFFBOARD, a carrot along the leg streamed by the link (`px4_offboard`),
        facing yaw_deg. ArduPilot: the speed is set before and after the
        reposition (a mode change into GUIDED restores WPNAV_SPEED), on ACK."""
        what = f"goto ({lat_deg:.7f}, {lon_deg:.7f}, {abs_alt_m:.1f} m AMSL)"
        if self.autopilot == "PX4":
            if self._action is None or self._closed or not self._connected:
                raise LinkError(f"{what}: not connected")
            await self._px4_offboard().goto(float(lat_deg), float(lon_deg), float(abs_alt_m),
                                            float(speed_mps), float(yaw_deg))
            return
        action = self._action
        ardupilot = self.autopilot == "ARDUPILOT"
        if ardupilot:  # best effort: ArduCopter refuses it outside GUIDED (BRAKE, LOITER)
            with contextlib.suppress(LinkError):
                await self.set_speed(speed_mps)
        await self._call(what, lambda: action.goto_location(
            float(lat_deg), float(lon_deg), float(abs_alt_m), float(yaw_deg)))
        if ardupilot:
            await self.set_speed(speed_mps)

    async def disarm(self) -> None:
        action = self._action
        await self._call("disarm", lambda: action.disarm())

    async def hold(self) -> None:
        """Hold position in the autopilot's own hold mode (PX4: AUTO.LOITER, after the
        offboard stream stops)."""
        self._stop_offboard()
        action = self._action
        await self._call("hold", lambda: action.hold())

    async def land(self) -> None:
        self._stop_offboard()
        action = self._action
        await self._call("land", lambda: action.land())

    async def return_to_launch(self) -> None:
        self._stop_offboard()
        action = self._action
        await self._call("return to launch", lambda: action.return_to_launch())

    # ------------------------------------------------------------------ parameters
    async def read_params(self, timeout_s: float = 60.0) -> dict[str, float]:
        """Every parameter of the autopilot (MAVSDK Param.get_all_params: PARAM_REQUEST_LIST,
        missing ones re-requested), name -> value. Reads only; raises LinkError on failure."""
        system = self._system
        if system is None or self._closed:
            raise LinkError("read parameters: not connected")

        def read() -> dict[str, float]:
            plugin = Param(system)
            try:
                got = plugin.get_all_params()
            finally:
                plugin.destroy()
            out = {q.name: float(q.value) for q in got.int_params}
            out.update({q.name: float(q.value) for q in got.float_params})
            return out

        loop = asyncio.get_running_loop()
        fut = self._track(loop.run_in_executor(self._pool, read))
        try:
            return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
        except TimeoutError:
            raise LinkError(f"read parameters: not all within {timeout_s:.0f} s") from None
        except MavsdkError as e:
            raise LinkError(f"read parameters failed: {e}") from e

    # ------------------------------------------------------------------ ground station
    MAX_PENDING_TEXTS = 4

    def send_status_text(self, text: str, severity: int) -> bool:
        """Queue a STATUSTEXT from the agent (MAVSDK ServerUtility: broadcast, from the
        agent's own system and component) on the link's text thread; True if queued. A
        full queue (a stalled link) or a closed link drops the line (False); a send that
        fails later is counted in `status_texts_failed`. Never raises, never blocks."""
        utility = self._utility
        if utility is None or self._closed or not self._connected \
                or self._status_pending >= self.MAX_PENDING_TEXTS:
            return False
        kind = StatusTextType(7 - min(max(int(severity), 0), 7))  # MAV_SEVERITY 0 = EMERGENCY
        data = str(text).encode("ascii", "replace")[:50].decode("ascii")

        def send() -> None:
            try:
                utility.send_status_text(kind, data)
                self.status_texts_sent += 1
            except Exception as e:  # noqa: BLE001 - counted, never raised into the mission
                self.status_texts_failed += 1
                log.warning("STATUSTEXT %r not sent: %s", data, e)
            finally:
                with self._lock:
                    self._status_pending -= 1

        with self._lock:
            self._status_pending += 1
        try:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                self._status_pool.submit(send)
            else:  # tracked: close() lets a queued line go out before it destroys MAVSDK
                self._track(loop.run_in_executor(self._status_pool, send))
        except RuntimeError:  # the pool is shut down
            with self._lock:
                self._status_pending -= 1
            return False
        return True

    # ------------------------------------------------------------------ PX4 offboard
    def offboard_preempted_by(self) -> str | None:
        """PX4: the mode that took the vehicle out of the agent's OFFBOARD, else None."""
        return None if self._offboard is None else self._offboard.preempted_by

    def _px4_offboard(self) -> Px4Offboard:
        if self._offboard is None:
            self._offboard = Px4Offboard(self._send_setpoint, self._start_offboard,
                                         self.state, halt=self._halt_offboard)
        return self._offboard

    def _stop_offboard(self) -> None:
        if self._offboard is not None:
            self._offboard.stop()

    async def _send_setpoint(self, sp: Setpoint) -> None:
        """Set the offboard setpoint. With LOCAL_POSITION_NED present: position + velocity +
        acceleration feed-forward in PX4's local NED frame (SET_POSITION_TARGET_LOCAL_NED), so
        PX4 tracks the carrot without the lag it made up by overshooting (position-only
        setpoints: 95th percentile 4.40-4.71 m/s for 4 on SIH); else position only, WGS84
        AMSL. MAVSDK resends the latest one at 20 Hz from its own thread, so a Python stall
        (the mission computing, holding the GIL) does not trip PX4's offboard-loss failsafe;
        MAVSDK stops resending by itself once a HEARTBEAT shows another mode."""
        system = self._system
        if system is None or self._closed:
            raise LinkError("setpoint: not connected")
        if self._ob_plugin is None:
            self._ob_plugin = Offboard(system)
        ned = self._to_local_ned(sp)
        try:
            if ned is None:
                self._ob_plugin.set_position_global(PositionGlobalYaw(
                    sp.lat_deg, sp.lon_deg, sp.abs_alt_m, sp.yaw_deg,
                    PositionGlobalYaw.AltitudeType.AMSL))
            else:
                self._ob_plugin.set_position_velocity_acceleration_ned(
                    PositionNedYaw(ned[0], ned[1], ned[2], sp.yaw_deg),
                    VelocityNedYaw(sp.north_mps, sp.east_mps, 0.0, sp.yaw_deg),
                    AccelerationNed(sp.north_mps2, sp.east_mps2, 0.0))
        except MavsdkError as e:
            raise LinkError(f"setpoint: {e}") from e

    def _to_local_ned(self, sp: Setpoint) -> tuple[float, float, float] | None:
        with self._lock:
            p, loc = self._position, self._local_ned
        return setpoint_local_ned(sp, p, loc)

    async def _start_offboard(self) -> None:
        """MAVSDK Offboard.start (DO_SET_MODE OFFBOARD); LinkError unless accepted."""
        plugin = self._ob_plugin
        if plugin is None:
            raise LinkError("start offboard: no setpoint sent yet")
        loop = asyncio.get_running_loop()
        fut = self._track(loop.run_in_executor(self._pool, plugin.start))
        try:
            await asyncio.wait_for(asyncio.shield(fut), self.command_timeout_s)
        except TimeoutError:
            raise LinkError("start offboard: no answer within "
                            f"{self.command_timeout_s:.1f} s") from None
        except OffboardError as e:
            raise LinkError(f"start offboard refused: {e.result.name}") from e

    def _halt_offboard(self) -> None:
        """Stop MAVSDK resending setpoints without commanding a mode (Offboard.stop would
        command Hold): destroy the plugin."""
        plugin, self._ob_plugin = self._ob_plugin, None
        if plugin is not None:
            try:
                plugin.destroy()
            except Exception:
                log.debug("offboard plugin destroy failed", exc_info=True)
