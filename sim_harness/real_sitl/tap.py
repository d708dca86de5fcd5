"""The tap between the agent and the autopilot (`MavlinkTap`): relays bytes unchanged and
records every message the agent sent (with the vehicle clock last relayed to it) and every
autopilot HEARTBEAT it relayed; which of the agent's messages fly the vehicle
(`is_control`)."""

from __future__ import annotations

import math
import select
import socket
import threading
import time

# Messages by which a ground station flies a vehicle. COMMAND_LONG/INT count unless their
# command only asks for telemetry (below): that is the link's housekeeping, not control.
CONTROL_TYPES = frozenset({
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL",
    "RC_CHANNELS_OVERRIDE", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_SET_CURRENT",
    "MISSION_COUNT", "MISSION_CLEAR_ALL", "SET_HOME_POSITION"})
TELEMETRY_COMMANDS = frozenset({
    410,  # MAV_CMD_GET_HOME_POSITION
    511, 512,  # SET_MESSAGE_INTERVAL, REQUEST_MESSAGE
    519, 520, 521, 522, 525, 526, 527, 528,  # protocol/capabilities/camera/... requests
})
CMD_NAMES = {16: "NAV_WAYPOINT", 17: "NAV_LOITER_UNLIM", 20: "NAV_RETURN_TO_LAUNCH",
             21: "NAV_LAND", 22: "NAV_TAKEOFF", 176: "DO_SET_MODE", 178: "DO_CHANGE_SPEED",
             192: "DO_REPOSITION", 193: "DO_PAUSE_CONTINUE", 300: "MISSION_START",
             400: "COMPONENT_ARM_DISARM"}
CMD_DO_REPOSITION = 192


def is_control(msg: dict) -> bool:
    if msg["type"] not in CONTROL_TYPES:
        return False
    return msg.get("command") not in TELEMETRY_COMMANDS


# ---- the tap between the agent and the autopilot --------------------------------------
class MavlinkTap:
    """TCP relay 127.0.0.1:listen_port -> 127.0.0.1:upstream_port that parses a copy of
    both directions. `agent_msgs`: what the agent sent (everything but HEARTBEAT), each with
    `wall` (time.monotonic()) and `t_s` (the vehicle clock last relayed to the agent).
    `heartbeats`: the autopilot HEARTBEATs relayed to the agent."""

    def __init__(self, listen_port: int, upstream_port: int, vehicle_sysid: int = 1) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self._mavlink = mavlink
        self.listen_port, self.upstream_port = listen_port, upstream_port
        self.vehicle_sysid = vehicle_sysid
        self.agent_msgs: list[dict] = []
        self.heartbeats: list[dict] = []
        self.connections = 0
        self.t_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._srv: socket.socket | None = None

    def start(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", self.listen_port))
        srv.listen(4)
        self.listen_port = srv.getsockname()[1]  # port 0: the one the system chose
        self._srv = srv
        self._thread = threading.Thread(target=self._run, name="mavlink-tap", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def _run(self) -> None:
        pairs: dict[socket.socket, tuple[socket.socket, str, object]] = {}
        try:
            while not self._stop.is_set():
                socks = [self._srv, *pairs]
                readable, _, _ = select.select(socks, [], [], 0.1)
                for s in readable:
                    if s is self._srv:
                        self._accept(pairs)
                        continue
                    if s not in pairs:
                        continue
                    other, direction, parser = pairs[s]
                    try:
                        data = s.recv(65536)
                    except OSError:
                        data = b""
                    if not data:
                        for x in (s, other):
                            pairs.pop(x, None)
                            x.close()
                        continue
                    try:
                        other.sendall(data)
                    except OSError:
                        pass
                    self._parse(parser, data, direction)
        finally:
            for s in list(pairs):
                s.close()
            self._srv.close()

    def _accept(self, pairs) -> None:
        client, _ = self._srv.accept()
        up = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=5.0)
        for s in (client, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        m = self._mavlink
        p_agent, p_vehicle = m.MAVLink(None), m.MAVLink(None)
        p_agent.robust_parsing = p_vehicle.robust_parsing = True
        pairs[client] = (up, "agent", p_agent)
        pairs[up] = (client, "vehicle", p_vehicle)
        self.connections += 1

    def _parse(self, parser, data: bytes, direction: str) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # a garbled frame is relayed anyway; only the record misses it
            return
        now = time.monotonic()
        for msg in msgs:
            kind = msg.get_type()
            if direction == "vehicle":
                if msg.get_srcSystem() != self.vehicle_sysid or msg.get_srcComponent() != 1:
                    continue
                tb = getattr(msg, "time_boot_ms", None)
                if tb is not None and kind != "NAMED_VALUE_FLOAT":
                    self.t_s = max(self.t_s, tb / 1000.0)
                if kind == "HEARTBEAT":
                    self.heartbeats.append({"wall": now, "t_s": self.t_s,
                                            "custom_mode": int(msg.custom_mode),
                                            "base_mode": int(msg.base_mode)})
            elif kind not in ("HEARTBEAT", "BAD_DATA"):
                rec = {"wall": now, "t_s": self.t_s, "type": kind}
                if kind in CONTROL_TYPES:
                    rec.update({k: _plain(v) for k, v in msg.to_dict().items()
                                if k != "mavpackettype"})
                self.agent_msgs.append(rec)


def _plain(v):
    if isinstance(v, bytes | bytearray):
        return v.decode(errors="replace").rstrip("\x00")
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
