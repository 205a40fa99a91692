"""``thermal_drift``: the piezo gain drifting slowly as the actuator warms up."""
from __future__ import annotations

import math

import numpy as np

from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext


#: a warm-up is slow: heat diffuses through the actuator in seconds to minutes
MIN_TAU_S = 1.0


class ThermalDrift(CandidateEffect):
    """The static deflection scaled by ``1 + amplitude (1 - exp(-t / time_constant))``.

    Signature: the residual is proportional to the model's output (zero when the output
    is zero, unlike a sensor offset drift) and that ratio grows with time since the start
    (unlike creep, which follows each voltage step). Because the drift is slow against
    the cantilever's dynamics, ``g(t) * output`` is an accurate surrogate: the time
    constant is searched on it with the amplitude solved linearly, then polished on the
    simulator. A fit that wants the fastest warm-up allowed (``MIN_TAU_S``) is not a
    warm-up: a gain error over the first second is a mis-identified static gain or fast
    creep, and no block is proposed.
    """

    name = 'thermal_drift'
    blocks = ('thermal_drift',)
    summary = 'slow drift of the piezo gain (warm-up)'
    relative_cost = 0.8
    switch = 'thermal_drift.enabled'
    min_evidence = 0.01

    def _clock(self, ctx: DiagnosisContext) -> np.ndarray:
        # the kernel's time at the start of each period (pre-roll included)
        return (np.arange(ctx.n) - 1 + ctx.replay.n_pre).clip(0) * ctx.T

    def _base(self, ctx: DiagnosisContext) -> tuple[float, float, bool]:
        p = ctx.replay.params_with(ctx.accepted)
        return (float(p['thermal_drift.amplitude']), float(p['thermal_drift.time_constant']),
                bool(p['thermal_drift.enabled']))

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        t = self._clock(ctx)
        duration = max(ctx.n * ctx.T, 10 * ctx.T)
        taus = np.geomspace(max(0.03 * duration, MIN_TAU_S), max(30 * duration, 10 * MIN_TAU_S),
                            14)
        best = (0.0, None, 0.0)
        for tau in taus:
            shape = 1.0 - np.exp(-t / tau)
            cols = {k: (shape * ctx.prediction.outputs[k])[:, None] for k in ctx.signals}
            coef, share = ctx.linear_fit(cols)
            if share > best[0]:
                best = (share, float(tau), float(coef[0]))
        share, tau, amp = best
        if tau is not None:
            # refine the time constant on the surrogate (cheap, accurate for a slow drift)
            from scipy import optimize

            def neg_share(log_tau):
                shape = 1.0 - np.exp(-t / math.exp(log_tau))
                cols = {k: (shape * ctx.prediction.outputs[k])[:, None] for k in ctx.signals}
                return -ctx.linear_fit(cols)[1]

            lo, hi = math.log(taus[0]), math.log(taus[-1])
            lt = math.log(tau)
            opt = optimize.minimize_scalar(neg_share, bounds=(max(lo, lt - 0.6),
                                                              min(hi, lt + 0.6)),
                                           method='bounded', options={'xatol': 0.02})
            if -opt.fun > share:
                tau = math.exp(float(opt.x))
                shape = 1.0 - np.exp(-t / tau)
                cols = {k: (shape * ctx.prediction.outputs[k])[:, None] for k in ctx.signals}
                coef, share = ctx.linear_fit(cols)
                amp = float(coef[0])
        # how the residual/output ratio changes from the first to the last fifth
        k = ctx.primary
        y = ctx.prediction.outputs[k]
        r = ctx.residual[k]
        fifth = max(ctx.n // 5, 1)
        ratio = []
        for sl in (slice(0, fifth), slice(ctx.n - fifth, ctx.n)):
            den = float(np.dot(y[sl], y[sl]))
            ratio.append(float(np.dot(y[sl], r[sl]) / den) if den > 0 else 0.0)
        text = (f'residual is proportional to the output and grows with time: '
                f'{k} gain error {100 * ratio[0]:+.2g} % in the first fifth, '
                f'{100 * ratio[1]:+.2g} % in the last; a warm-up gain '
                f'(tau {tau if tau else 0:.3g} s) explains {100 * share:.0f} %')
        return Evidence(score=share, text=text,
                        statistics={'gain_error_start': ratio[0], 'gain_error_end': ratio[1],
                                    'time_constant_s': tau, 'amplitude': amp},
                        hint={'tau': tau, 'amplitude': amp})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        a0, tau0, on = self._base(ctx)
        tau = evidence.hint.get('tau')
        if tau is None:
            return None
        amp = evidence.hint.get('amplitude', 0.0)
        if on:
            # refine the model's own drift: amplitude adds to the existing scaling
            amp, tau = a0 + amp, tau0
        duration = ctx.n * ctx.T

        def changes(x):
            return {'thermal_drift.enabled': True, 'thermal_drift.amplitude': float(x[0]),
                    'thermal_drift.time_constant': float(math.exp(x[1]))}

        lo_tau = math.log(max(MIN_TAU_S, 10 * ctx.T))
        hi_tau = math.log(max(1e3 * duration, 10 * MIN_TAU_S))
        x, _, pred = self.least_squares(
            ctx, changes, [amp, min(max(math.log(tau), lo_tau), hi_tau)], [-0.9, lo_tau],
            [5.0, hi_tau],
            steps=[max(1e-4, 0.02 * abs(amp)), 0.05], max_nfev=6)
        ch = changes(x)
        if x[1] <= lo_tau + 0.05:
            self.why_not = (f'the fitted warm-up is the fastest allowed '
                            f'({ch["thermal_drift.time_constant"]:.3g} s): a gain error at the '
                            f'start, not a slow drift')
            return None
        return self.finish(ctx, ch, {'thermal_drift.amplitude': ch['thermal_drift.amplitude'],
                                     'thermal_drift.time_constant':
                                         ch['thermal_drift.time_constant']},
                           2, evidence=evidence, prediction=pred)
