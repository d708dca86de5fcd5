"""`sim-harness report`: the docs' tables of figures are what the committed result files make.

The first test is the guard: a doc edited by hand, or a result file replaced without
regenerating the doc (`sim-harness report --write`), fails it, naming the stale blocks.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from sim_harness import report
from sim_harness.report import BLOCKS, DOCS, RESULTS_DIR, Results, check, render


def test_committed_docs_match_committed_data():
    stale = check(DOCS, Results(RESULTS_DIR))
    assert stale == {}, (f"docs differ from what docs/results makes of them: {stale}; run "
                         f"`sim-harness report --write` and commit")


def test_every_block_in_the_docs_is_registered_and_renders():
    used = report.used_blocks(DOCS)
    assert used, "no report markers in the docs"
    unknown = used - set(BLOCKS)
    assert not unknown
    for name in used:
        text = render(name, Results())
        assert text.strip()
        assert ("\n" not in text) == BLOCKS[name].inline


@pytest.fixture
def copies(tmp_path):
    """The committed docs and result files, copied (the tests edit them)."""
    res = tmp_path / "results"
    shutil.copytree(RESULTS_DIR, res)
    docs = []
    for d in DOCS:
        shutil.copy(d, tmp_path / d.name)
        docs.append(tmp_path / d.name)
    return docs, Results(res)


def test_a_figure_edited_by_hand_is_named_and_rewritten(copies):
    docs, res = copies
    results_md = docs[0]
    text = results_md.read_text()
    body = report.MARKER.search(text, text.index("<!-- report:evaluate_merged -->"))["body"]
    assert "| 98% |" in body  # turbulent's success rate in the merged run: 0.98
    results_md.write_text(text.replace(body, body.replace("| 98% |", "| 99% |", 1), 1))
    assert check(docs, res) == {str(results_md): ["evaluate_merged"]}
    assert check(docs, res, write=True) == {str(results_md): ["evaluate_merged"]}
    assert results_md.read_text() == text
    assert check(docs, res) == {}


def test_changed_data_makes_the_blocks_that_read_it_stale(copies):
    """One held-out filament flight fewer inside its 50% region: the inline count of the
    smooth truths' flights inside it drops by one, and the tables reading that file go
    stale; nothing else does."""
    docs, res = copies
    before = int(render("value:smooth_in50", res))
    p = res.root / "calibration_regimes_heldout.json"
    d = json.loads(p.read_text())
    d["filament"]["coverage50"] -= 0.1
    p.write_text(json.dumps(d))
    assert int(render("value:smooth_in50", res)) == before - 1
    stale = check(docs, res)
    names = {n for v in stale.values() for n in v}
    readers = {b.name for b in BLOCKS.values()
               if "calibration_regimes_heldout.json" in b.reads}
    assert {"calibration_regimes", "value:smooth_in50"} <= names <= readers


def test_the_misses_are_read_from_the_trials(copies):
    """The merged filament run's misses: every trial with an error >= 5 m or no detection
    (seeds 1 and 21 in the committed file); a third one added to the CSV is named too."""
    _, res = copies
    text = render("value:evaluate_merged_misses", res)
    assert "seed 1 ended \"no leak detected\"" in text and "seed 21" in text
    p = res.root / "evaluate_filament_merged_trials.csv"
    lines = p.read_text().splitlines()
    head = lines[0].split(",")
    row = dict(zip(head, lines[1].split(","), strict=True))
    row.update(seed="77", error_m="7.043", detected="True", converged="True")
    p.write_text("\n".join([*lines, ",".join(row[h] for h in head)]) + "\n")
    assert "seed 77 converged 7.04 m off" in render("value:evaluate_merged_misses", res)


def test_cli_check_exits_1_naming_the_stale_block(copies, capsys):
    docs, res = copies
    text = docs[1].read_text() + "\n<!-- report:value:smooth_in50 -->1<!-- /report -->\n"
    docs[1].write_text(text)
    args = ["--docs", *map(str, docs), "--results", str(res.root)]
    assert report.main(["--check", *args]) == 1
    assert "value:smooth_in50" in capsys.readouterr().out
    assert report.main(["--write", *args]) == 0
    assert report.main(args) == 0


def test_unknown_block_or_missing_result_file_is_bad_input(tmp_path, capsys):
    doc = tmp_path / "doc.md"
    doc.write_text("x <!-- report:no_such_block -->1<!-- /report -->\n")
    assert report.main(["--docs", str(doc)]) == 2
    err = capsys.readouterr().err
    assert "no_such_block" in err and "register it" in err
    doc.write_text("<!-- report:evaluate_merged -->\n<!-- /report -->\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert report.main(["--docs", str(doc), "--results", str(empty)]) == 2
    assert "evaluate_turbulent_merged.json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        report.main(["--docs", str(tmp_path / "missing.md")])
    assert e.value.code == 2


def test_md_table_reads_the_summary_under_its_heading(tmp_path):
    (tmp_path / "s.md").write_text("# A\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n## B\n\n"
                                   "| a | b |\n|---|---|\n| 3 | 4 |\n| 5 | 6 |\n")
    r = Results(tmp_path)
    assert r.md_table("s.md", "B") == [{"a": "3", "b": "4"}, {"a": "5", "b": "6"}]
    assert r.md_table("s.md", "A") == [{"a": "1", "b": "2"}]
    with pytest.raises(report.ReportError, match="no heading"):
        r.md_table("s.md", "C")


def test_pct_and_num_round_half_up():
    assert report.pct(0.985) == "99%" and report.pct(0.5) == "50%"
    assert report.num(50.5, 0) == "51" and report.num(0.25) == "0.3"


def test_bench_records_machine_and_load(tmp_path):
    """The bench's JSON carries the machine (cores, CPU model, memory) and the load before
    and after with the note; its printed text is saved beside it."""
    import os

    import sim_harness.bench as bench

    out = tmp_path / "b" / "bench.json"
    assert bench.main(["--quick", "--out", str(out), "--note", "shared machine"],
                      measure_scaling=lambda *a, **k: {"cells": [], "exponents": {}},
                      show_scaling=lambda sc: print("scaling table here")) == 0
    d = json.loads(out.read_text())
    assert d["host"]["cores"] == os.cpu_count()
    assert d["host"]["cpu_model"]
    if Path("/proc/meminfo").exists():
        assert d["host"]["memory_total_mb"] > 0
    if hasattr(os, "getloadavg"):
        assert len(d["run"]["load_before"]) == 3 and len(d["run"]["load_after"]) == 3
    assert d["run"]["note"] == "shared machine"
    txt = out.with_suffix(".txt").read_text()
    assert "scaling table here" in txt and "shared machine" in txt and "load before" in txt


def test_the_design_docs_recipe_for_a_new_block_works(tmp_path):
    """DESIGN.md's example of adding a block, run as written against a result file of its
    shape: it registers, renders, and --write puts its table between the markers."""
    import functools
    import re

    text = (Path(report.ROOT) / "docs" / "DESIGN.md").read_text()
    code = re.search(r"```python\n(@block\(\"my_table\".*?)```", text, re.S)[1]
    blocks = dict(BLOCKS)  # the recipe's blocks go into a registry of this test's own
    names = vars(report).copy()  # the module's names: block, value, table, num, pct
    names.update(block=functools.partial(report.block, into=blocks),
                 value=functools.partial(report.value, into=blocks))
    exec(code, names)
    (tmp_path / "my_result.json").write_text(json.dumps({"rows": [
        {"lag_s": 0.5, "median_error_m": 1.24, "success": 0.9},
        {"lag_s": 2, "median_error_m": 3.06, "success": 0.75}]}))
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- report:my_table -->\n<!-- /report -->\nworst "
                   "<!-- report:value:my_worst -->?<!-- /report -->\n")
    res = Results(tmp_path)
    assert check([doc], res, write=True, blocks=blocks) == {
        str(doc): ["my_table", "value:my_worst"]}
    out = doc.read_text()
    assert "| 0.5 s | 1.2 m | 90% |" in out and "| 2 s | 3.1 m | 75% |" in out
    assert "worst <!-- report:value:my_worst -->3.1 m<!-- /report -->" in out
    assert check([doc], res, blocks=blocks) == {}
    assert "my_table" not in BLOCKS


#: Tables in the docs that hold no measured figures (layout, the cost model's terms, the
#: commands and files of a set of runs).
NOT_FIGURES = ("| module | one job |", "| part | memory | time |",
               "| run | command | result files |")


def loose_tables(text: str) -> list[str]:
    """Tables of `text` neither inside a block's markers nor under a paragraph that says
    'historical figures': their first lines."""
    import re

    lines, loose, inside = text.split("\n"), [], False
    for i, s in enumerate(lines):
        if re.fullmatch(r"<!-- report:[\w.:-]+ -->", s):
            inside = True
        elif s.startswith("<!-- /report -->"):
            inside = False
        if (not s.startswith("|") or inside or (i and lines[i - 1].startswith("|"))
                or s.startswith(NOT_FIGURES)):
            continue
        j, para = i - 1, []
        while j >= 0 and not lines[j].strip():
            j -= 1
        while j >= 0 and lines[j].strip():
            para.append(lines[j])
            j -= 1
        if "historical figures" not in " ".join(para).lower():
            loose.append(f"{i + 1}: {s[:60]}")
    return loose


def test_loose_tables_finds_an_unmarked_table():
    t = "| a | b |\n|---|---|\n| 1 | 2 |\n"
    assert loose_tables("Intro.\n\n" + t) == ["3: | a | b |"]
    assert loose_tables("*Historical figures (commit abc).*\n\n" + t) == []
    assert loose_tables("<!-- report:x -->\n" + t + "<!-- /report -->\n") == []
    assert loose_tables("| module | one job |\n|---|---|\n") == []


def test_every_table_of_figures_is_generated_or_marked_historical():
    """A table in RESULTS.md / DESIGN.md is a report block, or the paragraph right above it
    says 'historical figures' (its data was never committed: commit and command given)."""
    loose = [f"{d.name}:{x}" for d in DOCS for x in loose_tables(d.read_text())]
    assert not loose, ("tables of figures neither generated (sim_harness/report.py, "
                       "docs/DESIGN.md 'Figures in the docs') nor marked '*Historical "
                       f"figures ...*' with their commit: {loose}")
