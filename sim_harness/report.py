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

import csv
import json
import math
import re
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "docs" / "results"
DOCS = (ROOT / "docs" / "RESULTS.md", ROOT / "docs" / "DESIGN.md")

#: `<!-- report:NAME -->body<!-- /report -->`; NAME is a block or `value:NAME`. A marker
#: right after a backtick is a doc quoting the syntax (`<!-- report:NAME -->`), not a block.
MARKER = re.compile(r"(?<!`)<!-- report:(?P<name>[A-Za-z0-9_.:-]+) -->(?P<body>.*?)"
                    r"<!-- /report -->", re.S)


class ReportError(ValueError):
    """Bad input: a block the registry does not know, a result file missing or malformed
    (the message names it and the fix; exit 2)."""


class Results:
    """Read access to one results directory (docs/results/ by default), with errors that
    name the file. Each reader caches nothing: files are small."""

    def __init__(self, root: Path | str = RESULTS_DIR):
        self.root = Path(root)

    def path(self, name: str) -> Path:
        p = self.root / name
        if not p.is_file():
            raise ReportError(f"result file {p} not found; commit it or fix the block that "
                              f"reads it (sim_harness/report.py)")
        return p

    def json(self, name: str) -> dict:
        try:
            return json.loads(self.path(name).read_text())
        except json.JSONDecodeError as e:
            raise ReportError(f"result file {self.root / name}: not JSON ({e})") from e

    def csv(self, name: str) -> list[dict[str, str]]:
        with self.path(name).open(newline="") as f:
            return list(csv.DictReader(f))

    def md_table(self, name: str, heading: str, index: int = 0) -> list[dict[str, str]]:
        """The `index`-th markdown table under the first heading containing `heading` in a
        summary file the experiments wrote (e.g. exp1345_summary.md): its rows as dicts
        keyed by the header cells."""
        lines = self.path(name).read_text().splitlines()
        start = next((i for i, s in enumerate(lines)
                      if s.startswith("#") and heading in s), None)
        if start is None:
            raise ReportError(f"result file {self.root / name}: no heading with {heading!r}")
        tables, cur = [], []
        for s in lines[start + 1:]:
            if s.startswith("#"):
                break
            if s.startswith("|"):
                cur.append([c.strip() for c in s.strip().strip("|").split("|")])
            elif cur:
                tables.append(cur)
                cur = []
        if cur:
            tables.append(cur)
        if index >= len(tables):
            raise ReportError(f"result file {self.root / name}: under {heading!r} no table "
                              f"#{index}")
        head, _, *rows = tables[index]
        bad = [r for r in rows if len(r) != len(head)]
        if bad:
            raise ReportError(f"result file {self.root / name}: a row of {len(bad[0])} cells "
                              f"under a header of {len(head)} ({heading!r})")
        return [dict(zip(head, r, strict=True)) for r in rows]


@dataclass(frozen=True)
class Block:
    name: str
    make: Callable[[Results], str]
    reads: tuple[str, ...]
    inline: bool


#: Every block the docs may carry, by name (`value:NAME` for inline figures).
BLOCKS: dict[str, Block] = {}


def block(name: str, *reads: str, inline: bool = False) -> Callable:
    """Register `fn(results) -> markdown` as the table block `name`; `reads`: the result
    files it reads (for `--list`)."""
    def deco(fn):
        if name in BLOCKS:
            raise ValueError(f"report block {name!r} registered twice")
        BLOCKS[name] = Block(name, fn, reads, inline=inline)
        return fn
    return deco


def value(name: str, *reads: str) -> Callable:
    """Register `fn(results) -> str` as the inline figure `value:name` (one line)."""
    return block(f"value:{name}", *reads, inline=True)


# ---- formatting ---------------------------------------------------------------------------

def pct(x: float) -> str:
    """0.955 -> '96%' (half up, not to even)."""
    return f"{math.floor(100 * float(x) + 0.5):.0f}%"


def num(x: float, digits: int = 1) -> str:
    """Rounded half up (the medians of even counts end in .5), not to even."""
    q = 10 ** digits
    return f"{math.floor(float(x) * q + 0.5) / q:.{digits}f}"


def count(rate: float, n: int) -> int:
    """A rate of n trials back to a count (the JSON stores rates)."""
    return int(round(float(rate) * n))


def table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def historical(commit: str, command: str) -> str:
    """The line to put above a table whose data was never committed (not a block)."""
    return (f"*Historical figures (not regenerated: their result files were not committed): "
            f"commit {commit}, `{command}`.*")


# ---- rendering and checking ---------------------------------------------------------------

def render(name: str, results: Results) -> str:
    """The text between a block's markers: a table on its own lines, or an inline value."""
    b = BLOCKS.get(name)
    if b is None:
        raise ReportError(f"unknown report block {name!r}; register it in "
                          f"sim_harness/report.py (`@block` / `@value`) or remove its markers")
    text = b.make(results).strip()
    if b.inline:
        if "\n" in text:
            raise ReportError(f"inline report value {name!r} made more than one line")
        return text
    return f"\n{text}\n"


def refresh(text: str, results: Results) -> tuple[str, list[str]]:
    """The doc's text with every block rewritten, and the names of those that changed."""
    stale: list[str] = []

    def sub(m: re.Match) -> str:
        new = render(m["name"], results)
        if new != m["body"]:
            stale.append(m["name"])
        return f"<!-- report:{m['name']} -->{new}<!-- /report -->"

    return MARKER.sub(sub, text), stale


