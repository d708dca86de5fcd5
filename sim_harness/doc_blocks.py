"""The docs' generated blocks: the markers (`MARKER`), the result files they read
(`Results`), the registry (`BLOCKS`, `@block`, `@value`), the formatting every block
shares (`pct`, `num`, `table`) and the rendering and checking of a doc's blocks
(`render`, `refresh`, `check`). The command is `sim_harness.report`."""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Callable, Mapping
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
                              f"reads it (sim_harness/figures_*.py)")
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


def block(name: str, *reads: str, inline: bool = False,
          into: dict[str, Block] = BLOCKS) -> Callable:
    """Register `fn(results) -> markdown` as the table block `name` in `into` (the docs'
    registry unless given); `reads`: the result files it reads (for `--list`)."""
    def deco(fn):
        if name in into:
            raise ValueError(f"report block {name!r} registered twice")
        into[name] = Block(name, fn, reads, inline=inline)
        return fn
    return deco


def value(name: str, *reads: str, into: dict[str, Block] = BLOCKS) -> Callable:
    """Register `fn(results) -> str` as the inline figure `value:name` (one line)."""
    return block(f"value:{name}", *reads, inline=True, into=into)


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

def render(name: str, results: Results, blocks: Mapping[str, Block] = BLOCKS) -> str:
    """The text between a block's markers: a table on its own lines, or an inline value
    (`blocks`: the registry, the docs' unless given)."""
    b = blocks.get(name)
    if b is None:
        raise ReportError(f"unknown report block {name!r}; register it in "
                          "a sim_harness/figures_*.py module (`@block` / `@value`) or remove its "
                          "markers")
    text = b.make(results).strip()
    if b.inline:
        if "\n" in text:
            raise ReportError(f"inline report value {name!r} made more than one line")
        return text
    return f"\n{text}\n"


def refresh(text: str, results: Results,
            blocks: Mapping[str, Block] = BLOCKS) -> tuple[str, list[str]]:
    """The doc's text with every block rewritten, and the names of those that changed."""
    stale: list[str] = []

    def sub(m: re.Match) -> str:
        new = render(m["name"], results, blocks)
        if new != m["body"]:
            stale.append(m["name"])
        return f"<!-- report:{m['name']} -->{new}<!-- /report -->"

    return MARKER.sub(sub, text), stale


def check(docs=DOCS, results: Results | None = None, write: bool = False,
          blocks: Mapping[str, Block] = BLOCKS) -> dict[str, list[str]]:
    """{doc path: stale block names} over `docs` (rewritten in place if `write`)."""
    results = results or Results()
    out = {}
    for d in docs:
        d = Path(d)
        text = d.read_text()
        new, stale = refresh(text, results, blocks)
        if stale:
            out[str(d)] = stale
            if write:
                d.write_text(new)
    return out


def used_blocks(docs=DOCS) -> set[str]:
    return {m["name"] for d in docs for m in MARKER.finditer(Path(d).read_text())}


