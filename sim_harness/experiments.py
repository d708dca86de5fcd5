"""Offline experiments: every method on the same recorded flights.

    sim-harness experiments offline --quick --out runs/exp-quick
    sim-harness experiments offline --full  --out runs/exp-full [--workers 2]
    sim-harness experiments offline --quick --experiments 3,5 --out runs/exp35

The flights (experiment 1's setup, shared by all): a 16-waypoint lawnmower over 80 m x 45 m,
~10-minute flights (32 s hovers at 2 Hz, 3 m/s legs), a hidden source drawn uniformly 10 m
inside the site from the seed, the paper's variable wind (2.5 m/s, direction pi +- pi/2
redrawn every 30 s), 10% multiplicative sensor noise, the turbulent truth plume
(`scenario.PlumeTruth`). Positions local east/north metres, wind (east, north) m/s toward.

Experiment 1 (like the paper's 13 offline flights): the localization error of every method
in `methods.NAMES` (quick mode: one BO variant, 'bo-lcb3', stands for the six).

Experiment 3 (BO vs OGS, the paper's "OGS up to 20x faster"): at each model cell in
`exp3_cells` (the model cell = OGS's candidate spacing = BO's lattice spacing), OGS (rule
map) scores its whole candidate grid (80 m x 45 m / cell^2 locations) from ONE simulation;
each BO variant in `exp3_bo` evaluates `exp3_budget` locations (default 30) at one
simulation each (`methods.bayesopt`, the fair 'site' domain). Reported per (method, cell):
location samples, simulations, error, fit time and the time ratio BO/OGS (median over seeds
of the per-seed ratio).

Experiment 4 (sensitivity of OGS, rule 'map'; offline the rules give the same estimate),
each on the same flights with one thing changed (`sensitivity` = (kind, factor) pairs):
  wind_speed x f, wind_dir + f rad: the recorded wind scaled / rotated (exactly
    `synth_flight`'s `wind_error`, applied to the recorded wind columns: `perturb_wind`);
  diffusivity x f: the model's diffusivity;
  release x f: the TRUE release rate (a new flight, same seed: same wind, turbulence and
    noise draws), the model unchanged. OGS fits the release rate per candidate (a_j >= 0),
    so the model's own release is not a parameter; what a different release changes is the
    signal against the sensor's 2 ppm floor (the paper's normalised readings made release
    irrelevant by construction);
  release_bound x f: the model's prior bound on the release rate (model.max_release_rate,
    default 1e5, effectively unbounded) set to f x the true rate: f < 1 is a prior that
    excludes the truth;
  grid f: the model cell and candidate spacing set to f metres (the paper: best at 1 cell
    per 16 m^2, i.e. 4 m).
Plot: sensitivity.png (median error and interquartile range vs factor, one panel per kind).

Experiment 5 (model mismatch): experiment 1's flights and methods with each truth plume in
`truths` (`scenario.PLUME_KINDS`): 'turbulent' (Stam's full velocity step with turbulence,
BFECC density advection; = experiment 1), 'semi_lagrangian' (the same with Stam's plain
density step: more, direction-dependent numerical diffusion), 'filament' (Farrell et al.
2002 puffs with a meandering wind, `sim_harness.puff`; shares no code with the model).

Trials run through a `concurrent.futures` executor: first one flight per (seed, truth,
release), then one fit per distinct (seed, method, setup); a trial that two experiments share
(e.g. experiment 5's turbulent truth = experiment 1) is fitted once and reported in both.
Default: a ProcessPoolExecutor over the cores; `--scheduler tcp://HOST:8786` (or
`run(spec, out, executor=...)` with `distributed.Client(addr).get_executor()`) runs the same
trials on a Dask cluster, whose workers must be able to import this project (tested with a
LocalCluster on 127.0.0.1). Seeds are fixed, so a rerun gives the same errors (wall times
differ; fit times are measured with the other workers busy).

Outputs in --out: `trials.csv` (every trial), `summary.md` (a section per experiment:
trials, median and 90th-percentile error, success rate (error < 5 m), median fit time;
experiment 3 adds sample counts and the time ratio), `sensitivity.png` (experiment 4) and
`bo_vs_ogs.png` (experiment 3).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.io.args import ArgParser, choice_list, parse_seeds, progress
from agent.io.config import Config, config_from_dict
from agent.io.measurements import Measurements

from .executors import cluster, process_pool
from .methods import NAMES, BayesOptMethod, OGSMethod, Site, make
from .scenario import (
    PLUME_KINDS,
    PlumeTruth,
    Scenario,
    SensorTruth,
    SourceCfg,
    WindSchedule,
)
from .synth import lawnmower, synth_flight, synth_flight_lagged

FIELDS = ("experiment", "condition", "factor", "seed", "method", "truth", "cell_m",
          "src_east_m", "src_north_m", "est_east_m", "est_north_m", "error_m", "n_readings",
          "flight_s", "fit_s", "n_locations", "n_simulations", "release_true", "release_est",
          "error")
SUCCESS_M = 5.0
BO_NAMES = tuple(n for n in NAMES if n.startswith("bo-"))
#: experiment 4 kinds; multiplicative ones are factors of the baseline (1 = unperturbed)
SENSITIVITY_KINDS = ("wind_speed", "wind_dir", "diffusivity", "release", "release_bound",
                     "grid")
TITLES = {1: "every method on the recorded flights",
          3: "BO vs OGS: compute time and error for a budget of location samples",
          4: "sensitivity of OGS (rule map)",
          5: "model mismatch: truth plumes from other models"}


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
    release_rate: float = 500.0  # true release, sensor units * m^2/s
    wind_kind: str = "variable"
    wind_speed_mps: float = 2.5
    noise_fraction: float = 0.1
    leg_readings: bool = False  # the sensor read on the legs too, not only in the hovers
    plume: PlumeTruth = field(default_factory=PlumeTruth)  # the truth of experiments 1, 3, 4
    cell_m: float = 2.0  # model cell, candidate spacing and map cell of every method
    bo_budget: int = 10
    bo_n_init: int = 5
    bo_restarts: int = 0
    dmv_cell_m: float | None = None  # None: the site's cell (the paper: 0.2)
    experiments: tuple[int, ...] = (1, 3, 4, 5)
    # experiment 3: model cells (m), the BO variants and their budget (evaluations)
    exp3_cells: tuple[float, ...] = (2.0, 1.0)
    exp3_bo: tuple[str, ...] = ("bo-lcb3",)
    exp3_budget: int = 30
    # experiment 4: (kind, factor), kinds in SENSITIVITY_KINDS (see the module docstring)
    sensitivity: tuple[tuple[str, float], ...] = (
        ("wind_speed", 0.5), ("wind_speed", 2.0), ("wind_dir", math.pi / 12),
        ("wind_dir", math.pi / 6), ("diffusivity", 0.5), ("diffusivity", 2.0),
        ("release", 0.5), ("release", 2.0), ("release_bound", 0.5), ("release_bound", 2.0),
        ("grid", 0.5), ("grid", 1.0), ("grid", 2.0), ("grid", 4.0))
    # experiment 5: truth plume kinds (scenario.PLUME_KINDS) and methods (None: `methods`)
    truths: tuple[str, ...] = PLUME_KINDS
    exp5_methods: tuple[str, ...] | None = None


QUICK = OfflineSpec()
# 10 seeds, every BO variant in experiment 1 and one in experiment 5: ~35 min on 2 cores
FULL = OfflineSpec(
    seeds=tuple(range(10)), methods=NAMES, cell_m=1.0, bo_budget=30, bo_restarts=1,
    exp5_methods=tuple(n for n in NAMES if n not in BO_NAMES) + ("bo-lcb3",),
    dmv_cell_m=0.2, exp3_cells=(2.0, 1.0, 0.5),
    sensitivity=tuple([("wind_speed", f) for f in (0.5, 0.71, 1.41, 2.0)]
                      + [("wind_dir", a) for a in (math.pi / 24, math.pi / 12, math.pi / 8,
                                                   math.pi / 6)]
                      + [("diffusivity", f) for f in (0.5, 0.71, 1.41, 2.0)]
                      + [("release", f) for f in (0.25, 0.5, 2.0, 4.0)]
                      + [("release_bound", f) for f in (0.25, 0.5, 1.0, 2.0)]
                      + [("grid", c) for c in (0.5, 1.0, 2.0, 4.0)]))


@dataclass(frozen=True)
class Setup:
    """What one trial changes from the spec: the flight it fits (truth kind, true release
    x release_factor) and the model it fits with. Trials with equal (seed, method, Setup)
    are the same computation."""

    truth: str
    cell_m: float  # model cell and candidate spacing (m)
    bo_budget: int
    release_factor: float = 1.0
    wind_scale: float = 1.0
    wind_rot_rad: float = 0.0
    diffusivity_factor: float = 1.0
    release_bound_factor: float | None = None  # None: the config's max_release_rate

    @property
    def flight(self) -> tuple[str, float]:
        return self.truth, self.release_factor


def setup_for(spec: OfflineSpec, experiment: int, condition: str, factor: float,
              method: str = "") -> Setup:
    """The Setup of a trial (see the module docstring for each experiment); the BO budget
    of a method other than BO is the spec's (unused, so that equal fits compare equal)."""
    base = Setup(truth=spec.plume.kind, cell_m=spec.cell_m, bo_budget=spec.bo_budget)
    if experiment == 1 or condition == "baseline":
        return base
    if experiment == 3:
        budget = spec.exp3_budget if method.startswith("bo-") else spec.bo_budget
        return dataclasses.replace(base, cell_m=float(factor), bo_budget=budget)
    if experiment == 5:
        if condition not in PLUME_KINDS:
            raise ValueError(f"experiment 5: truth must be one of {PLUME_KINDS}")
        return dataclasses.replace(base, truth=condition)
    if experiment == 4:
        f = float(factor)
        change = {"wind_speed": {"wind_scale": f}, "wind_dir": {"wind_rot_rad": f},
                  "diffusivity": {"diffusivity_factor": f}, "release": {"release_factor": f},
                  "release_bound": {"release_bound_factor": f}, "grid": {"cell_m": f}}
        if condition not in change:
            raise ValueError(f"experiment 4: kind must be one of {SENSITIVITY_KINDS}")
        return dataclasses.replace(base, **change[condition])
    raise ValueError(f"no experiment {experiment}")


