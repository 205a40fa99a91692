"""``thermal_drift``: the piezo gain drifting slowly as the actuator warms up."""
from __future__ import annotations

import math

import numpy as np

from ...physics.thermal_drift import DRIVES
from ..candidate import CandidateEffect, CandidateFit, Evidence, bic_delta
from ..context import DiagnosisContext
from .creep import creep_response


#: a warm-up is slow: heat diffuses through the actuator in seconds to minutes
MIN_TAU_S = 1.0


class ThermalDrift(CandidateEffect):
    """The static deflection scaled by ``1 + amplitude theta``: a warm-up since power-on,
    ``theta = 1 - exp(-t / time_constant)``, or self-heating by the drive,
    ``time_constant theta' = (U / U_ref)^2 - theta`` (``drive``; ``U_ref`` is the
    recording's largest voltage, so that ``amplitude`` is the gain change at equilibrium
    there).

    Signature: the residual is proportional to the model's output (zero when the output
    is zero, unlike a sensor offset drift) and that ratio grows with time since the start
    or with the heat the drive has put in, and falls as it cools (unlike creep, which
    follows each voltage step linearly: a gain that rises over a high voltage and falls
    after it is not a sum of step responses). Because the drift is slow against the
    cantilever's dynamics, ``theta * output`` is an accurate surrogate: both drives and
    the time constant are searched on it with the amplitude solved linearly, then the
    best is polished on the simulator. The static gain ``dp`` is re-fitted with it (a
    column ``output`` in the surrogate): the model's gain was identified on a device at
    its own temperature, and a drift that starts from a gain error must not be taken
    for a slower drift (the fit then runs to its slowest time constant, a ramp). No
    block is proposed when the fitted block's held-out fit beats that of the static gain
    re-fitted alone by less than the engine's ``MIN_FIT_GAIN``: that is a gain error (a
    hysteresis loop's small-signal slope, a mis-identified dp), not a drift (on 4 s
    multisines whose residual is a minor-loop gain error the drift added ~1 % of the
    residual energy to the gain's 64-92 %). A fit that wants the fastest warm-up
    allowed (``MIN_TAU_S``) is not a warm-up either: a gain error over the first second is
    a mis-identified static gain or fast creep, and no block is proposed.
    """

    name = 'thermal_drift'
    blocks = ('thermal_drift',)
    summary = 'slow drift of the piezo gain (warm-up)'
    relative_cost = 0.8
    switch = 'thermal_drift.enabled'
    min_evidence = 0.01

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """A thermal drift's relative gain change stays within -0.9..+5 and its time
        constant (s) is at least :data:`MIN_TAU_S`; ``dp`` (m/V) positive."""
        return {'thermal_drift.amplitude': (-0.9, 5.0),
                'thermal_drift.time_constant': (MIN_TAU_S, math.inf),
                'dynamics.dp': (1e-30, math.inf)}

    def _clock(self, ctx: DiagnosisContext) -> np.ndarray:
        # the kernel's time at the start of each period (pre-roll included)
        return (np.arange(ctx.n) - 1 + ctx.replay.n_pre).clip(0) * ctx.T

    def _base(self, ctx: DiagnosisContext) -> tuple[float, float, bool, str]:
        p = ctx.replay.params_with(ctx.accepted)
        return (float(p['thermal_drift.amplitude']), float(p['thermal_drift.time_constant']),
                bool(p['thermal_drift.enabled']), str(p['thermal_drift.drive']))

    @staticmethod
    def _reference_voltage(ctx: DiagnosisContext) -> float:
        """V, the self-heating's reference: the largest voltage the model is driven by."""
        return max(float(np.max(np.abs(ctx.replay.voltage))), 1e-6)

    def _theta(self, ctx: DiagnosisContext, drive: str, tau: float) -> np.ndarray:
        """The kernel's relative temperature at each sample (its value at t_k)."""
        if drive == 'time':
            return 1.0 - np.exp(-self._clock(ctx) / tau)
        heat = (ctx.replay.voltage / self._reference_voltage(ctx)) ** 2
        return creep_response(heat, tau, ctx.T)[ctx.replay.n_pre:]

    def _surrogate(self, ctx: DiagnosisContext, drive: str, tau: float,
                   with_gain: bool = True) -> tuple[float, float, float]:
        """(amplitude, static gain change, share of the residual) of ``theta * output``
        and, ``with_gain``, ``output``."""
        shape = self._theta(ctx, drive, tau)
        cols = {k: np.column_stack([shape * ctx.prediction.outputs[k]]
                                   + ([ctx.prediction.outputs[k]] if with_gain else []))
                for k in ctx.signals}
        coef, share = ctx.linear_fit(cols)
        return float(coef[0]), (float(coef[1]) if with_gain else 0.0), share

    def _search(self, ctx: DiagnosisContext, drives, with_gain: bool) -> dict | None:
        """The best drive and time constant on the surrogate, refined in log tau:
        {'share', 'tau', 'amplitude', 'drive', 'gain'} (None without any share)."""
        duration = max(ctx.n * ctx.T, 10 * ctx.T)
        taus = np.geomspace(max(0.03 * duration, MIN_TAU_S), max(30 * duration, 10 * MIN_TAU_S),
                            14)
        best = None
        for drive in drives:
            for tau in taus:
                amp_i, gain_i, share_i = self._surrogate(ctx, drive, float(tau), with_gain)
                if best is None or share_i > best['share']:
                    best = {'share': share_i, 'tau': float(tau), 'amplitude': amp_i,
                            'drive': drive, 'gain': gain_i}
        if best is None or best['share'] <= 0:
            return None
        # refine the time constant on the surrogate (cheap, accurate for a slow drift)
        from scipy import optimize

        lo, hi = math.log(taus[0]), math.log(taus[-1])
        lt = math.log(best['tau'])
        drive = best['drive']
        opt = optimize.minimize_scalar(
            lambda log_tau: -self._surrogate(ctx, drive, math.exp(log_tau), with_gain)[2],
            bounds=(max(lo, lt - 0.6), min(hi, lt + 0.6)), method='bounded',
            options={'xatol': 0.02})
        if -opt.fun > best['share']:
            tau = math.exp(float(opt.x))
            amp, gain, share = self._surrogate(ctx, drive, tau, with_gain)
            best.update(share=share, tau=tau, amplitude=amp, gain=gain)
        return best

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        _, _, on, drive0 = self._base(ctx)
        drives = (drive0,) if on else DRIVES
        # two variants: the model's static gain kept, or re-fitted with the drift
        variants = {'gain kept': self._search(ctx, drives, False)}
        if not on:
            variants['gain re-fitted'] = self._search(ctx, drives, True)
        variants = {name: v for name, v in variants.items() if v is not None}
        # how the residual/output ratio changes from the first to the last fifth
        k = ctx.primary
        y = ctx.prediction.outputs[k]
        r = ctx.residual[k]
        fifth = max(ctx.n // 5, 1)
        ratio = []
        for sl in (slice(0, fifth), slice(ctx.n - fifth, ctx.n)):
            den = float(np.dot(y[sl], y[sl]))
            ratio.append(float(np.dot(y[sl], r[sl]) / den) if den > 0 else 0.0)
        cols = {s: ctx.prediction.outputs[s][:, None] for s in ctx.signals}
        gain_coef, gain_only = ctx.linear_fit(cols)
        if not variants:
            return Evidence(score=0.0, text='no drift of the gain to fit', statistics={},
                            hint={'variants': {}})
        best = max(variants.values(), key=lambda v: v['share'])
        how = 'a warm-up gain' if best['drive'] == 'time' else 'a gain heated by the drive'
        text = (f'residual is proportional to the output and drifts: '
                f'{k} gain error {100 * ratio[0]:+.2g} % in the first fifth, '
                f'{100 * ratio[1]:+.2g} % in the last; {how} '
                f'(tau {best["tau"]:.3g} s) explains {100 * best["share"]:.0f} % '
                f'(a constant gain error alone {100 * gain_only:.0f} %)')
        return Evidence(score=best['share'], text=text,
                        statistics={'gain_error_start': ratio[0], 'gain_error_end': ratio[1],
                                    'time_constant_s': best['tau'],
                                    'amplitude': best['amplitude'], 'drive': best['drive'],
                                    'static_gain_change': best['gain'],
                                    'gain_error_share': gain_only},
                        hint={'variants': variants, 'gain_only': float(gain_coef[0])})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        """Each variant polished on the simulator; the lower information criterion wins
        among those that are a drift (see the class docstring)."""
        fits, reasons = [], []
        s0 = ctx.baseline.sse_est
        n_est = int(np.count_nonzero(ctx.est)) * len(ctx.signals)
        for name, hint in evidence.hint.get('variants', {}).items():
            fit, why = self._fit_variant(ctx, hint, name == 'gain re-fitted',
                                         evidence.hint['gain_only'], evidence)
            if fit is None:
                reasons.append(why)
            else:
                fits.append(fit)
        if not fits:
            self.why_not = '; '.join(r for r in reasons if r) or 'nothing to fit'
            return None
        return min(fits, key=lambda f: bic_delta(f.evaluation.sse_est, s0, n_est,
                                                 f.n_params))

    def _fit_variant(self, ctx: DiagnosisContext, hint: dict, refit_dp: bool,
                     gain_only: float, evidence: Evidence
                     ) -> tuple[CandidateFit | None, str]:
        a0, tau0, on, _ = self._base(ctx)
        tau, amp, drive = hint['tau'], hint['amplitude'], hint['drive']
        if on:
            # refine the model's own drift: amplitude adds to the existing scaling
            amp, tau = a0 + amp, tau0
        duration = ctx.n * ctx.T
        fixed = {'thermal_drift.enabled': True, 'thermal_drift.drive': drive}
        if drive == 'voltage' and not on:
            fixed['thermal_drift.reference_voltage'] = self._reference_voltage(ctx)
        dp = float(ctx.replay.params_with(ctx.accepted)['dynamics.dp'])

        def changes(x):
            ch = {**fixed, 'thermal_drift.amplitude': float(x[0]),
                  'thermal_drift.time_constant': float(math.exp(x[1]))}
            if refit_dp:
                ch['dynamics.dp'] = dp * (1.0 + float(x[2]))
            return ch

        lo_tau = math.log(max(MIN_TAU_S, 10 * ctx.T))
        hi_tau = math.log(max(1e3 * duration, 10 * MIN_TAU_S))
        x0 = [amp, min(max(math.log(tau), lo_tau), hi_tau)]
        lower, upper = [-0.9, lo_tau], [5.0, hi_tau]
        steps = [max(1e-4, 0.02 * abs(amp)), 0.05]
        if refit_dp:
            x0.append(hint['gain'])
            lower.append(-0.5)
            upper.append(0.5)
            steps.append(1e-4)
        x, _, pred = self.least_squares(ctx, changes, x0, lower, upper, steps=steps,
                                        max_nfev=6)
        ch = changes(x)
        if x[1] <= lo_tau + 0.05:
            return None, (f'the fitted warm-up is the fastest allowed '
                          f'({ch["thermal_drift.time_constant"]:.3g} s): a gain error at '
                          f'the start, not a slow drift')
        params = {k: v for k, v in ch.items() if k != 'thermal_drift.enabled'}
        label = f'drive: {drive}' + (', static gain re-fitted' if refit_dp else '')
        fit = self.finish(ctx, ch, params, len(x), variant=label, evidence=evidence,
                          prediction=pred)
        if refit_dp:
            why = self._only_a_gain_error(ctx, fit, dp * (1.0 + gain_only))
            if why:
                return None, why
        return fit, ''

    def _only_a_gain_error(self, ctx: DiagnosisContext, fit: CandidateFit,
                           dp_gain: float) -> str:
        """Why ``fit`` is a static gain error, not a drift ('' when it is a drift): its
        mean held-out fit beats that of ``dynamics.dp = dp_gain`` alone by less than
        ``MIN_FIT_GAIN`` points."""
        from ..engine import MIN_FIT_GAIN
        gain_pred = self.predict(ctx, {'dynamics.dp': dp_gain})
        gain_eval = ctx.evaluate({k: gain_pred.outputs[k] for k in ctx.signals})
        drift = float(np.mean([fit.evaluation.fit_val[k] for k in ctx.signals]))
        gain = float(np.mean([gain_eval.fit_val[k] for k in ctx.signals]))
        if drift - gain >= MIN_FIT_GAIN:
            return ''
        return (f'a static gain error, not a drift: the drift adds {drift - gain:+.2f} points '
                f'of held-out fit to the static gain re-fitted alone ({gain:.2f} %; '
                f'{MIN_FIT_GAIN} needed)')
