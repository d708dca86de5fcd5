"""Experiment 2: online convergence of every method, like the paper's noisy-simulator study.

    sim-harness online --quick --out runs/exp2-quick
    sim-harness online --full  --out runs/exp2-full [--workers 2]

Setup. An 80 m x 80 m site (local east/north metres); a hidden source (release 500 sensor
units * m^2/s) drawn from the seed inside `source_box`; the turbulent truth plume
(`scenario.TruthEnvironment`, never the models' own code); 10% multiplicative sensor noise
plus the 2-unit floor (`SensorTruth`); wind (east, north) m/s the air moves TOWARD, in three
conditions: 'none', 'constant' (2.5 m/s toward 270 deg, i.e. west, the paper's direction
pi) and 'variable' (2.5 m/s, direction 270 +- 90 deg redrawn every 30 s: `WindSchedule`).

Starts. Eight start locations defined relative to the hidden source in the frame of the
mean wind (`START_OFFSETS`: metres downwind along the mean 'toward' direction, metres to
the left of it), clipped `start_inset_m` inside the site: four 'on' the plume (downwind)
and four 'off' it (upwind or crosswind). The labels refer to the mean wind; with no wind
the plume is a diffusive blob round the source and the same positions are used.

Online loop, generic over `methods.SourceMethod` (every method with a next_waypoint; BO:
one variant, see QUICK/FULL): the vehicle hovers `hover_s` (20 s) at its position and
takes ONE reading (at the next whole second of the vehicle clock, where the truth is
recorded), appends it (with the true wind at that time in the wind columns) to a
`Measurements`, refits `method.fit(meas, site)` (the simulating methods, OGS and BO, also
get the wind log at 1 Hz, `wind_log`, as a flying agent has it from its hover windows; the
readings alone would sample a wind redrawn every 30 s once per 20+ s), records the error
of `method.source()`, asks `method.next_waypoint(pos, fence, max_leg_m)` and flies there
at `speed_mps` (3 m/s; the flight time counts). The fence is the site itself (every
method's map covers the site). The full budget of `readings` is always flown so curves are
comparable; convergence is only reported: readings to converge = first reading after which
the error stays under 5 m to the end (NaN if never; so 'converged' and 'success' (final
error < 5 m) coincide). The model's ambient is configured (`ambient`, default the truth's
420: as if measured at take-off), since the 'auto' low quantile is meaningless over the
first few readings.

Truth cost and sharing. The truth plume does not depend on the vehicle, so each worker
process records it once per (seed, wind) at whole seconds over the site (`TruthFrames`,
cached) and every trial reads from the recording: the same values `TruthEnvironment`
would give at those times (the plume steps with a fixed dt, so its state at a time does not
depend on where it was stopped before). Sensor noise is drawn per (seed, wind, start) in
`TruthEnvironment.gas`'s order, so every method sees the same noise draws (common random
numbers). Seeds are fixed: a rerun gives the same errors (compute times differ).

Trials run through a `concurrent.futures` executor: a ProcessPoolExecutor by default,
`--scheduler tcp://HOST:8786` (or `run(spec, out, executor=client.get_executor())`) on a
Dask cluster.

Outputs in --out: `trials.csv` (one row per trial; `errors_m` is the error after each
reading, ';'-separated; `path` the hover points 'e:n;...'), `summary.md` (method x wind:
trials, median/p90 final error, success rate, median readings/metres to converge, median
compute time per update; all starts, then on- and off-plume starts), `convergence.png`
(median error vs readings with the interquartile band, one panel per wind condition) and
`trajectory_<wind>.png` (one example trial per wind: every method's path over OGS's final
posterior).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from agent.io.args import ArgParser, choice_list, parse_seeds, progress
from agent.io.config import Config, config_from_dict
from agent.io.measurements import Measurements
from agent.science.fluid_reference import bilinear_stencil
from agent.science.wind import WindSeries

from .executors import cluster, process_pool
from .experiments import method_kwargs as offline_method_kwargs
from .methods import NAMES, Site, make
from .scenario import (
    PlumeTruth,
    Scenario,
    SensorTruth,
    SourceCfg,
    TruthEnvironment,
    WindSchedule,
)

SUCCESS_M = 5.0
WINDS = ("none", "constant", "variable")
# name: (on the plume?, metres downwind along the mean wind, metres left of downwind)
START_OFFSETS: dict[str, tuple[bool, float, float]] = {
    "down15": (True, 15.0, 0.0),
    "down30": (True, 30.0, 0.0),
    "down20-left6": (True, 20.0, 6.0),
    "down20-right6": (True, 20.0, -6.0),
    "up20": (False, -20.0, 0.0),
    "cross25-left": (False, 0.0, 25.0),
    "cross25-right": (False, 0.0, -25.0),
    "up25-left20": (False, -25.0, 20.0),
}
ONLINE_METHODS = tuple(n for n in NAMES if not n.startswith("bo-"))
FIELDS = ("seed", "wind", "start", "start_class", "method", "src_east_m", "src_north_m",
          "start_east_m", "start_north_m", "est_east_m", "est_north_m", "final_error_m",
          "success", "readings_to_converge", "metres_to_converge", "n_readings", "flown_m",
          "mission_s", "update_s_mean", "update_s_max", "errors_m", "path", "error")


@dataclass(frozen=True)
class OnlineSpec:
    """Everything that defines a run; equal specs give equal error tables. Metres, s, m/s."""

    seeds: tuple[int, ...] = (0,)
    starts: tuple[str, ...] = ("down15", "up20")
    winds: tuple[str, ...] = WINDS
    methods: tuple[str, ...] = ONLINE_METHODS
    east_range: tuple[float, float] = (0.0, 80.0)
    north_range: tuple[float, float] = (0.0, 80.0)
    # hidden source drawn uniformly in this box (room for the starts up/downwind of it)
    source_box: tuple[tuple[float, float], tuple[float, float]] = ((35.0, 45.0), (30.0, 50.0))
    start_inset_m: float = 2.0
    readings: int = 30
    hover_s: float = 20.0  # hover before each reading
    speed_mps: float = 3.0
    max_leg_m: float = 40.0
    release_rate: float = 500.0
    wind_speed_mps: float = 2.5
    wind_toward_deg: float = 270.0  # mean direction the air moves toward, deg from north
    wind_spread_deg: float = 90.0
    wind_redraw_s: float = 30.0
    noise_fraction: float = 0.1
    ambient: float | str = 420.0  # the models' configured ambient ('auto': low quantile)
    plume: PlumeTruth = field(default_factory=PlumeTruth)
    cell_m: float = 2.0  # model cell, candidate spacing and map cell of every method
    bo_budget: int = 8
    bo_n_init: int = 4
    bo_restarts: int = 0
    dmv_cell_m: float | None = None  # None: the site's cell

    def __post_init__(self) -> None:
        bad = [s for s in self.starts if s not in START_OFFSETS]
        bad += [w for w in self.winds if w not in WINDS]
        bad += [m for m in self.methods if m not in NAMES]
        if bad:
            raise ValueError(f"unknown starts/winds/methods {bad}")


# QUICK: ~1 min on one core. FULL: 432 trials, ~11 min on 2 workers (measured: the truth
# recording ~37 s per (seed, wind) per worker, all six methods ~9 s per trial cell). BO is
# left out of FULL: ~0.8 s per update (one simulation per evaluated location, refit after
# every reading), ~24 s per trial, which would double the run; --methods adds it.
QUICK = OnlineSpec(readings=15, methods=ONLINE_METHODS + ("bo-lcb3",))
FULL = OnlineSpec(seeds=(0, 1, 2), starts=tuple(START_OFFSETS), readings=30)
# for pytest: a 50 m site, a small truth domain and few readings
TEST = OnlineSpec(
    east_range=(0.0, 50.0), north_range=(0.0, 50.0), source_box=((28.0, 32.0), (22.0, 28.0)),
    starts=("down15", "up20"), readings=6, plume=PlumeTruth(margin_m=10.0, spinup_s=90.0),
    methods=ONLINE_METHODS + ("bo-lcb3",), bo_budget=3, bo_n_init=2)


def wind_schedule(spec: OnlineSpec, wind: str) -> WindSchedule:
    return WindSchedule(kind=wind, speed_mps=spec.wind_speed_mps,
                        toward_deg=spec.wind_toward_deg, spread_deg=spec.wind_spread_deg,
                        redraw_s=spec.wind_redraw_s)


def scenario(spec: OnlineSpec, seed: int, wind: str) -> Scenario:
    src = hidden_source(spec, seed)
    return Scenario(seed=seed, source=SourceCfg(*src, release_rate=spec.release_rate),
                    wind=wind_schedule(spec, wind),
                    sensor=SensorTruth(noise_fraction=spec.noise_fraction), plume=spec.plume)


def hidden_source(spec: OnlineSpec, seed: int) -> tuple[float, float]:
    """The seed's hidden source (east, north) m, uniform in `source_box`; the same for
    every wind condition and start."""
    rng = np.random.default_rng(seed)
    (e0, e1), (n0, n1) = spec.source_box
    return float(rng.uniform(e0, e1)), float(rng.uniform(n0, n1))


def start_position(spec: OnlineSpec, src: tuple[float, float], start: str
                   ) -> tuple[float, float]:
    """The start (east, north) m: `START_OFFSETS[start]` in the mean wind's frame about the
    source, clipped `start_inset_m` inside the site."""
    _, along, left = START_OFFSETS[start]
    d = math.radians(spec.wind_toward_deg)
    ue, un = math.sin(d), math.cos(d)  # unit vector downwind (toward)
    le, ln = -un, ue  # 90 deg counter-clockwise of downwind
    (e0, e1), (n0, n1), ins = spec.east_range, spec.north_range, spec.start_inset_m
    return (float(np.clip(src[0] + along * ue + left * le, e0 + ins, e1 - ins)),
            float(np.clip(src[1] + along * un + left * ln, n0 + ins, n1 - ins)))


def model_config(spec: OnlineSpec) -> Config:
    """The agent config every method gets: the site, the model cell, the ambient."""
    return config_from_dict({
        "site": {"east_m": list(spec.east_range), "north_m": list(spec.north_range)},
        "model": {"cell_m": spec.cell_m, "candidate_spacing_m": spec.cell_m},
        "sensor": {"ambient": spec.ambient, "noise_fraction": spec.noise_fraction},
        "flight": {"hover_s": spec.hover_s, "speed_mps": spec.speed_mps,
                   "max_leg_m": spec.max_leg_m,
                   "start_waypoints": [[spec.east_range[0] + 1.0, spec.north_range[0] + 1.0]]},
        "fence": {"margin_m": 0.0}})


def method_kwargs(name: str, spec: OnlineSpec, cfg: Config, seed: int,
                  wind: WindSeries | None = None) -> dict:
    """The offline experiments' settings per method (`experiments.method_kwargs`, same
    spec fields); OGS also gets the seed of its planner, and the simulating methods (OGS,
    BO) the dense wind log."""
    kw = offline_method_kwargs(name, spec, cfg, seed)
    if name.startswith("ogs"):
        kw["seed"] = seed
    if name.startswith(("ogs", "bo-")):
        kw["wind"] = wind
    return kw


class TruthFrames:
    """The truth plume's noise-free excess concentration over the site at whole seconds of
    the vehicle clock (t = 0, 1, 2, ... s), recorded lazily from a `TruthEnvironment`, and
    the wind `env.wind(t)` (east, north) m/s toward. Reads are bilinear between cell
    centres, as `TurbulentPlume.sample` reads them."""

    def __init__(self, sc: Scenario, east_range, north_range):
        self.env = TruthEnvironment(sc, east_range, north_range)
        g = self.env.plume.grid
        (e0, e1), (n0, n1) = east_range, north_range
        ix0, jy0 = g.to_index(e0, n0)
        ix1, jy1 = g.to_index(e1, n1)
        self.i0, self.j0 = max(int(math.floor(ix0)), 0), max(int(math.floor(jy0)), 0)
        self.i1 = min(int(math.ceil(ix1)) + 1, g.n_east)
        self.j1 = min(int(math.ceil(jy1)) + 1, g.n_north)
        self.frames: list[np.ndarray] = []
        self.record_s = 0.0  # wall time spent advancing the truth

    def frame(self, t_s: int) -> np.ndarray:
        """The field at whole second t_s >= 0, (rows north, cols east), float32."""
        t0 = time.perf_counter()
        while len(self.frames) <= t_s:
            t = float(len(self.frames))
            if t > self.env.plume.t_s:
                self.env.plume.advance_to(t, self.env.wind)
            self.frames.append(
                self.env.plume.field()[self.j0:self.j1, self.i0:self.i1].astype(np.float32))
        self.record_s += time.perf_counter() - t0
        return self.frames[t_s]

    def concentration(self, t_s: int, east_m: float, north_m: float) -> float:
        """Noise-free excess concentration at a site point at whole second t_s."""
        f = self.frame(t_s)
        ix, jy = self.env.plume.grid.to_index(east_m, north_m)
        x, y = float(ix) - self.i0, float(jy) - self.j0
        i = min(max(int(math.floor(x)), 0), f.shape[1] - 2)
        j = min(max(int(math.floor(y)), 0), f.shape[0] - 2)
        return float(bilinear_stencil(f, i, j, x - i, y - j))


def wind_log(spec: OnlineSpec, wind) -> WindSeries:
    """The wind as the vehicle logs it between readings: the truth sampled at 1 Hz over the
    whole mission (the model never runs past the last reading, so later samples are unused).
    An agent estimates it from attitude in each hover; its error is experiment 4's subject."""
    horizon = spec.readings * (spec.hover_s + spec.max_leg_m / spec.speed_mps) + 60.0
    t = np.arange(0.0, horizon + 1.0)
    w = np.array([wind(float(ti)) for ti in t])
    return WindSeries.from_samples(t, w[:, 0], w[:, 1])


