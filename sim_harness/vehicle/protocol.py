"""The scripted vehicle's MAVLink side: the UDP socket, the I/O and sim threads, command
dispatch with ACKs (and the command faults), parameters, streams and the gas sensor.

The vehicle speaks MAVLink 2 over UDP: it sends to ``host:port`` (where the agent's MAVSDK
listens with ``udpin://``) from an ephemeral port and answers whoever talks back.

Clock: the vehicle's own clock (``time_boot_ms``/``time_usec``) runs ``speedup`` times faster
than the wall clock; physics, battery, gas sampling and stream scheduling all run on it.
Like SITL's, it is advanced by the sim thread, at most ``MAX_TICK_WALL_S`` of wall time per
tick: a process starved by a loaded machine runs slower than ``speedup`` instead of jumping
ahead (a jump of tens of vehicle seconds with no gas sample read as a dead sensor).
Only the HEARTBEAT is paced by the wall clock (MAVSDK's link timeouts are wall-clock).
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import mode_tables as modes
from .autopilot import DENIED, FlightController
from .commands import CommandTarget, execute, on_setpoint
from .fault_schedule import Fault, FaultSchedule
from .gas import GasSensor, SensorLag, lagged_reading
from .params import Params
from .spec import Environment, TruthState, VehicleConfig
from .telemetry import MSG, MessageBuilder, Streams, tb_ms

log = logging.getLogger(__name__)
BOOT_S = 1.0  # the vehicle clock at start
MAX_TICK_WALL_S = 0.05  # most wall time one sim tick turns into vehicle time, s


class _UdpWriter:
    """File-like sink that pymavlink's MAVLink.send() writes packets into."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int], gate: threading.Event):
        self.sock, self.addr, self.gate = sock, addr, gate  # gate: set while the link is up

    def write(self, buf: bytes) -> None:
        if not self.gate.is_set():
            return
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass  # nobody listening yet, or shutting down


