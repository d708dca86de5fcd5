"""The blocks of issue 20's in-flight search sections (RESULTS.md): legs and a surge, a
leg's hit is a look, hovers to meet a thin plume, a cast that leaves its spot; online runs
per code and their exclusion claims."""

from __future__ import annotations

import statistics

from sim_harness.doc_blocks import Results, block, num, table
from sim_harness.figures_missions import _online_by_code, _online_file, _run_file

#: issue 20, "legs and a surge": (code, truth, seeds, tuning?) per online run, files
#: legs/online_{code}_{truth}_{seeds}_trials.csv; before = the filament settings without
#: flight.transit_readings and flight.surge_m, after = with both
LEGS_ONLINE = (("before", "pompy", "0-9", True), ("legs", "pompy", "0-9", True),
               ("surge", "pompy", "0-9", True), ("after", "pompy", "0-9", True),
               ("gain", "pompy", "0-9", True), ("before", "pompy", "1050-1099", False),
               ("after", "pompy", "1050-1099", False),
               ("before", "turbulent", "1000-1009", False),
               ("after", "turbulent", "1000-1009", False))
LEGS_LABELS = {"before": "before", "legs": "legs only", "surge": "surge only",
               "after": "after: legs + surge",
               "gain": "after + the encounter gain (not kept)"}

block("legs_online", *(f"legs/online_{c}_{t}_{s}_trials.csv" for c, t, s, _ in LEGS_ONLINE))(
    lambda r: _online_by_code(r, "legs", LEGS_ONLINE, LEGS_LABELS))


def _claims_by_code(r: Results, folder: str, labels: dict | None = None,
                    folders: dict | None = None, seeds: dict | None = None) -> str:
    """The exclusion claims at the truth of the fresh pompy rows (`sim_harness.claims`),
    files folder/claims_{before,after}_pompy_{seeds}.json (seeds 1050-1099 unless `seeds`
    gives them per code); `folders`: (folder, code) of a run measured for another section,
    per code."""
    rows = []
    for c in ("before", "after"):
        s = (seeds or {}).get(c, "1050-1099")
        d = r.json(_run_file(folder, "claims", c, f"pompy_{s}.json", folders))
        rows.append(["pompy", (labels or {}).get(c, c), f"{s} (fresh)",
                     f"{d['claimed']}/{d['missions']}", str(d["claimed_undetected"]),
                     num(d["median_exclusion_at_truth"], 2)])
    return table(["truth", "code", "seeds", "missions whose map claims the true source "
                  "(p >= 0.9)", "of them undetected", "median exclusion at the truth"], rows)


block("legs_claims", *(f"legs/claims_{c}_pompy_1050-1099.json" for c in ("before", "after")))(
    lambda r: _claims_by_code(r, "legs"))


#: issue 20, "a leg's hit is a look": (code, truth, seeds, tuning?) per online run, files
#: looks/online_{code}_{truth}_{seeds}_trials.csv; before = the filament settings with each
#: window weighed in the encounter likelihood, after = model.encounter_weigh_windows false
LOOKS_ONLINE = tuple((c, t, s, tuning) for t, s, tuning in (
    ("pompy", "10-29", True), ("pompy", "1050-1099", False),
    ("turbulent", "1000-1009", False)) for c in ("before", "after"))
LOOKS_LABELS = {"before": "before: windows weighed", "after": "after: looks alone"}

block("looks_online", *(f"looks/online_{c}_{t}_{s}_trials.csv" for c, t, s, _ in LOOKS_ONLINE))(
    lambda r: _online_by_code(r, "looks", LOOKS_ONLINE, LOOKS_LABELS))


block("looks_claims", *(f"looks/claims_{c}_pompy_1050-1099.json" for c in ("before", "after")))(
    lambda r: _claims_by_code(r, "looks", LOOKS_LABELS))


#: issue 20, "hovers to meet a thin plume": (code, truth, seeds, tuning?) per online run,
#: files iterations/online_{code}_{truth}_{seeds}_trials.csv; before = the filament
#: settings of "a leg's hit is a look" (flight.max_iterations 15, its "after" files),
#: after = the same with 30
ITERATIONS_ONLINE = tuple((c, t, s, tuning) for t, s, tuning in (
    ("pompy", "10-29", True), ("pompy", "1050-1099", False),
    ("turbulent", "1000-1009", False)) for c in ("before", "after"))
