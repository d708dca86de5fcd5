"""Exclusion claims at the truth: in how many missions of an `evaluate` run the final
exclusion map says "a leak of min_release_rate here would have been seen (p >= 0.9)" at
the true source's cell, which released more (issue 20's table).

    python -m sim_harness.claims RUN_DIR [RUN_DIR ...] [--replay CONFIG] [--set model.K=V]

With --replay the map is recomputed from each mission's flight.jsonl with this code and
CONFIG (`agent.search.Search.replay`: the same readings and wind; the exclusion map does
not steer a mission, so a replay measures a change to it on missions already flown).

Reads RUN_DIR/trials.csv (the truth) and each mission's posterior.npz (`exclusion`,
`east`, `north`, `min_release_rate`); prints one line per run and writes
RUN_DIR/claims.json {"missions", "claimed", "claimed_undetected", "median_exclusion_at_truth",
"per_seed": {seed: exclusion at the truth}}."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def _replayed(mission: Path, cfg, e: float, n: float) -> float:
    from agent.io.flightlog import read_flightlog
    from agent.search import Search

    records, _ = read_flightlog(mission / "flight.jsonl")
    s, _ = Search.replay(cfg, records)
    g = s.post.grid
    return float(s.post.exclusion[int(np.argmin(abs(g.north - n))),
                                  int(np.argmin(abs(g.east - e)))])


def claims(run: Path, level: float = 0.9, cfg=None) -> dict:
    """The run's claims (module doc); cfg: replay each mission with this config."""
    rows = list(csv.DictReader(open(run / "trials.csv")))
    per, undetected = {}, 0
    for r in rows:
        d = run / f"{r['truth']}-{r['rule']}-{r['seed']}"
        f = d / "posterior.npz"
        if not f.exists():
            continue
        e, n = float(r["src_east_m"]), float(r["src_north_m"])
        if cfg is not None:
            v = _replayed(d, cfg, e, n)
        else:
            z = np.load(f)
            ie = int(np.argmin(abs(z["east"] - e)))
            jn = int(np.argmin(abs(z["north"] - n)))
            v = float(z["exclusion"][jn, ie])
        per[r["seed"]] = v
        undetected += v >= level and r["detected"] not in (True, "True")
    vals = list(per.values())
    return {"missions": len(vals), "claimed": int(sum(v >= level for v in vals)),
            "claimed_undetected": int(undetected),
            "median_exclusion_at_truth": float(np.median(vals)) if vals else None,
            "per_seed": per}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import dataclasses

    ap = argparse.ArgumentParser(prog="python -m sim_harness.claims",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--replay", default=None, help="config to replay the missions with")
    ap.add_argument("--set", action="append", default=[], help="model.KEY=VALUE (replay)")
    args = ap.parse_args(argv if argv is not None else sys.argv[1:])
    cfg = None
    if args.replay:
        from agent.io.config import load_config

        cfg = load_config(args.replay)
        for kv in args.set:
            key, val = kv.split("=", 1)
            sec, name = key.split(".", 1)
            part = getattr(cfg, sec)
            cfg = dataclasses.replace(cfg, **{sec: dataclasses.replace(
                part, **{name: type(getattr(part, name))(json.loads(val))})})
    for d in args.runs:
        c = claims(Path(d), cfg=cfg)
        name = "claims_replayed.json" if cfg is not None else "claims.json"
        (Path(d) / name).write_text(json.dumps(c, indent=2))
        print(f"{d}: {c['claimed']}/{c['missions']} missions claim the true source "
              f"(p >= 0.9; {c['claimed_undetected']} of them undetected), median "
              f"exclusion there {c['median_exclusion_at_truth']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def offline_hits(calib_dir: Path, cache: Path, floors: float = 4.0) -> list[dict]:
    """Per flight of a `sim-harness reliability` run: readings over `floors` sensor floors
    above the ambient estimate (sensor.ambient 'auto' of the default config), with the
    run's detection and error: 'detected where the plume was met >= 20 times' (issue 20).
    Flights from the run's cache (`--cache`)."""
    from agent.io.config import Config
    from agent.science.ogs import ambient_level

    from .reliability import SPEC, flight

    cfg = Config()
    out = []
    for r in csv.DictReader(open(calib_dir / "trials.csv")):
        meas, _ = flight(SPEC, r["truth"], int(r["seed"]), cache)
        amb = ambient_level(meas.gas, cfg.sensor)
        hits = int(np.sum(meas.gas - amb > floors * cfg.sensor.noise_floor))
        out.append({"truth": r["truth"], "seed": int(r["seed"]), "hits": hits,
                    "detected": r["detected"] in (True, "True"),
                    "error_m": float(r["error_m"])})
    return out
