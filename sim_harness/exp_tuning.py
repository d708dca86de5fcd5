"""Settings grid search for the map baselines ("a grid search for the best settings as the
paper did"): Kernel DM+V, TD Kernel DM+V/W and GP regression.

    sim-harness tune --quick --out runs/tuning-quick [--workers 2]
    sim-harness tune --full  --out runs/tuning-full  [--methods gp,kernel-dmv]

Training flights: experiment 1's generator (`experiments.make_flight`: 16-waypoint lawnmower
over 80 m x 45 m, 32 s hovers, variable wind 2.5 m/s, 10% noise, turbulent truth) with
seeds 100.. (disjoint from the evaluation seeds 0..19). Every setting of a method's grid
is fitted to every training flight; a setting's score is its median localization error (m)
over them (a failed fit counts as an infinite error; ties: the lower 90th percentile, then
the earlier setting). The best setting and the paper's are then evaluated on held-out
flights, seeds 0-4 (experiment 1's first seeds), to show whether the tuning generalised.

Units (those of `methods.kernel_dmv`, the td-kernel-dmvw package's names and units):
kernel size = sigma (m), evaluation radius in kernel sizes (a reading contributes within
radius * a_i metres; 10 is ~everywhere on this site), wind scale gamma in s (the kernel's
long axis is sigma + gamma |v| m), time scale beta in 1/s of the readings' clock
(weight exp(-beta (t* - t_i)), t in s). The package takes Unix timestamps (s), so the
paper's values read in SI: time scale 1/s leaves only the last ~5 s of a 10-minute flight
with weight (exp(-600) ~ 1e-261 for the first readings: the map is r0 everywhere but at the
last hover), and wind scale 0.001 s stretches the kernel by 2.5 mm at 2.5 m/s (no effect).
"Per sample" (2 Hz) would make beta = 1 twice as aggressive, not milder. We keep SI units
and let the grid span them: beta in {0, 1e-3, 1e-2, 1} 1/s (time constants inf, 1000 s,
100 s, 1 s), gamma up to 4 s (10 m of stretch at 2.5 m/s); the paper's values are always
evaluated alongside. GP: variance (of the std-normalised readings) and lengthscale (m).

Map cell: the site cell of the trial (QUICK 2 m, FULL 1 m; the maps' argmax resolution),
not the paper's 0.2 m (5-25x the cost, and the kernels here are >= 1 m wide).

Trials run through a `concurrent.futures` executor (a ProcessPoolExecutor over `workers`
by default, or `run(spec, out, executor=...)`): the flights first, then one task per
(method, flight, chunk of settings). Seeds are fixed: a rerun gives the same table.

Outputs in --out: `tuning.csv` (every setting x flight, training and held-out),
`tuning.md` (best settings per method vs the paper's: median / p90 error, success < 5 m,
on the training and held-out flights; the best score per value of each parameter) and
`best_settings.json` ({method: kwargs}, `load_best_settings`, for `methods.make`).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.io.args import ArgParser, choice_list, doc_summary, progress
from agent.io.measurements import Measurements

from .executors import process_pool
from .experiments import SUCCESS_M, OfflineSpec, make_flight, model_config
from .methods import Site, make

Settings = dict[str, float]
Grid = dict[str, tuple[float, ...]]

TUNED = ("kernel-dmv", "td-kernel-dmvw", "gp")
PAPER: dict[str, Settings] = {
    "kernel-dmv": {"kernel_size": 10.0, "evaluation_radius": 10.0},
    "td-kernel-dmvw": {"kernel_size": 10.0, "evaluation_radius": 10.0, "time_scale": 1.0,
                       "wind_scale": 0.001},
    "gp": {"variance": 15.0, "lengthscale_m": 7.0},
}
FIELDS = ("phase", "method", "setting", "settings", "is_paper", "seed", "src_east_m",
          "src_north_m", "est_east_m", "est_north_m", "error_m", "fit_s", "error")

QUICK_GRIDS: dict[str, Grid] = {
    "kernel-dmv": {"kernel_size": (2.0, 5.0, 10.0), "evaluation_radius": (2.0, 10.0)},
    "td-kernel-dmvw": {"kernel_size": (3.0, 10.0), "evaluation_radius": (10.0,),
                       "time_scale": (0.0, 1e-2, 1.0), "wind_scale": (0.001, 1.0, 3.0)},
    "gp": {"variance": (5.0, 15.0), "lengthscale_m": (4.0, 7.0, 12.0)},
}
FULL_GRIDS: dict[str, Grid] = {
    "kernel-dmv": {"kernel_size": (1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0),
                   "evaluation_radius": (1.0, 2.0, 3.0, 10.0)},
    "td-kernel-dmvw": {"kernel_size": (2.0, 4.0, 7.0, 10.0), "evaluation_radius": (3.0, 10.0),
                       "time_scale": (0.0, 1e-3, 1e-2, 1.0),
                       "wind_scale": (0.001, 1.0, 3.0)},
    "gp": {"variance": (1.0, 5.0, 15.0, 50.0), "lengthscale_m": (3.0, 5.0, 7.0, 10.0, 15.0)},
}


@dataclass(frozen=True)
class TuningSpec:
    """Everything that defines a tuning run; equal specs give equal tables."""

    train_seeds: tuple[int, ...] = (100, 101, 102, 103)
    heldout_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    methods: tuple[str, ...] = TUNED
    grids: Mapping[str, Grid] = field(default_factory=lambda: QUICK_GRIDS)
    flight: OfflineSpec = field(default_factory=OfflineSpec)  # experiment 1's generator
    cell_m: float = 2.0  # map cell (m) of every method, and the model cell of the config
    chunk: int = 8  # settings per task


QUICK = TuningSpec()
FULL = TuningSpec(train_seeds=tuple(range(100, 110)), grids=FULL_GRIDS, cell_m=1.0)


def settings_grid(method: str, grid: Grid) -> list[Settings]:
    """Every combination of the grid's values (in order), plus the paper's settings."""
    keys = list(grid)
    out = [dict(zip(keys, map(float, vals), strict=True))
           for vals in itertools.product(*(grid[k] for k in keys))]
    paper = PAPER.get(method)
    if paper is not None and paper not in out:
        out.append(dict(paper))
    return out


def label(settings: Mapping[str, float]) -> str:
    """'evaluation_radius=10 kernel_size=10' (keys sorted: equal dicts, equal labels)."""
    return " ".join(f"{k}={settings[k]:g}" for k in sorted(settings))


def fit_settings(spec: TuningSpec, method: str, phase: str, seed: int,
                 settings_list: Sequence[Settings], meas: Measurements,
                 src: tuple[float, float]) -> list[dict]:
    """Fit `method` with each settings dict to one flight; one row each. Never raises: a
    failed fit is a row with NaN error and the exception text."""
    fl = dataclasses.replace(spec.flight, cell_m=spec.cell_m)
    cfg = model_config(fl)
    site = Site(fl.east_range, fl.north_range, spec.cell_m)
    extra: dict = {"cell_m": None} if method in ("kernel-dmv", "td-kernel-dmvw") else {}
    if method == "gp":
        extra["seed"] = seed
    rows = []
    for st in settings_list:
        row = {"phase": phase, "method": method, "setting": label(st),
               "settings": json.dumps(st), "is_paper": st == PAPER.get(method), "seed": seed,
               "src_east_m": src[0], "src_north_m": src[1], "est_east_m": math.nan,
               "est_north_m": math.nan, "error_m": math.nan, "error": ""}
        t0 = time.perf_counter()
        try:
            m = make(method, cfg=cfg, **extra, **st).fit(meas, site)
            e, n = m.source()
            row.update(est_east_m=float(e), est_north_m=float(n),
                       error_m=float(math.hypot(e - src[0], n - src[1])))
        except Exception as exc:  # report, don't lose the sweep
            row["error"] = f"{type(exc).__name__}: {exc}"[:200]
        row["fit_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def score(errors: Sequence[float]) -> tuple[float, float]:
    """(median, 90th percentile) error (m), a NaN (failed fit) counting as infinite."""
    e = np.asarray(errors, float)
    e = np.where(np.isfinite(e), e, np.inf)
    if e.size == 0:
        return math.inf, math.inf
    return float(np.median(e)), float(np.percentile(e, 90, method="higher"))


def stats(errors: Sequence[float]) -> dict:
    """n, failed, median and p90 (m) of the finite errors (as experiments.summarise), and
    the success rate (< SUCCESS_M m, a failure counting as a miss)."""
    e = np.asarray(errors, float)
    ok = np.isfinite(e)
    good = e[ok]
    return {"n": int(e.size), "failed": int((~ok).sum()),
            "median": float(np.median(good)) if ok.any() else math.nan,
            "p90": float(np.percentile(good, 90)) if ok.any() else math.nan,
            "success": float(np.mean(np.where(ok, e, np.inf) < SUCCESS_M)) if e.size else 0.0}


def table(rows: Sequence[Mapping], method: str, phase: str = "train"
          ) -> dict[str, tuple[Settings, list[float]]]:
    """setting label -> (settings, errors) for one method and phase, in first-seen order."""
    out: dict[str, tuple[Settings, list[float]]] = {}
    for r in rows:
        if r["method"] == method and r["phase"] == phase:
            st = json.loads(r["settings"]) if isinstance(r["settings"], str) else r["settings"]
            out.setdefault(r["setting"], (st, []))[1].append(float(r["error_m"]))
    return out


def select_best(rows: Sequence[Mapping], method: str) -> Settings:
    """The training setting with the lowest score (median, then p90, then first seen)."""
    tab = table(rows, method, "train")
    if not tab:
        raise ValueError(f"no training rows for {method!r}")
    best = min(enumerate(tab.values()), key=lambda ie: (*score(ie[1][1]), ie[0]))
    return dict(best[1][0])


def _chunks(xs: Sequence, n: int) -> list[Sequence]:
    return [xs[i:i + n] for i in range(0, len(xs), max(1, n))]


def run(spec: TuningSpec, out: str | Path | None = None, executor: Executor | None = None,
        workers: int | None = None, log: Callable[..., None] = print
        ) -> tuple[list[dict], dict[str, Settings]]:
    """Grid search on the training flights, then the best and the paper's settings on the
    held-out flights, through `executor` (default: a process pool of `workers`, default the
    cores). Returns (rows, best settings per method); writes the outputs into `out`."""
    bad = [m for m in spec.methods if m not in spec.grids]
    if bad:
        raise ValueError(f"no grid for {bad}")
    own = executor is None
    ex = executor or process_pool(workers)
    t0 = time.perf_counter()
    grids = {m: settings_grid(m, spec.grids[m]) for m in spec.methods}
    try:
        seeds = list(dict.fromkeys(spec.train_seeds + spec.heldout_seeds))
        fl = {s: ex.submit(make_flight, spec.flight, s) for s in seeds}
        flights = {s: f.result()[:2] for s, f in fl.items()}
        log(f"{len(flights)} flights in {time.perf_counter() - t0:.1f} s")
        futs = [ex.submit(fit_settings, spec, m, "train", s, ch, *flights[s])
                for m in spec.methods for ch in _chunks(grids[m], spec.chunk)
                for s in spec.train_seeds]
        rows = [r for f in progress(futs, desc="training fits", unit="job")
                for r in f.result()]
        best = {m: select_best(rows, m) for m in spec.methods}
        log(f"{len(rows)} training fits, {time.perf_counter() - t0:.1f} s; best: {best}")
        futs = [ex.submit(fit_settings, spec, m, "heldout", s,
                          [best[m]] + ([PAPER[m]] if m in PAPER and PAPER[m] != best[m]
                                       else []), *flights[s])
                for m in spec.methods for s in spec.heldout_seeds]
        rows += [r for f in progress(futs, desc="held-out fits", unit="job")
                 for r in f.result()]
    finally:
        if own:
            ex.shutdown()
    wall = time.perf_counter() - t0
    log(f"{len(rows)} fits, {wall:.1f} s in all")
    if out is not None:
        write(rows, best, spec, Path(out), wall)
    return rows, best


def _fmt(s: Mapping) -> str:
    return (f"{s['median']:.1f} | {s['p90']:.1f} | {s['success']:.0%}"
            if math.isfinite(s["median"]) else f"- | - | {s['success']:.0%}")


def summarise(rows: Sequence[Mapping], best: Mapping[str, Settings]) -> str:
    """The markdown tables: best vs paper (training, held-out), then per-parameter profiles."""
    lines = ["| method | settings | which | train median (m) | train p90 (m) | train success "
             "| held-out median (m) | held-out p90 (m) | held-out success | grid size |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m, b in best.items():
        tr, ho = table(rows, m, "train"), table(rows, m, "heldout")
        for which, st in (("best", b), ("paper", PAPER.get(m))):
            if st is None:
                continue
            lab = label(st)
            a = stats(tr[lab][1]) if lab in tr else None
            h = stats(ho[lab][1]) if lab in ho else None
            lines.append(f"| {m} | `{lab}` | {which} | "
                         f"{_fmt(a) if a else '- | - | -'} | {_fmt(h) if h else '- | - | -'} | "
                         f"{len(tr)} |")
    lines += ["", "Best training median error (m) per value of each parameter (the other "
              "parameters at their best for that value):", ""]
    for m in best:
        tr = table(rows, m, "train")
        keys = list(next(iter(tr.values()))[0]) if tr else []
        for k in keys:
            vals = sorted({st[k] for st, _ in tr.values() if k in st})
            prof = [min(score(e)[0] for st, e in tr.values() if st.get(k) == v) for v in vals]
            lines.append(f"- {m}, {k}: " + ", ".join(
                f"{v:g}: {p:.1f}" for v, p in zip(vals, prof, strict=True)))
    return "\n".join(lines)


def heldout_detail(rows: Sequence[Mapping], best: Mapping[str, Settings]) -> str:
    """Per held-out seed: the best and the paper's error (m)."""
    seeds = sorted({int(r["seed"]) for r in rows if r["phase"] == "heldout"})
    lines = ["| method | which | " + " | ".join(f"seed {s}" for s in seeds) + " |",
             "|---|---|" + "---|" * len(seeds)]
    for m, b in best.items():
        for which, st in (("best", b), ("paper", PAPER.get(m))):
            if st is None:
                continue
            err = {int(r["seed"]): float(r["error_m"]) for r in rows
                   if r["phase"] == "heldout" and r["method"] == m and r["setting"] == label(st)}
            lines.append(f"| {m} | {which} | " + " | ".join(
                f"{err.get(s, math.nan):.1f}" for s in seeds) + " |")
    return "\n".join(lines)


