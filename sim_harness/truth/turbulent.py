"""`TurbulentPlume`: the harness's ground-truth plume (Stam's full stable-fluids step on a
random perturbation of the wind), in the frame, units and interface of the agent's model
`agent.science.fluid.UniformWindPlume` (east/north m; wind m/s toward; concentration in sensor
units; see `agent.science.fluid`). It shares no code with that model: its grid geometry is
read from the `Grid` it is given (the frame both use), and every kernel, the time keeping,
the emission and the read are its own (`turbulent_kernels`, `turbulent_reference`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from types import ModuleType

import numpy as np

from . import turbulent_kernels, turbulent_reference

#: Density advection schemes of `TurbulentPlume`.
DENSITY_ADVECTION = ("bfecc", "semi_lagrangian")
#: Default max-norm tolerance of the implicit density and viscosity solves, relative (-).
DIFFUSION_TOL = 1e-8
MAX_SWEEPS = 2000


def jacobi_sweeps(a: float, tol: float = DIFFUSION_TOL) -> int:
    """Jacobi sweeps solving (1 + 4a) x - a (4 neighbours) = x0 to max error tol * max|x0|:
    each sweep contracts the max-norm error by 4a / (1 + 4a), from within 2 max|x0|."""
    if a <= 0:
        return 0
    n = math.ceil(math.log(tol / 2.0) / math.log(4.0 * a / (1.0 + 4.0 * a)))
    return int(min(max(n, 1), MAX_SWEEPS))


def _kernels(backend: str) -> ModuleType:
    if backend == "numba":
        return turbulent_kernels
    if backend == "reference":
        return turbulent_reference
    raise ValueError(f"backend must be 'numba' or 'reference', not {backend!r}")


class TurbulentPlume:
    """Ground-truth plume: Stam's full velocity step on a random perturbation of the wind.

    Velocity u = W(t) + u' (m/s): W the uniform wind passed to `step`, u' a perturbation with
    zero-gradient (open) ghost cells, evolved per step by Stam's vel_step:
      add force: u' := rho*u' + sigma*sqrt(1 - rho^2)*g_n, rho = exp(-dt/T)  (random kick and
        relaxation: an Ornstein-Uhlenbeck process of rms sigma and correlation time T),
      diffuse u' (viscosity nu, implicit), project, self-advect u' by W + u', project.
    g_n is a fresh random divergence-free field per step, unit rms per component: the curl of
    a Gaussian random stream function with correlation exp(-r^2 / (2 L^2)) (periodic over the
    grid; seeded numpy Generator). So, but for viscosity, numerical diffusion, self-advection
    and the edges, u' is a stationary Gaussian field with rms sigma = turbulence_mps per
    component and spatial correlation length L = turbulence_length_m, carried by the wind
    (frozen turbulence) and decorrelating with time constant T = turbulence_time_s in the
    frame moving with the wind (measured rms of u': 0.23..0.30 m/s for sigma = 0.3 m/s,
    W = 2 m/s, 1 m cells). It starts stationary (u' = sigma*g_0, no spin-up). Pressure:
    Jacobi, warm-started, `pressure_sweeps` per projection (approximate, like Stam's 20
    Gauss-Seidel sweeps; the forcing itself is divergence-free).
    Density, per step: advection by the full u (clean air flows in, see below), emit q*dt at
    source + W*dt/2, implicit diffusion with D. With turbulence_mps = 0 the perturbation
    stays identically zero and is not computed.

    Density advection, `density_advection` (the velocity self-advection is always Stam's):
      "bfecc" (default): BFECC (back and forth error compensation and correction; Dupont &
        Liu 2003, Kim et al. 2005) around Stam's step, limited to the min/max of the old field
        over the bilinear stencil (Selle et al. 2008; `turbulent_kernels.advect_bfecc`). Why: so
        that the stated diffusivity D means what it says, independent of the wind direction.
        Plain semi-Lagrangian advection adds f(1-f) cell^2 of variance per step and axis (f the
        sub-cell fraction moved per step along that axis), a numerical diffusivity
        f(1-f) cell^2/(2 dt) ~ |u_axis| cell/2 whose crosswind part depends on the wind's
        angle to the grid: none along an axis, 0.62 m^2/s at 45 deg (2.5 m/s, 1 m cells,
        dt = 1/6 s). BFECC cancels that first-order smoothing; the limiter keeps the step
        free of new extrema, so c >= 0 exactly.
      "semi_lagrangian": Stam's original step, d := d0 read bilinearly at x - u*dt.
    Measured crosswind D_match (the D at which the exact-transport `UniformWindPlume` has the
    same time-averaged crosswind variance) for D = 1 m^2/s, 2.5 m/s, 1 m cells, 8..60 m
    downwind:
      no turbulence:        bfecc 0.96..1.00 at 0, 22.5, 30 and 45 deg;
                            semi_lagrangian 1.01..1.06 at 0 deg, 1.44 at 22.5 deg,
                            1.57..1.62 at 45 deg;
      turbulence 0.3 m/s:   bfecc 1.10..1.17 at 0 deg, 1.08..1.20 at 45 deg (the excess over 1
                            is dispersion by u' itself, the same in every direction);
                            semi_lagrangian 1.26..1.27 at 0 deg, 1.73..1.86 at 45 deg.
    Neither scheme conserves mass exactly: semi-Lagrangian steps not where u' keeps residual
    divergence, the BFECC limiter not where it clips (next to the source, sharp features).
    Measured mass errors: bfecc <= 0.16% without and <= 0.30% with turbulence (SL <= 1.3%);
    the mean flux through sections downwind is within 1.1% of q. Cost: three bilinear passes
    instead of one, ~0.4 ms more per step on 160 x 160 cells (about +12%, see
    `sim_harness.bench_fluid`).
    """

    def __init__(
        self, grid, source_east_m: float, source_north_m: float, release_rate: float,
        diffusivity_m2ps: float, dt_s: float, t0_s: float = 0.0, backend: str = "numba",
        turbulence_mps: float = 0.3, turbulence_length_m: float = 8.0,
        turbulence_time_s: float = 5.0, viscosity_m2ps: float = 0.5, seed: int = 0,
        pressure_sweeps: int = 40, diffusion_tol: float = DIFFUSION_TOL,
        density_advection: str = "bfecc",
    ) -> None:
        """`grid`: n_east x n_north cells of cell_m (m), south-west corner (west_m,
        south_m) (an `agent.science.fluid.Grid`; only these fields are read)."""
        if not dt_s > 0:
            raise ValueError("dt_s must be > 0")
        if diffusivity_m2ps < 0:
            raise ValueError("diffusivity_m2ps must be >= 0")
        self.grid = grid
        self.source_east_m = float(source_east_m)
        self.source_north_m = float(source_north_m)
        self.release_rate = float(release_rate)
        self.diffusivity_m2ps = float(diffusivity_m2ps)
        self.dt_s = float(dt_s)
        self.t0_s = float(t0_s)
        self.backend = backend
        self.diffusion_tol = float(diffusion_tol)
        self.n_steps = 0
        self._k = _kernels(backend)
        #: diffusion number a = D*dt/cell^2 (-) and the Jacobi sweeps it needs
        self.diffusion_number = self.diffusivity_m2ps * self.dt_s / grid.cell_m**2
        self.n_sweeps = jacobi_sweeps(self.diffusion_number, self.diffusion_tol)
        padded = (grid.n_north + 2, grid.n_east + 2)
        self._c = np.zeros(padded)  # density, ghost ring = 0
        self._c0 = np.zeros(padded)
        self._tmp = np.zeros(padded)
        if turbulence_mps < 0 or not turbulence_length_m > 0 or not turbulence_time_s > 0:
            raise ValueError("bad turbulence parameters")
        if density_advection not in DENSITY_ADVECTION:
            raise ValueError(f"density_advection must be one of {DENSITY_ADVECTION}, "
                             f"not {density_advection!r}")
        self.density_advection = density_advection
        self._flow = self._k
        self.turbulence_mps = float(turbulence_mps)
        self.turbulence_length_m = float(turbulence_length_m)
        self.turbulence_time_s = float(turbulence_time_s)
        self.viscosity_m2ps = float(viscosity_m2ps)
        self.seed = int(seed)
        self.pressure_sweeps = int(pressure_sweeps)
        h = grid.cell_m
        self.viscosity_number = self.viscosity_m2ps * self.dt_s / h**2
        self.n_visc_sweeps = jacobi_sweeps(self.viscosity_number, 1e-4)
        self._u = np.zeros(padded)  # perturbation u' east / north (m/s)
        self._v = np.zeros(padded)
        self._u0 = np.zeros(padded)
        self._v0 = np.zeros(padded)
        self._uf = np.zeros(padded)  # full velocity W + u' (m/s)
        self._vf = np.zeros(padded)
        self._p = np.zeros(padded)  # pressure (m^2/s), warm start between projections
        self._div = np.zeros(padded)
        self._w1 = np.zeros(padded)  # BFECC work arrays
        self._w2 = np.zeros(padded)
        self._wind = (0.0, 0.0)
        self._active = self.turbulence_mps > 0
        self._rng = np.random.default_rng(self.seed)
        self._xi = np.zeros((grid.n_north, grid.n_east))  # white noise behind g
        self._filter_u, self._filter_v = self._spectral_filters()
        if self._active:
            gu, gv = self._random_field()
            self._u[1:-1, 1:-1] = self.turbulence_mps * gu
            self._v[1:-1, 1:-1] = self.turbulence_mps * gv
            self._k.set_bnd(1, self._u)
            self._k.set_bnd(1, self._v)
            self._flow.project(self._u, self._v, self._p, self._div, self._tmp, h,
                            self.pressure_sweeps)

    def _spectral_filters(self) -> tuple[np.ndarray, np.ndarray]:
        """rfft2 multipliers taking white noise (unit variance per cell) to the two components
        of curl(psi), normalised to unit rms per component."""
        n_n, n_e = self.grid.n_north, self.grid.n_east
        h = self.grid.cell_m
        ell = self.turbulence_length_m
        ky = 2 * np.pi * np.fft.fftfreq(n_n, d=h)[:, None]
        kx_full = 2 * np.pi * np.fft.fftfreq(n_e, d=h)[None, :]
        kx = 2 * np.pi * np.fft.rfftfreq(n_e, d=h)[None, :]
        # |H|^2 = exp(-k^2 L^2 / 2): psi correlation exp(-r^2 / (2 L^2)); Var = mean |A|^2
        var = np.mean((kx_full**2 + ky**2) * np.exp(-(kx_full**2 + ky**2) * ell**2 / 2)) / 2
        hk = np.exp(-(kx**2 + ky**2) * ell**2 / 4) / math.sqrt(max(var, 1e-300))
        return 1j * ky * hk, -1j * kx * hk

    def _random_field(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh unit-rms divergence-free random field g (east, north), each (n_north, n_east)."""
        self._rng.standard_normal(out=self._xi)
        xi_hat = np.fft.rfft2(self._xi)
        s = (self.grid.n_north, self.grid.n_east)
        return (np.fft.irfft2(self._filter_u * xi_hat, s=s),
                np.fft.irfft2(self._filter_v * xi_hat, s=s))

    def _velocity_step(self, we: float, wn: float) -> None:
        k = self._k
        flow = self._flow
        h = self.grid.cell_m
        dt = self.dt_s
        rho = math.exp(-dt / self.turbulence_time_s)
        kick = self.turbulence_mps * math.sqrt(1.0 - rho * rho)
        gu, gv = self._random_field()
        u_in = self._u[1:-1, 1:-1]
        v_in = self._v[1:-1, 1:-1]
        u_in *= rho
        u_in += kick * gu
        v_in *= rho
        v_in += kick * gv
        k.set_bnd(1, self._u)
        k.set_bnd(1, self._v)
        if self.n_visc_sweeps > 0:
            self._u, self._u0 = self._u0, self._u
            self._v, self._v0 = self._v0, self._v
            k.diffuse(1, self._u, self._u0, self.viscosity_number, self._tmp, self.n_visc_sweeps)
            k.diffuse(1, self._v, self._v0, self.viscosity_number, self._tmp, self.n_visc_sweeps)
        flow.project(self._u, self._v, self._p, self._div, self._tmp, h, self.pressure_sweeps)
        self._u, self._u0 = self._u0, self._u
        self._v, self._v0 = self._v0, self._v
        np.add(self._u0, we, out=self._uf)
        np.add(self._v0, wn, out=self._vf)
        flow.advect(1, self._u, self._u0, self._uf, self._vf, dt / h)
        flow.advect(1, self._v, self._v0, self._uf, self._vf, dt / h)
        flow.project(self._u, self._v, self._p, self._div, self._tmp, h, self.pressure_sweeps)

    def step(self, wind_east_mps: float, wind_north_mps: float) -> None:
        """Advance one dt with mean wind W = (east, north) (m/s, toward)."""
        we, wn = float(wind_east_mps), float(wind_north_mps)
        self._wind = (we, wn)
        dt = self.dt_s
        if self._active:
            self._velocity_step(we, wn)
        np.add(self._u, we, out=self._uf)
        np.add(self._v, wn, out=self._vf)
        self._c, self._c0 = self._c0, self._c
        if self.density_advection == "bfecc":
            self._flow.advect_bfecc(0, self._c, self._c0, self._uf, self._vf, dt / self.grid.cell_m,
                                 self._w1, self._w2)
        else:
            self._flow.advect(0, self._c, self._c0, self._uf, self._vf, dt / self.grid.cell_m)
        self._deposit(self.source_east_m + 0.5 * we * dt, self.source_north_m + 0.5 * wn * dt)
        self._diffuse_density()
        self.n_steps += 1

    @property
    def t_s(self) -> float:
        """Current time (s)."""
        return self.t0_s + self.n_steps * self.dt_s

    def advance_to(self, t_end_s: float, wind: Callable[[float], tuple[float, float]]) -> int:
        """Step while t + dt/2 <= t_end_s, with the wind (m/s) at each step's midpoint
        time (s); returns the number of steps taken."""
        n = 0
        half = 0.5 * self.dt_s
        while self.t_s + half <= t_end_s + 1e-9 * self.dt_s:
            we, wn = wind(self.t_s + half)
            self.step(float(we), float(wn))
            n += 1
        return n

    def mass(self) -> float:
        """Integral of c dA over the domain (sensor units * m^2)."""
        return float(self._c[1:-1, 1:-1].sum()) * self.grid.cell_m**2

    def _index(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) m -> fractional cell (i, j), cell (j, i)'s centre at (i, j)."""
        g = self.grid
        return ((np.asarray(east_m, dtype=float) - g.west_m) / g.cell_m - 0.5,
                (np.asarray(north_m, dtype=float) - g.south_m) / g.cell_m - 0.5)

    def _diffuse_density(self) -> None:
        if self.n_sweeps > 0:
            self._c, self._c0 = self._c0, self._c
            self._k.diffuse(0, self._c, self._c0, self.diffusion_number, self._tmp,
                            self.n_sweeps)

    def _deposit(self, east_m: float, north_m: float) -> None:
        """Add this step's emission q*dt at (east, north) (m)."""
        if self.release_rate != 0.0:
            fx, fy = self._index(east_m, north_m)
            self._k.splat(self._c, float(fx), float(fy),
                          self.release_rate * self.dt_s / self.grid.cell_m**2)

    def sample(self, east_m: np.ndarray, north_m: np.ndarray) -> np.ndarray:
        """Concentration at points (m), any (broadcastable) shape; bilinear, 0 outside."""
        e, n = np.broadcast_arrays(np.asarray(east_m, dtype=float),
                                   np.asarray(north_m, dtype=float))
        fx, fy = self._index(e, n)
        out = np.empty(e.size)
        self._k.sample_points(self._c, np.ascontiguousarray(fx).ravel(),
                              np.ascontiguousarray(fy).ravel(), out)
        return out.reshape(e.shape)

    def field(self) -> np.ndarray:
        """Concentration at the cell centres, (n_north, n_east)."""
        return self._c[1:-1, 1:-1].copy()

    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Full velocity W + u' (east, north) (m/s) at the cell centres after the last step,
        each (n_north, n_east)."""
        we, wn = self._wind
        return self._u[1:-1, 1:-1] + we, self._v[1:-1, 1:-1] + wn

    def set_field(self, c: np.ndarray) -> None:
        """Replace the concentration by a field on the cell centres (n_north, n_east)."""
        self._c[1:-1, 1:-1] = c