def check(docs=DOCS, results: Results | None = None, write: bool = False) -> dict[str, list[str]]:
    """{doc path: stale block names} over `docs` (rewritten in place if `write`)."""
    results = results or Results()
    out = {}
    for d in docs:
        d = Path(d)
        text = d.read_text()
        new, stale = refresh(text, results)
        if stale:
            out[str(d)] = stale
            if write:
                d.write_text(new)
    return out


def used_blocks(docs=DOCS) -> set[str]:
    return {m["name"] for d in docs for m in MARKER.finditer(Path(d).read_text())}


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


# ==== the blocks ===========================================================================
# One function per block: read result files, return markdown. The wording of a table's
# header is the function's; the doc's prose around the markers stays the doc's.

TRUTHS = ("turbulent", "semi_lagrangian", "filament", "intermittent")
TRUTH_LABEL = {"turbulent": "turbulent", "semi_lagrangian": "semi-Lagrangian",
               "filament": "filament", "intermittent": "intermittent"}
SMOOTH = TRUTHS[:3]


def _cov(d: dict) -> str:
    return " / ".join(pct(d[f"coverage{q}"]).rstrip("%") for q in (50, 80, 95)) + "%"


# ---- RESULTS.md: reliability of the credible regions (sim-harness reliability) -----------

@block("calibration_regimes", "calibration_regimes.json", "calibration_regimes_heldout.json",
       "calibration_weights15.json")
def _calibration_regimes(r: Results) -> str:
    tune, held = r.json("calibration_regimes.json"), r.json("calibration_regimes_heldout.json")
    was = r.json("calibration_weights15.json")
    rows = []
    for t in TRUTHS:
        for seeds, d, w in (("0-9", tune[t], was.get(t)), ("100-109", held[t], None)):
            rows.append([TRUTH_LABEL[t], seeds, _cov(d), f"{d['median_area95_m2']:.0f} m^2",
                         f"{num(d['median_error_m'])} m", f"{num(d['p90_error_m'])} m",
                         pct(d["success"]), pct(d["detected"]),
                         f"{_cov(w)}, {w['median_area95_m2']:.0f} m^2, "
                         f"{num(w['median_error_m'])} m" if w else "-"])
    return table(["truth", "seeds", "coverage 50 / 80 / 95", "median 95% area",
                  "median error", "p90 error", "success (< 5 m)", "detected",
                  "was: coverage, area, error"], rows)


def _inside(r: Results, truths, q: int) -> int:
    """Flights with the truth inside the q% region over both seed sets (rates x trials)."""
    return sum(count(d[t][f"coverage{q}"], d[t]["trials"])
               for d in (r.json("calibration_regimes.json"),
                         r.json("calibration_regimes_heldout.json")) for t in truths)


def _flights(r: Results, truths) -> int:
    return sum(d[t]["trials"] for d in (r.json("calibration_regimes.json"),
                                        r.json("calibration_regimes_heldout.json"))
               for t in truths)


