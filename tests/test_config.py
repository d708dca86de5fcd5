"""Tests for agent.io.config: defaults, every kind of error (naming key path, bad value and what
is allowed), the safety cross-checks, file handling, YAML round trip, `describe()`, the
user-facing keys `agent config` writes, retired keys and the cost check at the edge."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
import yaml

from agent.io.config import (
    Config,
    ConfigError,
    config_from_dict,
    fence_box,
    load_config,
)
from agent.io.config_doc import describe
from agent.io.config_retired import RETIRED, split_retired


def _leaf_keys(cls=Config, prefix: str = "") -> list[tuple[str, dataclasses.Field]]:
    """Every leaf key of the schema, walked from the dataclass fields."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out.extend(_leaf_keys(typ, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", f))
    return out


def _error(data) -> str:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    return str(info.value)


# --- defaults -----------------------------------------------------------------------------


def test_defaults_load_and_match_the_schema() -> None:
    for cfg in (config_from_dict({}), config_from_dict(None)):
        assert cfg == Config()
        for key, f in _leaf_keys():
            node = cfg
            for part in key.split("."):
                node = getattr(node, part)
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            assert node == default, key


def test_defaults_are_consistent_with_the_safety_checks() -> None:
    cfg = config_from_dict({})
    fe, fn = fence_box(cfg)
    for e, n in cfg.flight.start_waypoints:
        assert fe[0] <= e <= fe[1] and fn[0] <= n <= fn[1]
    assert cfg.fence.min_alt_m <= cfg.flight.altitude_m <= cfg.fence.max_alt_m


def test_list_defaults_are_not_shared_between_instances() -> None:
    a = Config()
    a.flight.start_waypoints[0][0] = 999.0
    a.site.east_m[1] = 5.0
    b = Config()
    assert b.flight.start_waypoints[0][0] == 20.0
    assert b.site.east_m == [0.0, 80.0]


def test_partial_sections_keep_other_defaults() -> None:
    cfg = config_from_dict({"flight": {"hover_s": 7}, "site": {"origin": {"lat": 10}}})
    assert cfg.flight.hover_s == 7.0 and isinstance(cfg.flight.hover_s, float)
    assert cfg.flight.speed_mps == Config().flight.speed_mps
    assert cfg.site.origin.lat == 10.0 and cfg.site.origin.lon == Config().site.origin.lon


def test_whole_number_float_accepted_for_int_field() -> None:
    cfg = config_from_dict({"flight": {"max_iterations": 12.0}})
    assert cfg.flight.max_iterations == 12 and isinstance(cfg.flight.max_iterations, int)


# --- errors: key path, bad value, what is allowed ------------------------------------------

