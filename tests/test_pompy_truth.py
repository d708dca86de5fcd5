"""The pompy truth plume (sim_harness.truth.pompy_plume): pompy's own model, wrapped.

Checked against physics and pompy itself: the vectorised update against pompy's own
per-puff update, transport downwind, the mass balance of pompy's releases, readings at the
sensor's height (the 3-D Gaussian puff formula), following a change of the mean wind,
the scale rule of issue 20, determinism per seed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from sim_harness.scenario import (
    PlumeTruth,
    Scenario,
    SourceCfg,
    TruthEnvironment,
    WindSchedule,
    load_scenario,
)
from sim_harness.truth.pompy_plume import POMPY_SCALE, PompyParams, PompyPlume
from sim_harness.truth.pompy_scale import derive_scale, source_wind_deviation

SITE = ((0.0, 60.0), (0.0, 40.0))


def _const(we: float, wn: float):
    return lambda t: (we, wn)


def test_vectorised_update_is_pompys_own_update():
    wind = _const(1.5, -0.5)
    a = PompyPlume(*SITE, 20.0, 20.0, 100.0, seed=4, exact=True)
    b = PompyPlume(*SITE, 20.0, 20.0, 100.0, seed=4)
    for t in (5.0, 20.0):
        a.advance_to(t, wind)
        b.advance_to(t, wind)
        assert a.n_released == b.n_released > 0
        np.testing.assert_allclose(b.puff_array(), a.puff_array(), rtol=0, atol=1e-9)
    pe, pn = np.meshgrid(np.linspace(15, 45, 7), np.linspace(10, 30, 5))
    np.testing.assert_allclose(b.sample(pe, pn), a.sample(pe, pn), rtol=1e-9, atol=1e-12)


def test_plume_is_carried_downwind_under_a_constant_wind():
    # mean wind toward north-east at 2 m/s; time-averaged readings' centroid downwind
    d = np.array([1.0, 1.0]) / math.sqrt(2)
    p = PompyPlume(*SITE, 20.0, 15.0, 100.0, seed=2)
    ee, nn = np.meshgrid(np.arange(0.5, 60, 1.0), np.arange(0.5, 40, 1.0))
    p.advance_to(20.0, _const(*(2 * d)))
    acc = np.zeros(ee.shape)
    for t in np.arange(21.0, 61.0, 1.0):
        p.advance_to(t, _const(*(2 * d)))
        acc += p.sample(ee, nn)
    w = acc / acc.sum()
    ce, cn = (w * ee).sum() - 20.0, (w * nn).sum() - 15.0
    along, across = ce * d[0] + cn * d[1], -ce * d[1] + cn * d[0]
    assert along > 5.0  # carried downwind
    assert abs(across) < 0.3 * along  # roughly along the mean wind (pompy's own field varies)


def test_mass_released_is_rate_times_time_and_is_conserved():
    q, rate, t_end = 250.0, 10.0, 120.0
    p = PompyPlume(*SITE, 10.0, 20.0, q, params=PompyParams(puff_release_rate=rate), seed=7)
    p.advance_to(t_end, _const(2.5, 0.0))
    n_expected = rate * t_end
    assert abs(p.n_released - n_expected) < 4 * math.sqrt(n_expected)  # Poisson releases
    assert p.mass_released == pytest.approx(p.n_released * q / rate)
    assert p.mass_left > 0  # puffs have left at the downwind edge (10 m + 40 m margin)
    assert p.mass() + p.mass_left == pytest.approx(p.mass_released)
    assert p.mass() == pytest.approx(p.n_puffs * q / rate)


def test_readings_are_the_3d_gaussian_puffs_at_the_sensor_height():
    for h in (0.0, 1.5):
        params = PompyParams(sensor_height_m=h)
        p = PompyPlume(*SITE, 20.0, 20.0, 100.0, params=params, seed=3)
        p.advance_to(15.0, _const(2.0, 0.0))
        pa = p.puff_array()
        assert np.std(pa[:, 2]) > 0.05  # puffs wander vertically (pompy's model_z_disp)
        pe, pn = np.array([22.0, 25.0, 30.0]), np.array([20.0, 20.5, 19.0])
        d2 = ((pe[:, None] - pa[:, 0]) ** 2 + (pn[:, None] - pa[:, 1]) ** 2
              + (h - pa[:, 2]) ** 2)
        m = 100.0 / params.puff_release_rate
        want = POMPY_SCALE * (m / (2 * math.pi) ** 1.5 / pa[:, 3] ** 1.5
                              * np.exp(-d2 / (2 * pa[:, 3]))).sum(1)
        np.testing.assert_allclose(p.sample(pe, pn), want, rtol=1e-12)
        assert want.max() > 0
    assert PompyPlume(*SITE, 20.0, 20.0, 1.0).sample(-50.0, 0.0) == 0.0  # outside the region


def test_the_wind_field_follows_a_change_of_the_mean_wind():
    params = PompyParams(noise_gain=0.5)
    p = PompyPlume(*SITE, 30.0, 20.0, 10.0, params=params, seed=5)

    def wind(t):
        return (2.5, 0.0) if t < 60.0 else (0.0, 2.5)

    p.advance_to(60.0, wind)
    assert p.wind_at(30.0, 20.0)[0] > 1.5
    got = []
    for t in np.arange(75.0, 120.0, 1.0):
        p.advance_to(t, wind)
        got.append(p.wind_at(30.0, 20.0))
    u, v = np.mean(got, axis=0)
    assert abs(u) < 0.5 and abs(v - 2.5) < 0.5


def test_wind_at_the_source_differs_from_the_mean_as_issue_20_measured():
    # relax_s (3 s) was chosen on seeds 0-3; checked here on seeds 10, 11
    rms, peak = source_wind_deviation(seeds=(10, 11), duration_s=300.0, spinup_s=60.0)
    assert 0.25 <= rms <= 0.8 and peak <= 4.0


def test_scale_rule_reproduced():
    # POMPY_SCALE: readings 2-5 m from the source have the filament truth's 99th percentile
    assert derive_scale() == pytest.approx(POMPY_SCALE, rel=1e-6)


def test_deterministic_per_seed_and_scenario_wiring(tmp_path):
    path = tmp_path / "sc.yaml"
    path.write_text(yaml.safe_dump({
        "seed": 3, "source": {"east_m": 30, "north_m": 20, "release_rate": 500},
        "wind": {"kind": "constant", "speed_mps": 2.5, "toward_deg": 270},
        "plume": {"kind": "pompy", "spinup_s": 30,
                  "pompy": {"centre_rel_diff_scale": 0.5, "noise_gain": 1.0}}}))
    sc = load_scenario(path)
    assert sc.plume.pompy.centre_rel_diff_scale == 0.5 and sc.plume.pompy.noise_gain == 1.0

    def readings(sc):
        env = TruthEnvironment(sc, *SITE)
        assert isinstance(env.plume, PompyPlume)
        return [env.gas(float(t), 26.0, 20.0) for t in np.arange(0.5, 20.0, 0.5)]

    a, b = readings(sc), readings(sc)
    assert a == b
    assert readings(sc.replace(seed=4)) != a
    assert max(a) > sc.sensor.ambient + 10  # the plume is met 4 m from the source


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="pompy"):
        PompyPlume(*SITE, 20.0, 20.0, 1.0, params=PompyParams(dt_s=0.0))
    sc = Scenario(source=SourceCfg(20.0, 20.0, 1.0), wind=WindSchedule(kind="none"),
                  plume=PlumeTruth(kind="pompy", spinup_s=5.0))
    assert TruthEnvironment(sc, *SITE).concentration(1.0, [20.5], [20.0])[0] >= 0.0


def test_the_pompy_scenario_file_is_the_default_pompy_truth():
    sc = load_scenario(Path(__file__).parents[1] / "configs" / "scenario_pompy.yaml")
    assert sc.plume.kind == "pompy" and sc.plume.pompy == PompyParams()


def test_parameters_from_the_command_line(capsys):
    from sim_harness.evaluate import main as evaluate
    from sim_harness.truth.pompy_plume import params_from_text

    p = params_from_text("centre_rel_diff_scale=0.5, puff_spread_rate=0.05,model_z_disp=false")
    assert p == PompyParams(centre_rel_diff_scale=0.5, puff_spread_rate=0.05,
                            model_z_disp=False)
    assert params_from_text("") == PompyParams()
    for bad in ("spread=1", "noise_gain", "n_grid=x"):
        with pytest.raises(ValueError, match="--pompy"):
            params_from_text(bad)
    with pytest.raises(SystemExit) as e:
        evaluate(["--truth", "pompy", "--pompy", "spread=1"])
    assert e.value.code == 2 and "centre_rel_diff_scale" in capsys.readouterr().err
