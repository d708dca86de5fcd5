"""sim-harness: the evaluation harness of gasleak-agent.

usage: sim-harness CMD [options]     (`sim-harness CMD --help` for each command's options)

  sitl         one SITL mission against the scripted MAVLink vehicle (a hidden leak)
  ardupilot-sitl  one mission against real ArduCopter SITL (--seed N, --pilot MODE)
  vehicle      the scripted vehicle alone, for your own `agent fly` or a ground station
  bench        the speed figures (`make bench`)
  experiments  offline experiments 1, 3, 4, 5: every method on recorded flights
  online       experiment 2: online convergence of every method, no/constant/variable wind
  tune         settings grid search of the baselines (Kernel DM+V, TD Kernel DM+V/W, GP)
  evaluate     online missions of the flying agent (in-process vehicle), per waypoint rule
  reliability  reliability of the credible regions per truth plume (offline flights)
  report       the docs' tables of figures from docs/results/ (--check, --write)
  exp-lag      the sensor's lag offline: ignored vs modelled (sensor.response)

  -h, --help   this text;  --version   the installed version
Exit codes: 0 done, 1 a run failed, 2 bad input (one line naming it and the fix).
"""

from __future__ import annotations

import importlib
import sys

_COMMANDS = {"sitl": "sitl", "vehicle": "sitl", "bench": "bench",
             "experiments": "experiments", "online": "exp_online", "tune": "exp_tuning",
             "evaluate": "evaluate", "ardupilot-sitl": "real_sitl.run",
             "reliability": "reliability", "report": "report", "exp-lag": "exp_lag",
             "calibration": "reliability"}
# old command names that still work, each with its new name (said on stderr when used)
_RENAMED = {"calibration": "reliability"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help", "help"):
        print(__doc__.strip())
        return 0
    if argv and argv[0] == "--version":
        from agent.io.args import version

        print(f"sim-harness (gasleak-agent) {version()}")
        return 0
    if not argv:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    if argv[0] not in _COMMANDS:
        names = ", ".join(c for c in _COMMANDS if c not in _RENAMED)
        print(f"sim-harness: error: unknown command {argv[0]!r}; choose from "
              f"{names} (see `sim-harness --help`)", file=sys.stderr)
        return 2
    cmd, rest = argv[0], argv[1:]
    if cmd in _RENAMED:
        print(f"sim-harness: `{cmd}` is now `sim-harness {_RENAMED[cmd]}` (the old name still "
              "works)", file=sys.stderr)
    module = importlib.import_module(f"sim_harness.{_COMMANDS[cmd]}")
    if cmd == "vehicle":
        rest = ["vehicle", *rest]
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
