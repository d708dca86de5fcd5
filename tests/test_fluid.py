"""Physics tests of the agent's stable-fluids model (agent.science.fluid), against analytic
solutions; the harness's ground truth is tested in test_truth_turbulent.

Tolerances are stated per test; the observed errors (recorded when the tests were written)
are in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from agent.science import fluid_kernels as nk
from agent.science import fluid_reference as rk
from agent.science.fluid import (
    Grid,
    UniformWindPlume,
    choose_dt,
    diffusion_sweeps,
    explicit_substeps,
)
from tests.fields import gaussian, moments, rel_error

PUFF_GRID = Grid(140, 140, 0.5, -35.0, -35.0)
PUFF_D, PUFF_SIGMA0, PUFF_T = 0.5, 3.0, 16.0


def _tv_wind(t: float) -> tuple[float, float]:
    w = 2 * math.pi / 8.0
    return 0.8 + 0.4 * math.sin(w * t), 0.6 * math.cos(w * t)


@pytest.mark.parametrize("diffusion", ["explicit", "implicit"])
@pytest.mark.parametrize("wind", [(1.0, 0.0), (0.7, -0.7), (-0.3, 1.1), "varying"])
def test_puff_moves_with_wind_and_spreads_as_2Dt(wind, diffusion):
    g, D, s0 = PUFF_GRID, PUFF_D, PUFF_SIGMA0
    fn = _tv_wind if wind == "varying" else (lambda t: wind)
    dt = choose_dt(g.cell_m, D, 1.2)
    # expected displacement: the model's claim is exact transport of the per-step wind
    # (midpoint rule); also compared with the true integral of the wind below
    n_steps = math.floor(PUFF_T / dt + 0.5)
    mids = (np.arange(n_steps) + 0.5) * dt
    w_mid = np.array([fn(t) for t in mids])
    disp = w_mid.sum(axis=0) * dt
    e0, n0 = -disp[0] / 2, -disp[1] / 2
    sim = UniformWindPlume(g, 0.0, 0.0, 0.0, D, dt, diffusion=diffusion)
    sim.set_field(gaussian(g, e0, n0, s0))
    m0 = sim.mass()
    assert sim.advance_to(PUFF_T, fn) == n_steps
    t = sim.t_s
    m, ce, cn, ve, vn = moments(sim.field(), g)
    # mass: conserved (puff > 4 sigma from the edges); observed < 2e-7
    assert abs(m / m0 - 1) < 1e-6
    # centroid: exact transport; tolerance 0.01 cell, observed < 1e-5 cell
    assert abs(ce - (e0 + disp[0])) < 0.01 * g.cell_m
    assert abs(cn - (n0 + disp[1])) < 0.01 * g.cell_m
    if wind == "varying":
        w = 2 * math.pi / 8.0
        exact = (0.8 * t + 0.4 / w * (1 - math.cos(w * t)), 0.6 / w * math.sin(w * t))
        assert np.allclose(disp, exact, atol=0.05 * g.cell_m)  # midpoint rule, O(dt^2)
    # variance: either scheme adds exactly 2*D*dt per step; the bilinear read of field()
    # adds f(1-f) cell^2 per axis (f = sub-cell frame offset). Tolerance 1e-3 cell^2 with
    # that term (observed < 5e-4), and 2% of the variance without it (observed < 0.25%).
    s2 = s0**2 + 2 * D * t
    h = g.cell_m
    for var, r in ((ve, sim.offset_m[0]), (vn, sim.offset_m[1])):
        f = (r / h) % 1.0
        assert abs(var - s2 - f * (1 - f) * h**2) < 1e-3 * h**2
        assert abs(var / s2 - 1) < 0.02
    # peak vs the analytic Gaussian 1/(2 pi s^2): tolerance 1.5%; observed +0.44..0.52%
    # (first-order backward-Euler time error, O(D^2 t dt / s^4))
    peak = sim.sample(np.array(e0 + disp[0]), np.array(n0 + disp[1]))
    assert abs(peak / (1 / (2 * np.pi * s2)) - 1) < 0.015


@pytest.mark.parametrize("diffusion", ["explicit", "implicit"])
def test_diffusion_variance_growth_is_exact_per_step(diffusion):
    """No wind, so no read smoothing: variance grows by 2*D*dt per step (observed error
    6e-8 relative implicit, from the 1e-8 solve tolerance; explicit: rounding; tolerance
    1e-6)."""
    g = Grid(80, 80, 1.0, -40.0, -40.0)
    sim = UniformWindPlume(g, 0.0, 0.0, 0.0, 2.0, 0.4, diffusion=diffusion)  # a = 0.8
    sim.set_field(gaussian(g, 0.3, -0.2, 4.0))
    _, ce0, cn0, ve0, vn0 = moments(sim.field(), g)
    for _ in range(10):
        sim.step(0.0, 0.0)
    _, ce, cn, ve, vn = moments(sim.field(), g)
    growth = 2 * 2.0 * 0.4 * 10
    assert abs(ve - ve0 - growth) < 1e-6 * growth
    assert abs(vn - vn0 - growth) < 1e-6 * growth
    # centroid fixed to the solve tolerance (1e-8 relative per cell): observed 6e-9 m
    assert abs(ce - ce0) < 1e-7 and abs(cn - cn0) < 1e-7


def test_diffusion_sweeps_reach_the_tolerance():
    """The a-priori sweep count meets max|x - x*| <= tol*max|x0| against a direct solve."""
    ny, nx = 30, 40
    rng = np.random.default_rng(3)
    x0 = np.zeros((ny + 2, nx + 2))
    x0[1:-1, 1:-1] = rng.random((ny, nx))

    def lap(n: int) -> sp.spmatrix:
        return sp.diags([np.ones(n - 1), -2 * np.ones(n), np.ones(n - 1)], [-1, 0, 1])

    lap2 = sp.kronsum(lap(nx), lap(ny))  # 5-point Laplacian, Dirichlet 0 outside
    for a, tol in ((0.1, 1e-8), (1.0, 1e-8), (3.0, 1e-6)):
        exact = spla.spsolve((sp.identity(nx * ny) - a * lap2).tocsc(), x0[1:-1, 1:-1].ravel())
        x = np.zeros_like(x0)
        nk.diffuse(0, x, x0, a, np.zeros_like(x0), diffusion_sweeps(a, tol))
        assert np.abs(x[1:-1, 1:-1].ravel() - exact).max() <= tol * x0.max()
    assert diffusion_sweeps(0.1) == 16 and diffusion_sweeps(1.0) == 86
    assert diffusion_sweeps(0.0) == 0


def test_choose_dt_limits():
    assert choose_dt(1.0, 1.0, 2.0) == pytest.approx(0.25)  # courant 0.5 cell
    assert choose_dt(1.0, 4.0, 0.1) == pytest.approx(0.25)  # D*dt/cell^2 <= 1
    assert choose_dt(1.0, 0.0, 0.0) == 1.0


MASS_GRID = Grid(100, 60, 1.0, -50.0, -30.0)


def test_mass_balance_with_source():
    q, t_end = 2.5, 25.0
    sim = UniformWindPlume(MASS_GRID, -35.3, 0.4, q, 0.5, 0.2)
    sim.advance_to(t_end, lambda t: (1.5 + 0.3 * math.sin(t / 3), 0.3 * math.cos(t / 2)))
    # tolerance 1e-6 relative; observed 2e-9 (splat weights sum to 1, Jacobi sweeps from
    # x = x0 conserve interior mass exactly; the far tails touch the open edges)
    assert abs(sim.mass() / (q * sim.t_s) - 1) < 1e-6
    assert sim.field().min() >= -1e-15


def test_puff_leaving_domain_loses_mass_through_open_edge():
    g = MASS_GRID
    sim = UniformWindPlume(g, 0.0, 0.0, 0.0, 0.3, 0.25)
    sim.set_field(gaussian(g, 30.0, 0.0, 3.0))
    masses = [sim.mass()]
    w = 2.0
    for k in range(1, 101):
        sim.step(w, 0.0)
        masses.append(sim.mass())
        if k in (10, 20, 30):
            # advection-dominated: the mass left inside ~ the free Gaussian mass west of the
            # edge; tolerance 0.02 of the initial mass, observed < 0.004
            s = math.sqrt(9.0 + 2 * 0.3 * sim.t_s)
            inside = 0.5 * (1 + math.erf((50.0 - 30.0 - w * sim.t_s) / (s * math.sqrt(2))))
            assert abs(masses[-1] / masses[0] - inside) < 0.02
    assert np.all(np.diff(masses) <= 1e-15)
    assert masses[-1] < 1e-4 * masses[0]


def test_shift_invariance_of_source_position():
    """Field of a source at l+dl == field of a source at l read at s-dl (OGS's premise)."""
    g = Grid(120, 80, 1.0, -60.0, -40.0)

    def wind(t: float) -> tuple[float, float]:
        return 1.2 + 0.3 * math.sin(t / 4), 0.5

    l0, dl = np.array([-40.0, -15.0]), np.array([7.3, 4.6])  # dl not a multiple of the cell
    a = UniformWindPlume(g, *l0, 1.0, 0.5, 0.25)
    b = UniformWindPlume(g, *(l0 + dl), 1.0, 0.5, 0.25)
    a.advance_to(30.0, wind)
    b.advance_to(30.0, wind)
    e, n = np.meshgrid(np.linspace(-35, 20, 56), np.linspace(-15, 15, 31))
    dist = np.hypot(e - l0[0] - dl[0], n - l0[1] - dl[1])
    cb = b.sample(e, n)
    ca = a.sample(e - dl[0], n - dl[1])
    # The bilinear splat is exact to first order only: its variance f(1-f) cell^2 depends on
    # the sub-cell position f, which matters where the plume is narrow (next to the source).
    # Tolerance, as a fraction of the plume maximum: 5% beyond 4 m from the source (observed
    # 3.6%), 1% beyond 10 m (observed 0.7%); within 1 m the difference reaches ~20%.
    err = np.abs(cb - ca) / cb.max()
    assert err[dist > 4.0].max() < 0.05
    assert err[dist > 10.0].max() < 0.01
    # and the OGS read gives the same numbers as the plain read
    m = a.sample_shifted(e.ravel(), n.ravel(), np.array([dl[0]]), np.array([dl[1]]))
    assert np.allclose(m[:, 0], ca.ravel(), rtol=1e-12, atol=1e-15 * ca.max())


def test_grid_convergence():
    """Plume at cell 2, 1, 0.5 m (dt ~ cell): the differences at fixed points shrink."""
    pts_e = np.array([-14.0, -10.0, -6.0, -10.0, -6.0, 0.0])
    pts_n = np.array([1.0, 2.5, 3.0, 0.5, 5.5, 4.5])
    vals = []
    for h in (2.0, 1.0, 0.5):
        g = Grid.centred(0.0, 0.0, 64.0, 32.0, h)
        sim = UniformWindPlume(g, -20.0, 0.0, 1.0, 1.0, h / 4)
        sim.advance_to(20.0, lambda t: (2.0, 0.5))
        vals.append(sim.sample(pts_e, pts_n))
    d1 = np.abs(vals[0] - vals[1]).max()
    d2 = np.abs(vals[1] - vals[2]).max()
    order = math.log2(d1 / d2)
    # observed: d1 = 6.0e-3, d2 = 6.1e-4 (0.8% of the plume), order 3.3; adding 0.25 m gives
    # d3 = 1.1e-4, order 2.5: tending to 2 (near steady state the backward-Euler time error
    # fades and the midpoint emission is second order). Required > 1.
    assert order > 1.0, (d1, d2, order)
    assert d2 < 0.02 * np.abs(vals[2]).max()


def _continuous_release(e: float, n: float, src, wind, d: float, t: float) -> float:
    """Free-space point source of unit rate since t=0 in a steady wind: the time integral
    of 2-D Gaussian puffs, c = int_0^t exp(-|x - s - w tau|^2 / (4 D tau)) / (4 pi D tau)."""
    from scipy.integrate import quad

    def puff(tau: float) -> float:
        r2 = (e - src[0] - wind[0] * tau) ** 2 + (n - src[1] - wind[1] * tau) ** 2
        return math.exp(-r2 / (4 * d * tau)) / (4 * math.pi * d * tau) if tau > 0 else 0.0

    return quad(puff, 0.0, t, limit=200, points=[0.5, 2.0, 5.0])[0]


@pytest.mark.parametrize("diffusion", ["explicit", "implicit"])
def test_continuous_release_matches_analytic_plume(diffusion):
    """A leak in a steady wind vs the analytic plume (time integral of Gaussian puffs),
    1 m cells, dt 0.25 s, at points 6-20 m downwind. Tolerance 4%; observed: explicit
    -2.8..-0.2%, implicit -0.7..+1.0%. (Emitting after the whole step's explicit diffusion,
    instead of halfway through it, gave -5.7% at the nearest point.)"""
    g = Grid.centred(0.0, 0.0, 64.0, 64.0, 1.0)
    src, wind, d = (-20.0, 0.0), (2.0, 0.5), 1.0
    sim = UniformWindPlume(g, *src, 1.0, d, 0.25, diffusion=diffusion, diffusion_tol=1e-8)
    sim.advance_to(20.0, lambda t: wind)
    pts_e = np.array([-14.0, -10.0, -6.0, -10.0, -6.0, 0.0])
    pts_n = np.array([1.0, 2.5, 3.0, 0.5, 5.5, 4.5])
    exact = np.array([_continuous_release(e, n, src, wind, d, 20.0)
                      for e, n in zip(pts_e, pts_n, strict=True)])
    assert np.abs(sim.sample(pts_e, pts_n) / exact - 1).max() < 0.04


def test_explicit_diffusion_is_the_separable_three_tap_kernel():
    """One step of a unit cell: the outer product of [a, 1-2a, a] applied n times per axis
    (a = D dt / cell^2 split in an even number of passes <= 1/4 each); mass kept."""
    assert [explicit_substeps(a) for a in (0.0, 0.15, 0.5, 0.51, 1.0)] == [0, 2, 2, 4, 4]
    g = Grid(15, 15, 1.0, -7.5, -7.5)
    for dt in (0.1, 0.4):  # a = 0.15 (2 passes of 0.075), a = 0.6 (4 passes of 0.15)
        sim = UniformWindPlume(g, 0.0, 0.0, 0.0, 1.5, dt)
        delta = np.zeros(g.shape)
        delta[7, 7] = 1.0
        sim.set_field(delta)
        sim.step(0.0, 0.0)
        n = explicit_substeps(1.5 * dt)
        a = 1.5 * dt / n
        k1 = np.array([1.0])
        for _ in range(n):
            k1 = np.convolve(k1, [a, 1 - 2 * a, a])
        expect = np.zeros(g.shape)
        expect[7 - n:8 + n, 7 - n:8 + n] = np.outer(k1, k1)
        assert np.allclose(sim.field(), expect, atol=1e-15)
        assert sim.field().min() >= 0.0
    with pytest.raises(ValueError, match="diffusion"):
        UniformWindPlume(g, 0.0, 0.0, 1.0, 1.0, 0.1, diffusion="crank-nicolson")


def test_sample_shifted_equals_loop_of_sample():
    g = Grid(60, 50, 1.0, -30.0, -25.0)
    sim = UniformWindPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3)
    sim.advance_to(12.0, lambda t: (1.3, 0.4))
    rng = np.random.default_rng(0)
    pe, pn = rng.uniform(-35, 35, 40), rng.uniform(-30, 30, 40)  # some outside the domain
    se, sn = rng.uniform(-10, 10, 30), rng.uniform(-10, 10, 30)
    m = sim.sample_shifted(pe, pn, se, sn)
    loop = np.stack([sim.sample(pe - se[j], pn - sn[j]) for j in range(se.size)], axis=1)
    assert m.shape == (40, 30)
    assert np.allclose(m, loop, rtol=1e-12, atol=1e-14 * loop.max())
    assert sim.sample(np.array([-31.0, 40.0]), np.array([0.0, 0.0])).tolist() == [0.0, 0.0]


