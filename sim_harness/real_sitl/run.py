"""One mission of `agent fly` (unchanged, its own process) against real ArduCopter SITL, in a
private network namespace, with gas from the scenario's truth plume and optionally a pilot
who takes over mid-mission. Writes ``RUN_DIR/sitl_report.json``.

Inside the namespace (loopback only; nothing else on the machine can reach or collide with
its ports):
  SITL serial0 5770  <- MAVLink tap on 5760 <- `agent fly --url tcpout://127.0.0.1:5760`
  SITL serial1 5771  <- gas injector (system 1, component 158: NAMED_VALUE_FLOAT)
  SITL serial2 5772  <- pilot / observer (system 255: HEARTBEAT, positions, mode switch)
The tap relays bytes unchanged and records every message the agent sent (with the vehicle
clock last relayed to it) and every autopilot HEARTBEAT it relayed, so the report can say
which commands reached the autopilot after the agent was shown the pilot's mode.

`sim-harness ardupilot-sitl --seed N [--pilot LOITER]` runs one mission and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from agent.io.config import load_config
from agent.io.geo import Origin
from sim_harness.scenario import WindTruth, load_scenario

from .ardupilot import ROOT, ArduCopterSITL, die_with_parent, missing_reason, sitl_params

AGENT_PORT = 5760  # the tap; SITL runs as instance 1 (5770-5772) behind it
INSTANCE = 1
DEFAULT_SCENARIO = ROOT / "configs" / "scenario_ardupilot.yaml"
DEFAULT_CONFIG = ROOT / "configs" / "site_default.yaml"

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


LUA_SCRIPT = ROOT / "contrib" / "ardupilot" / "gas_sensor.lua"


def lua_script(name: str) -> str:
    """contrib/ardupilot/gas_sensor.lua with GAS_NAME set to `name` (the site's sensor)."""
    text = LUA_SCRIPT.read_text()
    old = 'local GAS_NAME = "CO2"'
    if old not in text:
        raise ValueError(f"{LUA_SCRIPT}: no line {old!r} to set the name in")
    return text.replace(old, f"local GAS_NAME = {json.dumps(name)}", 1)


# ---- the namespace ---------------------------------------------------------------------
def namespace_prefix() -> list[str]:
    """argv prefix that runs a command in a fresh network namespace with loopback up."""
    unshare = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-rn"]
    return [*unshare, "sh", "-c", 'ip link set lo up && exec "$@"', "sh"]


def skip_reason() -> str | None:
    """Why real ArduCopter SITL cannot run on this machine (None if it can)."""
    why = missing_reason()
    if why:
        return why
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"`{tool}` not found (needed for a private network namespace)"
    r = subprocess.run([*namespace_prefix(), "true"], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()[:200]}"
    return None


def run_mission(run_dir: str | Path, *, config: str | Path = DEFAULT_CONFIG,
                scenario: str | Path = DEFAULT_SCENARIO, seed: int | None = None,
                pilot: str | None = None, pilot_leg: int = 2, speedup: float = 5.0,
                home_en: tuple[float, float] | None = None, after_switch_s: float = 30.0,
                hold_s: float = 15.0, timeout_s: float = 900.0,
                preflight: list[dict[str, float]] | None = None, gas: str = "component"
                ) -> dict:
    """Run one mission in its own network namespace (a child process); return the report.
    Every process it starts is stopped before it returns (also on a timeout).
    `preflight`: before `agent fly`, for each dict the ground station (the pilot's
    connection) sets those parameters, then `agent preflight` runs through the tap; each
    run's exit code and output are in the report's `preflight`."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    args = ["--inside", "--run-dir", str(run_dir), "--config", str(config), "--scenario",
            str(scenario), "--speedup", str(speedup), "--pilot-leg", str(pilot_leg),
            "--after-switch", str(after_switch_s), "--hold", str(hold_s),
            "--timeout", str(timeout_s)]
    args += ["--seed", str(seed)] if seed is not None else []
    args += ["--gas", gas]
    args += ["--pilot", pilot] if pilot else []
    args += ["--home-en", f"{home_en[0]},{home_en[1]}"] if home_en is not None else []
    args += ["--preflight", json.dumps(preflight)] if preflight else []
    cmd = [*namespace_prefix(), sys.executable, "-m", "sim_harness.real_sitl.run", *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.monotonic()
    with open(run_dir / "runner.log", "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, cwd=ROOT)
        try:
            proc.wait(timeout_s + 120.0)
        except subprocess.TimeoutExpired:
            pass
        finally:
            _stop_group(proc)
    path = run_dir / "sitl_report.json"
    if not path.exists():
        tail = (run_dir / "runner.log").read_text(errors="replace")[-3000:]
        return {"error": f"runner exited {proc.returncode} without a report", "log": tail,
                "wall_s": time.monotonic() - t0}
    return json.loads(path.read_text())


def _stop_group(proc: subprocess.Popen, grace_s: float = 15.0) -> None:
    """SIGTERM to the runner (it stops its own children), then SIGKILL to its whole
    session (it was started with start_new_session, so the group is ours alone)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


# ---- inside the namespace --------------------------------------------------------------
def _wait_port(port: int, proc_ok, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if not proc_ok():
            raise RuntimeError("SITL exited during start-up; see sitl/sitl.log")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"SITL serves nothing on port {port} after {timeout_s:.0f} s")


def _end_event(log_path: Path) -> dict | None:
    """The agent's `end` event from its flight.jsonl (None before it ended)."""
    try:
        text = log_path.read_text()
    except OSError:
        return None
    for line in reversed(text.splitlines()):
        if '"kind":"end"' in line:
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None


def _wait_line(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while text not in path.read_text(errors="replace"):
        if proc.poll() is not None:
            raise RuntimeError(f"{path.name}: process exited ({proc.returncode}) before "
                               f"{text!r}")
        if time.monotonic() > t_end:
            raise TimeoutError(f"{path.name}: no {text!r} within {timeout_s:.0f} s")
        time.sleep(0.1)


def _stop_proc(proc: subprocess.Popen | None, grace_s: float = 30.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_inside(a) -> dict:
    """The mission itself (call only inside a private network namespace)."""
    from .pilot import Pilot, mid_leg

    run_dir = Path(a.run_dir)
    cfg = load_config(a.config)
    sc = load_scenario(a.scenario)
    if a.seed is not None:
        sc = sc.replace(seed=a.seed)
    origin = Origin.of(cfg.site.origin)
    home_en = tuple(a.home_en) if a.home_en else (sc.vehicle.east_m, sc.vehicle.north_m)
    lat, lon = origin.to_wgs84(*home_en)
    wind_truth = WindTruth(sc.wind, sc.seed, t0_s=-sc.plume.spinup_s)
    we0, wn0 = wind_truth(0.0)  # SITL boots with the truth's wind at clock 0
    lua = a.gas == "lua"  # gas through contrib/ardupilot/gas_sensor.lua on SITL's serial
    params = sitl_params(sc, logging=lua, extra={
        "SIM_WIND_DIR": (math.degrees(math.atan2(we0, wn0)) + 180.0) % 360.0})
    sitl = ArduCopterSITL(run_dir / "sitl", (lat, lon, sc.vehicle.home_alt_amsl_m, 0.0),
                          params, speedup=a.speedup, instance=INSTANCE,
                          scripts={"gas_sensor.lua": lua_script(cfg.sensor.name)} if lua
                          else None)
    pilot = Pilot(f"tcp:127.0.0.1:{sitl.serial2}", a.pilot,
                  mid_leg(a.pilot_leg) if a.pilot else None)
    inj_cmd = [sys.executable, "-m", "sim_harness.real_sitl.gas_injector", "--url",
               f"tcp:127.0.0.1:{sitl.serial1}", "--scenario", str(a.scenario), "--config",
               str(a.config), "--stats-out", str(run_dir / "injector.json")]
    inj_cmd += ["--seed", str(a.seed)] if a.seed is not None else []
    inj_cmd += ["--line-port", str(sitl.serial5)] if lua else []
    injector: subprocess.Popen | None = None
    tap = MavlinkTap(AGENT_PORT, sitl.serial0)
    agent: subprocess.Popen | None = None
    wall: dict[str, float] = {}
    preflights: list[dict] = []
    notes: list[str] = []
    rc: int | None = None
    stopped_by_runner = False
    t0 = time.monotonic()
    t_exit_s = None
    runner_stop: float | None = None
    try:
        # the truth plume is spun up to the vehicle's clock 0 before SITL boots
        with open(run_dir / "injector.log", "w") as ilog:
            injector = subprocess.Popen(inj_cmd, stdout=ilog, stderr=subprocess.STDOUT,
                                        env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=ROOT,
                                        preexec_fn=die_with_parent)
        _wait_line(run_dir / "injector.log", "truth plume ready", injector, 600.0)
        wall["truth_ready"] = time.monotonic() - t0
        sitl.start()
        for port in (sitl.serial0, sitl.serial1, sitl.serial2):
            _wait_port(port, sitl.running, 60.0)
        pilot.start()
        pilot.wait_ready(180.0)
        _wait_line(run_dir / "injector.log", "gas injector connected", injector, 60.0)
        wall["sitl_ready"] = time.monotonic() - t0
        tap.start()
        for params in json.loads(a.preflight) if a.preflight else []:
            preflights.append(_preflight(a, pilot, params))
        wall["preflight"] = time.monotonic() - t0
        cmd = [sys.executable, "-m", "agent.cli", "fly", "--config", str(a.config), "--url",
               f"tcpout://127.0.0.1:{AGENT_PORT}", "--run-dir", str(run_dir), "--quiet"]
        with open(run_dir / "agent.log", "w") as alog:
            agent = subprocess.Popen(cmd, stdout=alog, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=ROOT,
                                     preexec_fn=die_with_parent)
        ended = False
        t_wind, wind_dir = -math.inf, sitl.params["SIM_WIND_DIR"]
        while True:
            rc = agent.poll()
            if rc is not None:
                break
            now = time.monotonic()
            if now - t0 > a.timeout:
                notes.append(f"mission still running after {a.timeout:.0f} s wall: stopped")
                stopped_by_runner = True
                break
            if not sitl.running():
                notes.append(f"SITL exited ({sitl.proc.returncode}) during the mission")
                break
            t_v = pilot.view.t_s
            sw = pilot.switch
            if sw is not None and sw.t_seen_s is not None and not ended \
                    and t_v > sw.t_seen_s + a.after_switch:
                ended = _end_event(run_dir / "flight.jsonl") is not None
            if sw is not None and sw.t_seen_s is not None and not ended \
                    and t_v > sw.t_seen_s + a.after_switch:
                # (once the agent has logged its end, its exit may take as long as it takes)
                notes.append(f"agent had not ended {a.after_switch:.0f} s (vehicle clock) "
                             "after the pilot's switch: stopped")
                stopped_by_runner = True
                break
            if sc.wind.kind == "variable" and t_v - t_wind >= 0.5:  # SITL's wind follows
                we, wn = wind_truth(t_v)
                d = (math.degrees(math.atan2(we, wn)) + 180.0) % 360.0
                if abs((d - wind_dir + 180.0) % 360.0 - 180.0) > 0.5:
                    pilot.set_param("SIM_WIND_DIR", d)
                    wind_dir = d
                t_wind = t_v
            time.sleep(0.05)
        wall["agent_end"] = time.monotonic() - t0
        if stopped_by_runner:
            runner_stop = time.monotonic()
            _stop_proc(agent)
            rc = agent.returncode
        t_exit_s = pilot.view.t_s
        # keep watching what the vehicle does on its own (the mode kept, nothing else sent)
        t_watch = time.monotonic() + a.hold / a.speedup * 4 + 10.0
        while pilot.view.t_s < t_exit_s + a.hold and time.monotonic() < t_watch \
                and sitl.running():
            time.sleep(0.05)
    finally:
        _stop_proc(agent)
        tap.stop()
        _stop_proc(injector)
        pilot.stop()
        sitl.stop()
    bins = sitl.dataflash_logs()
    if lua and bins:  # the autopilot's own log of the mission (the last one: the flight)
        shutil.copyfile(bins[-1], run_dir / "flight.bin")
    wall["total"] = time.monotonic() - t0
    return build_report(a, cfg, sc, origin, home_en, pilot, tap, injector, rc,
                        runner_stop, t_exit_s, wall, notes, preflights)


def _preflight(a, pilot, params: dict[str, float]) -> dict:
    """The ground station sets `params` (echo awaited), then `agent preflight` through the
    tap, as the agent connects; its exit code and output."""
    pilot.set_params(params)
    t = time.monotonic()
    cmd = [sys.executable, "-m", "agent.cli", "preflight", "--config", str(a.config), "--url",
           f"tcpout://127.0.0.1:{AGENT_PORT}", "--listen", "10"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=die_with_parent)
    return {"set": params, "exit": r.returncode, "stdout": r.stdout, "stderr": r.stderr[-3000:],
            "wall_s": time.monotonic() - t}


def build_report(a, cfg, sc, origin: Origin, home_en, pilot, tap: MavlinkTap, injector, rc,
                 runner_stop: float | None, t_exit_s, wall: dict, notes: list,
                 preflights: list | None = None) -> dict:
    run_dir = Path(a.run_dir)
    res_path = run_dir / "result.json"
    result = json.loads(res_path.read_text()) if res_path.exists() else None
    truth = sc.truth()
    (run_dir / "truth.json").write_text(json.dumps(truth, indent=2))
    error_m = None
    if result and result.get("source"):
        error_m = math.hypot(result["source"]["east_m"] - truth["source_east_m"],
                             result["source"]["north_m"] - truth["source_north_m"])
    t_first = tap.agent_msgs[0]["wall"] if tap.agent_msgs else 0.0
    control = [dict(m, wall=m["wall"] - t_first, name=CMD_NAMES.get(m.get("command")))
               for m in tap.agent_msgs if is_control(m)]
    modes = []
    for hb in pilot.heartbeats:
        if not modes or modes[-1]["mode"] != hb["mode"] or modes[-1]["armed"] != hb["armed"]:
            modes.append({"t_s": hb["t_s"], "mode": hb["mode"], "armed": hb["armed"]})
    report = {
        "run_dir": str(run_dir), "seed": sc.seed, "scenario": str(a.scenario),
        "config": str(a.config), "gas": a.gas,
        "speedup": a.speedup, "home_en": list(home_en), "agent_exit_code": rc,
        "stopped_by_runner": runner_stop is not None, "notes": notes, "wall_s": wall,
        "result": result, "truth": truth, "error_m": error_m,
        "end_reason": (result or {}).get("end_reason"), "modes": modes,
        "ever_armed": any(h["armed"] for h in pilot.heartbeats),
        "armed_at_end": bool(pilot.heartbeats and pilot.heartbeats[-1]["armed"]),
        "agent_exit_t_s": t_exit_s, "agent_connections": tap.connections,
        "agent_commands": control,
        "arm_commands": [m for m in control if m.get("command") == 400
                         and m.get("param1") == 1.0],
        "injector": _read_json(run_dir / "injector.json"),
        "statustext": [list(s) for s in pilot.statustext],
        "agent_msg_types": sorted({m["type"] for m in tap.agent_msgs}),
        "preflight": preflights or [],
        "legs": leg_speeds(control, pilot.positions, origin),
        "commanded_speed_mps": cfg.flight.speed_mps,
        "max_speed_mps": cfg.fence.max_speed_mps,
        "max_ground_speed_mps": max((math.hypot(p[4], p[5]) for p in pilot.positions),
                                    default=None),
    }
    end = _end_event(run_dir / "flight.jsonl")
    report["agent_end_t_s"] = None if end is None else end.get("t_s")
    report.update(switch_report(pilot, tap, t_first, runner_stop))
    shown = (report.get("pilot") or {}).get("agent_shown_t_s")
    if shown is not None and report["agent_end_t_s"] is not None:
        report["pilot"]["agent_reaction_s"] = report["agent_end_t_s"] - shown
    report["wind_error"] = wind_errors(run_dir / "flight.jsonl", sc)
    (run_dir / "sitl_report.json").write_text(json.dumps(report, indent=2))
    return report


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def switch_report(pilot, tap: MavlinkTap, t_first: float, runner_stop: float | None) -> dict:
    """The pilot's switch: when the agent was first shown the new mode (a HEARTBEAT relayed
    by the tap), every control message the agent sent after that (flagged if sent after the
    runner had to stop the agent: its signal action), and the modes since."""
    sw = pilot.switch
    if sw is None:
        return {"pilot": None}
    out = {"pilot": {k: v for k, v in vars(sw).items()}}
    if sw.t_trigger_s is None:
        out["pilot"]["note"] = "the trigger never fired"
        return out
    shown = next((h for h in tap.heartbeats
                  if h["t_s"] >= sw.t_trigger_s and h["custom_mode"] == sw.custom_mode), None)
    out["pilot"]["agent_shown_t_s"] = None if shown is None else shown["t_s"]
    after = [] if shown is None else [
        dict(m, wall=m["wall"] - t_first, name=CMD_NAMES.get(m.get("command")),
             after_runner_stop=runner_stop is not None and m["wall"] >= runner_stop)
        for m in tap.agent_msgs if m["wall"] > shown["wall"] and is_control(m)]
    out["commands_after_switch"] = after
    since = [] if sw.seen_index is None else [h["mode"]
                                              for h in pilot.heartbeats[sw.seen_index:]]
    out["modes_after_switch"] = sorted(set(since))
    out["mode_kept"] = bool(since) and set(since) == {sw.mode}
    return out


STEADY_S = 10.0  # s after a step of the truth's wind before a reading is judged on it


def wind_errors(log_path: Path, sc) -> dict | None:
    """The agent's wind against the truth: per wind record (the window's middle) and per
    gas reading (the wind it was paired with, at the reading's time). m/s."""
    if not log_path.exists():
        return None
    truth = WindTruth(sc.wind, sc.seed, t0_s=-sc.plume.spinup_s)
    win, rd, steady = [], [], []
    for line in log_path.read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if r.get("type") == "wind" and r.get("t_start_s") is not None:
            te, tn = truth(0.5 * (r["t_start_s"] + r["t_end_s"]))
            win.append(math.hypot(r["east_mps"] - te, r["north_mps"] - tn))
        elif r.get("type") == "reading" and r.get("wind_east_mps") is not None:
            te, tn = truth(r["t_s"])
            rd.append(math.hypot(r["wind_east_mps"] - te, r["wind_north_mps"] - tn))
            # SITL eases into a new wind over several seconds (SIM_WIND_TC), the truth
            # steps: a reading within STEADY_S of a step cannot be judged on the step
            pe, pn = truth(r["t_s"] - STEADY_S)
            steady.append(math.hypot(te - pe, tn - pn) < 1e-9)
    if not rd:
        return None
    rd_a, st_a = np.asarray(rd), np.asarray(steady, bool)
    return {"windows": len(win), "window_median_mps": float(np.median(win)) if win else None,
            "readings": len(rd), "reading_median_mps": float(np.median(rd_a)),
            "reading_p90_mps": float(np.percentile(rd_a, 90)),
            "readings_over_1mps": float(np.mean(rd_a > 1.0)),
            "steady_readings": int(st_a.sum()),
            "steady_over_1mps": float(np.mean(rd_a[st_a] > 1.0)) if st_a.any() else None}


def leg_speeds(control: list[dict], positions: list[tuple], origin: Origin,
               min_leg_m: float = 15.0) -> list[dict]:
    """Ground speed on each goto leg (DO_REPOSITION). Steady part: the samples between 25%
    and 75% of the way along the leg, legs of `min_leg_m` or more only. Speeds in m/s."""
    if not positions:
        return []
    pos = np.asarray(positions, float)  # t, lat, lon, rel_alt, vn, ve
    e, n = origin.to_local(pos[:, 1], pos[:, 2])
    speed = np.hypot(pos[:, 4], pos[:, 5])
    gotos = []
    for m in control:
        if m.get("command") != CMD_DO_REPOSITION:
            continue
        if m["type"] == "COMMAND_INT":
            lat, lon = m["x"] / 1e7, m["y"] / 1e7
        else:
            lat, lon = m["param5"], m["param6"]
        gotos.append((m["t_s"], origin.to_local(lat, lon)))
    if not gotos:
        return []
    ends = [g[0] for g in gotos[1:]] + [math.inf]
    legs = []
    for (t0, target), t1 in zip(gotos, ends, strict=True):
        sel = (pos[:, 0] >= t0) & (pos[:, 0] < t1)
        if sel.sum() < 3:
            continue
        i0 = int(np.flatnonzero(sel)[0])
        start = (float(e[i0]), float(n[i0]))
        d = np.array([target[0] - start[0], target[1] - start[1]])
        length = float(np.hypot(*d))
        leg = {"t_s": float(t0), "start_en": start, "target_en": list(target),
               "length_m": length, "steady": length >= min_leg_m}
        if length > 0:
            along = ((e[sel] - start[0]) * d[0] + (n[sel] - start[1]) * d[1]) / length
            mid = (along >= 0.25 * length) & (along <= 0.75 * length)
            leg["max_mps"] = float(speed[sel].max())
            if mid.sum() >= 3:
                leg["cruise_median_mps"] = float(np.median(speed[sel][mid]))
                leg["cruise_samples"] = int(mid.sum())
        legs.append(leg)
    return legs


# ---- command line ----------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from agent.io.args import ArgParser, doc_summary

    ap = ArgParser(prog="sim-harness ardupilot-sitl", description=doc_summary(__doc__))
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help="site config for the agent")
    ap.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="the hidden truth")
    ap.add_argument("--seed", type=int, help="override the scenario's seed")
    ap.add_argument("--gas", choices=("component", "lua"), default="component",
                    help="gas readings as NAMED_VALUE_FLOAT from a component of the vehicle "
                    "(component 158), or as text lines on SITL's SERIAL5 read by "
                    "contrib/ardupilot/gas_sensor.lua (the DataFlash log is kept as "
                    "RUN_DIR/flight.bin)")
    ap.add_argument("--pilot", help="ArduCopter mode the pilot switches to mid-mission "
                    "(e.g. LOITER, POSHOLD, ALT_HOLD, BRAKE, LAND, RTL)")
    ap.add_argument("--pilot-leg", type=int, default=2, help="switch during this leg")
    ap.add_argument("--speedup", type=float, default=5.0, help="SITL clock / wall clock")
    ap.add_argument("--home-en", type=_pair, help="take-off point E,N (local m; default: the "
                    "scenario's vehicle start)")
    ap.add_argument("--after-switch", type=float, default=30.0, help="vehicle seconds the "
                    "agent may take to stop after the pilot's switch")
    ap.add_argument("--hold", type=float, default=15.0, help="vehicle seconds watched after "
                    "the agent exited")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall seconds")
    ap.add_argument("--preflight", help="JSON list of parameter sets: before the mission, "
                    "set each from the ground station and run `agent preflight`")
    ap.add_argument("--run-dir", help="default: runs/ardupilot-<time>")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    return ap


def _pair(s: str) -> tuple[float, float]:
    try:
        e, n = (float(x) for x in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home-en {s!r}: give E,N in metres, "
                                         "e.g. 10,-20") from None
    return e, n


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.pilot is not None:
        from .ardupilot import COPTER_MODES

        a.pilot = a.pilot.upper()
        if a.pilot not in COPTER_MODES:
            print(f"error: --pilot {a.pilot}: not an ArduCopter mode; one of "
                  f"{', '.join(COPTER_MODES)}", file=sys.stderr)
            return 2
    if a.inside:
        def on_term(*_):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, on_term)
        die_with_parent()  # the test (or shell) that started this run is gone: stop too
        run_inside(a)
        return 0
    why = skip_reason()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    for what, path in (("--config", a.config), ("--scenario", a.scenario)):
        if not Path(path).is_file():
            print(f"error: {what} {path}: file not found", file=sys.stderr)
            return 2
    run_dir = Path(a.run_dir or f"runs/ardupilot-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    r = run_mission(run_dir, config=Path(a.config).resolve(),
                    scenario=Path(a.scenario).resolve(), seed=a.seed, pilot=a.pilot,
                    pilot_leg=a.pilot_leg, speedup=a.speedup, home_en=a.home_en,
                    after_switch_s=a.after_switch, hold_s=a.hold, timeout_s=a.timeout,
                    gas=a.gas)
    print(summary(r))
    print(f"report     {run_dir / 'sitl_report.json'}")
    return 0 if "error" not in r else 1


