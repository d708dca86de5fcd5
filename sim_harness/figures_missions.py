"""The blocks of the flying agent's missions (`sim-harness evaluate`: coverage, before and
after, the misses), speed and memory (`make bench`), the defaults DESIGN.md quotes, the
sensor's lag, the pompy / issue-20 runs and real PX4 SITL in calm air."""

from __future__ import annotations

import math
import statistics

from sim_harness.doc_blocks import ReportError, Results, block, count, num, pct, table, value

# ---- RESULTS.md: the flying agent's missions (sim-harness evaluate) ----------------------

def _eval(r: Results, name: str) -> dict:
    """An evaluate summary (rule info): the JSON's flat dict (older runs nest it by rule)."""
    d = r.json(name)
    return d.get("info", d)


def _trials(r: Results, name: str) -> list[dict[str, str]]:
    return r.csv(name)


def _area95(r: Results, name: str) -> float:
    return statistics.median(float(x["area95_m2"]) for x in _trials(r, name))


def _fc(d: dict) -> str:
    return f"{d['false_convergences']}/{d['converged']}"


def _inrate(r: Results, name: str, q: int) -> float | None:
    rows = _trials(r, name)
    if rows and f"in{q}" not in rows[0]:
        return None
    return sum(x[f"in{q}"] == "True" for x in rows) / len(rows)


@block("evaluate_regimes", "evaluate_turbulent_regimes.json", "evaluate_filament_regimes.json",
       "evaluate_turbulent_merged.json", "evaluate_filament_merged.json",
       "evaluate_turbulent_merged_trials.csv", "evaluate_filament_merged_trials.csv")
def _evaluate_regimes(r: Results) -> str:
    rows = []
    for t in ("turbulent", "filament"):
        d, w = (_eval(r, f"evaluate_{t}_regimes.json"), _eval(r, f"evaluate_{t}_merged.json"))
        wtr = f"evaluate_{t}_merged_trials.csv"
        w50, w80 = _inrate(r, wtr, 50), _inrate(r, wtr, 80)
        wcov = " / ".join("-" if v is None else num(v, 2) for v in (w50, w80)) + \
            f" / {num(w['coverage95'], 2)}"
        rows.append([t, f"{pct(d['success_rate'])} (was {pct(w['success_rate'])})",
                     f"{_fc(d)} ({_fc(w)})",
                     f"{num(d['coverage50'], 2)} / {num(d['coverage80'], 2)} / "
                     f"{num(d['coverage95'], 2)} ({wcov})",
                     f"{num(d['median_error_m'])} m ({num(w['median_error_m'])})",
                     f"{num(d['p90_error_m'])} m ({num(w['p90_error_m'])})",
                     f"{d['detected']}/{d['trials']}",
                     f"{d['median_readings']:g} ({w['median_readings']:g})",
                     f"{d['median_iterations']:g} ({w['median_iterations']:g})",
                     f"{num(d['median_area95_m2'], 0)} m^2 ({num(_area95(r, wtr), 0)})"])
    return table(["truth, seeds 0-49", "success (< 5 m)", "false convergences",
                  "coverage 50 / 80 / 95", "median error", "p90 error", "detected",
                  "median readings to converge", "median iterations", "median 95% area"], rows)


@value("evaluate_regimes_coverage", "evaluate_turbulent_regimes.json",
       "evaluate_filament_regimes.json")
def _evaluate_regimes_coverage(r: Results) -> str:
    ds = [_eval(r, f"evaluate_{t}_regimes.json") for t in ("turbulent", "filament")]
    n = sum(d["trials"] for d in ds)
    return " / ".join(pct(sum(d[f"coverage{q}"] * d["trials"] for d in ds) / n).rstrip("%")
                      for q in (50, 80, 95)) + f"% of the {n} missions"


def _eval_row(r: Results, name: str, csvname: str) -> list[str]:
    d = _eval(r, name)
    fc = _fc(d)
    if d["false_convergences"]:
        fc += f" ({pct(d['false_convergence_rate'])})"
    return [pct(d["success_rate"]), fc, num(d["coverage95"], 2),
            f"{num(d['median_error_m'])} m", f"{num(d['p90_error_m'])} m",
            f"{d['detected']}/{d['trials']}", f"{d['median_readings']:g}",
            f"{d['median_iterations']:g}", f"{d['median_flight_s']:.0f} s",
            f"{num(_area95(r, csvname), 0)} m^2"]


_EVAL_HEAD = ["success (< 5 m)", "false convergences", "coverage95", "median error",
              "p90 error", "detected", "median readings to converge", "median iterations",
              "median flight", "median 95% area"]


