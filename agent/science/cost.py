"""The memory model of one estimate (docs/DESIGN.md, "Cost as the work grows") and the
refusal, before any work, of a run over model.memory_budget_mb. Bytes and MB."""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.io.config import Config
from agent.science.coarse_to_fine import refine_factor
from agent.science.ogs import SCORE_BLOCK, SearchGrid, model_grid

#: Bytes per candidate beyond M's rows: candidate points, the scores and the posterior's
#: (candidates x release levels) work arrays (4 of them), its maps and the exclusion map.
_BYTES_PER_CANDIDATE_LEVEL = 4 * 8
_BYTES_PER_CANDIDATE = 12 * 8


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


def cost(cfg: Config, n_windows: int, refine: bool = False) -> Cost:
    """The memory model (see docs/DESIGN.md, cost): the simulation's 3 padded fields; per
    candidate, M's rows (a doubling buffer: up to 2x the windows, at least 16) and the
    matrix() copy, 4 arrays of the release levels in scoring and the posterior, a dozen
    maps; the scoring's blocks. Checked against tracemalloc peaks of `agent localize`.
    `refine` (offline) with `refine_factor`: the coarse pass's candidates and at most
    model.coarse_to_fine_candidates fine ones are scored, every fine one holds the maps."""
    mg = model_grid(cfg)
    sg = SearchGrid.over(cfg.east_range, cfg.north_range, cfg.model.candidate_spacing_m)
    m = sg.east.size * sg.north.size
    k = max(int(n_windows), 1)
    rows = max(16, 2 * k) + k
    lv = cfg.model.release_levels
    per = 8 * rows + _BYTES_PER_CANDIDATE_LEVEL * lv + _BYTES_PER_CANDIDATE
    f = refine_factor(cfg) if refine else 0
    block = 3 * 8 * min(m, SCORE_BLOCK) * lv * cfg.model.model_error_levels
    if not f:
        cand = m * per
    else:  # one pass at a time; the coarse pass's M and scores are kept for the answer
        m_c = -(-sg.east.size // f) * -(-sg.north.size // f)
        cand = (max(m_c, min(m, cfg.model.coarse_to_fine_candidates)) * per
                + m_c * 8 * (k + lv) + m * _BYTES_PER_CANDIDATE)
    return Cost(sim_cells=mg.n_east * mg.n_north, candidates=m, windows=k,
                sim_bytes=3 * 8 * (mg.n_east + 2) * (mg.n_north + 2),
                candidate_bytes=cand + block)


def check_cost(cfg: Config, n_windows: int, budget_mb: float | None = None,
               refine: bool = False) -> Cost:
    """Refuse, before any work, a run whose memory (`cost`) exceeds model.memory_budget_mb:
    a ConfigError naming the field to change and the value that fits."""
    from agent.io.config import ConfigError, memory_budget_mb

    c = cost(cfg, n_windows, refine)
    budget = memory_budget_mb(cfg) if budget_mb is None else budget_mb
    mb = c.total_bytes / 2**20
    if mb <= budget:
        return c
    sim_mb, cand_mb = c.sim_bytes / 2**20, c.candidate_bytes / 2**20
    room = budget - sim_mb
    what = (f"{c.candidates:,} candidates and {c.windows} observation windows need "
            f"~{cand_mb:,.0f} MB, the {c.sim_cells:,}-cell simulation ~{sim_mb:,.0f} MB: "
            f"{mb:,.0f} MB in all, over model.memory_budget_mb ({budget:,.0f} MB)")
    if cand_mb >= sim_mb and room > 0:
        # candidates scale as 1 / spacing^2
        need = cfg.model.candidate_spacing_m * math.sqrt(cand_mb / (0.9 * room))
        raise ConfigError(f"model.candidate_spacing_m: {cfg.model.candidate_spacing_m:g} m "
                          f"on this site: {what}; use model.candidate_spacing_m: "
                          f"{math.ceil(need * 10) / 10:g} or more, a smaller site, or a "
                          "larger model.memory_budget_mb")
    need = cfg.model.cell_m * math.sqrt(sim_mb / (0.5 * max(budget, 1.0)))
    raise ConfigError(f"model.cell_m: {cfg.model.cell_m:g} m on this site: {what}; use "
                      f"model.cell_m: {math.ceil(need * 10) / 10:g} or more, a smaller site, "
                      "or a larger model.memory_budget_mb")
