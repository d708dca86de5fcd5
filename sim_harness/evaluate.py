"""The scoreboard: many seeded missions of the flying agent against the in-process vehicle.

`sim-harness evaluate --seeds 0-49 --rules info --truth turbulent --out runs/eval` flies one
mission per (seed, rule) with a hidden source drawn uniformly inside the site (10 m from
the edges), the paper's variable wind (2.5 m/s, toward west +- 90 deg) and the chosen truth
plume (`turbulent`: BFECC turbulent Eulerian; `filament`: Farrell puffs with meander; or
`semi_lagrangian`), and writes
  DIR/trials.csv    one row per mission (FIELDS);
  DIR/summary.json  {"<rule>": {"success_rate", "false_convergence_rate", "coverage95",
                    "median_error_m", "median_readings", "trials", "coverage50",
                    "coverage80", ...}};
  DIR/summary.md    the same as a table.
Definitions: success = the mission reported a source (detected) within 5 m of the truth;
false convergence = declared converged and >= 5 m off (rate over the declared
convergences); coverage95 = the truth inside the final posterior's 95% credible region
(every mission with a posterior; coverage50 and coverage80 the same for those levels);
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
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np

from agent.io.args import ArgParser, choice_list
from agent.io.config import load_config
from agent.io.geo import Origin
from agent.mission import Mission
from agent.science.convergence import detect

from .executors import process_pool
from .inprocess import InProcessVehicle
from .scenario import PLUME_KINDS, PlumeTruth, Scenario, SourceCfg, TruthEnvironment, WindSchedule

FIELDS = ("seed", "rule", "truth", "src_east_m", "src_north_m", "detected", "converged",
          "est_east_m", "est_north_m", "error_m", "in50", "in80", "in95", "area95_m2",
          "n_readings",
          "max_excess", "hits", "iterations", "distance_m", "flight_s", "end_reason", "wall_s",
          "along_wind_m")
SUCCESS_M = 5.0


def one_trial(seed: int, rule: str, config: str, out: str, wind: str = "variable",
              lockstep: bool = True, truth: str = "turbulent",
              sensor_lag: tuple[float, float] = (0.0, 0.0),
              response: tuple[float, float] | None = None) -> dict:
    """One mission; returns its FIELDS row. Positions local east/north m. `sensor_lag`:
    the in-process vehicle's sensor rise and decay (s; 0, 0 = ideal); `response`: the
    agent's sensor.response (rise, decay s) instead of the config's."""
    cfg = load_config(config)
    cfg = dataclasses.replace(cfg, flight=dataclasses.replace(cfg.flight, planner=rule))
    if response is not None:
        cfg = dataclasses.replace(cfg, sensor=dataclasses.replace(
            cfg.sensor, response=dataclasses.replace(cfg.sensor.response,
                                                     rise_s=float(response[0]),
                                                     decay_s=float(response[1]))))
    rng = np.random.default_rng(seed)
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    src = SourceCfg(east_m=float(rng.uniform(e0 + 10, e1 - 10)),
                    north_m=float(rng.uniform(n0 + 10, n1 - 10)), release_rate=500.0)
    sc = Scenario(seed=seed, source=src, wind=WindSchedule(kind=wind, speed_mps=2.5),
                  plume=PlumeTruth(kind=truth))
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    veh = InProcessVehicle(env, Origin(cfg.site.origin.lat, cfg.site.origin.lon),
                           (e0 + 10, n0 + 10), speedup=20, seed=seed,
                           lockstep_s=0.1 if lockstep else None,
                           gas_rise_s=sensor_lag[0], gas_decay_s=sensor_lag[1])
    t0 = time.monotonic()
    mission = Mission(cfg, veh, Path(out) / f"{truth}-{rule}-{seed}", poll_s=0.005)
    res = asyncio.run(mission.run())
    post = mission.progress.post
    inside = dict.fromkeys(("in50", "in80", "in95"), False)
    max_excess, hits = math.nan, 0
    if post is not None:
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
             "median iterations | median flight (s) | median along-wind error (m) |",
             "|---|" + "---|" * 11]
    for rule, s in scores.items():
        lines.append(
            f"| {rule} | {s['trials']} | {s['success_rate']:.0%} | "
            f"{s['false_convergences']}/{s['converged']} ({s['false_convergence_rate']:.0%}) | "
            f"{f(s.get('coverage50'), '%.2f')} / {f(s.get('coverage80'), '%.2f')} / "
            f"{f(s['coverage95'], '%.2f')} | "
            f"{f(s['median_error_m'], '%.1f')} | {f(s['p90_error_m'], '%.1f')} | "
            f"{f(s['median_readings'], '%.0f')} | {s['detected']} | "
            f"{f(s['median_iterations'], '%.0f')} | {f(s['median_flight_s'], '%.0f')} | "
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


def main(argv: list[str] | None = None) -> int:
    ap = ArgParser(prog="sim-harness evaluate", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0-9",
                    help="trial seeds (leak position, wind, noise): e.g. 0-49 or 1,4,7")
    ap.add_argument("--rules", default="info,map", type=choice_list(("info", "map"), "rules"),
                    help="waypoint rules to score, comma separated (info, map)")
    ap.add_argument("--truth", default="turbulent", choices=PLUME_KINDS,
                    help="the in-process vehicle's ground-truth plume")
    ap.add_argument("--wind", default="variable", choices=("none", "constant", "variable"),
                    help="the truth's wind schedule (variable: the paper's, redrawn every 30 s)")
    ap.add_argument("--config", default="configs/site_default.yaml",
                    help="the agent's site config")
    ap.add_argument("--out", default=f"runs/eval-{time.strftime('%Y%m%d-%H%M%S')}",
                    help="output directory: summary.json, summary.md, trials.csv, one run "
                    "directory per trial")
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
        load_config(args.config)
    except (OSError, ValueError) as e:
        ap.error(f"--config: {e}")
    ap.out_dir(args.out)
    out = Path(args.out)
    jobs = [(s, r) for s in seeds for r in rules]
    kw = dict(config=args.config, out=str(out), wind=args.wind,
              lockstep=args.clock == "lockstep", truth=args.truth, sensor_lag=lag,
              response=response)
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
    rows.sort(key=lambda r: (r["rule"], r["seed"]))
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    scores = score_rows(rows)
    (out / "summary.json").write_text(json.dumps(scores, indent=2))
    table = summarise(scores)
    (out / "summary.md").write_text(f"# Online evaluation ({args.truth} truth, {args.wind} "
                                    f"wind, seeds {args.seeds}, sensor lag "
                                    f"{args.sensor_lag} s, response {args.response})"
                                    f"\n\n{table}\n")
    print(table)
    print(f"wrote {out / 'trials.csv'}, {out / 'summary.json'}, {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
