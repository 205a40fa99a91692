"""D(s) (a, b) from a broadband excitation (multisine, noise, chirp): frequency-response fit.

When a recording has no voltage step but a broadband segment, the frequency response is
estimated as H1 = S_uy / S_uu (Welch, Hann windows, 50 % overlap) with its coherence, and
``K e^{-s d} D(s)`` (the same exact ZOH model as the step fit) is fitted to it by nonlinear
least squares on the complex log ratio, weighted by sqrt(coh / (1 - coh)), over the
coherent band (coherence >= 0.6) up to 1.8 times the first resonance peak (a second-order
model describes the first mode; higher modes are left out and show in the fit figures).
Confidence intervals from the Jacobian, as in the step fit. The time-domain NRMSE fit of
the model on the segment is reported too (it is low when other inputs, other modes or
nonlinearity drive the output).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.signal
from scipy.optimize import least_squares

from ..metrics import nrmse_fit
from .dynamics_model import (DynamicsFit, a_b_from, covariance_ab, frequency_response,
                             respond)
from .result import DEFAULT_MAX_RELATIVE_UNCERTAINTY, Estimate


def _null(reason: str, **details) -> DynamicsFit:
    return DynamicsFit(Estimate.null('a', reason, 's^2', **details),
                       Estimate.null('b', reason, 's', **details), 'frequency response',
                       details=details)


def estimate_frf(u: np.ndarray, y: np.ndarray, period: float, nperseg: int | None = None):
    """(f Hz, H1, coherence, S_uu) by Welch's method (means and linear trends removed)."""
    u = scipy.signal.detrend(u)
    y = scipy.signal.detrend(y)
    if nperseg is None:
        nperseg = int(2 ** math.floor(math.log2(max(256, u.size // 8))))
        nperseg = min(nperseg, u.size)
    fs = 1.0 / period
    f, Puu = scipy.signal.welch(u, fs, nperseg=nperseg)
    _, Pyy = scipy.signal.welch(y, fs, nperseg=nperseg)
    _, Puy = scipy.signal.csd(u, y, fs, nperseg=nperseg)
    with np.errstate(divide='ignore', invalid='ignore'):
        H = Puy / Puu
        coh = np.abs(Puy) ** 2 / (Puu * Pyy)
    return f, H, np.nan_to_num(coh), Puu


def fit_frequency_response(voltage, deflection, period: float,
                           max_relative_uncertainty: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY,
                           min_coherence: float = 0.6, max_delay_samples: float = 20.0,
                           where: str = 'excitation') -> DynamicsFit:
    """Fit D(s) to the frequency response of a broadband segment (V -> m)."""
    u = np.asarray(voltage, dtype=float)
    y = np.asarray(deflection, dtype=float)
    ok = np.isfinite(u) & np.isfinite(y)
    if np.count_nonzero(ok) < 512:
        return _null(f'{where}: too short ({np.count_nonzero(ok)} samples, needs 512)')
    if not ok.all():
        idx = np.flatnonzero(ok)
        u = np.interp(np.arange(u.size), idx, u[idx])
        y = np.interp(np.arange(y.size), idx, y[idx])
    f, H, coh, Puu = estimate_frf(u, y, period)
    fs = 1.0 / period
    excited = Puu > 1e-6 * np.max(Puu[1:])
    band = (f > 0) & (f < 0.45 * fs) & excited & (coh >= min_coherence)
    details = {'coherent_bins': int(np.count_nonzero(band)), 'segment_samples': int(u.size)}
    if np.count_nonzero(band) < 8:
        return _null(f'{where}: too noisy: {np.count_nonzero(band)} frequency bins with '
                     f'coherence >= {min_coherence} (needs 8)', **details)
    fb, Hb, cb = f[band], H[band], coh[band]
    mag = np.abs(Hb)
    low = float(np.median(mag[:max(3, fb.size // 10)]))
    smooth = np.convolve(mag, np.ones(3) / 3, mode='same')
    peaks, _ = scipy.signal.find_peaks(smooth)
    peaks = [p for p in peaks if smooth[p] > 2.0 * low]
    if peaks:
        fn0 = float(fb[peaks[0]])
        zeta0 = max(0.5 * low / smooth[peaks[0]], 0.005)
        upper = 1.8 * fn0
    else:
        below = np.flatnonzero(mag < low / math.sqrt(2))
        fn0 = float(fb[below[0]]) if below.size else float(fb[-1])
        zeta0 = 0.7
        upper = fb[-1]
    sel = fb <= upper
    fb, Hb, cb = fb[sel], Hb[sel], cb[sel]
    if fb.size < 6:
        return _null(f'{where}: only {fb.size} coherent bins below the first resonance',
                     **details)
    # static gain sign from the lowest coherent bins
    k_sign = -1.0 if np.median(np.real(Hb[:max(3, fb.size // 10)])) < 0 else 1.0
    weight = np.sqrt(np.clip(cb / np.maximum(1 - cb, 1e-3), 0, 1e3))

    def model(theta):
        lfn, lz, dn, lk = theta
        a, b = a_b_from(math.exp(lfn), math.exp(lz))
        return k_sign * math.exp(lk) * frequency_response(fb, a, b, period, dn * period)

    def resid(theta):
        r = np.log(model(theta) / Hb)
        r = np.real(r) + 1j * np.angle(np.exp(1j * np.imag(r)))
        return np.concatenate([weight * r.real, weight * r.imag])

    lo = [math.log(fb[0] * 0.2), math.log(1e-4), 0.0, -np.inf]
    hi = [math.log(0.5 * fs), math.log(10.0), max_delay_samples, np.inf]
    best = None
    for z0 in sorted({zeta0, 0.02, 0.1, 0.5}):
        for d0 in (0.0, 1.0):
            x0 = np.clip([math.log(fn0), math.log(z0), d0 + 1e-3, math.log(max(low, 1e-30))],
                         np.array(lo) + 1e-9, np.array(hi) - 1e-9)
            try:
                sol = least_squares(resid, x0, bounds=(lo, hi), x_scale='jac', max_nfev=300)
            except ValueError:
                continue
            if best is None or sol.cost < best.cost:
                best = sol
    if best is None:
        return _null(f'{where}: the frequency-response fit failed', **details)
    lfn, lz, dn, lk = best.x
    fn, zeta = math.exp(lfn), math.exp(lz)
    a, b = a_b_from(fn, zeta)
    r = best.fun
    dof = max(1, r.size - 4)
    s2 = float(r @ r) / dof
    # Welch bins of a Hann window with 50 % overlap are correlated pairwise: x2
    cov = np.linalg.pinv(best.jac.T @ best.jac) * s2 * 2.0
    sa, sb, corr = covariance_ab(a, b, cov[:2, :2])
    gain = k_sign * math.exp(lk)
    # time-domain fit on the whole segment (offset and trend free)
    g = gain * respond(u, a, b, period, dn * period)
    X = np.column_stack([np.ones(u.size), np.linspace(-1, 1, u.size), g])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    fit_time = nrmse_fit(y, X @ coef)
    log_err = float(np.sqrt(np.mean(np.abs(np.log(model(best.x) / Hb)) ** 2)))
    details.update({'fit_band_hz': [float(fb[0]), float(fb[-1])], 'fit_bins': int(fb.size),
                    'first_peak_hz': fn0 if peaks else None, 'corr_a_b': corr,
                    'frf_log_rms_error': log_err, 'delay_samples': float(dn),
                    'time_domain_fit_percent': fit_time})
    out = DynamicsFit(Estimate('a', a, sa, 's^2', 'frequency-response fit (Jacobian CI)',
                               dict(details)),
                      Estimate('b', b, sb, 's', 'frequency-response fit (Jacobian CI)',
                               dict(details)),
                      'frequency response', gain=gain, delay=float(dn * period),
                      natural_frequency=fn, damping_ratio=zeta, fit_percent=fit_time,
                      details=details)
    if fn > 0.4 * fs:
        reason = (f'{where}: resonance {fn:.4g} Hz above 0.4 x the sample rate: D(s) not '
                  f'resolved')
        out.a = Estimate.null('a', reason, 's^2', **details)
        out.b = Estimate.null('b', reason, 's', **details)
        return out
    out.a = out.a.gated(max_relative_uncertainty)
    out.b = out.b.gated(max_relative_uncertainty)
    return out
