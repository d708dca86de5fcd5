"""In-flight calibration of the tilt law (agent.science.wind_calibration, issue 15).

Recovery of hidden true coefficients: the synthetic vehicle of tests/wind_flight.py flies
with its own airframe (steady air speed = K tan^P, attitude bias), the agent's tracker runs
with a law 2x off, and the fit from the tracker's windows (legs, hovers, the autopilot's
wind) must find K, P and the bias. Wind = the vector the air moves toward, east/north m/s.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.io.config import config_from_dict
from agent.io.flightlog import FlightLog
from agent.science.wind import WindCalibration, WindTracker, segment_wind
from agent.science.wind_calibration import (
    SelfCalibrator,
    _lm,
    calibration_pattern,
    fit_wind_calibration,
    observations_from_log,
)
from tests.wind_flight import Airframe, fly, run_tracker

TRUE = Airframe(K=7.8, P=0.8, roll_bias_deg=0.3, pitch_bias_deg=-0.2)
LEGS = [(30, 0), (30, 30), (0, 10), (20, -20), (-10, -5), (10, 25)]  # six directions
WIND = (2.0, -1.5)


def _windows(prior, *, wind=WIND, legs=LEGS, seed=0, **kw):
    flight = fly(legs, wind=wind, airframe=TRUE, att_noise_deg=0.2, seed=seed, **kw)
    return flight, run_tracker(flight, WindTracker(prior))


def _hover_errors(windows, cal, wind=WIND) -> np.ndarray:
    return np.array([math.hypot(*(np.subtract(segment_wind(w.segment, cal), wind)))
                     for _, _, w in windows if w.kind == "hover"])


@pytest.mark.parametrize("k0", [2 * TRUE.K, TRUE.K / 2])
def test_recovers_hidden_coefficients_from_a_law_2x_off(k0) -> None:
    """k within 10% (measured ~0.2%), p within 0.05, bias within 0.15 deg (each leg with
    its hovers has a wind of its own, so the bias is less determined than with one wind for
    the flight: pitch bias measured 0.10 deg off); the truth inside 3 sigma; hover wind error
    <= 0.3 m/s after (over 1 m/s with the starting law)."""
    prior = WindCalibration(k=k0, p=0.73)
    _, wins = _windows(prior)
    fit = fit_wind_calibration([w.segment for _, _, w in wins if w.segment], (), prior)
    assert fit.usable and not fit.p_fixed
    assert fit.k == pytest.approx(TRUE.K, rel=0.10)
    assert abs(fit.k - TRUE.K) <= 3 * fit.k_std
    assert fit.p == pytest.approx(TRUE.P, abs=0.05)
    assert abs(fit.p - TRUE.P) <= 3 * fit.p_std
    assert math.degrees(fit.roll_bias_rad) == pytest.approx(TRUE.roll_bias_deg, abs=0.15)
    assert math.degrees(fit.pitch_bias_rad) == pytest.approx(TRUE.pitch_bias_deg, abs=0.15)
    assert _hover_errors(wins, prior).max() > 1.0
    assert _hover_errors(wins, fit.calibration()).max() <= 0.3
    # the configured law is contradicted by the ground speeds: flagged, by the right factor
    assert fit.mismatch
    assert fit.speed_ratio == pytest.approx(
        TRUE.K * 0.1**TRUE.P / (k0 * 0.1**0.73), rel=0.3)
    assert fit.prior_rms_mps > 5 * fit.rms_mps


def test_gusty_wind_still_recovers_k_and_its_sigma_covers_the_truth() -> None:
    """0.3 m/s gusts (correlated over 2 s) on each component: k within 10% in each of four
    flights, the truth within 3 sigma; the sigma larger than in steady air. The fit is
    adopted where two or more groups agree on it (three flights); in the fourth the gusts
    left one group, a single leg, and a law 2x off the prior from one leg waits."""
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    calm = fit_wind_calibration([w.segment for _, _, w in _windows(prior)[1] if w.segment],
                                (), prior)
    adopted = 0
    for seed in range(4):
        _, wins = _windows(prior, seed=seed, gust_mps=0.3)
        fit = fit_wind_calibration([w.segment for _, _, w in wins if w.segment], (), prior)
        assert fit.usable == (fit.n_groups >= 2), (fit.n_groups, fit.reason)
        adopted += fit.usable
        assert fit.k == pytest.approx(TRUE.K, rel=0.10)
        assert abs(fit.k - TRUE.K) <= 3 * fit.k_std
        assert fit.k_std > calm.k_std
    assert adopted >= 3


def test_zero_wind_one_speed_holds_p_and_meets_the_px4_targets() -> None:
    """PX4 SIH: no wind, every leg at one speed, the default law reading ~2x. p is not
    determined (one air speed) and is held at the prior; k is fitted. Targets of issue 15:
    hover wind <= 0.2 m/s, transit <= 0.5 m/s after (transit ~4 m/s before)."""
    prior = WindCalibration()  # the ArduCopter default, 15.3 / 0.73 / 0.15 deg
    _, wins = _windows(prior, wind=(0.0, 0.0), legs=LEGS[:4], seed=1)
    fit = fit_wind_calibration([w.segment for _, _, w in wins if w.segment], (), prior)
    assert fit.usable and fit.p_fixed and fit.p == prior.p and fit.mismatch
    cal = fit.calibration()
    speeds = {kind: [math.hypot(*segment_wind(w.segment, c)) for _, _, w in wins
                     if w.kind == kind] for kind in ("hover", "transit") for c in [cal]}
    assert max(speeds["hover"]) <= 0.2 and max(speeds["transit"]) <= 0.5
    assert max(math.hypot(*segment_wind(w.segment, prior)) for _, _, w in wins
               if w.kind == "transit") > 2.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_group_holds_p_and_two_recover_it(seed) -> None:
    """One leg between two hovers is one group: its wind trades off against p (on PX4 SIH
    one such group gave p 0.34 +- 0.07, the whole flight about 0.7), so p is held at the
    prior and k still fitted within 10%; but a law 2x off the prior from one leg is not
    adopted (ArduCopter SITL, whose law is the prior: one leg said k 20.7 +- 1.1 for 15.3).
    With a second group p is fitted within 0.05 and the fit adopted, flagged."""
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    fits = []
    for legs in (LEGS[:2], LEGS[:3]):
        _, wins = _windows(prior, legs=legs, seed=seed)
        fits.append(fit_wind_calibration([w.segment for *_, w in wins if w.segment], (), prior))
    one, two = fits
    assert one.n_groups == 1 and one.p_fixed and one.p == prior.p
    assert not one.usable and not one.mismatch
    assert "from one group with legs in one direction" in one.reason
    assert one.k == pytest.approx(TRUE.K, rel=0.10)
    assert two.n_groups == 2 and not two.p_fixed and two.usable and two.mismatch
    assert two.p == pytest.approx(TRUE.P, abs=0.05)


def test_autopilot_wind_calibrates_from_hovers_alone() -> None:
    """Hovers only (slow legs under the settle speed give no transit window): without the
    autopilot's wind k cannot be told from the wind (no fit); with it (0.36 m/s off, like
    ArduPilot's WIND in SITL) k is within 15%."""
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    flight, wins = _windows(prior, legs=[(12, 0), (12, 12), (0, 12), (0, 0)], speed=0.25,
                            hover_s=25.0, seed=4)
    segs = [w.segment for _, _, w in wins if w.segment]
    assert segs and all(s.kind == "hover" for s in segs)
    fit = fit_wind_calibration(segs, (), prior)
    assert fit is None or not fit.usable
    ap = [(t, WIND[0] + 0.3, WIND[1] - 0.2) for t in np.arange(0.0, flight.t[-1], 1.0)]
    fit = fit_wind_calibration(segs, ap, prior)
    assert fit.usable and fit.n_autopilot >= 1
    assert fit.k == pytest.approx(TRUE.K, rel=0.15)


