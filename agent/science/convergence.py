"""When a search may stop: leak detection and a convergence decision that means it.

Pure functions of the readings so far (positions local east/north m, gas in sensor units)
and of the posterior's summary; no I/O, no clocks, so the mission loop and the evaluation
call the same code and tests can feed them hidden truths.

Detection (a stand-in until the estimator's own `Posterior.p_leak` is merged): under the
no-source hypothesis every reading is ambient plus the sensor's floor noise, N(0,
noise_floor^2). A reading is a *hit* when it exceeds the ambient by `z` floors; the leak
is detected with at least `min_hits` hits (one spike is a glitch, not a plume). With z 4
and 2 hits, a 600-reading mission with no source detects one with probability ~2e-4.

Convergence: the credible-region rules (small 95% area, or a stable MAP in a bounded
area) only propose; the proposal is accepted when
  1. the leak is detected,
  2. some hover was within `visit_m` of the estimate (a small region far from every reading
     is the model's extrapolation, not a finding), and
  3. a posterior-predictive check of the hovers near the estimate passes: each such
     hover's mean excess is compared with what the MAP hypothesis predicted there, with the
     model's own variance for a hover mean; the sum of squared standardised residuals must
     be plausible under chi^2 (p >= `ppc_alpha`), and some hover near the estimate must
     have seen gas (a real source is where the gas is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detection:
    detected: bool
    n_hits: int  # readings above ambient + z * noise_floor
    max_excess: float  # largest reading minus ambient, sensor units
    threshold: float  # the hit level above ambient, sensor units


def detect(gas: np.ndarray, ambient: float, noise_floor: float, *, z: float = 4.0,
           min_hits: int = 2) -> Detection:
    """Leak detected from readings `gas` (k,) against `ambient` (sensor units) and the
    sensor's additive noise `noise_floor` (sensor units, 1 sigma). See the module doc."""
    g = np.asarray(gas, dtype=float) - float(ambient)
    thr = z * max(float(noise_floor), 1e-12)
    hits = int(np.count_nonzero(g > thr))
    return Detection(hits >= min_hits, hits, float(g.max()) if g.size else 0.0, thr)


@dataclass(frozen=True)
class HoverSummary:
    """One hover: where (m), how many readings, the mean observed and predicted excess over
    ambient (sensor units; predicted under the MAP hypothesis at its fitted release)."""

    east_m: float
    north_m: float
    n: int
    observed: float
    predicted: float


def hover_summaries(east_m, north_m, excess, predicted, max_move_m: float = 3.0
                    ) -> list[HoverSummary]:
    """Group time-ordered readings into hovers (consecutive readings within `max_move_m` of
    the run's first) and average each; all arrays (k,)."""
    e, n = np.asarray(east_m, float), np.asarray(north_m, float)
    g, p = np.asarray(excess, float), np.asarray(predicted, float)
    out, start = [], 0
    for i in range(1, len(e) + 1):
        if i == len(e) or math.hypot(e[i] - e[start], n[i] - n[start]) > max_move_m:
            sl = slice(start, i)
            out.append(HoverSummary(float(e[sl].mean()), float(n[sl].mean()), i - start,
                                    float(g[sl].mean()), float(p[sl].mean())))
            start = i
    return out if len(e) else []


def _chi2_sf(x: float, k: int) -> float:
    """Survival function of chi^2 with k (integer) degrees of freedom, closed form."""
    if k <= 0:
        return 1.0
    h = max(x, 0.0) / 2.0
    if k % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, k // 2):
            term *= h / i
            total += term
        return min(1.0, math.exp(-h) * total)
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(h) / math.gamma(1.5) if h > 0 else 0.0
    for i in range(1, (k - 1) // 2 + 1):
        total += math.exp(-h) * term
        term *= h / (i + 0.5)
    return min(1.0, total)


@dataclass(frozen=True)
class PredictiveCheck:
    passed: bool
    n_hovers: int  # hovers within radius of the estimate
    chi2: float
    p_value: float
    saw_gas: bool  # a nearby hover's mean excess above the detection threshold


def predictive_check(hovers: list[HoverSummary], est_en: tuple[float, float], *,
                     radius_m: float, noise_floor: float, rel_sigma: float,
                     readings_per_sample: float, gas_threshold: float,
                     alpha: float = 0.05) -> PredictiveCheck:
    """Posterior-predictive test of the hovers within `radius_m` of the estimate `est_en`.

    A hover mean of n readings has variance floor^2 / n_eff + rel_sigma^2 pred^2, n_eff =
    n / readings_per_sample (correlated readings): the floor averages down, the model's
    relative error (`rel_sigma`, sensor and model error together) does not."""
    near = [h for h in hovers
            if math.hypot(h.east_m - est_en[0], h.north_m - est_en[1]) <= radius_m]
    chi2 = 0.0
    for h in near:
        n_eff = max(h.n / max(readings_per_sample, 1e-9), 1.0)
        var = noise_floor**2 / n_eff + rel_sigma**2 * h.predicted**2
        chi2 += (h.observed - h.predicted) ** 2 / max(var, 1e-12)
    p = _chi2_sf(chi2, len(near))
    saw = any(h.observed > gas_threshold for h in near)
    return PredictiveCheck(bool(near) and p >= alpha and saw, len(near), chi2, p, saw)


@dataclass(frozen=True)
class Verdict:
    converged: bool
    reason: str
    confirm: bool = False  # proposed but not yet supported: fly to the estimate next


def decide(proposal: str | None, detection: Detection, check: PredictiveCheck,
           nearest_reading_m: float, visit_m: float) -> Verdict:
    """Accept a convergence `proposal` (the credible-region rule's reason, or None) only
    with a detection, a visit within `visit_m` of the estimate and a passed check."""
    if proposal is None:
        return Verdict(False, "no proposal")
    if not detection.detected:
        return Verdict(False, f"{proposal}, but no leak detected ({detection.n_hits} "
                       "readings above the detection level)")
    if visit_m > 0 and nearest_reading_m > visit_m:
        return Verdict(False, f"{proposal}, but the nearest hover is {nearest_reading_m:.1f} m "
                       f"from the estimate (> {visit_m:.0f} m)", confirm=True)
    if not check.passed:
        why = ("no hover near the estimate saw gas" if not check.saw_gas
               else f"the readings near the estimate disagree (chi^2 {check.chi2:.1f} over "
               f"{check.n_hovers} hovers, p {check.p_value:.3f})")
        return Verdict(False, f"{proposal}, but {why}", confirm=not check.saw_gas)
    return Verdict(True, f"{proposal}; {check.n_hovers} hovers near the estimate agree "
                   f"(p {check.p_value:.2f})")