# (data, key path, bad value as shown, what is allowed)
ERROR_CASES = [
    pytest.param({"sitee": {}}, "top level", "'sitee'", "site, sensor, model", id="unknown-top"),
    pytest.param({"flight": {"hover": 5}}, "flight", "'hover'", "hover_s", id="unknown-nested"),
    pytest.param({"site": {"origin": {"latt": 1}}}, "site.origin", "'latt'", "lat, lon",
                 id="unknown-deep"),
    pytest.param({"flight": {"hover_s": "ten"}}, "flight.hover_s", "'ten'",
                 "expected a finite number", id="type-float-text"),
    pytest.param({"flight": {"hover_s": True}}, "flight.hover_s", "True",
                 "expected a finite number", id="type-float-bool"),
    pytest.param({"flight": {"hover_s": float("nan")}}, "flight.hover_s", "nan",
                 "expected a finite number", id="type-float-nan"),
    pytest.param({"flight": {"max_iterations": 2.5}}, "flight.max_iterations", "2.5",
                 "whole number", id="type-int-fraction"),
    pytest.param({"flight": {"max_iterations": float("inf")}}, "flight.max_iterations", "inf",
                 "whole number", id="type-int-inf"),
    pytest.param({"flight": {"takeoff": "yes"}}, "flight.takeoff", "'yes'", "true or false",
                 id="type-bool"),
    pytest.param({"sensor": {"name": 5}}, "sensor.name", "5", "expected text", id="type-str"),
    pytest.param({"flight": {"start_waypoints": 5}}, "flight.start_waypoints", "5",
                 "expected a list", id="type-list"),
    pytest.param({"site": 3}, "site", "3", "mapping", id="type-section"),
    pytest.param({"model": {"cell_m": 0.01}}, "model.cell_m", "0.01", ">= 0.05",
                 id="range-lo"),
    pytest.param({"sensor": {"ambient_quantile": 0.9}}, "sensor.ambient_quantile", "0.9",
                 "<= 0.5", id="range-hi"),
    pytest.param({"wind": {"k": 0}}, "wind.k", "0", "> 0", id="range-lo-open"),
    pytest.param({"flight": {"min_valid_readings": 0}}, "flight.min_valid_readings", "0",
                 ">= 1", id="range-int"),
    pytest.param({"flight": {"planner": "greedy"}}, "flight.planner", "'greedy'", "info, map",
                 id="choice-planner"),
    pytest.param({"wind": {"autopilot": "always"}}, "wind.autopilot", "'always'",
                 "record, prefer, fuse", id="choice-autopilot"),
    pytest.param({"flight": {"end_action": "LAND"}}, "flight.end_action", "'LAND'",
                 "land, rtl, hold", id="choice-case"),
    pytest.param({"sensor": {"ambient": "high"}}, "sensor.ambient", "'high'",
                 "'auto' or a number", id="auto-ambient"),
    pytest.param({"model": {"dt_s": "fast"}}, "model.dt_s", "'fast'", "'auto' or a number",
                 id="auto-dt"),
    pytest.param({"model": {"dt_s": 0}}, "model.dt_s", "0", "'auto' or a number > 0",
                 id="auto-dt-zero"),
    pytest.param({"model": {"spinup_s": -5}}, "model.spinup_s", "-5", "'auto' or a number",
                 id="auto-spinup"),
    pytest.param({"site": {"east_m": [80, 0]}}, "site.east_m", "[80.0, 0.0]", "max > min",
                 id="site-reversed"),
    pytest.param({"site": {"north_m": [5, 5]}}, "site.north_m", "[5.0, 5.0]", "max > min",
                 id="site-empty"),
    pytest.param({"site": {"east_m": [0, 10, 20]}}, "site.east_m", "[0, 10, 20]",
                 "2 finite numbers", id="site-three"),
    pytest.param({"sensor": {"min_value": 5, "max_value": 5}}, "sensor.max_value", "5.0",
                 "greater than sensor.min_value", id="sensor-minmax"),
    pytest.param({"flight": {"start_waypoints": []}}, "flight.start_waypoints", "[]",
                 "non-empty list", id="waypoints-empty"),
    pytest.param({"flight": {"start_waypoints": [[1, 2], [3]]}}, "flight.start_waypoints[1]",
                 "[3]", "2 finite numbers", id="waypoint-short"),
    pytest.param({"flight": {"altitude_m": 40}}, "flight.altitude_m", "40.0",
                 "altitude band [2.0, 30.0]", id="alt-above-fence"),
    pytest.param({"flight": {"altitude_m": 1.5}}, "flight.altitude_m", "1.5",
                 "altitude band [2.0, 30.0]", id="alt-below-fence"),
    pytest.param({"fence": {"min_alt_m": 10, "max_alt_m": 8}}, "fence.max_alt_m", "8.0",
                 "must exceed fence.min_alt_m", id="fence-band-reversed"),
    pytest.param({"flight": {"start_waypoints": [[20, 20], [200, 20]]}},
                 "flight.start_waypoints[1]", "(200, 20)", "east (-10.0, 90.0)",
                 id="waypoint-outside-fence"),
    pytest.param({"wind": {"table_tilt_deg": [0, 5, 3], "table_speed_mps": [0, 2, 4]}},
                 "wind.table_tilt_deg", "[0.0, 5.0, 3.0]", "tilts must increase",
                 id="table-not-monotone"),
    pytest.param({"wind": {"table_tilt_deg": [0, 5], "table_speed_mps": [0]}},
                 "wind.table_speed_mps", "[0.0]", "equal length", id="table-lengths"),
    pytest.param({"model": {"candidate_spacing_m": 45}}, "model.candidate_spacing_m", "45",
                 "smaller", id="spacing-too-large"),
]


