"""Every everyday mistake at the command line: exit 2, one line on stderr naming what is
wrong and the fix, no traceback, and checked before the long work (a mistaken output path
must not cost the computation). One test per case; a few run as real subprocesses to see
exactly what a user sees."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import agent.localize
from agent.cli import main
from agent.io.config import config_from_dict
from agent.io.flightlog import FlightLog

REPO = Path(__file__).resolve().parents[1]
CONFIG = {"site": {"origin": {"lat": 47.3977, "lon": 8.5456}, "east_m": [0, 40],
                   "north_m": [0, 40]},
          "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
          "flight": {"start_waypoints": [[5.0, 5.0], [35.0, 5.0]]}}
HEADER = "t_s,east_m,north_m,gas,wind_east_mps,wind_north_mps"


@pytest.fixture
def site(tmp_path) -> Path:
    p = tmp_path / "site.yaml"
    p.write_text(yaml.safe_dump(CONFIG))
    return p


@pytest.fixture
def csv_file(tmp_path) -> Path:
    p = tmp_path / "flight.csv"
    rows = [f"{t},{10 + t % 3},{12.0},{420 + t},1.0,0.5" for t in range(20)]
    p.write_text("\n".join([HEADER, *rows]) + "\n")
    return p


@pytest.fixture
def flight_log(tmp_path) -> Path:
    """A short agent flight log: config, one wind window, a hover of readings."""
    p = tmp_path / "run" / "flight.jsonl"
    p.parent.mkdir()
    log = FlightLog(p, fsync=False)
    log.append("config", None, config=config_from_dict(CONFIG).to_dict())
    log.append("wind", 10.0, t_start_s=0.0, t_end_s=10.0, east_mps=1.5, north_mps=0.0)
    for t in range(10):
        log.append("reading", float(t), east_m=20.0, north_m=20.0, alt_m=4.0,
                   gas=420.0 + 5 * t, wind_east_mps=1.5, wind_north_mps=0.0)
    log.close()
    return p


@pytest.fixture
def no_compute(monkeypatch):
    """Fail the test if the localization starts (the mistake must be caught before)."""
    def boom(*a, **k):
        raise AssertionError("the computation started before the input was checked")

    monkeypatch.setattr(agent.localize, "localize", boom)


def _fails(argv: list[str], capsys, *words: str) -> str:
    """Run `agent ARGV` in process: exit 2, exactly one line on stderr holding `words`,
    nothing on stdout."""
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    out, err = capsys.readouterr()
    assert rc == 2, (rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert out == ""
    return err


# --- localize -----------------------------------------------------------------------------


def test_localize_out_under_a_file_before_computing(site, csv_file, tmp_path, capsys,
                                                    no_compute) -> None:
    blocker = tmp_path / "results"
    blocker.write_text("not a directory")
    _fails(["localize", "--config", str(site), "--measurements", str(csv_file), "--out",
            str(blocker / "sub")], capsys, "--out", "cannot create")


def test_localize_out_is_a_file(site, csv_file, tmp_path, capsys, no_compute) -> None:
    f = tmp_path / "out.txt"
    f.write_text("")
    _fails(["localize", "--config", str(site), "--measurements", str(csv_file), "--out",
            str(f)], capsys, "--out", "not a directory")


def test_localize_csv_without_config(csv_file, tmp_path, capsys, no_compute) -> None:
    _fails(["localize", "--measurements", str(csv_file), "--out", str(tmp_path / "o")],
           capsys, "--config is required")


def test_localize_missing_measurements(site, tmp_path, capsys, no_compute) -> None:
    _fails(["localize", "--config", str(site), "--measurements", str(tmp_path / "nope.csv"),
            "--out", str(tmp_path / "o")], capsys, "--measurements", "file not found")


def test_localize_garbage_jsonl(site, tmp_path, capsys, no_compute) -> None:
    g = tmp_path / "x.jsonl"
    g.write_bytes(b"\x00\x01garbage\nnot json\n")
    _fails(["localize", "--measurements", str(g), "--out", str(tmp_path / "o")], capsys,
           "not an agent flight log")


@pytest.mark.parametrize("sep,name", [(";", "semicolons"), ("\t", "tabs")])
def test_localize_semicolon_or_tab_csv_names_the_separator(site, tmp_path, capsys, sep,
                                                           name) -> None:
    p = tmp_path / "semi.csv"
    p.write_text(HEADER.replace(",", sep) + "\n" + sep.join(["0", "1", "1", "420", "1", "0"])
                 + "\n")
    err = _fails(["localize", "--config", str(site), "--measurements", str(p), "--out",
                  str(tmp_path / "o")], capsys, name, "comma")
    assert "missing" not in err  # not the misleading 'column t_s missing'


def test_localize_too_many_skipped_rows_names_a_fix_a_user_can_do(site, tmp_path,
                                                                  capsys) -> None:
    p = tmp_path / "nan.csv"
    p.write_text(HEADER + "\n" + "".join(f"{t},10,10,nan,1,0\n" for t in range(10)))
    err = _fails(["localize", "--config", str(site), "--measurements", str(p), "--out",
                  str(tmp_path / "o")], capsys, "skipped", "delete those rows")
    assert "max_skip_fraction" not in err


# --- config ---------------------------------------------------------------------------------


def test_empty_config_file(csv_file, tmp_path, capsys, no_compute) -> None:
    empty = tmp_path / "site.yaml"
    empty.write_text("")
    _fails(["localize", "--config", str(empty), "--measurements", str(csv_file), "--out",
            str(tmp_path / "o")], capsys, "empty", "agent config >")


def test_config_with_a_yaml_syntax_error(csv_file, tmp_path, capsys) -> None:
    bad = tmp_path / "site.yaml"
    bad.write_text("site:\n  east_m: [0, 40\n  north_m: [0, 40]\n")
    _fails(["plan", "--config", str(bad)], capsys, "not valid YAML", "line")


def test_config_with_a_typo_key(tmp_path, capsys) -> None:
    bad = tmp_path / "site.yaml"
    bad.write_text(yaml.safe_dump({**CONFIG, "flight": {"altitud_m": 5}}))
    _fails(["plan", "--config", str(bad)], capsys, "altitud_m", "allowed")


# --- plan -----------------------------------------------------------------------------------


def test_plan_plot_unknown_suffix(site, tmp_path, capsys) -> None:
    _fails(["plan", "--config", str(site), "--plot", str(tmp_path / "plan.xyz")], capsys,
           "--plot", ".xyz", ".png")


def test_plan_plot_into_a_missing_directory(site, tmp_path, capsys) -> None:
    _fails(["plan", "--config", str(site), "--plot", str(tmp_path / "no" / "plan.png")],
           capsys, "--plot", "does not exist")


def test_plan_qgc_wrong_suffix(site, tmp_path, capsys) -> None:
    _fails(["plan", "--config", str(site), "--qgc", str(tmp_path / "mission.json")], capsys,
           "--qgc", ".plan")


def test_plan_log_missing(site, tmp_path, capsys) -> None:
    _fails(["plan", "--config", str(site), "--log", str(tmp_path / "flight.jsonl")], capsys,
           "--log", "file not found")


def test_plan_log_is_a_csv(site, csv_file, capsys) -> None:
    _fails(["plan", "--config", str(site), "--log", str(csv_file)], capsys,
           "not an agent flight log")


def test_plan_without_config_or_log(capsys) -> None:
    _fails(["plan"], capsys, "--config", "--log")


def test_plan_log_uses_the_config_it_recorded(flight_log, capsys) -> None:
    assert main(["plan", "--log", str(flight_log)]) == 0
    out = capsys.readouterr().out
    assert "site east (0.0, 40.0) north (0.0, 40.0)" in out  # the logged site, not defaults
    assert "next waypoint (info)" in out and "from 10 readings" in out


# --- calibrate-wind -------------------------------------------------------------------------

HOVER_HEADER = "roll_rad,pitch_rad,yaw_rad,wind_east_mps,wind_north_mps"


def test_calibrate_wind_empty_file(tmp_path, capsys) -> None:
    p = tmp_path / "h.csv"
    p.write_text("")
    _fails(["calibrate-wind", "--hovers", str(p)], capsys, "empty", "roll_rad")


def test_calibrate_wind_header_only(tmp_path, capsys) -> None:
    p = tmp_path / "h.csv"
    p.write_text(HOVER_HEADER + "\n")
    _fails(["calibrate-wind", "--hovers", str(p)], capsys, "no data rows")


def test_calibrate_wind_semicolons(tmp_path, capsys) -> None:
    p = tmp_path / "h.csv"
    p.write_text(HOVER_HEADER.replace(",", ";") + "\n0;0;0;0;0\n")
    _fails(["calibrate-wind", "--hovers", str(p)], capsys, "semicolons")


def test_calibrate_wind_accepts_a_utf8_bom_like_localize(tmp_path, capsys) -> None:
    from agent.science.wind import WindCalibration, attitude_for_wind

    cal = WindCalibration(k=15.3, p=0.73)
    rows = []
    for sp, d in [(0.0, 0.0), (0.0, 1.0), (1.5, 0.3), (3.0, 1.2), (4.5, 2.5), (6.0, 4.0)]:
        we, wn = sp * np.cos(d), sp * np.sin(d)
        roll, pitch = attitude_for_wind(we, wn, 0.4, cal)
        rows.append(f"{roll},{pitch},0.4,{we},{wn}")
    text = HOVER_HEADER + "\n" + "\n".join(rows) + "\n"
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    plain.write_text(text, encoding="utf-8")
    bom.write_text(text, encoding="utf-8-sig")
    assert main(["calibrate-wind", "--hovers", str(plain)]) == 0
    want = capsys.readouterr().out
    assert main(["calibrate-wind", "--hovers", str(bom)]) == 0
    assert capsys.readouterr().out == want and "k: 15.3" in want


# --- fly (argument checks only: nothing connects) -------------------------------------------


def test_fly_empty_url(site, capsys) -> None:
    _fails(["fly", "--config", str(site), "--url", ""], capsys, "--url", "empty")


def test_fly_malformed_url(site, capsys) -> None:
    _fails(["fly", "--config", str(site), "--url", "127.0.0.1:14540"], capsys, "--url",
           "udpin://")


# --- the program itself ---------------------------------------------------------------------


def test_unknown_option_is_one_line(capsys) -> None:
    _fails(["plan", "--confg", "site.yaml"], capsys, "unrecognized", "--confg", "--help")


def test_unknown_command_is_one_line(capsys) -> None:
    _fails(["lokalize"], capsys, "invalid choice")


def test_version_and_help(capsys) -> None:
    from agent.io.args import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and version() in capsys.readouterr().out
    import argparse

    from agent.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert set(sub.choices) == {"localize", "fly", "preflight", "replay", "plan", "export",
                                "calibrate-wind", "config"}
    for cmd, parser in sub.choices.items():
        for action in parser._actions:  # every option and argument explained
            assert action.help, (cmd, action.option_strings or action.dest)
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert exc.value.code == 0 and f"usage: agent {cmd}" in text
        assert "issue" not in text.lower()


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=REPO)


def test_subprocess_sees_one_line_and_exit_2(site, tmp_path) -> None:
    blocker = tmp_path / "f"
    blocker.write_text("")
    r = _run("agent.cli", "localize", "--config", str(site), "--measurements",
             str(tmp_path / "none.csv"), "--out", str(blocker / "x"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = _run("agent.cli", "--version")
    assert r.returncode == 0 and r.stdout.startswith("agent ")


# --- sim-harness ----------------------------------------------------------------------------


def _harness_fails(argv: list[str], capsys, *words: str) -> str:
    from sim_harness.cli import main as harness

    try:
        rc = harness(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    assert rc == 2, (rc, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    return err


def test_sim_harness_help_and_version_exit_0(capsys) -> None:
    from agent.io.args import version
    from sim_harness.cli import main as harness

    assert harness(["--help"]) == 0
    out = capsys.readouterr().out
    assert "sim-harness CMD" in out and "evaluate" in out
    assert harness(["--version"]) == 0 and version() in capsys.readouterr().out


def test_sim_harness_unknown_command(capsys) -> None:
    _harness_fails(["evalute"], capsys, "unknown command", "evaluate")


@pytest.mark.parametrize("argv,words", [
    (["experiments", "offline", "--seeds", "0-x"], ("--seeds", "0-x", "0-9")),
    (["experiments", "offline", "--methods", "ogs,foo"], ("--methods", "foo")),
    (["experiments", "offline", "--experiments", "2"], ("--experiments", "1, 3, 4, 5")),
    (["online", "--seeds", "a,b"], ("--seeds",)),
    (["online", "--winds", "gale"], ("--winds", "gale")),
    (["tune", "--methods", "foo"], ("--methods", "foo")),
])
def test_sim_harness_bad_lists(argv, words, capsys) -> None:
    _harness_fails(argv, capsys, *words)


@pytest.mark.parametrize("cmd,module", [(["experiments", "offline"], "experiments"),
                                        (["online"], "exp_online"), (["tune"], "exp_tuning")])
def test_sim_harness_out_checked_before_the_trials(cmd, module, tmp_path, capsys,
                                                   monkeypatch) -> None:
    import importlib

    mod = importlib.import_module(f"sim_harness.{module}")
    monkeypatch.setattr(mod, "run", lambda *a, **k: pytest.fail("trials started"))
    blocker = tmp_path / "f"
    blocker.write_text("")
    _harness_fails([*cmd, "--out", str(blocker / "x")], capsys, "--out", "cannot create")


@pytest.fixture
def no_sitl(monkeypatch):
    import sim_harness.sitl as sitl

    calls: list[dict] = []

    def fake(*a, **k):
        calls.append(k)
        raise SystemExit(99)  # stop before any process would start

    monkeypatch.setattr(sitl, "run_sitl", fake)
    return calls


def test_sitl_missing_config(tmp_path, capsys, no_sitl) -> None:
    _harness_fails(["sitl", "--config", str(tmp_path / "site_defualt.yaml")], capsys,
                   "--config", "file not found")
    assert not no_sitl


def test_sitl_missing_scenario(tmp_path, capsys, no_sitl) -> None:
    _harness_fails(["sitl", "--scenario", str(tmp_path / "none.yaml"),
                    "--config", str(REPO / "configs/site_default.yaml")], capsys,
                   "--scenario", "file not found")
    assert not no_sitl


def test_sitl_config_with_a_typo_key(tmp_path, capsys, no_sitl) -> None:
    bad = tmp_path / "site.yaml"
    bad.write_text(yaml.safe_dump({**CONFIG, "fligth": {}}))
    _harness_fails(["sitl", "--scenario", str(REPO / "configs/scenario_default.yaml"),
                    "--config", str(bad)], capsys, "fligth", "allowed")
    assert not no_sitl


def test_sitl_scenario_with_a_typo_key(tmp_path, capsys, no_sitl) -> None:
    bad = tmp_path / "sc.yaml"
    bad.write_text("sorce: {east_m: 1}\n")
    _harness_fails(["sitl", "--scenario", str(bad), "--config",
                    str(REPO / "configs/site_default.yaml")], capsys, "--scenario", "sorce")
    assert not no_sitl


def test_sitl_seed_moves_the_leak(no_sitl) -> None:
    from agent.io.config import load_config
    from sim_harness.cli import main as harness
    from sim_harness.scenario import load_scenario
    from sim_harness.sitl import with_seeded_source

    args = ["sitl", "--scenario", str(REPO / "configs/scenario_default.yaml"), "--config",
            str(REPO / "configs/site_default.yaml")]
    for extra, seeded in (([], False), (["--seed", "3"], True),
                          (["--seed", "3", "--keep-source"], False)):
        with pytest.raises(SystemExit):
            harness(args + extra)
        assert no_sitl.pop()["seeded_source"] is seeded
    cfg = load_config(REPO / "configs/site_default.yaml")
    sc = load_scenario(REPO / "configs/scenario_default.yaml")
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    spots = {(s.source.east_m, s.source.north_m) for s in (
        with_seeded_source(sc.replace(seed=k), cfg.east_range, cfg.north_range)
        for k in range(20))}
    assert len(spots) == 20  # a different spot per seed
    for e, n in spots:
        assert e0 + 10 <= e <= e1 - 10 and n0 + 10 <= n <= n1 - 10
    again = with_seeded_source(sc.replace(seed=3), cfg.east_range, cfg.north_range)
    assert again == with_seeded_source(sc.replace(seed=3), cfg.east_range, cfg.north_range)


@pytest.mark.parametrize("cmd", [["sitl"], ["vehicle"], ["bench"], ["experiments"],
                                 ["experiments", "offline"], ["online"], ["tune"], ["report"]])
def test_sim_harness_help_texts(cmd, monkeypatch, capsys) -> None:
    """Program names as typed, every option explained, no internal issue numbers."""
    from agent.io.args import ArgParser
    from sim_harness.cli import main as harness

    seen: list[ArgParser] = []

    def capture(self, args=None, namespace=None):
        seen.append(self)
        raise SystemExit(0)

    monkeypatch.setattr(ArgParser, "parse_args", capture)
    with pytest.raises(SystemExit):
        harness([*cmd, "--help"])
    (parser,) = seen
    assert parser.prog.startswith("sim-harness ")
    import argparse

    parsers = [parser]
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            parsers += list(a.choices.values())
    for p in parsers:
        for action in p._actions:
            if not isinstance(action, argparse._SubParsersAction):  # its choices have helps
                assert action.help, (p.prog, action.option_strings or action.dest)
        text = p.format_help()
        assert "issue" not in text.lower() and "sim_harness." not in text, text


def test_readings_in_the_fence_margin_are_accepted_beyond_it_refused(tmp_path,
                                                                     capsys) -> None:
    """The agent may read in the fence margin (site [0, 40] + 10 m); its exported CSV must
    read back, while a point beyond the fence is still a clear error."""
    from agent.io.geo import Origin
    from agent.io.measurements import InputError, read_measurements_csv

    p = tmp_path / "margin.csv"
    p.write_text(HEADER + "\n0,45.0,-6.0,420,1,0\n1,20,20,430,1,0\n")
    o = Origin(47.3977, 8.5456)
    meas, _ = read_measurements_csv(p, o, (0, 40), (0, 40), margin_m=10.0)
    assert meas.east_m[0] == 45.0 and meas.north_m[0] == -6.0
    with pytest.raises(InputError, match="outside the site"):
        read_measurements_csv(p, o, (0, 40), (0, 40))
    p.write_text(HEADER + "\n0,52.0,0,420,1,0\n")
    # the message names the bounds it really accepts (it said [0, 40] and took -6)
    with pytest.raises(InputError, match=r"outside the site: east must lie in \[-11, 51\] m "
                       r"\(the site's \[0, 40\] m \+ 10 m fence margin \+ 1 m\)"):
        read_measurements_csv(p, o, (0, 40), (0, 40), margin_m=10.0)


def test_bench_out_checked_before_measuring(tmp_path, capsys, monkeypatch) -> None:
    import sim_harness.bench as bench

    monkeypatch.setattr(bench, "measure", lambda: pytest.fail("measuring started"))
    blocker = tmp_path / "f"
    blocker.write_text("")
    _harness_fails(["bench", "--out", str(blocker / "bench.json")], capsys, "--out")
    _harness_fails(["bench", "--out", str(tmp_path / "bench.txt")], capsys, ".json")


def test_sitl_and_evaluate_refuse_a_site_over_the_budget(tmp_path, capsys, no_sitl) -> None:
    """A config that loads but whose estimate would not fit (model.memory_budget_mb) is
    refused by the harness commands before any process or trial starts, naming the fix."""
    site = tmp_path / "site.yaml"
    site.write_text("site: {east_m: [0, 400], north_m: [0, 400]}\n"
                    "model: {cell_m: 0.5, candidate_spacing_m: 20.0, memory_budget_mb: 50}\n")
    _harness_fails(["sitl", "--config", str(site)], capsys, "model.cell_m: 0.5 m",
                   "use model.cell_m: ")
    assert not no_sitl
    _harness_fails(["evaluate", "--config", str(site), "--seeds", "0", "--out",
                    str(tmp_path / "eval")], capsys, "--config", "model.cell_m: 0.5 m")
    assert not (tmp_path / "eval").exists()
