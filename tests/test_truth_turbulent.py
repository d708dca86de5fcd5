"""Physics tests of the harness's ground truth (sim_harness.truth.turbulent.TurbulentPlume)
and its kernels: the numba kernels against their numpy reference, the turbulence's
statistics, mass, and BFECC's freedom from numerical diffusion at any wind angle, measured
against the agent's exact-transport model. Observed figures are in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.science.fluid import Grid, UniformWindPlume, choose_dt
from sim_harness.truth import turbulent_kernels as nk
from sim_harness.truth import turbulent_reference as rk
from sim_harness.truth.turbulent import TurbulentPlume
from tests.fields import moments, rel_error


def test_the_truth_imports_nothing_of_the_agents_model():
    """A truth shares no code with the model it tests (a bug in a shared kernel would cancel
    out): the turbulent truth's modules import no agent module at all."""
    import ast
    from pathlib import Path

    import sim_harness.truth as pkg

    for path in Path(pkg.__file__).parent.glob("turbulent*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.split(".")[0] == "agent" for n in names), (path.name, names)
    assert not any(c.__module__.startswith("agent") for c in TurbulentPlume.__mro__)


def test_backends_agree_kernels():
    rng = np.random.default_rng(1)
    shape = (22, 27)
    d0, u, v, p0 = (rng.standard_normal(shape) for _ in range(4))
    for k in (nk, rk):
        k.set_bnd(1, u)
        k.set_bnd(1, v)
    outs = {}
    for name, k in (("n", nk), ("r", rk)):
        d = np.zeros(shape)
        k.advect(0, d, d0, 3.0 * u, 3.0 * v, 0.7)
        db = np.zeros(shape)
        k.advect_bfecc(0, db, np.abs(d0), 3.0 * u, 3.0 * v, 0.7, np.zeros(shape),
                       np.zeros(shape))
        # limiter on cell-centre lines too (integer displacements: 1- and 2-cell stencils)
        dl = np.zeros(shape)
        k.advect_limited(1, dl, 2.0 * d0, d0, np.round(3.0 * u), 0.0 * v, 1.0)
        uu, vv, p = u.copy(), v.copy(), p0.copy()
        k.project(uu, vv, p, np.zeros(shape), np.zeros(shape), 0.5, 25)
        outs[name] = (d, uu, vv, p, db, dl)
    for a, b in zip(outs["n"], outs["r"], strict=True):
        assert rel_error(a, b) < 1e-12
    # the BFECC kernels are bit-identical (same operation order)
    assert np.array_equal(outs["n"][4], outs["r"][4])
    assert np.array_equal(outs["n"][5], outs["r"][5])


def test_bad_density_advection_is_refused():
    with pytest.raises(ValueError, match="density_advection"):
        TurbulentPlume(Grid(40, 30, 1.0, -20.0, -15.0), 0.0, 0.0, 1.0, 0.5, 0.3,
                       density_advection="maccormack")


@pytest.mark.parametrize("scheme", ["bfecc", "semi_lagrangian"])
def test_backends_agree_turbulent(scheme):
    g = Grid(48, 36, 1.0, -24.0, -18.0)
    sims = [TurbulentPlume(g, -15.0, 0.0, 1.0, 0.5, 0.25, backend=be, seed=4,
                           density_advection=scheme)
            for be in ("numba", "reference")]
    for sim in sims:
        sim.advance_to(5.0, lambda t: (2.0, 0.5))
    assert rel_error(sims[0].field(), sims[1].field()) < 1e-10  # observed: bit-identical
    assert rel_error(sims[0].velocity()[0], sims[1].velocity()[0]) < 1e-10


# ---------------------------------------------------------------- turbulent ground truth

TURB_GRID = Grid(110, 70, 1.0, -55.0, -35.0)


def test_turbulent_plume_physics():
    q, wind, src = 1.0, (2.0, 0.8), (-40.0, -8.0)
    sim = TurbulentPlume(TURB_GRID, *src, q, 0.5, 0.25, seed=1)  # BFECC density advection
    sim.advance_to(24.0, lambda t: wind)
    c = sim.field()
    assert np.all(np.isfinite(c))
    assert c.min() >= 0.0  # exactly: the limited BFECC step and the Jacobi sweeps keep c >= 0
    # neither the limiter nor semi-Lagrangian steps where u' keeps residual divergence are
    # conservative: tolerance 1%, observed |error| <= 0.30% over seeds 1..5 (semi-Lagrangian
    # advection: <= 0.64%)
    m, ce, cn, _, _ = moments(c, TURB_GRID)
    assert abs(m / (q * sim.t_s) - 1) < 0.01
    # the mean axis follows the wind: bearing of the centroid from the source within 8 deg
    # (observed <= 1.8 deg over seeds 1..5)
    ang = math.degrees(math.atan2(cn - src[1], ce - src[0]) - math.atan2(wind[1], wind[0]))
    assert abs(ang) < 8.0, ang
    # the perturbation has the requested order of magnitude (rms 0.3 m/s nominal;
    # observed 0.23..0.30 over seeds 1..5, after viscosity and numerical diffusion)
    ue, un = sim.velocity()
    assert 0.1 < np.std(ue) < 0.35 and 0.1 < np.std(un) < 0.35
    assert abs(ue.mean() - wind[0]) < 0.15 and abs(un.mean() - wind[1]) < 0.15
    # patchy: not the smooth deterministic plume (observed max difference 11..26% of peak)
    ref = UniformWindPlume(TURB_GRID, *src, q, 0.5, 0.25)
    ref.advance_to(24.0, lambda t: wind)
    assert np.abs(c - ref.field()).max() > 0.1 * c.max()


@pytest.mark.parametrize("scheme", ["bfecc", "semi_lagrangian"])
def test_turbulent_plume_without_turbulence_matches_model_centroid(scheme):
    q, src = 1.0, (-40.0, -8.0)

    def wind(t: float) -> tuple[float, float]:
        return 2.0, 0.6 + 0.3 * math.sin(t / 4)

    tp = TurbulentPlume(TURB_GRID, *src, q, 0.5, 0.25, turbulence_mps=0.0,
                        density_advection=scheme)
    up = UniformWindPlume(TURB_GRID, *src, q, 0.5, 0.25)
    tp.advance_to(20.0, wind)
    up.advance_to(20.0, wind)
    mt, cet, cnt, vet, vnt = moments(tp.field(), TURB_GRID)
    mu, ceu, cnu, veu, vnu = moments(up.field(), TURB_GRID)
    # centroid within 0.2 cell (observed: semi-Lagrangian 3e-7 cell, bilinear advection by a
    # uniform velocity keeps the first moment; BFECC 0.046 cell, from its limiter)
    assert math.hypot(cet - ceu, cnt - cnu) < 0.2 * TURB_GRID.cell_m
    if scheme == "semi_lagrangian":
        # mass conserved in a uniform flow to 1e-6 (observed 8e-9: a little numerical
        # diffusion reaches the edges); numerical diffusion widens the plume (observed
        # +6.9% along the east axis, +17% along the north axis)
        assert abs(mt / mu - 1) < 1e-6
        assert vet > 1.03 * veu and vnt > 1.1 * vnu
    else:
        # the limiter clips the sharp plume next to the source: mass within 3e-3 (observed
        # -7.3e-4); no numerical widening: both variances within 1% of the exact-transport
        # model (observed -0.10% east, -0.04% north)
        assert abs(mt / mu - 1) < 3e-3
        assert abs(vet / veu - 1) < 0.01 and abs(vnt / vnu - 1) < 0.01


# ---------------------------------------------------------------- BFECC density advection

def _puff_field(n: int, centre: float, sigma_cells: float) -> np.ndarray:
    jj, ii = np.mgrid[0:n + 2, 0:n + 2].astype(float)
    x = np.exp(-((ii - centre) ** 2 + (jj - centre) ** 2) / (2 * sigma_cells**2))
    rk.set_bnd(0, x)
    return x


def _cell_moments(x: np.ndarray) -> tuple[float, float, float, float, float]:
    """(mass, centroid i, centroid j, var i, var j) of the interior, in cell units."""
    c = x[1:-1, 1:-1]
    jj, ii = np.mgrid[1:x.shape[0] - 1, 1:x.shape[1] - 1].astype(float)
    m = c.sum()
    ci, cj = (c * ii).sum() / m, (c * jj).sum() / m
    return m, ci, cj, (c * (ii - ci) ** 2).sum() / m, (c * (jj - cj) ** 2).sum() / m


@pytest.mark.parametrize("vel", [(1.5, 1.5), (2.1, 0.0), (2.0, -0.9)])
def test_bfecc_kernel_advects_a_puff_without_numerical_diffusion(vel):
    """Pure advection (no D) of a Gaussian puff, sigma = 3 cells, 50 steps in a uniform flow.

    Semi-Lagrangian: each step adds exactly f(1-f) cell^2 of variance per axis (f = the
    sub-cell fraction moved: 0.3 / 0.42 / 0.4 and 0.18 here): 7.4..12.2 cell^2 in total.
    BFECC: observed <= 0.25 cell^2 (tolerance 0.1 of the semi-Lagrangian growth, or 1e-12
    for an axis without motion, where it is exact), peak kept at >= 0.88 (SL 0.46..0.65),
    centroid moved by the flow within 0.05 cell (observed <= 0.008), mass within 3%
    (observed: -0.2..-1.8%, the limiter clips the peak), no new extrema."""
    n, dtoh, steps = 80, 0.2, 50
    x0 = _puff_field(n, 30.0, 3.0)
    u = np.full_like(x0, vel[0])
    v = np.full_like(x0, vel[1])
    m0, ci0, cj0, vi0, vj0 = _cell_moments(x0)
    res = {}
    for scheme in ("semi_lagrangian", "bfecc"):
        a, b = x0.copy(), np.zeros_like(x0)
        w1, w2 = np.zeros_like(x0), np.zeros_like(x0)
        for _ in range(steps):
            if scheme == "bfecc":
                nk.advect_bfecc(0, b, a, u, v, dtoh, w1, w2)
            else:
                nk.advect(0, b, a, u, v, dtoh)
            assert b.min() >= 0.0 and b.max() <= a.max()
            a, b = b, a
        res[scheme] = (_cell_moments(a), a.max())
    for axis, w in enumerate(vel):
        f = (abs(w) * dtoh) % 1.0
        sl_growth = steps * f * (1 - f)
        (_, *sl), _ = res["semi_lagrangian"]
        assert abs(sl[2 + axis] - (vi0, vj0)[axis] - sl_growth) < 1e-3 * sl_growth + 1e-9
        (m, ci, cj, vi, vj), peak = res["bfecc"]
        growth = (vi, vj)[axis] - (vi0, vj0)[axis]
        assert abs(growth) <= max(0.1 * sl_growth, 1e-12), (axis, growth, sl_growth)
        moved = (ci - ci0, cj - cj0)[axis]
        assert abs(moved - steps * dtoh * w) < 0.05
    assert res["bfecc"][1] > 0.85 > res["semi_lagrangian"][1]
    assert abs(res["bfecc"][0][0] / m0 - 1) < 0.03


# Steady plume in a constant wind of 2.5 m/s, 1 m cells, D = 1 m^2/s, no turbulence, at 0 and
# 45 deg to the grid; crosswind variance on lines 8 and 16 m downwind, time-averaged over
# 10 s, against the exact-transport UniformWindPlume at D in PLUME_DS (interpolated in D).
PLUME_U, PLUME_D, PLUME_X, PLUME_HALFW = 2.5, 1.0, (8.0, 16.0), 16.0
PLUME_DS = np.array([0.7, 1.0, 1.4, 2.0])


def _plume_setup(theta_deg: float):
    th = math.radians(theta_deg)
    cs, sn = math.cos(th), math.sin(th)
    up, down = 5.0, 8.0  # m of domain upwind of the source and beyond the far line
    length = up + max(PLUME_X) + down
    grid = Grid(math.ceil(length * abs(cs) + 2 * PLUME_HALFW * abs(sn)),
                math.ceil(length * abs(sn) + 2 * PLUME_HALFW * abs(cs)), 1.0)
    src = (up * cs + PLUME_HALFW * sn + 0.5, up * sn + PLUME_HALFW * cs + 0.5)
    eta = np.arange(-PLUME_HALFW + 1.0, PLUME_HALFW - 1.0 + 1e-9, 0.25)  # crosswind (m)
    lines = [(src[0] + x * cs - eta * sn, src[1] + x * sn + eta * cs) for x in PLUME_X]
    return grid, src, (PLUME_U * cs, PLUME_U * sn), eta, lines


def _crosswind_variance(sim, wind, eta, lines) -> np.ndarray:
    """Crosswind variance (m^2) of the time-averaged profile on each line: 20 s of spin-up
    (steady from ~8 s), then 60 steps (10 s) of averaging, which also averages the
    model's sub-cell frame offset."""
    sim.advance_to(20.0, lambda t: wind)
    acc = np.zeros((len(lines), eta.size))
    for _ in range(60):
        sim.step(*wind)
        for k, (le, ln) in enumerate(lines):
            acc[k] += sim.sample(le, ln)
    m0 = np.trapezoid(acc, eta, axis=1)
    mu = np.trapezoid(acc * eta, eta, axis=1) / m0
    return np.trapezoid(acc * (eta[None, :] - mu[:, None]) ** 2, eta, axis=1) / m0


@pytest.mark.parametrize("theta", [0.0, 45.0])
def test_truth_plume_width_matches_model_at_any_wind_angle(theta):
    """D_match (the model's D with the truth's crosswind variance) of the BFECC truth is the
    stated D whatever the wind's angle to the grid; semi-Lagrangian's is not.

    Observed D_match at 8 / 16 m: BFECC 1.004 / 1.002 at 0 deg, 0.960 / 0.980 at 45 deg
    (22.5 and 30 deg: 0.99..1.00); semi-Lagrangian 1.057 / 1.031 at 0 deg (no crosswind
    numerical diffusion along a grid axis), 1.567 / 1.610 at 45 deg (f(1-f) cell^2/(2 dt)
    = 0.62 m^2/s expected). Tolerances: BFECC within 10% of D at both distances and
    angles; semi-Lagrangian at 45 deg above 1.3 D (so the test discriminates).
    """
    grid, src, wind, eta, lines = _plume_setup(theta)
    dt = choose_dt(grid.cell_m, PLUME_D, PLUME_U + 0.5)  # 1/6 s, as in the harness
    model = np.array([
        _crosswind_variance(UniformWindPlume(grid, *src, 1.0, d, dt), wind, eta, lines)
        for d in PLUME_DS
    ])
    assert np.all(np.diff(model, axis=0) > 0)  # variance increases with D: invertible
    d_match = {}
    for scheme in ("bfecc", "semi_lagrangian"):
        truth = TurbulentPlume(grid, *src, 1.0, PLUME_D, dt, turbulence_mps=0.0,
                               density_advection=scheme)
        var = _crosswind_variance(truth, wind, eta, lines)
        d_match[scheme] = [float(np.interp(var[k], model[:, k], PLUME_DS))
                           for k in range(len(PLUME_X))]
        assert truth.field().min() >= 0.0
    for dm in d_match["bfecc"]:
        assert abs(dm / PLUME_D - 1) < 0.10, d_match
    if theta == 45.0:
        assert min(d_match["semi_lagrangian"]) > 1.3 * PLUME_D, d_match


@pytest.mark.parametrize("theta", [0.0, 45.0, 200.0])
def test_bfecc_truth_is_non_negative_and_keeps_mass(theta):
    """Source 22 m upwind of the centre of an 80 m square, 2.5 m/s, D = 1 m^2/s, 16 s: the
    plume stays inside (edge values < 1e-3 of the peak), so mass = q*t but for the scheme.
    Observed mass error: no turbulence -1.6e-3 (0 deg: the sharp crosswind profile is
    clipped), +9e-5 (45 deg), +1e-6 (200 deg); turbulence 0.3 m/s, seeds 1..3: |error|
    <= 2.4e-3 (semi-Lagrangian: up to 1.3e-2). Tolerances 4e-3 and 1%. c >= 0 exactly."""
    g = Grid(80, 80, 1.0, -40.0, -40.0)
    dt = choose_dt(1.0, 1.0, 3.0)
    th = math.radians(theta)
    wind = (2.5 * math.cos(th), 2.5 * math.sin(th))
    src = (-22.0 * math.cos(th), -22.0 * math.sin(th))
    for turb, seeds, tol in ((0.0, (0,), 4e-3), (0.3, (1, 2, 3), 0.01)):
        for seed in seeds:
            sim = TurbulentPlume(g, *src, 1.0, 1.0, dt, turbulence_mps=turb, seed=seed)
            sim.advance_to(16.0, lambda t: wind)
            c = sim.field()
            assert c.min() >= 0.0
            edge = max(c[0].max(), c[-1].max(), c[:, 0].max(), c[:, -1].max())
            assert edge < 1e-3 * c.max()
            assert abs(sim.mass() / sim.t_s - 1) < tol, (turb, seed, sim.mass() / sim.t_s)