# ---------------------------------------------------------------- numba == numpy reference

@pytest.mark.parametrize("diffusion", ["explicit", "implicit"])
def test_backends_agree_uniform_wind(diffusion):
    g = Grid(50, 40, 1.0, -25.0, -20.0)
    sims = [UniformWindPlume(g, -12.3, 1.7, 1.0, 0.8, 0.3, backend=be, diffusion=diffusion)
            for be in ("numba", "reference")]
    for sim in sims:
        sim.advance_to(15.0, lambda t: (1.4 * math.cos(t / 5), 0.9 * math.sin(t / 3)))
    assert rel_error(sims[0].field(), sims[1].field()) < 1e-10  # observed: bit-identical
    pts = np.linspace(-20, 20, 17)
    shifts = np.linspace(-5, 5, 9)
    assert rel_error(sims[0].sample_shifted(pts, pts / 2, shifts, -shifts),
                     sims[1].sample_shifted(pts, pts / 2, shifts, -shifts)) < 1e-10


def test_backends_agree_kernels():
    rng = np.random.default_rng(1)
    shape = (22, 27)
    d0 = rng.standard_normal(shape)
    outs = {}
    for name, k in (("n", nk), ("r", rk)):
        s = np.zeros(shape)
        k.shift_zero(s, d0, 3, -5)
        k.splat(s, 4.3, -0.2, 2.0)
        x = np.zeros(shape)
        k.diffuse(1, x, d0, 0.6, np.zeros(shape), 7)
        outs[name] = (s, x)
    for a, b in zip(outs["n"], outs["r"], strict=True):
        assert rel_error(a, b) < 1e-12