@lru_cache(maxsize=3)
def truth_frames(spec: OnlineSpec, seed: int, wind: str) -> TruthFrames:
    """One recording per (spec, seed, wind) per process (trials are submitted grouped by
    seed and wind, so a few suffice)."""
    return TruthFrames(scenario(spec, seed, wind), spec.east_range, spec.north_range)


def noise_rng(seed: int, wind: str, start: str) -> np.random.Generator:
    """Sensor noise of one (seed, wind, start): the same draws for every method."""
    return np.random.default_rng([seed, WINDS.index(wind), list(START_OFFSETS).index(start),
                                  104729])


def converged_at(errors: np.ndarray, tol_m: float = SUCCESS_M) -> int | None:
    """1-based reading after which the error stays under tol_m to the end, else None."""
    bad = np.flatnonzero(~(np.asarray(errors, float) < tol_m))
    if len(errors) == 0 or (bad.size and bad[-1] == len(errors) - 1):
        return None
    return int(bad[-1] + 2) if bad.size else 1


def run_trial(spec: OnlineSpec, seed: int, wind: str, start: str, method: str) -> dict:
    """Fly one method online for `spec.readings` readings; never raises: a failure is a row
    with the exception text (errors after the failure are NaN). The row also carries
    `_map` (east, north, values) of the final fit and `_truth_s` (not written to CSV)."""
    truth = truth_frames(spec, seed, wind)
    rec0 = truth.record_s
    src = hidden_source(spec, seed)
    pos = start_position(spec, src, start)
    on = START_OFFSETS[start][0]
    row = {"seed": seed, "wind": wind, "start": start, "start_class": "on" if on else "off",
           "method": method, "src_east_m": src[0], "src_north_m": src[1],
           "start_east_m": pos[0], "start_north_m": pos[1], "est_east_m": math.nan,
           "est_north_m": math.nan, "error": "", "_map": None}
    rng = noise_rng(seed, wind, start)
    sens = truth.env.sc.sensor
    site = Site(spec.east_range, spec.north_range, spec.cell_m)
    fence = site.box
    cols: dict[str, list[float]] = {k: [] for k in ("t", "e", "n", "g", "we", "wn")}
    errors = np.full(spec.readings, np.nan)
    flown_at = np.full(spec.readings, np.nan)  # metres flown when each reading was taken
    upd: list[float] = []
    t, flown = 0.0, 0.0
    m = None
    try:
        m = make(method, **method_kwargs(method, spec, model_config(spec), seed,
                                         wind_log(spec, truth.env.wind)))
        for k in range(spec.readings):
            t_read = int(math.ceil(t + spec.hover_s - 1e-9))
            c = truth.concentration(t_read, *pos)
            gas = sens.ambient + c * (1.0 + sens.noise_fraction * rng.standard_normal())
            gas += sens.noise_floor * rng.standard_normal()
            we, wn = truth.env.wind(float(t_read))
            for key, v in zip(cols, (t_read, pos[0], pos[1], gas, we, wn), strict=True):
                cols[key].append(float(v))
            flown_at[k] = flown
            meas = Measurements(t_s=cols["t"], east_m=cols["e"], north_m=cols["n"],
                                gas=cols["g"], wind_east_mps=cols["we"],
                                wind_north_mps=cols["wn"])
            t0 = time.perf_counter()
            m.fit(meas, site)
            est = m.source()
            nxt = (m.next_waypoint(pos, fence, spec.max_leg_m) if k + 1 < spec.readings
                   else pos)
            upd.append(time.perf_counter() - t0)
            errors[k] = math.hypot(est[0] - src[0], est[1] - src[1])
            row.update(est_east_m=float(est[0]), est_north_m=float(est[1]))
            # the fence is the site; clip float fuzz so the truth recording covers the point
            nxt = (float(np.clip(nxt[0], *spec.east_range)),
                   float(np.clip(nxt[1], *spec.north_range)))
            leg = math.hypot(nxt[0] - pos[0], nxt[1] - pos[1])
            flown += leg
            t = t_read + leg / spec.speed_mps
            pos = nxt
        row["_map"] = tuple(np.asarray(a, float) for a in m.map())
    except Exception as exc:  # report, don't lose the whole sweep
        row["error"] = f"{type(exc).__name__}: {exc}"[:200]
    conv = converged_at(errors)
    final = float(errors[-1]) if len(errors) else math.nan
    row.update(
        final_error_m=final, success=bool(final < SUCCESS_M),
        readings_to_converge=conv if conv is not None else math.nan,
        metres_to_converge=float(flown_at[conv - 1]) if conv is not None else math.nan,
        n_readings=len(cols["t"]), flown_m=flown, mission_s=t,
        update_s_mean=float(np.mean(upd)) if upd else math.nan,
        update_s_max=float(np.max(upd)) if upd else math.nan,
        errors_m=";".join(f"{e:.2f}" for e in errors),
        path=";".join(f"{e:.1f}:{n:.1f}" for e, n in zip(cols["e"], cols["n"], strict=True)),
        _truth_s=truth.record_s - rec0)
    return row


