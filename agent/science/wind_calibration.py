"""In-flight calibration of the tilt -> air-speed law from what the mission flies anyway.

Model. In a steady window j (a leg at constant velocity, or a settled hover) the vehicle
leans toward where it moves through the air. With the window's raw mean tan(tilt) vector t_j
(earth frame, east/north), the attitude bias b (body frame: forward, right; turned by the
window's yaw psi_j into R(psi_j) b) and the law speed = k * |tan|^p:

    v_j - W_g(j) = k |t_j - R(psi_j) b|^p * unit(t_j - R(psi_j) b)

where v_j is the window's ground velocity (east, north m/s) and W_g the wind (the vector the
air moves toward, east/north m/s), shared by the windows of one group: a run of legs with
the slow windows right before and after it whose winds agree (`_brackets`; at most
`group_s` long). Legs in different directions at known ground velocity separate k, p and W;
hovers add air speed = wind; the autopilot's own wind (ArduPilot WIND, PX4 WIND_COV),
where there is one, observes W_g directly. Weighted least squares (Levenberg-Marquardt) with
a weak prior on the bias; the uncertainty is (J^T J)^-1 scaled by the reduced chi-square.
When p is not determined (every window at about one air speed, or a single group: there the
group's own wind trades off against p, and the covariance of a fit with two or three degrees
of freedom understates it) it is held at the prior's value and only k is fitted.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from agent.science.wind import WindCalibration, WindSegment, segment_wind


@dataclass(frozen=True)
class CalibrationFit:
    """A fitted tilt law with its 1-sigma uncertainty and what it was fitted from.

    `usable`: determined well enough to fly with (k's relative sigma <= the limit).
    `prior_gain`: how much better the fit explains the windows than the configured law with
    the winds refitted (the likelihood-ratio statistic, chi-square units); `prior_rejected`:
    that gain is past the chi-square quantile for the fit's free coefficients, i.e. the
    configured law does not explain the windows (only such a fit is flown with).
    `speed_ratio`: air speed by this law / by the prior law at the data's median tilt;
    `mismatch`: that ratio is off 1 by more than `mismatch_ratio` and significantly, i.e.
    the configured law contradicts what the ground velocities say.
    `prior_rms_mps` / `rms_mps`: residual RMS of the windows with the prior / fitted law.
    """

    k: float
    p: float
    roll_bias_rad: float
    pitch_bias_rad: float
    k_std: float
    p_std: float
    roll_bias_std_rad: float
    pitch_bias_std_rad: float
    p_fixed: bool
    usable: bool
    reason: str
    n_transit: int
    n_hover: int
    n_groups: int
    n_autopilot: int
    rms_mps: float
    chi2_dof: float
    prior_rms_mps: float
    speed_ratio: float
    mismatch: bool
    prior_gain: float = 0.0
    prior_rejected: bool = False
    winds: tuple = field(default=(), repr=False)  # ((t_start, t_end, east, north), ...)

    def calibration(self, base: WindCalibration | None = None) -> WindCalibration:
        """The fitted law as a WindCalibration (power law: a table in `base` is dropped)."""
        return replace(base or WindCalibration(), k=self.k, p=self.p,
                       roll_bias_rad=self.roll_bias_rad, pitch_bias_rad=self.pitch_bias_rad,
                       table_tan_tilt=(), table_speed_mps=())

    def summary(self) -> dict:
        """JSON-ready: the coefficients in config units (degrees) with their sigmas."""
        return {"k": self.k, "p": self.p,
                "roll_bias_deg": math.degrees(self.roll_bias_rad),
                "pitch_bias_deg": math.degrees(self.pitch_bias_rad),
                "k_std": self.k_std, "p_std": self.p_std,
                "roll_bias_std_deg": math.degrees(self.roll_bias_std_rad),
                "pitch_bias_std_deg": math.degrees(self.pitch_bias_std_rad),
                "p_fixed": self.p_fixed, "usable": self.usable, "reason": self.reason,
                "n_transit": self.n_transit, "n_hover": self.n_hover,
                "n_groups": self.n_groups, "n_autopilot": self.n_autopilot,
                "rms_mps": self.rms_mps, "chi2_dof": self.chi2_dof,
                "prior_rms_mps": self.prior_rms_mps, "speed_ratio": self.speed_ratio,
                "mismatch": self.mismatch, "prior_gain": self.prior_gain,
                "prior_rejected": self.prior_rejected}

    def wind_block(self) -> str:
        """The `wind:` block of site.yaml, with the 1-sigma uncertainties as comments."""
        return "\n".join([
            "wind:",
            f"  k: {self.k:.4g}  # +- {self.k_std:.2g}",
            f"  p: {self.p:.4g}  # " + ("held at the prior (not determined by the data)"
                                       if self.p_fixed else f"+- {self.p_std:.2g}"),
            f"  roll_bias_deg: {math.degrees(self.roll_bias_rad):.3f}  # +- "
            f"{math.degrees(self.roll_bias_std_rad):.2g}",
            f"  pitch_bias_deg: {math.degrees(self.pitch_bias_rad):.3f}  # +- "
            f"{math.degrees(self.pitch_bias_std_rad):.2g}"])


#: chi-square 0.999 quantiles by degrees of freedom: the likelihood-ratio gain past which the
#: windows reject the configured law (a law that is right passes 999 times in 1000).
CHI2_999 = {3: 16.27, 4: 18.47}


@dataclass
class _Data:
    te: np.ndarray
    tn: np.ndarray
    cy: np.ndarray
    sy: np.ndarray
    ve: np.ndarray
    vn: np.ndarray
    sigma: np.ndarray
    group: np.ndarray
    ap_group: np.ndarray
    ap_e: np.ndarray
    ap_n: np.ndarray
    n_groups: int


def _brackets(segments: Sequence[WindSegment], prior: WindCalibration, max_span_s: float,
              max_gap_s: float, slow_mps: float, rel_tol: float, abs_tol_mps: float
              ) -> list[list[int]]:
    """Groups of one wind: each run of legs (transit windows faster than slow_mps) with the
    slow windows (hovers, or a vehicle still settling) right before and after it, kept only
    if the wind the two ends imply agrees (under the prior law, within rel_tol of their air
    speed + abs_tol_mps: a 2x wrong law still tells a changed wind from a steady one) and the
    group spans at most max_span_s. Why: a wind taken as constant over a change biases k
    low (regression dilution; ArduCopter SITL, wind redrawn every 30 s, 90 s groups: k 15.3
    -> 7.7); a change during the legs shows at the ends. Indices into `segments` (sorted by
    start time)."""
    def slow(s: WindSegment) -> bool:
        return s.kind == "hover" or math.hypot(s.ground_east_mps, s.ground_north_mps) < slow_mps

    def agree(hb: WindSegment, ha: WindSegment) -> bool:
        (wbe, wbn), (wae, wan) = segment_wind(hb, prior), segment_wind(ha, prior)
        air = max(math.hypot(hb.ground_east_mps - wbe, hb.ground_north_mps - wbn),
                  math.hypot(ha.ground_east_mps - wae, ha.ground_north_mps - wan))
        return math.hypot(wbe - wae, wbn - wan) <= rel_tol * air + abs_tol_mps

    groups: list[list[int]] = []
    i, n = 0, len(segments)
    while i < n:
        if slow(segments[i]):
            i += 1
            continue
        first = last = i
        while (last + 1 < n and not slow(segments[last + 1])
               and segments[last + 1].t_start_s - segments[last].t_end_s <= max_gap_s):
            last += 1
        i = last + 1
        if first == 0 or last + 1 >= n or not slow(segments[first - 1]) \
                or not slow(segments[last + 1]):
            continue
        hb, ha = segments[first - 1], segments[last + 1]
        if (segments[first].t_start_s - hb.t_end_s > max_gap_s
                or ha.t_start_s - segments[last].t_end_s > max_gap_s
                or ha.t_end_s - hb.t_start_s > max_span_s):
            continue
        if agree(hb, ha):
            groups.append(list(range(first - 1, last + 2)))
    # brackets that share an end window saw one wind throughout: one group while it spans
    # at most max_span_s, else the shared window stays with the earlier group. (Merging
    # across a whole hover made it worse: the wind may change during a long hover.)
    merged: list[list[int]] = []
    for g in groups:
        if merged and merged[-1][-1] == g[0]:
            if segments[g[-1]].t_end_s - segments[merged[-1][0]].t_start_s <= max_span_s:
                merged[-1].extend(g[1:])
                continue
            g = g[1:]
        merged.append(g)
    return merged


def _group(segments: Sequence[WindSegment], autopilot: Sequence[tuple[float, float, float]],
           prior: WindCalibration, group_s: float, sigma_model: float, max_gap_s: float = 5.0,
           slow_mps: float = 1.0, rel_tol: float = 0.25, abs_tol_mps: float = 0.4):
    """Windows into groups of one wind (`_brackets`, at most group_s long), plus each hover
    with the autopilot's own wind in it as a group of its own (that wind observes W). The
    autopilot's samples of exactly zero are left out: an estimator that is not running
    (ArduCopter without drag fusion sends WIND 0, 0) would say "no wind" and pull k to 0."""
    segments = sorted(segments, key=lambda s: s.t_start_s)
    ap = np.asarray(list(autopilot), dtype=float).reshape(-1, 3)
    ap = ap[np.all(np.isfinite(ap), axis=1) & (np.hypot(ap[:, 1], ap[:, 2]) > 1e-3)]
    members = _brackets(segments, prior, group_s, max_gap_s, slow_mps, rel_tol, abs_tol_mps)
    used = {i for g in members for i in g}
    span = [(segments[g[0]].t_start_s, segments[g[-1]].t_end_s) for g in members]
    for i, s in enumerate(segments):
        if i not in used and s.kind == "hover" and len(ap) and np.any(
                (ap[:, 0] >= s.t_start_s) & (ap[:, 0] < s.t_end_s)):
            members.append([i])
            span.append((s.t_start_s, s.t_end_s))
    order = sorted(range(len(members)), key=lambda g: span[g][0])
    members, span = [members[g] for g in order], [span[g] for g in order]
    idx = [i for g in members for i in g]
    gid = np.array([g for g, m in enumerate(members) for _ in m], dtype=int)
    segs = [segments[i] for i in idx]
    ap_mean = []
    for g, (a, b) in enumerate(span):
        m = (ap[:, 0] >= a) & (ap[:, 0] < b) if len(ap) else np.zeros(0, bool)
        if m.any():
            ap_mean.append((g, float(ap[m, 1].mean()), float(ap[m, 2].mean())))
    yaw = np.array([s.yaw_rad for s in segs])
    spread = np.array([s.spread_mps for s in segs])
    nn = np.array([max(s.n, 1) for s in segs])
    data = _Data(np.array([s.tan_east for s in segs]), np.array([s.tan_north for s in segs]),
                 np.cos(yaw), np.sin(yaw), np.array([s.ground_east_mps for s in segs]),
                 np.array([s.ground_north_mps for s in segs]),
                 np.sqrt(sigma_model**2 + spread**2 / nn), gid,
                 np.array([g for g, _, _ in ap_mean], dtype=int),
                 np.array([e for _, e, _ in ap_mean]), np.array([n for _, _, n in ap_mean]),
                 len(members))
    return data, segs, span


def _heading_spread_deg(segments: Sequence[WindSegment], fast_mps: float = 1.0) -> float:
    """The largest angle between the ground-velocity headings of the transit windows faster
    than fast_mps, degrees (0 for fewer than two)."""
    heads = [math.atan2(s.ground_east_mps, s.ground_north_mps) for s in segments
             if s.kind == "transit" and math.hypot(s.ground_east_mps, s.ground_north_mps)
             > fast_mps]
    return max((math.degrees(abs(math.remainder(a - b, 2 * math.pi)))
                for i, a in enumerate(heads) for b in heads[:i]), default=0.0)


def _model(d: _Data, k: float, p: float, bf: float, br: float):
    """Air velocity (east, north) m/s of every window for a law and bias; and |tan|."""
    be, bn = bf * d.sy + br * d.cy, bf * d.cy - br * d.sy
    te, tn = d.te - be, d.tn - bn
    tan = np.maximum(np.hypot(te, tn), 1e-9)
    speed = k * tan**p
    return speed * te / tan, speed * tn / tan, tan


def _lm(fun, x0: np.ndarray, iters: int = 200) -> tuple[np.ndarray, np.ndarray, bool]:
    """Levenberg-Marquardt on a residual function; forward-difference Jacobian.
    Returns (x, J at x, converged)."""
    x = np.asarray(x0, float).copy()

    def jac(x, r):
        J = np.empty((r.size, x.size))
        for i in range(x.size):
            h = 1e-6 * max(1.0, abs(x[i]))
            xh = x.copy()
            xh[i] += h
            J[:, i] = (fun(xh) - r) / h
        return J

    r = fun(x)
    cost, lam, ok = float(r @ r), 1e-3, False
    for _ in range(iters):
        J = jac(x, r)
        A, g = J.T @ J, J.T @ r
        dA = np.diag(A).copy() + 1e-12
        step_taken = False
        while lam < 1e12:
            try:
                dx = -np.linalg.solve(A + lam * np.diag(dA), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            try:
                rn = fun(x + dx)
            except (OverflowError, FloatingPointError):  # a step far out of range: shorter
                lam *= 4
                continue
            cn = float(rn @ rn)
            if np.isfinite(cn) and cn <= cost:
                x, r, lam, step_taken = x + dx, rn, max(lam / 3, 1e-12), True
                small = abs(cost - cn) <= 1e-12 * max(cost, 1e-30) or np.abs(dx).max() < 1e-10
                cost = cn
                if small:
                    ok = True
                break
            lam *= 4
        if not step_taken or ok:
            ok = ok or not step_taken  # no step lowers the cost: at a minimum
            break
    return x, jac(x, r), ok


def fit_wind_calibration(segments: Iterable[WindSegment],
                         autopilot: Iterable[tuple[float, float, float]] = (),
                         prior: WindCalibration | None = None, *, group_s: float = 90.0,
                         sigma_model_mps: float = 0.2, sigma_autopilot_mps: float = 0.5,
                         bias_sigma_deg: float = 0.5, max_p_std: float = 0.1,
                         max_k_rel_std: float = 0.15, mismatch_ratio: float = 1.25,
                         max_chi2_dof: float = 6.0, min_samples: int = 3,
                         min_groups_p: int = 2, min_groups_mismatch: int = 2,
                         min_spread_deg: float = 45.0,
                         _group_law: WindCalibration | None = None
                         ) -> CalibrationFit | None:
    """Fit k, p and the attitude bias from steady windows and the autopilot's wind.

    segments: the tracker's windows (hover and transit). autopilot: (t_s, east, north) m/s
    samples of the autopilot's own wind. prior: the configured law (start point, bias prior,
    p when p is not determined). group_s: the longest group (slow window, legs, slow window)
    whose wind is taken as one, s; groups are formed twice: with loose end-agreement
    tolerances under the prior, then with tight ones under that first fit.
    sigma_model_mps: per-window model error (gusts, unmodelled drag), m/s, added in quadrature
    to the window's own noise. Windows of fewer than `min_samples` samples are left out.
    The fit is `usable` only if it converged, k's relative sigma is at most max_k_rel_std
    and the windows agree with it (chi2 per degree of freedom at most max_chi2_dof);
    SelfCalibrator flies with it only if it also rejects the configured law
    (`prior_rejected`): on ArduCopter SITL, whose law is the prior, two groups fitted k 18.4,
    p 0.88 (air speed x0.84, gain 7.3), and the readings' wind was 0.5 m/s off the truth's
    instead of 0.2-0.3; PX4 SIH's gains were 111-3100. p is fitted only from at least
    `min_groups_p` groups (PX4 SIH: one group of two legs and a hover gave p 0.34 +- 0.07
    against about 0.7 from the whole flight). A fit that contradicts the prior
    (`mismatch`) is usable only from at least `min_groups_mismatch` groups, or from legs
    whose headings differ by `min_spread_deg` (the calibration pattern's triangle): one
    leg between two hovers can put k far off with a small sigma (ArduCopter SITL, whose law
    is the prior: one leg north between two hovers gave k 20.7 +- 1.1 against 15.3,
    adopted, and that mission ended 14.7 m off).
    Returns None when there is nothing to fit.
    """
    prior = prior or WindCalibration()
    segments, autopilot = list(segments), list(autopilot)
    if _group_law is None:
        first = fit_wind_calibration(
            segments, autopilot, prior, group_s=group_s, sigma_model_mps=sigma_model_mps,
            sigma_autopilot_mps=sigma_autopilot_mps, bias_sigma_deg=bias_sigma_deg,
            max_p_std=max_p_std, max_k_rel_std=max_k_rel_std, mismatch_ratio=mismatch_ratio,
            max_chi2_dof=max_chi2_dof, min_samples=min_samples, min_groups_p=min_groups_p,
            min_groups_mismatch=min_groups_mismatch, min_spread_deg=min_spread_deg,
            _group_law=prior)
        if first is None or not first.usable:
            return first
        second = fit_wind_calibration(
            segments, autopilot, prior, group_s=group_s, sigma_model_mps=sigma_model_mps,
            sigma_autopilot_mps=sigma_autopilot_mps, bias_sigma_deg=bias_sigma_deg,
            max_p_std=max_p_std, max_k_rel_std=max_k_rel_std, mismatch_ratio=mismatch_ratio,
            max_chi2_dof=max_chi2_dof, min_samples=min_samples, min_groups_p=min_groups_p,
            min_groups_mismatch=min_groups_mismatch, min_spread_deg=min_spread_deg,
            _group_law=first.calibration(prior))
        return second if second is not None else replace(
            first, usable=False, reason="no group's end windows agree under the first fit")
    if _group_law is prior:
        tight, law = (0.5, 0.8), prior  # loose: the prior may be 2x off
    else:
        tight, law = (0.15, 0.35), _group_law  # rel_tol, abs_tol_mps under a law that fits
    segments = [s for s in segments if s.n >= min_samples and all(np.isfinite(
        [s.tan_east, s.tan_north, s.yaw_rad, s.ground_east_mps, s.ground_north_mps]))]
    if not segments:
        return None
    d, segs, spans = _group(segments, list(autopilot), law, group_s, sigma_model_mps,
                            rel_tol=tight[0], abs_tol_mps=tight[1])
    n_tr = sum(s.kind == "transit" for s in segs)
    n_ho = len(segs) - n_tr
    if d.n_groups == 0:
        return None
    b0 = np.array([-math.tan(prior.pitch_bias_rad), math.tan(prior.roll_bias_rad)])
    sb = math.tan(math.radians(bias_sigma_deg))

    def residuals(x, p_fixed: float | None, coeffs_fixed: bool = False):
        if coeffs_fixed:
            logk, p, bias, w = math.log(prior.k), prior.p, b0, x
        elif p_fixed is None:
            logk, p, bias, w = x[0], x[1], x[2:4], x[4:]
        else:
            logk, p, bias, w = x[0], p_fixed, x[1:3], x[3:]
        W = w.reshape(-1, 2)
        if coeffs_fixed and prior.table_tan_tilt:
            ae, an, tan = _model(d, 1.0, 1.0, *bias)
            sp = prior.speed(tan)
            ae, an = sp * ae / tan, sp * an / tan
        else:
            ae, an, _ = _model(d, math.exp(logk), p, *bias)
        parts = [(d.ve - W[d.group, 0] - ae) / d.sigma, (d.vn - W[d.group, 1] - an) / d.sigma,
                 (W[d.ap_group, 0] - d.ap_e) / sigma_autopilot_mps,
                 (W[d.ap_group, 1] - d.ap_n) / sigma_autopilot_mps]
        if not coeffs_fixed:
            parts.append((np.asarray(bias) - b0) / sb)
        if p_fixed is None and not coeffs_fixed:
            parts.append(np.atleast_1d(max(0.0, 0.1 - p) * 100.0 + max(0.0, p - 3.0) * 100.0))
        return np.concatenate(parts)

    # start: the winds each group implies with the prior law
    ae, an, tan = _model(d, prior.k, prior.p, *b0)
    w0 = np.zeros((d.n_groups, 2))
    for g in range(d.n_groups):
        m = d.group == g
        w0[g] = [np.mean(d.ve[m] - ae[m]), np.mean(d.vn[m] - an[m])]
    n_obs = 2 * len(segs) + 2 * len(d.ap_group)

    def solve(p_fixed):
        head = [math.log(prior.k)] + ([] if p_fixed is not None else [prior.p])
        x, J, ok = _lm(lambda x: residuals(x, p_fixed), np.concatenate([head, b0, w0.ravel()]))
        r = residuals(x, p_fixed)
        n_par = x.size - 2  # the bias rows are a prior, not data
        dof = max(n_obs - n_par, 1)
        chi2 = float(np.sum(r[:n_obs] ** 2)) / dof
        total = float(np.sum(r[:n_obs + 2] ** 2))
        J = J[:n_obs + 2]  # data and bias prior; not the bound on p
        try:
            cov = np.linalg.inv(J.T @ J) * max(1.0, chi2)
        except np.linalg.LinAlgError:
            cov = np.full((x.size, x.size), np.inf)
        return x, cov, chi2, ok, total

    x, cov, chi2, ok, total = solve(None)
    p_fixed = (d.n_groups < min_groups_p or not ok or not np.isfinite(cov[1, 1])
               or not 0.1 < x[1] < 3.0 or math.sqrt(max(cov[1, 1], 0)) > max_p_std)
    if p_fixed:
        x, cov, chi2, ok, total = solve(prior.p)
        x = np.insert(x, 1, prior.p)
        cov = np.insert(np.insert(cov, 1, 0.0, axis=0), 1, 0.0, axis=1)
    sd = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
    k, p = math.exp(x[0]), float(x[1])
    bf, br = float(x[2]), float(x[3])
    W = x[4:].reshape(-1, 2)
    ae, an, tan = _model(d, k, p, bf, br)
    resid = np.hypot(d.ve - W[d.group, 0] - ae, d.vn - W[d.group, 1] - an)
    rms = float(np.sqrt(np.mean(resid**2)))
    # the prior law, winds refitted: does it explain the ground velocities?
    xw, _, _ = _lm(lambda w: residuals(w, None, True), w0.ravel())
    Wp = xw.reshape(-1, 2)
    gain = (float(np.sum(residuals(xw, None, True) ** 2)) - total) / max(1.0, chi2)
    if prior.table_tan_tilt:
        ue, un, tp = _model(d, 1.0, 1.0, *b0)
        sp = prior.speed(tp)
        pe, pn = sp * ue / tp, sp * un / tp
    else:
        pe, pn, tp = _model(d, prior.k, prior.p, *b0)
    prior_rms = float(np.sqrt(np.mean(np.hypot(d.ve - Wp[d.group, 0] - pe,
                                               d.vn - Wp[d.group, 1] - pn) ** 2)))
    t_med = float(np.median(tan))
    ratio = float(k * t_med**p / max(float(prior.speed(t_med)), 1e-9))
    lt = math.log(t_med)
    var_log = cov[0, 0] + lt**2 * cov[1, 1] + 2 * lt * cov[0, 1]
    k_rel = sd[0]  # sigma of log k = relative sigma of k
    usable = bool(ok and np.isfinite(k_rel) and k_rel <= max_k_rel_std
                  and chi2 <= max_chi2_dof)
    # only a usable fit can contradict: an unconverged one may have k = 0 (ratio 0)
    contradicts = bool(usable and ratio > 0 and abs(math.log(ratio)) > math.log(mismatch_ratio)
                       and abs(math.log(ratio)) > 3 * math.sqrt(max(var_log, 0.0)))
    lone = (contradicts and d.n_groups < min_groups_mismatch
            and _heading_spread_deg(segs) < min_spread_deg)
    if not ok:
        reason = "the fit did not converge"
    elif chi2 > max_chi2_dof:
        reason = (f"the windows disagree with one law (chi2/dof {chi2:.1f} > {max_chi2_dof}):"
                  " wind changing within the groups, or a bad window")
    elif not usable:
        reason = (f"k not determined yet (relative sigma {k_rel:.2f} > {max_k_rel_std}): "
                  "legs in more directions or the autopilot's wind needed")
    elif lone:
        usable = False
        reason = (f"contradicts the configured law (air speed x{ratio:.2f}) from one group "
                  f"with legs in one direction: waits for {min_groups_mismatch} groups or "
                  f"legs {min_spread_deg:.0f} deg apart")
    else:
        reason = "ok" + (" (p held at the prior)" if p_fixed else "")
    mismatch = usable and contradicts
    rejected = bool(usable and gain > CHI2_999[4 - int(p_fixed)])  # k, biases (and p)
    if usable and not rejected:
        reason = (f"the configured law explains the windows as well (gain {gain:.1f} <= "
                  f"{CHI2_999[4 - int(p_fixed)]}): it is kept")
    winds = tuple((a, b, float(e), float(n)) for (a, b), (e, n) in zip(spans, W, strict=True))
    return CalibrationFit(
        k=k, p=p, roll_bias_rad=math.atan(br), pitch_bias_rad=-math.atan(bf),
        k_std=float(k * sd[0]), p_std=0.0 if p_fixed else float(sd[1]),
        roll_bias_std_rad=float(sd[3]), pitch_bias_std_rad=float(sd[2]), p_fixed=bool(p_fixed),
        usable=usable, reason=reason, n_transit=n_tr, n_hover=n_ho, n_groups=d.n_groups,
        n_autopilot=len(d.ap_group), rms_mps=rms, chi2_dof=chi2, prior_rms_mps=prior_rms,
        speed_ratio=ratio, mismatch=mismatch, prior_gain=gain, prior_rejected=rejected,
        winds=winds)


class SelfCalibrator:
    """Collects the tracker's windows and the autopilot's wind during a mission and refits
    the law on demand. `calibration()` is the law to fly with: the latest usable fit that
    rejects the prior when `apply`, else the prior."""

    def __init__(self, prior: WindCalibration, *, apply: bool = True, group_s: float = 90.0,
                 max_segments: int = 2000):
        self.prior, self.apply, self.group_s = prior, apply, group_s
        self.max_segments = max_segments
        self.segments: list[WindSegment] = []
        self.autopilot: list[tuple[float, float, float]] = []
        self.fit: CalibrationFit | None = None  # the latest fit, usable or not
        self.best: CalibrationFit | None = None  # the latest adopted one
        self.error: str | None = None  # why the latest refit failed, None if it did not

    def add(self, segments: Iterable[WindSegment | None],
            autopilot: Iterable[tuple[float, float, float]] = ()) -> None:
        self.segments.extend(s for s in segments if s is not None)
        self.autopilot.extend(autopilot)
        del self.segments[:-self.max_segments]
        del self.autopilot[:-20 * self.max_segments]

    def refit(self) -> CalibrationFit | None:
        """Fit the law to the windows so far. A fit that fails numerically (an error of
        arithmetic or linear algebra) leaves the law in force and says why in `error`: the
        mission flies on with the law it had, not ends."""
        try:
            fit = fit_wind_calibration(self.segments, self.autopilot, self.prior,
                                       group_s=self.group_s)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            return None
        self.error = None
        self.fit = fit
        if fit is not None and fit.usable and fit.prior_rejected:
            self.best = fit
        return fit

    def calibration(self) -> WindCalibration:
        if self.apply and self.best is not None:
            return self.best.calibration(self.prior)
        return self.prior

    def update(self, windows: list, autopilot: Iterable[tuple[float, float, float]] = ()
               ) -> tuple[CalibrationFit | None, list]:
        """Add the tracker's closed windows and the autopilot's (t_s, east, north) winds,
        refit, and return (fit, the windows re-derived with the law to fly with)."""
        self.add([w.segment for _, _, w in windows], autopilot)
        fit = self.refit()
        return fit, rederive(windows, self.calibration())


def calibration_pattern(start_en: tuple[float, float], toward_en: tuple[float, float],
                        fence_box: tuple[tuple[float, float], tuple[float, float]],
                        leg_m: float, inset_m: float = 2.0) -> list[tuple[float, float]]:
    """A triangle of three legs in directions 120 deg apart, from `start_en` and back to it,
    the first leg toward `toward_en` if it fits: local east/north metres, every corner inside
    the fence box shrunk by `inset_m`. Tries other orientations, then shorter legs (down to
    a third); [] if nothing fits."""
    (e0, e1), (n0, n1) = fence_box
    e0, e1, n0, n1 = e0 + inset_m, e1 - inset_m, n0 + inset_m, n1 - inset_m
    se, sn = start_en
    head = math.atan2(toward_en[0] - se, toward_en[1] - sn)
    for scale in (1.0, 0.75, 0.5, 1 / 3):
        L = leg_m * scale
        for turn_deg in range(0, 360, 30):
            th = head + math.radians(turn_deg)
            a = (se + L * math.sin(th), sn + L * math.cos(th))
            b = (a[0] + L * math.sin(th + 2 * math.pi / 3),
                 a[1] + L * math.cos(th + 2 * math.pi / 3))
            if all(e0 <= e <= e1 and n0 <= n <= n1 for e, n in (a, b)):
                # back to the start closes the triangle (only if the start is inside)
                back = [(se, sn)] if e0 <= se <= e1 and n0 <= sn <= n1 else []
                return [(float(e), float(n)) for e, n in [a, b, *back]]
    return []


def summary_line(summary: dict | None) -> str:
    """One line for the map: the tilt law flown with and its 1-sigma uncertainty, from
    `CalibrationFit.summary()` plus `applied` (result.json's `wind_calibration`)."""
    if not summary:
        return ""
    p = (f"p {summary['p']:.2f} held" if summary.get("p_fixed") else f"p {summary['p']:.2f} +- "
         f"{summary['p_std']:.2f}")
    state = ("fitted in flight" if summary.get("applied") else
             "fit not adopted: the configured law was flown")
    flag = ", configured law contradicted" if summary.get("mismatch") else ""
    return (f"wind law k {summary['k']:.3g} +- {summary['k_std']:.2g}, {p} "
            f"({state}{flag})")


def rederive(windows: list, cal: WindCalibration) -> list:
    """The tracker's windows [(t_a, t_b, WindEstimate)] with each wind recomputed from its
    segment under `cal` (held windows unchanged)."""
    out = []
    for t_a, t_b, w in windows:
        if w.segment is not None:
            e, n = segment_wind(w.segment, cal)
            w = replace(w, east_mps=e, north_mps=n)
        out.append((t_a, t_b, w))
    return out


def observations_from_log(records: Iterable[dict]
                          ) -> tuple[list[WindSegment], list[tuple[float, float, float]]]:
    """The windows' segments and the autopilot's wind (one (t_s, east, north) per window
    that had one) from flight.jsonl records of type 'wind'."""
    segs, ap = [], []
    for r in records:
        if r.get("type") != "wind":
            continue
        if isinstance(r.get("segment"), dict):
            segs.append(WindSegment.from_dict(r["segment"]))
        a = r.get("autopilot")
        if isinstance(a, list) and len(a) == 2 and r.get("t_start_s") is not None:
            ap.append((0.5 * (float(r["t_start_s"]) + float(r["t_end_s"])), float(a[0]),
                       float(a[1])))
    return segs, ap
