"""What a truth plume reads at fixed points downwind: mean, share of readings over 4 sensor
floors (8 units) and 99th percentile, in a constant 2.5 m/s wind toward west, release 500,
source (40, 40) m on the 80 m site, 120 s at 2 Hz (noise-free).

    python -m sim_harness.plume_probe [--truth pompy,filament] [--seed 3]

Rows: (east, north) of the point (m; downwind = west of the source), then the three
figures. DESIGN.md, "Thin, meandering plumes", quotes its output."""

from __future__ import annotations

import argparse

import numpy as np

from .scenario import PlumeTruth, Scenario, SourceCfg, TruthEnvironment, WindSchedule


def probe(truth: str, seed: int = 3, duration_s: float = 120.0) -> list[tuple]:
    """[(point (e, n) m, mean, share over 8 units, p99)] for points 3-35 m downwind and 0-10
    m across the axis."""
    sc = Scenario(seed=seed, source=SourceCfg(40.0, 40.0, 500.0),
                  wind=WindSchedule(kind="constant", speed_mps=2.5, toward_deg=270.0),
                  plume=PlumeTruth(kind=truth))
    env = TruthEnvironment(sc, (0, 80), (0, 80))
    pts = [(40.0 - d, 40.0 + c) for d in (3, 8, 15, 25, 35) for c in (0, 3, 6, 10)]
    e, n = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
    rec = np.array([env.concentration(t, e, n) for t in np.arange(0.0, duration_s, 0.5)])
    return [(p, float(rec[:, i].mean()), float((rec[:, i] > 8.0).mean()),
             float(np.percentile(rec[:, i], 99))) for i, p in enumerate(pts)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_harness.plume_probe",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--truth", default="pompy,filament")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    for t in args.truth.split(","):
        for p, mean, hit, p99 in probe(t, args.seed):
            print(f"{t} ({p[0]:.0f}, {p[1]:.0f}) mean {mean:.1f} over-8 {hit:.2f} p99 {p99:.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
