"""Stable-fluids plume simulators (Stam 2003) in SI units; pure computation, no I/O.

Frame: east (m), north (m). Grid arrays are (n_north, n_east), indexed [j_north, i_east];
cell (j, i) centre: east = west_m + (i + 0.5) * cell_m, north = south_m + (j + 0.5) * cell_m.
Wind (east, north) in m/s is the direction the air moves toward. Concentration c is in
sensor units above ambient (e.g. ppm); a point source of rate q (sensor units * m^2/s)
adds mass q*dt per step; D is an eddy diffusivity (m^2/s). Edges are open: gas leaves the
domain and the outside is clean air (zero ghost cells).

`UniformWindPlume` is the agent's model: spatially uniform wind, exact transport by integer
shifts plus a sub-cell frame offset, explicit separable diffusion (or Stam's implicit one).
Shift invariant, so one run serves every candidate source (`sample_shifted`, the One-shot
Grid Search read). The harness's ground truth, `sim_harness.truth.turbulent.TurbulentPlume`,
has the same interface (step, advance_to, sample, field, mass, set_field) and none of this
code.

Implicit diffusion uses Jacobi sweeps (the authors' solver, also vectorisable in numpy);
the sweep count comes from a tolerance, see `diffusion_sweeps`. The uniform-wind model's
default is explicit: the separable 3-tap kernel [a, 1-2a, a] per axis (a <= 1/4, sub-stepped),
which adds exactly the variance 2*D*dt per axis like the converged implicit solve, at two
passes per step instead of ~13 sweeps (`explicit_substeps`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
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


def smoothing_age_s(cell_m: float, diffusivity_m2ps: float, splat_var_m2: float) -> float:
    """The age (s) the grid's own smoothing adds to a parcel of `UniformWindPlume` across
    the wind: its bilinear splat's variance there (`splat_var_m2`, m^2) and the bilinear
    read's, f(1-f) cell^2 per axis over a uniform sub-cell fraction f, cell^2/6 on
    average; the variance diffusion gives in (splat_var + cell^2/6) / (2 D) s (0 without
    diffusion). tests/test_fluid.py measures the excess and the lean it causes."""
    if diffusivity_m2ps <= 0:
        return 0.0
    return (splat_var_m2 + cell_m**2 / 6.0) / (2.0 * diffusivity_m2ps)


def kernel_module(backend: str, numba: ModuleType = fluid_kernels,
                  reference: ModuleType = fluid_reference) -> ModuleType:
    """The kernels of `backend`: 'numba' (compiled, `numba`) or 'reference' (plain numpy, the
    oracle, `reference`); the pair defaults to the agent's own kernels."""
    if backend == "numba":
        return numba
    if backend == "reference":
        return reference
    raise ValueError(f"backend must be 'numba' or 'reference', not {backend!r}")


class Plume:
    """State and interface of the agent's model: grid, source, time keeping, padded density
    field (the harness's ground truth has its own, `sim_harness.truth.turbulent`)."""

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
        self._k = kernel_module(backend)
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


