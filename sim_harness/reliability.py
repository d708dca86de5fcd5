"""Reliability of OGS's credible regions on truths the model does not share.

    sim-harness reliability --truth turbulent,semi_lagrangian,filament,intermittent \\
        --seeds 0-9 --out runs/reliability [--workers 2] [--cache runs/flight-cache]
    sim-harness reliability --truth pompy --pompy centre_rel_diff_scale=0.5 ...
    sim-harness reliability --truth pompy --leg-readings --model encounter=filaments,...

The flights are experiment 1's (`sim_harness.experiments.make_flight`: a 16-waypoint
lawnmower over 80 m x 45 m, 32 s hovers at 2 Hz, the paper's variable wind, 10% noise, a
hidden source per seed, true release 500; with `--leg-readings` the sensor reads on the legs
too), one per (truth, seed); each is localized offline
(`agent.localize.localize`, the default config with the spec's model cell). Per trial: the
MAP error, whether the true source's cell lies in the nominal 50/80/95% credible regions,
the 95% area, p_leak, the detection flag, the plume encounters (`hits`: readings over
ambient + 4 noise sigma, `agent.science.convergence.detect`) and the log score (bits over
a flat prior of the joint mass p_leak x posterior in the truth's 3 m x 3 m square,
`sim_harness.scoring`). Per
truth: the observed coverage of each level (with its 90% binomial interval), the median 95%
area (sharpness), median and p90 error, the log score's median, mean and worst.

`--pompy KEY=VALUE,...` sets the pompy truth's parameters (`PompyParams`: e.g.
centre_rel_diff_scale, puff_spread_rate, noise_gain) to span them.

Flights are cached (`--cache`, one .npz per truth, seed and flight spec) so the likelihood
can be iterated on without re-simulating the truths.

Outputs in --out: trials.csv, summary.md (the reliability table), summary.json
({truth: {"coverage50", "coverage80", "coverage95", "median_area95_m2", "median_error_m",
"p90_error_m", "detected", "trials", "log_score_median", "log_score_mean",
"log_score_worst"}}, rates as fractions, scores in bits) and reliability.png (nominal vs
observed coverage per truth, the binomial band of a calibrated method shaded).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agent.io.measurements import Measurements
from agent.science.convergence import detect

from .executors import process_pool
from .experiments import FULL, OfflineSpec, make_flight, model_config
from .scenario import PLUME_KINDS
from .scoring import posterior_log_score, score_stats
from .truth.pompy_plume import params_from_text

LEVELS = (0.5, 0.8, 0.95)
FIELDS = ("truth", "seed", "src_east_m", "src_north_m", "est_east_m", "est_north_m",
          "error_m", "in50", "in80", "in95", "area50_m2", "area95_m2", "p_leak", "log_score",
          "detected", "release_est", "n_readings", "hits", "max_excess", "fit_s")
#: experiment 1's flights at the 1 m model cell of the full-mode tables
SPEC = dataclasses.replace(FULL, experiments=(1,), methods=("ogs-map",))


def _key(spec: OfflineSpec, truth: str, seed: int) -> str:
    fl = (spec.east_range, spec.north_range, spec.n_east, spec.n_north, spec.hover_s,
          spec.speed_mps, spec.edge_m, spec.release_rate, spec.wind_kind, spec.wind_speed_mps,
          spec.noise_fraction, dataclasses.astuple(spec.plume))
    if spec.leg_readings:  # appended only when set: the hover-only flights keep their keys
        fl += ("legs",)
    return f"{truth}-{seed}-{hashlib.sha1(repr(fl).encode()).hexdigest()[:10]}"


def flight(spec: OfflineSpec, truth: str, seed: int, cache: Path | None = None
           ) -> tuple[Measurements, tuple[float, float]]:
    """Experiment 1's flight of `seed` through `truth`, from the cache if there."""
    path = None if cache is None else cache / f"{_key(spec, truth, seed)}.npz"
    if path is not None and path.exists():
        z = np.load(path)
        meas = Measurements(**{k: z[k] for k in z.files if k != "src"})
        return meas, (float(z["src"][0]), float(z["src"][1]))
    meas, src, _ = make_flight(spec, seed, truth)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, src=np.array(src), **{f.name: getattr(meas, f.name)
                                            for f in dataclasses.fields(meas)})
        tmp.replace(path)
    return meas, src


def model_keys(text: str) -> dict:
    """`--model` text 'key=value,...' -> {key: YAML value}, each key checked against the
    config's model section (a ValueError naming a bad one and the keys there are)."""
    import yaml

    from agent.io.config import ModelCfg

    names = {f.name for f in dataclasses.fields(ModelCfg)}
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, eq, value = part.partition("=")
        if not eq or key.strip() not in names:
            raise ValueError(f"--model: {part!r} is not key=value with a model key "
                             f"({', '.join(sorted(names))})")
        out[key.strip()] = yaml.safe_load(value)
    return out


