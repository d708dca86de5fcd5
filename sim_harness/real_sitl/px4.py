"""Real PX4 SITL (v1.15 SIH quadrotor, headless) in a private network namespace.

`Px4Sitl` unpacks ../shared/sitl/px4/px4-sitl.tar.gz (once per directory), starts a
namespace holder (`unshare -n`, loopback up) and PX4 in it (`nsenter -n`) as instance N
(MAVLink system id N + 1; API link 14580+N -> 127.0.0.1:14540+N, GCS link on 18570+N),
with the SIH origin at the site's origin and `COM_RC_IN_MODE 1` (MAVLink MANUAL_CONTROL
stands in for RC). Everything else that talks to it (the agent, the ground process) runs in
the same namespace through `Px4Sitl.popen`. Nothing binds a port of the host's network.

`python -m sim_harness.real_sitl.px4 ground ...` is the ground process, run inside the
namespace: a GCS on PX4's GCS link (it gets PX4's position and HEARTBEAT there), a gas
sensor sending NAMED_VALUE_FLOAT from the project's truth plume straight to the agent's
port as component 158 (MAV_COMP_ID_PERIPHERAL) of the vehicle's system, like a companion
computer on the vehicle's network, and optionally the pilot: MANUAL_CONTROL (centred
sticks) then DO_SET_MODE to the pilot's mode once the agent has flown in OFFBOARD for a
while. Because it shares the vehicle's system id on the agent's port, MAVSDK sends it
everything it sends the vehicle, so it also records every command and setpoint the agent
sends (vehicle clock), for "nothing sent after the pilot took over", and SIH's ground-truth
velocity (HIL_STATE_QUATERNION on the display link PX4 opens for SIH, 127.0.0.1:19410+N) as
`sih_state` records, the speed really flown. It writes JSON lines.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .ardupilot import die_with_parent

ROOT = Path(__file__).resolve().parents[2]
TARBALL = Path(os.environ.get("PX4_SITL_TARBALL",
                              ROOT.parent / "shared" / "sitl" / "px4" / "px4-sitl.tar.gz"))
READY = "Ready for takeoff"
GROUND_READY = "ground process ready"
# The agent and the ground process run niced below PX4, as a companion computer's work
# never takes the autopilot's own processor: six missions side by side on two busy cores
# once starved a PX4 of its simulated sensors at take-off (its log: "BARO #0 failed:
# TIMEOUT!", "No valid data from Baro 0", then its own blind-land failsafe).
COMPANION_NICE = 10
# PX4 log lines that say the simulated vehicle itself broke, not the agent.
PX4_FAULTS = ("failed:  TIMEOUT", "No valid data from", "Flight termination active")

# PX4 custom modes (main, sub): HEARTBEAT custom_mode = main << 16 | sub << 24.
PX4_MODES = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "ACRO": (5, 0), "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_BY_CODE = {v: k for k, v in PX4_MODES.items()}


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name from HEARTBEAT custom_mode (AUTO sub-modes included)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return _BY_CODE.get((main, sub if main == 4 else 0), f"main{main}.sub{sub}")


def available() -> str | None:
    """None if PX4 SITL can run here, else why not (for pytest.skip)."""
    if not TARBALL.exists():
        return f"no PX4 SITL tarball at {TARBALL} (set PX4_SITL_TARBALL)"
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} not found (needed for a private network namespace)"
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    if probe.returncode != 0:
        return f"cannot create a network namespace: {probe.stderr.decode().strip()}"
    return None


def unpack(dest: Path) -> Path:
    """Unpack the PX4 build into dest (once); returns the px4-sitl directory."""
    out = dest / "px4-sitl"
    if not (out / "bin" / "px4").exists():
        dest.mkdir(parents=True, exist_ok=True)
        with tarfile.open(TARBALL) as tf:
            tf.extractall(dest, filter="tar")
    return out


@dataclass
class Px4Sitl:
    """One PX4 SIH vehicle in its own network namespace. Use as a context manager (stops
    everything it started on exit, also on error).

    px4_dir: unpacked px4-sitl; work_dir: fresh directory (parameters, logs); instance:
    0..9, distinct for concurrent vehicles (PX4's /tmp lock and socket names use it);
    origin/home: the SIH world origin (WGS84 deg, AMSL m); speed_factor: PX4_SIM_SPEED_FACTOR.
    """

    px4_dir: Path
    work_dir: Path
    instance: int
    origin_lat_deg: float
    origin_lon_deg: float
    home_alt_m: float = 50.0
    speed_factor: float = 1.0
    params: dict[str, float] = field(default_factory=dict)
    _holder: subprocess.Popen | None = None
    _px4: subprocess.Popen | None = None
    _children: list[subprocess.Popen] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= 9:
            raise ValueError(f"instance {self.instance}: use 0..9 (ports 14540+N)")

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def agent_port(self) -> int:
        return 14540 + self.instance

    @property
    def gcs_port(self) -> int:
        return 18570 + self.instance

    @property
    def log_path(self) -> Path:
        return self.work_dir / "px4.log"

    def __enter__(self) -> Px4Sitl:
        try:
            self.start_namespace()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start_namespace(self) -> None:
        """The namespace holder (loopback up); PX4 comes with start_px4()."""
        self._holder = subprocess.Popen(
            ["unshare", "-n", "sh", "-c", "ip link set lo up && exec sleep 1000000"],
            stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=die_with_parent)
        t_end = time.monotonic() + 10.0
        while not self._netns_ready():
            if self._holder.poll() is not None or time.monotonic() > t_end:
                raise RuntimeError("could not create the network namespace (unshare -n)")
            time.sleep(0.02)

    def start_px4(self) -> None:
        """PX4 in the namespace, at a raised priority where allowed: SIH keeps its own
        real-time clock, and a starved PX4 times its own sensors out (measured on a loaded
        2-core machine: baro/compass "no valid data" and a blind-land failsafe at take-off)."""
        self.work_dir.mkdir(parents=True, exist_ok=True)
        params = {"SIH_LOC_LAT0": round(self.origin_lat_deg * 1e7),
                  "SIH_LOC_LON0": round(self.origin_lon_deg * 1e7),
                  "SIH_LOC_H0": self.home_alt_m, "COM_RC_IN_MODE": 1,
                  **self.params}
        (self.work_dir / "px4-rc.params").write_text(
            "".join(f"param set {k} {v}\n" for k, v in params.items()))
        env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx",
                   HEADLESS="1", PATH=f"{self.work_dir}:{os.environ.get('PATH', '')}")
        if self.speed_factor != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"
        self._log = open(self.log_path, "w")
        self._px4 = self.popen(
            [str(self.px4_dir / "bin" / "px4"), "-d", "-i", str(self.instance), "-w",
             str(self.work_dir), str(self.px4_dir / "etc")],
            cwd=self.work_dir, env=env, stdout=self._log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL)
        try:
            os.setpriority(os.PRIO_PGRP, self._px4.pid, -10)
        except OSError:
            pass  # not allowed here: run at normal priority

    def _netns_ready(self) -> bool:
        assert self._holder is not None
        try:
            mine = os.readlink("/proc/self/ns/net")
            theirs = os.readlink(f"/proc/{self._holder.pid}/ns/net")
        except OSError:
            return False
        return mine != theirs

    def popen(self, cmd: list[str], nice: int = 0, **kw) -> subprocess.Popen:
        """Start a process inside the vehicle's network namespace; stopped by stop().
        `nice`: added niceness (0 to 19), below PX4's priority."""
        if self._holder is None or self._holder.poll() is not None:
            raise RuntimeError("the network namespace is not running")
        prefix = ["nice", "-n", str(nice)] if nice else []
        p = subprocess.Popen(["nsenter", "-t", str(self._holder.pid), "-n", "--", *prefix,
                              *cmd],
                             start_new_session=True, preexec_fn=die_with_parent, **kw)
        self._children.append(p)
        return p

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Until PX4 says it is ready for takeoff (EKF aligned, 15-40 s)."""
        t_end = time.monotonic() + timeout_s
        while READY not in self.log_path.read_text(errors="replace"):
            if self._px4 is None or self._px4.poll() is not None:
                raise RuntimeError(f"PX4 exited; see {self.log_path}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"PX4 not ready within {timeout_s:.0f} s; see "
                                   f"{self.log_path}")
            time.sleep(0.2)

    def stop(self) -> None:
        """Stop every process started here (newest first), then the namespace. Idempotent."""
        for p in reversed(self._children):
            stop_process(p)
        self._children.clear()
        if self._holder is not None:
            stop_process(self._holder, grace_s=1.0)
            self._holder = None
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None
        for name in (f"/tmp/px4_lock-{self.instance}", f"/tmp/px4-sock-{self.instance}"):
            try:
                os.unlink(name)
            except OSError:
                pass


def stop_process(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM to the process group, SIGKILL after grace_s; waits. Idempotent."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


# ---------------------------------------------------------------------- the ground process
def ground_main(argv: list[str]) -> int:
    """GCS + gas sensor (+ pilot) for one PX4 SITL instance; see the module docstring."""
    ap = argparse.ArgumentParser(prog="sim_harness.real_sitl.px4 ground")
    ap.add_argument("--instance", type=int, required=True)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--out", required=True, help="JSON lines written here")
    ap.add_argument("--pilot-mode", choices=sorted(PX4_MODES), help="the pilot's switch")
    ap.add_argument("--pilot-after-s", type=float, default=20.0,
                    help="vehicle seconds in OFFBOARD before the pilot switches")
    a = ap.parse_args(argv)

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from agent.io.config import load_config
    from agent.io.geo import Origin
    from sim_harness.scenario import TruthEnvironment, load_scenario

    sc = load_scenario(a.scenario)
    if a.seed is not None:
        sc = sc.replace(seed=a.seed)
    cfg = load_config(a.config)
    origin = Origin.of(cfg.site.origin)
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    env.concentration(0.0, [0.0], [0.0])  # spin the plume up before the clock matters
    print(GROUND_READY, flush=True)
    sysid = a.instance + 1
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + a.instance}",
                                     source_system=255, source_component=190, dialect="common")
    sensor = mavutil.mavlink_connection(f"udpout:127.0.0.1:{14540 + a.instance}",
                                        source_system=sysid, source_component=158,
                                        dialect="common")
    # SIH's own state (HIL_STATE_QUATERNION, 25 Hz, from its ground truth, not the EKF) on
    # the display link PX4 starts for SIH: the speed the vehicle really flew
    sih = mavutil.mavlink_connection(f"udpin:127.0.0.1:{19410 + a.instance}",
                                     source_system=255, source_component=191,
                                     dialect="common")
    out = open(a.out, "w")

    def rec(kind: str, **kw) -> None:
        out.write(json.dumps({"kind": kind, "t_s": t_boot, "wall": time.time(), **kw}) + "\n")
        out.flush()

    stop = False

    def on_term(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    t_boot: float | None = None
    pos: tuple[float, float, float] | None = None  # east, north, up (m)
    mode, t_offboard = None, None
    next_gas, next_hb, manual_from, switched = None, 0.0, None, False
    period = 1.0 / sc.sensor.rate_hz
    while not stop:
        now = time.monotonic()
        if now >= next_hb:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                   mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        got = False
        while (m := gcs.recv_match(blocking=False)) is not None:
            got = True
            typ = m.get_type()
            if typ == "STATUSTEXT":  # what a GCS shows, PX4's own and forwarded ones (agent)
                rec("statustext", severity=int(m.severity), text=m.text,
                    src_system=m.get_srcSystem(), src_component=m.get_srcComponent())
                continue
            if m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
                continue
            if typ == "GLOBAL_POSITION_INT":
                t_boot = m.time_boot_ms / 1000.0
                e, n = origin.to_local(m.lat / 1e7, m.lon / 1e7)
                pos = (float(e), float(n), m.relative_alt / 1000.0)
                rec("position", east_m=pos[0], north_m=pos[1], up_m=pos[2],
                    v_east_mps=m.vy / 100.0, v_north_mps=m.vx / 100.0)
            elif typ == "HEARTBEAT":
                name = px4_mode_name(m.custom_mode)
                armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if name != mode:
                    rec("mode", mode=name, armed=armed)
                    mode = name
                    if name == "OFFBOARD" and t_offboard is None:
                        t_offboard = t_boot
            elif typ == "LOCAL_POSITION_NED":
                rec("local", north_m=m.x, east_m=m.y, v_north_mps=m.vx, v_east_mps=m.vy)
            elif typ == "COMMAND_ACK":
                rec("ack", command=m.command, result=m.result)
        while (m := sih.recv_match(blocking=False)) is not None:
            got = True
            if m.get_type() == "HIL_STATE_QUATERNION":
                rec("sih_state", v_east_mps=m.vy / 100.0, v_north_mps=m.vx / 100.0,
                    sih_t_s=m.time_usec / 1e6)
        while (m := sensor.recv_match(blocking=False)) is not None:
            got = True
            typ = m.get_type()
            if typ == "SET_POSITION_TARGET_LOCAL_NED":  # the carrot, PX4's local NED
                rec("agent_sent", type=typ, command=None, north_m=m.x, east_m=m.y,
                    v_north_mps=m.vx, v_east_mps=m.vy)
            elif typ == "PARAM_SET":  # which parameter (MAVSDK's take-off sets MIS_TAKEOFF_ALT)
                rec("agent_sent", type=typ, command=None, param_id=m.param_id,
                    value=float(m.param_value))
            elif typ not in ("HEARTBEAT", "BAD_DATA"):
                rec("agent_sent", type=typ, command=getattr(m, "command", None))
        if t_boot is not None and pos is not None:
            if next_gas is None:
                next_gas = t_boot
            if t_boot >= next_gas:
                next_gas += period * max(1, math.floor((t_boot - next_gas) / period) + 1)
                value = float(env.gas(t_boot, pos[0], pos[1]))
                sensor.mav.named_value_float_send(int(t_boot * 1000), cfg.sensor.name.encode(),
                                                  value)
            pilot_due = (a.pilot_mode and t_offboard is not None and not switched
                         and t_boot - t_offboard >= a.pilot_after_s)
            if pilot_due and manual_from is None:
                manual_from = t_boot
            if manual_from is not None:  # centred sticks, mid throttle: RC present
                gcs.mav.manual_control_send(sysid, 0, 0, 500, 0, 0)
            if pilot_due and t_boot - manual_from >= 1.0:
                main_mode, sub = PX4_MODES[a.pilot_mode]
                # recorded before it is sent: its wall time precedes anything it causes
                rec("pilot_switch", mode=a.pilot_mode, at_east_m=pos[0], at_north_m=pos[1])
                gcs.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                          1, main_mode, sub, 0, 0, 0, 0)
                switched = True
        if not got:
            time.sleep(0.01)
    rec("end", mode=mode)
    out.close()
    return 0


def _wait_for_line(proc: subprocess.Popen, log: Path, line: str, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while line not in log.read_text(errors="replace"):
        if proc.poll() is not None:
            raise RuntimeError(f"process exited ({proc.returncode}); see {log}")
        if time.monotonic() > t_end:
            raise RuntimeError(f"no {line!r} within {timeout_s:.0f} s; see {log}")
        time.sleep(0.1)


def _text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def read_ground(path: Path) -> list[dict]:
    """The ground process's JSON lines."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run_mission(px4_dir: Path, run_dir: Path, instance: int, scenario: str, config: str, *,
                seed: int | None = None, pilot_mode: str | None = None,
                pilot_after_s: float = 20.0, speed_factor: float = 1.0,
                timeout_s: float = 900.0, after_s: float = 5.0,
                takeoff_gate: threading.Semaphore | None = None,
                preflight: list[dict[str, float]] | None = None) -> dict:
    """One `agent fly` mission on PX4 SITL instance `instance`, gas from the scenario's
    truth plume; returns result.json (or {}) plus `agent_exit_code`, `ground` (the ground
    process's records), `truth`, `error_m`, `wall_s` and `run_dir` (the agent's run is in
    run_dir/agent). Everything is stopped on return.
    `after_s`: wall seconds the ground process keeps recording after the agent exits.
    `takeoff_gate`: shared by missions run side by side, so that one at a time starts its
    agent (imports, numba warm-up) and takes off, until its vehicle is in OFFBOARD: with
    six at once on a loaded 2-core machine a starved PX4 lost its sensors at take-off.
    `preflight`: before the agent flies, for each dict those parameters are set
    (`sim_harness.real_sitl.params` on the agent's port) and `agent preflight` runs there;
    exit codes and outputs in the result's `preflight`."""
    from agent.io.config import load_config
    from sim_harness.scenario import load_scenario

    cfg = load_config(config)
    sc = load_scenario(scenario)
    if seed is not None:
        sc = sc.replace(seed=seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    child_env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    with Px4Sitl(px4_dir, run_dir / "px4", instance, cfg.site.origin.lat,
                 cfg.site.origin.lon, speed_factor=speed_factor) as sitl:
        ground = [sys.executable, "-m", "sim_harness.real_sitl.px4", "ground", "--instance",
                  str(instance), "--scenario", scenario, "--config", config, "--out",
                  str(run_dir / "ground.jsonl"), "--pilot-after-s", str(pilot_after_s)]
        ground += ["--seed", str(seed)] if seed is not None else []
        ground += ["--pilot-mode", pilot_mode] if pilot_mode else []
        glog = open(run_dir / "ground.log", "w")
        gproc = sitl.popen(ground, nice=COMPANION_NICE, env=child_env, stdout=glog,
                           stderr=subprocess.STDOUT, cwd=ROOT)
        _wait_for_line(gproc, run_dir / "ground.log", GROUND_READY, 300.0)
        sitl.start_px4()
        sitl.wait_ready()
        checks = [_preflight(sitl, config, params, child_env, run_dir / f"preflight{i}.txt")
                  for i, params in enumerate(preflight or [])]
        if takeoff_gate is not None:
            takeoff_gate.acquire()
        try:
            agent = sitl.popen([sys.executable, "-m", "agent.cli", "fly", "--url",
                                f"udpin://127.0.0.1:{sitl.agent_port}", "--run-dir",
                                str(run_dir / "agent"), "--config", config, "--quiet"],
                               nice=COMPANION_NICE, env=child_env,
                               stdout=open(run_dir / "agent.log", "w"),
                               stderr=subprocess.STDOUT, cwd=ROOT)
            t_gate = time.monotonic() + 180.0
            while (takeoff_gate is not None and agent.poll() is None
                   and time.monotonic() < t_gate
                   and '"mode": "OFFBOARD"' not in _text(run_dir / "ground.jsonl")):
                time.sleep(0.5)
        finally:
            if takeoff_gate is not None:
                takeoff_gate.release()
        try:
            rc = agent.wait(max(1.0, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            rc = -1
        time.sleep(after_s)  # the vehicle's mode after the agent left, for "mode kept"
        stop_process(gproc)
        glog.close()
    res_path = run_dir / "agent" / "result.json"
    result = json.loads(res_path.read_text()) if res_path.exists() else {}
    truth = sc.truth()
    result.update(agent_exit_code=rc, ground=read_ground(run_dir / "ground.jsonl"),
                  truth=truth, wall_s=time.monotonic() - t0, run_dir=str(run_dir),
                  preflight=checks)
    src = result.get("source") or result.get("most_likely_if_leak")
    if src:
        result["error_m"] = math.hypot(src["east_m"] - truth["source_east_m"],
                                       src["north_m"] - truth["source_north_m"])
    result["px4_faults"] = sorted({line.strip() for line in
                                   _text(run_dir / "px4" / "px4.log").splitlines()
                                   if any(f in line for f in PX4_FAULTS)})
    result["in95"] = truth_in_region(run_dir / "agent" / "posterior.npz",
                                     truth["source_east_m"], truth["source_north_m"])
    return result


def _preflight(sitl: Px4Sitl, config: str, params: dict[str, float], env: dict,
               out: Path) -> dict:
    """Set `params` on the agent's port (the crew's ground station would), then `agent
    preflight` there: its exit code and output."""
    url = f"udpin://127.0.0.1:{sitl.agent_port}"
    t0 = time.monotonic()
    set_rc = None
    if params:
        setter = sitl.popen([sys.executable, "-m", "sim_harness.real_sitl.params", "--url", url,
                             *(f"{k}={v}" for k, v in params.items())], env=env, cwd=ROOT,
                            stdout=open(out.with_suffix(".set.txt"), "w"),
                            stderr=subprocess.STDOUT)
        set_rc = setter.wait(120)
    with open(out, "w") as f:
        proc = sitl.popen([sys.executable, "-m", "agent.cli", "preflight", "--url", url,
                           "--config", config, "--listen", "10"], nice=COMPANION_NICE,
                          env=env, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        rc = proc.wait(300)
    return {"set": params, "set_exit": set_rc, "exit": rc, "stdout": _text(out),
            "wall_s": time.monotonic() - t0}


def truth_in_region(path: Path, east_m: float, north_m: float, level: float = 0.95
                    ) -> bool | None:
    """Is the cell holding (east_m, north_m) (local m) inside the final posterior's `level`
    credible region? None without a posterior."""
    if not path.exists():
        return None
    import numpy as np

    from agent.science.ogs import credible_mask

    with np.load(path) as z:
        post, east, north = z["posterior"], z["east"], z["north"]
    ie, jn = int(np.abs(east - east_m).argmin()), int(np.abs(north - north_m).argmin())
    return bool(credible_mask(post, level)[jn, ie])


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "ground":
        return ground_main(argv[1:])
    ap = argparse.ArgumentParser(prog="sim_harness.real_sitl.px4",
                                 description="one agent mission on real PX4 SITL")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--pilot-mode", choices=sorted(PX4_MODES))
    ap.add_argument("--pilot-after-s", type=float, default=20.0)
    ap.add_argument("--speed-factor", type=float, default=1.0)
    a = ap.parse_args(argv)
    why = available()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    run_dir = Path(a.run_dir)
    px4_dir = unpack(run_dir / "dist")
    r = run_mission(px4_dir, run_dir, a.instance, a.scenario, a.config, seed=a.seed,
                    pilot_mode=a.pilot_mode, pilot_after_s=a.pilot_after_s,
                    speed_factor=a.speed_factor)
    ground = r.pop("ground")
    r["modes"] = [g["mode"] for g in ground if g["kind"] == "mode"]
    print(json.dumps({k: r.get(k) for k in ("agent_exit_code", "end_reason", "status",
                                             "error_m", "in95", "credible_area_m2",
                                             "iterations", "wall_s", "modes", "final_mode",
                                             "wind_calibration")},
                     indent=1))
    return 0 if r["agent_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
