"""Benchmark of the stable-fluids simulators: numba kernels vs the numpy reference.

`bench_step()` returns the figures; `python -m sim_harness.bench_fluid` prints a table.
Setup: n x n cells of 1 m, D = 1 m^2/s, wind (2.5, 1.5) m/s, dt from `choose_dt`
(courant 0.5: dt = 0.171 s, a = D*dt/cell^2 = 0.171: 2 explicit passes, or 22 Jacobi sweeps
per step for the implicit scheme at tol 1e-8). JIT compile and first-touch costs are
excluded by warm-up steps. TurbulentPlume is timed with both density
advection schemes: "bfecc" (the default, `turbulent_numba_ms`) and Stam's "semi_lagrangian"
(`turbulent_sl_numba_ms`).
"""

from __future__ import annotations

import math
import statistics
import time

import numba
import numpy as np

from agent.science.fluid import Grid, UniformWindPlume, choose_dt
from sim_harness.truth.turbulent import TurbulentPlume

WIND = (2.5, 1.5)  # m/s
DIFFUSIVITY = 1.0  # m^2/s
OGS_POINTS, OGS_SHIFTS = 480, 6400  # measurements x candidate sources


def _ms_per_step(sim: UniformWindPlume | TurbulentPlume, steps: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        sim.step(*WIND)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(*WIND)
    return (time.perf_counter() - t0) / steps * 1e3


def _ms_sample_shifted(sim: UniformWindPlume, repeats: int) -> float:
    rng = np.random.default_rng(0)
    half = 0.25 * sim.grid.width_m
    pe, pn = rng.uniform(-half, half, (2, OGS_POINTS))
    side = round(math.sqrt(OGS_SHIFTS))
    se, sn = (a.ravel() for a in np.meshgrid(np.linspace(-half, half, side),
                                             np.linspace(-half, half, side)))
    out = np.empty((OGS_POINTS, se.size))
    sim.sample_shifted(pe, pn, se, sn, out=out)  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.sample_shifted(pe, pn, se, sn, out=out)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def bench_step(n: int = 160, steps: int = 200) -> dict:
    """Time one step of UniformWindPlume (numba and reference) and TurbulentPlume (numba; BFECC
    and semi-Lagrangian density advection) on an n x n grid of 1 m cells, plus the One-shot
    Grid Search read (480 points x 6400 shifts).

    Returns a dict of floats: ms per step for each (`turbulent_numba_ms` is the default BFECC
    truth, `turbulent_sl_numba_ms` Stam's semi-Lagrangian one), `speedup` = reference / numba
    for the uniform-wind step, sample_shifted ms (numba and reference), and the setup.
    """
    grid = Grid(n, n, 1.0, -0.5 * n, -0.5 * n)
    dt = choose_dt(grid.cell_m, DIFFUSIVITY, math.hypot(*WIND))
    src = (-0.25 * n, -0.25 * n)
    fast = UniformWindPlume(grid, *src, 1.0, DIFFUSIVITY, dt, backend="numba")
    ref = UniformWindPlume(grid, *src, 1.0, DIFFUSIVITY, dt, backend="reference")
    imp = {be: UniformWindPlume(grid, *src, 1.0, DIFFUSIVITY, dt, backend=be,
                                diffusion="implicit") for be in ("numba", "reference")}
    turb = TurbulentPlume(grid, *src, 1.0, DIFFUSIVITY, dt, backend="numba",
                          density_advection="bfecc")
    turb_sl = TurbulentPlume(grid, *src, 1.0, DIFFUSIVITY, dt, backend="numba",
                             density_advection="semi_lagrangian")
    uniform_numba = _ms_per_step(fast, steps)
    uniform_ref = _ms_per_step(ref, max(steps // 4, 1))
    implicit_numba = _ms_per_step(imp["numba"], steps)
    implicit_ref = _ms_per_step(imp["reference"], max(steps // 8, 1))
    turbulent = _ms_per_step(turb, steps)
    turbulent_sl = _ms_per_step(turb_sl, steps)
    return {
        "n": float(n),
        "dt_s": dt,
        "diffusion_passes": float(fast.n_substeps),
        "diffusion_sweeps": float(imp["numba"].n_sweeps),
        "threads": float(numba.get_num_threads()),
        "uniform_numba_ms": uniform_numba,
        "uniform_reference_ms": uniform_ref,
        "speedup": uniform_ref / uniform_numba,
        "uniform_implicit_numba_ms": implicit_numba,
        "uniform_implicit_reference_ms": implicit_ref,
        "turbulent_numba_ms": turbulent,
        "turbulent_sl_numba_ms": turbulent_sl,
        "sample_shifted_numba_ms": _ms_sample_shifted(fast, 20),
        "sample_shifted_reference_ms": _ms_sample_shifted(ref, 2),
    }


def main() -> None:
    r = bench_step()
    n = int(r["n"])
    print(f"stable fluids, {n}x{n} cells of 1 m, dt = {r['dt_s']:.3f} s, "
          f"{int(r['diffusion_passes'])} explicit passes or {int(r['diffusion_sweeps'])} "
          f"Jacobi sweeps/step, {int(r['threads'])} numba threads")
    print(f"{'figure':<44}{'numba':>10}{'reference':>12}{'ratio':>8}")
    print(f"{'UniformWindPlume.step (ms)':<44}{r['uniform_numba_ms']:>10.3f}"
          f"{r['uniform_reference_ms']:>12.3f}{r['speedup']:>8.1f}")
    print(f"{'UniformWindPlume.step, implicit (ms)':<44}{r['uniform_implicit_numba_ms']:>10.3f}"
          f"{r['uniform_implicit_reference_ms']:>12.3f}"
          f"{r['uniform_implicit_reference_ms'] / r['uniform_implicit_numba_ms']:>8.1f}")
    print(f"{'TurbulentPlume.step, BFECC density (ms)':<44}{r['turbulent_numba_ms']:>10.3f}"
          f"{'-':>12}{'-':>8}")
    print(f"{'TurbulentPlume.step, semi-Lagrangian (ms)':<44}"
          f"{r['turbulent_sl_numba_ms']:>10.3f}{'-':>12}{'-':>8}")
    ss_ratio = r["sample_shifted_reference_ms"] / r["sample_shifted_numba_ms"]
    print(f"{f'sample_shifted {OGS_POINTS}x{OGS_SHIFTS} (ms)':<44}"
          f"{r['sample_shifted_numba_ms']:>10.3f}{r['sample_shifted_reference_ms']:>12.3f}"
          f"{ss_ratio:>8.1f}")


if __name__ == "__main__":
    main()
