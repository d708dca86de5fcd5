"""The report of one mission against real SITL (``RUN_DIR/sitl_report.json``): what the
tap and the pilot saw, the pilot's switch, the agent's wind against the truth's (m/s),
the legs' ground speeds, and its summary in a few lines."""

from __future__ import annotations

import bisect
import json
import math
from pathlib import Path

import numpy as np

from agent.io.geo import Origin
from sim_harness.scenario import WindTruth

from .tap import CMD_DO_REPOSITION, CMD_NAMES, MavlinkTap, is_control


def end_event(log_path: Path) -> dict | None:
    """The agent's `end` event from its flight.jsonl (None before it ended)."""
    try:
        text = log_path.read_text()
    except OSError:
        return None
    for line in reversed(text.splitlines()):
        if '"kind":"end"' in line:
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None



def build_report(a, cfg, sc, origin: Origin, home_en, pilot, tap: MavlinkTap, injector, rc,
                 runner_stop: float | None, t_exit_s, wall: dict, notes: list,
                 preflights: list | None = None) -> dict:
    run_dir = Path(a.run_dir)
    res_path = run_dir / "result.json"
    result = json.loads(res_path.read_text()) if res_path.exists() else None
    truth = sc.truth()
    (run_dir / "truth.json").write_text(json.dumps(truth, indent=2))
    error_m = None
    if result and result.get("source"):
        error_m = math.hypot(result["source"]["east_m"] - truth["source_east_m"],
                             result["source"]["north_m"] - truth["source_north_m"])
    t_first = tap.agent_msgs[0]["wall"] if tap.agent_msgs else 0.0
    control = [dict(m, wall=m["wall"] - t_first, name=CMD_NAMES.get(m.get("command")))
               for m in tap.agent_msgs if is_control(m)]
    modes = []
    for hb in pilot.heartbeats:
        if not modes or modes[-1]["mode"] != hb["mode"] or modes[-1]["armed"] != hb["armed"]:
            modes.append({"t_s": hb["t_s"], "mode": hb["mode"], "armed": hb["armed"]})
    report = {
        "run_dir": str(run_dir), "seed": sc.seed, "scenario": str(a.scenario),
        "config": str(a.config), "gas": a.gas,
        "speedup": a.speedup, "home_en": list(home_en), "agent_exit_code": rc,
        "stopped_by_runner": runner_stop is not None, "notes": notes, "wall_s": wall,
        "result": result, "truth": truth, "error_m": error_m,
        "end_reason": (result or {}).get("end_reason"), "modes": modes,
        "ever_armed": any(h["armed"] for h in pilot.heartbeats),
        "armed_at_end": bool(pilot.heartbeats and pilot.heartbeats[-1]["armed"]),
        "agent_exit_t_s": t_exit_s, "agent_connections": tap.connections,
        "agent_commands": control,
        "arm_commands": [m for m in control if m.get("command") == 400
                         and m.get("param1") == 1.0],
        "injector": _read_json(run_dir / "injector.json"),
        "statustext": [list(s) for s in pilot.statustext],
        "agent_msg_types": sorted({m["type"] for m in tap.agent_msgs}),
        "preflight": preflights or [],
        "legs": leg_speeds(control, pilot.positions, origin),
        "commanded_speed_mps": cfg.flight.speed_mps,
        "max_speed_mps": cfg.fence.max_speed_mps,
        "max_ground_speed_mps": max((math.hypot(p[4], p[5]) for p in pilot.positions),
                                    default=None),
    }
    end = end_event(run_dir / "flight.jsonl")
    report["agent_end_t_s"] = None if end is None else end.get("t_s")
    report.update(switch_report(pilot, tap, t_first, runner_stop))
    shown = (report.get("pilot") or {}).get("agent_shown_t_s")
    if shown is not None and report["agent_end_t_s"] is not None:
        report["pilot"]["agent_reaction_s"] = report["agent_end_t_s"] - shown
    report["wind_error"] = wind_errors(run_dir / "flight.jsonl", sc)
    (run_dir / "sitl_report.json").write_text(json.dumps(report, indent=2))
    return report


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def switch_report(pilot, tap: MavlinkTap, t_first: float, runner_stop: float | None) -> dict:
    """The pilot's switch: when the agent was first shown the new mode (a HEARTBEAT relayed
    by the tap), every control message the agent sent after that (flagged if sent after the
    runner had to stop the agent: its signal action), and the modes since."""
    sw = pilot.switch
    if sw is None:
        return {"pilot": None}
    out = {"pilot": {k: v for k, v in vars(sw).items()}}
    if sw.t_trigger_s is None:
        out["pilot"]["note"] = "the trigger never fired"
        return out
    shown = next((h for h in tap.heartbeats
                  if h["t_s"] >= sw.t_trigger_s and h["custom_mode"] == sw.custom_mode), None)
    out["pilot"]["agent_shown_t_s"] = None if shown is None else shown["t_s"]
    after = [] if shown is None else [
        dict(m, wall=m["wall"] - t_first, name=CMD_NAMES.get(m.get("command")),
             after_runner_stop=runner_stop is not None and m["wall"] >= runner_stop)
        for m in tap.agent_msgs if m["wall"] > shown["wall"] and is_control(m)]
    out["commands_after_switch"] = after
    since = [] if sw.seen_index is None else [h["mode"]
                                              for h in pilot.heartbeats[sw.seen_index:]]
    out["modes_after_switch"] = sorted(set(since))
    out["mode_kept"] = bool(since) and set(since) == {sw.mode}
    return out


