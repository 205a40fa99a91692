"""``thermal_drift``: the piezo gain drifting slowly as the actuator warms up."""
from __future__ import annotations

import math

import numpy as np

from ...physics.thermal_drift import DRIVES
from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext
from .creep import creep_response


#: a warm-up is slow: heat diffuses through the actuator in seconds to minutes
MIN_TAU_S = 1.0
#: the share of what the block explains (drift and gain error together) that needs the
#: drift: a drift, not a gain error (measured: 0.69 and 0.91 on independent devices that
#: heat, 0.10 and 0.18 on the simulator-made suite's slow warm-ups beside a delay;
#: 0.00-0.015 on short multisines whose residual is a minor-loop gain error)
MIN_DRIFT_SHARE = 0.04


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
    block is proposed when less than :data:`MIN_DRIFT_SHARE` of what the block explains
    needs the drift (a constant gain error explains the rest): that is a gain error (a hysteresis loop's small-signal
    slope, a mis-identified dp), not a drift. A fit that wants the fastest warm-up
    allowed (``MIN_TAU_S``) is not a warm-up either: a gain error over the first second is
    a mis-identified static gain or fast creep, and no block is proposed.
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

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        duration = max(ctx.n * ctx.T, 10 * ctx.T)
        taus = np.geomspace(max(0.03 * duration, MIN_TAU_S), max(30 * duration, 10 * MIN_TAU_S),
                            14)
        _, _, on, drive0 = self._base(ctx)
        drives = (drive0,) if on else DRIVES
        with_gain = not on
        best = (0.0, None, 0.0, drives[0], 0.0)
        for drive in drives:
            for tau in taus:
                amp_i, gain_i, share_i = self._surrogate(ctx, drive, float(tau), with_gain)
                if share_i > best[0]:
                    best = (share_i, float(tau), amp_i, drive, gain_i)
        share, tau, amp, drive, gain = best
        if tau is not None:
            # refine the time constant on the surrogate (cheap, accurate for a slow drift)
            from scipy import optimize

            lo, hi = math.log(taus[0]), math.log(taus[-1])
            lt = math.log(tau)
            opt = optimize.minimize_scalar(
                lambda log_tau: -self._surrogate(ctx, drive, math.exp(log_tau),
                                                 with_gain)[2],
                bounds=(max(lo, lt - 0.6), min(hi, lt + 0.6)), method='bounded',
                options={'xatol': 0.02})
            if -opt.fun > share:
                tau = math.exp(float(opt.x))
                amp, gain, share = self._surrogate(ctx, drive, tau, with_gain)
        # how the residual/output ratio changes from the first to the last fifth
        k = ctx.primary
        y = ctx.prediction.outputs[k]
        r = ctx.residual[k]
        fifth = max(ctx.n // 5, 1)
        ratio = []
        for sl in (slice(0, fifth), slice(ctx.n - fifth, ctx.n)):
            den = float(np.dot(y[sl], y[sl]))
            ratio.append(float(np.dot(y[sl], r[sl]) / den) if den > 0 else 0.0)
        how = 'a warm-up gain' if drive == 'time' else 'a gain heated by the drive'
        cols = {k: ctx.prediction.outputs[k][:, None] for k in ctx.signals}
        gain_only = ctx.linear_fit(cols)[1] if with_gain else 0.0
        text = (f'residual is proportional to the output and drifts: '
                f'{k} gain error {100 * ratio[0]:+.2g} % in the first fifth, '
                f'{100 * ratio[1]:+.2g} % in the last; {how} '
                f'(tau {tau if tau else 0:.3g} s) explains {100 * share:.0f} %'
                + (f' (a constant gain error alone {100 * gain_only:.0f} %)' if with_gain
                   else ''))
        return Evidence(score=share, text=text,
                        statistics={'gain_error_start': ratio[0], 'gain_error_end': ratio[1],
                                    'time_constant_s': tau, 'amplitude': amp,
                                    'drive': drive, 'static_gain_change': gain,
                                    'gain_error_share': gain_only},
                        hint={'tau': tau, 'amplitude': amp, 'drive': drive, 'gain': gain,
                              'drift_share': ((share - gain_only) / share
                                              if share > 0 else 0.0)})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        a0, tau0, on, _ = self._base(ctx)
        tau = evidence.hint.get('tau')
        if tau is None:
            return None
        amp = evidence.hint.get('amplitude', 0.0)
        drive = evidence.hint['drive']
        if not on and evidence.hint['drift_share'] < MIN_DRIFT_SHARE:
            self.why_not = (f'a constant gain error, not a drift: the drift adds '
                            f'{100 * evidence.hint["drift_share"]:.0f} % of what the block '
                            f'explains (at least {100 * MIN_DRIFT_SHARE:.0f} % needed)')
            return None
        if on:
            # refine the model's own drift: amplitude adds to the existing scaling
            amp, tau = a0 + amp, tau0
        duration = ctx.n * ctx.T
        fixed = {'thermal_drift.enabled': True, 'thermal_drift.drive': drive}
        if drive == 'voltage' and not on:
            fixed['thermal_drift.reference_voltage'] = self._reference_voltage(ctx)
        dp = float(ctx.replay.params_with(ctx.accepted)['dynamics.dp'])
        refit_dp = not on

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
            x0.append(evidence.hint.get('gain', 0.0))
            lower.append(-0.5)
            upper.append(0.5)
            steps.append(1e-4)
        x, _, pred = self.least_squares(ctx, changes, x0, lower, upper, steps=steps,
                                        max_nfev=6)
        ch = changes(x)
        if x[1] <= lo_tau + 0.05:
            self.why_not = (f'the fitted warm-up is the fastest allowed '
                            f'({ch["thermal_drift.time_constant"]:.3g} s): a gain error at the '
                            f'start, not a slow drift')
            return None
        params = {k: v for k, v in ch.items() if k != 'thermal_drift.enabled'}
        return self.finish(ctx, ch, params, len(x), variant=f'drive: {drive}',
                           evidence=evidence, prediction=pred)
