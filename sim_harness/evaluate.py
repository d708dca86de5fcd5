"""Online evaluation: many seeded missions against the in-process vehicle, per waypoint rule.

`python -m sim_harness.evaluate --seeds 0-9 --rules info,map --out runs/eval` flies one
mission per (seed, rule) with a hidden source drawn uniformly inside the site (10 m from
the edges), the paper's variable wind and the turbulent truth, and writes `trials.csv`
and `summary.md` (median and 90th percentile error, success rate (error < 5 m), iterations,
metres flown, vehicle flight time). Trials run in a process pool over the cores. The
vehicle clock is lockstep by default (`--clock lockstep`: 0.1 s per call of the agent, so a
rerun gives the same table on any machine, and compute time is free); `--clock wall` runs
it at 20x wall time, where a slow or loaded machine costs the agent vehicle time.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import dataclasses
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from agent.io.config import load_config
from agent.io.geo import Origin
from agent.mission import Mission

from .inprocess import InProcessVehicle
from .scenario import Scenario, SourceCfg, TruthEnvironment, WindSchedule

FIELDS = ("seed", "rule", "src_east_m", "src_north_m", "est_east_m", "est_north_m", "error_m",
          "iterations", "distance_m", "flight_s", "area95_m2", "end_reason", "wall_s")


def one_trial(seed: int, rule: str, config: str, out: str, wind: str = "variable",
              lockstep: bool = True) -> dict:
    cfg = load_config(config)
    cfg = dataclasses.replace(cfg, flight=dataclasses.replace(cfg.flight, planner=rule))
    rng = np.random.default_rng(seed)
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    src = SourceCfg(east_m=float(rng.uniform(e0 + 10, e1 - 10)),
                    north_m=float(rng.uniform(n0 + 10, n1 - 10)), release_rate=500.0)
    sc = Scenario(seed=seed, source=src, wind=WindSchedule(kind=wind, speed_mps=2.5))
    env = TruthEnvironment(sc, cfg.east_range, cfg.north_range)
    veh = InProcessVehicle(env, Origin(cfg.site.origin.lat, cfg.site.origin.lon),
                           (e0 + 10, n0 + 10), speedup=20, seed=seed,
                           lockstep_s=0.1 if lockstep else None)
    t0 = time.monotonic()
    res = asyncio.run(Mission(cfg, veh, Path(out) / f"{rule}-{seed}", poll_s=0.005).run())
    s = res.get("source") or {"east_m": math.nan, "north_m": math.nan}
    return {"seed": seed, "rule": rule, "src_east_m": src.east_m, "src_north_m": src.north_m,
            "est_east_m": s["east_m"], "est_north_m": s["north_m"],
            "error_m": math.hypot(s["east_m"] - src.east_m, s["north_m"] - src.north_m),
            "iterations": res["iterations"], "distance_m": res["distance_flown_m"],
            "flight_s": res["flight_time_s"],
            "area95_m2": (res.get("credible_area_m2") or {}).get("95", math.nan),
            "end_reason": res["end_reason"], "wall_s": time.monotonic() - t0}


def summarise(rows: list[dict]) -> str:
    lines = ["| rule | trials | median error (m) | p90 error (m) | success (<5 m) | "
             "median iterations | median metres flown | median flight time (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for rule in sorted({r["rule"] for r in rows}):
        rr = [r for r in rows if r["rule"] == rule]
        err = np.array([r["error_m"] for r in rr])
        it, dist, fl = (float(np.median([r[k] for r in rr]))
                        for k in ("iterations", "distance_m", "flight_s"))
        lines.append(f"| {rule} | {len(rr)} | {np.median(err):.1f} | "
                     f"{np.percentile(err, 90):.1f} | {np.mean(err < 5):.0%} | "
                     f"{it:.0f} | {dist:.0f} | {fl:.0f} |")
    return "\n".join(lines)


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_harness.evaluate", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--rules", default="info,map")
    ap.add_argument("--wind", default="variable", choices=("none", "constant", "variable"))
    ap.add_argument("--config", default="configs/site_default.yaml")
    ap.add_argument("--out", default=f"runs/eval-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--clock", default="lockstep", choices=("lockstep", "wall"),
                    help="vehicle clock: lockstep (0.1 s per agent call: reproducible, "
                         "compute is free) or wall (20x wall time: compute costs time)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(s, r) for s in _seeds(args.seeds) for r in args.rules.split(",")]
    with ProcessPoolExecutor(args.workers) as ex:
        futs = [ex.submit(one_trial, s, r, args.config, str(out), args.wind,
                          args.clock == "lockstep") for s, r in jobs]
        rows = [f.result() for f in futs]
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    table = summarise(rows)
    (out / "summary.md").write_text(f"# Online evaluation ({args.wind} wind, seeds "
                                    f"{args.seeds})\n\n{table}\n")
    print(table)
    print(f"wrote {out / 'trials.csv'}, {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