@block("evaluate_before_after", "evaluate_turbulent_before.json",
       "evaluate_turbulent_after.json", "evaluate_filament_before.json",
       "evaluate_filament_after.json", "evaluate_turbulent_after_trials.csv",
       "evaluate_filament_after_trials.csv")
def _evaluate_before_after(r: Results) -> str:
    rows = []
    for t in ("turbulent", "filament"):
        for code in ("before", "after"):
            d = _eval(r, f"evaluate_{t}_{code}.json")
            csvname = f"evaluate_{t}_{code}_trials.csv"
            if (r.root / csvname).is_file():
                row = _eval_row(r, f"evaluate_{t}_{code}.json", csvname)
            else:  # the before runs' trials were not committed: no median area
                row = _eval_row(r, f"evaluate_{t}_{code}.json",
                                f"evaluate_{t}_after_trials.csv")[:-1] + ["-"]
            rows.append([f"{t}, 0-{d['trials'] - 1}", code, *row])
    return table(["truth, seeds", "code", *_EVAL_HEAD], rows)


@block("evaluate_merged", "evaluate_turbulent_merged.json", "evaluate_filament_merged.json",
       "evaluate_turbulent_merged_trials.csv", "evaluate_filament_merged_trials.csv")
def _evaluate_merged(r: Results) -> str:
    rows = [[t, *_eval_row(r, f"evaluate_{t}_merged.json", f"evaluate_{t}_merged_trials.csv")]
            for t in ("turbulent", "filament")]
    return table(["truth, seeds 0-49", *_EVAL_HEAD], rows)


def _misses(r: Results, csvname: str) -> list[str]:
    out = []
    for x in _trials(r, csvname):
        err = float(x["error_m"])
        if x["detected"] != "True":
            out.append(f"seed {x['seed']} ended \"no leak detected\" "
                       f"({float(x['area95_m2']):.0f} m^2, truth "
                       f"{'inside' if x['in95'] == 'True' else 'outside'})")
        elif not err < 5.0:
            how = "converged" if x["converged"] == "True" else "ran to the cap"
            e = f"{err:.2f}" if err < 10 else f"{err:.1f}"  # 5.07 m is no 5.0 m success
            out.append(f"seed {x['seed']} {how} {e} m off "
                       f"({float(x['area95_m2']):.0f} m^2, truth "
                       f"{'inside' if x['in95'] == 'True' else 'outside'})")
    return out


@value("evaluate_merged_misses", "evaluate_turbulent_merged_trials.csv",
       "evaluate_filament_merged_trials.csv")
def _evaluate_merged_misses(r: Results) -> str:
    return "; ".join(f"{t}: " + (", ".join(m) if m else "none")
                     for t in ("turbulent", "filament")
                     for m in [_misses(r, f"evaluate_{t}_merged_trials.csv")])


@value("evaluate_regimes_misses", "evaluate_turbulent_regimes_trials.csv",
       "evaluate_filament_regimes_trials.csv")
def _evaluate_regimes_misses(r: Results) -> str:
    return "; ".join(f"{t}: " + (", ".join(m) if m else "none")
                     for t in ("turbulent", "filament")
                     for m in [_misses(r, f"evaluate_{t}_regimes_trials.csv")])


# ---- DESIGN.md: speed and memory (`make bench`: docs/results/bench.json) -----------------

#: bench.json's figure name -> (the doc's wording, the target); p50 / p95 rows are paired.
BENCH_ROWS = (
    ("plume step 160x160, explicit", "plume step 160 x 160, explicit diffusion", ""),
    ("plume step 160x160, implicit (Jacobi)", "plume step 160 x 160, implicit (Jacobi)", ""),
    ("OGS read, 480 x 6400", "OGS read, 480 readings x 6400 candidates", ""),
    ("offline localization, paper scale", "offline localization, paper scale, "
     "readings to posterior", "< 1 s"),
    ("online update, map", "online update late in the flight, rule map, p50 / p95 (1 core)",
     "p95 < 100 ms"),
    ("online update, info", "online update, rule info, p50 / p95 (1 core)",
     "p95 < 100 ms, <= 2x map"),
    ("cold start (first localization)", "cold start: first localization in a fresh process "
     "(JIT cache warm)", ""),
    ("JIT compile, empty cache (warm_up)", "JIT compile with an empty cache (`warm_up()`, "
     "once per install)", ""),
    ("peak memory, localization", "peak memory of one localization (tracemalloc)", ""),
)


