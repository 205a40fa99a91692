"""sp from the weight test (Section III-B): U held (0 V), a known load at the tip.

Model on the settled samples: delta = c0 + c1 (t - t_mean) + sp * F, least squares. The
linear drift term absorbs creep and hysteresis still relaxing from earlier excitation;
samples within ``settle`` s after each load change are left out (the transient of D(s)).
Uncertainty: the regression's standard error, inflated for correlated residuals by
(1 + r1) / (1 - r1) with r1 the lag-1 autocorrelation of the residuals.
"""
from __future__ import annotations

import numpy as np

from .result import DEFAULT_MAX_RELATIVE_UNCERTAINTY, Estimate


def correlation_inflation(residual: np.ndarray) -> tuple[float, float]:
    """(variance inflation factor, lag-1 autocorrelation) of a residual sequence."""
    r = residual - residual.mean()
    denom = float(np.dot(r, r))
    if r.size < 3 or denom <= 0:
        return 1.0, 0.0
    r1 = float(np.dot(r[1:], r[:-1]) / denom)
    r1 = min(max(r1, 0.0), 0.999)
    return (1 + r1) / (1 - r1), r1


def estimate_elastic_gain(deflection, tip_load, period: float, settle: float = 0.02,
                          min_samples: int = 10,
                          max_relative_uncertainty: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY,
                          where: str = 'weight test') -> Estimate:
    """sp (m/N) of a weight-test segment.

    Parameters
    ----------
    deflection : array_like
        Deflection (m) on the uniform grid.
    tip_load : array_like
        Tip load (N), same grid (from the tip-load topic, or rebuilt from ``--weight-force``).
    period : float
        Grid period, s.
    settle : float
        Time (s) after each load change left out of the fit.
    """
    y = np.asarray(deflection, dtype=float)
    f = np.nan_to_num(np.asarray(tip_load, dtype=float))
    n = y.size
    details = {'samples': int(n)}
    if n < 2 * min_samples:
        return Estimate.null('sp', f'{where}: too short ({n} samples)', 'm/N', **details)
    peak = float(np.max(np.abs(f)))
    if peak <= 0:
        return Estimate.null('sp', f'{where}: the tip load is zero throughout', 'm/N',
                             **details)
    changes = np.flatnonzero(np.abs(np.diff(f)) > 1e-3 * peak) + 1
    keep = np.isfinite(y)
    nsettle = int(np.ceil(settle / period))
    for c in changes:
        keep[c:c + nsettle] = False
    loaded = np.abs(f) > 0.1 * peak
    n_on = int(np.count_nonzero(keep & loaded))
    n_off = int(np.count_nonzero(keep & ~loaded))
    details.update({'settled_loaded': n_on, 'settled_unloaded': n_off,
                    'load_n': peak, 'settle_s': settle, 'load_changes': int(changes.size)})
    if n_on < min_samples or n_off < min_samples:
        return Estimate.null('sp', f'{where}: too short: {n_on} settled samples with the load '
                             f'and {n_off} without after {settle * 1e3:.3g} ms of settling '
                             f'(needs {min_samples} each)', 'm/N', **details)
    t = np.arange(n)[keep] * period
    A = np.column_stack([np.ones(t.size), t - t.mean(), f[keep]])
    coef, *_ = np.linalg.lstsq(A, y[keep], rcond=None)
    resid = y[keep] - A @ coef
    dof = max(1, t.size - 3)
    sigma2 = float(resid @ resid) / dof
    inflation, r1 = correlation_inflation(resid)
    cov = sigma2 * inflation * np.linalg.inv(A.T @ A)
    sp = float(coef[2])
    unc = float(np.sqrt(max(cov[2, 2], 0.0)))
    details.update({'residual_rms_m': float(np.sqrt(sigma2)), 'residual_lag1_corr': r1,
                    'drift_m_per_s': float(coef[1])})
    reason = 'weight test: settled deflection per tip load, linear drift removed'
    if sp < 0:
        reason += '; load sign opposite to the deflection: |sp| reported'
        sp = -sp
    return Estimate('sp', sp, unc, 'm/N', reason, details).gated(max_relative_uncertainty)
