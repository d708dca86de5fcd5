"""`sim-harness` command: `sitl` (one SITL mission), `vehicle` (the scripted vehicle alone),
`bench` (the speed figures). Each forwards its arguments; `sim-harness sitl --help`."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("sitl", "vehicle", "bench"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "bench":
        from .bench import main as bench_main

        return bench_main()
    from .sitl import main as sitl_main

    return sitl_main(["vehicle", *rest] if cmd == "vehicle" else rest)


if __name__ == "__main__":
    sys.exit(main())
