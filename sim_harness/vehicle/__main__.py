"""``python -m sim_harness.vehicle``: a scripted vehicle with the built-in constant-wind,
Gaussian-blob environment."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

from .protocol import ScriptedVehicle
from .spec import ConstantWindBlobEnv, VehicleConfig

log = logging.getLogger("sim_harness.vehicle")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_harness.vehicle",
                                 description="A scripted MAVLink quadrotor on loopback UDP.")
    ap.add_argument("--port", type=int, default=14540, help="UDP port the agent listens on")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--gas-name", default="CO2")
    ap.add_argument("--gas-rate", type=float, default=2.0, help="Hz of vehicle time")
    ap.add_argument("--wind", type=float, nargs=2, default=(3.0, 0.0), metavar=("E", "N"),
                    help="wind toward east/north, m/s")
    ap.add_argument("--source", type=float, nargs=2, default=(40.0, 20.0), metavar=("E", "N"))
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = VehicleConfig(port=args.port, host=args.host, flavour=args.flavour,
                        speedup=args.speedup, gas_name=args.gas_name, gas_rate_hz=args.gas_rate)
    env = ConstantWindBlobEnv(wind_en=tuple(args.wind), source_en=tuple(args.source))
    log.info("scripted %s vehicle -> %s:%d, speedup %.1f", args.flavour, args.host, args.port,
             args.speedup)
    ScriptedVehicle(cfg, env).run_forever()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
