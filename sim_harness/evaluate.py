"""The scoreboard: many seeded missions of the flying agent against the in-process vehicle.

`sim-harness evaluate --seeds 0-49 --rules info --truth turbulent --out runs/eval` flies one
mission per (seed, rule) with a hidden source drawn uniformly inside the site (10 m from
the edges), the paper's variable wind (2.5 m/s, toward west +- 90 deg) and the chosen truth
plume (`turbulent`: BFECC turbulent Eulerian; `filament`: Farrell puffs with meander;
`intermittent`; `semi_lagrangian`; `pompy`: the public pompy package's puff model), and
writes
  DIR/trials.csv    one row per mission (FIELDS);
  DIR/summary.json  {"<rule>": {"success_rate", "false_convergence_rate", "coverage95",
                    "median_error_m", "median_readings", "trials", "coverage50",
                    "coverage80", ...}};
  DIR/summary.md    the same as a table.
`--rules infotaxis` flies our infotaxis baseline on the same missions (`infotaxis_trial`):
the anchor the agent's rules are compared with.
The source is drawn from (seed, truth) (`source_for`): the rules of one seed and truth
meet the same leak, and different truths meet different ones, so N seeds over two truths
are 2N sources, not N.
Definitions: success = the mission reported a source (detected) within 5 m of the truth;
false convergence = declared converged and >= 5 m off (rate over the declared
convergences); coverage95 = the truth inside the final posterior's 95% credible region
(every mission with a posterior; coverage50 and coverage80 the same for those levels);
log score = bits gained over a flat prior on the site by the final posterior's joint mass
(p_leak x location posterior) in the 3 m x 3 m square centred on the truth
(`sim_harness.scoring`: a confident "no leak" on the real leak, or mass elsewhere, scores
very negative), per mission in trials.csv, log_score_median/_mean/_worst in summary.json;
median readings = readings used when converging (median over converged missions); the
along-wind error is the reported source's error projected on the mean true wind of the
flight (+ = downwind of the truth). `--sensor-lag 3,16` gives the vehicle a MOX-like
lagged sensor, `--response 3,16` the agent's model that lag (sensor.response). Rates
are fractions. Trials run in a process pool (`--workers`), with a progress bar on a
terminal. The vehicle clock is lockstep by default (`--clock
lockstep`: 0.1 s per call of the agent, so a rerun gives the same table on any machine and
compute is free); `--clock wall` runs it at 20x wall time.
"""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import json
import math
import sys
import time
import zlib
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np

from agent.io.args import ArgParser, choice_list, doc_summary
from agent.io.config import load_config
from agent.io.geo import Origin
from agent.mission import Mission
from agent.science.convergence import detect

from .executors import process_pool
from .inprocess import InProcessVehicle
from .scenario import PLUME_KINDS, PlumeTruth, Scenario, SourceCfg, TruthEnvironment, WindSchedule
from .scoring import log_score, posterior_log_score, score_stats
from .truth.pompy_plume import params_from_text

FIELDS = ("seed", "rule", "truth", "src_east_m", "src_north_m", "detected", "converged",
          "est_east_m", "est_north_m", "error_m", "in50", "in80", "in95", "area95_m2",
          "p_leak", "log_score", "n_readings",
          "max_excess", "hits", "iterations", "distance_m", "flight_s", "end_reason", "wall_s",
          "along_wind_m")
SUCCESS_M = 5.0


def source_for(seed: int, truth: str, east_range, north_range, edge_m: float = 10.0
               ) -> tuple[float, float]:
    """The hidden source (east, north) m of (seed, truth): uniform inside the site, edge_m
    from its edges, from a generator seeded by (seed, crc32 of the truth's name)."""
    rng = np.random.default_rng([seed, zlib.crc32(truth.encode())])
    (e0, e1), (n0, n1) = east_range, north_range
    return (float(rng.uniform(e0 + edge_m, e1 - edge_m)),
            float(rng.uniform(n0 + edge_m, n1 - edge_m)))


def _scenario(cfg, seed: int, wind: str, truth: str, pompy: str = "") -> Scenario:
    se, sn = source_for(seed, truth, cfg.east_range, cfg.north_range)
    return Scenario(seed=seed, source=SourceCfg(east_m=se, north_m=sn, release_rate=500.0),
                    wind=WindSchedule(kind=wind, speed_mps=2.5),
                    plume=PlumeTruth(kind=truth, pompy=params_from_text(pompy)))