def trial_plan(spec: OnlineSpec) -> list[tuple[int, str, str, str]]:
    """(seed, wind, start, method), grouped by (seed, wind) so a worker's truth recordings
    are reused."""
    return [(s, w, st, m) for s in spec.seeds for w in spec.winds for st in spec.starts
            for m in spec.methods]


def run(spec: OnlineSpec, out: str | Path | None = None, executor: Executor | None = None,
        workers: int | None = None, log: Callable[..., None] = print) -> list[dict]:
    """Run every trial of `spec` through `executor` (default: a process pool of `workers`,
    default the cores); write trials.csv, summary.md and the plots into `out` if given."""
    own = executor is None
    ex = executor or process_pool(workers)
    t0 = time.perf_counter()
    try:
        futs = [ex.submit(run_trial, spec, *p) for p in trial_plan(spec)]
        rows = [f.result() for f in progress(futs, desc="online trials", unit="trial")]
    finally:
        if own:
            ex.shutdown()
    wall = time.perf_counter() - t0
    log(f"{len(rows)} trials, {wall:.1f} s in all "
        f"(truth recording {sum(r['_truth_s'] for r in rows):.0f} s of it, summed)")
    if out is not None:
        write(rows, spec, Path(out), wall)
    return rows


def _fmt(x: float, nd: int = 1) -> str:
    return f"{x:.{nd}f}" if math.isfinite(x) else "-"