STEADY_S = 10.0  # s after a step of the truth's wind before a reading is judged on it


def _truth_constant(truth, t_a: float, t_b: float, step_s: float = 0.25) -> bool:
    """Whether the truth's wind holds one value over [t_a, t_b] (s), sampled every step_s."""
    first = truth(t_a)
    return all(math.hypot(*np.subtract(truth(t), first)) < 1e-9
               for t in np.append(np.arange(t_a, t_b, step_s), t_b))


def wind_errors(log_path: Path, sc) -> dict | None:
    """The agent's wind against the truth: per wind record (the window's middle) and per
    gas reading (the wind it was paired with, at the reading's time). m/s. A reading is
    `steady` when the truth held one wind from STEADY_S before the start of the wind
    window its wind came from to that window's end (SITL eases into a new wind over
    several seconds, SIM_WIND_TC, and a window's mean across a step of the truth mixes two
    winds: neither can be judged against the truth at one instant)."""
    if not log_path.exists():
        return None
    truth = WindTruth(sc.wind, sc.seed, t0_s=-sc.plume.spinup_s)
    records = []
    for line in log_path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except ValueError:
            continue
    windows = sorted((r["t_start_s"], r["t_end_s"]) for r in records
                     if r.get("type") == "wind" and r.get("t_start_s") is not None)
    starts = [a for a, _ in windows]
    win, rd, steady = [], [], []
    for r in records:
        if r.get("type") == "wind" and r.get("t_start_s") is not None:
            te, tn = truth(0.5 * (r["t_start_s"] + r["t_end_s"]))
            win.append(math.hypot(r["east_mps"] - te, r["north_mps"] - tn))
        elif r.get("type") == "reading" and r.get("wind_east_mps") is not None:
            t = r["t_s"]
            te, tn = truth(t)
            rd.append(math.hypot(r["wind_east_mps"] - te, r["wind_north_mps"] - tn))
            i = bisect.bisect_right(starts, t) - 1  # the window holding the reading
            a, b = windows[i] if i >= 0 and t <= windows[i][1] else (t, t)
            steady.append(_truth_constant(truth, a - STEADY_S, max(b, t)))
    if not rd:
        return None
    rd_a, st_a = np.asarray(rd), np.asarray(steady, bool)
    return {"windows": len(win), "window_median_mps": float(np.median(win)) if win else None,
            "readings": len(rd), "reading_median_mps": float(np.median(rd_a)),
            "reading_p90_mps": float(np.percentile(rd_a, 90)),
            "readings_over_1mps": float(np.mean(rd_a > 1.0)),
            "steady_readings": int(st_a.sum()),
            "steady_over_1mps": float(np.mean(rd_a[st_a] > 1.0)) if st_a.any() else None}


