"""`agent` command line: localize, fly, plan, calibrate-wind, config.

Exit codes: 0 done; 1 mission ended without a usable estimate or on a fault; 2 bad input
(config, measurement file, arguments) — the message names the file, line, key or column.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from agent.io.config import Config, ConfigError, config_from_dict, describe, fence_box, load_config


def _load_cfg(path: str | None) -> Config:
    return load_config(path) if path else config_from_dict({})


def _summary(result: dict, cfg: Config, report=None) -> str:
    s = result["source"]
    a = result["credible_area_m2"]
    lines = [
        f"leak estimate   east {s['east_m']:.1f} m, north {s['north_m']:.1f} m "
        f"(lat {s['lat']:.6f}, lon {s['lon']:.6f})",
        f"credible area   50%: {a['50']:.0f} m^2   95%: {a['95']:.0f} m^2"
        f"  (~ +-{math.sqrt(a['95'] / math.pi):.1f} m)",
        f"release rate    {result['release_rate']:.3g} {result['release_rate_units']}",
        f"ambient         {result['ambient']:.1f} {cfg.sensor.units}   "
        f"readings used: {result['n_readings']}",
    ]
    if report is not None:
        lines.append(f"rows read {report.rows_read}, used {report.rows_used}, skipped "
                     f"{len(report.skipped)}")
        for line, why in report.skipped[:5]:
            lines.append(f"  skipped line {line}: {why}")
        if len(report.skipped) > 5:
            lines.append(f"  ... and {len(report.skipped) - 5} more")
    return "\n".join(lines)


def cmd_localize(args) -> int:
    from agent.io.flightlog import measurements_from_log, read_flightlog
    from agent.io.geo import Origin
    from agent.io.measurements import InputError, read_measurements_csv
    from agent.localize import localize, write_outputs
    from agent.search import wind_from_log

    cfg = _load_cfg(args.config)
    path = Path(args.measurements)
    report, wind = None, None
    if path.suffix in (".jsonl", ".json"):
        if not path.exists():
            raise InputError(path, "file not found")
        records, torn = read_flightlog(path)
        if args.config is None:
            cfgs = [r for r in records if r.get("type") == "config"]
            if cfgs:
                cfg = config_from_dict(cfgs[0]["config"])
        meas = measurements_from_log(records)
        if len(meas) == 0:
            raise InputError(path, "no 'reading' records in the flight log")
        wind = wind_from_log(records)
        if torn:
            print(f"note: {torn} torn/corrupt line(s) in {path} skipped", file=sys.stderr)
    else:
        meas, report = read_measurements_csv(path, Origin(cfg.site.origin.lat,
                                                          cfg.site.origin.lon),
                                             cfg.east_range, cfg.north_range)
    t0 = time.perf_counter()
    post, wind = localize(meas, cfg, wind=wind)
    elapsed = time.perf_counter() - t0
    result = write_outputs(args.out, post, wind, cfg, meas, title=f"localize {path.name}",
                           compute_s=elapsed, input=str(path))
    print(_summary(result, cfg, report))
    print(f"wrote {Path(args.out) / 'result.json'}, map.png ({elapsed:.2f} s)")
    return 0


def _fly_config(args) -> Config:
    """--config, or with --resume and no --config the config recorded in the run's log."""
    if args.config:
        return load_config(args.config)
    if not args.resume:
        raise ConfigError("agent fly: --config is required (or --resume RUN_DIR)")
    from agent.io.flightlog import read_flightlog

    log_path = Path(args.resume) / "flight.jsonl"
    if not log_path.exists():
        raise ConfigError(f"{log_path}: not found; --resume needs the run directory of a "
                          "mission")
    cfgs = [r for r in read_flightlog(log_path)[0] if r.get("type") == "config"]
    if not cfgs:
        raise ConfigError(f"{log_path}: no config record; give --config")
    return config_from_dict(cfgs[0]["config"])


_URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


def _url_problem(url: str) -> str | None:
    """Why MAVSDK 4 could not open `url`, or None."""
    if not url.strip():
        return "empty; give e.g. udpin://127.0.0.1:14540 (PX4 SITL) or tcpout://127.0.0.1:5760"
    if url.startswith("udp://"):
        return "udp:// does not connect in MAVSDK 4; use udpin://HOST:PORT to listen"
    if not url.startswith(_URL_SCHEMES):
        return f"unknown scheme; use one of {', '.join(_URL_SCHEMES)}"
    rest = url.split("://", 1)[1]
    if url.startswith("serial://"):
        return None if rest.startswith("/") else "give the device path, serial:///dev/ttyACM0:921600"
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        return "expected HOST:PORT after the scheme, e.g. udpin://127.0.0.1:14540"
    return None


def _ended(log_path: Path) -> str | None:
    """How the mission in `log_path` ended ("end reason X"), or None if it did not."""
    from agent.io.flightlog import read_flightlog

    if not log_path.exists():
        return None
    records, _ = read_flightlog(log_path)
    ends = [r for r in records if r.get("type") == "result"
            or (r.get("type") == "event" and r.get("kind") == "end")]
    if not ends:
        return None
    last = ends[-1]
    reason = last.get("reason") or (last.get("result") or {}).get("end_reason")
    return f"end reason {reason}"


