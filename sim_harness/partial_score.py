"""Score the finished missions of an unfinished `sim-harness evaluate` run (those with a
result.json): detected, converged, error (m) and the truth in the 95% region, per mission.

    python -m sim_harness.partial_score RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from agent.io.config import load_config
from agent.science.ogs import credible_mask
from sim_harness.evaluate import source_for


def score(run: Path, config: str = "configs/site_default.yaml") -> list[tuple]:
    """[(seed, detected, converged, error_m, truth in 95%)] of the finished missions."""
    cfg = load_config(config)
    rows = []
    for d in sorted(run.glob("*-*-*")):
        if not (d / "result.json").exists():
            continue
        r = json.loads((d / "result.json").read_text())
        truth, _, seed = d.name.split("-")
        src = source_for(int(seed), truth, cfg.east_range, cfg.north_range)
        s = r.get("source") if r.get("detected") else None
        err = math.hypot(s["east_m"] - src[0], s["north_m"] - src[1]) if s else math.nan
        z = np.load(d / "posterior.npz")
        ie = int(np.argmin(abs(z["east"] - src[0])))
        jn = int(np.argmin(abs(z["north"] - src[1])))
        rows.append((int(seed), bool(r.get("detected")), bool(r.get("converged")), err,
                     bool(credible_mask(z["posterior"], 0.95)[jn, ie])))
    return rows


def main(argv: list[str] | None = None) -> int:
    for run in (argv if argv is not None else sys.argv[1:]):
        rows = score(Path(run))
        conv = [x for x in rows if x[2]]
        print(run, rows)
        print(f"  {len(rows)} finished: success {sum(x[3] < 5 for x in rows)}/{len(rows)}, "
              f"false convergences {sum(not x[3] < 5 for x in conv)}/{len(conv)}, "
              f"in95 {sum(x[4] for x in rows)}/{len(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
