"""The blocks of the credible regions' reliability (`sim-harness calibration`) and of the
offline experiments and their tuning (`sim-harness experiments`: the *_summary.md files)."""

from __future__ import annotations

import math
import re

from sim_harness.doc_blocks import ReportError, Results, block, count, num, pct, table, value

# ==== the blocks ===========================================================================
# One function per block: read result files, return markdown. The wording of a table's
# header is the function's; the doc's prose around the markers stays the doc's.

TRUTHS = ("turbulent", "semi_lagrangian", "filament", "intermittent")
TRUTH_LABEL = {"turbulent": "turbulent", "semi_lagrangian": "semi-Lagrangian",
               "filament": "filament", "intermittent": "intermittent"}
SMOOTH = TRUTHS[:3]


def _cov(d: dict) -> str:
    return " / ".join(pct(d[f"coverage{q}"]).rstrip("%") for q in (50, 80, 95)) + "%"


# ---- RESULTS.md: reliability of the credible regions (sim-harness reliability) -----------

@block("calibration_regimes", "calibration_regimes.json", "calibration_regimes_heldout.json",
       "calibration_weights15.json")
def _calibration_regimes(r: Results) -> str:
    tune, held = r.json("calibration_regimes.json"), r.json("calibration_regimes_heldout.json")
    was = r.json("calibration_weights15.json")
    rows = []
    for t in TRUTHS:
        for seeds, d, w in (("0-9", tune[t], was.get(t)), ("100-109", held[t], None)):
            rows.append([TRUTH_LABEL[t], seeds, _cov(d), f"{d['median_area95_m2']:.0f} m^2",
                         f"{num(d['median_error_m'])} m", f"{num(d['p90_error_m'])} m",
                         pct(d["success"]), pct(d["detected"]),
                         f"{_cov(w)}, {w['median_area95_m2']:.0f} m^2, "
                         f"{num(w['median_error_m'])} m" if w else "-"])
    return table(["truth", "seeds", "coverage 50 / 80 / 95", "median 95% area",
                  "median error", "p90 error", "success (< 5 m)", "detected",
                  "was: coverage, area, error"], rows)


def _inside(r: Results, truths, q: int) -> int:
    """Flights with the truth inside the q% region over both seed sets (rates x trials)."""
    return sum(count(d[t][f"coverage{q}"], d[t]["trials"])
               for d in (r.json("calibration_regimes.json"),
                         r.json("calibration_regimes_heldout.json")) for t in truths)


def _flights(r: Results, truths) -> int:
    return sum(d[t]["trials"] for d in (r.json("calibration_regimes.json"),
                                        r.json("calibration_regimes_heldout.json"))
               for t in truths)


