"""Physics tests of the stable-fluids simulators (agent.science.fluid), against analytic solutions.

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
    TurbulentPlume,
    UniformWindPlume,
    choose_dt,
    diffusion_sweeps,
    explicit_substeps,
)


def moments(c: np.ndarray, grid: Grid) -> tuple[float, float, float, float, float]:
    """(mass m^2*units, centroid east m, centroid north m, var east m^2, var north m^2)."""
    e = grid.east_centres()[None, :]
    n = grid.north_centres()[:, None]
    m = c.sum()
    ce = (c * e).sum() / m
    cn = (c * n).sum() / m
    return (m * grid.cell_m**2, ce, cn, (c * (e - ce) ** 2).sum() / m,
            (c * (n - cn) ** 2).sum() / m)


def gaussian(grid: Grid, e0: float, n0: float, sigma: float, mass: float = 1.0) -> np.ndarray:
    """Free-space 2-D Gaussian puff of `mass` on the cell centres, (n_north, n_east)."""
    e = grid.east_centres()[None, :]
    n = grid.north_centres()[:, None]
    return mass / (2 * np.pi * sigma**2) * np.exp(-((e - e0) ** 2 + (n - n0) ** 2) / (2 * sigma**2))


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


def test_state_roundtrip():
    g = Grid(40, 30, 1.0, -20.0, -15.0)
    makers = (
        lambda: UniformWindPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3),
        lambda: UniformWindPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3, diffusion="implicit"),
        lambda: TurbulentPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3),
        lambda: TurbulentPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3, density_advection="semi_lagrangian"),
    )
    for make in makers:
        a = make()
        a.advance_to(5.0, lambda t: (1.1, 0.3))
        b = type(a).from_state(a.get_state())
        assert getattr(b, "density_advection", None) == getattr(a, "density_advection", None)
        assert getattr(b, "diffusion", None) == getattr(a, "diffusion", None)
        for sim in (a, b):
            sim.advance_to(8.0, lambda t: (1.1, 0.3))
        assert b.t_s == a.t_s
        assert np.array_equal(a.field(), b.field())
    with pytest.raises(ValueError):
        TurbulentPlume(g, 0.0, 0.0, 1.0, 0.5, 0.3, density_advection="maccormack")
    # a checkpoint from before the explicit scheme (no 'diffusion' key) resumes as implicit
    old = UniformWindPlume(g, -10.0, 0.0, 1.0, 0.5, 0.3, diffusion="implicit")
    old.advance_to(2.0, lambda t: (1.1, 0.3))
    state = old.get_state()
    del state["diffusion"]
    assert UniformWindPlume.from_state(state).diffusion == "implicit"


# ---------------------------------------------------------------- numba == numpy reference

def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.mark.parametrize("diffusion", ["explicit", "implicit"])
def test_backends_agree_uniform_wind(diffusion):
    g = Grid(50, 40, 1.0, -25.0, -20.0)
    sims = [UniformWindPlume(g, -12.3, 1.7, 1.0, 0.8, 0.3, backend=be, diffusion=diffusion)
            for be in ("numba", "reference")]
    for sim in sims:
        sim.advance_to(15.0, lambda t: (1.4 * math.cos(t / 5), 0.9 * math.sin(t / 3)))
    assert _rel(sims[0].field(), sims[1].field()) < 1e-10  # observed: bit-identical
    pts = np.linspace(-20, 20, 17)
    shifts = np.linspace(-5, 5, 9)
    assert _rel(sims[0].sample_shifted(pts, pts / 2, shifts, -shifts),
                sims[1].sample_shifted(pts, pts / 2, shifts, -shifts)) < 1e-10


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
        s = np.zeros(shape)
        k.shift_zero(s, d0, 3, -5)
        k.splat(s, 4.3, -0.2, 2.0)
        x = np.zeros(shape)
        k.diffuse(1, x, d0, 0.6, np.zeros(shape), 7)
        outs[name] = (d, uu, vv, p, s, x, db, dl)
    for a, b in zip(outs["n"], outs["r"], strict=True):
        assert _rel(a, b) < 1e-12
    # the BFECC kernels are bit-identical (same operation order)
    assert np.array_equal(outs["n"][6], outs["r"][6])
    assert np.array_equal(outs["n"][7], outs["r"][7])


@pytest.mark.parametrize("scheme", ["bfecc", "semi_lagrangian"])
def test_backends_agree_turbulent(scheme):
    g = Grid(48, 36, 1.0, -24.0, -18.0)
    sims = [TurbulentPlume(g, -15.0, 0.0, 1.0, 0.5, 0.25, backend=be, seed=4,
                           density_advection=scheme)
            for be in ("numba", "reference")]
    for sim in sims:
        sim.advance_to(5.0, lambda t: (2.0, 0.5))
    assert _rel(sims[0].field(), sims[1].field()) < 1e-10  # observed: bit-identical
    assert _rel(sims[0].velocity()[0], sims[1].velocity()[0]) < 1e-10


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