def _g(x: float | None, unit: str) -> str:
    if x is None:
        return ""
    return f"{x:.3g} {unit}" if x < 100 else f"{x:.0f} {unit}"


def _bench_machine(b: dict) -> str:
    h, run = b["host"], b["run"]
    lb, la = run.get("load_before"), run.get("load_after")
    load = (f"load averages (1 / 5 / 15 min) {' / '.join(f'{x:g}' for x in lb)} before, "
            f"{' / '.join(f'{x:g}' for x in la)} after" if lb and la else "load not recorded")
    argv = list(run["argv"])
    if "--note" in argv:  # the note is quoted once, at the end
        i = argv.index("--note")
        del argv[i:i + 2]
    return (f"`{' '.join(argv)}` at {run['utc']} on {h['cores']} cores "
            f"({h['cpu_model']}), {h['memory_total_mb'] / 1024:.1f} GB, Python "
            f"{h['python']}, numba {h['numba']}; {load}"
            + (f"; note: {run['note']}" if run.get("note") else "") + ".")


@block("bench_speed", "bench.json")
def _bench_speed(r: Results) -> str:
    b = r.json("bench.json")
    f = b["figures"]
    rows = []
    for key, label, target in BENCH_ROWS:
        if key.startswith("online update"):
            p50, p95 = f[f"{key}, p50 (1 core)"], f[f"{key}, p95 (1 core)"]
            u = p50["unit"]
            fast = f"{p50['numba']:.0f} / {p95['numba']:.0f} {u}"
            ref = f"{p50['reference']:.0f} / {p95['reference']:.0f} {u}"
            ratio = f"{p95['reference'] / p95['numba']:.1f}x"
        else:
            x = f[key]
            fast, ref = _g(x["numba"], x["unit"]), _g(x["reference"], x["unit"])
            ratio = f"{x['reference'] / x['numba']:.1f}x" if x["reference"] else ""
        rows.append([label, fast, ref, ratio, target])
    rows.append(["TurbulentPlume step (the truth, BFECC), 160 x 160",
                 _g(b["step"]["turbulent_numba_ms"], "ms"), "", "", ""])
    return (_bench_machine(b) + "\n\n" +
            table(["figure", "numba", "numpy reference", "ratio", "target"], rows))


@block("bench_scaling", "bench.json")
def _bench_scaling(r: Results) -> str:
    b = r.json("bench.json")
    sc = b["scaling"]
    rows = []
    for x in sc["cells"]:
        if "refused" in x:
            rows.append([f"{x['side_m']:.0f} m", f"{x['readings']:,}", "refused", "", "", ""])
            continue
        rows.append([f"{x['side_m']:.0f} m", f"{x['readings']:,}", _g(x["time_s"], "s"),
                     _g(x["modelled_s"], "s"), _g(x["peak_mb"], "MB"),
                     _g(x.get("modelled_mb"), "MB")])
    e = sc["exponents"]
    online = "; ".join(f"online update at {k.split('_')[2].removesuffix('m')} m, rule "
                       f"{k.split('_')[1]} (1 core): "
                       f"p50 {v['p50_ms']:.0f} / p95 {v['p95_ms']:.0f} ms"
                       for k, v in sc.items() if k.startswith("online_"))
    return (table(["site side", "readings", "time", "modelled time", "peak memory (traced)",
                   "modelled memory"], rows) +
            f"\n\nGrowth exponents: time ~ area^{e['time_vs_area']:.2f}, memory ~ "
            f"area^{e['memory_vs_area']:.2f}; time ~ readings^{e['time_vs_readings']:.2f}, "
            f"memory ~ readings^{e['memory_vs_readings']:.2f}. " + online + ".")


def _scaling_cell(r: Results, side: float, readings: int) -> dict:
    for x in r.json("bench.json")["scaling"]["cells"]:
        if x["side_m"] == side and x["readings"] == readings and "peak_mb" in x:
            return x
    raise ReportError(f"{r.root / 'bench.json'}: no scaling cell {side:g} m x {readings}")


@value("memory_model_vs_traced", "bench.json")
def _memory_model_vs_traced(r: Results) -> str:
    a, b = _scaling_cell(r, 80.0, 1000), _scaling_cell(r, 160.0, 1000)
    return (f"{a['modelled_mb']:.1f} / {b['modelled_mb']:.1f} MB modelled for "
            f"{a['peak_mb']:.1f} / {b['peak_mb']:.1f} MB traced at 80 / 160 m (1,000 readings, "
            f"`make bench`'s scaling table)")