def infotaxis_trial(seed: int, config: str, wind: str = "variable",
                    truth: str = "turbulent", pompy: str = "") -> dict:
    """Rule 'infotaxis', the anchor: our infotaxis baseline
    (`sim_harness.methods.infotaxis.Infotaxis`, default settings, hover_s the config's)
    flown on the same mission as the agent: the same truth, source, wind, start point
    (10 m inside the site's south-west corner), first look (`flight.start_waypoints`),
    hover (`flight.hover_s`, readings at the sensor's rate) and speed, then one infotaxis
    move per hover for `flight.max_iterations` hovers, fence = the site. It reads the
    truth's mean wind (no attitude estimate) and reports its belief's peak always
    (detected = True, never 'converged'); coverage and the log score from its belief
    (p_leak = 1). Returns a FIELDS row."""
    from agent.io.measurements import Measurements
    from agent.science.ogs import credible_mask

    from .methods.base import Site
    from .methods.infotaxis import Infotaxis

    cfg = load_config(config)
    sc = _scenario(cfg, seed, wind, truth, pompy)
    src = sc.source
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    site = Site(tuple(cfg.east_range), tuple(cfg.north_range), cfg.model.candidate_spacing_m)
    fl = cfg.flight
    m = Infotaxis(hover_s=fl.hover_s, cfg=cfg)
    t0 = time.monotonic()
    pos = (cfg.east_range[0] + 10.0, cfg.north_range[0] + 10.0)
    plan = [tuple(map(float, w)) for w in fl.start_waypoints]
    cols: dict[str, list[float]] = {k: [] for k in ("t", "e", "n", "g", "we", "wn")}
    t, flown, hovers = 0.0, 0.0, 0
    dt = 1.0 / sc.sensor.rate_hz
    while hovers < len(plan) + fl.max_iterations:
        nxt = plan[hovers] if hovers < len(plan) else m.next_waypoint(
            pos, site.box, fl.max_leg_m)
        leg = math.hypot(nxt[0] - pos[0], nxt[1] - pos[1])
        flown += leg
        t += leg / fl.speed_mps
        pos = (float(nxt[0]), float(nxt[1]))
        for _ in range(int(round(fl.hover_s / dt))):
            t += dt
            we, wn = env.wind(t)
            for key, v in zip(cols, (t, pos[0], pos[1], env.gas(t, *pos), we, wn),
                              strict=True):
                cols[key].append(float(v))
        hovers += 1
        m.fit(Measurements(t_s=cols["t"], east_m=cols["e"], north_m=cols["n"], gas=cols["g"],
                           wind_east_mps=cols["we"], wind_north_mps=cols["wn"]), site)
    est = m.source()
    east, north, belief = m.map()
    h = 0.5 * (east[1] - east[0]), 0.5 * (north[1] - north[0])
    ee = np.concatenate([east - h[0], [east[-1] + h[0]]])
    ne = np.concatenate([north - h[1], [north[-1] + h[1]]])
    ie, jn = int(np.argmin(abs(east - src.east_m))), int(np.argmin(abs(north - src.north_m)))
    inside = {f"in{round(100 * lv)}": bool(credible_mask(belief, lv)[jn, ie])
              for lv in (0.5, 0.8, 0.95)}
    d = detect(np.asarray(cols["g"]), sc.sensor.ambient, cfg.sensor.noise_floor)
    return {"seed": seed, "rule": "infotaxis", "truth": truth, "src_east_m": src.east_m,
            "src_north_m": src.north_m, "detected": True, "converged": False,
            "est_east_m": est[0], "est_north_m": est[1],
            "error_m": math.hypot(est[0] - src.east_m, est[1] - src.north_m), **inside,
            "area95_m2": float(credible_mask(belief, 0.95).sum() * 4 * h[0] * h[1]),
            "p_leak": 1.0, "log_score": log_score(belief, ee, ne, src.east_m, src.north_m),
            "n_readings": len(cols["t"]), "max_excess": d.max_excess, "hits": int(m.hits.sum()),
            "iterations": hovers, "distance_m": flown, "flight_s": t,
            "end_reason": "budget", "wall_s": time.monotonic() - t0}