def write(rows: Sequence[Mapping], best: Mapping[str, Settings], spec: TuningSpec, out: Path,
          wall_s: float) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "tuning.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    (out / "best_settings.json").write_text(json.dumps(best, indent=2) + "\n")
    f = spec.flight
    (out / "tuning.md").write_text(
        f"# Settings grid search (Kernel DM+V, TD Kernel DM+V/W, GP)\n\n"
        f"Training flights: seeds {list(spec.train_seeds)}; held-out: seeds "
        f"{list(spec.heldout_seeds)}. Experiment 1's flights: {f.n_east * f.n_north}-waypoint "
        f"lawnmower over {f.east_range[1] - f.east_range[0]:g} m x "
        f"{f.north_range[1] - f.north_range[0]:g} m, {f.hover_s:g} s hovers, {f.wind_kind} "
        f"wind {f.wind_speed_mps:g} m/s, {f.noise_fraction:.0%} noise. Map cell "
        f"{spec.cell_m:g} m. Score: median error over the training flights (then p90). "
        f"Success: error < {SUCCESS_M:g} m. Units: kernel_size m, evaluation_radius in kernel "
        f"sizes, time_scale 1/s, wind_scale s, lengthscale_m m. {len(rows)} fits "
        f"({sum(float(r['fit_s']) for r in rows):.0f} s of fitting), wall time "
        f"{wall_s:.0f} s.\n\n{summarise(rows, best)}\n\n## Held-out errors (m)\n\n"
        f"{heldout_detail(rows, best)}\n")


