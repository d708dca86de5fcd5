"""Stable-fluids plume simulators (Stam 2003) in SI units; pure computation, no I/O.

Frame: east (m), north (m). Grid arrays are (n_north, n_east), indexed [j_north, i_east];
cell (j, i) centre: east = west_m + (i + 0.5) * cell_m, north = south_m + (j + 0.5) * cell_m.
Wind (east, north) in m/s is the direction the air moves toward. Concentration c is in
sensor units above ambient (e.g. ppm); a point source of rate q (sensor units * m^2/s)
adds mass q*dt per step; D is an eddy diffusivity (m^2/s). Edges are open: gas leaves the
domain and the outside is clean air (zero ghost cells).

Two simulators share one interface (step, advance_to, sample, field, mass, set_field,
get_state/from_state):

* `UniformWindPlume` -- the agent's model: spatially uniform wind, exact transport by
  integer shifts plus a sub-cell frame offset, explicit separable diffusion (or Stam's
  implicit one). Shift invariant, so one run serves every candidate source
  (`sample_shifted`, the One-shot Grid Search read).
* `TurbulentPlume` -- ground truth for the simulator harness: Stam's full velocity step on
  a random perturbation around the uniform wind; density advected by BFECC-corrected
  semi-Lagrangian steps (default) or by Stam's plain semi-Lagrangian step.

Implicit diffusion uses Jacobi sweeps (the authors' solver, also vectorisable in numpy);
the sweep count comes from a tolerance, see `diffusion_sweeps`. The uniform-wind model's
default is explicit: the separable 3-tap kernel [a, 1-2a, a] per axis (a <= 1/4, sub-stepped),
which adds exactly the variance 2*D*dt per axis like the converged implicit solve, at two
passes per step instead of ~13 sweeps (`explicit_substeps`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from types import ModuleType
from typing import Any

import numpy as np

from agent.science import fluid_kernels, fluid_reference

#: Default max-norm tolerance of the implicit density solve, relative to max|c| (-).
DIFFUSION_TOL = 1e-8
#: Safety cap on Jacobi sweeps per implicit solve.
MAX_SWEEPS = 2000
#: Largest per-pass diffusion number of the explicit scheme: [1/4, 1/2, 1/4] at most, a
#: positive kernel that damps the checkerboard mode (a = 1/2 would not).
EXPLICIT_MAX_A = 0.25
#: `UniformWindPlume(footprint_tol=...)` used by OGS on large grids: cells under this
#: fraction of one step's unit emission (q dt / cell^2) are dropped, so only the plume's
#: footprint is simulated. 1e-12 of 0.1 (1 m cells, 0.1 s): even at the largest release
#: searched (1e5 units m^2/s) a dropped cell read under 1e-8 sensor units.
FOOTPRINT_TOL = 1e-12
#: Steps between two trims of the footprint.
FOOTPRINT_EVERY = 8
#: Diffusion schemes of `UniformWindPlume`.
DIFFUSION_SCHEMES = ("explicit", "implicit")
#: Density advection schemes of `TurbulentPlume`.
DENSITY_ADVECTION = ("bfecc", "semi_lagrangian")

WindFn = Callable[[float], tuple[float, float]]


@dataclass(frozen=True)
class Grid:
    """Regular cell-centred grid: n_east x n_north square cells of cell_m (m), whose
    south-west corner is at (west_m, south_m) in the local east/north frame (m)."""

    n_east: int
    n_north: int
    cell_m: float
    west_m: float = 0.0
    south_m: float = 0.0

    def __post_init__(self) -> None:
        if self.n_east < 2 or self.n_north < 2 or not self.cell_m > 0:
            raise ValueError(f"bad grid {self}")

    @classmethod
    def centred(
        cls, centre_east_m: float, centre_north_m: float, width_m: float, height_m: float,
        cell_m: float,
    ) -> Grid:
        """Grid of about width_m x height_m (rounded to whole cells) centred on a point (m)."""
        n_e = max(2, round(width_m / cell_m))
        n_n = max(2, round(height_m / cell_m))
        return cls(n_e, n_n, cell_m, centre_east_m - 0.5 * n_e * cell_m,
                   centre_north_m - 0.5 * n_n * cell_m)

    @property
    def width_m(self) -> float:
        """East-west extent (m)."""
        return self.n_east * self.cell_m

    @property
    def height_m(self) -> float:
        """North-south extent (m)."""
        return self.n_north * self.cell_m

    @property
    def shape(self) -> tuple[int, int]:
        """Array shape (n_north, n_east)."""
        return (self.n_north, self.n_east)

    def east_centres(self) -> np.ndarray:
        """Cell-centre east coordinates (m), (n_east,)."""
        return self.west_m + (np.arange(self.n_east) + 0.5) * self.cell_m

    def north_centres(self) -> np.ndarray:
        """Cell-centre north coordinates (m), (n_north,)."""
        return self.south_m + (np.arange(self.n_north) + 0.5) * self.cell_m

    def to_index(self, east_m: Any, north_m: Any) -> tuple[Any, Any]:
        """(east, north) (m) -> fractional (ix, jy): cell (j, i) centre is at (i, j)."""
        ix = (np.asarray(east_m, dtype=float) - self.west_m) / self.cell_m - 0.5
        jy = (np.asarray(north_m, dtype=float) - self.south_m) / self.cell_m - 0.5
        return ix, jy

    def contains(self, east_m: Any, north_m: Any) -> np.ndarray:
        """Boolean mask: point inside the domain rectangle (edges included)."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        return ((e >= self.west_m) & (e <= self.west_m + self.width_m)
                & (n >= self.south_m) & (n <= self.south_m + self.height_m))