def trial(spec: OfflineSpec, truth: str, seed: int, cache: Path | None = None,
          model: dict | None = None) -> dict:
    """Localize one flight; the row of trials.csv. `model`: config model keys set on top
    of the spec's (`--model`)."""
    from agent.localize import localize

    meas, src = flight(spec, truth, seed, cache)
    cfg = model_config(spec, model=model)
    t0 = time.perf_counter()
    post, _ = localize(meas, cfg)
    fit_s = time.perf_counter() - t0
    g = post.grid
    jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
    row = {"truth": truth, "seed": seed, "src_east_m": src[0], "src_north_m": src[1],
           "est_east_m": post.map_east_m, "est_north_m": post.map_north_m,
           "error_m": math.hypot(post.map_east_m - src[0], post.map_north_m - src[1]),
           "area50_m2": post.area50_m2, "area95_m2": post.area95_m2,
           "p_leak": getattr(post, "p_leak", math.nan),
           "detected": getattr(post, "detected", True),
           "release_est": post.release_rate, "n_readings": len(meas), "fit_s": fit_s,
           "log_score": posterior_log_score(post, src[0], src[1])}
    d = detect(np.asarray(meas.gas, float), post.ambient, cfg.sensor.noise_floor)
    row.update(hits=d.n_hits, max_excess=d.max_excess)  # readings > ambient + 4 sigma
    for lv in LEVELS:
        row[f"in{round(lv * 100)}"] = bool(post.credible_mask(lv)[jn, ie])
    return row


def binomial_interval(n: int, p: float, conf: float = 0.9) -> tuple[float, float]:
    """Central interval of the observed fraction k/n when the true rate is p (exact
    binomial quantiles): where a calibrated method's coverage falls with prob >= conf."""
    from math import comb

    pmf = np.array([comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)])
    cdf = np.cumsum(pmf)
    lo = int(np.searchsorted(cdf, (1 - conf) / 2))
    hi = int(np.searchsorted(cdf, 1 - (1 - conf) / 2))
    return lo / n, min(hi, n) / n


def summarise(rows: Sequence[dict]) -> dict:
    out = {}
    for truth in dict.fromkeys(r["truth"] for r in rows):
        rr = [r for r in rows if r["truth"] == truth]
        err = np.array([float(r["error_m"]) for r in rr])
        out[truth] = {f"coverage{round(lv * 100)}": float(np.mean(
            [r[f"in{round(lv * 100)}"] in (True, "True") for r in rr])) for lv in LEVELS}
        out[truth].update(
            median_area95_m2=float(np.median([float(r["area95_m2"]) for r in rr])),
            median_error_m=float(np.median(err)), p90_error_m=float(np.percentile(err, 90)),
            success=float(np.mean(err < 5.0)),
            detected=float(np.mean([r["detected"] in (True, "True") for r in rr])),
            trials=len(rr),
            **{f"log_score_{k}": v for k, v in
               score_stats([r.get("log_score") for r in rr]).items()})
    return out


def _bits(v) -> str:
    return "-" if v is None else f"{v:+.1f}"


