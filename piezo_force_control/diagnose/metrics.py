"""Residual tests (as MATLAB's ``resid`` reports them), noise level and the estimation /
validation split; the fit measure is :func:`piezo_force_control.metrics.nrmse_fit`."""
from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps


def welch_nperseg(n: int, sample_rate: float) -> int:
    """Segment length for Welch spectra: about 0.2 s, a power of two, 8+ segments."""
    target = 2 ** int(round(math.log2(max(64.0, 0.2 * sample_rate))))
    return int(max(64, min(target, 2 ** int(math.log2(max(n // 8, 64))), 16384)))


def noise_std(residual: np.ndarray, sample_rate: float) -> float:
    """Robust estimate of the white-noise standard deviation in ``residual``.

    The smaller of (a) the median absolute first difference (robust to mismatch that is
    localized in time, e.g. at steps) and (b) the 10th percentile of the Welch spectrum
    (robust to mismatch localized in frequency). Both are unbiased for white noise.
    """
    r = np.asarray(residual, dtype=float)
    r = r - np.median(r)
    d = np.diff(r)
    est_a = float(np.median(np.abs(d - np.median(d))) / 0.6745 / math.sqrt(2.0))
    nper = welch_nperseg(r.size, sample_rate)
    f, pxx = sps.welch(r, fs=sample_rate, nperseg=nper, detrend='constant')
    floor = float(np.percentile(pxx[1:], 10))
    # the 10th percentile of a chi2(2 K) spectrum sits below its mean; Welch with K
    # segments (50 % overlap, Hann) has about 1.8 K degrees of freedom per bin
    k = max(2.0, 1.8 * (2 * r.size / nper - 1))
    from scipy.stats import chi2
    bias = chi2.ppf(0.10, k) / k
    est_b = math.sqrt(max(floor / bias * sample_rate / 2.0, 0.0))
    candidates = [e for e in (est_a, est_b) if e > 0]
    if not candidates:
        return float(np.std(r)) or 1e-30
    return min(candidates)


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalized autocorrelation at lags 0..max_lag (FFT)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(x, nfft)
    acf = np.fft.irfft(spec * np.conj(spec), nfft)[:max_lag + 1]
    return acf / acf[0] if acf[0] > 0 else np.zeros(max_lag + 1)


def cross_correlation(u: np.ndarray, e: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalized cross-correlation ``r_ue(tau)`` for tau = -max_lag..max_lag (FFT):
    positive tau means the input leads the residual."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    e = np.asarray(e, dtype=float) - np.mean(e)
    n = u.size
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    cc = np.fft.irfft(np.fft.rfft(e, nfft) * np.conj(np.fft.rfft(u, nfft)), nfft)
    scale = math.sqrt(float(np.dot(u, u)) * float(np.dot(e, e)))
    if scale == 0.0:
        return np.zeros(2 * max_lag + 1)
    lags = np.arange(-max_lag, max_lag + 1)
    return cc[lags % nfft] / scale


def residual_tests(residual: np.ndarray, voltage: np.ndarray, max_lag: int = 25,
                   confidence: float = 0.99) -> dict:
    """MATLAB ``resid``-style tests of a residual.

    Whiteness: autocorrelation at lags 1..max_lag against the band
    ``+-z / sqrt(N)``; independence: cross-correlation with the input at lags
    -max_lag..max_lag against the same band (``bound``, per lag, as MATLAB draws it). A test
    passes when every lag stays within the family-wise band (``confidence`` for all lags
    together, Bonferroni), so that white noise passes 99 % of the time.
    """
    from scipy.stats import norm
    n = residual.size
    bound = float(norm.ppf(0.5 + confidence / 2) / math.sqrt(n))
    acf = autocorrelation(residual, max_lag)[1:]
    ccf = cross_correlation(voltage, residual, max_lag)
    acf_out = float(np.mean(np.abs(acf) > bound))
    ccf_out = float(np.mean(np.abs(ccf) > bound))
    fam_acf = float(norm.ppf(1 - (1 - confidence) / (2 * acf.size)) / math.sqrt(n))
    fam_ccf = float(norm.ppf(1 - (1 - confidence) / (2 * ccf.size)) / math.sqrt(n))
    return {
        'bound': bound,
        'max_lags': max_lag,
        'whiteness': {'max_abs': float(np.max(np.abs(acf))),
                      'lag_of_max': int(np.argmax(np.abs(acf)) + 1),
                      'fraction_outside': acf_out, 'passed': bool(np.max(np.abs(acf)) <= fam_acf)},
        'input_correlation': {'max_abs': float(np.max(np.abs(ccf))),
                              'lag_of_max': int(np.argmax(np.abs(ccf)) - max_lag),
                              'fraction_outside': ccf_out,
                              'passed': bool(np.max(np.abs(ccf)) <= fam_ccf)},
    }


def split_masks(n: int, blocks: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Interleaved estimation/held-out masks: ``blocks`` equal blocks, even ones for
    estimation, odd ones held out. Both parts then span the whole recording (every
    operating regime, early and late), while no held-out sample is used to fit."""
    blocks = max(2, int(blocks))
    index = (np.arange(n) * blocks) // n
    est = (index % 2) == 0
    return est, ~est



def fit_gain_standard_error(change: np.ndarray, noise_std: float, residual_energy: float,
                            spread_energy: float) -> float:
    """Standard error (percentage points) of a held-out NRMSE fit gain that the
    measurement noise alone gives.

    A candidate changes the prediction by ``change`` (the held-out samples); white sensor
    noise of standard deviation ``noise_std`` moves the residual energy it removes by
    ``2 noise_std |change|`` (one standard deviation), and the fit ``100 (1 - sqrt(R /
    S))`` by that times ``50 / sqrt(R S)``, with ``R`` the residual energy with the
    candidate (``residual_energy``) and ``S`` the recording's energy about its mean
    (``spread_energy``).
    """
    if residual_energy <= 0 or spread_energy <= 0:
        return 0.0
    return float(100.0 * noise_std * math.sqrt(float(np.dot(change, change)))
                 / math.sqrt(residual_energy * spread_energy))