def one_trial(seed: int, rule: str, config: str, out: str, wind: str = "variable",
              lockstep: bool = True, truth: str = "turbulent", pompy: str = "",
              sensor_lag: tuple[float, float] = (0.0, 0.0),
              response: tuple[float, float] | None = None) -> dict:
    """One mission; returns its FIELDS row. Positions local east/north m. pompy: the
    pompy truth's parameters as `--pompy` text (`params_from_text`). `sensor_lag`: the
    in-process vehicle's sensor rise and decay (s; 0, 0 = ideal); `response`: the agent's
    sensor.response (rise, decay s) instead of the config's."""
    if rule == "infotaxis":
        return infotaxis_trial(seed, config, wind, truth, pompy)
    cfg = load_config(config)
    cfg = dataclasses.replace(cfg, flight=dataclasses.replace(cfg.flight, planner=rule))
    if response is not None:
        cfg = dataclasses.replace(cfg, sensor=dataclasses.replace(
            cfg.sensor, response=dataclasses.replace(cfg.sensor.response,
                                                     rise_s=float(response[0]),
                                                     decay_s=float(response[1]))))
    (e0, _), (n0, _) = cfg.east_range, cfg.north_range
    sc = _scenario(cfg, seed, wind, truth, pompy)
    src = sc.source
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    veh = InProcessVehicle(env, Origin.of(cfg.site.origin),
                           (e0 + 10, n0 + 10), speedup=20, seed=seed,
                           lockstep_s=0.1 if lockstep else None,
                           gas_rise_s=sensor_lag[0], gas_decay_s=sensor_lag[1])
    t0 = time.monotonic()
    mission = Mission(cfg, veh, Path(out) / f"{truth}-{rule}-{seed}", poll_s=0.005)
    res = asyncio.run(mission.run())
    post = mission.progress.post
    inside = dict.fromkeys(("in50", "in80", "in95"), False)
    max_excess, hits, score, p_leak = math.nan, 0, math.nan, math.nan
    if post is not None:
        score = posterior_log_score(post, src.east_m, src.north_m)
        p_leak = float(getattr(post, "p_leak", 1.0))
        g = post.grid
        ie = int(np.clip(np.searchsorted(g.east - g.spacing_m / 2, src.east_m) - 1, 0,
                         len(g.east) - 1))
        jn = int(np.clip(np.searchsorted(g.north - g.spacing_m / 2, src.north_m) - 1, 0,
                         len(g.north) - 1))
        inside = {f"in{round(100 * lv)}": bool(post.credible_mask(lv)[jn, ie])
                  for lv in (0.5, 0.8, 0.95)}
        d = detect(np.asarray(mission.search.ogs.gas), post.ambient, cfg.sensor.noise_floor)
        max_excess, hits = d.max_excess, d.n_hits
    # an agent without detection (result.json without `detected`) reports a source always
    detected = bool(res.get("detected", res.get("source") is not None))
    s = res.get("source") if detected else None
    s = s or {"east_m": math.nan, "north_m": math.nan}
    err = math.hypot(s["east_m"] - src.east_m, s["north_m"] - src.north_m)
    # signed along-wind error: on the mean true wind of the flight, + = estimate downwind
    ws = np.array([env.wind(float(x)) for x in np.arange(0.0, max(veh.t, 1.0), 1.0)])
    we, wn = ws.mean(axis=0)
    along = ((s["east_m"] - src.east_m) * we + (s["north_m"] - src.north_m) * wn) / (
        math.hypot(we, wn) or 1.0)
    return {"seed": seed, "rule": rule, "truth": truth, "src_east_m": src.east_m,
            "src_north_m": src.north_m, "detected": detected,
            "converged": bool(res.get("converged", False)),
            "est_east_m": s["east_m"], "est_north_m": s["north_m"], "error_m": err,
            **inside, "area95_m2": (res.get("credible_area_m2") or {}).get("95", math.nan),
            "p_leak": p_leak, "log_score": score,
            "n_readings": 0 if post is None else post.n_readings, "max_excess": max_excess,
            "hits": hits,
            "iterations": res["iterations"], "distance_m": res["distance_flown_m"],
            "flight_s": res["flight_time_s"], "end_reason": res["end_reason"],
            "wall_s": time.monotonic() - t0, "along_wind_m": along}


def _median(x) -> float | None:
    x = [v for v in x if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.median(x)) if x else None