def cmd_fly(args) -> int:
    import signal

    from agent.io.display import TerminalDisplay
    from agent.io.signals import StopOnSignal
    from agent.mission import Mission
    from agent.vehicle.mavsdk_link import MavsdkLink

    cfg = _fly_config(args)  # an unsafe config is refused here, before any connection
    url = cfg.link.url if args.url is None else args.url
    problem = _url_problem(url)
    if problem is not None:
        print(f"agent fly: --url / link.url {url!r}: {problem}", file=sys.stderr)
        return 2
    if args.resume:
        run_dir = Path(args.resume)
        ended = _ended(run_dir / "flight.jsonl")
        if ended is not None:
            print(f"agent fly: --resume {run_dir}: that mission already ended ({ended}); a "
                  "finished mission is not resumed and its result is kept; start a new one "
                  "with --run-dir", file=sys.stderr)
            return 2
    else:
        run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    link = MavsdkLink(url, cfg.sensor.name)
    display = TerminalDisplay(enabled=not args.quiet)
    mission = Mission(cfg, link, run_dir, display=display, resume=bool(args.resume))
    if not args.quiet:  # Mission.run warms the JIT first: seconds, once per install
        print("loading the numerical kernels (the first run after install compiles them)",
              file=sys.stderr)
    on_signal = StopOnSignal(mission.request_stop, cfg.flight.signal_action,
                             run_dir / "flight.jsonl")

    async def go():
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig.name)
        try:
            return await mission.run()
        finally:
            await link.close()

    result = asyncio.run(go())
    display.close()
    print(json.dumps({k: result.get(k) for k in ("source", "credible_area_m2", "release_rate",
                                                  "iterations", "end_reason", "converged")},
                     indent=2))
    print(f"run directory: {run_dir}")
    reason = result.get("end_reason")
    if reason not in ("converged", "max_iterations", "flight_time", "signal"):
        print(f"agent fly: mission ended: {reason}: {result.get('end_message')}",
              file=sys.stderr)
    if reason in ("preflight", "resume_refused"):
        return 2
    if result.get("end_reason") == "signal":
        sent = result.get("end_action") or "nothing (the link was down)"
        name = on_signal.got[0] if on_signal.got else "a signal"
        print(f"agent fly: stopped by {name}; sent {sent}; flight log flushed to "
              f"{run_dir / 'flight.jsonl'}", file=sys.stderr)
        return on_signal.exit_code
    return 0 if result.get("source") is not None and result.get("end_reason") in (
        "converged", "max_iterations", "flight_time") else 1


def cmd_plan(args) -> int:
    cfg = _load_cfg(args.config)
    f = cfg.flight
    fe, fn = fence_box(cfg)
    wps = [tuple(map(float, w)) for w in f.start_waypoints]
    print(f"site east {cfg.east_range} north {cfg.north_range} m; geofence east {fe} north "
          f"{fn} m; altitude {f.altitude_m} m in [{cfg.fence.min_alt_m}, "
          f"{cfg.fence.max_alt_m}] m")
    total, prev, ok = 0.0, None, True
    print(" #    east_m   north_m   leg_m   check")
    for i, (e, n) in enumerate(wps):
        leg = 0.0 if prev is None else math.hypot(e - prev[0], n - prev[1])
        notes = []
        if not (fe[0] <= e <= fe[1] and fn[0] <= n <= fn[1]):
            notes.append("OUTSIDE FENCE")
        ok &= not notes
        if leg > f.max_leg_m:
            notes.append(f"longer than flight.max_leg_m: the agent flies {f.max_leg_m:.0f} m "
                         "of it")
        print(f"{i + 1:2d} {e:9.1f} {n:9.1f} {leg:7.1f}   {'; '.join(notes) or 'ok'}")
        total += leg
        prev = (e, n)
    n_hovers = len(wps) + f.max_iterations
    t_est = total / f.speed_mps + len(wps) * f.hover_s
    t_max = t_est + f.max_iterations * (f.max_leg_m / f.speed_mps + f.hover_s)
    print(f"start pattern: {total:.0f} m, ~{t_est:.0f} s; worst case with "
          f"{f.max_iterations} more hovers ({n_hovers} in all): ~{t_max:.0f} s "
          f"(budget {f.max_flight_s:.0f} s)")
    use = f.battery_use_per_min / 60.0
    print(f"battery: ~{t_est * use:.0%} for the start pattern, ~{t_max * use:.0%} worst case "
          f"(at {f.battery_use_per_min:.0%}/min; the mission ends at {f.min_battery:.0%} left)")
    if t_max > f.max_flight_s:
        print("note: the worst case exceeds flight.max_flight_s; the mission would end on the "
              "time budget")
    if t_max * use > 1.0 - f.min_battery:
        print("note: the worst case would reach flight.min_battery; the mission would end on "
              "the battery reserve")
    if args.log:
        _plan_from_log(cfg, Path(args.log))
    if args.plot:
        _plot_plan(cfg, wps, Path(args.plot))
        print(f"wrote {args.plot}")
    return 0 if ok else 2


