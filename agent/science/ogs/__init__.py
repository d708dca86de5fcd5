"""One-shot Grid Search: one simulation, a posterior over every candidate source location.

Shift invariance: in a spatially uniform wind the field of a source at `l` read at `s`
equals the field of a source at the origin read at `s - l`. So one simulation, with the
source at the centre of a domain twice the search area per side, gives the predicted
reading of every candidate: `M[i, j] = c(s_i - l_j, t_i)` (bilinear). The simulation runs
with a unit release rate (1 sensor unit * m^2/s), so a release rate `a` scales it.

Likelihood (documented choice; the paper leaves it open), built to survive a model that is
wrong in the small (intermittent, meandering plumes, a biased wind):
  observations  the readings of a hover are pooled into windows of at most
                `model.window_s` (a new window when the vehicle moves > 3 m or the readings
                stop for > 5 s): mean excess g_o = mean(reading) - ambient over n_o
                readings, mean prediction M_oj; one row of M per window, not per reading;
  scale         z = asinh(x / c), c = the sensor floor: linear near zero, log for plumes
                (a model that is off by a factor is off by a constant);
  error         z_o - asinh(mu / c), mu = a M_oj / (1 - miss), ~ Student-t (nu =
                `model.tail_dof`) of variance
                b^2 + eps^2 mu^2 / (c^2 + mu^2) + the sensor noise of a mean of n_o
                readings: background error b where the model predicts nothing, model
                discrepancy eps (marginalised over `model.model_error` ..
                `model.model_error_max`) where it predicts gas; mixed with a chance
                `model.miss_probability` that the window missed the plume (intermittency),
                so a hover that missed (or hit) it against the model's mean costs a bounded
                amount, not the candidate;
  weights       each observation counts w_o = min(1, duration_o / `CORRELATION_S`):
                readings seconds apart share their model error;
  release       marginalised over `model.release_levels` log-spaced rates (log-uniform
                prior from the smallest detectable release to `model.max_release_rate`);
  no source     H0 (mu = 0 everywhere) is scored by the same model; p_leak = P(a source
                >= min_release_rate in the area | readings) with prior `model.prior_leak`
                and a uniform prior over the candidates.
  sensor lag    with `sensor.response` set (`agent.science.sensor_response`), M_oj holds
                the mean of the readings' *lagged* predictions: every candidate's
                prediction along the path flown (`add_path`: the legs; straight lines at
                constant speed between known points), read every <= 0.25 s and passed
                through the sensor's rise/decay response, then read at the reading times;
log L_j = log mean_a exp(sum_o w_o log t(z_o; asinh(a M_oj / c), s)). The posterior over
locations is conditional on a leak; summed in likelihood space it never needs a second
simulation (one-shot).
"""

from agent.science.ogs.driver import (
    EXACT_MAX_CELLS,
    LARGE_SITE_TOL,
    MERGE_PASSES,
    SCORE_BLOCK,
    OneShotGridSearch,
    step_index,
)
from agent.science.ogs.grid import CandidateGrid, model_grid, spinup_s
from agent.science.ogs.likelihood import (
    DIRECTION_NODES,
    SHARP,
    ErrorRegime,
    SharpRegime,
    auto_min_release,
    detect_probability,
    direction_nodes,
    error_levels,
    error_regimes,
    exclusion_probability,
    for_intermittency,
    log_no_source,
    noise_model,
    plume_summary,
    release_levels,
    score,
    score_marginal,
)
from agent.science.ogs.observations import (
    CORRELATION_S,
    MAX_GAP_S,
    MAX_MOVE_M,
    Observations,
    ambient_level,
    estimate_ambient,
    hover_indices,
    window_ids,
)
from agent.science.ogs.posterior import (
    Posterior,
    credible_mask,
    leak_probability,
    log_marginal,
    posterior_from_scores,
    summarise,
    weighted_quantiles,
)

__all__ = [
    "CORRELATION_S", "DIRECTION_NODES", "EXACT_MAX_CELLS", "SHARP", "SharpRegime",
    "LARGE_SITE_TOL", "MAX_GAP_S", "MAX_MOVE_M", "MERGE_PASSES", "SCORE_BLOCK", "ErrorRegime",
    "Observations", "OneShotGridSearch", "Posterior", "CandidateGrid", "ambient_level",
    "auto_min_release", "credible_mask", "detect_probability", "direction_nodes",
    "error_levels", "error_regimes", "estimate_ambient", "exclusion_probability",
    "for_intermittency", "hover_indices", "leak_probability", "log_marginal", "log_no_source",
    "model_grid", "noise_model", "plume_summary", "posterior_from_scores", "release_levels",
    "score", "score_marginal", "spinup_s", "step_index", "summarise", "weighted_quantiles",
    "window_ids",
]