@value("memory_model_exceeded", "bench.json")
def _memory_model_exceeded(r: Results) -> str:
    over = [x for x in r.json("bench.json")["scaling"]["cells"]
            if "peak_mb" in x and x["peak_mb"] > x.get("modelled_mb", math.inf)]
    if not over:
        return "every traced peak of the table is under its modelled memory"
    return "the traced peak exceeds the modelled memory at " + ", ".join(
        f"{x['side_m']:.0f} m with {x['readings']:,} readings ({x['peak_mb']:.0f} against "
        f"{x['modelled_mb']:.0f} MB)" for x in over)


# ---- DESIGN.md: defaults quoted in the text (agent.io.config) ----------------------------

def _default(section: str, key: str):
    from agent.io.config import config_from_dict

    return getattr(getattr(config_from_dict({}), section), key)


for _sec, _key, _unit in (("model", "window_s", " s"), ("model", "release_levels", "")):
    value(f"default:{_sec}.{_key}")(
        lambda r, s=_sec, k=_key, u=_unit: f"{_default(s, k):g}{u}")


# ---- RESULTS.md: the sensor's lag (issue 22; docs/results/lag/) ---------------------------

LAG_LABEL = {"ideal": "ideal / response 0", "ignored": "MOX 3/16 s / response 0",
             "modelled": "MOX 3/16 s / response 3/16 s"}


def _signed(x: float, digits: int = 2) -> str:
    return ("+" if float(x) >= 0 else "-") + num(abs(float(x)), digits)


@block("lag_offline", "lag/offline_summary.json")
def _lag_offline(r: Results) -> str:
    s = r.json("lag/offline_summary.json")
    rows = [[t, *_lag_cells(c, s[t][c])] for t in ("exact", "turbulent") for c in LAG_LABEL]
    return table(["truth", *LAG_HEAD], rows)


LAG_HEAD = ["sensor / model", "trials", "median error", "p90 error", "median along-wind",
            "truth in 95%", "median log score", "worst log score", "median 95% area"]


def _lag_cells(cond: str, d: dict) -> list:
    """One `sim-harness exp-lag` condition's summary d as the LAG_HEAD cells."""
    return [LAG_LABEL[cond], d["trials"], f"{num(d['median_error_m'], 2)} m",
            f"{num(d['p90_error_m'])} m", f"{_signed(d['median_along_wind_m'])} m",
            pct(d["in95"]), f"{_signed(d['median_log_score_bits'])} bits",
            f"{_signed(d['worst_log_score_bits'])} bits", f"{num(d['median_area95_m2'], 0)} m^2"]


def _lag_row(label: str, xs: list[dict]) -> list:
    seeds, n = sorted(int(x["seed"]) for x in xs), len(xs)
    return [label, f"{seeds[0]}-{seeds[-1]} ({n})",
            f"{sum(float(x['error_m']) < 5.0 for x in xs)}/{n}",
            f"{sum(x['converged'] == 'True' for x in xs)}/{n}",
            f"{sum(x['in95'] == 'True' for x in xs)}/{n}",
            f"{num(statistics.median(float(x['error_m']) for x in xs), 2)} m",
            f"{_signed(statistics.median(float(x['along_wind_m']) for x in xs))} m"]


def _lag_online_rows(r: Results, folder: str, labels: dict, prefix: str = "",
                     per_file: bool = False) -> list:
    """One row per sensor label: its trials files pooled; `per_file`: a row per file
    first (each a block of seeds), then the pooled row where there are several."""
    rows = []
    for c, label in labels.items():
        files = sorted(r.root.glob(f"{folder}/online_{c}_*_trials.csv"))
        if not files:
            raise ReportError(f"{r.root / folder}: no online_{c}_*_trials.csv")
        each = [r.csv(str(p.relative_to(r.root))) for p in files]
        if per_file and len(each) > 1:
            rows += [_lag_row(prefix + label, xs) for xs in each]
            rows.append(_lag_row(prefix + label + ", all seeds", [x for xs in each for x in xs]))
        else:
            rows.append(_lag_row(prefix + label, [x for xs in each for x in xs]))
    return rows


LAG_HEADER = ["sensor / model", "seeds", "success (< 5 m)", "converged", "truth in 95%",
              "median error", "median along-wind error"]


@block("lag_online", *(f"lag/online_{c}_*_trials.csv" for c in LAG_LABEL))
def _lag_online(r: Results) -> str:
    return table(LAG_HEADER, _lag_online_rows(r, "lag", LAG_LABEL))


SMOOTHING_LABEL = {c: LAG_LABEL[c] for c in ("ideal", "modelled")}


SMOOTHING_DIRS = ("", "smoothing/", "smoothing/variant_constant/")