def choose_dt(
    cell_m: float, diffusivity_m2ps: float, max_wind_mps: float, courant: float = 0.5,
    max_dt_s: float = 1.0, max_diffusion_number: float = 1.0,
) -> float:
    """Time step (s) from an accuracy target.

    The wind moves at most `courant` cells per step (so emitted parcels are spaced at most
    that far apart and wind changes are resolved), and a = D*dt/cell^2 <= max_diffusion_number
    so the implicit solve converges in few sweeps (a=1: 86 Jacobi sweeps for tol 1e-8).
    """
    dt = max_dt_s
    if max_wind_mps > 0:
        dt = min(dt, courant * cell_m / max_wind_mps)
    if diffusivity_m2ps > 0:
        dt = min(dt, max_diffusion_number * cell_m**2 / diffusivity_m2ps)
    return float(dt)


def diffusion_sweeps(a: float, tol: float = DIFFUSION_TOL, max_sweeps: int = MAX_SWEEPS) -> int:
    """Jacobi sweeps that solve (1+4a) x - a*(4 neighbours) = x0 to max error <= tol*max|x0|.

    A Jacobi sweep contracts the max-norm error by exactly rho = 4a/(1+4a) at most, and the
    start x = x0 is within 2*max|x0| of the solution (maximum principle), so
    n = ceil(log(tol/2) / log(rho)). Examples for tol=1e-8: a=0.1 -> 16, a=1 -> 86.
    Each sweep from x = x0 also conserves the interior mass exactly.
    """
    if a <= 0:
        return 0
    rho = 4.0 * a / (1.0 + 4.0 * a)
    n = math.ceil(math.log(tol / 2.0) / math.log(rho))
    return int(min(max(n, 1), max_sweeps))


def explicit_substeps(a: float) -> int:
    """Passes of the explicit kernel for a step of diffusion number a = D*dt/cell^2 (-): an
    even number (half before the step's emission, half after) with a/n <= EXPLICIT_MAX_A
    (a = 0.15 -> 2, a = 1 -> 4)."""
    return 2 * max(1, math.ceil(a / (2 * EXPLICIT_MAX_A) - 1e-12)) if a > 0 else 0


def _kernels(backend: str) -> ModuleType:
    if backend == "numba":
        return fluid_kernels
    if backend == "reference":
        return fluid_reference
    raise ValueError(f"backend must be 'numba' or 'reference', not {backend!r}")


