"""`agent` command line: localize, fly, preflight, replay, plan, export, calibrate-wind,
config.

Exit codes: 0 done; 1 mission ended without a usable estimate or on a fault; 2 bad input
(config, measurement file, arguments) — one line naming the file, line, key or column and
the fix. Inputs and output paths are checked before any long computation.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path

from agent.io.args import (
    ArgParser,
    UsageError,
    check_in_file,
    check_out_dir,
    check_out_file,
    progress,
    refuse_run_results,
    version,
)
from agent.io.config import (
    Config,
    ConfigError,
    config_from_dict,
    fence_box,
    load_config,
)

PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _read_log(path: Path, flag: str) -> list[dict]:
    """The records of an agent flight log; UsageError if it is missing or not one."""
    from agent.io.flightlog import read_flightlog

    check_in_file(path, flag, "an agent flight log (RUN_DIR/flight.jsonl)")
    try:
        records, _ = read_flightlog(path)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot read ({exc.strerror or exc})") from None
    if not records:
        raise UsageError(f"{flag} {path}: not an agent flight log (no JSON record with a "
                         "'type' on any line); give RUN_DIR/flight.jsonl of `agent fly`")
    return records


def cmd_localize(args) -> int:
    from agent.budget import check_budget
    from agent.io.display import result_summary
    from agent.io.flightlog import (
        config_from_log,
        flight_path_from_log,
        measurements_from_log,
        read_flightlog,
    )
    from agent.io.geo import Origin
    from agent.io.measurements import InputError, read_measurements_csv
    from agent.localize import localize, write_outputs
    from agent.search import wind_from_log

    path = Path(args.measurements)
    is_log = path.suffix in (".jsonl", ".json")
    is_autopilot = path.suffix.lower() in (".bin", ".ulg")
    if args.config is None and not is_log:
        what = "an autopilot log" if is_autopilot else "a measurement CSV"
        raise UsageError(f"--config is required for {what} (it sets the site's origin and "
                         "bounds); only a flight.jsonl carries its own config")
    cfg = load_config(args.config) if args.config else None
    if cfg is not None:
        check_budget(cfg)
    check_in_file(path, "--measurements", "a measurement CSV, a flight.jsonl or an "
                  "autopilot log (.bin, .ulg)")
    check_out_dir(args.out)  # before the computation, not after it
    refuse_run_results(Path(args.out), args.force)
    report, wind, fpath = None, None, None
    if is_log:
        records, torn = read_flightlog(path)
        if not records:
            raise InputError(path, "not an agent flight log (no JSON record with a 'type'); "
                             "give RUN_DIR/flight.jsonl, or a CSV with a .csv name")
        if cfg is None:
            cfg = config_from_log(records)
            if cfg is None:
                raise InputError(path, "the flight log holds no config record; give --config "
                                 "site.yaml")
            check_budget(cfg)
        meas = measurements_from_log(records)
        if len(meas) == 0:
            raise InputError(path, "no 'reading' records in the flight log")
        wind = wind_from_log(records)
        fpath = flight_path_from_log(records)
        if torn:
            print(f"note: {torn} torn/corrupt line(s) in {path} skipped", file=sys.stderr)
    elif is_autopilot:
        from agent.io.autopilot_log import measurements_from_autopilot_log

        assert cfg is not None
        meas, wind = measurements_from_autopilot_log(path, cfg)
    else:
        assert cfg is not None
        # readings in the fence margin are the agent's own (an exported flight reads back)
        meas, report = read_measurements_csv(path, Origin.of(cfg.site.origin),
                                             cfg.east_range, cfg.north_range,
                                             margin_m=cfg.fence.margin_m)
    t0 = time.perf_counter()
    post, wind = localize(meas, cfg, wind=wind,
                          progress=lambda chunks: progress(chunks, desc="localize",
                                                           unit="chunk"), path=fpath)
    elapsed = time.perf_counter() - t0
    result = write_outputs(args.out, post, wind, cfg, meas, title=f"localize {path.name}",
                           compute_s=elapsed, input=str(path))
    print(result_summary(result, cfg, report))
    if "coarse_to_fine" in result:
        c = result["coarse_to_fine"]
        print(f"coarse-to-fine    {c['coarse_spacing_m']:g} m blocks first, then "
              f"{c['refined_candidates']:,} fine candidates ({100 * c['refined_fraction']:.1f}%"
              f" of the site, {100 * c['coarse_mass_refined']:.1f}% of the coarse posterior"
              f"{'; capped at model.coarse_to_fine_candidates' if c['truncated'] else ''})")
    print(f"wrote {Path(args.out) / 'result.json'}, map.png ({elapsed:.2f} s)")
    return 0


def _fly_config(args) -> Config:
    """--config, or with --resume and no --config the config recorded in the run's log."""
    if args.config:
        return load_config(args.config)
    if not args.resume:
        raise ConfigError("agent fly: --config is required (or --resume RUN_DIR)")
    from agent.io.flightlog import config_from_log, read_flightlog

    log_path = Path(args.resume) / "flight.jsonl"
    if not log_path.exists():
        raise ConfigError(f"{log_path}: not found; --resume needs the run directory of a "
                          "mission")
    cfg = config_from_log(read_flightlog(log_path)[0])
    if cfg is None:
        raise ConfigError(f"{log_path}: no config record; give --config")
    return cfg


