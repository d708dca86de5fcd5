"""The memory and time models of one estimate (docs/DESIGN.md, "Cost as the work grows")
and the refusal, before any work, of a run over model.memory_budget_mb or
model.time_budget_s. Bytes, MB, seconds."""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.science.coarse_to_fine import coarse_params, refine_factor
from agent.science.fluid import choose_dt, explicit_substeps
from agent.science.meander import MEANDER_NODES
from agent.science.ogs import (
    DIRECTION_NODES,
    EXACT_MAX_CELLS,
    SCORE_BLOCK,
    SHARP,
    CandidateGrid,
    model_grid,
    spinup_s,
)
from agent.science.params import OGSParams

#: Bytes per candidate beyond M's rows: candidate points, the scores and the posterior's
#: (candidates x release levels) work arrays (4 of them), its maps and the exclusion map.
_BYTES_PER_CANDIDATE_LEVEL = 4 * 8
_BYTES_PER_CANDIDATE = 12 * 8


def simulation_runs(params: OGSParams, refine: bool = False) -> int:
    """Simulations one pass over the candidate grid runs (`agent.search.run.start_ogs`):
    one per physics member with several model.physics_members (`PhysicsEnsemble`, no
    meander), else MEANDER_NODES with model.meander_sd_deg (one per bias node), else 1;
    the coarse-to-fine path runs one (its passes score custom points: no ensemble, no
    meander)."""
    m = params.model
    if refine and refine_factor(params):
        return 1
    if len(m.physics_members) > 1:
        return len(m.physics_members)
    return MEANDER_NODES if m.meander_sd_deg > 0 else 1


class CostError(ValueError):
    """A run over its memory or time budget: the message names the setting to change and
    the value that fits."""


@dataclass(frozen=True)
class Cost:
    """What one OGS run holds (bytes) and does, from the config and the flight's size."""

    sim_cells: int
    candidates: int
    windows: int
    sim_bytes: int
    candidate_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.sim_bytes + self.candidate_bytes


