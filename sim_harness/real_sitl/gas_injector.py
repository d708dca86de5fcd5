"""A gas sensor on the vehicle as its own MAVLink component: readings of the project's own
truth plume at the vehicle's position, sent as NAMED_VALUE_FLOAT.

Autopilot-agnostic (ArduPilot or PX4): it asks for GLOBAL_POSITION_INT on its own connection
(MAV_CMD_SET_MESSAGE_INTERVAL), and for every `1 / rate_hz` seconds of the *vehicle's* clock
it evaluates `env.gas(t, east, north)` (t = the position's time_boot_ms / 1000; east/north =
local metres about `origin`) and sends it with that time_boot_ms, from system `sysid`,
component `compid` (MAV_COMP_ID_PERIPHERAL 158 by default), as a companion sensor would.
Pacing by the vehicle clock keeps the readings per hover the same at any SITL speed-up and
on any machine load. `BackgroundTruth` keeps the truth plume from holding the readings up:
it advances the plume in its own thread toward the vehicle clock, and a reading samples the
plume as far as it got (the lag is recorded; it is zero unless the machine cannot keep up).

`python -m sim_harness.real_sitl.gas_injector --url URL --scenario S --config C` runs one
in its own process until SIGTERM (then writes --stats-out), so the plume's computation
shares no interpreter lock with anything else.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402 - MAVLINK20 must be set before the import

from agent.io.config import load_config  # noqa: E402
from agent.io.geo import Origin  # noqa: E402
from sim_harness.scenario import TruthEnvironment, load_scenario  # noqa: E402

MSG_GLOBAL_POSITION_INT = 33
CMD_SET_MESSAGE_INTERVAL = 511


@dataclass
class InjectorStats:
    sent: int = 0
    first_t_s: float | None = None
    last_t_s: float | None = None
    max_value: float | None = None
    errors: int = 0
    last_error: str | None = None


class BackgroundTruth:
    """`TruthEnvironment.gas` that never waits for the plume: a thread advances
    `env.plume` toward the latest time asked for, `step_s` of plume time per lock hold;
    `gas(t, e, n)` samples the plume where it is now (`lags`: t minus the plume's time)."""

    def __init__(self, env: TruthEnvironment, step_s: float = 0.5) -> None:
        self.env = env
        self.step_s = step_s
        self.lags: list[float] = []
        self._want = env.plume.t_s
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-plume", daemon=True)
        self._thread.start()

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        with self._lock:
            self._want = max(self._want, t_s)
            lag = max(0.0, t_s - self.env.plume.t_s)
            c = float(self.env.plume.sample(np.array([east_m]), np.array([north_m]))[0])
        self._wake.set()
        self.lags.append(lag)
        s = self.env.sc.sensor
        noisy = c * (1.0 + s.noise_fraction * self.env.rng.standard_normal())
        return s.ambient + noisy + s.noise_floor * self.env.rng.standard_normal()

    def _run(self) -> None:
        plume = self.env.plume
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            while not self._stop.is_set() and plume.t_s + 0.5 * plume.dt_s <= self._want:
                with self._lock:
                    plume.advance_to(min(self._want, plume.t_s + self.step_s), self.env.wind)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


class GasInjector:
    """url: pymavlink connection string to the vehicle (e.g. ``tcp:127.0.0.1:5761``).
    env: anything with ``gas(t_s, east_m, north_m) -> float`` (sensor units, ambient
    included), e.g. `sim_harness.scenario.TruthEnvironment`. name: the NAMED_VALUE_FLOAT
    name (the site config's sensor.name). rate_hz: readings per second of vehicle clock."""

    def __init__(self, url: str, env, origin: Origin, name: str, rate_hz: float = 2.0,
                 sysid: int = 1, compid: int = 158, *, vehicle_compid: int = 1,
                 position_rate_hz: float = 10.0, heartbeat: bool = True) -> None:
        if rate_hz <= 0 or position_rate_hz < rate_hz:
            raise ValueError("need 0 < rate_hz <= position_rate_hz")
        if len(name.encode()) > 10:
            raise ValueError(f"NAMED_VALUE_FLOAT names hold 10 characters, not {name!r}")
        self.url = url
        self.env = env
        self.origin = origin
        self.name = name
        self.rate_hz = float(rate_hz)
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.vehicle_compid = int(vehicle_compid)
        self.position_rate_hz = float(position_rate_hz)
        self.heartbeat = heartbeat
        self.stats = InjectorStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._next_t: float | None = None

    def start(self, connect_timeout_s: float = 60.0) -> None:
        """Connect (retrying while the vehicle is not serving yet, up to connect_timeout_s
        wall) and start sending (a background thread)."""
        t_end = time.monotonic() + connect_timeout_s
        while True:
            try:
                self._conn = mavutil.mavlink_connection(
                    self.url, source_system=self.sysid, source_component=self.compid,
                    dialect="ardupilotmega", autoreconnect=True)
                break
            except OSError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.5)
        self._thread = threading.Thread(target=self._run, name="gas-injector", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and close the connection. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _request_position(self) -> None:
        self._conn.mav.command_long_send(self.sysid, self.vehicle_compid,
                                         CMD_SET_MESSAGE_INTERVAL, 0, MSG_GLOBAL_POSITION_INT,
                                         1e6 / self.position_rate_hz, 0, 0, 0, 0, 0)

    def _run(self) -> None:
        conn = self._conn
        last_req = last_hb = 0.0
        last_pos_wall = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0 and self.heartbeat:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mavutil.mavlink.MAV_STATE_ACTIVE)
                last_hb = now
            if now - last_pos_wall > 2.0 and now - last_req > 2.0:  # (re)ask for positions
                self._request_position()
                last_req = now
            latest = None  # only the newest position: behind (a loaded machine), the
            while True:    # reading is stamped now, not with a backlog's old times
                m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=latest is None,
                                    timeout=0.2)
                if m is None:
                    break
                if m.get_srcSystem() == self.sysid \
                        and m.get_srcComponent() == self.vehicle_compid:
                    latest = m
            if latest is None:
                continue
            last_pos_wall = time.monotonic()
            self._on_position(latest)

    def _on_position(self, m) -> None:
        t = m.time_boot_ms / 1000.0
        if self._next_t is not None and t < self._next_t - 1.0 / self.rate_hz:
            self._next_t = None  # the vehicle clock went back (reboot)
        if self._next_t is not None and t < self._next_t:
            return
        self._next_t = t + 1.0 / self.rate_hz if self._next_t is None else max(
            self._next_t + 1.0 / self.rate_hz, t)
        east, north = self.origin.to_local(m.lat / 1e7, m.lon / 1e7)
        try:
            value = float(self.env.gas(t, east, north))
        except Exception as e:  # a broken truth is counted and reported, the thread goes on
            self.stats.errors += 1
            self.stats.last_error = repr(e)
            return
        try:
            self._emit(m.time_boot_ms, value)
        except OSError as e:  # the sensor's line is down: counted, the next one retries
            self.stats.errors += 1
            self.stats.last_error = repr(e)
            return
        s = self.stats
        s.sent += 1
        s.first_t_s = t if s.first_t_s is None else s.first_t_s
        s.last_t_s = t
        s.max_value = value if s.max_value is None else max(s.max_value, value)


    def _emit(self, time_boot_ms: int, value: float) -> None:
        self._conn.mav.named_value_float_send(time_boot_ms, self.name.encode(), value)


