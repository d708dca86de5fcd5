"""Set autopilot parameters before a SITL mission, as the crew would from a ground station:
`python -m sim_harness.real_sitl.params --url URL NAME=VALUE ...` (MAVSDK Param: the type
of each parameter is the autopilot's own -- an int is tried first, then a float -- and
MAVSDK waits for the autopilot's echo). Exit 0 when every one is set, 1 otherwise (naming
it). Test harness only: the agent itself never writes a parameter."""

from __future__ import annotations

import argparse
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.param import Param, ParamError, ParamResult


def set_params(url: str, params: dict[str, float], timeout_s: float = 60.0) -> list[str]:
    """Set each; the names that could not be set (with why)."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    failed: list[str] = []
    try:
        sdk.add_any_connection_with_handle(url)
        system = sdk.first_autopilot(timeout_s)
        if system is None:
            return [f"{name}: no autopilot on {url}" for name in params]
        plugin = Param(system)
        try:
            for name, value in params.items():
                failed += _set_one(plugin, name, float(value), time.monotonic() + timeout_s)
        finally:
            plugin.destroy()
    finally:
        sdk.destroy()
    return failed


def _set_one(plugin: Param, name: str, value: float, t_end: float) -> list[str]:
    while True:
        try:
            try:
                plugin.get_param_int(name)
                plugin.set_param_int(name, int(round(value)))
            except ParamError as e:
                if e.result != ParamResult.WRONG_TYPE:
                    raise
                plugin.set_param_float(name, value)
            return []
        except ParamError as e:
            if time.monotonic() > t_end or e.result == ParamResult.DOES_NOT_EXIST:
                return [f"{name}: {e.result.name}"]
            time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_harness.real_sitl.params",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--url", required=True, help="MAVSDK URL, e.g. udpin://127.0.0.1:14540")
    ap.add_argument("assignments", nargs="+", metavar="NAME=VALUE")
    a = ap.parse_args(argv)
    params = {}
    for item in a.assignments:
        name, _, value = item.partition("=")
        params[name] = float(value)
    failed = set_params(a.url, params)
    for f in failed:
        print(f"not set: {f}", file=sys.stderr)
    print(f"set {len(params) - len(failed)} of {len(params)}: {params}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