def _med(vals) -> float:
    v = np.asarray([float(x) for x in vals], float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else math.nan


def summarise(rows: Sequence[dict], start_class: str | None = None) -> str:
    """Markdown table method x wind over the rows (only `start_class` 'on'/'off' if given).
    Readings/metres to converge: medians over the trials that converged."""
    lines = ["| wind | method | trials | failed | median final error (m) | p90 (m) | "
             "success (<5 m) | median readings to converge | median metres to converge | "
             "median compute per update (s) |", "|---|---|---|---|---|---|---|---|---|---|"]
    rr = [r for r in rows if start_class is None or r["start_class"] == start_class]
    keys = list(dict.fromkeys((r["wind"], r["method"]) for r in rr))
    keys.sort(key=lambda k: (WINDS.index(k[0]) if k[0] in WINDS else 9, k[1]))
    for wind, meth in keys:
        g = [r for r in rr if (r["wind"], r["method"]) == (wind, meth)]
        err = np.array([float(r["final_error_m"]) for r in g])
        ok = np.isfinite(err)
        failed = sum(1 for r in g if r["error"] or not math.isfinite(float(r["final_error_m"])))
        p90 = float(np.percentile(err[ok], 90)) if ok.any() else math.nan
        succ = float(np.mean(np.where(ok, err, np.inf) < SUCCESS_M))
        lines.append(
            f"| {wind} | {meth} | {len(g)} | {failed} | {_fmt(_med(err))} | {_fmt(p90)} | "
            f"{succ:.0%} | {_fmt(_med(r['readings_to_converge'] for r in g), 0)} | "
            f"{_fmt(_med(r['metres_to_converge'] for r in g), 0)} | "
            f"{_fmt(_med(r['update_s_mean'] for r in g), 3)} |")
    return "\n".join(lines)


def error_curves(rows: Sequence[dict]) -> np.ndarray:
    """(trials, readings) errors (m) from the rows' `errors_m` columns."""
    return np.array([[float(x) for x in str(r["errors_m"]).split(";")] for r in rows])


def plot_convergence(rows: Sequence[dict], path: Path, readings: int) -> None:
    """Median error vs readings with the interquartile band, per method; one panel per
    wind condition (the paper's convergence figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    winds = [w for w in WINDS if any(r["wind"] == w for r in rows)]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(winds), figsize=(5.0 * len(winds), 4.2), sharey=True,
                             squeeze=False)
    k = np.arange(1, readings + 1)
    cmap = plt.get_cmap("tab10")
    for ax, wind in zip(axes[0], winds, strict=True):
        for i, meth in enumerate(methods):
            e = error_curves([r for r in rows if r["wind"] == wind and r["method"] == meth])
            if not e.size:
                continue
            with np.errstate(all="ignore"):
                q1, med, q3 = np.nanpercentile(e, [25, 50, 75], axis=0)
            ax.plot(k, med, color=cmap(i % 10), lw=2 if meth.startswith("ogs") else 1.2,
                    label=meth)
            ax.fill_between(k, q1, q3, color=cmap(i % 10), alpha=0.15)
        ax.axhline(SUCCESS_M, color="k", ls=":", lw=1)
        n = len({(r["seed"], r["start"]) for r in rows if r["wind"] == wind})
        ax.set_title(f"wind: {wind} ({n} trials per method)")
        ax.set_xlabel("readings")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("localization error (m), median and IQR")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _path_xy(row: dict) -> np.ndarray:
    pts = [p.split(":") for p in str(row["path"]).split(";") if p]
    return np.array([[float(a), float(b)] for a, b in pts]).reshape(-1, 2)


def plot_trajectory(rows: Sequence[dict], wind: str, path: Path) -> bool:
    """One example (the first seed and start of `wind`): every method's hover points over
    OGS's final posterior (log10; rule 'map' where run, else the first method's own map).
    False if there is nothing to plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rw = [r for r in rows if r["wind"] == wind]
    if not rw:
        return False
    seed, start = rw[0]["seed"], rw[0]["start"]
    ex = [r for r in rw if (r["seed"], r["start"]) == (seed, start)]
    bg = next((r for r in ex if r["method"] == "ogs-map" and r.get("_map") is not None),
              next((r for r in ex if r["method"].startswith("ogs") and r.get("_map")
                    is not None), next((r for r in ex if r.get("_map") is not None), None)))
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    if bg is not None:
        east, north, val = bg["_map"]
        v = np.asarray(val, float)
        if bg["method"].startswith("ogs") or bg["method"] == "infotaxis":
            v = np.log10(np.maximum(v, v.max() * 1e-6))
            label = f"log10 posterior ({bg['method']}, final)"
        else:
            label = f"{bg['method']} map (final)"
        pc = ax.pcolormesh(east, north, v, shading="nearest", cmap="viridis")
        fig.colorbar(pc, ax=ax, label=label)
    cmap = plt.get_cmap("tab10")
    for i, r in enumerate(ex):
        xy = _path_xy(r)
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], "-o", ms=2.5, color=cmap(i % 10),
                    lw=2.2 if r["method"] == "ogs-map" else 1.0,
                    label=f"{r['method']} ({_fmt(float(r['final_error_m']))} m)")
    r0 = ex[0]
    ax.plot(r0["start_east_m"], r0["start_north_m"], "ws", mec="k", ms=9, label="start")
    ax.plot(r0["src_east_m"], r0["src_north_m"], "r*", mec="k", ms=15, label="true source")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"wind {wind}, seed {seed}, start {start} ({r0['start_class']}-plume)")
    ax.legend(fontsize=7, loc="upper left", framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write(rows: Sequence[dict], spec: OnlineSpec, out: Path, wall_s: float) -> list[Path]:
    """trials.csv, summary.md and the PNGs; returns the plot paths."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    starts = ", ".join(f"{s} ({'on' if START_OFFSETS[s][0] else 'off'})" for s in spec.starts)
    (out / "summary.md").write_text(
        f"# Experiment 2: online convergence\n\n"
        f"Seeds {list(spec.seeds)} (hidden sources); starts {starts}; winds "
        f"{list(spec.winds)} ({spec.wind_speed_mps:g} m/s toward {spec.wind_toward_deg:g} deg; "
        f"variable: +-{spec.wind_spread_deg:g} deg redrawn every {spec.wind_redraw_s:g} s); "
        f"site {spec.east_range[1] - spec.east_range[0]:g} m x "
        f"{spec.north_range[1] - spec.north_range[0]:g} m; {spec.readings} readings, one per "
        f"{spec.hover_s:g} s hover, {spec.speed_mps:g} m/s legs of at most "
        f"{spec.max_leg_m:g} m; {spec.noise_fraction:.0%} noise; release "
        f"{spec.release_rate:g}; model/map cell {spec.cell_m:g} m. Success: final error < "
        f"{SUCCESS_M:g} m; readings/metres to converge: first reading after which the error "
        f"stays < {SUCCESS_M:g} m (medians over the converged trials). Compute per update: "
        f"fit + source + next waypoint. Wall time {wall_s:.0f} s.\n\n"
        f"## All starts\n\n{summarise(rows)}\n\n"
        f"## On-plume starts\n\n{summarise(rows, 'on')}\n\n"
        f"## Off-plume starts\n\n{summarise(rows, 'off')}\n")
    plots = [out / "convergence.png"]
    plot_convergence(rows, plots[0], spec.readings)
    for wind in spec.winds:
        p = out / f"trajectory_{wind}.png"
        if plot_trajectory(rows, wind, p):
            plots.append(p)
    return plots


def main(argv: list[str] | None = None, *, quick: OnlineSpec = QUICK) -> int:
    """The command; `quick`: the spec of --quick (the default run; `QUICK` unless given)."""
    ap = ArgParser(prog="sim-harness online", description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help="1 seed, 2 starts, 3 winds, 15 readings, with bo-lcb3 (default)")
    mode.add_argument("--full", action="store_true",
                      help="3 seeds, 8 starts, 3 winds, 30 readings, no BO")
    ap.add_argument("--out", default=f"runs/exp2-{time.strftime('%Y%m%d-%H%M%S')}",
                    help="output directory (default: runs/exp2-<time>)")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    ap.add_argument("--seeds", type=parse_seeds, default=None,
                    help="override the seeds, e.g. 0-9 or 0,3,5")
    ap.add_argument("--methods", type=choice_list(NAMES, "methods"), default=None,
                    help=f"override, comma-separated of {', '.join(NAMES)}")
    ap.add_argument("--winds", type=choice_list(WINDS, "winds"), default=None,
                    help=f"override, comma-separated of {', '.join(WINDS)}")
    ap.add_argument("--starts", type=choice_list(tuple(START_OFFSETS), "starts"), default=None,
                    help=f"override, comma-separated of {', '.join(START_OFFSETS)}")
    ap.add_argument("--readings", type=int, default=None,
                    help="override the reading budget per trial")
    ap.add_argument("--scheduler", default=None,
                    help="Dask scheduler address (needs dask[distributed]); default: local pool")
    args = ap.parse_args(argv)
    ap.out_dir(args.out)  # before the trials: a bad --out must not cost the run
    spec = FULL if args.full else quick
    over: dict = {name: getattr(args, name) for name in ("seeds", "methods", "winds", "starts")
                  if getattr(args, name)}
    if args.readings:
        over["readings"] = args.readings
    spec = dataclasses.replace(spec, **over)
    with cluster(args.scheduler) as executor:
        rows = run(spec, args.out, executor=executor, workers=args.workers)
    print(summarise(rows))
    print(f"wrote {Path(args.out)}/trials.csv, summary.md, convergence.png, trajectory_*.png")
    return 0 if all(math.isfinite(float(r["final_error_m"])) and not r["error"]
                    for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