def _plan_from_log(cfg: Config, path: Path) -> None:
    from agent.io.flightlog import read_flightlog
    from agent.search import Search

    records, _ = read_flightlog(path)
    search, meas = Search.replay(cfg, records)
    if len(meas) == 0:
        print(f"{path}: no readings yet; the next waypoint is the first start waypoint")
        return
    post = search.post
    cur = (float(meas.east_m[-1]), float(meas.north_m[-1]))
    for rule in ("map", "info"):
        c = search.next_target(cur, fence_box(cfg), iteration=0, rule=rule)
        mark = "  <- configured" if rule == cfg.flight.planner else ""
        print(f"next waypoint ({rule}): east {c.east_m:.1f} m, north {c.north_m:.1f} m{mark}")
    print(f"current estimate: ({post.map_east_m:.1f}, {post.map_north_m:.1f}) m, 95% area "
          f"{post.area95_m2:.0f} m^2 from {len(meas)} readings")


def _plot_plan(cfg: Config, wps, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fe, fn = fence_box(cfg)
    fig, ax = plt.subplots(figsize=(6, 6))
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    ax.add_patch(plt.Rectangle((e0, n0), e1 - e0, n1 - n0, fill=False, label="search area"))
    ax.add_patch(plt.Rectangle((fe[0], fn[0]), fe[1] - fe[0], fn[1] - fn[0], fill=False,
                               ls="--", ec="r", label="geofence"))
    a = np.asarray(wps)
    ax.plot(a[:, 0], a[:, 1], "o-")
    for i, (e, n) in enumerate(a):
        ax.annotate(str(i + 1), (e, n), textcoords="offset points", xytext=(4, 4))
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def cmd_calibrate(args) -> int:
    from agent.io.measurements import InputError
    from agent.science.wind import fit_calibration

    path = Path(args.hovers)
    if not path.is_file():
        raise InputError(path, "file not found; give a CSV with one row per hover")
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
    except ValueError as exc:
        raise InputError(path, f"not a readable CSV ({exc})") from None
    need = ("roll_rad", "pitch_rad", "yaw_rad", "wind_east_mps", "wind_north_mps")
    missing = [c for c in need if c not in (data.dtype.names or ())]
    if missing:
        print(f"{args.hovers}: missing column(s) {', '.join(missing)}; need "
              f"{','.join(need)} (one row per hover: mean attitude, known wind)",
              file=sys.stderr)
        return 2
    for c in need:
        bad = np.flatnonzero(~np.isfinite(data[c]))
        if bad.size:
            raise InputError(path, f"empty or non-numeric cell in data row {bad[0] + 1}; every "
                             "cell must be a finite number", column=c)
    try:
        cal = fit_calibration(*(data[c] for c in need))
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    print("wind:")
    print(f"  k: {cal.k:.4g}")
    print(f"  p: {cal.p:.4g}")
    print(f"  roll_bias_deg: {math.degrees(cal.roll_bias_rad):.3f}")
    print(f"  pitch_bias_deg: {math.degrees(cal.pitch_bias_rad):.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="agent", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("localize", help="estimate the leak from a recorded flight")
    p.add_argument("--config", help="site.yaml (default: built-in defaults; for a "
                   "flight.jsonl, the config it recorded)")
    p.add_argument("--measurements", required=True, help="CSV or flight.jsonl")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(fn=cmd_localize)
    p = sub.add_parser("fly", help="fly a search mission over MAVLink")
    p.add_argument("--config", help="site.yaml (required unless --resume: then the config "
                   "recorded in the run's log)")
    p.add_argument("--url", help="override link.url, e.g. udpin://127.0.0.1:14540")
    p.add_argument("--run-dir", help="where flight.jsonl, result.json, map.png go")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the mission in RUN_DIR after "
                   "an agent restart (vehicle airborne, in the agent's mode)")
    p.add_argument("--quiet", action="store_true", help="no live terminal display")
    p.set_defaults(fn=cmd_fly)
    p = sub.add_parser("plan", help="dry run: check and show the start waypoints")
    p.add_argument("--config", required=True)
    p.add_argument("--log", help="a flight.jsonl: show the next waypoint from it")
    p.add_argument("--plot", help="write a PNG of the plan")
    p.set_defaults(fn=cmd_plan)
    p = sub.add_parser("calibrate-wind", help="fit the tilt->speed law from known-wind hovers")
    p.add_argument("--hovers", required=True, help="CSV: roll_rad,pitch_rad,yaw_rad,"
                   "wind_east_mps,wind_north_mps per hover")
    p.set_defaults(fn=cmd_calibrate)
    p = sub.add_parser("config", help="print every config key with its default")
    p.set_defaults(fn=lambda a: print(describe()) or 0)
    args = ap.parse_args(argv)
    from agent.io.measurements import InputError

    try:
        return int(args.fn(args))
    except (ConfigError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