class SerialLineSensor(GasInjector):
    """The same readings written as the line protocol of contrib/ardupilot/gas_sensor.lua
    ("<value>\\r\\n") to a TCP port that plays the sensor's serial line (SITL's
    ``--serialN tcp:M``); every `garbage_every`-th line is preceded by a garbage line the
    script must refuse. Positions still come over MAVLink (`url`)."""

    def __init__(self, url: str, env, origin: Origin, name: str, line_port: int, *,
                 garbage_every: int = 20, **kw) -> None:
        super().__init__(url, env, origin, name, **kw)
        self.line_port = int(line_port)
        self.garbage_every = int(garbage_every)
        self.garbage = 0
        self._sock: socket.socket | None = None

    def _emit(self, time_boot_ms: int, value: float) -> None:
        if self._sock is None:
            self._sock = socket.create_connection(("127.0.0.1", self.line_port), timeout=5.0)
        data = f"{value:.3f}\r\n".encode()
        if self.garbage_every and (self.stats.sent + 1) % self.garbage_every == 0:
            data = b"\x00\xffE#!?\r\n" + data
            self.garbage += 1
        try:
            self._sock.sendall(data)
        except OSError:
            self._sock.close()
            self._sock = None
            raise

    def stop(self) -> None:
        super().stop()
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_harness.real_sitl.gas_injector",
                                 description="a gas sensor component from the truth plume")
    ap.add_argument("--url", required=True, help="pymavlink URL, e.g. tcp:127.0.0.1:5761")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--config", required=True, help="site config (origin, area, sensor name)")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--compid", type=int, default=158)
    ap.add_argument("--stats-out", help="write the injector's figures here on exit (JSON)")
    ap.add_argument("--line-port", type=int, help="be a serial sensor instead: write the "
                    "readings as text lines to this TCP port on 127.0.0.1 (SITL's serial "
                    "port read by contrib/ardupilot/gas_sensor.lua)")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    sc = load_scenario(a.scenario)
    if a.seed is not None:
        sc = sc.replace(seed=a.seed)
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    env.concentration(0.0, [0.0], [0.0])  # spin the truth plume up to the vehicle's boot
    print("gas injector: truth plume ready", flush=True)
    truth = BackgroundTruth(env)
    origin = Origin.of(cfg.site.origin)
    if a.line_port:
        inj: GasInjector = SerialLineSensor(a.url, truth, origin, cfg.sensor.name,
                                            a.line_port, rate_hz=sc.sensor.rate_hz,
                                            sysid=a.sysid, compid=a.compid)
    else:
        inj = GasInjector(a.url, truth, origin, cfg.sensor.name, rate_hz=sc.sensor.rate_hz,
                          sysid=a.sysid, compid=a.compid)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    inj.start(connect_timeout_s=120.0)
    print("gas injector connected", flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        inj.stop()
        truth.close()
        if a.stats_out:
            st = vars(inj.stats).copy()
            st["garbage_lines"] = getattr(inj, "garbage", 0)
            lags = np.asarray(truth.lags) if truth.lags else np.zeros(1)
            st.update(truth_lag_max_s=float(lags.max()),
                      truth_lag_p90_s=float(np.percentile(lags, 90)),
                      truth_lag_over_1s=float(np.mean(lags > 1.0)))
            with open(a.stats_out, "w") as f:
                json.dump({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                           for k, v in st.items()}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