def _one_leg() -> list:
    _, wins = _windows(WindCalibration(), legs=LEGS[:1], seed=5)
    return [w.segment for _, _, w in wins if w.kind == "transit"]


def test_a_right_law_is_not_flagged_and_one_leg_is_not_enough() -> None:
    true = WindCalibration(k=TRUE.K, p=TRUE.P, roll_bias_rad=math.radians(0.3),
                           pitch_bias_rad=math.radians(-0.2))
    _, wins = _windows(true, seed=5)
    fit = fit_wind_calibration([w.segment for _, _, w in wins if w.segment], (), true)
    assert fit.usable and not fit.mismatch
    assert fit.speed_ratio == pytest.approx(1.0, abs=0.05)
    # one straight leg alone (no slow window before and after it, no autopilot): k and the
    # wind trade off, so it forms no group and there is no fit
    assert _one_leg() and fit_wind_calibration(_one_leg(), (), WindCalibration()) is None


def _flown_with(K: float, seed: int):
    """One gusty flight of 3-6 legs in a random wind by an airframe of law K tan^0.73, the
    agent configured with the default law (k 15.3, p 0.73): (the fit, hover wind errors
    with the law a SelfCalibrator flies with, with the fit itself)."""
    prior = WindCalibration()
    rng = np.random.default_rng(seed)
    wind = tuple(rng.uniform(-3.0, 3.0, 2))
    flight = fly(LEGS[:3 + seed % 4], wind=wind, airframe=Airframe(K=K, P=prior.p),
                 att_noise_deg=0.2, seed=seed, gust_mps=0.3)
    wins = run_tracker(flight, WindTracker(prior))
    sc = SelfCalibrator(prior)
    sc.add([w.segment for *_, w in wins])
    fit = sc.refit()
    return fit, (_hover_errors(wins, sc.calibration(), wind),
                 _hover_errors(wins, fit.calibration(prior), wind))


