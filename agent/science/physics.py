"""The plume physics that varies, marginalised: one OGS simulation per physics member.

A real plume meanders (its time-averaged width is set by eddies larger than the diffusivity
says) and its direction wanders about the measured wind. Neither is known in advance, and
neither is one number for every site. So the likelihood is averaged over a few *members*,
each a (diffusivity factor, direction spread) pair (`model.physics_members`, the first the
configured physics): member k's model has diffusivity `f_k * model.diffusivity_m2ps` and
direction spread `s_k` degrees (each prediction the mean over the field rotated about the
source, `OneShotGridSearch.read`). Each member is still one simulation thanks to OGS's shift
invariance (one per member, not per candidate).

Mixing: each member's scores are log-likelihood ratios against the same no-source
hypothesis (H0 has no plume, so no physics), so they mix as
    ll_ja = log sum_k pi_k exp(ll_ja^k)      (uniform pi_k),
which keeps p_leak a posterior probability. P(member | readings) is reported
(`Posterior.extra['physics']`). The release levels are the first member's for all.

The exclusion map must hold whatever the physics: a cell counts as "would have been seen"
only as far as every member says so (the minimum over members).

`PhysicsEnsemble` is an `OneShotGridSearch` (the first member) whose `posterior` mixes the
members; the planner reads predictions (`read`, `matrix`) from the most probable member at
the last posterior. Positions local east/north m.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.science.ogs import (
    OneShotGridSearch,
    Posterior,
    exclusion_probability,
    plume_summary,
    posterior_from_scores,
)
from agent.science.params import OGSParams


def member_params(params: OGSParams, member) -> OGSParams:
    """params with member (diffusivity factor, direction spread deg) applied."""
    f, sd = float(member[0]), float(member[1])
    m = params.model
    return dataclasses.replace(params, model=dataclasses.replace(
        m, diffusivity_m2ps=m.diffusivity_m2ps * f, direction_sd_deg=sd,
        physics_members=[[1.0, sd]]))


def members_of(params: OGSParams) -> list[tuple[float, float]]:
    """The configured members as (factor, spread) tuples."""
    return [(float(a), float(b)) for a, b in params.model.physics_members]


def mix_members(scores: list[np.ndarray]) -> np.ndarray:
    """log mean_k exp(scores[k]) elementwise: the member mixture of (m, L) score arrays."""
    s = np.stack(scores)
    mx = s.max(axis=0)
    return mx + np.log(np.mean(np.exp(s - mx), axis=0))


def member_weights(scores: list[np.ndarray]) -> np.ndarray:
    """P(member | readings) (K,): each member's marginal likelihood ratio (mean over
    candidates and release levels of exp(ll)), normalised (uniform member prior)."""
    lm = np.array([float(np.max(s) + np.log(np.mean(np.exp(s - np.max(s))))) for s in scores])
    w = np.exp(lm - lm.max())
    return w / w.sum()


class PhysicsEnsemble(OneShotGridSearch):
    """OGS over several physics members (see the module docstring). Feeds every member the
    same readings; `posterior()` mixes them. Only for grid candidates (no custom points)."""

    def __init__(self, params: OGSParams, t_first_s: float, first_wind_mps: float = 1.0,
                 backend: str = "numba"):
        mem = members_of(params)
        super().__init__(member_params(params, mem[0]), t_first_s, first_wind_mps, backend)
        self.full_cfg = params
        self.others = [OneShotGridSearch(member_params(params, m), t_first_s, first_wind_mps,
                                         backend) for m in mem[1:]]
        for o in self.others:  # one release prior for every member
            o.min_release_rate, o.levels = self.min_release_rate, self.levels
        self.member_list = mem
        self.best = 0  # the most probable member at the last posterior

    @property
    def members(self) -> list[OneShotGridSearch]:
        return [self, *self.others]

    def add_readings(self, t_s, east_m, north_m, gas, wind) -> None:
        super().add_readings(t_s, east_m, north_m, gas, wind)
        for o in self.others:
            o.add_readings(t_s, east_m, north_m, gas, wind)

    def _member_matrix(self, k: int) -> np.ndarray:
        return OneShotGridSearch.matrix(self) if k == 0 else self.others[k - 1].matrix()

    def matrix(self) -> np.ndarray:
        """M of the most probable member, (k, m)."""
        return self._member_matrix(self.best)

    def read(self, east_m, north_m, out=None, candidates=None) -> np.ndarray:
        """Unit-release predictions of the most probable member (see OneShotGridSearch)."""
        if self.best == 0:
            return OneShotGridSearch.read(self, east_m, north_m, out=out,
                                          candidates=candidates)
        return self.others[self.best - 1].read(east_m, north_m, out=out,
                                               candidates=candidates)

    def posterior(self) -> Posterior:
        ambient = self.ambient()
        obs = self.observations(ambient)
        plume = plume_summary(obs, self.params, self.filament_s(ambient))
        Ms = [self._member_matrix(k) for k in range(len(self.members))]
        scores = [o.score(M, obs) for o, M in zip(self.members, Ms, strict=True)]
        ll = mix_members(scores)
        evidence = (mix_members([o.score(M, obs, weigh=False)
                                 for o, M in zip(self.members, Ms, strict=True)])
                    if plume["intermittent"] else None)
        w = member_weights(scores)
        self.best = int(np.argmax(w))
        rate, backend = self.min_release_rate, self.backend
        cfgs = [o.params for o in self.members]
        t_win = self.window_starts()

        def excl() -> np.ndarray:
            return np.min([exclusion_probability(M, obs, rate, c, backend, t_s=t_win)
                           for M, c in zip(Ms, cfgs, strict=True)], axis=0)

        m = self.params.model
        physics = {"members": [list(x) for x in self.member_list],
                   "posterior": [float(x) for x in w], "best": self.best,
                   "diffusivity_m2ps": [float(o.params.model.diffusivity_m2ps)
                                        for o in self.members]}
        return posterior_from_scores(self.grid, ll, self.levels, ambient, self.n,
                                     prior_leak=m.prior_leak, plume_missed=m.plume_missed,
                                     detect_p=m.detect_p,
                                     min_readings=m.min_readings, exclusion=excl,
                                     n_observations=self.n_observations,
                                     evidence_ja=evidence,
                                     extra={"plume": plume, "physics": physics})


def is_ensemble(params: OGSParams) -> bool:
    """More than one physics member configured."""
    return len(params.model.physics_members) > 1