@block("lag_online_smoothing",
       *(f"lag/{d}online_{c}_*_trials.csv" for d in SMOOTHING_DIRS for c in SMOOTHING_LABEL))
def _lag_online_smoothing(r: Results) -> str:
    return table(LAG_HEADER, _lag_online_rows(r, "lag", SMOOTHING_LABEL, "before: ")
                 + _lag_online_rows(r, "lag/smoothing", SMOOTHING_LABEL, "after: ",
                                    per_file=True)
                 + _lag_online_rows(r, "lag/smoothing/variant_constant", SMOOTHING_LABEL,
                                    "constant-offset variant: "))


# ---- RESULTS.md: pompy and issue 20 (online evaluate, offline calibration) ----------------

def _logs(d: dict) -> str:
    """Log score median / mean / worst, in bits."""
    return " / ".join(_signed(d[f"log_score_{k}"], 1) for k in ("median", "mean", "worst"))


def _cov3(d: dict, fmt=lambda x: num(x, 2)) -> str:
    return " / ".join(fmt(d[f"coverage{q}"]) for q in (50, 80, 95))


def _claims(r: Results, code: str, t: str) -> str:
    c = r.json(f"issue20_{code}_evaluate_{t}_claims.json")
    rep = r.root / f"issue20_{code}_evaluate_{t}_claims_replayed.json"
    out = c
    if rep.is_file():
        out = r.json(rep.name)
    s = f"{out['claimed']}/{out['missions']}"
    if out["claimed_undetected"]:
        s += f" ({out['claimed_undetected']} of them undetected)"
    if out is not c:
        s += f" (replayed with the final code; {c['claimed']}/{c['missions']} as flown)"
    return s


@block("issue20_online", *(f"issue20_{c}_evaluate_{t}{x}" for t in ("pompy", "filament")
                           for c in ("before", "after")
                           for x in (".json", "_trials.csv", "_claims.json")),
       "issue20_after_evaluate_pompy_claims_replayed.json")
def _issue20_online(r: Results) -> str:
    rows = []
    for t in ("pompy", "filament"):
        for code in ("before", "after"):
            d = _eval(r, f"issue20_{code}_evaluate_{t}.json")
            xs = _trials(r, f"issue20_{code}_evaluate_{t}_trials.csv")
            rows.append([f"{t}, {code}", f"{d['detected']}/{d['trials']}",
                         pct(d["success_rate"]), _fc(d), num(d["coverage95"], 2), _logs(d),
                         f"{sum(float(x['hits']) > 0 for x in xs)}/{len(xs)}",
                         _claims(r, code, t)])
    return table(["online, 10 missions", "detected", "success (< 5 m)", "false convergence",
                  "coverage95", "log score", "missions that met the plume (a reading over 4 "
                  "floors)", "missions whose map claims the true source (p >= 0.9)"], rows)


def _offline_row(d: dict) -> list[str]:
    return [f"{count(d['detected'], d['trials'])}/{d['trials']}",
            f"{num(d['median_error_m'])} m", _cov3(d, lambda x: pct(x).rstrip("%")) + "%",
            _logs(d)]


@block("issue20_offline", "issue20_before_calibration.json", "issue20_after_calibration.json")
def _issue20_offline(r: Results) -> str:
    rows = [[f"{t}, {code}", *_offline_row(r.json(f"issue20_{code}_calibration.json")[t])]
            for t in ("pompy", "intermittent") for code in ("before", "after")]
    return table(["offline lawnmower, 10 flights", "detected", "median error",
                  "coverage 50 / 80 / 95", "log score"], rows)


@block("pompy_before_online", "evaluate_pompy_before.json", "evaluate_pompy_infotaxis.json",
       "evaluate_filament_fresh.json")
def _pompy_before_online(r: Results) -> str:
    rows = []
    for label, name, rule in (("agent (info), pompy", "evaluate_pompy_before.json", "info"),
                              ("infotaxis, pompy", "evaluate_pompy_infotaxis.json",
                               "infotaxis"),
                              ("agent (info), filament", "evaluate_filament_fresh.json",
                               "info")):
        d = r.json(name)[rule]
        info = rule == "info"
        err = f"{num(d['median_error_m'])} m" + (" (the one)" if d["detected"] == 1 else "")
        rows.append([label, d["trials"], d["detected"] if info else "(always)",
                     pct(d["success_rate"]), _fc(d) if info else "-", _cov3(d), err, _logs(d)])
    return table(["online", "missions", "detected", "success (< 5 m)", "false convergences",
                  "coverage 50 / 80 / 95", "median error", "log score median / mean / worst"],
                 rows)