def test_the_configured_law_is_flown_unless_the_windows_reject_it() -> None:
    """A likelihood-ratio test guards the law: a fit is flown with only if the configured
    law, its winds refitted, explains the windows worse by more than the chi-square 0.999
    quantile. When the configured law is the airframe's, a free fit of k, p and the bias
    only follows the noise (ArduCopter SITL: k 18.4, p 0.88 from two groups, and the
    readings' wind 0.5 m/s off): it is rejected in at most 3 of 30 gusty flights (measured
    1) and the hover winds flown are closer to the truth than the fit's (mean of the
    flights' medians 0.306 against 0.311 m/s: 0.3 m/s gusts dominate). A law 30% off is
    rejected in at least 24 of 30 (measured 27), and then flown with."""
    kept_err, fit_err, wrong = [], [], 0
    for seed in range(30):
        fit, (flown, free) = _flown_with(15.3, seed)
        assert fit is not None and fit.usable, fit
        wrong += fit.prior_rejected
        kept_err.append(np.median(flown))
        fit_err.append(np.median(free))
    assert wrong <= 3
    assert np.mean(kept_err) < np.mean(fit_err)
    rejected = 0
    for seed in range(30):
        fit, (flown, free) = _flown_with(1.3 * 15.3, seed)
        if fit is not None and fit.usable and fit.prior_rejected:
            rejected += 1
            assert np.array_equal(flown, free)  # the fit is the law flown
            assert "kept" not in fit.reason
        else:
            assert fit is None or "kept" in fit.reason or not fit.usable, fit.reason
    assert rejected >= 24


