"""Replay an agent flight log offline with its wind history or config changed, and score the
final estimate against a known source: the diagnosis tool behind the PX4 SITL figures in
docs/DESIGN.md.

    python -m sim_harness.real_sitl.replay RUN/agent/flight.jsonl --truth 52,44 \
        [--wind as-flown|refit|zero] [--noise-mps SD] [--set model.diffusivity_m2ps=2.5 ...]

`--wind`: as-flown (the history the flight ended with), refit (every window re-derived from
its logged attitude and ground velocity with the last adopted tilt-law fit: what the agent
does in flight since windows flown before the first fit are re-derived), zero (calm).
`--noise-mps`: each window's speed debiased for this noise (agent.science.wind.calm_debiased;
the as-flown winds already are when the flight's wind.noise_mps was set). `--set`: config
overrides on the log's own config. Prints one JSON line: the MAP (local east/north m), its
error, whether the truth's cell is in the 95% credible region, the 50/95% areas (m^2), the
posterior mass of cells more probable than the truth's, and the MAP's log-likelihood over
the truth's (nats).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys

import numpy as np
import yaml


def replay(records: list[dict], truth_en: tuple[float, float], wind: str = "as-flown",
           noise_mps: float = 0.0, overrides: dict | None = None) -> dict:
    """The final estimate of the log's readings under the chosen wind history and config."""
    from agent.io.config import config_from_dict
    from agent.io.flightlog import logged_config, measurements_from_log
    from agent.science.ogs import credible_mask
    from agent.science.wind import WindCalibration, WindSegment, calm_debiased, segment_wind
    from agent.search import _series, _windows_from_log, estimate

    data = copy.deepcopy(logged_config(records) or {})
    for key, value in (overrides or {}).items():
        section, name = key.split(".", 1)
        data.setdefault(section, {})[name] = value
    cfg = config_from_dict(data)
    windows = _windows_from_log(records)
    if wind == "refit":
        fits = [r for r in records if r.get("type") == "wind_calibration" and r.get("applied")]
        if not fits:
            raise ValueError("the log holds no adopted tilt-law fit to re-derive with")
        f = fits[-1]
        cal = WindCalibration(k=f["k"], p=f["p"], roll_bias_rad=math.radians(f["roll_bias_deg"]),
                              pitch_bias_rad=math.radians(f["pitch_bias_deg"]))
        out, last = [], (0.0, 0.0)
        for a, b, _, _, rec in windows:
            if rec is not None and isinstance(rec.get("segment"), dict):
                last = segment_wind(WindSegment.from_dict(rec["segment"]), cal)
            out.append((a, b, *last))
        hist = out
    elif wind == "zero":
        hist = [(a, b, 0.0, 0.0) for a, b, *_ in windows]
    elif wind == "as-flown":
        hist = [(a, b, e, n) for a, b, e, n, _ in windows]
    else:
        raise ValueError(f"--wind {wind!r}: give as-flown, refit or zero")
    hist = [(a, b, *calm_debiased(e, n, noise_mps)) for a, b, e, n in hist]
    meas = measurements_from_log(records)
    _, post = estimate(cfg, meas, _series(hist))
    g = post.grid
    ie = int(np.abs(g.east - truth_en[0]).argmin())
    jn = int(np.abs(g.north - truth_en[1]).argmin())
    p = post.posterior
    return dict(map_east_m=post.map_east_m, map_north_m=post.map_north_m,
                error_m=round(math.hypot(post.map_east_m - truth_en[0],
                                         post.map_north_m - truth_en[1]), 2),
                in95=bool(credible_mask(p, 0.95)[jn, ie]), area50_m2=post.area50_m2,
                area95_m2=post.area95_m2, mass_above_truth=round(float(p[p > p[jn, ie]].sum()), 3),
                ll_map_over_truth=round(float(post.log_likelihood.max()
                                              - post.log_likelihood[jn, ie]), 2))


def main(argv: list[str] | None = None) -> int:
    from agent.io.flightlog import read_flightlog

    ap = argparse.ArgumentParser(prog="sim_harness.real_sitl.replay", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="an agent flight.jsonl")
    ap.add_argument("--truth", required=True, help="the true source, east,north local m")
    ap.add_argument("--wind", default="as-flown", choices=("as-flown", "refit", "zero"))
    ap.add_argument("--noise-mps", type=float, default=0.0)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    try:
        truth = tuple(float(x) for x in a.truth.split(","))
        if len(truth) != 2:
            raise ValueError
    except ValueError:
        print("error: --truth: give east,north in local metres, e.g. 52,44", file=sys.stderr)
        return 2
    overrides = {}
    for s in a.set:
        key, sep, value = s.partition("=")
        if not sep or "." not in key:
            print(f"error: --set {s!r}: give SECTION.KEY=VALUE, e.g. model.spinup_s=60",
                  file=sys.stderr)
            return 2
        overrides[key] = yaml.safe_load(value)
    records, _ = read_flightlog(a.log)
    if not any(r.get("type") == "reading" for r in records):
        print(f"error: {a.log}: no 'reading' records; give an agent flight.jsonl",
              file=sys.stderr)
        return 2
    try:
        out = replay(records, truth, a.wind, a.noise_mps, overrides)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(dict(wind=a.wind, noise_mps=a.noise_mps, set=a.set, **out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