@pytest.mark.parametrize("data,key,bad,allowed", ERROR_CASES)
def test_errors_name_key_value_and_allowed(data, key, bad, allowed) -> None:
    msg = _error(data)
    assert key in msg
    assert bad in msg
    assert allowed in msg
    assert "\n" not in msg


def test_unknown_keys_listed_even_with_mixed_key_types() -> None:
    msg = _error({1: "x", "zz": 2})
    assert "top level" in msg and "1" in msg and "'zz'" in msg


def test_fence_edge_is_inside_and_just_beyond_is_outside() -> None:
    site = {"east_m": [0, 40], "north_m": [0, 40]}
    ok = config_from_dict({"site": site, "fence": {"margin_m": 5},
                           "flight": {"start_waypoints": [[-5, 45], [45, -5]]}})
    assert fence_box(ok) == ((-5.0, 45.0), (-5.0, 45.0))
    msg = _error({"site": site, "fence": {"margin_m": 5},
                  "flight": {"start_waypoints": [[-5, 45], [45.1, 0]]}})
    assert "flight.start_waypoints[1]" in msg and "(45.1, 0)" in msg
    # a larger margin moves the fence: the same waypoint becomes legal
    config_from_dict({"site": site, "fence": {"margin_m": 6},
                      "flight": {"start_waypoints": [[45.1, 0]]}})


def test_altitude_band_edges_are_allowed() -> None:
    for alt in (2.0, 30.0):
        assert config_from_dict({"flight": {"altitude_m": alt}}).flight.altitude_m == alt
    msg = _error({"flight": {"altitude_m": 30.01}})
    assert "flight.altitude_m" in msg and "30.01" in msg


def test_open_and_closed_lower_bounds() -> None:
    # 0.05 m cells: ~900k steps of 8 million cells, hours by the time model (over the
    # 'auto' budget); a budget that allows it leaves the bound itself to test
    assert config_from_dict({"model": {"cell_m": 0.05, "candidate_spacing_m": 1,
                                       "time_budget_s": 1e6}}).model.cell_m == 0.05
    assert config_from_dict({"wind": {"k": 1e-6}}).wind.k == 1e-6
    assert "wind.k" in _error({"wind": {"k": -1}})


# --- files -------------------------------------------------------------------------------


def test_unreadable_file_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as info:
        load_config(missing)
    assert str(missing) in str(info.value) and "cannot read" in str(info.value)
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path)  # a directory
    assert str(tmp_path) in str(info.value)


