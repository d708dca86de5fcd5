"""Software in the loop: the scripted MAVLink vehicle with a hidden leak, and `agent fly`.

`sim-harness sitl --scenario S.yaml --config site.yaml` starts the vehicle (its own
process, a free UDP port on 127.0.0.1), runs `agent fly` against it headless, stops both,
writes the truth into the run directory only at the end, and prints the estimate, the
truth and the error. Exit code: the agent's (0 on a completed mission), 2 on bad input.
`--seed N` redraws the wind, turbulence, noise and the leak's position (uniform 10 m
inside the site) from N; `--keep-source` keeps the scenario's leak position.

`sim-harness vehicle --scenario S.yaml --config site.yaml --port P` is the vehicle
process alone (for pointing your own `agent fly` or a ground station at it).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from agent.io.args import ArgParser, UsageError, check_in_file
from agent.io.config import ConfigError, load_config

from .scenario import Scenario, SourceCfg, TruthEnvironment, load_scenario

READY = "scripted vehicle ready"


def wait_ready(proc: subprocess.Popen, log_path: Path, timeout_s: float = 180.0) -> None:
    """Wait until the vehicle process has spun its truth plume up and is sending (it prints
    READY), so that the agent's connect timeout does not include the vehicle's start-up."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if READY in log_path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"vehicle process exited ({proc.returncode}); see {log_path}")
        time.sleep(0.05)
    raise RuntimeError(f"vehicle not ready within {timeout_s:.0f} s; see {log_path}")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def vehicle_config(sc: Scenario, cfg, port: int):
    from .vehicle import Fault, VehicleConfig
    from .vehicle.battery import BatterySpec

    faults = [Fault(**f) for f in sc.faults]
    return VehicleConfig(port=port, flavour=sc.vehicle.flavour, speedup=sc.vehicle.speedup,
                         origin_lat_deg=cfg.site.origin.lat, origin_lon_deg=cfg.site.origin.lon,
                         start_east_m=sc.vehicle.east_m, start_north_m=sc.vehicle.north_m,
                         home_alt_amsl_m=sc.vehicle.home_alt_amsl_m, gas_name=cfg.sensor.name,
                         gas_rate_hz=sc.sensor.rate_hz, gas_rise_s=sc.sensor.response_rise_s,
                         gas_decay_s=sc.sensor.response_decay_s,
                         gas_lag_rate_hz=sc.sensor.response_rate_hz, seed=sc.seed, faults=faults,
                         battery=BatterySpec(capacity_mah=sc.vehicle.battery_mah))


