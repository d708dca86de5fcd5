"""Offline: the sensor's lag, ignored or modelled (`sensor.response`).

    sim-harness exp-lag --truth exact,turbulent --seeds 1000-1009 --out docs/results/lag-offline

Experiment 1's lawnmower flights (`experiments.FULL`: 16 waypoints over 80 m x 45 m, 32 s
hovers at 2 Hz, 3 m/s legs, the paper's variable wind 2.5 m/s, 10% noise, release 500, a
hidden source per seed), flown by `synth.synth_flight_lagged`: the sensor's element meets
the true concentration along the whole path (legs included, 10 Hz) through a first-order
response (`vehicle.gas.SensorLag`), the readings at the hovers (`--leg-readings`: on the
legs too, at the sensor's rate). Per (truth, seed), three
trials, each localized offline (`agent.localize.localize`, the default config at the spec's
1 m cell) with the true wind sampled at 1 Hz and the legs' positions (5 Hz) as the path:
  ideal    an ideal sensor (no lag), the model with sensor.response 0;
  ignored  a MOX-like sensor (rise 3 s, decay 16 s), the model with sensor.response 0;
  modelled the same readings, the model with sensor.response {rise_s: 3, decay_s: 16}.
Truths: 'exact' (the model's own physics: Gaussian puffs in the wind, the model's
diffusivity; `scenario.EXACT`) and 'turbulent' (Stam's turbulent solver, BFECC).

Per trial: the MAP error (m), the signed along-wind error (m; the error projected on the
mean wind over the flight, + = the estimate downwind of the truth), the truth's cell in the
95% credible region, and the log score: log2 of the posterior mass in the 3 x 3 m square
of cells about the truth's cell over a flat prior's (9 cells / all cells), in bits (a
local definition: no shared log-score function existed on this branch).
Outputs in --out: trials.csv, summary.md, summary.json.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import numpy as np

from agent.io.config import config_from_dict
from agent.science.wind import WindSeries

from .executors import process_pool
from .experiments import FULL, hidden_source, model_config
from .scenario import ALL_KINDS, Scenario, SensorTruth, SourceCfg, WindSchedule
from .synth import lawnmower, synth_flight_lagged

SPEC = dataclasses.replace(FULL, experiments=(1,), methods=("ogs-map",))
CONDITIONS = ("ideal", "ignored", "modelled")
MOX = (3.0, 16.0)
FIELDS = ("truth", "seed", "condition", "src_east_m", "src_north_m", "est_east_m",
          "est_north_m", "error_m", "along_wind_m", "in95", "area95_m2", "log_score_bits",
          "n_readings", "fit_s")


def log_score(post, src: tuple[float, float]) -> float:
    """log2 of the posterior mass in the 3 x 3 cells about the truth's cell over a flat
    prior's mass there (bits gained over knowing nothing)."""
    g = post.grid
    jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
    p = post.posterior
    js, is_ = slice(max(jn - 1, 0), jn + 2), slice(max(ie - 1, 0), ie + 2)
    mass = float(p[js, is_].sum() / p.sum())
    flat = p[js, is_].size / p.size
    return math.log2(max(mass, 1e-300) / flat)


def trial(truth: str, seed: int, spec=SPEC, leg_readings: bool = False) -> list[dict]:
    """The three conditions of one (truth, seed): rows of trials.csv. `leg_readings`: the
    sensor also read on the legs (`synth_flight_lagged`), not only in the hovers."""
    from agent.localize import localize

    src = hidden_source(spec, seed)
    wps = lawnmower(spec.east_range, spec.north_range, spec.n_east, spec.n_north)
    rows = []
    flights = {}
    for cond in CONDITIONS:
        rise, decay = (0.0, 0.0) if cond == "ideal" else MOX
        if (rise, decay) not in flights:
            sc = Scenario(seed=seed, source=SourceCfg(*src, release_rate=spec.release_rate),
                          wind=WindSchedule(kind=spec.wind_kind,
                                            speed_mps=spec.wind_speed_mps),
                          sensor=SensorTruth(noise_fraction=spec.noise_fraction),
                          plume=dataclasses.replace(spec.plume, kind=truth))
            meas, path, env = synth_flight_lagged(sc, spec.east_range, spec.north_range, wps,
                                                  hover_s=spec.hover_s,
                                                  speed_mps=spec.speed_mps, rise_s=rise,
                                                  decay_s=decay, leg_readings=leg_readings)
            tw = np.arange(meas.t_s[0] - 700.0, meas.t_s[-1] + 1.0, 1.0)
            w = np.array([env.wind(float(x)) for x in tw])
            flights[(rise, decay)] = (meas, path, WindSeries.from_samples(tw, w[:, 0],
                                                                          w[:, 1]))
        meas, path, wind = flights[(rise, decay)]
        cfg = model_config(spec)
        if cond == "modelled":
            cfg = config_from_dict({**cfg.to_dict(), "sensor": {
                **cfg.to_dict()["sensor"], "response": {"rise_s": MOX[0],
                                                        "decay_s": MOX[1]}}})
        t0 = time.perf_counter()
        post, _ = localize(meas, cfg, wind=wind, path=path)
        fit_s = time.perf_counter() - t0
        we, wn = float(np.mean(meas.wind_east_mps)), float(np.mean(meas.wind_north_mps))
        sp = math.hypot(we, wn) or 1.0
        de, dn = post.map_east_m - src[0], post.map_north_m - src[1]
        g = post.grid
        jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
        rows.append({"truth": truth, "seed": seed, "condition": cond, "src_east_m": src[0],
                     "src_north_m": src[1], "est_east_m": post.map_east_m,
                     "est_north_m": post.map_north_m, "error_m": math.hypot(de, dn),
                     "along_wind_m": (de * we + dn * wn) / sp,
                     "in95": bool(post.credible_mask(0.95)[jn, ie]),
                     "area95_m2": post.area95_m2, "log_score_bits": log_score(post, src),
                     "n_readings": len(meas), "fit_s": fit_s})
    return rows