@value("smooth_in50", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in50(r: Results) -> str:
    return str(_inside(r, SMOOTH, 50))


@value("smooth_in80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in80(r: Results) -> str:
    return str(_inside(r, SMOOTH, 80))


@value("smooth_in95", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_in95(r: Results) -> str:
    return f"{_inside(r, SMOOTH, 95)}/{_flights(r, SMOOTH)}"


@value("smooth_flights", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_flights(r: Results) -> str:
    return str(_flights(r, SMOOTH))


@value("smooth_expected50", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_expected50(r: Results) -> str:
    return f"{0.5 * _flights(r, SMOOTH):.0f}"


@value("smooth_expected80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _smooth_expected80(r: Results) -> str:
    return f"{0.8 * _flights(r, SMOOTH):.0f}"


@value("intermittent_in95", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_in95(r: Results) -> str:
    return f"{_inside(r, ['intermittent'], 95)}/{_flights(r, ['intermittent'])}"


@value("intermittent_in80", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_in80(r: Results) -> str:
    return f"{_inside(r, ['intermittent'], 80)}/{_flights(r, ['intermittent'])}"


@value("intermittent_detected", "calibration_regimes.json", "calibration_regimes_heldout.json")
def _intermittent_detected(r: Results) -> str:
    n = sum(count(d["intermittent"]["detected"], d["intermittent"]["trials"])
            for d in (r.json("calibration_regimes.json"),
                      r.json("calibration_regimes_heldout.json")))
    return f"{n}/{_flights(r, ['intermittent'])}"


# ---- RESULTS.md: the offline experiments (sim-harness experiments: *_summary.md) ---------

METHOD_LABEL = {
    "ogs-map": "OGS, rule map", "ogs-info": "OGS, rule info",
    "gp": "GP regression", "kernel-dmv": "Kernel DM+V", "td-kernel-dmvw": "TD Kernel DM+V/W",
    "infotaxis": "infotaxis", "bo-lcb0.5": "BO, LCB alpha 0.5", "bo-lcb1": "BO, LCB alpha 1",
    "bo-lcb2": "BO, LCB alpha 2", "bo-lcb3": "BO, LCB alpha 3", "bo-ei": "BO, EI",
    "bo-pi": "BO, PI"}


def _wall_min(r: Results, name: str) -> str:
    m = re.search(r"[Ww]all time (\d+(?:\.\d+)?) s", r.path(name).read_text())
    if not m:
        raise ReportError(f"result file {r.root / name}: no 'Wall time N s'")
    return f"{float(m[1]) / 60:.0f} min"


@block("runs", "exp1345_summary.md", "exp2_summary.md", "tuning.md")
def _runs(r: Results) -> str:
    rows = [["experiments 1, 3, 4, 5 (offline)",
             "`sim-harness experiments offline --full --workers 2 --out runs/exp-full`",
             _wall_min(r, "exp1345_summary.md")],
            ["experiment 2 (online)",
             "`sim-harness online --full --workers 1 --out runs/exp2-full`",
             _wall_min(r, "exp2_summary.md")],
            ["baseline settings search",
             "`sim-harness tune --full --workers 2 --out runs/tuning-full`",
             _wall_min(r, "tuning.md") + " (machine shared)"]]
    return table(["run", "command", "wall"], rows)


def _exp_rows(r: Results, name: str, heading: str) -> list[dict[str, str]]:
    return r.md_table(name, heading)


def _em(row: dict) -> str:
    return f"{row['median error (m)']} m, {row['success (<5 m)']}"


@block("exp1", "exp1345_summary.md")
def _exp1(r: Results) -> str:
    rows = []
    for x in _exp_rows(r, "exp1345_summary.md", "Experiment 1"):
        rows.append([METHOD_LABEL.get(x["method"], x["method"]), f"{x['median error (m)']} m",
                     f"{x['p90 error (m)']} m", x["success (<5 m)"],
                     f"{x['median fit time (s)']} s"])
    return table(["method", "median error", "p90", "success", "median fit time"], rows)


@block("exp3", "exp1345_summary.md")
def _exp3(r: Results) -> str:
    rows = {}
    for x in _exp_rows(r, "exp1345_summary.md", "Experiment 3"):
        rows.setdefault(x["model cell (m)"], {})[x["method"]] = x
    out = []
    for cell, d in rows.items():
        o, b = d["ogs-map"], d["bo-lcb3"]
        out.append([f"{cell} m",
                    f"{o['location samples']} in {o['simulations']} simulation; "
                    f"{o['median error (m)']} m, {o['success (<5 m)']}, "
                    f"{o['median fit time (s)']} s",
                    f"{b['simulations']} simulations; {b['median error (m)']} m, "
                    f"{b['success (<5 m)']}, {b['median fit time (s)']} s",
                    b["time BO/OGS"]])
    return table(["model cell", "OGS (rule map): samples, error, success, time",
                  "BO-LCB3: samples, error, success, time", "BO / OGS time"], out)


@block("exp4", "exp1345_summary.md")
def _exp4(r: Results) -> str:
    out = [[x["condition"], f"{x['median error (m)']} m", f"{x['p90 error (m)']} m",
            x["success (<5 m)"]] for x in _exp_rows(r, "exp1345_summary.md", "Experiment 4")]
    return table(["perturbation", "median error", "p90 error", "success"], out)


def _exp5(r: Results, name: str, truths) -> str:
    rows: dict[str, dict[str, str]] = {}
    for x in _exp_rows(r, name, "Experiment 5"):
        rows.setdefault(x["method"], {})[x["condition"].removeprefix("truth ")] = _em(x)
    head = ["method", *[TRUTH_LABEL[t] for t in truths]]
    return table(head, [[METHOD_LABEL.get(m, m), *[d.get(t, "-") for t in truths]]
                        for m, d in rows.items()])


@block("exp5", "exp1345_summary.md")
def _exp5_first(r: Results) -> str:
    return _exp5(r, "exp1345_summary.md", SMOOTH)


@block("exp5_merged", "exp15_merged_summary.md")
def _exp5_merged(r: Results) -> str:
    return _exp5(r, "exp15_merged_summary.md", TRUTHS)


def _exp2(r: Results, name: str) -> str:
    by: dict[str, dict[str, dict]] = {}
    for x in r.md_table(name, "All starts"):
        by.setdefault(x["method"], {})[x["wind"]] = x
    order = [m for m in ("ogs-info", "ogs-map", "gp", "kernel-dmv", "td-kernel-dmvw",
                         "infotaxis") if m in by] + [m for m in by if m not in METHOD_LABEL]
    out = []
    for m in order:
        cells, ok, n = [], 0.0, 0
        for w in ("none", "constant", "variable"):
            x = by[m][w]
            cells.append(f"{x['median final error (m)']} / {x['p90 (m)']} m / "
                         f"{x['success (<5 m)']}; {x['median readings to converge']}")
            k = int(x["trials"])
            ok += float(x["success (<5 m)"].rstrip("%")) / 100 * k
            n += k
        out.append([METHOD_LABEL.get(m, m), *cells, f"{pct(ok / n)} of {n}"])
    return table(["method", "no wind: median / p90 / success; readings to converge",
                  "constant", "variable", "success, all trials"], out)


@block("exp2", "exp2_summary.md")
def _exp2_first(r: Results) -> str:
    return _exp2(r, "exp2_summary.md")


@block("exp2_merged", "exp2_merged_summary.md")
def _exp2_merged(r: Results) -> str:
    return _exp2(r, "exp2_merged_summary.md")


@block("exp2_regimes", "exp2_regimes_summary.md")
def _exp2_regimes(r: Results) -> str:
    return _exp2(r, "exp2_regimes_summary.md")


def _exp2_success(r: Results, name: str, method: str, wind: str | None = None) -> float:
    rows = [x for x in r.md_table(name, "All starts") if x["method"] == method
            and (wind is None or x["wind"] == wind)]
    if not rows:
        raise ReportError(f"result file {r.root / name}: no rows for {method} {wind or ''}")
    n = sum(int(x["trials"]) for x in rows)
    return sum(float(x["success (<5 m)"].rstrip("%")) / 100 * int(x["trials"])
               for x in rows) / n


@value("exp2_regimes_map_change", "exp2_merged_summary.md", "exp2_regimes_summary.md")
def _exp2_regimes_map_change(r: Results) -> str:
    """Rule map's success, the merged run against the two-regimes run: overall, calm air."""
    def pts(wind):
        a = _exp2_success(r, "exp2_merged_summary.md", "ogs-map", wind)
        b = _exp2_success(r, "exp2_regimes_summary.md", "ogs-map", wind)
        return f"{math.floor(100 * (a - b) + 0.5):.0f} points ({pct(a)} -> {pct(b)})"
    return f"{pts(None)} overall and {pts('none')} in calm air"


@block("tuning", "tuning.md")
def _tuning(r: Results) -> str:
    rows: dict[str, dict[str, dict]] = {}
    for x in r.md_table("tuning.md", "Settings grid search"):
        rows.setdefault(x["method"], {})[x["which"]] = x
    out = []
    for m, d in rows.items():
        p, b = d["paper"], d["best"]
        out.append([METHOD_LABEL.get(m, m),
                    f"{p['train median (m)']} / {p['held-out median (m)']} m",
                    b["settings"],
                    f"{b['train median (m)']} / {b['held-out median (m)']} m",
                    f"{p['held-out success']} / {b['held-out success']}"])
    return table(["method", "paper settings: train / held-out median", "best settings",
                  "best: train / held-out median", "held-out success: paper / best"], out)


def _tolerated(rows: list[dict[str, str]]) -> str:
    """Experiment 4 in a line: per perturbation, the range of settings that keep the
    unperturbed success rate, and the wind direction's success per step."""
    def ok(x):
        return float(x["success (<5 m)"].rstrip("%"))

    base = ok(next(x for x in rows if x["condition"] == "baseline"))
    groups: dict[str, list[tuple[str, float]]] = {}
    for x in rows:
        if x["condition"] == "baseline":
            continue
        m = re.fullmatch(r"(.*?) (\+?pi/\d+|x?[\d.]+(?: x true| m)?)", x["condition"])
        if not m:
            raise ReportError(f"experiment 4 condition {x['condition']!r} not understood")
        groups.setdefault(m[1], []).append((m[2], ok(x)))
    kept, lost = [], []
    for what, xs in groups.items():
        good = [s for s, v in xs if v >= base]
        if len(good) == len(xs):
            kept.append(f"{what} {good[0]} to {good[-1]}")
        elif good:
            bad = ", ".join(s for s, v in xs if v < base)
            kept.append(f"{what} {good[0]} to {good[-1]} (not {bad})")
        else:
            lost.append(f"{what} " + ", ".join(f"{s} {v:.0f}%" for s, v in xs))
    return (f"keeps its {base:.0f}% success with " + "; ".join(kept)
            + (f"; below it at every step of {'; '.join(lost)}" if lost else ""))


@block("headline", "exp1345_summary.md", "exp2_summary.md", "exp2_regimes_summary.md",
       "calibration_regimes.json")
def _headline(r: Results) -> str:
    e1 = {x["method"]: x for x in _exp_rows(r, "exp1345_summary.md", "Experiment 1")}
    o = e1["ogs-map"]
    base = [m for m in e1 if not m.startswith("ogs")]
    best = min(base, key=lambda m: (-float(e1[m]["success (<5 m)"].rstrip("%")),
                                    float(e1[m]["median error (m)"])))
    others = "; ".join(f"{METHOD_LABEL[m]} {e1[m]['median error (m)']} m / "
                       f"{e1[m]['success (<5 m)']}"
                       for m in ("infotaxis", "gp", "kernel-dmv", "td-kernel-dmvw"))
    cal = r.json("calibration_regimes.json")["turbulent"]
    row1 = ["1 offline, 10 flights",
            f"{o['median error (m)']} m median, {o['success (<5 m)']} success, "
            f"{o['median fit time (s)']} s a fit; latest (two error regimes, the calibration "
            f"run): {num(cal['median_error_m'])} m, {pct(cal['success'])}",
            f"{METHOD_LABEL[best]}: {e1[best]['median error (m)']} m, "
            f"{e1[best]['success (<5 m)']}, {e1[best]['median fit time (s)']} s a fit", others]
    first = "exp2_summary.md"
    latest = "exp2_regimes_summary.md"
    winds = " / ".join(pct(_exp2_success(r, latest, "ogs-info", w))
                       for w in ("none", "constant", "variable"))
    base2 = ("gp", "kernel-dmv", "td-kernel-dmvw", "infotaxis")
    b2 = max(base2, key=lambda m: _exp2_success(r, first, m))
    row2 = ["2 online, 72 trials a method",
            f"rule info: {pct(_exp2_success(r, first, 'ogs-info'))} (first run); latest "
            f"{pct(_exp2_success(r, latest, 'ogs-info'))} (no / constant / variable wind "
            f"{winds}), rule map {pct(_exp2_success(r, latest, 'ogs-map'))}",
            f"{METHOD_LABEL[b2]}: {pct(_exp2_success(r, first, b2))}",
            ", ".join(f"{METHOD_LABEL[m]} {pct(_exp2_success(r, first, m))}"
                      for m in base2 if m != b2)]
    e3 = _exp_rows(r, "exp1345_summary.md", "Experiment 3")
    og = [x for x in e3 if x["method"] == "ogs-map"]
    bo = [x for x in e3 if x["method"] == "bo-lcb3"]

    def span(rows, key, unit=""):
        v = sorted(float(x[key].rstrip("%")) for x in rows)
        def fmt(a: float) -> str:
            return num(a) if unit == " m" else f"{a:g}"

        return f"{fmt(v[0])}-{fmt(v[-1])}{unit}" if v[0] != v[-1] else f"{fmt(v[0])}{unit}"

    ratios = sorted(float(x["time BO/OGS"].rstrip("x")) for x in bo)
    row3 = ["3 BO vs OGS, 0.5-2 m cells",
            f"{span(og, 'median error (m)', ' m')}, {span(og, 'success (<5 m)', '%')}, "
            f"{span(og, 'median fit time (s)', ' s')}",
            f"BO-LCB3 with 30 samples: {span(bo, 'median error (m)', ' m')}, "
            f"{span(bo, 'success (<5 m)', '%')}",
            f"BO is {ratios[0]:.0f}x to {ratios[-1]:.0f}x slower"]
    e5 = _exp_rows(r, "exp1345_summary.md", "Experiment 5")
    o5 = [x for x in e5 if x["method"] == "ogs-map"]
    b5 = [x for x in e5 if x["method"] == "bo-lcb3"]
    g5 = [x for x in e5 if x["method"] == "gp"]
    d5 = [x for x in e5 if x["method"] == "kernel-dmv"]
    row5 = ["5 other truths", f"{span(o5, 'median error (m)', ' m')}, "
            f"{span(o5, 'success (<5 m)', '%')}",
            f"BO-LCB3 {span(b5, 'median error (m)', ' m')}, "
            f"{span(b5, 'success (<5 m)', '%')}",
            f"GP {span(g5, 'median error (m)', ' m')}; DM+V {span(d5, 'median error (m)', ' m')}"]
    row4 = ["4 sensitivity", _tolerated(_exp_rows(r, "exp1345_summary.md", "Experiment 4")),
            "-", "-"]
    return table(["experiment", "OGS", "best baseline", "the others"],
                 [row1, row2, row3, row4, row5])


# ---- RESULTS.md: the flying agent's missions (sim-harness evaluate) ----------------------

def _eval(r: Results, name: str) -> dict:
    """An evaluate summary (rule info): the JSON's flat dict (older runs nest it by rule)."""
    d = r.json(name)
    return d.get("info", d)


def _trials(r: Results, name: str) -> list[dict[str, str]]:
    return r.csv(name)


def _area95(r: Results, name: str) -> float:
    return statistics.median(float(x["area95_m2"]) for x in _trials(r, name))


def _fc(d: dict) -> str:
    return f"{d['false_convergences']}/{d['converged']}"


def _inrate(r: Results, name: str, q: int) -> float | None:
    rows = _trials(r, name)
    if rows and f"in{q}" not in rows[0]:
        return None
    return sum(x[f"in{q}"] == "True" for x in rows) / len(rows)


@block("evaluate_regimes", "evaluate_turbulent_regimes.json", "evaluate_filament_regimes.json",
       "evaluate_turbulent_merged.json", "evaluate_filament_merged.json",
       "evaluate_turbulent_merged_trials.csv", "evaluate_filament_merged_trials.csv")
def _evaluate_regimes(r: Results) -> str:
    rows = []
    for t in ("turbulent", "filament"):
        d, w = (_eval(r, f"evaluate_{t}_regimes.json"), _eval(r, f"evaluate_{t}_merged.json"))
        wtr = f"evaluate_{t}_merged_trials.csv"
        w50, w80 = _inrate(r, wtr, 50), _inrate(r, wtr, 80)
        wcov = " / ".join("-" if v is None else num(v, 2) for v in (w50, w80)) + \
            f" / {num(w['coverage95'], 2)}"
        rows.append([t, f"{pct(d['success_rate'])} (was {pct(w['success_rate'])})",
                     f"{_fc(d)} ({_fc(w)})",
                     f"{num(d['coverage50'], 2)} / {num(d['coverage80'], 2)} / "
                     f"{num(d['coverage95'], 2)} ({wcov})",
                     f"{num(d['median_error_m'])} m ({num(w['median_error_m'])})",
                     f"{num(d['p90_error_m'])} m ({num(w['p90_error_m'])})",
                     f"{d['detected']}/{d['trials']}",
                     f"{d['median_readings']:g} ({w['median_readings']:g})",
                     f"{d['median_iterations']:g} ({w['median_iterations']:g})",
                     f"{num(d['median_area95_m2'], 0)} m^2 ({num(_area95(r, wtr), 0)})"])
    return table(["truth, seeds 0-49", "success (< 5 m)", "false convergences",
                  "coverage 50 / 80 / 95", "median error", "p90 error", "detected",
                  "median readings to converge", "median iterations", "median 95% area"], rows)


@value("evaluate_regimes_coverage", "evaluate_turbulent_regimes.json",
       "evaluate_filament_regimes.json")
def _evaluate_regimes_coverage(r: Results) -> str:
    ds = [_eval(r, f"evaluate_{t}_regimes.json") for t in ("turbulent", "filament")]
    n = sum(d["trials"] for d in ds)
    return " / ".join(pct(sum(d[f"coverage{q}"] * d["trials"] for d in ds) / n).rstrip("%")
                      for q in (50, 80, 95)) + f"% of the {n} missions"


def _eval_row(r: Results, name: str, csvname: str) -> list[str]:
    d = _eval(r, name)
    fc = _fc(d)
    if d["false_convergences"]:
        fc += f" ({pct(d['false_convergence_rate'])})"
    return [pct(d["success_rate"]), fc, num(d["coverage95"], 2),
            f"{num(d['median_error_m'])} m", f"{num(d['p90_error_m'])} m",
            f"{d['detected']}/{d['trials']}", f"{d['median_readings']:g}",
            f"{d['median_iterations']:g}", f"{d['median_flight_s']:.0f} s",
            f"{num(_area95(r, csvname), 0)} m^2"]


_EVAL_HEAD = ["success (< 5 m)", "false convergences", "coverage95", "median error",
              "p90 error", "detected", "median readings to converge", "median iterations",
              "median flight", "median 95% area"]


@block("evaluate_before_after", "evaluate_turbulent_before.json",
       "evaluate_turbulent_after.json", "evaluate_filament_before.json",
       "evaluate_filament_after.json", "evaluate_turbulent_after_trials.csv",
       "evaluate_filament_after_trials.csv")
def _evaluate_before_after(r: Results) -> str:
    rows = []
    for t in ("turbulent", "filament"):
        for code in ("before", "after"):
            d = _eval(r, f"evaluate_{t}_{code}.json")
            csvname = f"evaluate_{t}_{code}_trials.csv"
            if (r.root / csvname).is_file():
                row = _eval_row(r, f"evaluate_{t}_{code}.json", csvname)
            else:  # the before runs' trials were not committed: no median area
                row = _eval_row(r, f"evaluate_{t}_{code}.json",
                                f"evaluate_{t}_after_trials.csv")[:-1] + ["-"]
            rows.append([f"{t}, 0-{d['trials'] - 1}", code, *row])
    return table(["truth, seeds", "code", *_EVAL_HEAD], rows)


@block("evaluate_merged", "evaluate_turbulent_merged.json", "evaluate_filament_merged.json",
       "evaluate_turbulent_merged_trials.csv", "evaluate_filament_merged_trials.csv")
def _evaluate_merged(r: Results) -> str:
    rows = [[t, *_eval_row(r, f"evaluate_{t}_merged.json", f"evaluate_{t}_merged_trials.csv")]
            for t in ("turbulent", "filament")]
    return table(["truth, seeds 0-49", *_EVAL_HEAD], rows)


def _misses(r: Results, csvname: str) -> list[str]:
    out = []
    for x in _trials(r, csvname):
        err = float(x["error_m"])
        if x["detected"] != "True":
            out.append(f"seed {x['seed']} ended \"no leak detected\" "
                       f"({float(x['area95_m2']):.0f} m^2, truth "
                       f"{'inside' if x['in95'] == 'True' else 'outside'})")
        elif not err < 5.0:
            how = "converged" if x["converged"] == "True" else "ran to the cap"
            e = f"{err:.2f}" if err < 10 else f"{err:.1f}"  # 5.07 m is no 5.0 m success
            out.append(f"seed {x['seed']} {how} {e} m off "
                       f"({float(x['area95_m2']):.0f} m^2, truth "
                       f"{'inside' if x['in95'] == 'True' else 'outside'})")
    return out


@value("evaluate_merged_misses", "evaluate_turbulent_merged_trials.csv",
       "evaluate_filament_merged_trials.csv")
def _evaluate_merged_misses(r: Results) -> str:
    return "; ".join(f"{t}: " + (", ".join(m) if m else "none")
                     for t in ("turbulent", "filament")
                     for m in [_misses(r, f"evaluate_{t}_merged_trials.csv")])


@value("evaluate_regimes_misses", "evaluate_turbulent_regimes_trials.csv",
       "evaluate_filament_regimes_trials.csv")
def _evaluate_regimes_misses(r: Results) -> str:
    return "; ".join(f"{t}: " + (", ".join(m) if m else "none")
                     for t in ("turbulent", "filament")
                     for m in [_misses(r, f"evaluate_{t}_regimes_trials.csv")])


# ---- DESIGN.md: speed and memory (`make bench`: docs/results/bench.json) -----------------

#: bench.json's figure name -> (the doc's wording, the target); p50 / p95 rows are paired.
BENCH_ROWS = (
    ("plume step 160x160, explicit", "plume step 160 x 160, explicit diffusion", ""),
    ("plume step 160x160, implicit (Jacobi)", "plume step 160 x 160, implicit (Jacobi)", ""),
    ("OGS read, 480 x 6400", "OGS read, 480 readings x 6400 candidates", ""),
    ("offline localization, paper scale", "offline localization, paper scale, "
     "readings to posterior", "< 1 s"),
    ("online update, map", "online update late in the flight, rule map, p50 / p95 (1 core)",
     "p95 < 100 ms"),
    ("online update, info", "online update, rule info, p50 / p95 (1 core)",
     "p95 < 100 ms, <= 2x map"),
    ("cold start (first localization)", "cold start: first localization in a fresh process "
     "(JIT cache warm)", ""),
    ("JIT compile, empty cache (warm_up)", "JIT compile with an empty cache (`warm_up()`, "
     "once per install)", ""),
    ("peak memory, localization", "peak memory of one localization (tracemalloc)", ""),
)


def _g(x: float | None, unit: str) -> str:
    if x is None:
        return ""
    return f"{x:.3g} {unit}" if x < 100 else f"{x:.0f} {unit}"


def _bench_machine(b: dict) -> str:
    h, run = b["host"], b["run"]
    lb, la = run.get("load_before"), run.get("load_after")
    load = (f"load averages (1 / 5 / 15 min) {' / '.join(f'{x:g}' for x in lb)} before, "
            f"{' / '.join(f'{x:g}' for x in la)} after" if lb and la else "load not recorded")
    argv = list(run["argv"])
    if "--note" in argv:  # the note is quoted once, at the end
        i = argv.index("--note")
        del argv[i:i + 2]
    return (f"`{' '.join(argv)}` at {run['utc']} on {h['cores']} cores "
            f"({h['cpu_model']}), {h['memory_total_mb'] / 1024:.1f} GB, Python "
            f"{h['python']}, numba {h['numba']}; {load}"
            + (f"; note: {run['note']}" if run.get("note") else "") + ".")


@block("bench_speed", "bench.json")
def _bench_speed(r: Results) -> str:
    b = r.json("bench.json")
    f = b["figures"]
    rows = []
    for key, label, target in BENCH_ROWS:
        if key.startswith("online update"):
            p50, p95 = f[f"{key}, p50 (1 core)"], f[f"{key}, p95 (1 core)"]
            u = p50["unit"]
            fast = f"{p50['numba']:.0f} / {p95['numba']:.0f} {u}"
            ref = f"{p50['reference']:.0f} / {p95['reference']:.0f} {u}"
            ratio = f"{p95['reference'] / p95['numba']:.1f}x"
        else:
            x = f[key]
            fast, ref = _g(x["numba"], x["unit"]), _g(x["reference"], x["unit"])
            ratio = f"{x['reference'] / x['numba']:.1f}x" if x["reference"] else ""
        rows.append([label, fast, ref, ratio, target])
    rows.append(["TurbulentPlume step (the truth, BFECC), 160 x 160",
                 _g(b["step"]["turbulent_numba_ms"], "ms"), "", "", ""])
    return (_bench_machine(b) + "\n\n" +
            table(["figure", "numba", "numpy reference", "ratio", "target"], rows))


@block("bench_scaling", "bench.json")
def _bench_scaling(r: Results) -> str:
    b = r.json("bench.json")
    sc = b["scaling"]
    rows = []
    for x in sc["cells"]:
        if "refused" in x:
            rows.append([f"{x['side_m']:.0f} m", f"{x['readings']:,}", "refused", "", "", ""])
            continue
        rows.append([f"{x['side_m']:.0f} m", f"{x['readings']:,}", _g(x["time_s"], "s"),
                     _g(x["modelled_s"], "s"), _g(x["peak_mb"], "MB"),
                     _g(x.get("modelled_mb"), "MB")])
    e = sc["exponents"]
    online = "; ".join(f"online update at {k.split('_')[2].removesuffix('m')} m, rule "
                       f"{k.split('_')[1]} (1 core): "
                       f"p50 {v['p50_ms']:.0f} / p95 {v['p95_ms']:.0f} ms"
                       for k, v in sc.items() if k.startswith("online_"))
    return (table(["site side", "readings", "time", "modelled time", "peak memory (traced)",
                   "modelled memory"], rows) +
            f"\n\nGrowth exponents: time ~ area^{e['time_vs_area']:.2f}, memory ~ "
            f"area^{e['memory_vs_area']:.2f}; time ~ readings^{e['time_vs_readings']:.2f}, "
            f"memory ~ readings^{e['memory_vs_readings']:.2f}. " + online + ".")


def _scaling_cell(r: Results, side: float, readings: int) -> dict:
    for x in r.json("bench.json")["scaling"]["cells"]:
        if x["side_m"] == side and x["readings"] == readings and "peak_mb" in x:
            return x
    raise ReportError(f"{r.root / 'bench.json'}: no scaling cell {side:g} m x {readings}")


@value("memory_model_vs_traced", "bench.json")
def _memory_model_vs_traced(r: Results) -> str:
    a, b = _scaling_cell(r, 80.0, 1000), _scaling_cell(r, 160.0, 1000)
    return (f"{a['modelled_mb']:.1f} / {b['modelled_mb']:.1f} MB modelled for "
            f"{a['peak_mb']:.1f} / {b['peak_mb']:.1f} MB traced at 80 / 160 m (1,000 readings, "
            f"`make bench`'s scaling table)")


@value("memory_model_exceeded", "bench.json")
def _memory_model_exceeded(r: Results) -> str:
    over = [x for x in r.json("bench.json")["scaling"]["cells"]
            if "peak_mb" in x and x["peak_mb"] > x.get("modelled_mb", math.inf)]
    if not over:
        return "every traced peak of the table is under its modelled memory"
    return "the traced peak exceeds the modelled memory at " + ", ".join(
        f"{x['side_m']:.0f} m with {x['readings']:,} readings ({x['peak_mb']:.0f} against "
        f"{x['modelled_mb']:.0f} MB)" for x in over)


# ---- DESIGN.md: defaults quoted in the text (agent.io.config) ----------------------------

def _default(section: str, key: str):
    from agent.io.config import config_from_dict

    return getattr(getattr(config_from_dict({}), section), key)


for _sec, _key, _unit in (("model", "window_s", " s"), ("model", "release_levels", "")):
    value(f"default:{_sec}.{_key}")(
        lambda r, s=_sec, k=_key, u=_unit: f"{_default(s, k):g}{u}")


# ---- RESULTS.md: the sensor's lag (issue 22; docs/results/lag/) ---------------------------

LAG_LABEL = {"ideal": "ideal / response 0", "ignored": "MOX 3/16 s / response 0",
             "modelled": "MOX 3/16 s / response 3/16 s"}


def _signed(x: float, digits: int = 2) -> str:
    return ("+" if float(x) >= 0 else "-") + num(abs(float(x)), digits)


@block("lag_offline", "lag/offline_summary.json")
def _lag_offline(r: Results) -> str:
    s = r.json("lag/offline_summary.json")
    rows = [[t, LAG_LABEL[c], d["trials"], f"{num(d['median_error_m'], 2)} m",
             f"{num(d['p90_error_m'])} m", f"{_signed(d['median_along_wind_m'])} m",
             pct(d["in95"]), f"{_signed(d['median_log_score_bits'])} bits",
             f"{_signed(d['worst_log_score_bits'])} bits", f"{num(d['median_area95_m2'], 0)} m^2"]
            for t in ("exact", "turbulent") for c in LAG_LABEL for d in [s[t][c]]]
    return table(["truth", "sensor / model", "trials", "median error", "p90 error",
                  "median along-wind", "truth in 95%", "median log score", "worst log score",
                  "median 95% area"], rows)


@block("lag_online", *(f"lag/online_{c}_*_trials.csv" for c in LAG_LABEL))
def _lag_online(r: Results) -> str:
    rows = []
    for c, label in LAG_LABEL.items():
        xs = [x for p in sorted(r.root.glob(f"lag/online_{c}_*_trials.csv"))
              for x in r.csv(str(p.relative_to(r.root)))]
        if not xs:
            raise ReportError(f"{r.root / 'lag'}: no online_{c}_*_trials.csv")
        seeds, n = sorted(int(x["seed"]) for x in xs), len(xs)
        rows.append([label, f"{seeds[0]}-{seeds[-1]} ({n})",
                     f"{sum(float(x['error_m']) < 5.0 for x in xs)}/{n}",
                     f"{sum(x['converged'] == 'True' for x in xs)}/{n}",
                     f"{sum(x['in95'] == 'True' for x in xs)}/{n}",
                     f"{num(statistics.median(float(x['error_m']) for x in xs), 2)} m",
                     f"{_signed(statistics.median(float(x['along_wind_m']) for x in xs))} m"])
    return table(["sensor / model", "seeds", "success (< 5 m)", "converged", "truth in 95%",
                  "median error", "median along-wind error"], rows)


# ---- RESULTS.md: pompy and issue 20 (online evaluate, offline calibration) ----------------

def _logs(d: dict) -> str:
    """Log score median / mean / worst, in bits."""
    return " / ".join(_signed(d[f"log_score_{k}"], 1) for k in ("median", "mean", "worst"))


def _cov3(d: dict, fmt=lambda x: num(x, 2)) -> str:
    return " / ".join(fmt(d[f"coverage{q}"]) for q in (50, 80, 95))


def _claims(r: Results, code: str, t: str) -> str:
    c = r.json(f"issue20_{code}_evaluate_{t}_claims.json")
    rep = r.root / f"issue20_{code}_evaluate_{t}_claims_replayed.json"
    out = c
    if rep.is_file():
        out = r.json(rep.name)
    s = f"{out['claimed']}/{out['missions']}"
    if out["claimed_undetected"]:
        s += f" ({out['claimed_undetected']} of them undetected)"
    if out is not c:
        s += f" (replayed with the final code; {c['claimed']}/{c['missions']} as flown)"
    return s


@block("issue20_online", *(f"issue20_{c}_evaluate_{t}{x}" for t in ("pompy", "filament")
                           for c in ("before", "after")
                           for x in (".json", "_trials.csv", "_claims.json")),
       "issue20_after_evaluate_pompy_claims_replayed.json")
def _issue20_online(r: Results) -> str:
    rows = []
    for t in ("pompy", "filament"):
        for code in ("before", "after"):
            d = _eval(r, f"issue20_{code}_evaluate_{t}.json")
            xs = _trials(r, f"issue20_{code}_evaluate_{t}_trials.csv")
            rows.append([f"{t}, {code}", f"{d['detected']}/{d['trials']}",
                         pct(d["success_rate"]), _fc(d), num(d["coverage95"], 2), _logs(d),
                         f"{sum(float(x['hits']) > 0 for x in xs)}/{len(xs)}",
                         _claims(r, code, t)])
    return table(["online, 10 missions", "detected", "success (< 5 m)", "false convergence",
                  "coverage95", "log score", "missions that met the plume (a reading over 4 "
                  "floors)", "missions whose map claims the true source (p >= 0.9)"], rows)


def _offline_row(d: dict) -> list[str]:
    return [f"{count(d['detected'], d['trials'])}/{d['trials']}",
            f"{num(d['median_error_m'])} m", _cov3(d, lambda x: pct(x).rstrip("%")) + "%",
            _logs(d)]


@block("issue20_offline", "issue20_before_calibration.json", "issue20_after_calibration.json")
def _issue20_offline(r: Results) -> str:
    rows = [[f"{t}, {code}", *_offline_row(r.json(f"issue20_{code}_calibration.json")[t])]
            for t in ("pompy", "intermittent") for code in ("before", "after")]
    return table(["offline lawnmower, 10 flights", "detected", "median error",
                  "coverage 50 / 80 / 95", "log score"], rows)


@block("pompy_before_online", "evaluate_pompy_before.json", "evaluate_pompy_infotaxis.json",
       "evaluate_filament_fresh.json")
def _pompy_before_online(r: Results) -> str:
    rows = []
    for label, name, rule in (("agent (info), pompy", "evaluate_pompy_before.json", "info"),
                              ("infotaxis, pompy", "evaluate_pompy_infotaxis.json",
                               "infotaxis"),
                              ("agent (info), filament", "evaluate_filament_fresh.json",
                               "info")):
        d = r.json(name)[rule]
        info = rule == "info"
        err = f"{num(d['median_error_m'])} m" + (" (the one)" if d["detected"] == 1 else "")
        rows.append([label, d["trials"], d["detected"] if info else "(always)",
                     pct(d["success_rate"]), _fc(d) if info else "-", _cov3(d), err, _logs(d)])
    return table(["online", "missions", "detected", "success (< 5 m)", "false convergences",
                  "coverage 50 / 80 / 95", "median error", "log score median / mean / worst"],
                 rows)


@block("pompy_before_offline", "calibration_pompy_before.json")
def _pompy_before_offline(r: Results) -> str:
    d = r.json("calibration_pompy_before.json")["pompy"]
    det, err, cov, logs = _offline_row(d)
    return table(["offline lawnmower", "flights", "detected", "success",
                  "coverage 50 / 80 / 95", "median 95% area", "median error", "p90 error",
                  "log score median / mean / worst"],
                 [["pompy, 1000-1015", d["trials"], det.split("/")[0], pct(d["success"]), cov,
                   f"{num(d['median_area95_m2'], 0)} m^2", err, f"{num(d['p90_error_m'])} m",
                   logs]])