def run_vehicle(args) -> int:
    from .vehicle import ScriptedVehicle

    sc = _scenario(args)
    cfg = load_config(args.config)
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    env.concentration(0.0, [0.0], [0.0])  # spin the truth plume up before the clock starts
    vehicle = ScriptedVehicle(vehicle_config(sc, cfg, args.port), env)
    def on_term(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        vehicle.start()
        print(f"{READY} on 127.0.0.1:{args.port}", flush=True)
        vehicle.run_forever()
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.stop()
        if args.state_out:
            write_vehicle_state(vehicle, args.state_out)
    return 0


def write_vehicle_state(vehicle, path) -> None:
    """The vehicle's final truth (site frame), its command log and the STATUSTEXT it
    received, for tests: written by the vehicle process when it stops, never read by the
    agent."""
    import dataclasses

    state = dataclasses.asdict(vehicle.truth_state())
    state["commands"] = [{"t_s": t, "command": d, "result": r}
                         for t, d, r in vehicle.command_log]
    state["statustext"] = [{"t_s": t, "severity": sev, "text": text, "sysid": sy, "compid": co}
                           for t, sev, text, sy, co in vehicle.statustext_log]
    Path(path).write_text(json.dumps(state, indent=2))


def with_seeded_source(sc: Scenario, east_range, north_range, inset_m: float = 10.0) -> Scenario:
    """The scenario with its leak moved to a position drawn from its seed: uniform over the
    site (local m) inset by `inset_m`, release rate kept."""
    rng = np.random.default_rng(sc.seed + 2_000_003)
    (e0, e1), (n0, n1) = east_range, north_range
    ie, jn = min(inset_m, (e1 - e0) / 4), min(inset_m, (n1 - n0) / 4)
    return sc.replace(source=SourceCfg(east_m=float(rng.uniform(e0 + ie, e1 - ie)),
                                       north_m=float(rng.uniform(n0 + jn, n1 - jn)),
                                       release_rate=sc.source.release_rate))


def _scenario(args) -> Scenario:
    sc = load_scenario(args.scenario)
    if getattr(args, "seed", None) is not None:
        sc = sc.replace(seed=args.seed)
    if getattr(args, "seeded_source", False):
        cfg = load_config(args.config)
        sc = with_seeded_source(sc, cfg.east_range, cfg.north_range)
    return sc


def _stop(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def vehicle_command(scenario: str, config: str, port: int, run_dir: str | Path,
                    seed: int | None = None, seeded: bool = False) -> list[str]:
    return [sys.executable, "-m", "sim_harness.sitl", "vehicle", "--scenario", scenario,
            "--config", config, "--port", str(port), "--state-out",
            str(Path(run_dir) / "vehicle_state.json")] + (
                ["--seed", str(seed)] if seed is not None else []) + (
                ["--seeded-source"] if seeded else [])


def agent_command(config: str | None, port: int, run_dir: str | Path, *, quiet: bool = True,
                  resume: bool = False, live: str | None = None) -> list[str]:
    """`agent fly` against the vehicle on `port`; `resume` continues the run in run_dir;
    `live` ([HOST:]PORT) serves the live map."""
    cmd = [sys.executable, "-m", "agent.cli", "fly", "--url", f"udpin://127.0.0.1:{port}"]
    cmd += ["--resume", str(run_dir)] if resume else ["--run-dir", str(run_dir)]
    cmd += ["--config", config] if config else []
    cmd += ["--live", live] if live is not None else []
    return cmd + (["--quiet"] if quiet else [])


def child_env() -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1")


def stop_process(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL after grace_s; waits. Idempotent."""
    _stop(proc, grace_s)


def run_sitl(scenario: str, config: str, run_dir: str | Path, *, seed: int | None = None,
             timeout_s: float = 900.0, quiet: bool = False, seeded_source: bool = False,
             live: str | None = None) -> dict:
    """Run one SITL mission; return result.json plus truth and error. Stops everything.
    `seeded_source`: the leak's position drawn from the seed (`with_seeded_source`);
    `live` ([HOST:]PORT): the agent serves the live map there (its address on stderr)."""
    sc = load_scenario(scenario)
    if seed is not None:
        sc = sc.replace(seed=seed)
    cfg = load_config(config)  # a bad config fails here, before any process starts
    if seeded_source:
        sc = with_seeded_source(sc, cfg.east_range, cfg.north_range)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    env = child_env()
    vcmd = vehicle_command(scenario, config, port, run_dir, seed, seeded_source)
    acmd = agent_command(config, port, run_dir, quiet=quiet, live=live)
    out = None if not quiet else subprocess.DEVNULL
    with open(run_dir / "vehicle.log", "w") as vlog:
        vehicle = subprocess.Popen(vcmd, stdout=vlog, stderr=subprocess.STDOUT, env=env)
        agent = None
        try:
            wait_ready(vehicle, run_dir / "vehicle.log")
            # with --live its stderr says where the map is (and its token)
            agent = subprocess.Popen(acmd, env=env, stdout=out,
                                     stderr=None if live is not None else out)
            rc = agent.wait(timeout_s)
        except subprocess.TimeoutExpired:
            rc = -1
        finally:
            if agent is not None:
                _stop(agent)
            _stop(vehicle)
    return collect_result(sc, run_dir, rc, port)


def collect_result(sc: Scenario, run_dir: Path, rc: int, port: int) -> dict:
    """result.json plus the agent's exit code, the port, the truth (written now, after the
    agent stopped), the vehicle's final state and the localization error."""
    truth = sc.truth()
    (run_dir / "truth.json").write_text(json.dumps(truth, indent=2))
    res_path = run_dir / "result.json"
    result = json.loads(res_path.read_text()) if res_path.exists() else {"source": None}
    result["agent_exit_code"] = rc
    result["port"] = port
    result["truth"] = truth
    vs = run_dir / "vehicle_state.json"
    result["vehicle_state"] = json.loads(vs.read_text()) if vs.exists() else None
    if result.get("source"):
        result["error_m"] = math.hypot(result["source"]["east_m"] - truth["source_east_m"],
                                       result["source"]["north_m"] - truth["source_north_m"])
    return result


def _check_inputs(scenario: str, config: str) -> None:
    """Scenario and config readable and valid, before any process starts (UsageError)."""
    check_in_file(scenario, "--scenario", "a scenario YAML (e.g. configs/scenario_default.yaml)")
    check_in_file(config, "--config", "a site config (e.g. configs/site_default.yaml)")
    try:
        load_scenario(scenario)
    except (ValueError, yaml.YAMLError) as exc:
        raise UsageError(" ".join(f"--scenario {exc}".split())) from None
    from agent.budget import check_budget

    check_budget(load_config(config))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    except UsageError as exc:
        print(f"sim-harness sitl: error: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"sim-harness sitl: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # the vehicle process did not come up: say why, no traceback
        print(f"sim-harness sitl: {exc}", file=sys.stderr)
        return 1


def _main(argv: list[str]) -> int:
    if argv and argv[0] == "vehicle":
        ap = ArgParser(prog="sim-harness vehicle", description="the scripted MAVLink vehicle "
                       "of a scenario alone, on 127.0.0.1:PORT (UDP), until SIGTERM/Ctrl-C")
        ap.add_argument("--scenario", required=True, help="scenario YAML (the hidden truth)")
        ap.add_argument("--config", required=True, help="site config (origin, sensor name)")
        ap.add_argument("--port", type=int, required=True, help="UDP port the agent listens "
                        "on (agent fly --url udpin://127.0.0.1:PORT)")
        ap.add_argument("--seed", type=int, help="override the scenario's seed")
        ap.add_argument("--seeded-source", action="store_true",
                        help="draw the leak's position from the seed")
        ap.add_argument("--state-out", help="write the final truth state here on exit")
        args = ap.parse_args(argv[1:])
        _check_inputs(args.scenario, args.config)
        return run_vehicle(args)
    ap = ArgParser(prog="sim-harness sitl", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="configs/scenario_default.yaml",
                    help="scenario YAML: the hidden leak, wind, sensor, vehicle (default: "
                    "%(default)s)")
    ap.add_argument("--config", default="configs/site_default.yaml",
                    help="site config the agent flies with (default: %(default)s)")
    ap.add_argument("--run-dir", help="where the run goes (default: runs/sitl-<time>)")
    ap.add_argument("--seed", type=int, help="override the scenario's seed: wind, turbulence, "
                    "noise and the leak's position")
    ap.add_argument("--keep-source", action="store_true",
                    help="with --seed: keep the scenario's leak position")
    ap.add_argument("--timeout", type=float, default=900.0,
                    help="give up after this many wall seconds (default: %(default)s)")
    ap.add_argument("--quiet", action="store_true", help="no live agent display")
    ap.add_argument("--live", metavar="[HOST:]PORT", help="the agent serves the live map "
                    "(read-only web page) on 127.0.0.1:PORT or HOST:PORT (a token is printed "
                    "for any address but loopback)")
    args = ap.parse_args(argv)
    _check_inputs(args.scenario, args.config)
    if args.live is not None:
        from agent.io.live import parse_address

        try:
            parse_address(args.live)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    run_dir = args.run_dir or f"runs/sitl-{time.strftime('%Y%m%d-%H%M%S')}"
    t0 = time.monotonic()
    r = run_sitl(args.scenario, args.config, run_dir, seed=args.seed, timeout_s=args.timeout,
                 quiet=args.quiet, seeded_source=args.seed is not None and not args.keep_source,
                 live=args.live)
    wall = time.monotonic() - t0
    t = r["truth"]
    print("\n== SITL result ==")
    if r.get("source"):
        s = r["source"]
        print(f"estimate   east {s['east_m']:.1f} m, north {s['north_m']:.1f} m "
              f"(lat {s['lat']:.6f}, lon {s['lon']:.6f}); 95% area "
              f"{r['credible_area_m2']['95']:.0f} m^2; release {r['release_rate']:.3g}")
    else:
        print("estimate   none")
    print(f"truth      east {t['source_east_m']:.1f} m, north {t['source_north_m']:.1f} m; "
          f"release {t['release_rate']:.3g}")
    if "error_m" in r:
        print(f"error      {r['error_m']:.1f} m")
    print(f"iterations {r.get('iterations')}  end {r.get('end_reason')}  flown "
          f"{r.get('distance_flown_m', 0):.0f} m in {r.get('flight_time_s', 0):.0f} s "
          f"(vehicle clock); {wall:.0f} s wall")
    print(f"run dir    {run_dir}")
    return int(r["agent_exit_code"] != 0)


if __name__ == "__main__":
    sys.exit(main())