def _serial_sensor(cfg: Config) -> tuple[str, int] | None:
    """(device, baud) of a serial gas sensor on this computer (sensor.source), else None."""
    from agent.vehicle.serial_sensor import parse_source

    return parse_source(cfg.sensor.source)


def cmd_fly(args) -> int:
    import signal

    from agent.io.display import TerminalDisplay
    from agent.io.flightlog import mission_ended
    from agent.io.signals import StopOnSignal
    from agent.mission import Mission
    from agent.vehicle.mavsdk_link import MavsdkLink
    from agent.vehicle.urls import url_problem

    cfg = _fly_config(args)  # an unsafe config is refused here, before any connection
    from agent.budget import check_budget

    # ... and one whose estimate would not fit (in flight: every candidate, one pass)
    check_budget(cfg, online=True)
    url = cfg.link.url if args.url is None else args.url
    problem = url_problem(url)
    if problem is not None:
        print(f"agent fly: --url / link.url {url!r}: {problem}", file=sys.stderr)
        return 2
    if args.resume:
        run_dir = Path(args.resume)
        ended = mission_ended(run_dir / "flight.jsonl")
        if ended is not None:
            print(f"agent fly: --resume {run_dir}: that mission already ended ({ended}); a "
                  "finished mission is not resumed and its result is kept; start a new one "
                  "with --run-dir", file=sys.stderr)
            return 2
    else:
        run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    link = MavsdkLink(url, cfg.sensor.name)
    serial_dev = _serial_sensor(cfg)
    if serial_dev is not None:
        from agent.vehicle.serial_sensor import SerialGasLink

        if not Path(serial_dev[0]).exists():
            print(f"agent fly: sensor.source {cfg.sensor.source}: {serial_dev[0]} not found; "
                  "plug the sensor in or fix sensor.source", file=sys.stderr)
            return 2
        link = SerialGasLink(link, *serial_dev, cfg.sensor.name)
    display = TerminalDisplay(enabled=not args.quiet)
    live = _start_live(args, cfg)  # the live map (--live), bound before anything is logged
    try:
        mission = Mission(cfg, link, run_dir, display=live.display(display) if live else
                          display, resume=bool(args.resume))
    except BaseException:
        if live is not None:
            live.stop(linger_s=0)
        raise
    from agent.localize import kernels_cached

    if not args.quiet and not kernels_cached():  # Mission.run warms the JIT first
        print("compiling the numerical kernels (once after an install: about a minute)",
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
            if live is not None:
                live.stop()

    result = asyncio.run(go())
    display.close()
    print(json.dumps({k: result.get(k) for k in ("status", "source", "p_leak",
                                                  "credible_area_m2", "release_rate",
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
    answered = result.get("status") in ("leak_detected", "no_leak_detected")
    if result.get("status") == "no_leak_detected":
        print("agent fly: no leak detected (p_leak "
              f"{result.get('p_leak', 0.0):.2f}); map.png shows where a leak of "
              f"{result.get('min_release_rate', 0.0):.3g} would have been seen", file=sys.stderr)
    return 0 if answered and result.get("end_reason") in (
        "converged", "max_iterations", "flight_time") else 1


def _start_live(args, cfg: Config):
    """The live map of --live [HOST:]PORT (agent.io.live), started; None without --live."""
    if getattr(args, "live", None) is None:
        if getattr(args, "live_tiles", None):
            raise UsageError("--live-tiles draws tiles under the live map: give --live "
                             "[HOST:]PORT too")
        return None
    from agent.io.live import start_session

    try:
        return start_session(args.live, cfg, getattr(args, "live_tiles", None))
    except (ValueError, OSError) as e:
        raise UsageError(str(e)) from None


def cmd_replay(args) -> int:
    """Play a finished (or interrupted) flight back through the live map."""
    from agent.io.flightlog import config_from_log
    from agent.io.live import replay

    run = Path(args.run_dir)
    if not run.is_dir():
        raise UsageError(f"RUN_DIR {run}: not a directory; give the run directory of "
                         "`agent fly` (it holds flight.jsonl)")
    records = _read_log(run / "flight.jsonl", "RUN_DIR")
    cfg = load_config(args.config) if args.config else config_from_log(records)
    if cfg is None:
        raise UsageError(f"RUN_DIR {run}: its flight.jsonl holds no config record; give "
                         "--config site.yaml")
    if not args.interval >= 0:
        raise UsageError(f"--interval {args.interval}: give the wall seconds between "
                         "estimate updates, 0 or more")
    live = _start_live(args, cfg)
    try:
        n = sum(r.get("type") == "posterior" for r in records)
        print(f"replaying {run / 'flight.jsonl'}: {n} estimate update(s), one every "
              f"{args.interval:g} s", file=sys.stderr)
        replay(records, cfg, live.latest, live.site, interval_s=args.interval)
        if args.once:
            return 0
        print("replay done; the page shows the end. Ctrl-C to stop serving.", file=sys.stderr)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        live.stop()


def cmd_preflight(args) -> int:
    """Read the autopilot's parameters and the gas sensor: 0 ready, 2 not ready."""
    from agent.flight.readiness import check
    from agent.vehicle.mavsdk_link import MavsdkLink
    from agent.vehicle.urls import url_problem

    cfg = load_config(args.config)
    url = cfg.link.url if args.url is None else args.url
    problem = url_problem(url)
    if problem is not None:
        print(f"agent preflight: --url / link.url {url!r}: {problem}", file=sys.stderr)
        return 2
    if not args.listen > 0:
        raise UsageError(f"--listen {args.listen}: give the seconds to listen, e.g. 10")
    report = asyncio.run(check(cfg, MavsdkLink(url, cfg.sensor.name), url, args.listen))
    print(report.text())
    return 0 if report.ready else 2


def cmd_plan(args) -> int:
    # every input and output checked before anything is printed or computed
    plot = check_out_file(args.plot, "--plot", PLOT_SUFFIXES) if args.plot else None
    qgc = check_out_file(args.qgc, "--qgc", (".plan",)) if args.qgc else None
    records = _read_log(Path(args.log), "--log") if args.log else None
    if args.config:
        cfg = load_config(args.config)
    elif records is not None:
        from agent.io.flightlog import config_from_log

        cfg = config_from_log(records)
        if cfg is None:
            raise UsageError(f"--log {args.log}: the log holds no config record; give "
                             "--config site.yaml")
    else:
        raise UsageError("--config site.yaml is required (or --log RUN_DIR/flight.jsonl, "
                         "whose recorded config is used)")
    from agent.budget import check_budget

    check_budget(cfg)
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
    from agent.flight import plan_time

    n_hovers = len(wps) + f.max_iterations
    legs = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(wps, wps[1:], strict=False)]
    t_est = plan_time.pattern_s(legs, f.speed_mps, f.hover_s, len(wps))
    t_max = plan_time.worst_case_s(legs, f.speed_mps, f.hover_s, len(wps), f.max_iterations,
                                   f.max_leg_m)
    print(f"start pattern: {total:.0f} m, ~{t_est:.0f} s; worst case with "
          f"{f.max_iterations} more hovers ({n_hovers} in all): ~{t_max:.0f} s "
          f"(budget {f.max_flight_s:.0f} s; take-off, legs, hovers and updates as measured "
          f"on SITL, agent/flight/plan_time.py)")
    from agent.safety.rules import battery_used

    b_est = battery_used(t_est, f.battery_use_per_min)
    b_max = battery_used(t_max, f.battery_use_per_min)
    print(f"battery: ~{b_est:.0%} for the start pattern, ~{b_max:.0%} worst case "
          f"(at {f.battery_use_per_min:.0%}/min; the mission ends at {f.min_battery:.0%} left)")
    if t_max > f.max_flight_s:
        print("note: the worst case exceeds flight.max_flight_s; the mission would end on the "
              "time budget")
    if b_max > 1.0 - f.min_battery:
        print("note: the worst case would reach flight.min_battery; the mission would end on "
              "the battery reserve")
    if records is not None:
        _plan_from_log(cfg, Path(args.log), records)
    if plot is not None:
        from agent.io.plotting import plot_plan

        plot_plan(plot, cfg)
        print(f"wrote {plot}")
    if qgc is not None:
        from agent.io.export import qgc_plan

        qgc.write_text(json.dumps(qgc_plan(cfg, args.firmware), indent=2))
        print(f"wrote {qgc} ({len(wps)} waypoints at {f.altitude_m:g} m above home; open it "
              "in QGroundControl: Plan > Open)")
    return 0 if ok else 2


def _plan_from_log(cfg: Config, path: Path, records: list[dict]) -> None:
    from agent.search import Search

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


def cmd_calibrate_log(args) -> int:
    """calibrate-wind --log: fit the tilt law from a past flight's steady windows (legs and
    hovers, plus the autopilot's wind) and print the `wind:` block."""
    from agent.io.flightlog import config_from_log, read_flightlog
    from agent.io.measurements import InputError
    from agent.science.wind import WindCalibration
    from agent.science.wind_calibration import fit_wind_calibration, observations_from_log

    path = Path(args.log)
    if not path.is_file():
        raise InputError(path, "file not found; give the flight.jsonl of a run directory")
    records, _ = read_flightlog(path)
    cfg = config_from_log(records) or config_from_dict({})
    segs, ap = observations_from_log(records)
    if not segs:
        raise InputError(path, "no wind windows with attitude segments in this log (logs "
                         "written before the in-flight calibration have none); fly again or "
                         "use --hovers")
    fit = fit_wind_calibration(segs, ap, WindCalibration.from_config(cfg.wind),
                               group_s=cfg.wind.calibration_group_s)
    if fit is None or not fit.usable:
        why = "no leg or autopilot wind to separate k from the wind" if fit is None \
            else fit.reason
        raise InputError(path, f"the tilt law is not determined by this flight: {why}")
    print(fit.wind_block())
    print(f"# from {fit.n_transit} leg and {fit.n_hover} hover windows, "
          f"{fit.n_autopilot} with the autopilot's wind; residual RMS {fit.rms_mps:.2f} m/s "
          f"(configured law: {fit.prior_rms_mps:.2f} m/s)")
    if fit.mismatch:
        print(f"# the configured law read air speed {1 / fit.speed_ratio:.2f}x the ground "
              "speeds' value: replace it with the block above")
    elif not fit.prior_rejected:
        print(f"# the configured law explains this flight as well (likelihood-ratio gain "
              f"{fit.prior_gain:.1f}): keeping it is as good; a mission would fly with it")
    return 0


def cmd_calibrate(args) -> int:
    from agent.io.hovers import HOVER_COLUMNS, read_hovers_csv
    from agent.io.measurements import InputError
    from agent.science.wind import fit_calibration

    if args.log:
        return cmd_calibrate_log(args)
    path = Path(args.hovers)
    data = read_hovers_csv(path)
    need = HOVER_COLUMNS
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


def cmd_export(args) -> int:
    from agent.io.export import export_run

    run = Path(args.run_dir)
    if not run.is_dir():
        raise UsageError(f"RUN_DIR {run}: not a directory; give the run directory of "
                         "`agent fly` (it holds flight.jsonl and result.json)")
    check_in_file(run / "result.json", "RUN_DIR", "a run directory that holds result.json")
    out = check_out_dir(args.out)
    paths = export_run(args.run_dir, out)
    for pth in paths:
        print(f"wrote {pth}")
    if (out / "readings.csv").exists():
        print(f"re-run the estimate: agent localize --config {out / 'site.yaml'} "
              f"--measurements {out / 'readings.csv'} --out DIR")
    return 0


def cmd_config(args) -> int:
    from agent.io.config_doc import describe_yaml

    print(describe_yaml(every=args.all), end="")
    return 0


def _live_args(p, required: bool = False) -> None:
    p.add_argument("--live", metavar="[HOST:]PORT", required=required,
                   help="serve the live map (read-only web page, works offline) on "
                   "127.0.0.1:PORT, or HOST:PORT (any other address than loopback needs the "
                   "token printed at start); PORT 0: any free port")
    p.add_argument("--live-tiles", metavar="URL", help="optional map tiles under the live map, "
                   "e.g. https://tile.openstreetmap.org/{z}/{x}/{y}.png (default: none; the "
                   "page draws the local east/north frame itself)")


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="agent", description=__doc__.splitlines()[0],
                   epilog="`agent CMD --help` for each command; exit 2 = bad input.")
    ap.add_argument("--version", action="version", version=f"agent (gasleak-agent) {version()}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="CMD", parser_class=ArgParser)
    p = sub.add_parser("localize", help="estimate the leak from a recorded flight",
                       description="Estimate the leak from a measurement CSV or a flight.jsonl; "
                       "writes result.json, map.png and posterior.npz into --out.")
    p.add_argument("--config", metavar="SITE.yaml", help="the site config (required for a CSV; "
                   "for a flight.jsonl, default: the config it recorded)")
    p.add_argument("--measurements", required=True, metavar="FILE",
                   help="measurement CSV (t_s,east_m,north_m,gas,wind_east_mps,wind_north_mps "
                   "or lat,lon / roll_rad,pitch_rad,yaw_rad), an agent flight.jsonl, or the "
                   "autopilot's own log: ArduPilot DataFlash FLIGHT.bin (GAS messages of "
                   "contrib/ardupilot/gas_sensor.lua) or PX4 ULog FLIGHT.ulg")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created; checked before computing); a flight's "
                   "run directory (with flight.jsonl) is refused if it holds results")
    p.add_argument("--force", action="store_true",
                   help="overwrite the results of a flight's run directory given as --out")
    p.set_defaults(fn=cmd_localize)
    p = sub.add_parser("fly", help="fly a search mission over MAVLink",
                       description="Fly a search mission: hover, read, estimate, plan, until "
                       "converged or out of budget.")
    p.add_argument("--config", metavar="SITE.yaml", help="the site config (required unless "
                   "--resume: then the config recorded in the run's log)")
    p.add_argument("--url", help="MAVLink URL, overrides link.url: "
                   "udpin://0.0.0.0:14540 (PX4 SITL), tcpout://127.0.0.1:5760 (ArduPilot "
                   "SITL), serial:///dev/ttyACM0:921600")
    p.add_argument("--run-dir", metavar="DIR", help="where flight.jsonl, result.json, map.png "
                   "go (default: runs/<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the mission in RUN_DIR after "
                   "an agent restart (vehicle airborne, in the agent's mode)")
    p.add_argument("--quiet", action="store_true", help="no live terminal display")
    _live_args(p)
    p.set_defaults(fn=cmd_fly)
    p = sub.add_parser("replay", help="play a finished flight back through the live map",
                       description="Serve the live map (as `agent fly --live`) and play a run's "
                       "flight.jsonl back through it: each estimate update re-derived from "
                       "the log as the flight computed it.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the run directory of `agent fly`")
    p.add_argument("--config", metavar="SITE.yaml", help="the site config (default: the "
                   "config the log recorded)")
    p.add_argument("--interval", type=float, default=1.0, metavar="S",
                   help="wall seconds between estimate updates (default: %(default)s)")
    p.add_argument("--once", action="store_true", help="exit when played (default: keep "
                   "serving the end until Ctrl-C)")
    _live_args(p, required=True)
    p.set_defaults(fn=cmd_replay)
    p = sub.add_parser("preflight", help="is the autopilot set up to catch what the agent "
                       "leaves to it? (reads only)",
                       description="Read the autopilot's parameters (failsafes for link, "
                       "radio, offboard loss, battery; its fence against site.yaml's; RTL "
                       "altitude) and listen to the gas sensor; print what would let the crew "
                       "down, each with the parameter, its value and the safe value. Arms and "
                       "commands nothing. Exit 0 ready, 2 not ready.")
    p.add_argument("--config", required=True, metavar="SITE.yaml", help="the site config")
    p.add_argument("--url", help="MAVLink URL, overrides link.url (as for `agent fly`)")
    p.add_argument("--listen", type=float, default=10.0, metavar="S", help="seconds "
                   "(vehicle clock) to listen to the gas sensor (default 10)")
    p.set_defaults(fn=cmd_preflight)
    p = sub.add_parser("plan", help="dry run: check and show the start waypoints",
                       description="Check the start waypoints against the fence, leg limit, "
                       "time and battery budget; optionally draw them, export them to "
                       "QGroundControl, or show the next waypoint from a flight so far.")
    p.add_argument("--config", metavar="SITE.yaml", help="the site config (default with "
                   "--log: the config the log recorded)")
    p.add_argument("--log", metavar="FLIGHT.jsonl", help="an agent flight log: show the next "
                   "waypoint each rule would choose from it")
    p.add_argument("--plot", metavar="FILE", help="draw the plan (.png, .pdf or .svg)")
    p.add_argument("--qgc", metavar="FILE.plan", help="write the start waypoints as a "
                   "QGroundControl plan (waypoints at flight.altitude_m above home)")
    p.add_argument("--firmware", choices=("px4", "ardupilot"), default="px4",
                   help="autopilot the QGroundControl plan is for (default: px4)")
    p.set_defaults(fn=cmd_plan)
    p = sub.add_parser("export", help="a run's readings and estimate for spreadsheets, GIS "
                       "and Google Earth",
                       description="Write readings.csv (+ site.yaml; `agent localize` reads "
                       "them back), estimate.geojson (WGS84: source, 50%/95% credible "
                       "regions, flight path) and estimate.kml from a run directory.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the run directory of `agent fly`")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.set_defaults(fn=cmd_export)
    p = sub.add_parser("calibrate-wind", help="fit the tilt->speed law from known-wind hovers "
                       "or from a past flight",
                       description="Fit speed = k * tan(tilt)^p and the attitude bias from "
                       "hovers in known wind, or from a past flight's legs and hovers (ground "
                       "velocity vs tilt) and the autopilot's wind; prints the wind: block "
                       "for site.yaml.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--hovers", metavar="CSV", help="one row per hover: roll_rad,pitch_rad,"
                     "yaw_rad (mean attitude), wind_east_mps,wind_north_mps (known wind, "
                     "toward)")
    src.add_argument("--log", metavar="FLIGHT.jsonl", help="a run's flight.jsonl: fit from its "
                     "legs and hovers and the autopilot's wind")
    p.set_defaults(fn=cmd_calibrate)
    p = sub.add_parser("config", help="print a commented site.yaml: the keys a crew sets, at "
                       "their defaults", description="Print the keys a crew sets for a site "
                       "(site, sensor, flight envelope, fence, link) with their defaults and "
                       "meaning as a YAML config: `agent config > site.yaml`, then edit the "
                       "site. Every other key keeps its default; --all lists them too.")
    p.add_argument("--all", action="store_true", help="every key, each section's tuning "
                   "keys (the model's parameters) in their own block")
    p.set_defaults(fn=cmd_config)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from agent.io.measurements import InputError

    try:
        return int(args.fn(args))
    except UsageError as e:
        print(f"agent {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except (ConfigError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `agent config | head`: the reader left; not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
