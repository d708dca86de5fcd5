"""agent/io/args.py: seed lists, choice lists, output checks and the progress bar."""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import pytest

from agent.io.args import UsageError, check_out_dir, check_out_file, choice_list, parse_seeds
from agent.io.args import progress as progress_iter


def test_parse_seeds() -> None:
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("5,1,9") == (5, 1, 9)
    assert parse_seeds("7") == (7,)
    for bad in ("0-x", "a,b", "3-1", "", "-2", "1,,2"):
        with pytest.raises(argparse.ArgumentTypeError, match="0-9"):
            parse_seeds(bad)


def test_choice_list() -> None:
    parse = choice_list(("map", "info"), "rules")
    assert parse("info,map") == ("info", "map")
    with pytest.raises(argparse.ArgumentTypeError, match="unknown rules foo; choose from map"):
        parse("map,foo")


def test_output_checks(tmp_path: Path) -> None:
    d = check_out_dir(tmp_path / "a" / "b")
    assert d.is_dir() and list(d.iterdir()) == []  # created, the write probe removed
    (tmp_path / "f").write_text("")
    with pytest.raises(UsageError, match="--out .*not a directory"):
        check_out_dir(tmp_path / "f")
    assert check_out_file(tmp_path / "x.PNG", "--plot", (".png",)) == tmp_path / "x.PNG"
    (tmp_path / "a.png").mkdir()
    with pytest.raises(UsageError, match="is a directory"):
        check_out_file(tmp_path / "a.png", "--plot", (".png",))


def test_progress_yields_everything_and_is_silent_off_a_terminal(monkeypatch) -> None:
    err = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", err)
    assert list(progress_iter(range(50), desc="x")) == list(range(50))
    assert err.getvalue() == ""

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert list(progress_iter(range(5), total=5, desc="trials")) == list(range(5))
    assert "trials:" in tty.getvalue() and "/5" in tty.getvalue()  # the bar was drawn


def _help(main, argv, capsys) -> str:
    import pytest

    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _description(text: str) -> str:
    """The paragraph between usage and the first option heading, on one line."""
    paras = text.split("\n\n")
    return " ".join(paras[1].split())


def test_help_texts_read_whole(capsys) -> None:
    """Every command's --help: a description in whole sentences (no doubled %%, no issue
    numbers), every option described, and where the option has a default, shown."""
    import re

    from agent.cli import main as agent_main
    from sim_harness.cli import _COMMANDS
    from sim_harness.cli import main as harness_main

    texts = {f"agent {c}": _help(agent_main, [c], capsys)
             for c in ("localize", "fly", "plan", "export", "calibrate-wind", "config")}
    texts |= {f"sim-harness {c}": _help(harness_main, [c], capsys)
              for c in _COMMANDS if c not in ("vehicle", "sitl", "bench", "experiments",
                                              "online")}
    for name, text in texts.items():
        d = _description(text)
        assert "%%" not in text, name
        assert d.endswith((".", ")", ":")), (name, d)  # not cut mid-sentence
        assert not re.search(r"\bissue \d+", text), name
    assert "50%/95%" in texts["agent export"]
    cal = texts["sim-harness reliability"]
    for opt in ("--out", "--workers", "--cell", "--cache", "--seeds"):
        line = cal.split(opt, 2)[-1].split("\n  -")[0]  # the option's own help block
        assert len(line.split()) > 3, (opt, line)
    ev = texts["sim-harness evaluate"]
    assert "(default: 0-9)" in ev and "(default: 2)" in ev and "(default: lockstep)" in ev


def test_old_command_name_runs_the_renamed_command_and_says_its_name(capsys) -> None:
    """`sim-harness calibration` (the credible regions' reliability, renamed so that
    "calibration" means the wind's tilt law only) still runs it, and says the new name on
    stderr; unknown commands list the current names only."""
    from sim_harness.cli import main as harness_main

    new = _help(harness_main, ["reliability"], capsys)
    with pytest.raises(SystemExit) as e:
        harness_main(["calibration", "--help"])
    assert e.value.code == 0
    got = capsys.readouterr()
    assert got.out == new and "usage: sim-harness reliability" in new
    assert "`calibration` is now `sim-harness reliability`" in got.err
    assert harness_main(["nope"]) == 2
    err = capsys.readouterr().err
    assert "reliability" in err and "calibration" not in err


def test_compile_notice_only_until_the_kernels_are_warmed(tmp_path, monkeypatch) -> None:
    """`agent fly` says it compiles the kernels only when it will (`make sitl` said "the
    first run after install compiles them" on every run): after a warm-up on the same
    kernel sources and versions the stamp matches; a stale stamp does not."""
    import numba

    from agent import localize

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert not localize.kernels_cached()
    localize.warm_up()
    assert localize.kernels_cached()
    path, sig = localize._warm_stamp()
    assert path.parent == tmp_path
    path.write_text(sig.replace(numba.__version__, "0.0"))  # another numba: recompiles
    assert not localize.kernels_cached()
