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
  2. the last hover was within `visit_m` of the estimate (a small region far from every
     reading is the model's extrapolation, not a finding), and
  3. the hovers near the estimate pass an out-of-sample posterior-predictive check: what
     the estimate made before each hover predicted for it (at its fitted release, in the
     wind actually flown) was large enough to test it, and together (`combined_check`)
     they agree with what was seen (out of sample: docs/DESIGN.md, "Why the science's
     settings are what they are").
  4. with an upwind distance u (`flight.converge_upwind_m` > 0), a hover upwind of the
     estimate saw clean air (`upwind_check`): the hovers near an estimate are mostly
     downwind of it, where a source a few metres further upwind explains them as well;
     upwind of the estimate only the true source, if it is further up, puts gas.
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
    informative: bool  # the prediction was large enough for the hover to test it
    observed: float  # hover mean excess over ambient, sensor units
    predicted: float  # what the estimate predicted for it before it was flown
    z: float  # standardised log ratio
    p_value: float  # two-sided, chi^2 with 1 degree of freedom
    east_m: float = math.nan  # where the hover was (local m)
    north_m: float = math.nan
    from_east_m: float = math.nan  # the estimate that made the prediction (local m)
    from_north_m: float = math.nan
    wind_east_mps: float = math.nan  # the model's mean wind over the hover (toward, m/s)
    wind_north_mps: float = math.nan


def predictive_check(observed: float, predicted: float, *, noise_floor: float,
                     rel_sigma: float, n: int, informative_level: float,
                     alpha: float = 0.05, at_en: tuple[float, float] = (math.nan, math.nan),
                     from_en: tuple[float, float] = (math.nan, math.nan),
                     wind_en: tuple[float, float] = (math.nan, math.nan)) -> PredictiveCheck:
    """Out-of-sample posterior-predictive test of one hover near the estimate.

    `predicted` is the hover's mean excess (sensor units) under the estimate made BEFORE
    the hover (its release rate, the wind actually flown), `observed` the hover's mean
    excess. Model errors are multiplicative, so the test is on the log ratio
    log((obs + f) / (pred + f)), f = noise_floor (keeps it finite near zero), whose
    standard deviation is rel_sigma (sensor and model error together; a hover of n
    readings averages the floor noise down, not the model error). A prediction under
    `informative_level` cannot tell a source here from one elsewhere: not informative,
    not passed."""
    f = max(float(noise_floor), 1e-12)
    informative = predicted >= informative_level
    sd = math.hypot(rel_sigma, f / math.sqrt(max(n, 1)) / max(predicted + f, f))
    z = math.log((max(observed, 0.0) + f) / (max(predicted, 0.0) + f)) / sd
    p = _chi2_sf(z * z, 1)
    return PredictiveCheck(bool(informative and p >= alpha), bool(informative),
                           float(observed), float(predicted), float(z), float(p),
                           float(at_en[0]), float(at_en[1]), float(from_en[0]),
                           float(from_en[1]), float(wind_en[0]), float(wind_en[1]))


#: `upwind_check`: gas the estimate predicts upwind of itself (a lagged sensor's tail from
#: the leg, the plume's diffusion) is allowed this much relative model error.
UPWIND_REL_ERROR = 0.5


@dataclass(frozen=True)
class UpwindCheck:
    found: bool  # a hover upwind of the estimate, predicted by it
    clean: bool  # every such hover saw no more gas than the estimate predicted there
    observed: float  # the largest such hover's unexplained excess, sensor units (0 if none)
    distance_m: float  # how far upwind that hover was (nan if none)


def upwind_check(checks: list[PredictiveCheck], est_en: tuple[float, float], *,
                 upwind_m: float, same_m: float, clean_level: float) -> UpwindCheck:
    """The hovers upwind of the estimate `est_en` (local m) under the wind each was flown
    in: between upwind_m / 2 and 2 upwind_m (m) against the wind from it and at most
    upwind_m across, predicted by an estimate within `same_m` of it. Clean if each one's
    mean excess over (1 + UPWIND_REL_ERROR) times its prediction (the estimate's own gas
    there: ~0 for an ideal sensor, the leg's tail for a lagged one whose response the
    model knows) is under `clean_level` (sensor units)."""
    seen = []
    for c in checks:
        speed = math.hypot(c.wind_east_mps, c.wind_north_mps)
        if not speed > 0 or math.hypot(c.from_east_m - est_en[0],
                                       c.from_north_m - est_en[1]) > same_m:
            continue
        de, dn = c.east_m - est_en[0], c.north_m - est_en[1]
        along = (de * c.wind_east_mps + dn * c.wind_north_mps) / speed
        across = abs(dn * c.wind_east_mps - de * c.wind_north_mps) / speed
        if 0.5 * upwind_m <= -along <= 2.0 * upwind_m and across <= upwind_m:
            seen.append((c.observed - (1.0 + UPWIND_REL_ERROR) * max(c.predicted, 0.0),
                         -along))
    if not seen:
        return UpwindCheck(False, False, 0.0, math.nan)
    obs, dist = max(seen)
    return UpwindCheck(True, obs < clean_level, float(obs), float(dist))


def combined_check(checks: list[PredictiveCheck], est_en: tuple[float, float], *,
                   radius_m: float, same_m: float = 3.0, alpha: float = 0.05
                   ) -> PredictiveCheck:
    """Every informative out-of-sample check of a hover within `radius_m` of the estimate,
    predicted by an estimate within `same_m` of it (the same hypothesis; m), together:
    chi^2 = sum z^2 with one degree of freedom each. Testing again and again until one
    hover agrees by chance would otherwise pass a wrong estimate. The result's
    observed/predicted are the latest such check's; not informative if there is none."""
    def near(c):
        return (c.informative
                and math.hypot(c.east_m - est_en[0], c.north_m - est_en[1]) <= radius_m
                and not math.hypot(c.from_east_m - est_en[0], c.from_north_m - est_en[1])
                > same_m)  # NaN (unknown predictor) counts as the same

    near = [c for c in checks if near(c)]
    if not near:
        last = checks[-1] if checks else None
        return PredictiveCheck(False, False, last.observed if last else 0.0,
                               last.predicted if last else 0.0, 0.0, 1.0)
    chi2 = sum(c.z * c.z for c in near)
    p = _chi2_sf(chi2, len(near))
    z = math.copysign(math.sqrt(chi2), sum(c.z for c in near))
    return PredictiveCheck(p >= alpha, True, near[-1].observed, near[-1].predicted, z, p,
                           near[-1].east_m, near[-1].north_m)


@dataclass(frozen=True)
class Verdict:
    converged: bool
    reason: str
    confirm: bool = False  # proposed but not yet supported: fly to the estimate next


def decide(proposal: str | None, detection: Detection, check: PredictiveCheck,
           nearest_reading_m: float, visit_m: float, *, p_leak: float = 1.0,
           detect_p: float = 0.0, upwind: UpwindCheck | None = None) -> Verdict:
    """Accept a convergence `proposal` (the credible-region rule's reason, or None) only
    with a detection (`detection`, and the estimator's `p_leak` >= `detect_p`: the answer
    a converged mission reports must say "leak detected"), the last hover within `visit_m`
    (m) of the estimate (`nearest_reading_m`) and a passed check. `confirm` asks for a
    hover that can test it. `upwind` (`upwind_check`; None: not asked): a passed check
    is accepted only once a hover upwind of the estimate saw clean air; without such a
    hover it asks for one (`confirm`)."""
    if proposal is None:
        return Verdict(False, "no proposal")
    if not detection.detected:
        return Verdict(False, f"{proposal}, but no leak detected ({detection.n_hits} "
                       "readings above the detection level)")
    if p_leak < detect_p:
        return Verdict(False, f"{proposal}, but p_leak {p_leak:.2f} < {detect_p:.2f}: the "
                       "readings do not yet rule out 'no source'")
    if visit_m > 0 and nearest_reading_m > visit_m:
        return Verdict(False, f"{proposal}, but the last hover is {nearest_reading_m:.1f} m "
                       f"from the estimate (> {visit_m:.0f} m)", confirm=True)
    if not check.informative:
        return Verdict(False, f"{proposal}, but the last hover could not test the estimate "
                       f"(predicted {check.predicted:.1f} < the informative level)",
                       confirm=True)
    if not check.passed:
        return Verdict(False, f"{proposal}, but the hovers near the estimate disagree with "
                       f"it (last saw {check.observed:.1f}, predicted "
                       f"{check.predicted:.1f}; p {check.p_value:.3f})")
    if upwind is not None and not upwind.found:
        return Verdict(False, f"{proposal}; the hovers near the estimate agree, but none "
                       "upwind of it has looked for clean air", confirm=True)
    if upwind is not None and not upwind.clean:
        return Verdict(False, f"{proposal}, but a hover {upwind.distance_m:.1f} m upwind of "
                       f"the estimate saw gas ({upwind.observed:.1f}): the leak is further "
                       "up")
    return Verdict(True, f"{proposal}; the hovers near the estimate agree (last saw "
                   f"{check.observed:.1f} where {check.predicted:.1f} was predicted; p "
                   f"{check.p_value:.2f})")