def test_invalid_yaml_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text("site:\n  east_m: [0, 40\nflight: {\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(p) in str(info.value) and "not valid YAML" in str(info.value)


def test_bad_value_in_file_names_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "site.yaml"
    p.write_text("flight:\n  planner: random\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert msg.startswith(str(p)) and "flight.planner" in msg and "'random'" in msg
    assert "info, map" in msg


def test_empty_file_is_an_error_naming_the_fix(tmp_path: Path) -> None:
    """An empty (or comments-only) file must not silently mean the built-in example site."""
    for text in ("", "# nothing set\n", "\n\n"):
        p = tmp_path / "empty.yaml"
        p.write_text(text)
        with pytest.raises(ConfigError, match=r"empty.yaml: the config is empty; .*agent config"):
            load_config(p)


def test_yaml_round_trip(tmp_path: Path) -> None:
    data = {
        "site": {"origin": {"lat": 47.3977, "lon": 8.5456, "alt_m": 350.0},
                 "east_m": [-20.0, 60.0],
                 "north_m": [10.0, 50.0]},
        "sensor": {"name": "CH4", "units": "ppb", "ambient": 1900.0, "noise_floor": 3.5},
        "model": {"cell_m": 0.5, "candidate_spacing_m": 2.0, "dt_s": 0.25, "spinup_s": 120},
        "wind": {"k": 14.0, "p": 0.8, "table_tilt_deg": [0.0, 5.0, 12.0],
                 "table_speed_mps": [0.0, 2.0, 5.0], "autopilot": "fuse"},
        "flight": {"altitude_m": 6.0, "start_waypoints": [[-10.0, 15.0], [50.0, 45.0]],
                   "planner": "map", "takeoff": False, "end_action": "rtl",
                   "max_iterations": 7},
        "fence": {"margin_m": 4.0, "min_alt_m": 3.0, "max_alt_m": 12.0},
        "link": {"url": "tcpout://10.0.0.2:5760", "connect_timeout_s": 5.0},
    }
    p = tmp_path / "site.yaml"
    p.write_text(yaml.safe_dump(data))
    cfg = load_config(p)
    assert cfg == config_from_dict(data)
    for section, values in data.items():
        for key, value in values.items():
            got = getattr(getattr(cfg, section), key)
            if isinstance(value, dict):
                got = dataclasses.asdict(got)
            assert got == value, f"{section}.{key}"
    # the full config written back out reads back the same
    p2 = tmp_path / "again.yaml"
    p2.write_text(yaml.safe_dump(cfg.to_dict()))
    assert load_config(p2) == cfg
    assert cfg.east_range == (-20.0, 60.0) and cfg.north_range == (10.0, 50.0)


# --- describe -----------------------------------------------------------------------------


def test_describe_lists_every_leaf_key() -> None:
    text = describe()
    lines = text.splitlines()
    listed = [ln.split(" = ", 1)[0] for ln in lines]
    keys = [k for k, _ in _leaf_keys()]
    assert sorted(listed) == sorted(keys)
    for key, f in _leaf_keys():
        (line,) = [ln for ln in lines if ln.startswith(key + " = ")]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        assert line.split(" = ", 1)[1].startswith(repr(default)), key
        assert f.metadata["doc"] in line, key


# --- the user's file, `agent config` --------------------------------------------------------


def _leaves(d: dict, prefix: str = "") -> list[str]:
    return [k for key, v in d.items() for k in (
        _leaves(v, f"{prefix}{key}.") if isinstance(v, dict) else [prefix + key])]


def test_agent_config_writes_the_user_keys_at_their_defaults(tmp_path: Path, capsys) -> None:
    """`agent config > site.yaml`: at most 20 keys, exactly those marked user-facing, each
    with a comment; the file loads to the defaults, and `--all` adds every other key."""
    from agent.cli import main

    assert main(["config"]) == 0
    text = capsys.readouterr().out
    site = tmp_path / "site.yaml"
    site.write_text(text)
    assert load_config(site) == Config()
    keys = _leaves(yaml.safe_load(text))
    user = [k for k, f in _leaf_keys() if f.metadata["user"]]
    assert len(keys) <= 20 and sorted(keys) == sorted(user)
    assert {"site.origin.lat", "site.east_m", "sensor.name", "flight.altitude_m",
            "fence.margin_m", "link.url"} <= set(keys)
    assert all("  # " in ln for ln in text.splitlines() if ln.strip() and not ln.startswith(
        "#"))
    assert main(["config", "--all"]) == 0
    every = capsys.readouterr().out
    assert sorted(_leaves(yaml.safe_load(every))) == sorted(k for k, _ in _leaf_keys())
    # each section: its user keys first, its tuning keys after the tuning comment
    lines = every.splitlines()
    marks = [i for i, ln in enumerate(lines) if "# tuning" in ln]
    assert marks and lines[marks[0] - 1].strip() != ""
    assert "model:" not in "\n".join(lines[:marks[-1]])  # all-tuning sections come last


def test_the_default_site_is_the_user_keys_and_one_tuning_key() -> None:
    """configs/site_default.yaml sets the user-facing keys (and max_iterations, marked as
    tuning): every key it sets is one `agent config --all` documents."""
    path = Path(__file__).resolve().parents[1] / "configs/site_default.yaml"
    keys = _leaves(yaml.safe_load(path.read_text()))
    meta = dict(_leaf_keys())
    assert set(keys) <= set(meta)
    assert [k for k in keys if not meta[k].metadata["user"]] == ["flight.max_iterations"]
    cfg = load_config(path)
    assert cfg.flight.max_iterations == 15 and cfg.flight.hover_s == 15.0


# --- retired keys ---------------------------------------------------------------------------


def test_split_retired_drops_retired_keys_without_changing_the_input() -> None:
    data = {"model": {"cell_m": 2.0, "exact_max_cells": 9, "direction_nodes": 3},
            "flight": {"hover_s": 5}}
    before = yaml.safe_dump(data)
    clean, found = split_retired(data, lambda path: path == "model.cell_m")
    assert clean == {"model": {"cell_m": 2.0}, "flight": {"hover_s": 5}}
    assert sorted(found) == ["model.direction_nodes", "model.exact_max_cells"]
    assert yaml.safe_dump(data) == before  # the caller's mapping is untouched
    # a key the schema still has is kept; not a mapping: passed through
    assert split_retired(data, lambda path: True) == (data, [])
    assert split_retired(None, lambda path: False) == (None, [])


def test_a_log_config_record_with_retired_keys_loads() -> None:
    """An old flight log's config record (every key of its day, retired ones included)
    reads back as today's Config."""
    record = Config().to_dict()
    for path in RETIRED:
        section, key = path.split(".")
        record[section].setdefault(key, getattr(getattr(Config(), section), key, 7))
    assert config_from_dict(record) == Config()


@pytest.mark.parametrize("path", sorted(RETIRED))
def test_a_user_file_naming_a_retired_key_is_refused_naming_the_fix(tmp_path: Path,
                                                                    path: str) -> None:
    from agent.io.config import _is_field

    assert not _is_field(path), f"{path} is retired but still a field of the schema"
    section, key = path.split(".")
    p = tmp_path / "site.yaml"
    p.write_text(f"{section}:\n  {key}: 1\n")
    with pytest.raises(ConfigError, match=rf"site\.yaml: {path}: no longer a setting .*"
                                          "delete it"):
        load_config(p)


# --- the cost check is the commands' ------------------------------------------------------


def test_loading_a_config_imports_nothing_of_the_science(tmp_path: Path) -> None:
    """validate() checks the config alone; the cost model (agent.science.cost) is run by
    the commands (agent.budget.check_budget), so reading a config loads no science."""
    import subprocess
    import sys

    site = tmp_path / "site.yaml"
    site.write_text("site: {east_m: [0, 90], north_m: [0, 30]}\n")
    code = ("import sys; from agent.io.config import load_config; load_config(sys.argv[1]); "
            "print(sorted(m for m in sys.modules if m.startswith('agent.science')))")
    out = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "[]"


def test_an_over_budget_site_loads_and_the_command_refuses_it(tmp_path: Path, capsys) -> None:
    """A site over model.memory_budget_mb loads (a log of it can be read back); `agent
    plan` refuses it with the cost model's message, exit 2."""
    from agent.budget import check_budget
    from agent.cli import main

    data = {"site": {"east_m": [0, 400], "north_m": [0, 400]},
            "model": {"cell_m": 0.5, "candidate_spacing_m": 20.0, "memory_budget_mb": 50}}
    cfg = config_from_dict(data)
    with pytest.raises(ConfigError, match=r"model\.cell_m: 0\.5 m .* use model\.cell_m: ") as e:
        check_budget(cfg)
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(data))
    assert main(["plan", "--config", str(site)]) == 2
    err = capsys.readouterr().err
    assert str(e.value) in err and "Traceback" not in err
