"""`sim-harness` command; each subcommand forwards its arguments (`sim-harness CMD --help`):

  sitl         one SITL mission against the scripted MAVLink vehicle
  vehicle      the scripted vehicle alone
  bench        the speed figures (`make bench`)
  experiments  offline experiments 1, 3, 4, 5: every method on recorded flights
  online       experiment 2: online convergence of every method, no/constant/variable wind
  tune         settings grid search of the baselines (Kernel DM+V, TD Kernel DM+V/W, GP)
  evaluate     online missions of the flying agent (in-process vehicle), per waypoint rule
  calibration  reliability of the credible regions per truth plume (offline flights)
"""

from __future__ import annotations

import importlib
import sys

_COMMANDS = {"sitl": "sitl", "vehicle": "sitl", "bench": "bench",
             "experiments": "experiments", "online": "exp_online", "tune": "exp_tuning",
             "evaluate": "evaluate", "calibration": "calibration"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in _COMMANDS:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    cmd, rest = argv[0], argv[1:]
    module = importlib.import_module(f"sim_harness.{_COMMANDS[cmd]}")
    if cmd == "vehicle":
        rest = ["vehicle", *rest]
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