@block("pompy_before_offline", "calibration_pompy_before.json")
def _pompy_before_offline(r: Results) -> str:
    d = r.json("calibration_pompy_before.json")["pompy"]
    det, err, cov, logs = _offline_row(d)
    return table(["offline lawnmower", "flights", "detected", "success",
                  "coverage 50 / 80 / 95", "median 95% area", "median error", "p90 error",
                  "log score median / mean / worst"],
                 [["pompy, 1000-1015", d["trials"], det.split("/")[0], pct(d["success"]), cov,
                   f"{num(d['median_area95_m2'], 0)} m^2", err, f"{num(d['p90_error_m'])} m",
                   logs]])


# ---- RESULTS.md: the redesign's behaviour check (issue 21) ---------------------------------

REDESIGN_TRUTHS = ("turbulent", "filament", "pompy")


@block("redesign_same", *(f"redesign/{w}_{t}_trials.csv" for t in REDESIGN_TRUTHS
                          for w in ("before", "after")))
def _redesign_same(r: Results) -> str:
    """Evaluate trials of the code before and after the redesign, compared row by row in
    every column but wall_s."""
    rows = []
    for t in REDESIGN_TRUTHS:
        key = lambda x: (x["seed"], x["rule"])  # noqa: E731
        before = {key(x): x for x in r.csv(f"redesign/before_{t}_trials.csv")}
        after = {key(x): x for x in r.csv(f"redesign/after_{t}_trials.csv")}
        if before.keys() != after.keys():
            raise ReportError(f"redesign/*_{t}_trials.csv: not the same trials")
        same = sum(all(b[c] == after[k].get(c) for c in b if c != "wall_s")
                   for k, b in before.items())
        seeds = sorted({int(s) for s, _ in before})
        wall = [statistics.median(float(x["wall_s"]) for x in d.values())
                for d in (before, after)]
        rows.append([t, f"{seeds[0]}-{seeds[-1]}", ", ".join(sorted({u for _, u in before})),
                     str(len(before)), f"{same}/{len(before)}",
                     f"{num(wall[0], 0)} s / {num(wall[1], 0)} s"])
    return table(["truth", "seeds", "rules", "trials", "identical but wall_s",
                  "median wall before / after"], rows)


# ---- RESULTS.md: readings on the legs (flight.transit_readings, issue 20) -----------------

def _mission_cells(xs: list[dict]) -> list[str]:
    """An online run's trials as the cells success, detected, false convergence, truth in
    95%, met the plume, log score median / mean / worst (error_m is nan when nothing was
    detected)."""
    n = len(xs)
    logs = sorted(float(x["log_score"]) for x in xs)
    conv = [x for x in xs if x["converged"] == "True"]
    return [f"{sum(float(x['error_m']) < 5.0 for x in xs)}/{n}",
            f"{sum(x['detected'] == 'True' for x in xs)}/{n}",
            f"{sum(float(x['error_m']) >= 5.0 for x in conv)}/{len(conv)}",
            f"{sum(x['in95'] == 'True' for x in xs)}/{n}",
            f"{sum(float(x['hits']) > 0 for x in xs)}/{n}",
            " / ".join(_signed(v, 1) for v in (statistics.median(logs),
                                               statistics.fmean(logs), logs[0]))]


#: issue 20, "a filament passing is one look": (code, truth, seeds, tuning?) per run
HIT_LOOKS_OFFLINE = (("before", "pompy", "0-9", True), ("after", "pompy", "0-9", True),
                     ("before", "pompy", "1000-1015", False),
                     ("after", "pompy", "1000-1015", False),
                     ("before", "intermittent", "1000-1009", False),
                     ("after", "intermittent", "1000-1009", False))
HIT_LOOKS_ONLINE = (("before", "pompy", "1020-1029"), ("after", "pompy", "1020-1029"),
                    ("before", "turbulent", "1000-1009"), ("after", "turbulent", "1000-1009"))


def _offline_runs(r: Results, folder: str, runs) -> str:
    """A table of offline reliability summaries folder/offline_{code}_{truth}_{seeds}.json,
    one row per (code, truth, seeds, tuning?) run."""
    rows = []
    for code, truth, seeds, tuning in runs:
        d = r.json(f"{folder}/offline_{code}_{truth}_{seeds}.json")[truth]
        rows.append([truth, code, f"{seeds} ({'tuning' if tuning else 'fresh'})",
                     *_offline_row(d), f"{num(d['median_area95_m2'])} m^2"])
    return table(["offline lawnmower", "code", "seeds", "detected", "median error",
                  "coverage 50 / 80 / 95", "log score median / mean / worst (bits)",
                  "median 95% area"], rows)