def test_a_fit_that_ran_away_to_k_zero_is_not_usable_and_does_not_raise(monkeypatch) -> None:
    """A scripted-vehicle mission in CI ended 'internal_error: math domain error': a refit
    whose k had run to 0 (air-speed ratio 0) was asked whether it contradicts the law."""
    import agent.science.wind_calibration as wcal

    real = wcal._lm

    def runaway(fun, x0, iters=200):
        x, J, _ = real(fun, x0, iters)
        if x.size > 3:  # the law's fit, not the prior's winds: log k far out, not converged
            x = x.copy()
            x[0] = -1000.0
        return x, J, False

    monkeypatch.setattr(wcal, "_lm", runaway)
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    _, wins = _windows(prior)
    fit = fit_wind_calibration([w.segment for _, _, w in wins if w.segment], (), prior)
    assert fit is not None and not fit.usable and not fit.mismatch
    assert fit.speed_ratio == 0.0 and "did not converge" in fit.reason


def test_self_calibrator_applies_only_a_usable_fit_and_only_when_asked() -> None:
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    _, wins = _windows(prior)
    for apply in (True, False):
        sc = SelfCalibrator(prior, apply=apply)
        fit, out = sc.update(wins[:2])  # the first leg only: not determined
        assert sc.calibration() is prior and [w for *_, w in out] == [w for *_, w in wins[:2]]
        fit, out = sc.update(wins[2:])
        assert fit.usable and fit is sc.best
        if apply:
            assert sc.calibration().k == pytest.approx(TRUE.K, rel=0.1)
            # the windows come back re-derived with the fitted law
            hov = [w for *_, w in out if w.kind == "hover"]
            assert max(math.hypot(w.east_mps - WIND[0], w.north_mps - WIND[1])
                       for w in hov) <= 0.3
        else:
            assert sc.calibration() is prior


def test_a_refit_that_raises_keeps_the_law_in_force(monkeypatch) -> None:
    """A refit that fails numerically does not end the mission: the law fitted before stays
    in force, the error is kept to be logged, and the next refit that works clears it."""
    import agent.science.wind_calibration as wcal

    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    _, wins = _windows(prior)
    sc = SelfCalibrator(prior)
    fit, _ = sc.update(wins)
    assert fit.usable and sc.error is None
    law = sc.calibration()
    real = wcal.fit_wind_calibration

    def broken(*a, **k):
        raise ValueError("math domain error")

    monkeypatch.setattr(wcal, "fit_wind_calibration", broken)
    fit2, _ = sc.update([])
    assert fit2 is None and sc.error == "ValueError: math domain error"
    assert sc.calibration() == law and sc.fit is fit  # the last fit and the law are kept
    monkeypatch.setattr(wcal, "fit_wind_calibration", real)
    fit3, _ = sc.update([])
    assert fit3 is not None and fit3.usable and sc.error is None


def test_calibration_pattern_stays_inside_the_fence() -> None:
    box = ((-5.0, 45.0), (-5.0, 45.0))
    pts = calibration_pattern((20.0, 5.0), (30.0, 14.0), box, 25.0)
    assert len(pts) == 3 and pts[-1] == (20.0, 5.0)
    legs = np.diff(np.array([(20.0, 5.0), *pts]), axis=0)
    assert np.allclose(np.hypot(*legs.T), np.hypot(*legs[0]))  # equal legs
    heads = np.degrees(np.arctan2(legs[:, 0], legs[:, 1]))
    turns = sorted((h - heads[0]) % 360 for h in heads[1:])
    assert turns == pytest.approx([120.0, 240.0], abs=1e-6)
    assert all(-3.0 <= e <= 43.0 and -3.0 <= n <= 43.0 for e, n in pts)  # 2 m inset
    # in a corner the triangle turns or shrinks, still inside
    pts = calibration_pattern((1.0, 1.0), (30.0, 30.0), ((0.0, 20.0), (0.0, 20.0)), 25.0)
    assert pts and all(0.0 <= e <= 20.0 and 0.0 <= n <= 20.0 for e, n in pts[:2])
    assert calibration_pattern((1.0, 1.0), (2.0, 2.0), ((0.0, 5.0), (0.0, 5.0)), 25.0) == []


