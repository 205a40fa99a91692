"""``delay``: a transport delay between the commanded and the applied voltage."""
from __future__ import annotations

import numpy as np

from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext

#: s, the longest input delay an acquisition chain adds
MAX_DELAY_S = 0.05


def phase_delay(ctx: DiagnosisContext, k: str) -> tuple[float, float]:
    """Delay (s) from the slope of the phase of recording/model over the coherent band,
    and the share of that band's phase explained by a straight line through zero."""
    spec = ctx.spectra(k)
    f, g, coh = spec['f'], spec['transfer'], spec['coherence_model']
    ok = (f > 0) & (coh > 0.9) & (f < 0.45 * ctx.fs) & np.isfinite(g)
    if np.count_nonzero(ok) < 4:
        return 0.0, 0.0
    f_ok, ph = f[ok], np.unwrap(np.angle(g[ok]))
    w = 2 * np.pi * f_ok
    slope = float(np.dot(w, ph) / np.dot(w, w))
    line = slope * w
    ss = float(np.dot(ph, ph))
    share = 1.0 - float(np.dot(ph - line, ph - line)) / ss if ss > 0 else 0.0
    return -slope, max(0.0, share)


class Delay(CandidateEffect):
    """The recording is the model's output shifted in time (``delay.time``).

    Signature: the cross-correlation of recording and model peaks at a positive lag, the
    phase of recording/model falls linearly with frequency with a flat magnitude, and the
    residual is the model output's shift. The plant is time-invariant, so the delayed
    model is the shifted model output exactly (edges aside): the lag is found on that
    shift and confirmed by one simulation.
    """

    name = 'delay'
    blocks = ('delay',)
    summary = 'input transport delay (DAC, bus, amplifier latency)'
    relative_cost = 0.3
    switch = 'delay.enabled'

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """An input delay (s) is what an acquisition chain adds: a DAQ's buffering, a
        digital filter's group delay, a driver's latency: at least 0, at most
        :data:`MAX_DELAY_S`."""
        return {'delay.time': (0.0, MAX_DELAY_S)}

    def _current_lag(self, ctx: DiagnosisContext) -> int:
        p = ctx.replay.params_with(ctx.accepted)
        if not p['delay.enabled']:
            return 0
        return int(round(p['delay.time'] * ctx.fs))

    def max_lag(self, ctx: DiagnosisContext) -> int:
        return int(max(3, min(0.02 * ctx.fs, ctx.n // 20)))

    def _shift_costs(self, ctx: DiagnosisContext, lags) -> dict[int, float]:
        out = {}
        idx = ctx.est_index
        for lag in lags:
            src = np.clip(idx - lag, 0, ctx.n - 1)
            out[lag] = ctx.sse_at({k: ctx.prediction.outputs[k][src] for k in ctx.signals})
        return out

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        n0 = self._current_lag(ctx)
        max_lag = self.max_lag(ctx)
        # cross-correlation of recording and model (weighted sum over signals)
        nfft = 1 << int(np.ceil(np.log2(2 * ctx.n)))
        cc = np.zeros(2 * max_lag + 1)
        lags = np.arange(-max_lag, max_lag + 1)
        for k in ctx.signals:
            p = ctx.prediction.outputs[k] - ctx.prediction.outputs[k].mean()
            y = ctx.y[k] - ctx.y[k].mean()
            # remove the slow part so that the lag is set by the dynamics
            spec = np.fft.irfft(np.fft.rfft(y, nfft) * np.conj(np.fft.rfft(p, nfft)), nfft)
            norm = np.sqrt(np.dot(p, p) * np.dot(y, y)) or 1.0
            cc += spec[lags % nfft] / norm
        lo = -n0
        allowed = lags >= lo
        peak = int(lags[allowed][np.argmax(cc[allowed])])
        trial = sorted({m for m in range(peak - 2, peak + 3) if lo <= m <= max_lag} | {0, 1}
                       if lo <= 1 else {m for m in range(peak - 2, peak + 3) if lo <= m})
        costs = self._shift_costs(ctx, trial)
        best = min(costs, key=costs.get)
        base = costs[0] if 0 in costs else ctx._baseline_at
        share = max(0.0, 1.0 - costs[best] / base) if base > 0 else 0.0
        tau_phase, linear = phase_delay(ctx, ctx.primary)
        text = (f'recording lags the model by {best / ctx.fs * 1e3:.3g} ms '
                f'(cross-correlation peak at {peak:+d} samples); phase of recording/model '
                f'is {100 * linear:.0f} % a straight line in frequency '
                f'({tau_phase * 1e3:.3g} ms); a pure shift explains {100 * share:.0f} % '
                f'of the residual')
        return Evidence(score=share, text=text,
                        statistics={'lag_samples': best, 'xcorr_peak_samples': peak,
                                    'phase_delay_s': tau_phase, 'phase_linearity': linear},
                        hint={'lag': best, 'costs': costs})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        n0 = self._current_lag(ctx)
        lag = int(evidence.hint.get('lag', 1))
        if lag == 0:
            lag = 1
        total = n0 + lag
        if total <= 0:
            changes = {'delay.enabled': False}
            params = {'delay.time': 0.0}
        else:
            changes = {'delay.enabled': True, 'delay.time': total / ctx.fs}
            params = {'delay.time': total / ctx.fs}
        return self.finish(ctx, changes, params, 1, evidence=evidence)