class ScriptedVehicle:
    """The scripted vehicle. ``start()``/``stop()`` for tests, ``run_forever()`` for a process.
    ``fc`` is its flight controller (modes, truth dynamics, battery)."""

    def __init__(self, config: VehicleConfig, env: Environment,
                 clock: Callable[[], float] | None = None) -> None:
        """clock: the vehicle time in s (default: BOOT_S + speedup x wall time since start);
        tests pass their own and drive the physics with step_to (no threads needed)."""
        self.cfg = config
        self._clock = clock
        self.env = env
        self.faults = FaultSchedule(config.faults)
        self.fc = FlightController(config, self.faults, BOOT_S)
        self.params = Params(self.fc)
        self.streams = Streams(self.fc.px4, config.speedup, config.max_stream_wall_hz)
        lag = (SensorLag(config.gas_rise_s, config.gas_decay_s, config.gas_lag_rate_hz)
               if config.gas_rise_s > 0 or config.gas_decay_s > 0 else None)
        self.gas = GasSensor(config.gas_rate_hz, BOOT_S, lag=lag)
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._link_up = threading.Event()
        self._link_up.set()
        self._threads: list[threading.Thread] = []
        self._sock: socket.socket | None = None
        self._tx: Any = None
        self._tx_gas: Any = None
        self._rx: Any = None
        self._vt = BOOT_S  # the vehicle clock, advanced by the sim thread (_tick_clock)
        self._vt_wall = time.monotonic()
        self._msgs = MessageBuilder(config, self.fc, time.time())
        self._pending_once: set[int] = set()
        self._last_cmd: tuple[tuple, float, int] | None = None
        self.command_log: list[tuple[float, str, int]] = []  # (vehicle t, description, result)
        # STATUSTEXT received (a ground station's view): (vehicle t, severity, text, sysid,
        # compid of the sender)
        self.statustext_log: list[tuple[float, int, str, int, int]] = []

    @property
    def gas_dropped(self) -> int:
        return self.gas.dropped

    @property
    def gas_sent(self) -> int:
        return self.gas.sent

    # ---- public API ------------------------------------------------------------------------
    def start(self) -> ScriptedVehicle:
        """Open the socket and run the I/O and sim threads in the background."""
        if self._threads:
            return self
        self._open()
        for name, target in (("io", self._io_loop), ("sim", self._sim_loop)):
            t = threading.Thread(target=self._guard(target), name=f"vehicle-{name}", daemon=True)
            self._threads.append(t)
            t.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop both threads, join them and close the socket. Idempotent."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout_s)
        self._threads.clear()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def run_forever(self) -> None:
        """Run in the foreground until KeyboardInterrupt (process main)."""
        self.start()
        try:
            while not self._stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> ScriptedVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def vehicle_time(self) -> float:
        """The vehicle clock, seconds since boot."""
        if self._clock is not None:
            return self._clock()
        return self._vt

    def _tick_clock(self) -> float:
        """Advance the vehicle clock by speedup x the wall time since the last tick, that
        wall time capped at MAX_TICK_WALL_S (sim thread only)."""
        now = time.monotonic()
        self._vt += self.cfg.speedup * min(now - self._vt_wall, MAX_TICK_WALL_S)
        self._vt_wall = now
        return self._vt

    def truth_state(self) -> TruthState:
        with self._lock:
            fc, q = self.fc, self.fc.quad
            return TruthState(t_s=fc.t, east_m=q.e, north_m=q.n, up_m=q.u, v_east_mps=q.ve,
                              v_north_mps=q.vn, v_up_mps=q.vu, yaw_rad=q.yaw, mode=fc.mode,
                              armed=fc.armed, landed=fc.landed,
                              battery_pct=fc.battery.remaining_pct,
                              tilt_deg=math.degrees(q.tilt_rad()),
                              speed_limit_mps=fc.speed_limit)

    def add_fault(self, fault: Fault) -> None:
        """Schedule a fault at run time."""
        with self._lock:
            self.faults.add(fault)

    def pilot_set_mode(self, mode: str) -> int:
        """Switch mode as a pilot with a transmitter would (native name or PX4 dotted name:
        PX4 POSCTL / ALTCTL / AUTO.LOITER / RTL / LAND, ArduCopter LOITER / POSHOLD /
        ALT_HOLD / BRAKE / LAND / RTL, ...). Returns the MAV_RESULT."""
        with self._lock:
            return self.fc.set_mode(mode, self.vehicle_time(), pilot=True)

    # ---- plumbing ----------------------------------------------------------------------------
    def _guard(self, fn):
        def run() -> None:
            try:
                fn()
            except Exception:  # pragma: no cover - surfaced in logs
                log.exception("vehicle thread %s crashed", threading.current_thread().name)

        return run

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.cfg.host, 0))
        sock.settimeout(0.02)
        self._sock = sock
        writer = _UdpWriter(sock, (self.cfg.host, self.cfg.port), self._link_up)
        self._tx = mavlink.MAVLink(writer, srcSystem=self.cfg.system_id,
                                   srcComponent=self.cfg.component_id)
        gas_comp = self.cfg.gas_component_id
        self._tx_gas = self._tx if gas_comp in (None, self.cfg.component_id) else \
            mavlink.MAVLink(writer, srcSystem=self.cfg.system_id, srcComponent=gas_comp)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self._vt_wall = time.monotonic()
        self._msgs.t0_unix = time.time()

    def _send(self, msg: Any, tx: Any = None) -> None:
        with self._send_lock:
            (tx or self._tx).send(msg)

    # ---- I/O thread --------------------------------------------------------------------------
    def _io_loop(self) -> None:
        assert self._sock is not None
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0 / self.cfg.heartbeat_hz
                self._send_heartbeat()
            try:
                data, _addr = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if not self._link_up.is_set():
                continue  # link dropped: the packet is lost
            try:
                msgs = self._rx.parse_buffer(data) or []
            except mavlink.MAVError as e:
                log.debug("bad packet: %s", e)
                continue
            for m in msgs:
                try:
                    self._handle(m)
                except Exception:
                    log.exception("error handling %s", m.get_type())

    def _send_heartbeat(self) -> None:
        with self._lock:
            fc = self.fc
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
            if fc.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            custom = modes.custom_mode(fc.mode, fc.px4)
            status = mavlink.MAV_STATE_ACTIVE if fc.armed else mavlink.MAV_STATE_STANDBY
        autopilot = mavlink.MAV_AUTOPILOT_PX4 if fc.px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._send(self._tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, base,
                                             custom, status))

    def _handle(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype in ("BAD_DATA", "HEARTBEAT"):
            return
        if mtype == "STATUSTEXT":  # a broadcast: recorded, it commands nothing
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii", "replace")
            self.statustext_log.append((self.vehicle_time(), int(m.severity),
                                        text.rstrip("\x00"), m.get_srcSystem(),
                                        m.get_srcComponent()))
            return
        tsys = getattr(m, "target_system", 0)
        tcomp = getattr(m, "target_component", 0)
        if tsys not in (0, self.cfg.system_id) or tcomp not in (0, self.cfg.component_id):
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(m)
        elif mtype in ("SET_POSITION_TARGET_GLOBAL_INT", "SET_POSITION_TARGET_LOCAL_NED"):
            t = self.vehicle_time()
            with self._lock:
                on_setpoint(self.fc, self.cfg, m, t)
        elif mtype == "SET_MODE":
            with self._lock:
                name = modes.from_custom_mode(int(m.custom_mode), self.fc.px4)
                if name is not None:
                    self.fc.set_mode(name, self.vehicle_time())
        elif mtype in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"):
            with self._lock:
                replies = self.params.handle(m)
            for name, index in replies:
                self._send(self._tx.param_value_encode(
                    name.encode()[:16], float(self.params.values[name]),
                    mavlink.MAV_PARAM_TYPE_REAL32, len(self.params.values), index))
        elif mtype == "REQUEST_DATA_STREAM":
            if not self.fc.px4:
                with self._lock:
                    self.streams.request_group(m.req_stream_id, m.req_message_rate,
                                               bool(m.start_stop), self.vehicle_time())
        elif mtype == "TIMESYNC":
            if m.tc1 == 0:
                self._send(self._tx.timesync_encode(int(self.vehicle_time() * 1e9), m.ts1))
        else:
            log.debug("ignored %s", mtype)

    # ---- commands ----------------------------------------------------------------------------
    def _on_command(self, m: Any) -> None:
        is_int = m.get_type() == "COMMAND_INT"
        cmd = int(m.command)
        args = ((m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z) if is_int else
                (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))
        key = tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                    for v in (is_int, cmd, getattr(m, "frame", 0), *args))
        t = self.vehicle_time()
        name = self._cmd_name(cmd)
        f = self.faults.command_fault(cmd, t)
        if f is not None and f.kind == "ignore_command":
            self.command_log.append((t, f"{name} (ignored)", -1))
            return
        if f is not None:
            self._ack(m, cmd, DENIED)
            self.command_log.append((t, f"{name} (denied)", DENIED))
            return
        last = self._last_cmd
        if last is not None and last[0] == key and t - last[1] < self.cfg.speedup * 1.0:
            self._ack(m, cmd, last[2])  # a retry (within 1 s wall): same answer, not run again
            return
        with self._lock:
            result = execute(self._command_target(), cmd, m, is_int, t)
        self._last_cmd = (key, t, result)
        text = f"{name}{'(int)' if is_int else ''} {args}"
        self.command_log.append((t, text, result))
        log.debug("command %s -> %d", text, result)
        self._ack(m, cmd, result)
        self._flush_once()

    def _command_target(self) -> CommandTarget:
        def send_interval(msg_id: int, interval_us: int) -> None:
            self._send(self._tx.message_interval_encode(msg_id, interval_us))

        return CommandTarget(self.fc, self.cfg, self.streams, self._pending_once, send_interval)

    @staticmethod
    def _cmd_name(cmd: int) -> str:
        e = mavlink.enums["MAV_CMD"].get(cmd)
        return e.name if e is not None else str(cmd)

    def _ack(self, m: Any, cmd: int, result: int) -> None:
        self._send(self._tx.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(),
                                               m.get_srcComponent()))

    # ---- sim thread --------------------------------------------------------------------------
    def _sim_loop(self) -> None:
        tick_wall = 0.0025
        behind_logged = 0.0
        while not self._stop.is_set():
            t0 = time.monotonic()
            t = self._tick_clock() if self._clock is None else self._clock()
            self._apply_faults(t)
            try:
                w = self.env.wind(t)
                wind = (float(w[0]), float(w[1]))
            except Exception:
                wind = None
                log.warning("environment wind() failed; keeping last wind", exc_info=True)
            with self._lock:
                if wind is not None:
                    self.fc.wind = wind
                lag = self._step_to(t)
                due = self.streams.due(t) if self._link_up.is_set() else []
                msgs = [self._msgs.build(self._tx, mid, t) for mid in due]
            if lag > 0 and time.monotonic() - behind_logged > 5.0:
                behind_logged = time.monotonic()
                log.warning("vehicle physics fell %.2f s (vehicle) behind; skipped ahead", lag)
            for msg in msgs:
                if msg is not None:
                    self._send(msg)
            self._flush_once()
            self._sample_gas(t)
            spent = time.monotonic() - t0
            self._stop.wait(max(0.0, tick_wall - spent))

    def _flush_once(self) -> None:
        with self._lock:
            once, self._pending_once = self._pending_once, set()
            t = self.vehicle_time()
            msgs = [self._msgs.build(self._tx, mid, t) for mid in once
                    if mid != MSG.MAVLINK_MSG_ID_HEARTBEAT]
        if MSG.MAVLINK_MSG_ID_HEARTBEAT in once:
            self._send_heartbeat()
        for msg in msgs:
            if msg is not None:
                self._send(msg)

    def _apply_faults(self, t: float) -> None:
        with self._lock:
            for f in self.faults.due_one_shots(t):
                if f.kind == "pilot_mode":
                    log.info("fault: pilot switches to %s", f.params["mode"])
                    self.fc.set_mode(str(f.params["mode"]), t, pilot=True)
                else:
                    self.fc.battery.drain(float(f.params.get("pct", 20.0)))
            drop = self.faults.active("link_drop", t) is not None
        if drop and self._link_up.is_set():
            log.info("fault: link down at t=%.1f", t)
            self._link_up.clear()
        elif not drop and not self._link_up.is_set():
            log.info("fault: link up at t=%.1f", t)
            self._link_up.set()

    def handle(self, m: Any) -> None:
        """Process one decoded MAVLink message now (lockstep tests: no threads; ACKs and
        replies still go to host:port). ``stop()`` closes the socket this opens."""
        if self._tx is None:
            self._open()
        self._handle(m)

    def step_to(self, t: float) -> None:
        """Lockstep drive (tests): faults, wind and physics up to vehicle time t, no streams."""
        self._apply_faults(t)
        with self._lock:
            self.fc.wind = tuple(float(x) for x in self.env.wind(t))
            self._step_to(t)

    def _step_to(self, t: float) -> float:
        """Integrate physics up to vehicle time t. Returns the time skipped if far behind."""
        fc = self.fc
        gap = t - fc.t
        if gap <= 0:
            return 0.0
        dt_nom, max_steps = self.cfg.physics_dt_s, 200
        skipped = 0.0
        if gap > dt_nom * max_steps * 5:  # stalled for long: do not replay it all
            skipped = gap - dt_nom * max_steps * 5
            fc.t += skipped
            gap -= skipped
        n = min(max(1, math.ceil(gap / dt_nom)), max_steps)
        for _ in range(n):
            fc.step(gap / n)
        return skipped

    def _track_gas(self, t: float) -> None:
        """A lagged sensor's element meets the gas along the path (legs included), at its
        scheduled sample times up to vehicle time t (where the vehicle is now)."""
        lag = self.gas.lag
        if lag is None or not lag.due(t):
            return
        with self._lock:
            e, n = self.fc.quad.e, self.fc.quad.n
        try:
            for ts in lag.due_times(t):
                lag.track(ts, float(self.env.concentration(ts, [e], [n])[0]))
        except Exception:
            log.warning("environment concentration() failed; lag sample skipped",
                        exc_info=True)

    def _sample_gas(self, t: float) -> None:
        """Send the samples due (late ones after a stall too, unless the environment itself
        is slow: then the physics must not wait for it, and they are dropped)."""
        due = self.gas.due(t)
        w0 = time.monotonic()
        for i, ts in enumerate(due):
            if i > 0 and time.monotonic() - w0 > 0.01:
                self.gas.dropped += len(due) - i
                break
            self._track_gas(ts)  # a lagged element up to the reading's time
            with self._lock:
                e, n = self.fc.quad.e, self.fc.quad.n
            lag = self.gas.lag
            gas = self.env.gas if lag is None else (
                lambda t_, e_, n_, lag=lag: lagged_reading(self.env, lag, t_, e_, n_))
            value = self.gas.read(ts, e, n, gas, self.faults)
            if value is None or not self._link_up.is_set():
                continue
            name = self.cfg.gas_name.encode()[:10]
            self._send(self._tx_gas.named_value_float_encode(tb_ms(ts), name, value),
                       self._tx_gas)
            self.gas.sent += 1
        self._track_gas(t)