def _write_log(path, wins, cfg_wind: dict) -> None:
    """A flight.jsonl with the records the mission writes: config, then one 'wind' record
    per window (agent.mission.Mission._record)."""
    log = FlightLog(path)
    log.append("config", None, config=config_from_dict({"wind": cfg_wind}).to_dict())
    for a, b, w in wins:
        log.append("wind", b, t_start_s=a, t_end_s=b, east_mps=w.east_mps,
                   north_mps=w.north_mps, source=w.source, n_samples=w.n_used,
                   n_rejected=w.n_rejected, autopilot=None, flagged=False, kind=w.kind,
                   segment=None if w.segment is None else w.segment.to_dict())
    log.close()


def test_calibrate_wind_from_a_flight_log(tmp_path, capsys) -> None:
    """`agent calibrate-wind --log RUN/flight.jsonl` prints a valid wind: block with the
    hidden law (k within 10%) from a flight flown with k 2x off."""
    prior = {"k": 2 * TRUE.K, "p": 0.73}
    _, wins = _windows(WindCalibration(**prior))
    path = tmp_path / "flight.jsonl"
    _write_log(path, wins, prior)
    segs, ap = observations_from_log([{"type": "wind", "segment": w.segment.to_dict(),
                                       "autopilot": None} for *_, w in wins if w.segment])
    assert len(segs) == sum(w.segment is not None for *_, w in wins) and ap == []
    assert main(["calibrate-wind", "--log", str(path)]) == 0
    out = capsys.readouterr().out
    w = yaml.safe_load(out)["wind"]
    assert w["k"] == pytest.approx(TRUE.K, rel=0.10)
    assert w["p"] == pytest.approx(TRUE.P, abs=0.05)
    assert config_from_dict({"wind": w}).wind.k == w["k"]
    assert "x the ground speeds' value" in out  # the mismatch is said


def test_calibrate_wind_log_bad_input_exit_2(tmp_path, capsys) -> None:
    assert main(["calibrate-wind", "--log", str(tmp_path / "none.jsonl")]) == 2
    assert "none.jsonl" in capsys.readouterr().err
    old = tmp_path / "old.jsonl"  # a log from before the segments were logged
    old.write_text('{"type": "wind", "t_s": 5.0, "east_mps": 1.0, "north_mps": 0.0}\n')
    assert main(["calibrate-wind", "--log", str(old)]) == 2
    assert "no wind windows with attitude segments" in capsys.readouterr().err
    one = tmp_path / "one.jsonl"
    segs = _one_leg()
    log = FlightLog(one)
    for s in segs:
        log.append("wind", s.t_end_s, t_start_s=s.t_start_s, t_end_s=s.t_end_s,
                   autopilot=None, kind=s.kind, segment=s.to_dict())
    log.close()
    assert main(["calibrate-wind", "--log", str(one)]) == 2
    assert "not determined" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # argparse: one of --hovers / --log is required
        main(["calibrate-wind"])
    assert e.value.code == 2


@pytest.mark.parametrize("self_calibrate", [True, False])
def test_mission_calibrates_a_vehicle_that_tilts_twice_as_much(tmp_path, self_calibrate):
    """The in-process vehicle tilts like a law with k half the configured one (as PX4's SIH
    quad does against the ArduCopter default). With the calibration pattern the mission fits
    k within 10% before its first readings, flies with it (every reading's wind within
    0.3 m/s of the truth) and flags the configured law; with wind.self_calibrate false it
    only flags it, and the readings keep the 2x error."""
    from tests.helpers import PlumeEnv, fly, make_cfg, make_vehicle

    truth = (3.0, 1.0)
    cfg = make_cfg(flight={"max_iterations": 1, "min_iterations": 3},
                   wind={"calibration_pattern": True, "self_calibrate": self_calibrate})
    from sim_harness.vehicle.dynamics import Airframe

    veh = make_vehicle(cfg, env=PlumeEnv(wind=truth), lockstep_s=0.5, seed=3)
    veh.airframe = Airframe.px4_sih()  # tilts at V as the default airframe does at 2 V
    k_true = cfg.wind.k / 2  # the default airframe fits the default law within ~0.1 m/s
    result, records, _ = fly(cfg, veh, tmp_path / "run")
    ev = [r for r in records if r["type"] == "event"]
    pattern = [r for r in ev if r["kind"] == "calibration_pattern"]
    assert len(pattern) == 1 and len(pattern[0]["waypoints"]) == 3
    (e0, e1), (n0, n1) = ((-5.0, 45.0), (-5.0, 45.0))  # site 0..40 + 5 m margin
    assert all(e0 <= e <= e1 and n0 <= n <= n1 for e, n in pattern[0]["waypoints"])
    fits = [r for r in records if r["type"] == "wind_calibration"]
    assert fits and all(f["k"] == pytest.approx(k_true, rel=0.10) for f in fits)
    assert all(f["applied"] is self_calibrate for f in fits)
    assert [r["kind"] for r in ev].count("wind_calibration_mismatch") == 1
    summary = result["wind_calibration"]
    assert summary["k"] == fits[-1]["k"] and summary["applied"] is self_calibrate
    assert summary["k_std"] > 0 and summary["mismatch"]
    err = [math.hypot(r["wind_east_mps"] - truth[0], r["wind_north_mps"] - truth[1])
           for r in records if r["type"] == "reading"]
    assert err
    if self_calibrate:
        assert max(err) <= 0.3
    else:
        assert min(err) > 1.0


