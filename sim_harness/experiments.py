"""Offline experiments of issue 4: every method on the same recorded flights.

    python -m sim_harness.experiments offline --quick --out runs/exp-quick
    python -m sim_harness.experiments offline --full  --out runs/exp-full [--workers 2]

Experiment 1 (like the paper's 13 offline flights): a 16-waypoint lawnmower over
80 m x 45 m, ~10-minute flights (32 s hovers at 2 Hz, 3 m/s legs), a hidden source drawn
uniformly 10 m inside the site from the seed, the paper's variable wind (2.5 m/s, direction
pi +- pi/2 redrawn every 30 s), 10% multiplicative sensor noise, the turbulent truth plume;
the localization error of every method in `methods.NAMES` (quick mode: one BO variant,
'bo-lcb3', stands for the six).

Experiment 4 (sensitivity of OGS, rule 'map'; offline the rules give the same estimate):
the same flights, with the recorded wind scaled x0.5..x2 or rotated by up to pi/6 (exactly
`synth_flight`'s `wind_error`, applied to the recorded wind columns: `perturb_wind`), or
the model's diffusivity scaled x0.5..x2.

Trials run through a `concurrent.futures` executor: first one flight per seed, then one
trial per (experiment, condition, seed, method). Default: a ProcessPoolExecutor over the
cores; `--scheduler tcp://HOST:8786` (or `run(spec, out, executor=...)` with
`distributed.Client(addr).get_executor()`) runs the same trials on a Dask cluster, whose
workers must be able to import this project (tested with a LocalCluster on 127.0.0.1).
Seeds are fixed, so a rerun gives the same errors (wall times differ).

Outputs in --out: `trials.csv` (every trial) and `summary.md` (experiment x method/condition:
trials, median and 90th-percentile error, success rate (error < 5 m), median fit time).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import time
from collections.abc import Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.config import Config, config_from_dict
from agent.measurements import Measurements

from .methods import NAMES, Site, make
from .scenario import PlumeTruth, Scenario, SensorTruth, SourceCfg, WindSchedule
from .synth import lawnmower, synth_flight

FIELDS = ("experiment", "condition", "factor", "seed", "method", "src_east_m", "src_north_m",
          "est_east_m", "est_north_m", "error_m", "n_readings", "flight_s", "fit_s", "error")
SUCCESS_M = 5.0


@dataclass(frozen=True)
class OfflineSpec:
    """Everything that defines a run; equal specs give equal error tables."""

    seeds: tuple[int, ...] = (0, 1, 2)
    methods: tuple[str, ...] = tuple(n for n in NAMES if not n.startswith("bo-")) + ("bo-lcb3",)
    east_range: tuple[float, float] = (0.0, 80.0)
    north_range: tuple[float, float] = (0.0, 45.0)
    n_east: int = 4
    n_north: int = 4
    hover_s: float = 32.0
    speed_mps: float = 3.0
    edge_m: float = 10.0  # hidden source at least this far inside the site
    release_rate: float = 500.0
    wind_kind: str = "variable"
    wind_speed_mps: float = 2.5
    noise_fraction: float = 0.1
    plume: PlumeTruth = field(default_factory=PlumeTruth)
    cell_m: float = 2.0  # model cell, candidate spacing and map cell of every method
    bo_budget: int = 10
    bo_n_init: int = 5
    bo_restarts: int = 0
    dmv_cell_m: float | None = None  # None: the site's cell (the paper: 0.2)
    experiments: tuple[int, ...] = (1, 4)
    # experiment 4: (kind, factor); kinds wind_speed (x), wind_dir (+rad), diffusivity (x)
    sensitivity: tuple[tuple[str, float], ...] = (
        ("wind_speed", 0.5), ("wind_speed", 2.0), ("wind_dir", math.pi / 12),
        ("wind_dir", math.pi / 6), ("diffusivity", 0.5), ("diffusivity", 2.0))


QUICK = OfflineSpec()
FULL = OfflineSpec(
    seeds=tuple(range(20)), methods=NAMES, cell_m=1.0, bo_budget=30, bo_restarts=2,
    dmv_cell_m=0.2,
    sensitivity=tuple([("wind_speed", f) for f in (0.5, 0.71, 1.41, 2.0)]
                      + [("wind_dir", a) for a in (math.pi / 24, math.pi / 12, math.pi / 8,
                                                   math.pi / 6)]
                      + [("diffusivity", f) for f in (0.5, 0.71, 1.41, 2.0)]))


def model_config(spec: OfflineSpec, diffusivity_factor: float = 1.0) -> Config:
    base = Config().model.diffusivity_m2ps
    return config_from_dict({
        "site": {"east_m": list(spec.east_range), "north_m": list(spec.north_range)},
        "model": {"cell_m": spec.cell_m, "candidate_spacing_m": spec.cell_m,
                  "diffusivity_m2ps": base * diffusivity_factor},
        "flight": {"start_waypoints": [[spec.east_range[0] + spec.edge_m,
                                        spec.north_range[0] + spec.edge_m]]}})


def hidden_source(spec: OfflineSpec, seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    (e0, e1), (n0, n1), d = spec.east_range, spec.north_range, spec.edge_m
    return float(rng.uniform(e0 + d, e1 - d)), float(rng.uniform(n0 + d, n1 - d))


def make_flight(spec: OfflineSpec, seed: int) -> tuple[Measurements, tuple[float, float], float]:
    """One recorded flight: (measurements, true source, wall seconds)."""
    t0 = time.perf_counter()
    src = hidden_source(spec, seed)
    sc = Scenario(seed=seed, source=SourceCfg(*src, release_rate=spec.release_rate),
                  wind=WindSchedule(kind=spec.wind_kind, speed_mps=spec.wind_speed_mps),
                  sensor=SensorTruth(noise_fraction=spec.noise_fraction), plume=spec.plume)
    wps = lawnmower(spec.east_range, spec.north_range, spec.n_east, spec.n_north)
    meas, _ = synth_flight(sc, spec.east_range, spec.north_range, wps, hover_s=spec.hover_s,
                           speed_mps=spec.speed_mps)
    return meas, src, time.perf_counter() - t0


def perturb_wind(meas: Measurements, scale: float = 1.0, rot_rad: float = 0.0) -> Measurements:
    """The recorded wind columns as `synth_flight(wind_error=(scale, rot_rad))` writes them
    (same formula; the attitude columns and readings are untouched by wind_error)."""
    c, s = math.cos(rot_rad), math.sin(rot_rad)
    we, wn = meas.wind_east_mps, meas.wind_north_mps
    return dataclasses.replace(meas, wind_east_mps=scale * (c * we + s * wn),
                               wind_north_mps=scale * (-s * we + c * wn))


def method_kwargs(name: str, spec: OfflineSpec, cfg: Config, seed: int) -> dict:
    if name.startswith("ogs"):
        return {"cfg": cfg}
    if name.startswith("bo-"):
        return {"cfg": cfg, "budget": spec.bo_budget, "n_init": spec.bo_n_init,
                "n_restarts": spec.bo_restarts, "seed": seed}
    if name in ("kernel-dmv", "td-kernel-dmvw"):
        return {"cfg": cfg, "cell_m": spec.dmv_cell_m}
    if name == "gp":
        return {"cfg": cfg, "seed": seed}
    return {"cfg": cfg}


def run_trial(spec: OfflineSpec, experiment: int, condition: str, factor: float, seed: int,
              method: str, meas: Measurements, src: tuple[float, float]) -> dict:
    """Fit one method to one flight (perturbed per `condition`); never raises: a failure is
    a row with NaN error and the exception text."""
    row = {"experiment": experiment, "condition": condition, "factor": factor, "seed": seed,
           "method": method, "src_east_m": src[0], "src_north_m": src[1],
           "n_readings": len(meas), "flight_s": float(meas.t_s[-1] - meas.t_s[0]),
           "est_east_m": math.nan, "est_north_m": math.nan, "error_m": math.nan, "error": ""}
    dfac = factor if condition == "diffusivity" else 1.0
    if condition == "wind_speed":
        meas = perturb_wind(meas, scale=factor)
    elif condition == "wind_dir":
        meas = perturb_wind(meas, rot_rad=factor)
    cfg = model_config(spec, dfac)
    site = Site(spec.east_range, spec.north_range, spec.cell_m)
    t0 = time.perf_counter()
    try:
        m = make(method, **method_kwargs(method, spec, cfg, seed)).fit(meas, site)
        e, n = m.source()
        row.update(est_east_m=float(e), est_north_m=float(n),
                   error_m=float(math.hypot(e - src[0], n - src[1])))
    except Exception as exc:  # report, don't lose the whole sweep
        row["error"] = f"{type(exc).__name__}: {exc}"[:200]
    row["fit_s"] = time.perf_counter() - t0
    return row


def trial_plan(spec: OfflineSpec) -> list[tuple[int, str, float, str]]:
    """(experiment, condition, factor, method) for each seed."""
    plan: list[tuple[int, str, float, str]] = []
    if 1 in spec.experiments:
        plan += [(1, "baseline", 1.0, m) for m in spec.methods]
    if 4 in spec.experiments:
        plan += [(4, "baseline", 1.0, "ogs-map")]
        plan += [(4, kind, f, "ogs-map") for kind, f in spec.sensitivity]
    return plan


def run(spec: OfflineSpec, out: str | Path | None = None, executor: Executor | None = None,
        workers: int | None = None, log=print) -> list[dict]:
    """Run the spec's experiments through `executor` (default: a process pool of `workers`,
    default the cores); write trials.csv and summary.md into `out` if given."""
    own = executor is None
    ex = executor or ProcessPoolExecutor(workers or os.cpu_count() or 1)
    t0 = time.perf_counter()
    try:
        fl = {s: ex.submit(make_flight, spec, s) for s in spec.seeds}
        flights = {s: f.result() for s, f in fl.items()}
        t_fl = time.perf_counter() - t0
        log(f"{len(flights)} flights in {t_fl:.1f} s "
            f"(each {np.mean([f[2] for f in flights.values()]):.1f} s)")
        futs = [ex.submit(run_trial, spec, exp, cond, fac, s, m, flights[s][0], flights[s][1])
                for s in spec.seeds for exp, cond, fac, m in trial_plan(spec)]
        rows = [f.result() for f in futs]
    finally:
        if own:
            ex.shutdown()
    wall = time.perf_counter() - t0
    log(f"{len(rows)} trials, {wall:.1f} s in all")
    if out is not None:
        write(rows, spec, Path(out), wall)
    return rows


def _cond_label(cond: str, factor: float) -> str:
    if cond == "baseline":
        return "baseline"
    if cond == "wind_dir":
        return f"wind direction +pi/{math.pi / factor:.0f}"
    return f"{cond.replace('_', ' ')} x{factor:g}"


def summarise(rows: Sequence[dict]) -> str:
    lines = ["| experiment | method | condition | trials | failed | median error (m) | "
             "p90 error (m) | success (<5 m) | median fit time (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r["experiment"], r["method"], r["condition"], r["factor"])
                              for r in rows))
    for exp, meth, cond, fac in keys:
        rr = [r for r in rows if (r["experiment"], r["method"], r["condition"], r["factor"])
              == (exp, meth, cond, fac)]
        err = np.array([float(r["error_m"]) for r in rr])
        ok = np.isfinite(err)
        good = err[ok]
        med = f"{np.median(good):.1f}" if ok.any() else "-"
        p90 = f"{np.percentile(good, 90):.1f}" if ok.any() else "-"
        succ = np.mean(np.where(ok, err, np.inf) < SUCCESS_M)
        fit = np.median([float(r["fit_s"]) for r in rr])
        lines.append(f"| {exp} | {meth} | {_cond_label(cond, float(fac))} | {len(rr)} | "
                     f"{int((~ok).sum())} | {med} | {p90} | {succ:.0%} | {fit:.2f} |")
    return "\n".join(lines)


def write(rows: Sequence[dict], spec: OfflineSpec, out: Path, wall_s: float) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    (out / "summary.md").write_text(
        f"# Offline experiments {list(spec.experiments)}\n\n"
        f"Seeds {list(spec.seeds)}; {spec.n_east * spec.n_north}-waypoint lawnmower over "
        f"{spec.east_range[1] - spec.east_range[0]:g} m x "
        f"{spec.north_range[1] - spec.north_range[0]:g} m, {spec.hover_s:g} s hovers, "
        f"{spec.wind_kind} wind {spec.wind_speed_mps:g} m/s, "
        f"{spec.noise_fraction:.0%} noise; model/map cell {spec.cell_m:g} m. "
        f"Experiment 4 is OGS (rule map) with the recorded wind or the model's diffusivity "
        f"perturbed. Wall time {wall_s:.0f} s.\n\n{summarise(rows)}\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_harness.experiments",
                                 description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("offline", help="experiments 1 (all methods) and 4 (OGS sensitivity)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="3 seeds, 2 m cells (default)")
    mode.add_argument("--full", action="store_true", help="20 seeds, 1 m cells, every BO")
    p.add_argument("--out", default=f"runs/exp-{time.strftime('%Y%m%d-%H%M%S')}")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    p.add_argument("--experiments", default=None, help="e.g. 1 or 1,4 (default: both)")
    p.add_argument("--seeds", default=None, help="override, e.g. 0-9 or 0,3,5")
    p.add_argument("--methods", default=None, help="override, comma-separated (see NAMES)")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (needs dask[distributed]); default: local pool")
    args = ap.parse_args(argv)
    spec = FULL if args.full else QUICK
    if args.experiments:
        spec = dataclasses.replace(spec, experiments=tuple(
            int(x) for x in args.experiments.split(",")))
    if args.seeds:
        a, _, b = args.seeds.partition("-")
        seeds = range(int(a), int(b) + 1) if b else (int(x) for x in args.seeds.split(","))
        spec = dataclasses.replace(spec, seeds=tuple(seeds))
    if args.methods:
        bad = [m for m in args.methods.split(",") if m not in NAMES]
        if bad:
            ap.error(f"unknown methods {bad}; one of {', '.join(NAMES)}")
        spec = dataclasses.replace(spec, methods=tuple(args.methods.split(",")))
    if args.scheduler:
        from distributed import Client

        with Client(args.scheduler) as client:
            rows = run(spec, args.out, executor=client.get_executor())
    else:
        rows = run(spec, args.out, workers=args.workers)
    print(summarise(rows))
    print(f"wrote {Path(args.out) / 'trials.csv'}, {Path(args.out) / 'summary.md'}")
    return 0 if all(math.isfinite(float(r["error_m"])) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