class _Plume:
    """Shared state and interface: grid, source, time keeping, padded density field."""

    def __init__(
        self, grid: Grid, source_east_m: float, source_north_m: float, release_rate: float,
        diffusivity_m2ps: float, dt_s: float, t0_s: float, backend: str, diffusion_tol: float,
    ) -> None:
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
        self.n_sweeps = diffusion_sweeps(self.diffusion_number, self.diffusion_tol)
        padded = (grid.n_north + 2, grid.n_east + 2)
        self._c = np.zeros(padded)  # density, ghost ring = 0
        self._c0 = np.zeros(padded)
        self._tmp = np.zeros(padded)

    @property
    def t_s(self) -> float:
        """Current model time (s)."""
        return self.t0_s + self.n_steps * self.dt_s

    def step(self, wind_east_mps: float, wind_north_mps: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def advance_to(self, t_end_s: float, wind: WindFn) -> int:
        """Step while t + dt/2 <= t_end_s, with the wind (m/s) evaluated at each step's
        midpoint time (s); returns the number of steps taken."""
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

    def _diffuse_density(self) -> None:
        if self.n_sweeps > 0:
            self._c, self._c0 = self._c0, self._c
            self._k.diffuse(0, self._c, self._c0, self.diffusion_number, self._tmp, self.n_sweeps)

    def _deposit(self, east_m: float, north_m: float) -> None:
        """Add this step's emission q*dt at (east, north) (m, frame of the stored field)."""
        if self.release_rate != 0.0:
            fx, fy = self.grid.to_index(east_m, north_m)
            amount = self.release_rate * self.dt_s / self.grid.cell_m**2
            self._k.splat(self._c, float(fx), float(fy), amount)

    def _read(self, east: np.ndarray, north: np.ndarray, off_e: float, off_n: float) -> np.ndarray:
        e, n = np.broadcast_arrays(np.asarray(east, dtype=float), np.asarray(north, dtype=float))
        fx, fy = self.grid.to_index(e - off_e, n - off_n)
        out = np.empty(e.size)
        self._k.sample_points(self._c, np.ascontiguousarray(fx).ravel(),
                              np.ascontiguousarray(fy).ravel(), out)
        return out.reshape(e.shape)

    def _base_state(self) -> dict:
        return {
            "kind": type(self).__name__,
            "grid": asdict(self.grid),
            "source_east_m": self.source_east_m,
            "source_north_m": self.source_north_m,
            "release_rate": self.release_rate,
            "diffusivity_m2ps": self.diffusivity_m2ps,
            "dt_s": self.dt_s,
            "t0_s": self.t0_s,
            "n_steps": self.n_steps,
            "backend": self.backend,
            "diffusion_tol": self.diffusion_tol,
            "c": self._c[1:-1, 1:-1].copy(),
        }

    @staticmethod
    def _base_kwargs(state: dict) -> dict:
        return {
            "grid": Grid(**state["grid"]),
            "source_east_m": state["source_east_m"],
            "source_north_m": state["source_north_m"],
            "release_rate": state["release_rate"],
            "diffusivity_m2ps": state["diffusivity_m2ps"],
            "dt_s": state["dt_s"],
            "t0_s": state["t0_s"],
            "backend": state["backend"],
            "diffusion_tol": state["diffusion_tol"],
        }


class UniformWindPlume(_Plume):
    """Plume from one point source in a spatially uniform, time-varying wind: the agent's model.

    Transport is exact (no numerical diffusion): the field is stored in a frame offset from
    the ground by r (m, each component in [-cell/2, cell/2)), c_ground(x) = c_store(x - r).
    One step of dt with wind w (m/s), in this order:
      1. advect: r += w*dt; k = round(r/cell); shift the stored field by k cells (exact copy,
         clean air flows in, gas shifted off the grid is lost); r -= k*cell;
      2. emit: add q*dt bilinearly at the centroid of the parcel released during the step,
         source + w*dt/2 (ground frame), i.e. at source + w*dt/2 - r in the stored frame;
      3. diffuse, a = D*dt/cell^2: `diffusion='explicit'` (default) applies the kernel
         [a', 1-2a', a'] along each axis in n = `explicit_substeps(a)` passes of a' = a/n,
         half of them before the emission, so the parcel (mean age dt/2 at the step's end)
         gets half a step of diffusion; 'implicit' solves backward Euler with the 5-point
         Laplacian by Jacobi sweeps to `diffusion_tol`, after the emission (the parcel gets
         a whole step: a first-order time error that backward Euler's heavy-tailed kernel
         partly hides near the source). Both grow a puff's variance by exactly 2*D*dt per
         axis and keep its centroid and mass (away from the edges).
    Reads are bilinear at x - r. The only smoothing is one bilinear splat per parcel and one
    bilinear read (which adds f(1-f) cell^2 < cell^2/4 of variance, f the sub-cell fraction).
    The stored domain (where gas can exist) is the grid displaced by r (< half a cell).

    Footprint (`footprint_tol` > 0, explicit diffusion only): after each step, cells under
    footprint_tol * q dt / cell^2 are set to 0 and the step works only on the bounding box
    of the rest (the shift, the passes, one cell further per pass). The cost then follows
    the plume, not the domain: in a steady wind a strip downwind of the source. 0 (the
    default): the whole grid, exactly as without it.
    """

    def __init__(
        self, grid: Grid, source_east_m: float, source_north_m: float, release_rate: float,
        diffusivity_m2ps: float, dt_s: float, t0_s: float = 0.0, backend: str = "numba",
        diffusion_tol: float = DIFFUSION_TOL, diffusion: str = "explicit",
        footprint_tol: float = 0.0,
    ) -> None:
        if diffusion not in DIFFUSION_SCHEMES:
            raise ValueError(f"diffusion must be one of {DIFFUSION_SCHEMES}, not {diffusion!r}")
        if footprint_tol < 0:
            raise ValueError("footprint_tol must be >= 0")
        super().__init__(grid, source_east_m, source_north_m, release_rate, diffusivity_m2ps,
                         dt_s, t0_s, backend, diffusion_tol)
        self.diffusion = diffusion
        self.n_substeps = explicit_substeps(self.diffusion_number)
        self._r_e = 0.0  # stored-frame offset r (m)
        self._r_n = 0.0
        self._centre_idx: tuple[np.ndarray, np.ndarray] | None = None
        self.footprint_tol = float(footprint_tol)
        self._footprint = (self.footprint_tol > 0 and diffusion == "explicit"
                           and self.n_substeps > 0)
        self._thr = self.footprint_tol * abs(self.release_rate) * self.dt_s / grid.cell_m**2
        self._box = np.array([1, 0, 1, 0], dtype=np.int64)  # nonzero cells, see shift_box

    @property
    def footprint_cells(self) -> int:
        """Cells the last step worked on (the footprint's bounding box; the whole grid
        without `footprint_tol`)."""
        if not self._footprint:
            return self.grid.n_east * self.grid.n_north
        j0, j1, i0, i1 = (int(v) for v in self._box)
        return max(0, j1 - j0 + 1) * max(0, i1 - i0 + 1)

    def _step_footprint(self, wind_east_mps: float, wind_north_mps: float, ki: int,
                        kj: int) -> None:
        if ki != 0 or kj != 0:
            self._k.shift_box(self._c, kj, ki, self._box)
        a = self.diffusion_number / self.n_substeps
        half = self.n_substeps // 2
        self._k.diffuse_explicit_box(self._c, self._tmp, a, half, self._box, 0.0)
        dt = self.dt_s
        fe = self.source_east_m + 0.5 * wind_east_mps * dt - self._r_e
        fn = self.source_north_m + 0.5 * wind_north_mps * dt - self._r_n
        self._deposit(fe, fn)
        if self.release_rate != 0.0:  # the splat's 2 x 2 cells join the box
            fx, fy = self.grid.to_index(fe, fn)
            i0, j0 = math.floor(float(fx) + 1.0), math.floor(float(fy) + 1.0)
            lo_j, hi_j = max(j0, 1), min(j0 + 1, self.grid.n_north)
            lo_i, hi_i = max(i0, 1), min(i0 + 1, self.grid.n_east)
            if lo_j <= hi_j and lo_i <= hi_i:
                b = self._box
                if b[0] > b[1]:
                    b[:] = (lo_j, hi_j, lo_i, hi_i)
                else:
                    b[:] = (min(b[0], lo_j), max(b[1], hi_j), min(b[2], lo_i), max(b[3], hi_i))
        # trimming every FOOTPRINT_EVERY steps costs a pass; the box grows a few cells between
        trim = self._thr if self.n_steps % FOOTPRINT_EVERY == 0 else 0.0
        self._k.diffuse_explicit_box(self._c, self._tmp, a, half, self._box, trim)
        self.n_steps += 1

    @property
    def offset_m(self) -> tuple[float, float]:
        """Stored-frame offset r = (east, north) (m): c_ground(x) = c_store(x - r)."""
        return (self._r_e, self._r_n)

    def step(self, wind_east_mps: float, wind_north_mps: float) -> None:
        """Advance one dt with a uniform wind (m/s, toward)."""
        h = self.grid.cell_m
        dt = self.dt_s
        r_e = self._r_e + wind_east_mps * dt
        r_n = self._r_n + wind_north_mps * dt
        ki = math.floor(r_e / h + 0.5)
        kj = math.floor(r_n / h + 0.5)
        self._r_e = r_e - ki * h
        self._r_n = r_n - kj * h
        if self._footprint:
            self._step_footprint(wind_east_mps, wind_north_mps, ki, kj)
            return
        if ki != 0 or kj != 0:
            self._k.shift_zero(self._c0, self._c, kj, ki)
            self._c, self._c0 = self._c0, self._c
        explicit = self.diffusion == "explicit" and self.n_substeps > 0
        if explicit:
            self._explicit_passes(self.n_substeps // 2)
        self._deposit(self.source_east_m + 0.5 * wind_east_mps * dt - self._r_e,
                      self.source_north_m + 0.5 * wind_north_mps * dt - self._r_n)
        if explicit:
            self._explicit_passes(self.n_substeps // 2)
        elif self.diffusion == "implicit":
            self._diffuse_density()
        self.n_steps += 1

    def _explicit_passes(self, n: int) -> None:
        self._k.diffuse_explicit(self._c, self._tmp, self.diffusion_number / self.n_substeps, n)

    def sample(self, east_m: np.ndarray, north_m: np.ndarray) -> np.ndarray:
        """Concentration at ground-frame points (m), any (broadcastable) shape; bilinear,
        0 outside the domain."""
        return self._read(east_m, north_m, self._r_e, self._r_n)

    def sample_shifted(
        self, east_m: np.ndarray, north_m: np.ndarray, shift_east_m: np.ndarray,
        shift_north_m: np.ndarray, out: np.ndarray | None = None,
    ) -> np.ndarray:
        """One-shot Grid Search read: out[i, j] = c(east_i - shift_e_j, north_i - shift_n_j).

        east_m, north_m: (k,) points (m); shift_*: (m,) candidate source offsets (m);
        returns (k, m), written into `out` if given (float64, C-contiguous).
        """
        ix, jy = self.grid.to_index(np.ravel(east_m) - self._r_e, np.ravel(north_m) - self._r_n)
        h = self.grid.cell_m
        sx = np.ravel(np.asarray(shift_east_m, dtype=float)) / h
        sy = np.ravel(np.asarray(shift_north_m, dtype=float)) / h
        if ix.shape != jy.shape or sx.shape != sy.shape:
            raise ValueError("points and shifts must be paired 1-D arrays")
        if out is None:
            out = np.empty((ix.size, sx.size))
        kernel = self._k.sample_shifted if ix.size >= 8 else self._k.sample_shifted_serial
        kernel(self._c, np.ascontiguousarray(ix), np.ascontiguousarray(jy),
               np.ascontiguousarray(sx), np.ascontiguousarray(sy), out)
        return out

    def field(self) -> np.ndarray:
        """Ground-frame concentration at the cell centres, (n_north, n_east)."""
        if self._r_e == 0.0 and self._r_n == 0.0:
            return self._c[1:-1, 1:-1].copy()
        if self._centre_idx is None:
            jj, ii = np.meshgrid(np.arange(self.grid.n_north, dtype=float),
                                 np.arange(self.grid.n_east, dtype=float), indexing="ij")
            self._centre_idx = (ii.ravel(), jj.ravel())
        ii, jj = self._centre_idx
        h = self.grid.cell_m
        out = np.empty(ii.size)
        self._k.sample_points(self._c, ii - self._r_e / h, jj - self._r_n / h, out)
        return out.reshape(self.grid.shape)

    def set_field(self, c: np.ndarray) -> None:
        """Replace the concentration by a ground-frame field on the cell centres
        (n_north, n_east) (e.g. an initial puff); resets the frame offset to 0."""
        self._c[1:-1, 1:-1] = c
        self._r_e = self._r_n = 0.0
        self._box = fluid_reference.nonzero_box(self._c)

    def get_state(self) -> dict:
        """Checkpoint: floats, the grid as a dict, and `c` = the STORED-frame field."""
        state = self._base_state()
        state.update(r_east_m=self._r_e, r_north_m=self._r_n, diffusion=self.diffusion,
                     footprint_tol=self.footprint_tol)
        return state

    @classmethod
    def from_state(cls, state: dict) -> UniformWindPlume:
        """Rebuild a simulator from `get_state()` output."""
        # checkpoints written before the explicit scheme existed were implicit
        sim = cls(**cls._base_kwargs(state), diffusion=state.get("diffusion", "implicit"),
                  footprint_tol=float(state.get("footprint_tol", 0.0)))
        sim._c[1:-1, 1:-1] = state["c"]
        sim._box = fluid_reference.nonzero_box(sim._c)
        sim._r_e = float(state["r_east_m"])
        sim._r_n = float(state["r_north_m"])
        sim.n_steps = int(state["n_steps"])
        return sim


class TurbulentPlume(_Plume):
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
        over the bilinear stencil (Selle et al. 2008; `fluid_kernels.advect_bfecc`). Why: so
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
        self, grid: Grid, source_east_m: float, source_north_m: float, release_rate: float,
        diffusivity_m2ps: float, dt_s: float, t0_s: float = 0.0, backend: str = "numba",
        turbulence_mps: float = 0.3, turbulence_length_m: float = 8.0,
        turbulence_time_s: float = 5.0, viscosity_m2ps: float = 0.5, seed: int = 0,
        pressure_sweeps: int = 40, diffusion_tol: float = DIFFUSION_TOL,
        density_advection: str = "bfecc",
    ) -> None:
        super().__init__(grid, source_east_m, source_north_m, release_rate, diffusivity_m2ps,
                         dt_s, t0_s, backend, diffusion_tol)
        if turbulence_mps < 0 or not turbulence_length_m > 0 or not turbulence_time_s > 0:
            raise ValueError("bad turbulence parameters")
        if density_advection not in DENSITY_ADVECTION:
            raise ValueError(f"density_advection must be one of {DENSITY_ADVECTION}, "
                             f"not {density_advection!r}")
        self.density_advection = density_advection
        self.turbulence_mps = float(turbulence_mps)
        self.turbulence_length_m = float(turbulence_length_m)
        self.turbulence_time_s = float(turbulence_time_s)
        self.viscosity_m2ps = float(viscosity_m2ps)
        self.seed = int(seed)
        self.pressure_sweeps = int(pressure_sweeps)
        h = grid.cell_m
        self.viscosity_number = self.viscosity_m2ps * self.dt_s / h**2
        self.n_visc_sweeps = diffusion_sweeps(self.viscosity_number, 1e-4)
        padded = (grid.n_north + 2, grid.n_east + 2)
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
        self._xi = np.zeros(grid.shape)  # white noise behind g
        self._filter_u, self._filter_v = self._spectral_filters()
        if self._active:
            gu, gv = self._random_field()
            self._u[1:-1, 1:-1] = self.turbulence_mps * gu
            self._v[1:-1, 1:-1] = self.turbulence_mps * gv
            self._k.set_bnd(1, self._u)
            self._k.set_bnd(1, self._v)
            self._k.project(self._u, self._v, self._p, self._div, self._tmp, h,
                            self.pressure_sweeps)

    def _spectral_filters(self) -> tuple[np.ndarray, np.ndarray]:
        """rfft2 multipliers taking white noise (unit variance per cell) to the two components
        of curl(psi), normalised to unit rms per component."""
        n_n, n_e = self.grid.shape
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
        s = self.grid.shape
        return (np.fft.irfft2(self._filter_u * xi_hat, s=s),
                np.fft.irfft2(self._filter_v * xi_hat, s=s))

    def _velocity_step(self, we: float, wn: float) -> None:
        k = self._k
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
        k.project(self._u, self._v, self._p, self._div, self._tmp, h, self.pressure_sweeps)
        self._u, self._u0 = self._u0, self._u
        self._v, self._v0 = self._v0, self._v
        np.add(self._u0, we, out=self._uf)
        np.add(self._v0, wn, out=self._vf)
        k.advect(1, self._u, self._u0, self._uf, self._vf, dt / h)
        k.advect(1, self._v, self._v0, self._uf, self._vf, dt / h)
        k.project(self._u, self._v, self._p, self._div, self._tmp, h, self.pressure_sweeps)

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
            self._k.advect_bfecc(0, self._c, self._c0, self._uf, self._vf, dt / self.grid.cell_m,
                                 self._w1, self._w2)
        else:
            self._k.advect(0, self._c, self._c0, self._uf, self._vf, dt / self.grid.cell_m)
        self._deposit(self.source_east_m + 0.5 * we * dt, self.source_north_m + 0.5 * wn * dt)
        self._diffuse_density()
        self.n_steps += 1

    def sample(self, east_m: np.ndarray, north_m: np.ndarray) -> np.ndarray:
        """Concentration at points (m), any (broadcastable) shape; bilinear, 0 outside."""
        return self._read(east_m, north_m, 0.0, 0.0)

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

    def get_state(self) -> dict:
        """Checkpoint: floats, arrays and the generator state (a dict of ints)."""
        state = self._base_state()
        state.update(
            turbulence_mps=self.turbulence_mps, turbulence_length_m=self.turbulence_length_m,
            turbulence_time_s=self.turbulence_time_s, viscosity_m2ps=self.viscosity_m2ps,
            seed=self.seed, pressure_sweeps=self.pressure_sweeps,
            density_advection=self.density_advection,
            u=self._u.copy(), v=self._v.copy(), p=self._p.copy(),
            wind=np.array(self._wind), rng_state=self._rng.bit_generator.state,
        )
        return state

    @classmethod
    def from_state(cls, state: dict) -> TurbulentPlume:
        """Rebuild a simulator from `get_state()` output (a state without
        `density_advection` predates BFECC and is restored as "semi_lagrangian")."""
        sim = cls(
            **cls._base_kwargs(state), turbulence_mps=state["turbulence_mps"],
            turbulence_length_m=state["turbulence_length_m"],
            turbulence_time_s=state["turbulence_time_s"],
            viscosity_m2ps=state["viscosity_m2ps"], seed=state["seed"],
            pressure_sweeps=state["pressure_sweeps"],
            density_advection=state.get("density_advection", "semi_lagrangian"),
        )
        sim._c[1:-1, 1:-1] = state["c"]
        sim._u[:] = state["u"]
        sim._v[:] = state["v"]
        sim._p[:] = state["p"]
        sim._wind = (float(state["wind"][0]), float(state["wind"][1]))
        sim._rng.bit_generator.state = state["rng_state"]
        sim.n_steps = int(state["n_steps"])
        return sim