def _online_runs(r: Results, folder: str, runs) -> str:
    """A table of online runs folder/online_{code}_{truth}_{seeds}_trials.csv, one row per
    (code, truth, seeds) run (fresh seeds)."""
    rows = []
    for code, truth, seeds in runs:
        xs = r.csv(f"{folder}/online_{code}_{truth}_{seeds}_trials.csv")
        rows.append([truth, code, f"{seeds} (fresh)", *_mission_cells(xs)])
    return table(["truth", "code", "seeds", "success (< 5 m)", "detected",
                  "false convergence", "truth in 95%", "met the plume (a reading over 4 floors)",
                  "log score median / mean / worst (bits)"], rows)


def _run_blocks(folder: str, offline, online) -> None:
    """Register the blocks {folder}_offline and {folder}_online: the tables of those
    offline and online runs' result files in results/{folder}/."""
    block(f"{folder}_offline", *(f"{folder}/offline_{c}_{t}_{s}.json"
                                 for c, t, s, _ in offline))(
        lambda r: _offline_runs(r, folder, offline))
    block(f"{folder}_online", *(f"{folder}/online_{c}_{t}_{s}_trials.csv"
                                for c, t, s in online))(
        lambda r: _online_runs(r, folder, online))


_run_blocks("hit_looks", HIT_LOOKS_OFFLINE, HIT_LOOKS_ONLINE)

#: issue 20, "filaments: the hits place the leak": (code, truth, seeds, tuning?) per run
#: (filament and turbulent 1000-1009 chose model.meander_always: tuning seeds here)
FILAMENTS_OFFLINE = tuple((c, t, s, tuning) for t, s, tuning in (
    ("pompy", "1000-1015", False), ("intermittent", "1000-1009", False),
    ("filament", "1000-1009", True), ("turbulent", "1000-1009", True),
    ("filament", "1010-1019", False), ("turbulent", "1010-1019", False))
    for c in ("before", "after"))
FILAMENTS_ONLINE = tuple((c, t, s) for t, s in (("pompy", "1020-1049"),
                                                 ("turbulent", "1000-1009"))
                         for c in ("before", "after"))

_run_blocks("filaments", FILAMENTS_OFFLINE, FILAMENTS_ONLINE)


TRANSIT_RUNS = ("pompy_off_0-9", "pompy_on_0-9", "pompy_off_1010-1019", "pompy_on_1010-1019",
                "turbulent_off_1000-1009", "turbulent_on_1000-1009")


@block("transit_online", *(f"transit/{n}_trials.csv" for n in TRANSIT_RUNS))
def _transit_online(r: Results) -> str:
    rows = []
    for name in TRANSIT_RUNS:
        truth, mode, seeds = name.split("_")
        xs = r.csv(f"transit/{name}_trials.csv")
        rows.append([truth, mode, seeds + (" (tuning)" if seeds == "0-9" else " (fresh)"),
                     *_mission_cells(xs)])
    return table(["truth", "readings on the legs", "seeds", "success (< 5 m)", "detected",
                  "false convergence", "truth in 95%", "met the plume (a reading over 4 floors)",
                  "log score median / mean / worst (bits)"], rows)


#: issue 20, "a cast that reaches the plume": (model settings, flight.acquire_reach_m,
#: truth, seeds, tuning?) per online run, files reach/online_{model}_{reach}_{truth}_{seeds}
REACH_ONLINE = tuple((m, rch, t, s, tuning) for m, t, s, tuning in (
    ("filaments", "pompy", "0-9", True), ("filaments", "pompy", "1020-1049", False),
    ("filaments", "turbulent", "1000-1009", False), ("default", "pompy", "1020-1049", False),
    ("default", "turbulent", "1000-1009", False)) for rch in ("0", "10"))


@block("reach_online", *(f"reach/online_{m}_{rch}_{t}_{s}_trials.csv"
                         for m, rch, t, s, _ in REACH_ONLINE))
def _reach_online(r: Results) -> str:
    rows = []
    for m, rch, t, s, tuning in REACH_ONLINE:
        xs = r.csv(f"reach/online_{m}_{rch}_{t}_{s}_trials.csv")
        rows.append([t, m, f"{rch} m" if rch != "0" else "off",
                     f"{s} ({'tuning' if tuning else 'fresh'})", *_mission_cells(xs)])
    return table(["truth", "model", "acquire reach", "seeds", "success (< 5 m)", "detected",
                  "false convergence", "truth in 95%",
                  "met the plume (a reading over 4 floors)",
                  "log score median / mean / worst (bits)"], rows)