def load_best_settings(path: str | Path) -> dict[str, Settings]:
    """best_settings.json (a file or the run directory) -> {method: kwargs for methods.make}."""
    p = Path(path)
    if p.is_dir():
        p = p / "best_settings.json"
    return {str(k): dict(v) for k, v in json.loads(p.read_text()).items()}


def main(argv: list[str] | None = None) -> int:
    ap = ArgParser(prog="sim-harness tune", description=doc_summary(__doc__))
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help="4 training flights, small grids, 2 m cells (default)")
    mode.add_argument("--full", action="store_true",
                      help="10 training flights, full grids, 1 m cells")
    ap.add_argument("--out", default=f"runs/tuning-{time.strftime('%Y%m%d-%H%M%S')}",
                    help="output directory (default: runs/tuning-<time>)")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    ap.add_argument("--methods", type=choice_list(TUNED, "methods"), default=None,
                    help=f"comma-separated subset of {','.join(TUNED)} (default: all)")
    args = ap.parse_args(argv)
    ap.out_dir(args.out)  # before the fits: a bad --out must not cost the run
    spec = FULL if args.full else QUICK
    if args.methods:
        spec = dataclasses.replace(spec, methods=args.methods)
    rows, best = run(spec, args.out, workers=args.workers)
    print(summarise(rows, best))
    out = Path(args.out)
    print(f"wrote {out / 'tuning.csv'}, {out / 'tuning.md'}, {out / 'best_settings.json'}")
    return 0 if all(math.isfinite(float(r["error_m"])) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