def _steady_plume(smoothing_age: bool, speed: float = 3.0, toward_deg: float = 37.0):
    """A unit leak at (0, 0) after 80 s of a steady wind, D 1.5 m^2/s, 1 m cells, dt 0.1 s
    (the agent's model settings); returns the plume and the wind's unit vector."""
    ux, uy = math.cos(math.radians(toward_deg)), math.sin(math.radians(toward_deg))
    g = Grid(161, 161, 1.0, -80.5, -80.5)
    sim = UniformWindPlume(g, 0.0, 0.0, 1.0, 1.5, 0.1, smoothing_age=smoothing_age)
    sim.advance_to(80.0, lambda t: (speed * ux, speed * uy))
    return sim, ux, uy


def _steady_analytic(along: np.ndarray, cross: np.ndarray, speed: float, d: float = 1.5):
    """Free-space steady plume of a unit point source (along-wind diffusion included):
    c = exp(U x / 2D) K0(U r / 2D) / (2 pi D)."""
    from scipy.special import k0
    r = np.hypot(along, cross)
    return np.exp(speed * along / (2 * d)) * k0(speed * r / (2 * d)) / (2 * math.pi * d)


@pytest.mark.parametrize("toward_deg", [37.0, 0.0])
def test_smoothing_age_cancels_the_grids_own_widening(toward_deg):
    """The bilinear splat and read widen a parcel across the wind: the read by cell^2/6 on
    average, the splat by its own sub-cell fractions (cell^2/6 on average in an oblique
    wind, 0 in a wind along a grid axis from a source on a cell centre). That looks like
    extra age. Cross-wind variance 10 m downwind against the analytic plume's: observed
    +0.30 m^2 (37 deg) and +0.16 (0 deg) without `smoothing_age`, -0.02 and -0.00 with it.
    Required: over 0.12 without, within 0.08 with."""
    from agent.science.fluid import smoothing_age_s

    cross = np.linspace(-12.0, 12.0, 2401) + 0.37  # reads at every sub-cell fraction
    excess = []
    for on in (False, True):
        sim, ux, uy = _steady_plume(on, toward_deg=toward_deg)
        m = sim.sample(10.0 * ux - cross * uy, 10.0 * uy + cross * ux)
        a = _steady_analytic(np.full_like(cross, 10.0), cross, 3.0)
        mean = np.sum(m * cross) / m.sum()
        excess.append(np.sum(m * (cross - mean) ** 2) / m.sum()
                      - np.sum(a * cross**2) / a.sum())
    assert smoothing_age_s(1.0, 1.5, 1.0 / 6.0) == pytest.approx(1.0 / 9.0)
    assert excess[0] > 0.12, excess
    assert abs(excess[1]) < 0.08, excess


def test_smoothing_age_removes_the_fitted_sources_lean():
    """The consequence: a source fitted (least squares, 10% noise + a floor) to the model's
    plume read 2-35 m downwind sits upwind of the model's own source without the offset
    (observed -0.26 m at 3 m/s: a true leak is placed that much downwind of itself), and
    a quarter of that with it (+0.06 m). Required: under -0.15 m without, under a half of it
    in size with."""
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(0)
    s, c = rng.uniform(2.0, 35.0, 400), rng.uniform(-6.0, 6.0, 400)
    fitted = []
    for on in (False, True):
        sim, ux, uy = _steady_plume(on)
        m = sim.sample(s * ux - c * uy, s * uy + c * ux)
        w = 1.0 / (0.1 * _steady_analytic(s, c, 3.0) + 0.01) ** 2
        res = minimize_scalar(lambda d, m=m, w=w: np.sum(
            w * (m - _steady_analytic(s - d, c, 3.0)) ** 2), bounds=(-2.0, 2.0),
            method="bounded")
        fitted.append(res.x)
    assert fitted[0] < -0.15, fitted
    assert abs(fitted[1]) < 0.5 * abs(fitted[0]), fitted