#: issue 20, "where the plume is met: a ring around the source": offline (code, truth,
#: seeds, tuning?) and online (code, truth, seeds, tuning?) runs, files
#: near/offline_{code}_{truth}_{seeds}.json and near/online_{code}_{truth}_{seeds}_trials.csv
NEAR_OFFLINE = tuple((c, t, s, tuning) for t, s, tuning in (
    ("pompy", "0-19", True), ("pompy", "1000-1015", False),
    ("intermittent", "1000-1009", False), ("filament", "1010-1019", False),
    ("turbulent", "1010-1019", False)) for c in ("before", "after"))
NEAR_ONLINE = tuple((c, t, s, tuning) for t, s, tuning in (
    ("pompy", "0-9", True), ("pompy", "1050-1079", False), ("turbulent", "1000-1009", False))
    for c in ("before", "after"))

block("near_offline", *(f"near/offline_{c}_{t}_{s}.json" for c, t, s, _ in NEAR_OFFLINE))(
    lambda r: _offline_runs(r, "near", NEAR_OFFLINE))


def _run_file(folder: str, kind: str, code: str, rest: str,
              folders: dict | None = None) -> str:
    """folder/{kind}_{code}_{rest}, or in `folders`' (folder, code) for a run measured for
    another section."""
    f, c = (folders or {}).get(code, (folder, code))
    return f"{f}/{kind}_{c}_{rest}"


def _online_file(folder: str, code: str, truth: str, seeds: str,
                 folders: dict | None = None) -> str:
    """folder/online_{code}_{truth}_{seeds}_trials.csv (`_run_file`)."""
    return _run_file(folder, "online", code, f"{truth}_{seeds}_trials.csv", folders)


def _online_by_code(r: Results, folder: str, runs, labels: dict | None = None,
                    folders: dict | None = None) -> str:
    """A table of online runs folder/online_{code}_{truth}_{seeds}_trials.csv, one row per
    (code, truth, seeds, tuning?) run; `labels`: the code column's text per code;
    `folders`: (folder, code) of a run measured for another section, per code."""
    rows = []
    for c, t, s, tuning in runs:
        xs = r.csv(_online_file(folder, c, t, s, folders))
        rows.append([t, (labels or {}).get(c, c), f"{s} ({'tuning' if tuning else 'fresh'})",
                     *_mission_cells(xs)])
    return table(["truth", "code", "seeds", "success (< 5 m)", "detected",
                  "false convergence", "truth in 95%",
                  "met the plume (a reading over 4 floors)",
                  "log score median / mean / worst (bits)"], rows)


block("near_online", *(f"near/online_{c}_{t}_{s}_trials.csv" for c, t, s, _ in NEAR_ONLINE))(
    lambda r: _online_by_code(r, "near", NEAR_ONLINE))


# ---- RESULTS.md: real PX4 SITL (SIH) in calm air -------------------------------------------

@block("px4_calm", "px4/calm_missions.csv")
def _px4_calm(r: Results) -> str:
    """PX4 SIH missions (zero wind): the place named as flown and replayed in calm air
    (`sim_harness.real_sitl.replay --wind zero`), one row per mission."""
    rows = [[x["mission"], x["flown"], f"({x['source_east_m']}, {x['source_north_m']})",
             x["seed"], x["noise_mps"], f"{num(x['error_m'])} m",
             "yes" if x["in95"] == "True" else "no",
             f"{num(x['area50_m2'], 0)} / {num(x['area95_m2'], 0)} m^2",
             f"{num(x['calm_error_m'])} m", "yes" if x["calm_in95"] == "True" else "no"]
            for x in r.csv("px4/calm_missions.csv")]
    return table(["mission", "flown", "leak (east, north m)", "seed", "wind.noise_mps",
                  "error as flown", "truth in 95%", "50 / 95% area",
                  "error, the wind replaced by calm", "calm: truth in 95%"], rows)


#: our own truths on fresh seeds with the defaults (configs/site_default.yaml), issue 20's
#: "online, our turbulent and filament truths" row: (code, truth, seeds, tuning?) per run
DEFAULTS_ONLINE = (("main", "turbulent", "1200-1249", False),
                   ("main", "filament", "1200-1249", False))
block("defaults_online", *(f"defaults/online_{c}_{t}_{s}_trials.csv"
                           for c, t, s, _ in DEFAULTS_ONLINE))(
    lambda r: _online_by_code(r, "defaults", DEFAULTS_ONLINE,
                              {"main": "defaults (d67df43)"}))