def score_rows(rows: list[dict]) -> dict:
    """Per-rule figures from trial rows (see the module doc for the definitions)."""
    out = {}
    for rule in sorted({r["rule"] for r in rows}):
        rr = [r for r in rows if r["rule"] == rule]
        err = np.array([r["error_m"] for r in rr], dtype=float)  # NaN = no source reported
        ok = np.nan_to_num(err, nan=np.inf) < SUCCESS_M
        conv = np.array([bool(r["converged"]) for r in rr])
        false = conv & ~ok
        has_post = [r for r in rr if r["n_readings"]]
        out[rule] = {
            "trials": len(rr),
            "success_rate": float(ok.mean()),
            "false_convergence_rate": float(false.sum() / conv.sum()) if conv.any() else 0.0,
            **{f"coverage{lv}": (float(np.mean([r.get(f"in{lv}") in (True, "True")
                                                for r in has_post])) if has_post else None)
               for lv in (50, 80, 95)},
            "median_error_m": _median([e for e in err if np.isfinite(e)]),
            "median_readings": _median([r["n_readings"] for r, c in zip(rr, conv, strict=True)
                                        if c]),
            "converged": int(conv.sum()),
            "false_convergences": int(false.sum()),
            "detected": int(sum(bool(r["detected"]) for r in rr)),
            "p90_error_m": (float(np.percentile(np.nan_to_num(err, nan=np.inf), 90,
                                                  method="inverted_cdf"))
                            if len(err) else None),
            "median_iterations": _median([r["iterations"] for r in rr]),
            "median_flight_s": _median([r["flight_s"] for r in rr]),
            **{f"log_score_{k}": v for k, v in
               score_stats([r.get("log_score") for r in rr]).items()},
            "median_along_wind_m": _median([float(r.get("along_wind_m", math.nan))
                                            for r in rr]),
        }
    return out


def summarise(scores: dict) -> str:
    """summary.json's figures as a markdown table."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt % v

    lines = ["| rule | trials | success (<5 m) | false convergences | coverage 50 / 80 / 95 "
             "| median error (m) | p90 error (m) | median readings to converge | detected | "
             "median iterations | median flight (s) | log score median / mean / worst (bits) | "
             "median along-wind error (m) |",
             "|---|" + "---|" * 12]
    for rule, s in scores.items():
        lines.append(
            f"| {rule} | {s['trials']} | {s['success_rate']:.0%} | "
            f"{s['false_convergences']}/{s['converged']} ({s['false_convergence_rate']:.0%}) | "
            f"{f(s.get('coverage50'), '%.2f')} / {f(s.get('coverage80'), '%.2f')} / "
            f"{f(s['coverage95'], '%.2f')} | "
            f"{f(s['median_error_m'], '%.1f')} | {f(s['p90_error_m'], '%.1f')} | "
            f"{f(s['median_readings'], '%.0f')} | {s['detected']} | "
            f"{f(s['median_iterations'], '%.0f')} | {f(s['median_flight_s'], '%.0f')} | "
            f"{f(s.get('log_score_median'), '%+.1f')} / {f(s.get('log_score_mean'), '%+.1f')} "
            f"/ {f(s.get('log_score_worst'), '%+.1f')} | "
            f"{f(s.get('median_along_wind_m'), '%+.2f')} |")
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    """'0-49' or '1,4,7' (or a mix: '0-4,9') -> seeds; ValueError naming the format."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                seeds.extend(range(int(a), int(b) + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"--seeds {text!r}: use a range like 0-49 or a list like 1,4,7"
                         ) from None
    if not seeds:
        raise ValueError(f"--seeds {text!r}: no seeds; use a range like 0-49")
    return seeds


def _progress(total: int):
    """tqdm on a terminal, silent otherwise (logs, CI)."""
    from tqdm import tqdm

    return tqdm(total=total, unit="mission", disable=not sys.stderr.isatty(), file=sys.stderr)


def read_trials(path: str | Path) -> list[dict]:
    """Rows of a trials.csv with their types back (booleans, numbers), for score_rows."""
    rows = []
    for r in csv.DictReader(open(path, newline="")):
        row: dict = {}
        for k, v in r.items():
            if v in ("True", "False"):
                row[k] = v == "True"
            elif k in ("seed", "hits", "iterations", "n_readings"):
                row[k] = int(float(v))
            elif k not in ("rule", "truth", "end_reason"):
                row[k] = float(v) if v != "" else math.nan  # a column a rule does not fill
            else:
                row[k] = v
        rows.append(row)
    return rows


def write_outputs(rows: list[dict], out: Path, title: str) -> str:
    """trials.csv, summary.json and summary.md of the rows into `out`; returns the table."""
    rows = sorted(rows, key=lambda r: (r["rule"], r["seed"]))
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    scores = score_rows(rows)
    (out / "summary.json").write_text(json.dumps(scores, indent=2))
    table = summarise(scores)
    (out / "summary.md").write_text(f"# {title}\n\n{table}\n")
    return table