@value("smooth_in50", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in50(r: Results) -> str:
    return str(_inside(r, SMOOTH, 50))


@value("smooth_in80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in80(r: Results) -> str:
    return str(_inside(r, SMOOTH, 80))


@value("smooth_in95", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in95(r: Results) -> str:
    return f"{_inside(r, SMOOTH, 95)}/{_flights(r, SMOOTH)}"


@value("smooth_flights", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_flights(r: Results) -> str:
    return str(_flights(r, SMOOTH))


@value("smooth_expected50", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_expected50(r: Results) -> str:
    return f"{0.5 * _flights(r, SMOOTH):.0f}"


@value("smooth_expected80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_expected80(r: Results) -> str:
    return f"{0.8 * _flights(r, SMOOTH):.0f}"


@value("intermittent_in95", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_in95(r: Results) -> str:
    return f"{_inside(r, ['intermittent'], 95)}/{_flights(r, ['intermittent'])}"


@value("intermittent_in80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_in80(r: Results) -> str:
    return f"{_inside(r, ['intermittent'], 80)}/{_flights(r, ['intermittent'])}"


@value("intermittent_detected", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_detected(r: Results) -> str:
    n = sum(count(d["intermittent"]["detected"], d["intermittent"]["trials"])
            for d in (r.json("calibration_regimes.json"),
                      r.json("calibration_regimes_heldout.json")))
    return f"{n}/{_flights(r, ['intermittent'])}"


# ---- RESULTS.md: the offline experiments (sim-harness experiments: *_summary.md) ---------

METHOD_LABEL = {
    "ogs-map": "OGS, rule map", "ogs-info": "OGS, rule info",
    "gp": "GP regression", "kernel-dmv": "Kernel DM+V", "td-kernel-dmvw": "TD Kernel DM+V/W",
    "infotaxis": "infotaxis", "bo-lcb0.5": "BO, LCB alpha 0.5", "bo-lcb1": "BO, LCB alpha 1",
    "bo-lcb2": "BO, LCB alpha 2", "bo-lcb3": "BO, LCB alpha 3", "bo-ei": "BO, EI",
    "bo-pi": "BO, PI"}


def _wall_min(r: Results, name: str) -> str:
    m = re.search(r"[Ww]all time (\d+(?:\.\d+)?) s", r.path(name).read_text())
    if not m:
        raise ReportError(f"result file {r.root / name}: no 'Wall time N s'")
    return f"{float(m[1]) / 60:.0f} min"


@block("runs", "exp1345_summary.md", "exp2_summary.md", "tuning.md")
def _runs(r: Results) -> str:
    rows = [["experiments 1, 3, 4, 5 (offline)",
             "`sim-harness experiments offline --full --workers 2 --out runs/exp-full`",
             _wall_min(r, "exp1345_summary.md")],
            ["experiment 2 (online)",
             "`sim-harness online --full --workers 1 --out runs/exp2-full`",
             _wall_min(r, "exp2_summary.md")],
            ["baseline settings search",
             "`sim-harness tune --full --workers 2 --out runs/tuning-full`",
             _wall_min(r, "tuning.md") + " (machine shared)"]]
    return table(["run", "command", "wall"], rows)


def _exp_rows(r: Results, name: str, heading: str) -> list[dict[str, str]]:
    return r.md_table(name, heading)


def _em(row: dict) -> str:
    return f"{row['median error (m)']} m, {row['success (<5 m)']}"


@block("exp1", "exp1345_summary.md")
def _exp1(r: Results) -> str:
    rows = []
    for x in _exp_rows(r, "exp1345_summary.md", "Experiment 1"):
        rows.append([METHOD_LABEL.get(x["method"], x["method"]), f"{x['median error (m)']} m",
                     f"{x['p90 error (m)']} m", x["success (<5 m)"],
                     f"{x['median fit time (s)']} s"])
    return table(["method", "median error", "p90", "success", "median fit time"], rows)


@block("exp3", "exp1345_summary.md")
def _exp3(r: Results) -> str:
    rows = {}
    for x in _exp_rows(r, "exp1345_summary.md", "Experiment 3"):
        rows.setdefault(x["model cell (m)"], {})[x["method"]] = x
    out = []
    for cell, d in rows.items():
        o, b = d["ogs-map"], d["bo-lcb3"]
        out.append([f"{cell} m",
                    f"{o['location samples']} in {o['simulations']} simulation; "
                    f"{o['median error (m)']} m, {o['success (<5 m)']}, "
                    f"{o['median fit time (s)']} s",
                    f"{b['simulations']} simulations; {b['median error (m)']} m, "
                    f"{b['success (<5 m)']}, {b['median fit time (s)']} s",
                    b["time BO/OGS"]])
    return table(["model cell", "OGS (rule map): samples, error, success, time",
                  "BO-LCB3: samples, error, success, time", "BO / OGS time"], out)


@block("exp4", "exp1345_summary.md")
def _exp4(r: Results) -> str:
    out = [[x["condition"], f"{x['median error (m)']} m", f"{x['p90 error (m)']} m",
            x["success (<5 m)"]] for x in _exp_rows(r, "exp1345_summary.md", "Experiment 4")]
    return table(["perturbation", "median error", "p90 error", "success"], out)


def _exp5(r: Results, name: str, truths) -> str:
    rows: dict[str, dict[str, str]] = {}
    for x in _exp_rows(r, name, "Experiment 5"):
        rows.setdefault(x["method"], {})[x["condition"].removeprefix("truth ")] = _em(x)
    head = ["method", *[TRUTH_LABEL[t] for t in truths]]
    return table(head, [[METHOD_LABEL.get(m, m), *[d.get(t, "-") for t in truths]]
                        for m, d in rows.items()])


@block("exp5", "exp1345_summary.md")
def _exp5_first(r: Results) -> str:
    return _exp5(r, "exp1345_summary.md", SMOOTH)


@block("exp5_merged", "exp15_merged_summary.md")
def _exp5_merged(r: Results) -> str:
    return _exp5(r, "exp15_merged_summary.md", TRUTHS)


def _exp2(r: Results, name: str) -> str:
    by: dict[str, dict[str, dict]] = {}
    for x in r.md_table(name, "All starts"):
        by.setdefault(x["method"], {})[x["wind"]] = x
    order = [m for m in ("ogs-info", "ogs-map", "gp", "kernel-dmv", "td-kernel-dmvw",
                         "infotaxis") if m in by] + [m for m in by if m not in METHOD_LABEL]
    out = []
    for m in order:
        cells, ok, n = [], 0.0, 0
        for w in ("none", "constant", "variable"):
            x = by[m][w]
            cells.append(f"{x['median final error (m)']} / {x['p90 (m)']} m / "
                         f"{x['success (<5 m)']}; {x['median readings to converge']}")
            k = int(x["trials"])
            ok += float(x["success (<5 m)"].rstrip("%")) / 100 * k
            n += k
        out.append([METHOD_LABEL.get(m, m), *cells, f"{pct(ok / n)} of {n}"])
    return table(["method", "no wind: median / p90 / success; readings to converge",
                  "constant", "variable", "success, all trials"], out)


@block("exp2", "exp2_summary.md")
def _exp2_first(r: Results) -> str:
    return _exp2(r, "exp2_summary.md")


@block("exp2_merged", "exp2_merged_summary.md")
def _exp2_merged(r: Results) -> str:
    return _exp2(r, "exp2_merged_summary.md")


@block("exp2_regimes", "exp2_regimes_summary.md")
def _exp2_regimes(r: Results) -> str:
    return _exp2(r, "exp2_regimes_summary.md")


def _exp2_success(r: Results, name: str, method: str, wind: str | None = None) -> float:
    rows = [x for x in r.md_table(name, "All starts") if x["method"] == method
            and (wind is None or x["wind"] == wind)]
    if not rows:
        raise ReportError(f"result file {r.root / name}: no rows for {method} {wind or ''}")
    n = sum(int(x["trials"]) for x in rows)
    return sum(float(x["success (<5 m)"].rstrip("%")) / 100 * int(x["trials"])
               for x in rows) / n


@value("exp2_regimes_map_change", "exp2_merged_summary.md", "exp2_regimes_summary.md")
def _exp2_regimes_map_change(r: Results) -> str:
    """Rule map's success, the merged run against the two-regimes run: overall, calm air."""
    def pts(wind):
        a = _exp2_success(r, "exp2_merged_summary.md", "ogs-map", wind)
        b = _exp2_success(r, "exp2_regimes_summary.md", "ogs-map", wind)
        return f"{math.floor(100 * (a - b) + 0.5):.0f} points ({pct(a)} -> {pct(b)})"
    return f"{pts(None)} overall and {pts('none')} in calm air"


@block("tuning", "tuning.md")
def _tuning(r: Results) -> str:
    rows: dict[str, dict[str, dict]] = {}
    for x in r.md_table("tuning.md", "Settings grid search"):
        rows.setdefault(x["method"], {})[x["which"]] = x
    out = []
    for m, d in rows.items():
        p, b = d["paper"], d["best"]
        out.append([METHOD_LABEL.get(m, m),
                    f"{p['train median (m)']} / {p['held-out median (m)']} m",
                    b["settings"],
                    f"{b['train median (m)']} / {b['held-out median (m)']} m",
                    f"{p['held-out success']} / {b['held-out success']}"])
    return table(["method", "paper settings: train / held-out median", "best settings",
                  "best: train / held-out median", "held-out success: paper / best"], out)


def _tolerated(rows: list[dict[str, str]]) -> str:
    """Experiment 4 in a line: per perturbation, the range of settings that keep the
    unperturbed success rate, and the wind direction's success per step."""
    def ok(x):
        return float(x["success (<5 m)"].rstrip("%"))

    base = ok(next(x for x in rows if x["condition"] == "baseline"))
    groups: dict[str, list[tuple[str, float]]] = {}
    for x in rows:
        if x["condition"] == "baseline":
            continue
        m = re.fullmatch(r"(.*?) (\+?pi/\d+|x?[\d.]+(?: x true| m)?)", x["condition"])
        if not m:
            raise ReportError(f"experiment 4 condition {x['condition']!r} not understood")
        groups.setdefault(m[1], []).append((m[2], ok(x)))
    kept, lost = [], []
    for what, xs in groups.items():
        good = [s for s, v in xs if v >= base]
        if len(good) == len(xs):
            kept.append(f"{what} {good[0]} to {good[-1]}")
        elif good:
            bad = ", ".join(s for s, v in xs if v < base)
            kept.append(f"{what} {good[0]} to {good[-1]} (not {bad})")
        else:
            lost.append(f"{what} " + ", ".join(f"{s} {v:.0f}%" for s, v in xs))
    return (f"keeps its {base:.0f}% success with " + "; ".join(kept)
            + (f"; below it at every step of {'; '.join(lost)}" if lost else ""))


@block("headline", "exp1345_summary.md", "exp2_summary.md", "exp2_regimes_summary.md",
       "calibration_regimes.json")
def _headline(r: Results) -> str:
    e1 = {x["method"]: x for x in _exp_rows(r, "exp1345_summary.md", "Experiment 1")}
    o = e1["ogs-map"]
    base = [m for m in e1 if not m.startswith("ogs")]
    best = min(base, key=lambda m: (-float(e1[m]["success (<5 m)"].rstrip("%")),
                                    float(e1[m]["median error (m)"])))
    others = "; ".join(f"{METHOD_LABEL[m]} {e1[m]['median error (m)']} m / "
                       f"{e1[m]['success (<5 m)']}"
                       for m in ("infotaxis", "gp", "kernel-dmv", "td-kernel-dmvw"))
    cal = r.json("calibration_regimes.json")["turbulent"]
    row1 = ["1 offline, 10 flights",
            f"{o['median error (m)']} m median, {o['success (<5 m)']} success, "
            f"{o['median fit time (s)']} s a fit; latest (two error regimes, the calibration "
            f"run): {num(cal['median_error_m'])} m, {pct(cal['success'])}",
            f"{METHOD_LABEL[best]}: {e1[best]['median error (m)']} m, "
            f"{e1[best]['success (<5 m)']}, {e1[best]['median fit time (s)']} s a fit", others]
    first = "exp2_summary.md"
    latest = "exp2_regimes_summary.md"
    winds = " / ".join(pct(_exp2_success(r, latest, "ogs-info", w))
                       for w in ("none", "constant", "variable"))
    base2 = ("gp", "kernel-dmv", "td-kernel-dmvw", "infotaxis")
    b2 = max(base2, key=lambda m: _exp2_success(r, first, m))
    row2 = ["2 online, 72 trials a method",
            f"rule info: {pct(_exp2_success(r, first, 'ogs-info'))} (first run); latest "
            f"{pct(_exp2_success(r, latest, 'ogs-info'))} (no / constant / variable wind "
            f"{winds}), rule map {pct(_exp2_success(r, latest, 'ogs-map'))}",
            f"{METHOD_LABEL[b2]}: {pct(_exp2_success(r, first, b2))}",
            ", ".join(f"{METHOD_LABEL[m]} {pct(_exp2_success(r, first, m))}"
                      for m in base2 if m != b2)]
    e3 = _exp_rows(r, "exp1345_summary.md", "Experiment 3")
    og = [x for x in e3 if x["method"] == "ogs-map"]
    bo = [x for x in e3 if x["method"] == "bo-lcb3"]

    def span(rows, key, unit=""):
        v = sorted(float(x[key].rstrip("%")) for x in rows)
        def fmt(a: float) -> str:
            return num(a) if unit == " m" else f"{a:g}"

        return f"{fmt(v[0])}-{fmt(v[-1])}{unit}" if v[0] != v[-1] else f"{fmt(v[0])}{unit}"

    ratios = sorted(float(x["time BO/OGS"].rstrip("x")) for x in bo)
    row3 = ["3 BO vs OGS, 0.5-2 m cells",
            f"{span(og, 'median error (m)', ' m')}, {span(og, 'success (<5 m)', '%')}, "
            f"{span(og, 'median fit time (s)', ' s')}",
            f"BO-LCB3 with 30 samples: {span(bo, 'median error (m)', ' m')}, "
            f"{span(bo, 'success (<5 m)', '%')}",
            f"BO is {ratios[0]:.0f}x to {ratios[-1]:.0f}x slower"]
    e5 = _exp_rows(r, "exp1345_summary.md", "Experiment 5")
    o5 = [x for x in e5 if x["method"] == "ogs-map"]
    b5 = [x for x in e5 if x["method"] == "bo-lcb3"]
    g5 = [x for x in e5 if x["method"] == "gp"]
    d5 = [x for x in e5 if x["method"] == "kernel-dmv"]
    row5 = ["5 other truths", f"{span(o5, 'median error (m)', ' m')}, "
            f"{span(o5, 'success (<5 m)', '%')}",
            f"BO-LCB3 {span(b5, 'median error (m)', ' m')}, "
            f"{span(b5, 'success (<5 m)', '%')}",
            f"GP {span(g5, 'median error (m)', ' m')}; DM+V {span(d5, 'median error (m)', ' m')}"]
    row4 = ["4 sensitivity", _tolerated(_exp_rows(r, "exp1345_summary.md", "Experiment 4")),
            "-", "-"]
    return table(["experiment", "OGS", "best baseline", "the others"],
                 [row1, row2, row3, row4, row5])