def summary(r: dict) -> str:
    if "error" in r:
        return f"error: {r['error']}\n{r.get('log', '')}"
    lines = [f"agent exit {r['agent_exit_code']}  end {r['end_reason']}  "
             f"error {r['error_m']:.1f} m" if r["error_m"] is not None else
             f"agent exit {r['agent_exit_code']}  end {r['end_reason']}  no estimate"]
    lines.append("modes      " + " -> ".join(f"{m['mode']}{'*' if m['armed'] else ''}"
                                            f"@{m['t_s']:.0f}s" for m in r["modes"]))
    steady = [g for g in r["legs"] if g["steady"] and "cruise_median_mps" in g]
    if steady:
        sp = [g["cruise_median_mps"] for g in steady]
        lines.append(f"speed      cruise {min(sp):.2f}-{max(sp):.2f} m/s on {len(sp)} legs "
                     f"(commanded {r['commanded_speed_mps']} m/s); max "
                     f"{r['max_ground_speed_mps']:.2f} m/s")
    if r.get("pilot"):
        p = r["pilot"]
        lines.append(f"pilot      {p['mode']} at {p.get('t_trigger_s')} s; agent commands "
                     f"after: {len(r.get('commands_after_switch', []))}; mode kept "
                     f"{r.get('mode_kept')}")
    lines.append(f"wall       {r['wall_s'].get('total', 0):.0f} s; notes: "
                 f"{'; '.join(r['notes']) or 'none'}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