class UniformWindPlume(Plume):
    """Plume from one point source in a spatially uniform, time-varying wind: the agent's model.

    Transport is exact (no numerical diffusion): the field is stored in a frame offset from
    the ground by r (m, each component in [-cell/2, cell/2)), c_ground(x) = c_store(x - r).
    One step of dt with wind w (m/s), in this order:
      1. advect: r += w*dt; k = round(r/cell); shift the stored field by k cells (exact copy,
         clean air flows in, gas shifted off the grid is lost); r -= k*cell;
      2. emit: add q*dt bilinearly at the centroid of the parcel released during the step,
         source + w*dt/2 (ground frame), i.e. minus r in the stored frame; with
         `smoothing_age` a further w * `smoothing_age_s` downwind;
      3. diffuse, a = D*dt/cell^2: `diffusion='explicit'` (default) applies the kernel
         [a', 1-2a', a'] along each axis in n = `explicit_substeps(a)` passes of a' = a/n,
         half of them before the emission, so the parcel (mean age dt/2 at the step's end)
         gets half a step of diffusion; 'implicit' solves backward Euler with the 5-point
         Laplacian by Jacobi sweeps to `diffusion_tol`, after the emission (the parcel gets
         a whole step: a first-order time error that backward Euler's heavy-tailed kernel
         partly hides near the source). Both grow a puff's variance by exactly 2*D*dt per
         axis and keep its centroid and mass (away from the edges).
    Reads are bilinear at x - r. The only smoothing is one bilinear splat per parcel and one
    bilinear read (each adds f(1-f) cell^2 < cell^2/4 of variance per axis, f the sub-cell
    fraction; cell^2/6 on average). That excess makes every parcel look older than it is,
    so a source fitted to a true plume sits downwind of it; `smoothing_age` places each
    parcel where a parcel of the age its cross-wind variance says would be (the splat's
    own, from its sub-cell fractions this step, plus the read's mean).
    The stored domain (where gas can exist) is the grid displaced by r (< half a cell).

    Footprint (`footprint_tol` > 0, explicit diffusion only): after each step, cells under
    footprint_tol * q dt / cell^2 are set to 0 and the step works only on the bounding box
    of the rest (the shift, the passes, one cell further per pass). The cost then follows
    the plume, not the domain: in a steady wind a strip downwind of the source. 0 (the
    default): the whole grid, exactly as without it. `merge_passes` (with the footprint):
    the step's diffusion in the fewest passes of a <= EXPLICIT_MAX_A, the emission
    alternately before and after them: the same variance per step, an approximation of the
    split passes (a = 0.15: half the passes; tested against them).
    """

    def __init__(
        self, grid: Grid, source_east_m: float, source_north_m: float, release_rate: float,
        diffusivity_m2ps: float, dt_s: float, t0_s: float = 0.0, backend: str = "numba",
        diffusion_tol: float = DIFFUSION_TOL, diffusion: str = "explicit",
        footprint_tol: float = 0.0, merge_passes: bool = False, smoothing_age: bool = False,
    ) -> None:
        if diffusion not in DIFFUSION_SCHEMES:
            raise ValueError(f"diffusion must be one of {DIFFUSION_SCHEMES}, not {diffusion!r}")
        if footprint_tol < 0:
            raise ValueError("footprint_tol must be >= 0")
        super().__init__(grid, source_east_m, source_north_m, release_rate, diffusivity_m2ps,
                         dt_s, t0_s, backend, diffusion_tol)
        self.diffusion = diffusion
        #: emit each parcel a further w * smoothing_age_s downwind (see the class docstring)
        self.smoothing_age = bool(smoothing_age)
        self.n_substeps = explicit_substeps(self.diffusion_number)
        self._r_e = 0.0  # stored-frame offset r (m)
        self._r_n = 0.0
        self._centre_idx: tuple[np.ndarray, np.ndarray] | None = None
        self.footprint_tol = float(footprint_tol)
        self._footprint = (self.footprint_tol > 0 and diffusion == "explicit"
                           and self.n_substeps > 0)
        self._thr = self.footprint_tol * abs(self.release_rate) * self.dt_s / grid.cell_m**2
        #: passes per step of the footprint: n_substeps, split half before and half after
        #: the emission; with merge_passes the fewest passes of a <= EXPLICIT_MAX_A, the
        #: emission before them on even steps and after them on odd ones
        self.merge_passes = bool(merge_passes) and self._footprint
        self.footprint_passes = (max(1, math.ceil(self.diffusion_number / EXPLICIT_MAX_A
                                                  - 1e-12)) if self.merge_passes
                                 else self.n_substeps)
        self._box = np.array([1, 0, 1, 0], dtype=np.int64)  # nonzero cells, see shift_box
        # per padded row, the columns that may be nonzero (diffuse_explicit_spans)
        self._lo = np.ones(grid.n_north + 2, dtype=np.int64)
        self._hi = np.zeros(grid.n_north + 2, dtype=np.int64)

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
            self._k.shift_spans(self._lo, self._hi, self._box, kj, ki, self.grid.n_east,
                                self.grid.n_north)
        a = self.diffusion_number / self.footprint_passes
        if self.merge_passes:
            before = 0 if self.n_steps % 2 == 0 else self.footprint_passes
        else:
            before = self.footprint_passes // 2
        after = self.footprint_passes - before
        if before:
            self._k.diffuse_explicit_spans(self._c, self._tmp, a, before, self._box, self._lo,
                                           self._hi, 0.0)
        fe, fn = self._emission_point(wind_east_mps, wind_north_mps)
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
                for j in range(lo_j, hi_j + 1):
                    if self._lo[j] > self._hi[j]:
                        self._lo[j], self._hi[j] = lo_i, hi_i
                    else:
                        self._lo[j] = min(self._lo[j], lo_i)
                        self._hi[j] = max(self._hi[j], hi_i)
        # trimming every FOOTPRINT_EVERY steps costs a pass; the box grows a few cells between
        trim = self._thr if self.n_steps % FOOTPRINT_EVERY == 0 else 0.0
        if after or trim:
            self._k.diffuse_explicit_spans(self._c, self._tmp, a, after, self._box, self._lo,
                                           self._hi, trim)
        self.n_steps += 1

    def _emission_point(self, wind_east_mps: float, wind_north_mps: float
                        ) -> tuple[float, float]:
        """Where this step's parcel is added, in the stored frame (m)."""
        e = self.source_east_m + 0.5 * self.dt_s * wind_east_mps - self._r_e
        n = self.source_north_m + 0.5 * self.dt_s * wind_north_mps - self._r_n
        s2 = wind_east_mps**2 + wind_north_mps**2
        if not self.smoothing_age or s2 == 0.0:
            return e, n
        fx, fy = (float(v) % 1.0 for v in self.grid.to_index(e, n))
        h2 = self.grid.cell_m**2
        cross = (wind_north_mps**2 * fx * (1 - fx) + wind_east_mps**2 * fy * (1 - fy)) / s2
        age = smoothing_age_s(self.grid.cell_m, self.diffusivity_m2ps, cross * h2)
        return e + age * wind_east_mps, n + age * wind_north_mps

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
        self._deposit(*self._emission_point(wind_east_mps, wind_north_mps))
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

    def add_shifted_grid(self, east_m: float, north_m: float, first_east_m: float,
                         first_north_m: float, stride: int, shape: tuple[int, int],
                         weight: float, out: np.ndarray) -> None:
        """out += weight * `sample_shifted` at one point (m) for the shifts of a regular
        grid: (n_north, n_east) = shape, the first at (first_east_m, first_north_m), `stride`
        cells apart, flattened row-major into out (n_north * n_east,). Reads only the shifts
        whose stencil meets the footprint; the same values as `sample_shifted` to rounding
        (the stencil's fractions are computed once, ~1e-15 relative)."""
        ix, jy = self.grid.to_index(east_m - self._r_e, north_m - self._r_n)
        h = self.grid.cell_m
        box = (self._box if self._footprint else
               np.array([1, self.grid.n_north, 1, self.grid.n_east], dtype=np.int64))
        self._k.add_shifted_grid(self._c, float(ix) - first_east_m / h,
                                 float(jy) - first_north_m / h, int(stride), int(shape[1]),
                                 int(shape[0]), box, float(weight), out)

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
        self._lo, self._hi = fluid_reference.row_spans(self._c)
