"""RESULTS.md's tables of issue 20's offline lawnmower with the legs read: the exact truth
(`sim-harness exp-lag --leg-readings`) and pompy (`sim-harness reliability
--leg-readings`), from docs/results/exact_legs/ and docs/results/pompy_legs/."""

from __future__ import annotations

import statistics

from sim_harness.doc_blocks import Results, block, num, table
from sim_harness.figures_missions import LAG_HEAD, LAG_LABEL, _lag_cells, _offline_row

# ---- RESULTS.md: the offline lawnmower with the legs read (exact truth) --------------------

EXACT_LEGS = (("hovers", "hovers only"), ("legs", "hovers and legs"))


@block("exact_legs", *(f"exact_legs/offline_{k}_exact_1000-1009_summary.json"
                       for k, _ in EXACT_LEGS))
def _exact_legs(r: Results) -> str:
    """`sim-harness exp-lag --truth exact [--leg-readings]`: each condition's summary, the
    readings in the hovers only and on the legs too."""
    rows = []
    for k, label in EXACT_LEGS:
        s = r.json(f"exact_legs/offline_{k}_exact_1000-1009_summary.json")["exact"]
        rows += [[label, *_lag_cells(c, s[c])] for c in LAG_LABEL]
    return table(["readings", *LAG_HEAD], rows)


# ---- RESULTS.md: the offline pompy lawnmower with the legs read ------------------------

#: (code, label, seeds, role) per `sim-harness reliability --truth pompy` run, files
#: pompy_legs/offline_{code}_pompy_{seeds}.json (summary.json) and _trials.csv
POMPY_LEGS_CODES = (("hovers", "hovers only"),
                    ("legs-weighed", "legs, a window weighed by its length"),
                    ("legs", "legs, a window's looks alone"),
                    ("missed", "legs, looks alone, plume_missed 0.1"))
POMPY_LEGS = tuple((c, lab, s, role) for s, codes, role in (
    ("0-19", ("hovers", "legs-weighed", "legs", "missed"), "tuning"),
    ("20-39", ("hovers", "legs", "missed"), "tuning"),
    ("1000-1023", ("hovers", "legs"), "fresh"),
    ("1000-1023", ("missed",), "seen before plume_missed"),
    ("1024-1047", ("hovers", "legs", "missed"), "fresh"))
    for c, lab in POMPY_LEGS_CODES if c in codes)
MET_HITS = 20  # issue 20: "detected where the plume was met >= 20 times"


@block("pompy_legs", *(f"pompy_legs/offline_{c}_pompy_{s}{x}" for c, _, s, _ in POMPY_LEGS
                       for x in (".json", "_trials.csv")))
def _pompy_legs(r: Results) -> str:
    rows = []
    for c, label, s, role in POMPY_LEGS:
        d = r.json(f"pompy_legs/offline_{c}_pompy_{s}.json")["pompy"]
        xs = r.csv(f"pompy_legs/offline_{c}_pompy_{s}_trials.csv")
        met = [x for x in xs if float(x["hits"]) >= MET_HITS]
        detected, *rest = _offline_row(d)
        rows.append([label, f"{s} ({role})", detected,
                     f"{sum(x['detected'] == 'True' for x in met)}/{len(met)}",
                     *rest, f"{num(d['median_area95_m2'])} m^2"])
    pooled = []  # every run not on tuning seeds (1000-1047), per code
    for c, label in POMPY_LEGS_CODES:
        xs = [x for cc, _, s, role in POMPY_LEGS if cc == c and role != "tuning"
              for x in r.csv(f"pompy_legs/offline_{c}_pompy_{s}_trials.csv")]
        if not xs:
            continue
        met = [x for x in xs if float(x["hits"]) >= MET_HITS]
        ls = [float(x["log_score"]) for x in xs]
        pooled.append([label, f"{len(xs)}",
                       f"{sum(x['detected'] == 'True' for x in met)}/{len(met)}",
                       f"{num(statistics.median(float(x['error_m']) for x in xs))} m",
                       f"{sum(x['in95'] == 'True' for x in xs)}/{len(xs)}",
                       f"{statistics.median(ls):+.1f} / {statistics.mean(ls):+.1f} / "
                       f"{min(ls):+.1f}"])
    return (table(["offline lawnmower, pompy", "seeds", "detected",
                   f"detected where met >= {MET_HITS} times", "median error",
                   "coverage 50 / 80 / 95", "log score median / mean / worst (bits)",
                   "median 95% area"], rows)
            + "\n\nThe seeds 1000-1047 pooled:\n\n"
            + table(["offline lawnmower, pompy", "flights",
                     f"detected where met >= {MET_HITS} times", "median error",
                     "truth in 95%", "log score median / mean / worst (bits)"], pooled))