def leg_speeds(control: list[dict], positions: list[tuple], origin: Origin,
               min_leg_m: float = 15.0) -> list[dict]:
    """Ground speed on each goto leg (DO_REPOSITION). Steady part: the samples between 25%
    and 75% of the way along the leg, legs of `min_leg_m` or more only. Speeds in m/s."""
    if not positions:
        return []
    pos = np.asarray(positions, float)  # t, lat, lon, rel_alt, vn, ve
    e, n = origin.to_local(pos[:, 1], pos[:, 2])
    speed = np.hypot(pos[:, 4], pos[:, 5])
    gotos = []
    for m in control:
        if m.get("command") != CMD_DO_REPOSITION:
            continue
        if m["type"] == "COMMAND_INT":
            lat, lon = m["x"] / 1e7, m["y"] / 1e7
        else:
            lat, lon = m["param5"], m["param6"]
        gotos.append((m["t_s"], origin.to_local(lat, lon)))
    if not gotos:
        return []
    ends = [g[0] for g in gotos[1:]] + [math.inf]
    legs = []
    for (t0, target), t1 in zip(gotos, ends, strict=True):
        sel = (pos[:, 0] >= t0) & (pos[:, 0] < t1)
        if sel.sum() < 3:
            continue
        i0 = int(np.flatnonzero(sel)[0])
        start = (float(e[i0]), float(n[i0]))
        d = np.array([target[0] - start[0], target[1] - start[1]])
        length = float(np.hypot(*d))
        leg = {"t_s": float(t0), "start_en": start, "target_en": list(target),
               "length_m": length, "steady": length >= min_leg_m}
        if length > 0:
            along = ((e[sel] - start[0]) * d[0] + (n[sel] - start[1]) * d[1]) / length
            mid = (along >= 0.25 * length) & (along <= 0.75 * length)
            leg["max_mps"] = float(speed[sel].max())
            if mid.sum() >= 3:
                leg["cruise_median_mps"] = float(np.median(speed[sel][mid]))
                leg["cruise_samples"] = int(mid.sum())
        legs.append(leg)
    return legs


def summary(r: dict) -> str:
    if "error" in r:
        return f"error: {r['error']}\n{r.get('log', '')}"
    lines = [f"agent exit {r['agent_exit_code']}  end {r['end_reason']}  "
             f"error {r['error_m']:.1f} m" if r["error_m"] is not None else
             f"agent exit {r['agent_exit_code']}  end {r['end_reason']}  no estimate"]
    lines.append("modes      " + " -> ".join(f"{m['mode']}{'*' if m['armed'] else ''}"
                                            f"@{m['t_s']:.0f}s" for m in r["modes"]))
    steady = [g for g in r["legs"] if g["steady"] and "cruise_median_mps" in g]
    if steady:
        sp = [g["cruise_median_mps"] for g in steady]
        lines.append(f"speed      cruise {min(sp):.2f}-{max(sp):.2f} m/s on {len(sp)} legs "
                     f"(commanded {r['commanded_speed_mps']} m/s); max "
                     f"{r['max_ground_speed_mps']:.2f} m/s")
    if r.get("pilot"):
        p = r["pilot"]
        lines.append(f"pilot      {p['mode']} at {p.get('t_trigger_s')} s; agent commands "
                     f"after: {len(r.get('commands_after_switch', []))}; mode kept "
                     f"{r.get('mode_kept')}")
    lines.append(f"wall       {r['wall_s'].get('total', 0):.0f} s; notes: "
                 f"{'; '.join(r['notes']) or 'none'}")
    return "\n".join(lines)

