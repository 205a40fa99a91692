"""D(s) (a, b) from a voltage step (Section III-C, Fig. 12): nonlinear least squares.

Model over the fit window (the recorded voltage, so a slewed or imperfect step is exact)::

    delta_k = c0 + c1 max(t_k - t_step, 0) + K (G u)_k,   G = ZOH of e^{-s d} D(s)

``c0`` absorbs the hysteresis offset (the loop's state before the step), ``c1`` the start
of creep, ``K`` the step gain (rate-independent hysteresis makes the jump of psi
instantaneous, so it scales the step but leaves D(s) alone), ``d`` an actuator or logging
delay. Start values come from a grid over the natural frequency and damping; the window
is then set to 2.5 settling times (at least 10 oscillation periods, at most the hold) and
the six parameters are fitted by ``scipy.optimize.least_squares``. Confidence intervals
come from the Jacobian at the solution (cov = s^2 (J^T J)^-1, inflated for correlated
residuals), propagated to a = 1/wn^2 and b = 2 zeta/wn.

Not identifiable (null with the reason): no step, a hold shorter than 10 samples or
shorter than both one damped period and two decay times, a step less than 5 times the
residual noise, a resonance above 0.4 times the sample rate, or a relative uncertainty
above the limit.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from ..metrics import nrmse_fit
from .dynamics_model import DynamicsFit, a_b_from, covariance_ab, respond
from .elastic_gain import correlation_inflation
from .result import DEFAULT_MAX_RELATIVE_UNCERTAINTY, Estimate

ZETA_GRID = (0.005, 0.01, 0.02, 0.035, 0.06, 0.1, 0.15, 0.25, 0.4, 0.6, 0.85, 1.2, 2.0)


def _null(reason: str, **details) -> DynamicsFit:
    return DynamicsFit(Estimate.null('a', reason, 's^2', **details),
                       Estimate.null('b', reason, 's', **details), 'step', details=details)


def _design(u, t_rel, fn, zeta, period, delay, u0):
    a, b = a_b_from(fn, zeta)
    g = respond(u, a, b, period, delay, u0)
    return np.column_stack([np.ones(u.size), t_rel, np.maximum(t_rel, 0.0), g])


def _vp_sse(u, y, ok, t_rel, fn, zeta, period, delay, u0):
    """Linear parameters (offset, drift, creep ramp, gain) solved for given fn, zeta."""
    X = _design(u, t_rel, fn, zeta, period, delay, u0)[ok]
    yy = y[ok]
    coef, *_ = np.linalg.lstsq(X, yy, rcond=None)
    r = yy - X @ coef
    return float(r @ r), coef


def fit_step_response(voltage, deflection, period: float, step_index: int,
                      max_window: float = 2.0,
                      max_relative_uncertainty: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY,
                      max_delay_samples: float = 20.0, where: str = 'step') -> DynamicsFit:
    """Fit D(s) to the response to the step at ``step_index`` (first sample of the new
    voltage level, relative to the arrays).

    Parameters
    ----------
    voltage, deflection : array_like
        The segment (V, m) on a uniform grid of ``period`` s: some samples before the step,
        then the hold.
    max_window : float
        Longest window (s) after the step used for the fit.
    """
    u = np.asarray(voltage, dtype=float)
    y = np.asarray(deflection, dtype=float)
    n = u.size
    s = int(step_index)
    details = {'window_start_s': None}
    if s < 1 or s >= n:
        return _null(f'{where}: no voltage step in the segment')
    if not np.all(np.isfinite(u)):
        u = np.where(np.isfinite(u), u, np.nan)
        good = np.flatnonzero(np.isfinite(u))
        u = np.interp(np.arange(n), good, u[good])
    jump = float(u[s:min(n, s + 5)].mean() - u[s - 1])
    hold = n - s
    details.update({'jump_v': jump, 'hold_samples': hold, 'hold_s': hold * period})
    if hold < 10:
        return _null(f'{where}: too short: {hold} samples after the step (needs >= 10)',
                     **details)
    if jump == 0:
        return _null(f'{where}: the voltage does not change', **details)
    u0 = float(u[s - 1])
    ok_all = np.isfinite(y)
    nyq_fn = 0.4 / period
    t_rel_all = (np.arange(n) - s) * period

    def window(post):
        """Slices of the arrays: up to a quarter of ``post`` (>= 20) before the step."""
        post = int(min(n - s, max(10, post), max_window / period))
        pre = int(min(s, max(20, post // 4)))
        return slice(s - pre, s + post), pre, post

    # --- grid for start values on a first window
    sl, pre, post = window(max(200, int(0.1 / period)))
    fn_lo = 1.0 / (post * period)
    fns = np.geomspace(fn_lo, nyq_fn, 40)
    best = None
    for fn in fns:
        for zeta in ZETA_GRID:
            sse, coef = _vp_sse(u[sl], y[sl], ok_all[sl], t_rel_all[sl], fn, zeta, period,
                                0.0, u0)
            if best is None or sse < best[0]:
                best = (sse, fn, zeta, coef)
    _, fn0, zeta0, _ = best
    lo = [math.log(fn_lo * 0.5), math.log(1e-4), 0.0]
    hi = [math.log(0.5 / period), math.log(10.0), max_delay_samples]

    def solve(sl, starts):
        uw, yw, okw, tw = u[sl], y[sl], ok_all[sl], t_rel_all[sl]
        scale = float(np.std(yw[okw])) or 1.0

        def model(theta):
            lfn, lz, dn = theta[:3]
            X = _design(uw, tw, math.exp(lfn), math.exp(lz), period, dn * period, u0)
            return X @ np.asarray(theta[3:])

        def resid(theta):
            return (model(theta) - yw)[okw] / scale

        sols = []
        for lfn0, lz0, d0 in starts:
            _, coef = _vp_sse(uw, yw, okw, tw, math.exp(lfn0), math.exp(lz0), period,
                              d0 * period, u0)
            x0 = np.clip([lfn0, lz0, d0 + 1e-3], np.array(lo) + 1e-9, np.array(hi) - 1e-9)
            x0 = np.concatenate([x0, coef])
            lo_all = lo + [-np.inf] * 4
            hi_all = hi + [np.inf] * 4
            try:
                sols.append(least_squares(resid, x0, bounds=(lo_all, hi_all), x_scale='jac',
                                          xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400))
            except ValueError:
                continue
        if not sols:
            return None
        best_sol = min(sols, key=lambda r: r.cost)
        return best_sol, model, scale, yw, okw

    def wanted_post(fn, zeta):
        decay = 1.0 / (2 * math.pi * fn * min(zeta, 1.0))
        return int(max(2.5 * 4.0 * decay, 10.0 / fn) / period)

    sl, pre, post = window(wanted_post(fn0, zeta0))
    if np.count_nonzero(ok_all[sl]) < 10:
        return _null(f'{where}: fewer than 10 finite deflection samples', **details)
    got = solve(sl, [(math.log(fn0), math.log(zeta0), 0.0), (math.log(fn0), math.log(zeta0),
                                                              1.0)])
    if got is None:
        return _null(f'{where}: the fit failed', **details)
    sol = got[0]
    # second pass when the fitted damping asks for a longer window
    fn1, z1 = math.exp(sol.x[0]), math.exp(sol.x[1])
    sl2, pre2, post2 = window(wanted_post(fn1, z1))
    if post2 > 1.3 * post:
        got2 = solve(sl2, [tuple(sol.x[:3])])
        if got2 is not None:
            got, sl, pre, post = got2, sl2, pre2, post2
    sol, model, scale, yw, okw = got
    w = s + post
    details.update({'window_start_s': -pre * period, 'window_s': post * period,
                    'window_samples': int(pre + post), 'pre_samples': pre})
    lfn, lz, dn, c0, c1, c2, K = sol.x
    fn, zeta = math.exp(lfn), math.exp(lz)
    a, b = a_b_from(fn, zeta)
    r = sol.fun * scale
    dof = max(1, r.size - 7)
    s2 = float(r @ r) / dof
    inflation, r1 = correlation_inflation(r)
    J = sol.jac * scale
    try:
        cov = np.linalg.pinv(J.T @ J) * s2 * inflation
    except np.linalg.LinAlgError:
        cov = np.full((7, 7), np.inf)
    sa, sb, corr = covariance_ab(a, b, cov[:2, :2])
    fit = nrmse_fit(yw, model(sol.x))
    details.update({'residual_rms_m': math.sqrt(s2), 'residual_lag1_corr': r1,
                    'corr_a_b': corr, 'offset_m': float(c0), 'drift_m_per_s': float(c1),
                    'creep_rate_m_per_s': float(c2),
                    'delay_samples': float(dn),
                    'delay_se_samples': float(math.sqrt(cov[2, 2]))
                    if np.isfinite(cov[2, 2]) and cov[2, 2] >= 0 else None,
                    'nfev': int(sol.nfev)})
    out = DynamicsFit(Estimate('a', a, sa, 's^2', 'step response fit (Jacobian CI)',
                               dict(details)),
                      Estimate('b', b, sb, 's', 'step response fit (Jacobian CI)',
                               dict(details)),
                      'step', gain=float(K / 1.0), delay=float(dn * period),
                      natural_frequency=fn, damping_ratio=zeta, fit_percent=fit,
                      details=details)
    # identifiability
    damped = 1.0 / (fn * math.sqrt(max(1e-12, 1 - min(zeta, 0.999) ** 2)))
    window = post * period
    reason = None
    snr = abs(K * jump) / math.sqrt(s2) if s2 > 0 else math.inf
    details['step_to_noise'] = snr
    if snr < 5:
        reason = (f'{where}: too noisy: the step ({abs(K * jump):.3g} m) is {snr:.2g} x the '
                  f'residual noise ({math.sqrt(s2):.3g} m), needs >= 5')
    elif fn > nyq_fn:
        reason = (f'{where}: resonance {fn:.4g} Hz is above 0.4 x the sample rate '
                  f'({1 / period:.4g} Hz): D(s) not resolved')
    elif window < min(damped, 2 * 2.0 * a / b):
        reason = (f'{where}: too short: {window * 1e3:.3g} ms after the step, shorter than '
                  f'one damped period ({damped * 1e3:.3g} ms) and two decay times')
    if reason:
        out.a = Estimate.null('a', reason, 's^2', **details)
        out.b = Estimate.null('b', reason, 's', **details)
        return out
    out.a = out.a.gated(max_relative_uncertainty)
    out.b = out.b.gated(max_relative_uncertainty)
    return out