def table(summary: dict) -> str:
    lines = ["| truth | trials | coverage 50% | coverage 80% | coverage 95% | median 95% area "
             "| median error | p90 error | success (< 5 m) | detected "
             "| log score median / mean / worst |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t, s in summary.items():
        lines.append(f"| {t} | {s['trials']} | {s['coverage50']:.0%} | {s['coverage80']:.0%} "
                     f"| {s['coverage95']:.0%} | {s['median_area95_m2']:.0f} m^2 | "
                     f"{s['median_error_m']:.1f} m | {s['p90_error_m']:.1f} m | "
                     f"{s['success']:.0%} | {s['detected']:.0%} | "
                     f"{_bits(s.get('log_score_median'))} / {_bits(s.get('log_score_mean'))} / "
                     f"{_bits(s.get('log_score_worst'))} |")
    return "\n".join(lines)


def plot(summary: dict, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.6))
    n = max(s["trials"] for s in summary.values())
    xs = np.linspace(0.3, 1.0, 36)
    band = np.array([binomial_interval(n, x) for x in xs])
    ax.fill_between(xs, band[:, 0], band[:, 1], color="0.85",
                    label=f"90% band of a calibrated method ({n} trials)")
    ax.plot([0, 1], [0, 1], color="0.4", lw=0.8, ls="--")
    for t, s in summary.items():
        ax.plot(LEVELS, [s[f"coverage{round(lv * 100)}"] for lv in LEVELS], "o-",
                label=f"{t} (95% area {s['median_area95_m2']:.0f} m^2)")
    ax.set_xlim(0.3, 1.0)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("nominal credible level")
    ax.set_ylabel("observed coverage (truth inside the region)")
    ax.set_title(title or "reliability of the credible regions", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(truths: Sequence[str], seeds: Sequence[int], out: Path | None,
        cache: Path | None, workers: int = 1, spec: OfflineSpec = SPEC,
        log=print, model: dict | None = None) -> tuple[list[dict], dict]:
    t0 = time.perf_counter()
    jobs = [(t, s) for t in truths for s in seeds]
    if workers > 1:
        with process_pool(workers) as ex:
            rows = list(ex.map(trial, *zip(*[(spec, t, s, cache, model) for t, s in jobs],
                                           strict=True)))
    else:
        rows = []
        for i, (t, s) in enumerate(jobs):
            rows.append(trial(spec, t, s, cache, model))
            r = rows[-1]
            log(f"[{i + 1}/{len(jobs)}] {t} seed {s}: error {r['error_m']:.1f} m, "
                f"in95 {r['in95']}, area95 {r['area95_m2']:.0f} m^2, p_leak "
                f"{r['p_leak']:.3f}")
    summary = summarise(rows)
    log(table(summary))
    log(f"{len(rows)} trials in {time.perf_counter() - t0:.0f} s")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "trials.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=FIELDS)
            w.writeheader()
            w.writerows(rows)
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        (out / "summary.md").write_text(
            f"# Reliability of the credible regions\n\nSeeds {list(seeds)}, experiment 1's "
            f"flights, model cell {spec.cell_m:g} m"
            + (", the sensor read on the legs too." if spec.leg_readings else ".")
            + (f" pompy truth: {spec.plume.pompy}." if "pompy" in truths else "")
            + f"\n\n{table(summary)}\n")
        plot(summary, out / "reliability.png")
    return rows, summary


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b) + 1)) if b else [int(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    from agent.io.args import ArgParser

    ap = ArgParser(prog="sim-harness reliability", description=(
        "How often the 50/80/95% credible regions hold the true source, on truth plumes the "
        "model does not share: experiment 1's recorded flights (a 16-waypoint lawnmower, one "
        "hidden source per seed) localized offline; writes trials.csv, summary.md, "
        "summary.json and reliability.png."))
    ap.add_argument("--truth", default=",".join(PLUME_KINDS),
                    help=f"comma-separated plume kinds ({', '.join(PLUME_KINDS)})")
    ap.add_argument("--seeds", default="0-9", help="flight seeds (hidden source, wind, "
                    "noise): e.g. 0-9 or 0,3,5")
    ap.add_argument("--out", default=f"runs/reliability-{time.strftime('%Y%m%d-%H%M%S')}",
                    help="output directory (default: runs/reliability-<time>)")
    ap.add_argument("--cache", default="runs/flight-cache",
                    help="directory of cached flights, reused across runs ('' = no cache)")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes localizing in parallel (at most the cores)")
    ap.add_argument("--cell", type=float, default=SPEC.cell_m,
                    help="the model's simulation cell, m (2 is ~4x faster than 1)")
    ap.add_argument("--pompy", default="",
                    help="the pompy truth's parameters (PompyParams), e.g. "
                    "centre_rel_diff_scale=0.5,noise_gain=1 (default: its defaults)")
    ap.add_argument("--leg-readings", action="store_true",
                    help="the sensor read on the legs between hovers too, at its rate "
                    "(default: in the hovers only)")
    ap.add_argument("--model", default="",
                    help="config model keys on top of the defaults, e.g. "
                    "encounter=filaments,meander_sd_deg=20 (YAML values)")
    args = ap.parse_args(argv)
    try:
        pompy = params_from_text(args.pompy)
        model = model_keys(args.model)
    except ValueError as e:
        ap.error(str(e))
    truths = [t for t in args.truth.split(",") if t]
    bad = [t for t in truths if t not in PLUME_KINDS]
    if bad:
        ap.error(f"--truth: unknown {bad}; choose from {', '.join(PLUME_KINDS)}")
    try:
        seeds = _seeds(args.seeds)
    except ValueError:
        ap.error(f"--seeds: got {args.seeds!r}; expected e.g. 0-9 or 0,3,5")
    spec = dataclasses.replace(SPEC, cell_m=args.cell, leg_readings=args.leg_readings,
                               plume=dataclasses.replace(SPEC.plume, pompy=pompy))
    run(truths, seeds, Path(args.out), Path(args.cache) if args.cache else None,
        workers=max(1, min(args.workers, os.cpu_count() or 1)), spec=spec, model=model)
    print(f"wrote {Path(args.out) / 'summary.md'}, reliability.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
