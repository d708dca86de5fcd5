"""`make bench`: figures for the hot path, numba vs the plain-numpy reference, same run.

Scale (the paper's offline scale): an 80 m x 80 m search area at 1 cell/m^2 (a 165 x 165
simulation: twice the area per side plus two cells), a 10-minute flight at 0.1 s steps
(6000 steps), 16 waypoints with 30 readings each (480), an 80 x 80 candidate grid.
Prints one table (numba fast path, plain-numpy reference, their ratio, and the previous
run's numba figure if bench_results/bench.json exists) and writes bench_results/bench.json,
with the machine it ran on (cores, CPU model, memory, versions) and its load (the 1/5/15-min
load averages before and after, and `--note`, e.g. that other jobs shared the machine); the
printed text goes beside it as bench.txt. Online updates are timed on one numba thread (the
companion computer's budget).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np

from agent.io.config import config_from_dict
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.localize import localize, warm_up

from .bench_fluid import bench_step
from .synth import lawnmower


def paper_scale_config():
    return config_from_dict({
        "site": {"east_m": [0, 80], "north_m": [0, 80]},
        "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0, "dt_s": 0.1, "spinup_s": 0.0},
        "fence": {"margin_m": 0.0},
        "flight": {"start_waypoints": [[10, 10], [70, 70]]},
    })


def paper_scale_flight(seed: int = 0) -> Measurements:
    """16 waypoints x 30 readings over 600 s; readings from a Gaussian plume formula
    (cheap: the benchmark times the agent, not the truth)."""
    return scaling_flight(80.0, 480, seed)


def scaling_config(side_m: float):
    """The paper-scale config on a side_m x side_m site (1 m cells and candidates)."""
    return config_from_dict({
        "site": {"east_m": [0, side_m], "north_m": [0, side_m]},
        "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0, "dt_s": 0.1, "spinup_s": 0.0},
        "fence": {"margin_m": 0.0},
        "flight": {"start_waypoints": [[side_m / 8, side_m / 8],
                                       [7 * side_m / 8, 7 * side_m / 8]]},
    })


def scaling_flight(side_m: float, n_readings: int, seed: int = 0) -> Measurements:
    """The paper-scale flight pattern on a side_m site: 16 lawnmower waypoints, n_readings
    spread evenly over max(600 s, n_readings / 100 Hz) (a sensor logs at most 100 Hz, so a
    long log is a long flight), the source at (0.625, 0.5) x side_m, the wind 2.5 m/s from
    the east swinging +-29 deg (period 377 s). Readings from a Gaussian plume formula."""
    rng = np.random.default_rng(seed)
    wps = lawnmower((0, side_m), (0, side_m))
    n = int(n_readings)
    t = np.linspace(0.1, max(600.0, n / 100.0), n)
    idx = (np.arange(n) * 16) // n
    e, nn = wps[idx, 0], wps[idx, 1]
    theta = np.pi + 0.5 * np.sin(t / 60.0)
    we, wn = 2.5 * np.cos(theta), 2.5 * np.sin(theta)
    dx, dy = e - 0.625 * side_m, nn - 0.5 * side_m
    ux, uy = we / 2.5, wn / 2.5
    along = dx * ux + dy * uy
    cross = -dx * uy + dy * ux
    sig = np.sqrt(2 * 2.0 * np.maximum(along, 0.1) / 2.5) + 0.5
    c = np.where(along > 0, 500 / (np.sqrt(2 * np.pi) * sig * 2.5)
                 * np.exp(-0.5 * (cross / sig) ** 2), 0.0)
    gas = 420 + c * (1 + 0.1 * rng.standard_normal(n)) + 2 * rng.standard_normal(n)
    return Measurements(t_s=t, east_m=e, north_m=nn, gas=gas, wind_east_mps=we,
                        wind_north_mps=wn)


def time_localize(backend: str, repeats: int = 1) -> float:
    """Best-of-`repeats` wall time (s) of one offline localization at the paper's scale."""
    cfg, meas = paper_scale_config(), paper_scale_flight()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        localize(meas, cfg, backend=backend)
        best = min(best, time.perf_counter() - t0)
    return float(best)


