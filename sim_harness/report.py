"""`sim-harness report`: the docs' tables of figures, made from the committed result files.

Every table of figures in docs/RESULTS.md and docs/DESIGN.md that comes from a run sits
between markers, and this module makes its text from the result files in docs/results/:

    <!-- report:evaluate_regimes -->
    | truth | success | ... |          (a block: a table, rewritten whole)
    <!-- /report -->

    ... inside in <!-- report:value:smooth_in50 -->48<!-- /report --> of 60 flights
                                            (an inline figure: one line, no newline)

`sim-harness report --check` (the default) exits 1 naming every block whose text differs
from what its function makes of the data, `--write` rewrites them in place, `--list` names
the registered blocks and the files they read. tests/test_report.py runs the check on the
committed docs, so a doc cannot drift from its data, nor the data from the doc.

Adding a block (see docs/DESIGN.md, "Figures in the docs"): one function that reads result
files through `Results` and returns markdown, registered under a name with `@block`
(`@value` for an inline figure); then put the markers in the doc and run `--write`.
"""

from __future__ import annotations

import sys
from pathlib import Path

# the blocks register themselves on import: the paper's experiments' first, then the missions'
import sim_harness.figures_experiments  # noqa: F401
import sim_harness.figures_missions  # noqa: F401
import sim_harness.figures_offline  # noqa: F401
import sim_harness.figures_search  # noqa: F401
from sim_harness.doc_blocks import (
    BLOCKS,
    DOCS,
    MARKER,
    RESULTS_DIR,
    ROOT,
    ReportError,
    Results,
    block,
    check,
    count,
    historical,
    num,
    pct,
    refresh,
    render,
    table,
    used_blocks,
    value,
)

# the registry, the formatting and the check, importable from the command's module (a new
# block's recipe in docs/DESIGN.md runs with these names)
__all__ = [
    "BLOCKS", "DOCS", "MARKER", "RESULTS_DIR", "ROOT", "ReportError", "Results", "block",
    "check", "count", "historical", "main", "num", "pct", "refresh", "render", "table",
    "used_blocks", "value",
]


def main(argv: list[str] | None = None) -> int:
    from agent.io.args import ArgParser

    ap = ArgParser(prog="sim-harness report",
                   description="The docs' tables of figures, made from the committed result "
                               "files (docs/results/); exit 0 all fresh, 1 some stale, 2 bad "
                               "input. How to add a block: docs/DESIGN.md, 'Figures in the "
                               "docs'.")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--check", action="store_true",
                   help="exit 1 naming each block whose text differs from what the data "
                        "makes (the default)")
    g.add_argument("--write", action="store_true", help="rewrite the stale blocks in place")
    g.add_argument("--list", action="store_true",
                   help="the registered blocks, the files each reads, and where it is used")
    g.add_argument("--show", metavar="NAME", help="print one block's text as made now")
    ap.add_argument("--docs", nargs="+", default=[str(d) for d in DOCS],
                    help="markdown files to check or rewrite (default: docs/RESULTS.md "
                         "docs/DESIGN.md)")
    ap.add_argument("--results", default=str(RESULTS_DIR),
                    help="the result files' directory (default: docs/results)")
    args = ap.parse_args(argv)
    for d in args.docs:
        if not Path(d).is_file():
            ap.error(f"--docs {d}: no such file")
    if not Path(args.results).is_dir():
        ap.error(f"--results {args.results}: no such directory")
    results = Results(args.results)
    try:
        if args.list:
            used = {m["name"]: str(d) for d in args.docs
                    for m in MARKER.finditer(Path(d).read_text())}
            for b in BLOCKS.values():
                print(f"{b.name:<36} {', '.join(b.reads) or '-':<60} "
                      f"{used.get(b.name, '(not used)')}")
            return 0
        if args.show:
            print(render(args.show, results).strip())
            return 0
        stale = check(args.docs, results, write=args.write)
    except ReportError as e:
        print(f"sim-harness report: error: {e}", file=sys.stderr)
        return 2
    for d, names in stale.items():
        verb = "rewrote" if args.write else "stale"
        print(f"{d}: {verb} {len(names)} block(s): {', '.join(names)}")
    if stale and not args.write:
        print("run `sim-harness report --write` to regenerate them from docs/results/ "
              "(and commit the result files they read)", file=sys.stderr)
        return 1
    if not stale:
        print(f"{len(args.docs)} doc(s) match their data "
              f"({sum(1 for _ in used_blocks(args.docs))} blocks)")
    return 0
