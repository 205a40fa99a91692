"""Where the model and the recording differ: time windows, frequency bands, regimes.

All three work on the residual's energy above the noise floor (the noise-weighted
residual of every compared output, minus what the estimated sensor noise alone would
give), so a clean recording localizes nothing and a real mismatch is located wherever it
concentrates.
"""
from __future__ import annotations

import numpy as np
from scipy import signal as sps

from .context import DiagnosisContext


def _excess_per_sample(ctx: DiagnosisContext, residual: dict | None = None) -> np.ndarray:
    residual = residual or ctx.residual
    e = np.zeros(ctx.n)
    floor = 0.0
    for k in ctx.signals:
        e += (residual[k] / ctx.scales[k]) ** 2
        floor += (ctx.noise[k] / ctx.scales[k]) ** 2
    return e - floor


def mismatch_windows(ctx: DiagnosisContext, max_windows: int = 5,
                     residual: dict | None = None) -> list[dict]:
    """Time windows holding most of the mismatch.

    The recording is cut into up to 400 windows; a window is *hot* when its residual
    energy above the noise floor is more than three times the average window's; adjacent
    hot windows merge. Returns ``[{"t_start", "t_end", "share"}]`` (s, s, share of the
    excess residual energy), largest share first; one window spanning the whole recording
    when the mismatch is spread out (the hot windows hold under half of it, or cover over
    half of the time); an empty list when the residual is noise (excess under 5 % of the
    noise energy).
    """
    excess = _excess_per_sample(ctx, residual)
    floor = 0.0
    for k in ctx.signals:
        floor += (ctx.noise[k] / ctx.scales[k]) ** 2
    total_excess = float(excess.sum())
    if total_excess <= 0.05 * floor * ctx.n:
        return []
    m = int(max(4, min(400, ctx.n // 20)))
    edges = np.linspace(0, ctx.n, m + 1).astype(int)
    energy = np.add.reduceat(excess, edges[:-1])
    mean = float(np.mean(np.maximum(energy, 0.0)))
    hot = energy > 3.0 * mean
    whole = [{'t_start': float(ctx.t[0]), 't_end': float(ctx.t[-1] + ctx.T), 'share': 1.0}]
    positive = float(np.maximum(energy, 0.0).sum())
    hot_share = float(np.maximum(energy[hot], 0.0).sum()) / positive if positive > 0 else 0.0
    if not np.any(hot) or hot.mean() > 0.5 or hot_share < 0.5:
        return whole
    windows = []
    i = 0
    while i < m:
        if not hot[i]:
            i += 1
            continue
        j = i
        while j + 1 < m and hot[j + 1]:
            j += 1
        share = float(np.maximum(energy[i:j + 1], 0.0).sum() / positive)
        windows.append({'t_start': float(ctx.t[edges[i]]),
                        't_end': float(ctx.t[edges[j + 1] - 1] + ctx.T), 'share': share})
        i = j + 1
    windows.sort(key=lambda w: -w['share'])
    out, cum = [], 0.0
    for w in windows:
        out.append(w)
        cum += w['share']
        if len(out) >= max_windows or cum >= 0.9:
            break
    return out


def mismatch_bands(ctx: DiagnosisContext, max_bands: int = 5) -> list[dict]:
    """Frequency bands where the residual spectrum rises above the noise floor.

    Per output, the Welch spectrum of the residual minus the white-noise level of the
    estimated sensor noise (noise-weighted and summed over outputs); contiguous bins more
    than 3x the floor form a band. Each band reports ``f_lo``/``f_hi``/``f_peak`` (Hz),
    ``share`` of the excess residual power and ``coherence`` (input-residual coherence
    averaged over the band: near 1 a linear, input-driven mismatch; near 0 a nonlinear
    or time-varying one).
    """
    f = None
    excess = None
    floor_total = None
    coh = None
    for k in ctx.signals:
        spec = ctx.spectra(k)
        f = spec['f']
        w = 1.0 / ctx.scales[k] ** 2
        level = 2.0 * ctx.noise[k] ** 2 / ctx.fs
        e = (spec['residual'] - level) * w
        excess = e if excess is None else excess + e
        floor_total = level * w if floor_total is None else floor_total + level * w
        c = spec['coherence_input'] * np.maximum(spec['residual'] - level, 0) * w
        coh = c if coh is None else coh + c
    pos = np.maximum(excess, 0.0)
    total = float(pos[1:].sum()) if pos.size > 1 else 0.0
    if total <= 0.05 * floor_total * f.size:
        return []
    sig = excess > 3.0 * floor_total
    sig[0] = sig[0] and excess[0] > 3.0 * floor_total
    bands = []
    i = 0
    while i < f.size:
        if not sig[i]:
            i += 1
            continue
        j = i
        while j + 1 < f.size and (sig[j + 1] or (j + 2 < f.size and sig[j + 2])):
            j += 1
        sl = slice(i, j + 1)
        share = float(pos[sl].sum() / max(float(pos.sum()), 1e-300))
        peak = i + int(np.argmax(pos[sl]))
        coherence = float(coh[sl].sum() / max(float(pos[sl].sum()), 1e-300))
        df = f[1] - f[0]
        bands.append({'f_lo': float(max(f[i] - df / 2, 0.0)), 'f_hi': float(f[j] + df / 2),
                      'f_peak': float(f[peak]), 'share': share,
                      'coherence': float(min(coherence, 1.0))})
        i = j + 1
    bands.sort(key=lambda b: -b['share'])
    return bands[:max_bands]


def coherent_peaks(ctx: DiagnosisContext, f_min: float, f_max: float, count: int = 3,
                   residual: dict | None = None) -> list[dict]:
    """The frequencies in ``[f_min, f_max]`` (Hz) where the residual is most strongly
    coherent with the input: the local maxima of the input-coherent residual power
    ``coherence x residual PSD`` (noise-weighted, summed over outputs), largest first.

    A narrow-band mismatch (a lightly damped mode on one tone of a multisine) is small in
    the residual's total energy but stands out here. Each peak gives ``frequency_hz``,
    ``share`` (its coherent power within +-2 bins, of the whole residual power) and
    ``coherence`` (at the peak).
    """
    coherent = total = coh_peak = None
    f = None
    for k in ctx.signals:
        spec = ctx.spectra(k)
        f = spec['f']
        w = 1.0 / ctx.scales[k] ** 2
        c = np.nan_to_num(spec['coherence_input']) * spec['residual'] * w
        coherent = c if coherent is None else coherent + c
        t = spec['residual'] * w
        total = t if total is None else total + t
        coh_peak = (np.nan_to_num(spec['coherence_input']) if coh_peak is None
                    else np.maximum(coh_peak, np.nan_to_num(spec['coherence_input'])))
    if f is None:
        return []
    whole = max(float(total[1:].sum()), 1e-300)
    inside = np.flatnonzero((f >= f_min) & (f <= f_max))
    if inside.size < 3:
        return []
    peaks = [i for i in inside[1:-1]
             if coherent[i] >= coherent[i - 1] and coherent[i] >= coherent[i + 1]]
    peaks.sort(key=lambda i: -coherent[i])
    out = []
    for i in peaks[:count]:
        sl = slice(max(i - 2, 0), i + 3)
        out.append({'frequency_hz': float(f[i]), 'share': float(coherent[sl].sum() / whole),
                    'coherence': float(min(coh_peak[i], 1.0))})
    return out


def spectral_match(ctx: DiagnosisContext, outputs: dict) -> float:
    """How well a candidate's predicted change of the outputs matches the residual in
    the frequency domain: ``1 - sum w |H_r - H_c|^2 / sum w |H_r|^2`` over the band below
    0.45 fs, where ``H_r`` and ``H_c`` are the cross-spectra of the input with the
    residual and with the candidate's change (``outputs`` minus the current model's),
    each over the input's spectrum, and ``w`` the input-coherent residual power
    (noise-weighted, summed over outputs).

    This compares magnitude and phase at each frequency: a pure delay predicts a change
    whose phase grows linearly with a flat magnitude ratio, a first-order lag one whose
    magnitude rolls off; the one whose prediction matches the residual's spectrum scores
    higher (1 is an exact match of the linear, input-driven part; 0 or below none).
    """
    num = den = 0.0
    nper = ctx.nperseg
    f, puu = sps.welch(ctx.u, fs=ctx.fs, nperseg=nper)
    band = (f > 0) & (f < 0.45 * ctx.fs) & (puu > 1e-12 * max(float(puu.max()), 1e-300))
    for k in ctx.signals:
        spec = ctx.spectra(k)
        change = outputs[k] - ctx.prediction.outputs[k]
        _, pur = sps.csd(ctx.u, ctx.residual[k], fs=ctx.fs, nperseg=nper)
        _, puc = sps.csd(ctx.u, change - change.mean(), fs=ctx.fs, nperseg=nper)
        h_r = pur[band] / puu[band]
        h_c = puc[band] / puu[band]
        w = np.nan_to_num(spec['coherence_input'][band]) * puu[band] / ctx.scales[k] ** 2
        num += float(np.sum(w * np.abs(h_r - h_c) ** 2))
        den += float(np.sum(w * np.abs(h_r) ** 2))
    return 1.0 - num / den if den > 0 else 0.0


def regimes(ctx: DiagnosisContext) -> list[dict]:
    """Residual energy above the noise by operating regime.

    Regimes: direction of the voltage (rising, falling, holding), contact (in contact,
    free), amplitude (quartiles of the model output), time since the last voltage step,
    and time in the recording (thirds). Each row gives the ``time_share``, the
    ``energy_share`` of the excess residual energy and their ``ratio`` (> 1: the mismatch
    concentrates there).
    """
    excess = _excess_per_sample(ctx)
    total = float(np.maximum(excess, 0).sum())
    reg = ctx.regimes
    rows = []

    def add(group, label, mask):
        if not np.any(mask):
            return
        ts = float(np.mean(mask))
        es = float(max(excess[mask].sum(), 0.0) / total) if total > 0 else 0.0
        rows.append({'regime': group, 'bin': label, 'time_share': ts, 'energy_share': es,
                     'ratio': es / ts if ts > 0 else 0.0})

    add('direction', 'rising', reg.direction == 1)
    add('direction', 'falling', reg.direction == -1)
    add('direction', 'holding', reg.direction == 0)
    if np.any(reg.in_contact) and not np.all(reg.in_contact):
        add('contact', 'in contact', reg.in_contact)
        add('contact', 'free', ~reg.in_contact)
    level = np.abs(reg.level - np.median(reg.level))
    q = np.quantile(level, [0.25, 0.5, 0.75])
    add('amplitude', 'lowest quarter', level <= q[0])
    add('amplitude', 'second quarter', (level > q[0]) & (level <= q[1]))
    add('amplitude', 'third quarter', (level > q[1]) & (level <= q[2]))
    add('amplitude', 'highest quarter', level > q[2])
    if reg.step_index.size:
        since = reg.time_since_step
        edges = [0.0, 0.002, 0.02, 0.2, 2.0, np.inf]
        names = ['< 2 ms', '2-20 ms', '20-200 ms', '0.2-2 s', '> 2 s']
        for lo, hi, name in zip(edges[:-1], edges[1:], names):
            add('time since step', name, (since >= lo) & (since < hi))
    third = ctx.n // 3
    idx = np.arange(ctx.n)
    add('time', 'first third', idx < third)
    add('time', 'middle third', (idx >= third) & (idx < 2 * third))
    add('time', 'last third', idx >= 2 * third)
    return rows


def concentrated(rows: list[dict], min_ratio: float = 1.5, min_share: float = 0.2
                 ) -> list[dict]:
    """The regimes where the mismatch concentrates, most concentrated first."""
    hits = [r for r in rows if r['ratio'] >= min_ratio and r['energy_share'] >= min_share]
    return sorted(hits, key=lambda r: -r['ratio'])