ITERATIONS_LABELS = {"before": "before: 15 iterations", "after": "after: 30 iterations"}
ITERATIONS_FROM = {"before": ("looks", "after")}

block("iterations_online", *(_online_file("iterations", c, t, s, ITERATIONS_FROM)
                             for c, t, s, _ in ITERATIONS_ONLINE))(
    lambda r: _online_by_code(r, "iterations", ITERATIONS_ONLINE, ITERATIONS_LABELS,
                              ITERATIONS_FROM))


block("iterations_claims", "looks/claims_after_pompy_1050-1099.json",
      "iterations/claims_after_pompy_1050-1099.json")(
    lambda r: _claims_by_code(r, "iterations", ITERATIONS_LABELS, ITERATIONS_FROM))


@block("iterations_sweep_tried", "iterations/sweep_tried_pompy_10-16.csv")
def _iterations_sweep_tried(r: Results) -> str:
    """Tuning missions 10-16 with 30 iterations, before the first detection the cast (the
    kept rule) or a sweep across the wind (tried; its flight logs read back)."""
    xs = r.csv("iterations/sweep_tried_pompy_10-16.csv")
    by = {(x["seed"], x["before_detection"]): x for x in xs}
    rows = []
    for seed in sorted({x["seed"] for x in xs}, key=int):
        cells = [seed]
        for code in ("cast", "sweep"):
            x = by[(seed, code)]
            cells.append(f"{num(float(x['error_m']))} m, iteration "
                         f"{x['first_detection_iteration']}" if x["detected"] == "True"
                         else "not detected")
        cells.append(by[(seed, "sweep")]["sweep_legs"])
        rows.append(cells)
    return table(["seed", "cast: error, first detected at", "sweep: error, first detected at",
                  "sweep legs flown"], rows)


#: issue 20, "a cast that leaves its spot": (code, truth, seeds, tuning?) per online run,
#: files cast/online_{code}_{truth}_{seeds}_trials.csv; before = the filament settings of
#: "hovers to meet a thin plume" (its "after" files: the fresh pompy row's seeds differ),
#: after = the acquire rule's preference for nearer points relative to the chance
CAST_ONLINE = (("before", "pompy", "10-29", True), ("after", "pompy", "10-29", True),
               ("before", "pompy", "1050-1099", False), ("after", "pompy", "1100-1149", False),
               ("before", "turbulent", "1000-1009", False),
               ("after", "turbulent", "1000-1009", False))
CAST_LABELS = {"before": "before: 0.01 per leg", "after": "after: 1% of the chance per leg"}
CAST_FROM = {"before": ("iterations", "after")}
CAST_SEEDS = {"before": "1050-1099", "after": "1100-1149"}

block("cast_online", *(_online_file("cast", c, t, s, CAST_FROM) for c, t, s, _ in CAST_ONLINE))(
    lambda r: _online_by_code(r, "cast", CAST_ONLINE, CAST_LABELS, CAST_FROM))

block("cast_claims", "iterations/claims_after_pompy_1050-1099.json",
      "cast/claims_after_pompy_1100-1149.json")(
    lambda r: _claims_by_code(r, "cast", CAST_LABELS, CAST_FROM, CAST_SEEDS))


@block("cast_flights", *(_online_file("cast", c, t, s, CAST_FROM) for c, t, s, _ in CAST_ONLINE))
def _cast_flights(r: Results) -> str:
    """How far and how long the online runs flew: median / max distance (m) and flight
    time (s) per run."""
    rows = []
    for c, t, s, tuning in CAST_ONLINE:
        xs = r.csv(_online_file("cast", c, t, s, CAST_FROM))
        dist = sorted(float(x["distance_m"]) for x in xs)
        fly = sorted(float(x["flight_s"]) for x in xs)
        rows.append([t, CAST_LABELS[c], f"{s} ({'tuning' if tuning else 'fresh'})",
                     f"{num(statistics.median(dist), 0)} / {num(dist[-1], 0)} m",
                     f"{num(statistics.median(fly), 0)} / {num(fly[-1], 0)} s"])
    return table(["truth", "code", "seeds", "distance flown, median / max",
                  "flight time, median / max"], rows)