def main(argv: list[str] | None = None) -> int:
    ap = ArgParser(prog="sim-harness evaluate", description=doc_summary(__doc__))
    ap.add_argument("--from-trials", default="",
                    help="comma-separated trials.csv files of earlier runs: fly nothing, "
                    "write their rows merged and scored into --out (chunked runs)")
    ap.add_argument("--seeds", default="0-9",
                    help="trial seeds (leak position, wind, noise): e.g. 0-49 or 1,4,7")
    ap.add_argument("--rules", default="info,map",
                    type=choice_list(("info", "map", "infotaxis"), "rules"),
                    help="waypoint rules to score, comma separated (info, map; infotaxis: "
                    "the infotaxis baseline flown on the same missions, the anchor)")
    ap.add_argument("--truth", default="turbulent", choices=PLUME_KINDS,
                    help="the in-process vehicle's ground-truth plume")
    ap.add_argument("--pompy", default="",
                    help="the pompy truth's parameters (PompyParams), e.g. "
                    "centre_rel_diff_scale=0.5,noise_gain=1 (default: its defaults)")
    ap.add_argument("--wind", default="variable", choices=("none", "constant", "variable"),
                    help="the truth's wind schedule (variable: the paper's, redrawn every 30 s)")
    ap.add_argument("--config", default="configs/site_default.yaml",
                    help="the agent's site config")
    ap.add_argument("--out", default=f"runs/eval-{time.strftime('%Y%m%d-%H%M%S')}",
                    help="output directory: summary.json, summary.md, trials.csv, one run "
                    "directory per trial (default: runs/eval-<time>)")
    ap.add_argument("--workers", type=int, default=2, help="processes (1 = in this process)")
    ap.add_argument("--sensor-lag", default="0,0", metavar="RISE,DECAY",
                    help="the vehicle's sensor lag: rise and decay time constants, s (e.g. "
                         "3,16 for a MOX sensor; 0,0 = ideal)")
    ap.add_argument("--response", default="config", metavar="RISE,DECAY",
                    help="the agent's sensor.response (rise,decay s), or 'config' (the "
                         "config's)")
    ap.add_argument("--clock", default="lockstep", choices=("lockstep", "wall"),
                    help="vehicle clock: lockstep (0.1 s per agent call: reproducible, "
                         "compute is free) or wall (20x wall time: compute costs time)")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as e:
        ap.error(str(e))
    try:
        params_from_text(args.pompy)
    except ValueError as e:
        ap.error(str(e))
    rules = list(args.rules)

    def pair(text: str, opt: str) -> tuple[float, float]:
        try:
            a, b = (float(x) for x in text.split(","))
        except ValueError:
            ap.error(f"{opt} {text!r}: expected RISE,DECAY in seconds, e.g. 3,16")
        if not (a >= 0 and b >= 0 and math.isfinite(a + b)):
            ap.error(f"{opt} {text!r}: the time constants must be >= 0 s")
        return a, b

    lag = pair(args.sensor_lag, "--sensor-lag")
    response = None if args.response == "config" else pair(args.response, "--response")
    if args.workers < 1:
        ap.error(f"--workers {args.workers}: use 1 or more")
    try:
        from agent.budget import check_budget

        check_budget(load_config(args.config))
    except (OSError, ValueError) as e:
        ap.error(f"--config: {e}")
    ap.out_dir(args.out)
    out = Path(args.out)
    if args.from_trials:
        try:
            rows = [r for p in args.from_trials.split(",") if p for r in read_trials(p)]
        except (OSError, ValueError, KeyError) as e:
            ap.error(f"--from-trials: {e}")
        table = write_outputs(rows, out, f"Online evaluation (merged from {args.from_trials})")
        print(table)
        return 0
    jobs = [(s, r) for s in seeds for r in rules]
    kw = dict(config=args.config, out=str(out), wind=args.wind,
              lockstep=args.clock == "lockstep", truth=args.truth, pompy=args.pompy,
              sensor_lag=lag, response=response)
    rows = []
    with _progress(len(jobs)) as bar:
        if args.workers == 1:
            for s, r in jobs:
                rows.append(one_trial(s, r, **kw))
                bar.update()
        else:
            with process_pool(args.workers) as ex:
                futs = [ex.submit(one_trial, s, r, **kw) for s, r in jobs]
                for fut in as_completed(futs):
                    rows.append(fut.result())
                    bar.update()
    table = write_outputs(rows, out, f"Online evaluation ({args.truth} truth, {args.wind} "
                                     f"wind, seeds {args.seeds}, sensor lag "
                                     f"{args.sensor_lag} s, response {args.response})")
    print(table)
    print(f"wrote {out / 'trials.csv'}, {out / 'summary.json'}, {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
