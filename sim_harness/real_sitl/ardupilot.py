"""ArduCopter SITL (ArduPilot's own flight code, ``../shared/sitl/ardupilot/arducopter``) as a
child process: parameters from the scenario, readiness, stop.

The binary serves MAVLink on TCP ``5760 + 10*I`` (serial0), ``+1`` (serial1) and ``+2``
(serial2) and binds 0.0.0.0, so it is only ever run inside a private network namespace
(see `sim_harness.real_sitl.run`). Wind: ``SIM_WIND_DIR`` is where the wind comes FROM, in
degrees; the scenario's `toward_deg` is where the air moves TOWARD.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Mapping
from pathlib import Path

from sim_harness.scenario import Scenario

ROOT = Path(__file__).resolve().parents[2]
# (GASLEAK_ARDUPILOT_SITL: another directory, e.g. for a checkout that is not beside shared/)
SITL_DIR = Path(os.environ.get("GASLEAK_ARDUPILOT_SITL")
                or ROOT.parent / "shared" / "sitl" / "ardupilot")
BINARY = SITL_DIR / "arducopter"
DEFAULTS = SITL_DIR / "copter.parm"

# HEARTBEAT.custom_mode of ArduCopter (ArduPilot's Copter::Mode::Number)
COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
    "AUTOROTATE": 26, "AUTO_RTL": 27,
}
COPTER_MODE_NAMES: dict[int, str] = {v: k for k, v in COPTER_MODES.items()}
# modes that take the pilot's sticks (throttle included): the pilot centres them first
RC_MODES = frozenset({"STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "DRIFT", "SPORT", "POSHOLD",
                      "FLOWHOLD", "ZIGZAG"})

EKF_ATTITUDE, EKF_VELOCITY_HORIZ, EKF_POS_HORIZ_ABS = 1, 2, 16
PREARM_CHECK_BIT = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS health


def die_with_parent() -> None:
    """Linux: SIGTERM this process when the thread that started it ends (a test run killed
    with SIGKILL leaves no SITL, agent or injector behind). Use as Popen's preexec_fn."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def missing_reason() -> str | None:
    """Why the ArduCopter SITL tier cannot run here (None if it can)."""
    if not BINARY.is_file():
        return f"ArduCopter SITL binary not found at {BINARY} (see shared/sitl/ardupilot)"
    if not os.access(BINARY, os.X_OK):
        return f"{BINARY} is not executable"
    if not DEFAULTS.is_file():
        return f"{DEFAULTS} not found"
    return None


def copter_mode_name(custom_mode: int) -> str:
    return COPTER_MODE_NAMES.get(int(custom_mode), f"MODE_{int(custom_mode)}")


def wind_params(sc: Scenario) -> dict[str, float]:
    """SIM_WIND_* matching the scenario's wind at the start (constant: for good; variable:
    the run's wind driver changes SIM_WIND_DIR at every redraw)."""
    w = sc.wind
    speed = 0.0 if w.kind == "none" else float(w.speed_mps)
    return {"SIM_WIND_SPD": speed, "SIM_WIND_DIR": (float(w.toward_deg) + 180.0) % 360.0,
            "SIM_WIND_T": 1.0,  # no height profile: the same wind at every altitude
            "SIM_WIND_TURB": 0.0}


def sitl_params(sc: Scenario, *, battery_mah: float = 10000.0, logging: bool = False,
                extra: Mapping[str, float] | None = None) -> dict[str, float]:
    """Parameters on top of copter.parm: the scenario's wind, a battery for a whole mission
    (copter.parm's 3300 mAh is ~25% after ~5 min), RC overrides that never time out (the
    pilot centres the sticks once; SITL's own RC has the throttle at 1000), and no dataflash
    logs unless asked."""
    p = {**wind_params(sc), "BATT_CAPACITY": float(battery_mah), "RC_OVERRIDE_TIME": -1.0}
    if not logging:
        p["LOG_BACKEND_TYPE"] = 0.0
    p.update(extra or {})
    return p


def ports(instance: int) -> tuple[int, int, int]:
    """TCP ports of serial0, serial1, serial2 for `-I instance`."""
    base = 5760 + 10 * instance
    return base, base + 1, base + 2


class ArduCopterSITL:
    """One ArduCopter SITL process in `workdir` (its eeprom, logs and terrain go there).

    home: (lat_deg, lon_deg, alt_amsl_m, heading_deg). speedup: SITL runs its own clock this
    many times faster than the wall clock at most (it is lockstep: a loaded machine makes it
    slower, never different). params: written to ``extra.parm`` after copter.parm."""

    def __init__(self, workdir: str | Path, home: tuple[float, float, float, float],
                 params: Mapping[str, float], *, speedup: float = 5.0, instance: int = 1,
                 model: str = "+", scripts: Mapping[str, str] | None = None) -> None:
        why = missing_reason()
        if why:
            raise FileNotFoundError(why)
        self.workdir = Path(workdir)
        self.home = home
        self.params = dict(params)
        self.speedup = float(speedup)
        self.instance = int(instance)
        self.model = model
        self.proc: subprocess.Popen | None = None
        self.serial0, self.serial1, self.serial2 = ports(self.instance)
        # Lua scripts (file name -> text) for scripts/ in the working directory; with any,
        # SERIAL5 is the scripting serial port (SERIAL5_PROTOCOL 28) on TCP `serial5`
        self.scripts = dict(scripts or {})
        self.serial5 = 5765 + 10 * self.instance

    def command(self) -> list[str]:
        lat, lon, alt, hdg = self.home
        return [str(BINARY), "--model", self.model, "--speedup", f"{self.speedup:g}",
                "--defaults", f"{DEFAULTS},{self.workdir / 'extra.parm'}",
                f"-I{self.instance}", "-w", "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{hdg:g}",
                "--serial0", "tcp:0", "--serial1", "tcp:1", "--serial2", "tcp:2",
                *(["--serial5", "tcp:5"] if self.scripts else [])]

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        params = dict(self.params)
        if self.scripts:  # read at boot from the defaults: no reboot needed
            params.update(SCR_ENABLE=1.0, SERIAL5_PROTOCOL=28.0)
            (self.workdir / "scripts").mkdir(exist_ok=True)
            for name, text in self.scripts.items():
                (self.workdir / "scripts" / name).write_text(text)
        (self.workdir / "extra.parm").write_text(
            "".join(f"{k} {v:g}\n" for k, v in params.items()))
        log = open(self.workdir / "sitl.log", "w")  # closed in stop()
        self._log = log
        self.proc = subprocess.Popen(self.command(), cwd=self.workdir, stdout=log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     preexec_fn=die_with_parent)

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def dataflash_logs(self) -> list[Path]:
        """The DataFlash logs SITL wrote (logs/*.BIN in its working directory), in order."""
        return sorted((self.workdir / "logs").glob("*.BIN"))

    def stop(self, grace_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after grace_s. Idempotent; returns the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self._log.close()
        return p.returncode