def summarise(rows: list[dict]) -> dict:
    out: dict = {}
    for truth in dict.fromkeys(r["truth"] for r in rows):
        for cond in CONDITIONS:
            rr = [r for r in rows if r["truth"] == truth and r["condition"] == cond]
            if not rr:
                continue
            err = np.array([r["error_m"] for r in rr])
            ls = np.array([r["log_score_bits"] for r in rr])
            out.setdefault(truth, {})[cond] = {
                "trials": len(rr), "median_error_m": float(np.median(err)),
                "p90_error_m": float(np.percentile(err, 90)),
                "median_along_wind_m": float(np.median([r["along_wind_m"] for r in rr])),
                "in95": float(np.mean([r["in95"] for r in rr])),
                "median_log_score_bits": float(np.median(ls)),
                "worst_log_score_bits": float(ls.min()),
                "median_area95_m2": float(np.median([r["area95_m2"] for r in rr]))}
    return out


def table(summary: dict) -> str:
    lines = ["| truth | sensor / model | trials | median error | p90 error | median along-wind "
             "| truth in 95% | median log score | worst log score | median 95% area |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    names = {"ideal": "ideal / response 0", "ignored": "MOX 3/16 s / response 0",
             "modelled": "MOX 3/16 s / response 3/16 s"}
    for truth, conds in summary.items():
        for cond, s in conds.items():
            lines.append(f"| {truth} | {names[cond]} | {s['trials']} | "
                         f"{s['median_error_m']:.2f} m | {s['p90_error_m']:.1f} m | "
                         f"{s['median_along_wind_m']:+.2f} m | {s['in95']:.0%} | "
                         f"{s['median_log_score_bits']:+.2f} bits | "
                         f"{s['worst_log_score_bits']:+.2f} bits | "
                         f"{s['median_area95_m2']:.0f} m^2 |")
    return "\n".join(lines)


def read_trials(paths) -> list[dict]:
    """Rows of trials.csv files, typed."""
    rows = []
    for p in paths:
        with open(p, newline="") as fh:
            for r in csv.DictReader(fh):
                rows.append({**r, **{k: float(r[k]) for k in (
                    "error_m", "along_wind_m", "area95_m2", "log_score_bits")},
                    "seed": int(r["seed"]), "in95": r["in95"] == "True"})
    return rows


def write_summary(paths, out: Path) -> int:
    """summary.md and summary.json of the merged trials."""
    rows = read_trials(paths)
    summary = summarise(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    seeds = sorted({r["seed"] for r in rows})
    (out / "summary.md").write_text(
        f"# The sensor's lag offline\n\nSeeds {seeds[0]}-{seeds[-1]} (per truth: "
        + ", ".join(f"{t} {len({r['seed'] for r in rows if r['truth'] == t})}"
                    for t in summary) + f"); merged from {', '.join(map(str, paths))}."
        f"\n\n{table(summary)}\n")
    print(table(summary))
    return 0


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim-harness exp-lag",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--truth", default="exact,turbulent",
                    help=f"comma-separated plume kinds ({', '.join(ALL_KINDS)})")
    ap.add_argument("--seeds", default="1000-1009", help="e.g. 1000-1009 or 3,5")
    ap.add_argument("--out", default=f"runs/exp-lag-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--leg-readings", action="store_true",
                    help="the sensor also read on the legs (at its rate), not only in the "
                         "hovers")
    ap.add_argument("--summarise", nargs="+", metavar="TRIALS_CSV",
                    help="only merge these trials.csv files into --out's summary")
    args = ap.parse_args(argv)
    if args.summarise:
        return write_summary(args.summarise, Path(args.out))
    truths = [t for t in args.truth.split(",") if t]
    bad = [t for t in truths if t not in ALL_KINDS]
    if bad:
        ap.error(f"--truth: unknown {bad}; choose from {', '.join(ALL_KINDS)}")
    try:
        seeds = _seeds(args.seeds)
    except ValueError:
        ap.error(f"--seeds: got {args.seeds!r}; expected e.g. 1000-1009 or 3,5")
    jobs = [(t, s) for t in truths for s in seeds]
    t0 = time.perf_counter()
    rows: list[dict] = []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        fh = stack.enter_context(open(out / "trials.csv", "w", newline=""))  # as they end
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        run = functools.partial(trial, spec=SPEC, leg_readings=args.leg_readings)
        results = (stack.enter_context(process_pool(args.workers)).map(
            run, *zip(*jobs, strict=True)) if args.workers > 1 else
            (run(t, s) for t, s in jobs))
        for i, ((t, s), rr) in enumerate(zip(jobs, results, strict=True)):
            rows += rr
            w.writerows(rr)
            fh.flush()
            print(f"[{i + 1}/{len(jobs)}] {t} seed {s}: " + ", ".join(
                f"{r['condition']} {r['error_m']:.1f} m {r['log_score_bits']:+.1f} b"
                for r in rr), flush=True)
    summary = summarise(rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    tab = table(summary)
    (out / "summary.md").write_text(
        f"# The sensor's lag offline\n\nSeeds {args.seeds}; `sim-harness exp-lag --truth "
        f"{args.truth} --seeds {args.seeds}`; {time.perf_counter() - t0:.0f} s.\n\n{tab}\n")
    print(tab)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