def peak_memory_mb(backend: str) -> float:
    """Peak numpy/Python allocation (MB, tracemalloc) during one offline localization."""
    cfg, meas = paper_scale_config(), paper_scale_flight()
    localize(meas, cfg, backend=backend)  # warm: JIT and caches are not the agent's memory
    tracemalloc.start()
    try:
        localize(meas, cfg, backend=backend)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def time_online_updates(rule: str, backend: str = "numba", side_m: float = 80.0,
                        spacing_m: float = 1.0) -> dict:
    """One online update per hover of the paper-scale flight (new hover's readings ->
    simulation advanced -> posterior -> next waypoint), timed for the last 8 of 16 hovers
    (late in the 10-minute flight, where M is largest). Returns p50/p95 in ms. `side_m`:
    the same flight on a larger site (`scaling_config`); `spacing_m`: its candidates'."""
    import dataclasses

    from agent.io.config import fence_box
    from agent.science.coarse_to_fine import online_params
    from agent.science.ogs import OneShotGridSearch
    from agent.science.planner import choose_next
    from agent.science.wind import WindSeries

    cfg, meas = ((paper_scale_config(), paper_scale_flight()) if side_m == 80.0 else
                 (scaling_config(side_m), scaling_flight(side_m, 480)))
    if spacing_m != 1.0:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(
            cfg.model, candidate_spacing_m=float(spacing_m)))
    wind = WindSeries.from_samples(meas.t_s, meas.wind_east_mps, meas.wind_north_mps)
    # the flight's candidates (agent.search.Search): coarser above model.online_candidates
    ogs = OneShotGridSearch(online_params(model_params(cfg)), float(meas.t_s[0]),
                            backend=backend)
    times = []
    for h in range(16):
        sl = slice(30 * h, 30 * (h + 1))
        t0 = time.perf_counter()
        ogs.add_readings(meas.t_s[sl], meas.east_m[sl], meas.north_m[sl], meas.gas[sl], wind)
        post = ogs.posterior()
        cur = (float(meas.east_m[sl][-1]), float(meas.north_m[sl][-1]))
        choose_next(rule, ogs, post, cur, fence_box(cfg), cfg.flight.max_leg_m)
        times.append(time.perf_counter() - t0)
    late = np.array(times[8:]) * 1e3
    return {"p50_ms": float(np.percentile(late, 50)), "p95_ms": float(np.percentile(late, 95))}


#: The scaling table: site sides (m) x readings (`scaling_flight`).
SCALING_SIDES = (80, 160, 320, 640)
SCALING_READINGS = (1_000, 10_000, 100_000, 1_000_000)


def localize_cost(side_m: float, n_readings: int) -> dict:
    """One offline localization of `scaling_flight(side_m, n_readings)` (readings already
    in memory: the CSV is not timed): wall time (s) and tracemalloc peak (MB) in the same
    run, or the refusal of the memory limit before work."""
    from agent.io.config import ConfigError
    from agent.science.cost import cost, time_cost
    from agent.science.ogs import window_ids

    cfg, meas = scaling_config(side_m), scaling_flight(side_m, n_readings)
    ids, _ = window_ids(meas.t_s, meas.east_m, meas.north_m, cfg.model.window_s)
    params = model_params(cfg)
    modelled = time_cost(params, int(ids[-1]) + 1, float(meas.t_s[-1] - meas.t_s[0]), len(meas),
                         refine=True, wind_speed_mps=2.5).total_s
    modelled_mb = cost(params, int(ids[-1]) + 1, refine=True).total_bytes / 2**20
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        try:
            post, _ = localize(meas, cfg)
        except ConfigError as e:
            return {"side_m": side_m, "readings": n_readings, "refused": str(e)}
        dt = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    out = {"side_m": side_m, "readings": n_readings, "time_s": dt, "modelled_s": modelled,
           "peak_mb": peak, "modelled_mb": modelled_mb,
           "map_m": [post.map_east_m, post.map_north_m], "p_leak": post.p_leak,
           "area95_m2": post.area95_m2}
    if "coarse_to_fine" in post.extra:
        out["coarse_to_fine"] = post.extra["coarse_to_fine"]
    return out