def model_config(spec: OfflineSpec, diffusivity_factor: float = 1.0, cell_m: float | None = None,
                 max_release_rate: float | None = None, model: dict | None = None) -> Config:
    """The agent's config for the spec's site, with the model cell (= candidate spacing, m),
    diffusivity factor and release-rate bound (sensor units * m^2/s) of a trial, and any
    further `model` keys."""
    base = Config().model
    cell = spec.cell_m if cell_m is None else cell_m
    keys = {"cell_m": cell, "candidate_spacing_m": cell,
            "diffusivity_m2ps": base.diffusivity_m2ps * diffusivity_factor}
    if max_release_rate is not None:
        keys["max_release_rate"] = max_release_rate
    return config_from_dict({
        "site": {"east_m": list(spec.east_range), "north_m": list(spec.north_range)},
        "model": {**keys, **(model or {})},
        "flight": {"start_waypoints": [[spec.east_range[0] + spec.edge_m,
                                        spec.north_range[0] + spec.edge_m]]}})


def hidden_source(spec: OfflineSpec, seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    (e0, e1), (n0, n1), d = spec.east_range, spec.north_range, spec.edge_m
    return float(rng.uniform(e0 + d, e1 - d)), float(rng.uniform(n0 + d, n1 - d))


def make_flight(spec: OfflineSpec, seed: int, truth: str | None = None,
                release_factor: float = 1.0
                ) -> tuple[Measurements, tuple[float, float], float]:
    """One recorded flight: (measurements, true source, wall seconds). `truth`: the plume
    kind (default the spec's); the true release is spec.release_rate * release_factor.
    With spec.leg_readings the ideal sensor also reads on the legs at its rate, where and
    when the vehicle was (`synth_flight_lagged` without lag; its own attitude noise draws,
    so the hovers' readings differ from `synth_flight`'s by the noise)."""
    t0 = time.perf_counter()
    src = hidden_source(spec, seed)
    plume = spec.plume if truth is None else dataclasses.replace(spec.plume, kind=truth)
    sc = Scenario(seed=seed, source=SourceCfg(*src, release_rate=spec.release_rate
                                              * release_factor),
                  wind=WindSchedule(kind=spec.wind_kind, speed_mps=spec.wind_speed_mps),
                  sensor=SensorTruth(noise_fraction=spec.noise_fraction), plume=plume)
    wps = lawnmower(spec.east_range, spec.north_range, spec.n_east, spec.n_north)
    if spec.leg_readings:
        meas, _, _ = synth_flight_lagged(sc, spec.east_range, spec.north_range, wps,
                                         hover_s=spec.hover_s, speed_mps=spec.speed_mps,
                                         rise_s=0.0, decay_s=0.0, leg_readings=True)
    else:
        meas, _ = synth_flight(sc, spec.east_range, spec.north_range, wps,
                               hover_s=spec.hover_s, speed_mps=spec.speed_mps)
    return meas, src, time.perf_counter() - t0


def perturb_wind(meas: Measurements, scale: float = 1.0, rot_rad: float = 0.0) -> Measurements:
    """The recorded wind columns as `synth_flight(wind_error=(scale, rot_rad))` writes them
    (same formula; the attitude columns and readings are untouched by wind_error)."""
    c, s = math.cos(rot_rad), math.sin(rot_rad)
    we, wn = meas.wind_east_mps, meas.wind_north_mps
    return dataclasses.replace(meas, wind_east_mps=scale * (c * we + s * wn),
                               wind_north_mps=scale * (-s * we + c * wn))


def method_kwargs(name: str, spec: OfflineSpec, cfg: Config, seed: int,
                  bo_budget: int | None = None) -> dict:
    if name.startswith("ogs"):
        return {"cfg": cfg}
    if name.startswith("bo-"):
        return {"cfg": cfg, "budget": spec.bo_budget if bo_budget is None else bo_budget,
                "n_init": spec.bo_n_init, "n_restarts": spec.bo_restarts, "seed": seed}
    if name in ("kernel-dmv", "td-kernel-dmvw"):
        return {"cfg": cfg, "cell_m": spec.dmv_cell_m}
    if name == "gp":
        return {"cfg": cfg, "seed": seed}
    return {"cfg": cfg}


def fit_trial(spec: OfflineSpec, setup: Setup, seed: int, method: str, meas: Measurements,
              src: tuple[float, float]) -> dict:
    """Fit one method to one flight under `setup`; never raises: a failure is a result with
    NaN error and the exception text. Returns the result columns of a row."""
    row = {"truth": setup.truth, "cell_m": setup.cell_m, "src_east_m": src[0],
           "src_north_m": src[1], "n_readings": len(meas),
           "flight_s": float(meas.t_s[-1] - meas.t_s[0]), "est_east_m": math.nan,
           "est_north_m": math.nan, "error_m": math.nan, "n_locations": math.nan,
           "n_simulations": 0, "release_true": spec.release_rate * setup.release_factor,
           "release_est": math.nan, "error": ""}
    if setup.wind_scale != 1.0 or setup.wind_rot_rad != 0.0:
        meas = perturb_wind(meas, scale=setup.wind_scale, rot_rad=setup.wind_rot_rad)
    t0 = time.perf_counter()
    try:
        bound = (None if setup.release_bound_factor is None
                 else setup.release_bound_factor * row["release_true"])
        cfg = model_config(spec, setup.diffusivity_factor, setup.cell_m, bound)
        site = Site(spec.east_range, spec.north_range, setup.cell_m)
        m = make(method, **method_kwargs(method, spec, cfg, seed, setup.bo_budget))
        m.fit(meas, site)
        e, n = m.source()
        row.update(est_east_m=float(e), est_north_m=float(n),
                   error_m=float(math.hypot(e - src[0], n - src[1])))
        if isinstance(m, OGSMethod):
            row.update(n_locations=int(m.posterior.posterior.size), n_simulations=1,
                       release_est=float(m.posterior.release_rate))
        elif isinstance(m, BayesOptMethod):
            row.update(n_locations=len(m.result.x), n_simulations=m.objective.n_simulations)
    except Exception as exc:  # report, don't lose the whole sweep
        row["error"] = f"{type(exc).__name__}: {exc}"[:200]
    row["fit_s"] = time.perf_counter() - t0
    return row


def _label(experiment: int, condition: str, factor: float, seed: int, method: str) -> dict:
    return {"experiment": experiment, "condition": condition, "factor": factor, "seed": seed,
            "method": method}


def run_trial(spec: OfflineSpec, experiment: int, condition: str, factor: float, seed: int,
              method: str, meas: Measurements, src: tuple[float, float]) -> dict:
    """One row: fit `method` to `meas` (the flight of this trial's setup) perturbed per
    (experiment, condition, factor); never raises."""
    label = _label(experiment, condition, factor, seed, method)
    try:
        setup = setup_for(spec, experiment, condition, factor, method)
    except ValueError as exc:
        return label | {k: math.nan for k in FIELDS if k not in label} | {
            "error": f"ValueError: {exc}", "fit_s": 0.0}
    return label | fit_trial(spec, setup, seed, method, meas, src)


def trial_plan(spec: OfflineSpec) -> list[tuple[int, str, float, str]]:
    """(experiment, condition, factor, method) for each seed."""
    plan: list[tuple[int, str, float, str]] = []
    if 1 in spec.experiments:
        plan += [(1, "baseline", 1.0, m) for m in spec.methods]
    if 3 in spec.experiments:
        plan += [(3, "cell", float(c), m) for c in spec.exp3_cells
                 for m in ("ogs-map", *spec.exp3_bo)]
    if 4 in spec.experiments:
        plan += [(4, "baseline", 1.0, "ogs-map")]
        plan += [(4, kind, float(f), "ogs-map") for kind, f in spec.sensitivity]
    if 5 in spec.experiments:
        plan += [(5, t, 1.0, m) for t in spec.truths
                 for m in (spec.exp5_methods or spec.methods)]
    return plan


def _cost(method: str, setup: Setup) -> float:
    """Rough relative cost of a fit, to submit the long ones first (no effect on results)."""
    sims = setup.bo_budget if method.startswith("bo-") else 1
    return sims * (2.0 / setup.cell_m) ** 3 if method.startswith(("bo-", "ogs")) else 0.1


def run(spec: OfflineSpec, out: str | Path | None = None, executor: Executor | None = None,
        workers: int | None = None, log: Callable[..., None] = print) -> list[dict]:
    """Run the spec's experiments through `executor` (default: a process pool of `workers`,
    default the cores); write trials.csv, summary.md and the plots into `out` if given."""
    plan = [(s, *p) for s in spec.seeds for p in trial_plan(spec)]
    setups = [setup_for(spec, exp, cond, fac, m) for _, exp, cond, fac, m in plan]
    fits = list(dict.fromkeys((p[0], p[4], su) for p, su in zip(plan, setups, strict=True)))
    own = executor is None
    ex = executor or process_pool(workers)
    t0 = time.perf_counter()
    try:
        fkeys = list(dict.fromkeys((s, *su.flight) for s, _, su in fits))
        fl = {k: ex.submit(make_flight, spec, k[0], k[1], k[2]) for k in fkeys}
        flights = {k: f.result() for k, f in progress(list(fl.items()), desc="flights",
                                                      unit="flight")}
        log(f"{len(flights)} flights in {time.perf_counter() - t0:.1f} s "
            f"(each {np.mean([f[2] for f in flights.values()]):.1f} s)")
        order = sorted(range(len(fits)), key=lambda i: -_cost(fits[i][1], fits[i][2]))
        futs = {}
        for i in order:
            s, m, su = fits[i]
            meas, src, _ = flights[(s, *su.flight)]
            futs[fits[i]] = ex.submit(fit_trial, spec, su, s, m, meas, src)
        done = {k: f.result() for k, f in progress(list(futs.items()), desc="fits",
                                                   unit="fit")}
    finally:
        if own:
            ex.shutdown()
    rows = [_label(exp, cond, fac, s, m) | done[(s, m, su)]
            for (s, exp, cond, fac, m), su in zip(plan, setups, strict=True)]
    wall = time.perf_counter() - t0
    log(f"{len(rows)} trials ({len(fits)} distinct fits), {wall:.1f} s in all")
    if out is not None:
        write(rows, spec, Path(out), wall)
    return rows


def _cond_label(cond: str, factor: float) -> str:
    if cond == "baseline":
        return "baseline"
    if cond == "wind_dir":
        return f"wind direction +pi/{math.pi / factor:.0f}"
    if cond == "release":
        return f"truth release x{factor:g}"
    if cond == "release_bound":
        return f"model max release {factor:g} x true"
    if cond in ("grid", "cell"):
        return f"cell {factor:g} m"
    if cond in PLUME_KINDS:
        return f"truth {cond}"
    return f"{cond.replace('_', ' ')} x{factor:g}"


def _errors(rr: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    err = np.array([float(r["error_m"]) for r in rr])
    return err, np.isfinite(err)


def _stats(rr: Sequence[dict]) -> str:
    """trials | failed | median | p90 | success | median fit time, as table cells."""
    err, ok = _errors(rr)
    med = f"{np.median(err[ok]):.1f}" if ok.any() else "-"
    p90 = f"{np.percentile(err[ok], 90):.1f}" if ok.any() else "-"
    succ = np.mean(np.where(ok, err, np.inf) < SUCCESS_M)
    fit = np.median([float(r["fit_s"]) for r in rr])
    return f"{len(rr)} | {int((~ok).sum())} | {med} | {p90} | {succ:.0%} | {fit:.2f}"


def _groups(rows: Sequence[dict], key: Callable[[dict], tuple]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault(key(r), []).append(r)
    return out


def _table(rows: Sequence[dict]) -> list[str]:
    lines = ["| experiment | method | condition | trials | failed | median error (m) | "
             "p90 error (m) | success (<5 m) | median fit time (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (exp, meth, cond, fac), rr in _groups(
            rows, lambda r: (r["experiment"], r["method"], r["condition"], r["factor"])).items():
        lines.append(f"| {exp} | {meth} | {_cond_label(cond, float(fac))} | {_stats(rr)} |")
    return lines


def _table3(rows: Sequence[dict]) -> list[str]:
    """Experiment 3: per (method, cell), with sample counts and the time ratio BO/OGS."""
    lines = ["| experiment | method | model cell (m) | location samples | simulations | "
             "trials | failed | median error (m) | p90 error (m) | success (<5 m) | "
             "median fit time (s) | time BO/OGS |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    ogs = {(r["seed"], float(r["factor"])): float(r["fit_s"]) for r in rows
           if r["method"] == "ogs-map"}
    groups = _groups(rows, lambda r: (float(r["factor"]), r["method"]))
    for (cell, meth), rr in sorted(groups.items(), key=lambda kv: (-kv[0][0], kv[0][1] != "ogs-map",
                                                                   kv[0][1])):
        def med(col: str, rr: list[dict] = rr) -> str:
            v = np.array([float(r[col]) for r in rr], float)
            return f"{np.median(v[np.isfinite(v)]):.0f}" if np.isfinite(v).any() else "-"

        ratios = [float(r["fit_s"]) / ogs[(r["seed"], cell)] for r in rr
                  if (r["seed"], cell) in ogs and ogs[(r["seed"], cell)] > 0]
        ratio = f"{np.median(ratios):.1f}x" if ratios else "-"
        lines.append(f"| 3 | {meth} | {cell:g} | {med('n_locations')} | "
                     f"{med('n_simulations')} | {_stats(rr)} | {ratio} |")
    return lines


def _pivot(rows: Sequence[dict]) -> list[str]:
    """Experiment 5 at a glance: method x truth, median error (success rate)."""
    truths = list(dict.fromkeys(r["condition"] for r in rows))
    g = _groups(rows, lambda r: (r["method"], r["condition"]))
    lines = ["| method | " + " | ".join(f"{t}: median error (m), success" for t in truths) + " |",
             "|---|" + "---|" * len(truths)]
    for meth in dict.fromkeys(r["method"] for r in rows):
        cells = []
        for t in truths:
            err, ok = _errors(g.get((meth, t), []))
            succ = np.mean(np.where(ok, err, np.inf) < SUCCESS_M)
            cells.append(f"{np.median(err[ok]):.1f}, {succ:.0%}" if ok.any() else "-")
        lines.append(f"| {meth} | " + " | ".join(cells) + " |")
    return lines


def describe(spec: OfflineSpec, experiment: int) -> str:
    """One paragraph on what an experiment's rows are, for summary.md."""
    if experiment == 1:
        return (f"Every method on the recorded flights (truth {spec.plume.kind}); model/map "
                f"cell {spec.cell_m:g} m, BO budget {spec.bo_budget}.")
    if experiment == 3:
        return (f"Model cells {list(spec.exp3_cells)} m. OGS (rule map) scores every "
                f"candidate of its grid (spacing = cell) from one simulation; "
                f"{', '.join(spec.exp3_bo)} evaluate {spec.exp3_budget} locations, one "
                "simulation each (site + fence margin domain). 'location samples' = "
                "locations scored, 'time BO/OGS' = median over seeds of the per-seed ratio of "
                "fit times (measured with the other workers busy).")
    if experiment == 4:
        return ("OGS (rule map) with one thing perturbed: the recorded wind (speed x, "
                "direction +), the model's diffusivity (x), the TRUE release rate (x, model "
                "unchanged: OGS fits the release), the model's release-rate bound "
                "(model.max_release_rate = factor x true rate) or the model cell = candidate "
                f"spacing (m). Baseline cell {spec.cell_m:g} m. Plot: sensitivity.png.")
    if experiment == 5:
        return ("Experiment 1's flights and methods with each truth plume: turbulent (Stam's "
                "velocity step with turbulence, BFECC density; = experiment 1), "
                "semi_lagrangian (the same, Stam's plain density advection), filament "
                "(Farrell et al. 2002 puffs in a meandering wind, sim_harness.puff).")
    return ""


def summarise(rows: Sequence[dict], spec: OfflineSpec | None = None) -> str:
    """Markdown: a section per experiment present in `rows` (with its description if the
    spec is given)."""
    parts = []
    for exp, rr in sorted(_groups(rows, lambda r: (int(r["experiment"]),)).items()):
        e = exp[0]
        text = [f"## Experiment {e}: {TITLES.get(e, '')}", ""]
        if spec is not None:
            text += [describe(spec, e), ""]
        text += _table3(rr) if e == 3 else _table(rr)
        if e == 5:
            text += ["", *_pivot(rr)]
        parts.append("\n".join(text))
    return "\n\n".join(parts)


def _neutral(kind: str, spec: OfflineSpec) -> float:
    return {"wind_dir": 0.0, "grid": spec.cell_m}.get(kind, 1.0)


def plot_sensitivity(rows: Sequence[dict], spec: OfflineSpec, path: Path) -> bool:
    """sensitivity.png: median error and interquartile range vs factor, one panel per kind
    of experiment 4 (the baseline at the unperturbed value). False if nothing to plot."""
    r4 = [r for r in rows if int(r["experiment"]) == 4]
    kinds = [k for k in dict.fromkeys(r["condition"] for r in r4) if k != "baseline"]
    if not kinds:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = [r for r in r4 if r["condition"] == "baseline"]
    ncol = min(3, len(kinds))
    nrow = math.ceil(len(kinds) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    xlabel = {"wind_speed": "recorded wind speed x", "wind_dir": "wind direction offset (deg)",
              "diffusivity": "model diffusivity x", "release": "true release rate x",
              "release_bound": "model max release / true release",
              "grid": "model cell = candidate spacing (m)"}
    for ax, kind in zip(axes.ravel(), kinds, strict=False):
        g = _groups([r for r in r4 if r["condition"] == kind], lambda r: (float(r["factor"]),))
        g = {k[0]: v for k, v in g.items()}
        x0 = _neutral(kind, spec)
        if base and x0 not in g and kind != "release_bound":
            g[x0] = base
        xs = sorted(g)
        q = np.array([np.nanpercentile([float(r["error_m"]) for r in g[x]], (25, 50, 75))
                      for x in xs])
        xv = np.degrees(xs) if kind == "wind_dir" else np.array(xs)
        ax.fill_between(xv, q[:, 0], q[:, 2], alpha=0.25, label="interquartile range")
        ax.plot(xv, q[:, 1], "o-", label="median")
        if kind != "wind_dir":
            ax.set_xscale("log", base=2)
            ax.set_xticks(xv, [f"{x:g}" for x in xv])
            ax.minorticks_off()
        if kind != "release_bound":  # the unperturbed bound is the config's, not a factor
            ax.axvline(np.degrees(x0) if kind == "wind_dir" else x0, color="0.6", lw=0.8,
                       ls="--")
        ax.axhline(SUCCESS_M, color="tab:green", lw=0.8, ls=":")
        ax.set_xlabel(xlabel.get(kind, kind))
        ax.set_ylabel("localization error (m)")
        ax.set_ylim(bottom=0)
        ax.set_title(kind.replace("_", " "))
    for ax in axes.ravel()[len(kinds):]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=8)
    fig.suptitle(f"OGS sensitivity ({len(spec.seeds)} seeds; dashed: unperturbed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_bo_vs_ogs(rows: Sequence[dict], path: Path) -> bool:
    """bo_vs_ogs.png: median fit time and error (interquartile bars) vs model cell."""
    r3 = [r for r in rows if int(r["experiment"]) == 3]
    if not r3:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    for meth, rr in _groups(r3, lambda r: (r["method"],)).items():
        g = _groups(rr, lambda r: (float(r["factor"]),))
        xs = sorted(k[0] for k in g)
        t = [np.median([float(r["fit_s"]) for r in g[(x,)]]) for x in xs]
        q = np.array([np.nanpercentile([float(r["error_m"]) for r in g[(x,)]], (25, 50, 75))
                      for x in xs])
        a1.plot(xs, t, "o-", label=meth[0])
        a2.errorbar(xs, q[:, 1], yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]], fmt="o-",
                    capsize=3, label=meth[0])
    a1.set_yscale("log")
    a1.set_ylabel("median fit time (s)")
    a2.set_ylabel("localization error (m)")
    a2.set_ylim(bottom=0)
    cells = sorted({float(r["factor"]) for r in r3})
    for a in (a1, a2):
        a.set_xscale("log", base=2)
        a.set_xticks(cells, [f"{c:g}" for c in cells])
        a.minorticks_off()
        a.set_xlabel("model cell (m)")
        a.invert_xaxis()
        a.legend(fontsize=8)
    fig.suptitle("BO vs OGS (finer resolution to the right)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write(rows: Sequence[dict], spec: OfflineSpec, out: Path, wall_s: float) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    plots = [name for name, ok in (
        ("sensitivity.png", plot_sensitivity(rows, spec, out / "sensitivity.png")),
        ("bo_vs_ogs.png", plot_bo_vs_ogs(rows, out / "bo_vs_ogs.png"))) if ok]
    exps = sorted({int(r["experiment"]) for r in rows})
    (out / "summary.md").write_text(
        f"# Offline experiments {exps}\n\n"
        f"Seeds {list(spec.seeds)}; {spec.n_east * spec.n_north}-waypoint lawnmower over "
        f"{spec.east_range[1] - spec.east_range[0]:g} m x "
        f"{spec.north_range[1] - spec.north_range[0]:g} m, {spec.hover_s:g} s hovers, "
        f"{spec.wind_kind} wind {spec.wind_speed_mps:g} m/s, "
        f"{spec.noise_fraction:.0%} noise, true release {spec.release_rate:g}; model/map "
        f"cell {spec.cell_m:g} m. Wall time {wall_s:.0f} s. Success = error < {SUCCESS_M:g} m. "
        f"Plots: {', '.join(plots) or 'none'}.\n\n{summarise(rows, spec)}\n")


def main(argv: list[str] | None = None, *, quick: OfflineSpec = QUICK) -> int:
    """The command; `quick`: the spec of --quick (the default run; `QUICK` unless given)."""
    ap = ArgParser(prog="sim-harness experiments", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="CMD", parser_class=ArgParser)
    p = sub.add_parser("offline", help="experiments 1 (all methods), 3 (BO vs OGS), "
                       "4 (OGS sensitivity), 5 (model mismatch)",
                       description="Experiments 1, 3, 4, 5 on the same recorded flights; "
                       "writes trials.csv, summary.md and plots into --out.")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help="3 seeds, 2 m cells, one BO variant (default)")
    mode.add_argument("--full", action="store_true",
                      help="10 seeds, 1 m cells, every BO variant (exp 1); exp 3 down to 0.5 m")
    p.add_argument("--out", default=f"runs/exp-{time.strftime('%Y%m%d-%H%M%S')}",
                   help="output directory (default: runs/exp-<time>)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    p.add_argument("--experiments", type=choice_list(("1", "3", "4", "5"), "experiments"),
                   default=None, help="comma-separated subset of 1,3,4,5 (default: all)")
    p.add_argument("--seeds", type=parse_seeds, default=None,
                   help="override the seeds, e.g. 0-9 or 0,3,5")
    p.add_argument("--methods", type=choice_list(NAMES, "methods"), default=None,
                   help=f"override, comma-separated of {', '.join(NAMES)}")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (needs dask[distributed]); default: local pool")
    args = ap.parse_args(argv)
    ap.out_dir(args.out)  # before the trials: a bad --out must not cost the run
    spec = FULL if args.full else quick
    if args.experiments:
        spec = dataclasses.replace(spec, experiments=tuple(int(x) for x in args.experiments))
    if args.seeds:
        spec = dataclasses.replace(spec, seeds=args.seeds)
    if args.methods:
        spec = dataclasses.replace(spec, methods=args.methods)
    with cluster(args.scheduler) as executor:
        rows = run(spec, args.out, executor=executor, workers=args.workers)
    print(summarise(rows))
    print(f"wrote {Path(args.out) / 'trials.csv'}, {Path(args.out) / 'summary.md'}")
    return 0 if all(math.isfinite(float(r["error_m"])) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