def cost(params: OGSParams, n_windows: int, refine: bool = False) -> Cost:
    """The memory model (see docs/DESIGN.md, cost): the simulation's 3 padded fields; per
    candidate, M's rows (a doubling buffer: up to 2x the windows, at least 16) and the
    matrix() copy, with the encounter ring its factor and scaled copies, 4 arrays of the
    release levels in scoring and the posterior, a dozen maps; the scoring's blocks.
    Checked against tracemalloc peaks of `agent localize`. `refine` (offline) with
    `refine_factor`: the coarse pass's candidates and at most
    model.coarse_to_fine_candidates fine ones are scored, every fine one holds the maps."""
    mg = model_grid(params)
    sg = CandidateGrid.over(params.east_range, params.north_range, params.model.candidate_spacing_m)
    m = sg.east.size * sg.north.size
    k = max(int(n_windows), 1)
    rows = max(16, 2 * k) + k
    lv = params.model.release_levels
    runs = simulation_runs(params, refine)
    # the encounter likelihood's ring (model.encounter_near_m / _far_m): its (k, m) factor
    # and the scaled copies of M and of each meander node's matrix
    ring = (8 * k * (runs + 2) if params.model.encounter_near_m > 0
            or params.model.encounter_far_m > 0 else 0)
    per = 8 * rows * runs + ring + _BYTES_PER_CANDIDATE_LEVEL * lv + _BYTES_PER_CANDIDATE
    f = refine_factor(params) if refine else 0
    regimes = 2 if SHARP.prior > 0 else 1
    # each regime's (error scales x block x levels) stack and the regimes' mixture
    block = 8 * min(m, SCORE_BLOCK) * lv * (3 * params.model.model_error_levels
                                            + 3 * regimes)
    if not f:
        cand = m * per
    else:  # one pass at a time; the coarse pass's M and scores are kept for the answer
        m_c = -(-sg.east.size // f) * -(-sg.north.size // f)
        cand = (max(m_c, min(m, params.model.coarse_to_fine_candidates)) * per
                + m_c * 8 * (k + lv) + m * _BYTES_PER_CANDIDATE)
    return Cost(sim_cells=mg.n_east * mg.n_north, candidates=m, windows=k,
                sim_bytes=3 * 8 * (mg.n_east + 2) * (mg.n_north + 2) * runs,
                candidate_bytes=cand + block)


def check_cost(params: OGSParams, n_windows: int, budget_mb: float | None = None,
               refine: bool = False) -> Cost:
    """Refuse, before any work, a run whose memory (`cost`) exceeds model.memory_budget_mb:
    a CostError naming the field to change and the value that fits."""
    c = cost(params, n_windows, refine)
    budget = params.memory_budget_mb if budget_mb is None else budget_mb
    mb = c.total_bytes / 2**20
    if mb <= budget:
        return c
    sim_mb, cand_mb = c.sim_bytes / 2**20, c.candidate_bytes / 2**20
    room = budget - sim_mb
    sims, alt = _simulations(params, c.sim_cells, refine)
    what = (f"{c.candidates:,} candidates and {c.windows} observation windows need "
            f"~{cand_mb:,.0f} MB, {sims} ~{sim_mb:,.0f} MB: "
            f"{mb:,.0f} MB in all, over model.memory_budget_mb ({budget:,.0f} MB)")
    if cand_mb >= sim_mb and room > 0:
        # candidates scale as 1 / spacing^2
        need = params.model.candidate_spacing_m * math.sqrt(cand_mb / (0.9 * room))
        raise CostError(f"model.candidate_spacing_m: {params.model.candidate_spacing_m:g} m "
                          f"on this site: {what}; use model.candidate_spacing_m: "
                          f"{math.ceil(need * 10) / 10:g} or more, a smaller site{alt}, or a "
                          "larger model.memory_budget_mb")
    need = params.model.cell_m * math.sqrt(sim_mb / (0.5 * max(budget, 1.0)))
    raise CostError(f"model.cell_m: {params.model.cell_m:g} m on this site: {what}; use "
                      f"model.cell_m: {math.ceil(need * 10) / 10:g} or more, a smaller "
                      f"site{alt}, or a larger model.memory_budget_mb")


def _simulations(params: OGSParams, cells: int, refine: bool = False) -> tuple[str, str]:
    """The simulation(s) of a refusal's message, and the meander's alternative fix."""
    runs = simulation_runs(params, refine)
    if runs == 1:
        return f"the {cells:,}-cell simulation", ""
    return (f"the {runs} {cells:,}-cell simulations (model.meander_sd_deg: one per bias "
            "node)", ", model.meander_sd_deg: 0 (one simulation)")


#: The time model's constants (s), measured with `sim_harness.bench.time_model_constants`
#: on one core of a shared 2-core x86-64 machine (load 2-4), rounded up: an explicit pass
#: per cell (a grid over 4 MB: memory-bound; a smaller one stays in cache), one step's
#: Python overhead, a read's Python overhead (advance, runs, the add), a read per
#: candidate (generic bilinear + the add into M; the grid read of the large-site path),
#: scoring per candidate x release level x error scale (the
#: fixed part) and per window more, the posterior summary and exclusion map per candidate x
#: level, and what any run costs (windows, ambient, summary).
T_PASS_CELL = 1.5e-9
T_PASS_CELL_SMALL = 0.6e-9
T_STEP = 40e-6
T_READ_CALL = 80e-6
T_READ = 10e-9
T_READ_GRID = 2.5e-9
T_SCORE = 15e-9
T_SCORE_WINDOW = 0.8e-9
T_POSTERIOR = 50e-9
T_FIXED = 0.1
#: Share of the 2x domain the footprint simulation works on (docs/DESIGN.md, "Why the
#: science's settings are what they are").
FOOTPRINT_SHARE = 0.25


@dataclass(frozen=True)
class TimeCost:
    """Modelled seconds of one estimate: simulation, reads, scoring (incl. the posterior)."""

    sim_s: float
    read_s: float
    score_s: float
    steps: int
    candidates: int

    @property
    def total_s(self) -> float:
        return self.sim_s + self.read_s + self.score_s


def _pass_time(params: OGSParams, steps: int, reads: int, candidates: int, windows: int,
               grid_reads: bool) -> TimeCost:
    """One OGS pass of `steps` simulation steps, `reads` reads of `candidates`."""
    m = params.model
    mg = model_grid(params)
    cells = mg.n_east * mg.n_north
    dt = (choose_dt(mg.cell_m, m.diffusivity_m2ps, m.max_wind_mps, courant=m.courant)
          if m.dt_s == "auto" else float(m.dt_s))
    a = m.diffusivity_m2ps * dt / mg.cell_m**2
    big = cells > EXACT_MAX_CELLS
    passes = max(1, math.ceil(a / 0.25 - 1e-12)) if big else max(explicit_substeps(a), 1)
    if m.diffusion == "implicit":
        passes = 20  # ~ the Jacobi sweeps of a step at a <= 1 (choose_dt)
    worked = cells * (FOOTPRINT_SHARE if big else 1.0)
    per_cell = T_PASS_CELL if 24 * cells > 4 * 2**20 else T_PASS_CELL_SMALL
    sim = steps * (T_STEP + (passes + big / 8) * worked * per_cell)
    nodes = max(1, DIRECTION_NODES) if m.direction_sd_deg > 0 else 1
    read = reads * (T_READ_CALL + candidates * nodes * (
        T_READ_GRID if grid_reads and nodes == 1 else T_READ))
    e_lv = max(1, m.model_error_levels) * (2 if SHARP.prior > 0 else 1)  # both regimes
    score = T_FIXED + candidates * m.release_levels * (
        e_lv * (T_SCORE + windows * T_SCORE_WINDOW) + T_POSTERIOR)
    runs = simulation_runs(params) if grid_reads else 1  # (the refined passes: one)
    return TimeCost(sim * runs, read * runs, score, steps, candidates)


def time_cost(params: OGSParams, n_windows: int, duration_s: float, n_readings: int | None = None,
              refine: bool = False, wind_speed_mps: float = 0.5) -> TimeCost:
    """The time model (docs/DESIGN.md, cost): simulation steps (the readings' `duration_s`
    plus the spin-up at `wind_speed_mps`; 0.5 m/s, the slowest, gives the longest 'auto'
    spin-up) x passes x the cells worked on, one read of every candidate per step with
    readings (at most `n_readings`), the scoring of candidates x release levels x error
    scales x windows; `refine` (offline) with `refine_factor`: both coarse-to-fine passes,
    the fine one over at most model.coarse_to_fine_candidates."""
    m = params.model
    mg = model_grid(params)
    dt = (choose_dt(mg.cell_m, m.diffusivity_m2ps, m.max_wind_mps, courant=m.courant)
          if m.dt_s == "auto" else float(m.dt_s))
    span = max(float(duration_s), 0.0) + spinup_s(params, wind_speed_mps)
    steps = math.ceil(span / dt)
    reads = steps if n_readings is None else min(int(n_readings), steps)
    k = max(int(n_windows), 1)
    sg = CandidateGrid.over(params.east_range, params.north_range, m.candidate_spacing_m)
    n = sg.east.size * sg.north.size
    f = refine_factor(params) if refine else 0
    if not f:
        return _pass_time(params, steps, reads, n, k, grid_reads=True)
    coarse = coarse_params(params, f)
    c_dt = (choose_dt(coarse.model.cell_m, m.diffusivity_m2ps, m.max_wind_mps,
                      courant=m.courant) if m.dt_s == "auto" else float(coarse.model.dt_s))
    c_steps = math.ceil(span / c_dt)
    n_c = -(-sg.east.size // f) * -(-sg.north.size // f)
    one = _pass_time(coarse, c_steps, min(reads, c_steps), n_c, k, grid_reads=False)
    two = _pass_time(params, steps, reads, min(n, m.coarse_to_fine_candidates), k,
                     grid_reads=False)
    return TimeCost(one.sim_s + two.sim_s, one.read_s + two.read_s,
                    one.score_s + two.score_s + n * T_POSTERIOR * m.release_levels, steps, n)


def time_budget_s(params: OGSParams) -> float:
    """model.time_budget_s in s ('auto': flight.max_flight_s, an estimate no longer than
    the flight it explains)."""
    b = params.model.time_budget_s
    return float(params.flight.max_flight_s if b == "auto" else b)


def check_time(params: OGSParams, n_windows: int, duration_s: float,
               n_readings: int | None = None, refine: bool = False,
               wind_speed_mps: float = 0.5) -> TimeCost:
    """Refuse, before any work, a run whose modelled time (`time_cost`) exceeds
    model.time_budget_s: a CostError naming the field to change and the value that fits."""
    c = time_cost(params, n_windows, duration_s, n_readings, refine, wind_speed_mps)
    budget = time_budget_s(params)
    if c.total_s <= budget:
        return c
    m = params.model
    runs = simulation_runs(params, refine)
    each = f" in each of {runs} simulations (model.meander_sd_deg)" if runs > 1 else ""
    what = (f"{c.steps:,} simulation steps over {duration_s:,.0f} s of readings and the "
            f"spin-up{each} (~{c.sim_s:,.0f} s) and {c.candidates:,} candidates (reads and "
            f"scoring ~{c.read_s + c.score_s:,.0f} s): ~{c.total_s:,.0f} s by the cost "
            f"model, over model.time_budget_s ({budget:,.0f} s)")
    alt = _simulations(params, 0, refine)[1]
    tail = f", a shorter flight{alt}, or a larger model.time_budget_s"
    if c.sim_s > 0.5 * budget or c.sim_s >= c.read_s + c.score_s:
        # cells ~ 1/cell^2, steps ~ 1/cell with 'auto' dt (fixed dt: only the cells)
        power = 3.0 if m.dt_s == "auto" else 2.0
        room = max(budget - c.read_s - c.score_s, 0.1 * budget)
        need = m.cell_m * (c.sim_s / (0.9 * room)) ** (1.0 / power)
        raise CostError(f"model.cell_m: {m.cell_m:g} m on this site: {what}; use "
                          f"model.cell_m: {math.ceil(need * 10) / 10:g} or more{tail}")
    room = max(budget - c.sim_s, 0.1 * budget)  # candidates ~ 1 / spacing^2
    need = m.candidate_spacing_m * math.sqrt((c.read_s + c.score_s) / (0.9 * room))
    raise CostError(f"model.candidate_spacing_m: {m.candidate_spacing_m:g} m on this "
                      f"site: {what}; use model.candidate_spacing_m: "
                      f"{math.ceil(need * 10) / 10:g} or more{tail}")