def test_wind_redrawn_between_legs_still_recovers_k() -> None:
    """The wind is redrawn (2.5 m/s, a random direction) during each hover, as ArduCopter
    SITL's is every 30 s. Taking one wind over 90 s fused different winds and fitted k 3.2
    for 7.8 (hover wind 1.5 m/s off); one wind per leg and the hovers around it, checked to
    agree, finds k within 5% and hover winds within 0.2 m/s, from a law 2x off."""
    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    pts = [(0, 0), (30, 0), (30, 30), (0, 10), (20, -20), (-10, -5), (10, 25)]
    rng = np.random.default_rng(3)
    segs, winds, t0 = [], [], 0.0
    for i in range(len(pts) - 1):
        th = rng.uniform(0, 2 * math.pi)
        wind = (2.5 * math.cos(th), 2.5 * math.sin(th))
        # a 0.3 m hop onto the leg's start: the hover before the leg, in the leg's wind
        flight = fly([pts[i], pts[i + 1]], start=(pts[i][0] - 0.3, pts[i][1]), wind=wind,
                     airframe=TRUE, att_noise_deg=0.2, seed=i)
        for _, _, w in run_tracker(flight, WindTracker(prior)):
            if w.segment is not None:
                segs.append(replace(w.segment, t_start_s=w.segment.t_start_s + t0,
                                    t_end_s=w.segment.t_end_s + t0))
                winds.append(wind)
        t0 += float(flight.t[-1]) + 0.1
    fit = fit_wind_calibration(segs, (), prior)
    assert fit.usable and fit.n_groups >= 4
    assert fit.k == pytest.approx(TRUE.K, rel=0.05)
    cal = fit.calibration()
    err = [math.hypot(*np.subtract(segment_wind(s, cal), w))
           for s, w in zip(segs, winds, strict=True) if s.kind == "hover"]
    assert max(err) <= 0.2


def test_the_map_line_states_the_law_flown_and_its_uncertainty() -> None:
    from agent.science.wind_calibration import summary_line

    prior = WindCalibration(k=2 * TRUE.K, p=0.73)
    fit = fit_wind_calibration([w.segment for _, _, w in _windows(prior)[1] if w.segment],
                               (), prior)
    line = summary_line(dict(fit.summary(), applied=True))
    assert f"k {fit.k:.3g} +- {fit.k_std:.2g}" in line and f"p {fit.p:.2f} +- " in line
    assert "fitted in flight" in line and "contradicted" in line  # k was 2x off
    assert "not adopted" in summary_line(dict(fit.summary(), applied=False))
    assert summary_line(None) == ""



