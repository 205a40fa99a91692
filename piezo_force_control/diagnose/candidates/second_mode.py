"""``second_mode``: an unmodelled resonance above the cantilever's first one."""
from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext
from ..localize import coherent_peaks

#: at most this many input-coherent peaks of the residual are tried as the mode
MAX_TONES = 12


def zoh_second_order(a: float, b: float, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (ZOH) ``1/(a s^2 + b s + 1)``: numerator and denominator in z^-1."""
    num, den, _ = sps.cont2discrete(([1.0], [a, b, 1.0]), period, method='zoh')
    return np.atleast_1d(np.squeeze(num)), np.atleast_1d(np.squeeze(den))


def mode_filter(a1: float, b1: float, f2: float, zeta2: float, period: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """``D2/D - 1`` in discrete time (ZOH of each): applied to the model's output it gives
    the change that a second mode of weight 1 makes (exact for the free cantilever)."""
    n1, d1 = zoh_second_order(a1, b1, period)
    w2 = 2 * math.pi * f2
    n2, d2 = zoh_second_order(1.0 / w2 ** 2, 2 * zeta2 / w2, period)
    n1 = np.trim_zeros(n1, 'f')
    n2 = np.trim_zeros(n2, 'f')
    # D2/D = (n2 d1) / (d2 n1), delays of n1 and n2 alike (one sample each)
    num = np.polysub(np.polymul(n2, d1), np.polymul(d2, n1))
    den = np.polymul(d2, n1)
    return num / den[0], den / den[0]


def spectral_peak(ctx: DiagnosisContext, k: str, f_min: float) -> dict:
    """Largest excess of the residual spectrum over its floor above ``f_min`` (Hz)."""
    spec = ctx.spectra(k)
    f, prr, coh = spec['f'], spec['residual'], spec['coherence_input']
    floor = max(float(np.percentile(prr[1:], 20)), 1e-300)
    m = (f > f_min) & (f < 0.5 * ctx.fs)
    if not np.any(m):
        return {'frequency_hz': None, 'excess': 0.0, 'coherence': 0.0, 'share': 0.0}
    i = np.flatnonzero(m)[int(np.argmax(prr[m]))]
    band = (f > f[i] / 1.3) & (f < f[i] * 1.3)
    share = float(prr[band].sum() / max(prr[1:].sum(), 1e-300))
    return {'frequency_hz': float(f[i]), 'excess': float(prr[i] / floor),
            'coherence': float(coh[i]), 'share': share}


class SecondMode(CandidateEffect):
    """A second bending mode in parallel with D(s) (``second_mode.frequency``,
    ``damping``, ``weight``), the static gain kept.

    Signature: a peak of the residual spectrum above the first resonance, coherent with
    the input, and no residual at low frequency. For the free cantilever the change is
    the model output filtered by ``w (D2/D - 1)`` exactly, so the frequency and damping
    are searched on that filter (the weight solved linearly) and polished on the
    simulator, which also covers contact.
    """

    name = 'second_mode'
    blocks = ('second_mode',)
    summary = 'second bending mode (resonance above the first)'
    relative_cost = 1.5
    switch = 'second_mode.enabled'
    min_evidence = 0.01

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """A second bending mode lies above the first resonance (Hz) and below the
        Nyquist frequency, is damped (0 < zeta <= 1) and carries a share of the static
        gain (0..1)."""
        return {'second_mode.frequency': (ctx.first_resonance_hz, 0.5 * ctx.fs),
                'second_mode.damping': (1e-4, 1.0), 'second_mode.weight': (0.0, 1.0)}

    def _model(self, ctx: DiagnosisContext) -> dict:
        p = ctx.replay.params_with(ctx.accepted)
        return {'on': bool(p['second_mode.enabled']), 'f': float(p['second_mode.frequency']),
                'zeta': float(p['second_mode.damping']),
                'w': float(p['second_mode.weight']), 'a': float(p['dynamics.a']),
                'b': float(p['dynamics.b'])}

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        f1 = ctx.first_resonance_hz
        if 1.2 * f1 >= 0.45 * ctx.fs:
            return (f'first resonance {f1:.3g} Hz too close to the Nyquist frequency '
                    f'({ctx.fs / 2:.3g} Hz)')
        if not ctx.has_fast_content:
            return 'the excitation has no power near the first resonance'
        return None

    def _surrogate_search(self, ctx: DiagnosisContext, m: dict,
                          tones: list[float] = ()) -> tuple:
        """Frequency and damping of the mode on the filter surrogate: a log grid at zeta
        0.03, plus lightly damped trials at each ``tones`` frequency (Hz; where the
        residual is coherent with the input), refined around the best."""
        f1 = ctx.first_resonance_hz
        lo, hi = 1.2 * f1, 0.45 * ctx.fs
        best = (0.0, None, None, 0.0)

        def try_point(f2, zeta):
            num, den = mode_filter(m['a'], m['b'], f2, zeta, ctx.T)
            cols = {}
            for k in ctx.signals:
                y = ctx.prediction.outputs[k]
                cols[k] = sps.lfilter(num, den, y - y[0])[:, None]
            coef, _ = ctx.linear_fit(cols)
            if coef[0] <= 0:
                return 0.0, float(coef[0])      # a negative modal weight is not a mode
            # chosen by cross-validation within the estimation part: a narrow spurious
            # resonance can match some blocks (a chirp's frequencies) and miss the others
            return ctx.linear_fit_cv(cols), float(coef[0])

        for f2 in np.geomspace(lo, hi, 28):
            share, w = try_point(f2, 0.03)
            if share > best[0]:
                best = (share, float(f2), 0.03, w)
        # a lightly damped mode on one tone of a multisine shows only at that tone: a
        # grid point a few per cent away misses it, so each coherent peak is tried itself
        for f2 in tones:
            if lo <= f2 <= hi:
                for zeta in (0.005, 0.01, 0.02, 0.03):
                    share, w = try_point(f2, zeta)
                    if share > best[0]:
                        best = (share, float(f2), zeta, w)
        if best[1] is None:
            return best
        _, f2, _, _ = best
        for zeta in (0.005, 0.01, 0.02, 0.05, 0.1, 0.2):
            for ff in f2 * np.array([0.95, 0.98, 1.0, 1.02, 1.05]):
                if lo <= ff <= hi:
                    share, w = try_point(ff, zeta)
                    if share > best[0]:
                        best = (share, float(ff), zeta, w)
        return best

    def _simulated_search(self, ctx: DiagnosisContext, m: dict) -> tuple:
        """In contact the mode couples with the object (with a stiff object a mode of
        small weight still drives the force), so the filter surrogate is not exact: the
        frequency grid is then scored on the simulator, the weight solved linearly from
        a small-weight run (the output is close to linear in it)."""
        f1 = ctx.first_resonance_hz
        lo, hi = 1.2 * f1, 0.45 * ctx.fs
        w_unit = 1e-3
        best = [0.0, None, None, 0.0]

        def try_point(f2, zeta):
            if not lo <= f2 <= hi:
                return
            pred = ctx.simulate({'second_mode.enabled': True,
                                 'second_mode.frequency': float(f2),
                                 'second_mode.damping': float(zeta),
                                 'second_mode.weight': w_unit})
            cols = {k: ((pred.outputs[k] - ctx.prediction.outputs[k]) / w_unit)[:, None]
                    for k in ctx.signals}
            coef, _ = ctx.linear_fit(cols)
            share = ctx.linear_fit_cv(cols) if coef[0] > 0 else 0.0
            if share > best[0]:
                best[:] = [share, float(f2), float(zeta), float(coef[0])]

        # a well-damped scan first (smooth in frequency), then narrower around its best
        for f2 in np.geomspace(lo, hi, 16):
            try_point(f2, 0.08)
        if best[1] is None:
            return tuple(best)
        f_c = best[1]
        # the object shifts the coupled mode: refine over +-15 %
        for rel in (-0.15, -0.1, -0.06, -0.03, -0.015, 0.015, 0.03, 0.06, 0.1, 0.15):
            try_point(f_c * (1 + rel), 0.03)
        try_point(f_c, 0.03)
        f_c = best[1]
        for zeta in (0.01, 0.02, 0.05):
            try_point(f_c, zeta)
        f_c, z_c = best[1], best[2]
        for rel in (-0.0075, 0.0075):
            try_point(f_c * (1 + rel), z_c)
        return tuple(best)

    def high_frequency_share(self, ctx: DiagnosisContext) -> float:
        """Share of the residual power above the noise that lies above 1.2 f1."""
        f1 = ctx.first_resonance_hz
        num = den = 0.0
        for k in ctx.signals:
            spec = ctx.spectra(k)
            level = 2.0 * ctx.noise[k] ** 2 / ctx.fs
            excess = np.maximum(spec['residual'] - level, 0.0) / ctx.scales[k] ** 2
            num += float(excess[spec['f'] > 1.2 * f1].sum())
            den += float(excess[1:].sum())
        return num / den if den > 0 else 0.0

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        m = self._model(ctx)
        f1 = ctx.first_resonance_hz
        peak = spectral_peak(ctx, ctx.primary, 1.2 * f1)
        hf = self.high_frequency_share(ctx)
        # every tone where the residual is coherent with the input is tried (a lightly
        # damped mode shows at one tone of a multisine, however small its share)
        tones = coherent_peaks(ctx, 1.2 * f1, 0.45 * ctx.fs, count=MAX_TONES)
        # a peak counts when the residual there is mostly input-driven (a mode is linear)
        tones = [t for t in tones if t['coherence'] >= 0.5]
        share, f2, zeta, w = self._surrogate_search(ctx, m,
                                                    [t['frequency_hz'] for t in tones])
        if np.mean(ctx.prediction.in_contact) > 0.05 and not m['on'] and hf >= 0.03:
            alt = self._simulated_search(ctx, m)
            if alt[0] > share:
                share, f2, zeta, w = alt
        if peak['frequency_hz'] is None:
            text = 'no residual power above the first resonance'
        else:
            text = (f'{100 * hf:.0f} % of the residual power lies above 1.2 x the first '
                    f'resonance ({f1:.4g} Hz), peaking at {peak["frequency_hz"]:.4g} Hz, '
                    f'{peak["excess"]:.3g}x its floor, '
                    f'coherence with the input {peak["coherence"]:.2f}; a mode at '
                    f'{(f2 or 0):.4g} Hz (zeta {(zeta or 0):.3g}, weight {w:.3g}) explains '
                    f'{100 * share:.0f} %')
            if tones:
                text += (f'; residual coherent with the input at '
                         + ', '.join(f'{t["frequency_hz"]:.4g} Hz ({100 * t["share"]:.1f} %, '
                                     f'coherence {t["coherence"]:.2f})' for t in tones))
        # the narrow-band signature: the input-coherent residual power at the peak the
        # mode was placed on (small in the total energy, but a mode's whole effect)
        tone_share = max([t['share'] for t in tones
                          if f2 is not None and abs(t['frequency_hz'] - f2) <= 0.02 * f2]
                         or [0.0])
        score = max(share, tone_share) if w > 0 else share
        return Evidence(score=score, text=text,
                        statistics={'peak': peak, 'frequency_hz': f2, 'damping': zeta,
                                    'weight': w, 'high_frequency_share': hf,
                                    'coherent_peaks': tones},
                        hint={'f2': f2, 'zeta': zeta, 'w': w})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        m = self._model(ctx)
        f2, zeta, w = evidence.hint['f2'], evidence.hint['zeta'], evidence.hint['w']
        if m['on']:
            f2, zeta, w = m['f'], m['zeta'], m['w']
        if f2 is None:
            return None
        w = min(max(w, 1e-4), 0.9)
        f1 = ctx.first_resonance_hz

        def changes(x):
            return {'second_mode.enabled': True,
                    'second_mode.frequency': float(math.exp(x[0])),
                    'second_mode.damping': float(math.exp(x[1])),
                    'second_mode.weight': float(x[2])}

        x0 = [math.log(f2), math.log(zeta), w]
        lo = [math.log(1.1 * f1), math.log(1e-3), 0.0]
        hi = [math.log(0.49 * ctx.fs), math.log(1.0), 1.0]
        x, _, pred = self.least_squares(ctx, changes, x0, lo, hi,
                                        steps=[2e-3, 0.02, max(1e-4, 0.01 * w)], max_nfev=6)
        ch = changes(x)
        params = {k: v for k, v in ch.items() if k != 'second_mode.enabled'}
        return self.finish(ctx, ch, params, 3, evidence=evidence, prediction=pred)