def coarse_to_fine_cost(sides=(500.0, 2000.0), n_readings: int = 480) -> dict:
    """Large sites at 1 m candidates (`localize_cost`, coarse-to-fine above
    model.coarse_to_fine_candidates), each with its time as a ratio to the paper-scale
    site's (80 m, measured first in the same run, JIT warm) and the tracemalloc peak."""
    warm_up()  # JIT, caches, also of the large-site kernels
    localize(paper_scale_flight(), paper_scale_config())
    base = localize_cost(80.0, n_readings)
    rows = [base]
    for s in sides:
        row = localize_cost(float(s), n_readings)
        if "time_s" in row:
            row["time_ratio"] = row["time_s"] / base["time_s"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    return {"cells": rows}


def time_model_constants() -> dict:
    """The time model's per-unit costs on this machine, one core (`agent.science.cost`'s
    T_* constants, in ns): an explicit pass per cell (160^2 and 1000^2 grids), a generic
    read and a grid read per candidate, scoring per candidate x level x error scale x
    window (32 windows) and its fixed part (4 windows). Best of 3 each."""
    from agent.io.config import config_from_dict
    from agent.science import fluid_kernels as fk
    from agent.science.ogs import Observations, score_marginal

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    warm_up()

    def best(f) -> float:
        out = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            f()
            out = min(out, time.perf_counter() - t0)
        return out

    try:
        rng = np.random.default_rng(0)
        out = {}
        for n in (160, 1000):
            x, tmp = rng.random((n + 2, n + 2)), np.zeros((n + 2, n + 2))
            box = np.array([1, n, 1, n], dtype=np.int64)
            out[f"pass_per_cell_{n}_ns"] = best(lambda x=x, tmp=tmp, box=box: (
                fk.diffuse_explicit_box(x, tmp, 0.075, 10, box.copy(), 0.0))) / (
                10 * n * n) * 1e9
        x, m = rng.random((1002, 1002)), 250_000
        sx, sy, row = rng.uniform(0, 500, m), rng.uniform(0, 500, m), np.zeros((1, m))
        p = np.array([700.0])
        out["read_per_candidate_ns"] = best(lambda: fk.sample_shifted_serial(
            x, p, p, sx, sy, row)) / m * 1e9
        box, acc = np.array([1, 1000, 1, 1000], dtype=np.int64), np.zeros(m)
        out["grid_read_per_candidate_ns"] = best(lambda: fk.add_shifted_grid(
            x, 700.3, 700.2, 1, 500, 500, box, 1.0, acc)) / m * 1e9
        cfg = config_from_dict({})
        params = model_params(cfg)
        levels = np.geomspace(1.0, 1e5, cfg.model.release_levels)
        e_lv, n_c = cfg.model.model_error_levels, 65536
        per = {}
        for k in (4, 32):
            M = rng.random((k, n_c)) * (rng.random((k, n_c)) < 0.2)
            obs = Observations(g=rng.random(k) * 10, n=np.full(k, 15.0), w=np.ones(k),
                               east=np.zeros(k), north=np.zeros(k),
                               duration_s=np.full(k, 20.0))
            per[k] = best(lambda M=M, obs=obs: score_marginal(M, obs, levels, params)) / (
                n_c * len(levels) * e_lv) * 1e9
        out["score_per_window_ns"] = (per[32] - per[4]) / 28
        out["score_fixed_ns"] = per[4] - 4 * out["score_per_window_ns"]
        return out
    finally:
        numba.set_num_threads(threads)


def growth_exponent(x, y) -> float:
    """Least-squares slope of log y on log x (NaN with fewer than 2 points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def scaling(sides=SCALING_SIDES, readings=SCALING_READINGS, full: bool = False,
            online_side_m: float | None = 500.0) -> dict:
    """The scaling table: every site side at the fewest readings and every reading count on
    the smallest site (`full`: every pair), time and peak memory per cell, and the growth
    exponents against site area and readings; the online update p95 (one core) on a
    `online_side_m` site. JIT is warmed first."""
    from agent.io.args import progress_bar

    cells = ([(s, r) for s in sides for r in readings] if full else
             [(s, readings[0]) for s in sides] + [(sides[0], r) for r in readings[1:]])
    localize(paper_scale_flight(), paper_scale_config())  # JIT, caches
    bar = progress_bar(len(cells) + (2 if online_side_m else 0), desc="scaling", unit="cell")
    rows = []
    for s, r in cells:
        rows.append(localize_cost(float(s), int(r)))
        bar.update()
    done = [x for x in rows if "time_s" in x]

    def fit(key, along, fixed_key, fixed):
        pts = [x for x in done if x[fixed_key] == fixed]
        return growth_exponent([x[along] ** (2 if along == "side_m" else 1) for x in pts],
                               [x[key] for x in pts])

    out = {"cells": rows, "exponents": {
        "time_vs_area": fit("time_s", "side_m", "readings", readings[0]),
        "memory_vs_area": fit("peak_mb", "side_m", "readings", readings[0]),
        "time_vs_readings": fit("time_s", "readings", "side_m", float(sides[0])),
        "memory_vs_readings": fit("peak_mb", "readings", "side_m", float(sides[0]))}}
    if online_side_m:
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            for rule in ("map", "info"):
                out[f"online_{rule}_{online_side_m:g}m"] = time_online_updates(
                    rule, side_m=online_side_m)
                bar.update()
        finally:
            numba.set_num_threads(threads)
    bar.close()
    return out


def print_scaling(sc: dict) -> None:
    print(f"{'site':>8}{'readings':>11}{'time':>10}{'modelled':>10}{'peak memory':>14}"
          f"{'modelled':>12}")
    for x in sc["cells"]:
        head = f"{x['side_m']:>6.0f} m{x['readings']:>11,}"
        if "refused" in x:
            print(f"{head}   refused: {x['refused']}")
        else:
            print(f"{head}{x['time_s']:>9.3g}s{x['modelled_s']:>9.3g}s"
                  f"{x['peak_mb']:>11.4g} MB{x.get('modelled_mb', math.nan):>9.4g} MB")
    e = sc["exponents"]
    print(f"growth exponents: time ~ area^{e['time_vs_area']:.2f}, memory ~ "
          f"area^{e['memory_vs_area']:.2f}; time ~ readings^{e['time_vs_readings']:.2f}, "
          f"memory ~ readings^{e['memory_vs_readings']:.2f}")
    for k, v in sc.items():
        if k.startswith("online_"):
            print(f"{k.replace('_', ' ')} (1 core): p50 {v['p50_ms']:.0f} ms, "
                  f"p95 {v['p95_ms']:.0f} ms")


def cold_start_s(backend: str = "numba") -> float:
    """First localization in a fresh process (imports, JIT from cache or compile)."""
    code = ("import time; t=time.perf_counter(); "
            f"from sim_harness.bench import time_localize; time_localize({backend!r}); "
            "print(time.perf_counter()-t)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip().splitlines()[-1])


def compile_s() -> float:
    """`agent.localize.warm_up()` in a fresh process with an empty JIT cache: the one-off
    compile of a fresh install (later starts load the cache: `cold_start_s`)."""
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        out = subprocess.run(
            [sys.executable, "-c", "from agent.localize import warm_up; print(warm_up())"],
            capture_output=True, text=True, check=True,
            env={**os.environ, "NUMBA_CACHE_DIR": cache})
    return float(out.stdout.strip().splitlines()[-1])


def measure() -> tuple[list[tuple[str, float, float, str]], dict]:
    """Every figure, fast path and plain reference in the same run: (rows, json dict)."""
    from agent.io.args import progress_bar

    bar = progress_bar(10, desc="bench", unit="figure")

    def done(x):
        bar.update()
        return x

    step = done(bench_step(160, 200))
    rows = [
        ("plume step 160x160, explicit", step["uniform_numba_ms"],
         step["uniform_reference_ms"], "ms"),
        ("plume step 160x160, implicit (Jacobi)", step["uniform_implicit_numba_ms"],
         step["uniform_implicit_reference_ms"], "ms"),
        ("OGS read, 480 x 6400", step["sample_shifted_numba_ms"],
         step["sample_shifted_reference_ms"], "ms"),
        ("offline localization, paper scale", done(time_localize("numba", repeats=3)),
         done(time_localize("reference")), "s"),
    ]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # the online target is one core
    try:
        for rule in ("map", "info"):
            fast = done(time_online_updates(rule))
            ref = done(time_online_updates(rule, "reference"))
            rows.append((f"online update, {rule}, p50 (1 core)", fast["p50_ms"],
                         ref["p50_ms"], "ms"))
            rows.append((f"online update, {rule}, p95 (1 core)", fast["p95_ms"],
                         ref["p95_ms"], "ms"))
    finally:
        numba.set_num_threads(threads)
    rows.append(("cold start (first localization)", done(cold_start_s("numba")),
                 cold_start_s("reference"), "s"))
    rows.append(("JIT compile, empty cache (warm_up)", done(compile_s()), math.nan, "s"))
    rows.append(("peak memory, localization", peak_memory_mb("numba"),
                 done(peak_memory_mb("reference")), "MB"))
    bar.close()
    out = {"machine": platform.processor() or platform.machine(),
           "cores": os.cpu_count(), "numba_threads": threads, "step": step,
           "figures": {name: {"numba": a, "reference": b if math.isfinite(b) else None,
                              "unit": unit}
                       for name, a, b, unit in rows}}
    return rows, out


def machine_info() -> dict:
    """The machine a bench ran on: cores (os.cpu_count, the affinity mask's), CPU model
    (/proc/cpuinfo's first 'model name', else platform.processor), total memory (MB,
    /proc/meminfo), OS, Python, numpy and numba versions."""
    cpu, mem = platform.processor() or platform.machine(), None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem = int(line.split()[1]) / 1024  # kB -> MB
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {"cores": os.cpu_count(), "cores_usable": usable, "cpu_model": cpu,
            "memory_total_mb": mem, "os": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__}


def load_average() -> list[float] | None:
    """os.getloadavg() (1, 5, 15 min), None where the OS has none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


class _Tee:
    """stdout and a list of what was printed (the bench's text, saved beside its JSON)."""

    def __init__(self, stream):
        self.stream, self.parts = stream, []

    def write(self, s: str) -> int:
        self.parts.append(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


def main(argv: list[str] | None = None, *, measure_scaling: Callable[..., dict] = scaling,
         show_scaling: Callable[[dict], None] = print_scaling) -> int:
    """The command; `measure_scaling` / `show_scaling`: the scaling table's measurement and
    its printing (`scaling`, `print_scaling` unless given)."""
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        return _main(argv, tee, measure_scaling, show_scaling)
    finally:
        sys.stdout = tee.stream


def _main(argv: list[str] | None, tee: _Tee, scaling: Callable[..., dict],
          print_scaling: Callable[[dict], None]) -> int:
    import datetime

    from agent.io.args import ArgParser

    ap = ArgParser(prog="sim-harness bench", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench_results/bench.json",
                    help="JSON written here; an existing file is kept as *.prev.json and "
                         "compared against")
    ap.add_argument("--scaling", choices=("cross", "full", "off"), default="cross",
                    help="the scaling table: every site side at 1k readings and every "
                         "reading count at 80 m (cross, default), all 16 cells (full; "
                         "long), or none")
    ap.add_argument("--quick", action="store_true",
                    help="only a small scaling table (sides 40/80 m, 300/3000 readings; "
                         "seconds): checks the machinery, not the figures")
    ap.add_argument("--large", action="store_true",
                    help="also the 500 m and 2000 m sites at 1 m candidates "
                         "(coarse-to-fine at 2000 m), time as a ratio to the 80 m site's "
                         "in the same run; ~1-3 min")
    ap.add_argument("--note", default="",
                    help="free text saved with the figures, e.g. 'other jobs shared the "
                         "machine' (the load averages are recorded either way)")
    args = ap.parse_args(argv)
    started = {"utc": datetime.datetime.now(datetime.UTC).isoformat(
        timespec="seconds"), "load_before": load_average()}
    out_path = Path(args.out)
    if out_path.suffix != ".json":
        ap.error(f"--out {out_path}: give a file name ending in .json")
    ap.out_dir(out_path.parent)  # before the measurements (minutes), not after
    prev = {}
    if out_path.exists():
        prev = json.loads(out_path.read_text()).get("figures", {})
        out_path.replace(out_path.with_suffix(".prev.json"))
    if args.quick:
        sc = scaling((40, 80), (300, 3000), online_side_m=None)
        print_scaling(sc)
        _write(out_path, {"scaling": sc}, started, args, tee)
        return 0
    rows, out = measure()
    print(f"{'figure':<40}{'numba':>11}{'reference':>13}{'ratio':>8}{'previous':>13}")
    for name, a, b, unit in rows:
        was = prev.get(name, {}).get("numba")
        was_s = f"{was:>11.3g}{unit:>2}" if was is not None else f"{'-':>13}"
        ref = f"{b:>11.3g}{unit:>2}{b / a:>7.1f}x" if math.isfinite(b) else f"{'-':>13}{'-':>8}"
        print(f"{name:<40}{a:>9.3g}{unit:>2}{ref}{was_s}")
    turb = out["step"]["turbulent_numba_ms"]
    print(f"{'TurbulentPlume step (truth), 160x160':<40}{turb:>9.3g}ms")
    if args.scaling != "off":
        out["scaling"] = scaling(full=args.scaling == "full")
        print_scaling(out["scaling"])
    if args.large:
        out["large_sites"] = coarse_to_fine_cost()
    _write(out_path, out, started, args, tee,
           f" (previous run: {out_path.with_suffix('.prev.json')})" if prev else "")
    return 0


def _write(out_path: Path, out: dict, started: dict, args, tee: _Tee, extra: str = "") -> None:
    """The JSON with the machine and its load before / after, and the printed text beside
    it (same name, .txt)."""
    out = {**out, "host": machine_info(), "run": {
        **started, "load_after": load_average(), "note": args.note,
        "argv": ["sim-harness", "bench", *sys.argv[2:]] if sys.argv[1:2] == ["bench"]
        else sys.argv}}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=2))
    print(f"wrote {out_path} and {out_path.with_suffix('.txt')}{extra}")
    load = out["run"]
    text = "".join(tee.parts) + (
        f"machine: {out['host']['cores']} cores, {out['host']['cpu_model']}, "
        f"{out['host']['memory_total_mb'] or 0:.0f} MB; load before {load['load_before']}, "
        f"after {load['load_after']}" + (f"; {args.note}" if args.note else "") + "\n")
    out_path.with_suffix(".txt").write_text(text)


if __name__ == "__main__":
    raise SystemExit(main())