def _fly_with_refit(cfg):
    """Six hovers of a 2x-off airframe through `Search` (the first fit re-derives the
    history): the search, its log records, the first hover's worst wind error (m/s) and the
    last posterior."""
    from agent.search import Search
    from agent.vehicle.link import Attitude, Velocity
    from tests.helpers import PlumeEnv

    wind = (2.0, -1.5)
    env = PlumeEnv(wind=wind, seed=1)
    legs = [(35.0, 5.0), (35.0, 35.0), (5.0, 20.0), (25.0, 5.0), (10.0, 35.0), (30.0, 20.0)]
    fl = fly(legs, wind=wind, airframe=TRUE, start=(5.0, 5.0), att_noise_deg=0.2, seed=2)
    search = Search(cfg)
    records: list[dict] = []
    i, first_err, post = 0, None, None
    for t_arrive, _, t_end, (e, n) in fl.hovers:
        j = int(np.searchsorted(fl.t, t_end))
        search.add_attitude([(Attitude(float(fl.t[k]), float(fl.roll[k]), float(fl.pitch[k]),
                                       float(fl.yaw[k])),
                              Velocity(float(fl.t[k]), north_mps=float(fl.v_north[k]),
                                       east_mps=float(fl.v_east[k]), down_mps=0.0))
                             for k in range(i, j)])
        i = j
        t = np.arange(t_arrive, t_end, 0.5)
        gas = np.array([env.gas(float(x), e, n) for x in t])
        recs = search.close_wind(float(t_end)) + search.reading_records(t, e, n, gas)
        records += [{"type": r.type, "t_s": r.t_s, **r.fields} for r in recs]
        if first_err is None:
            first_err = max(math.hypot(*np.subtract(search.wind(float(x)), wind)) for x in t)
        post = search.update(t, np.full(t.size, e), np.full(t.size, n), gas)
    return search, records, first_err, post


def test_history_flown_before_the_first_fit_is_rederived_and_the_estimate_rerun() -> None:
    """The first hover's windows are derived with the configured law, 2x off on this
    airframe (no leg ends in a settled window before it, so nothing to fit): they read the
    wind over 1 m/s wrong. Once a fit is adopted the whole history is re-derived with it (a
    `wind_history` record): every hover window then within 0.15 m/s of the truth, and the
    estimate is the one a fresh run over the same readings in that history gives, which is
    also what the log replays to."""
    from agent.io.measurements import Measurements
    from agent.science.wind import calm_debiased
    from agent.search import Search, estimate, wind_from_log
    from tests.helpers import make_cfg

    cfg = make_cfg(wind={"k": 2 * TRUE.K, "p": TRUE.P, "roll_bias_deg": 0.0})
    wind = (2.0, -1.5)
    search, records, first_err, post = _fly_with_refit(cfg)
    assert first_err > 1.0  # the first hover, as flown
    # the model's wind is the attitude's with its speed debiased for the noise
    sd = cfg.wind.noise_mps
    assert all(np.allclose((r["east_mps"], r["north_mps"]),
                           calm_debiased(r["attitude_east_mps"], r["attitude_north_mps"], sd))
               for r in records if r["type"] == "wind" and r["kind"] != "held")
    redone = [r for r in records if r["type"] == "wind_history"]
    assert redone and redone[0]["max_change_mps"] > cfg.wind.rederive_mps
    hover = [(r["t_start_s"] + r["t_end_s"]) / 2 for r in records
             if r["type"] == "wind" and r["kind"] == "hover"]
    assert max(math.hypot(*np.subtract(search.wind(x), wind)) for x in hover) <= 0.15
    o = search.ogs
    meas = Measurements(t_s=o.t, east_m=o.east, north_m=o.north, gas=o.gas)
    _, fresh = estimate(cfg, meas, search.wind)
    np.testing.assert_allclose(post.log_likelihood, fresh.log_likelihood, rtol=1e-9,
                               atol=1e-9)
    replayed = wind_from_log(records)
    assert replayed is not None
    assert np.allclose([replayed(x) for x in hover], [search.wind(x) for x in hover])
    again, _ = Search.replay(cfg, records)
    np.testing.assert_allclose(again.post.log_likelihood, post.log_likelihood, rtol=1e-9,
                               atol=1e-9)


def test_the_rerun_after_a_refit_keeps_the_flights_coarser_candidates() -> None:
    """On a site over model.online_candidates the flight scores a coarser grid
    (`online_params`); the re-run after a refit must score the same grid, not the full
    one (it did: 16 allowed candidates, 4 x 4 before the refit, 20 x 20 after)."""
    from agent.science.coarse_to_fine import online_params
    from agent.science.ogs import CandidateGrid
    from tests.helpers import make_cfg

    cfg = make_cfg(wind={"k": 2 * TRUE.K, "p": TRUE.P, "roll_bias_deg": 0.0},
                   model={"online_candidates": 16})
    on = online_params(cfg)
    full = CandidateGrid.over(cfg.east_range, cfg.north_range, cfg.model.candidate_spacing_m)
    flown = CandidateGrid.over(on.east_range, on.north_range, on.model.candidate_spacing_m)
    assert flown.east.size * flown.north.size <= 16 < full.east.size * full.north.size
    search, records, _, post = _fly_with_refit(cfg)
    assert any(r["type"] == "wind_history" for r in records)  # the estimate was re-run
    assert post.posterior.shape == (flown.north.size, flown.east.size)


def test_a_trial_step_that_overflows_is_rejected_not_raised() -> None:
    """A Gauss-Newton step can land where a residual computed with math.exp overflows (a
    scripted-vehicle mission ended with internal_error "OverflowError: math range error" in
    the tilt-law fit). Such a step must count as a worse one (more damping), not raise:
    here the first step goes to x ~ 1000, where exp(x) overflows, and the minimum is near
    x = 690 (where 1e-300 exp(x) balances x - 1000)."""
    def fun(x: np.ndarray) -> np.ndarray:
        return np.array([x[0] - 1000.0, 1e-300 * math.exp(x[0])])

    x, _, _ = _lm(fun, np.array([0.0]))
    assert np.isfinite(x).all() and 600.0 < x[0] < 709.0
    assert float(fun(x) @ fun(x)) < float(fun(np.zeros(1)) @ fun(np.zeros(1)))


def test_an_autopilot_wind_of_exactly_zero_is_no_estimate() -> None:
    """ArduCopter without drag fusion sends WIND 0, 0 (an estimator not running): the
    search neither records it as the autopilot's wind nor flags our 2.5 m/s against it;
    a real estimate in the same windows is recorded."""
    from agent.search import Search
    from agent.vehicle.link import Attitude, AutopilotWind, Velocity
    from tests.helpers import make_cfg

    wind = (2.5, 0.0)
    fl = fly([(35.0, 5.0), (35.0, 35.0)], wind=wind, airframe=TRUE, start=(5.0, 5.0),
             att_noise_deg=0.1, seed=3)
    out = {}
    for ap in ((0.0, 0.0), wind):
        search = Search(make_cfg(wind={"k": TRUE.K, "p": TRUE.P, "roll_bias_deg": 0.0}))
        search.add_attitude([(Attitude(float(t), float(r), float(p), float(y)),
                              Velocity(float(t), north_mps=float(vn), east_mps=float(ve),
                                       down_mps=0.0))
                             for t, r, p, y, ve, vn in zip(fl.t, fl.roll, fl.pitch, fl.yaw,
                                                           fl.v_east, fl.v_north, strict=True)])
        search.add_autopilot_wind([AutopilotWind(float(t), *ap) for t in fl.t[::10]])
        out[ap] = [r for r in search.close_wind(float(fl.t[-1]) + 1.0)
                   if r.type in ("wind", "event")]
    zero, real = out[(0.0, 0.0)], out[wind]
    assert zero and all(r.fields.get("autopilot") is None for r in zero if r.type == "wind")
    assert not [r for r in zero if r.type == "event"]
    assert any(r.fields.get("autopilot") is not None for r in real if r.type == "wind")
