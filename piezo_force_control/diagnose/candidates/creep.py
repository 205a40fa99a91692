"""``creep``: the slow drift of the deflection after each voltage change (Fig. 7)."""
from __future__ import annotations

import itertools
import math

import numpy as np
from scipy import signal as sps

from ...physics.creep import MAX_TERMS, spread_time_constants
from ..candidate import CandidateEffect, CandidateFit, Evidence, bic_delta, static_gains
from ..context import DiagnosisContext
#: a model's creep term is re-fitted when its time constant is at most this many times
#: the recording's duration (its curvature, not only its slope, is in the recording)
REFIT_SPAN = 2.0
#: creep terms together add at most this share of the static gain dp
MAX_CREEP_SHARE = 0.5
#: s, the slowest creep time constant
MAX_CREEP_TAU_S = 1.0e5


def creep_response(u: np.ndarray, tau: float, period: float) -> np.ndarray:
    """The kernel's creep term with unit gain: ``1/(tau s + 1)`` of the held voltage,
    the state at the start of each period (so sample k sees the voltage up to k - 2)."""
    decay = math.exp(-period / tau)
    z = sps.lfilter([0.0, 1.0 - decay], [1.0, -decay], u)
    out = np.empty_like(z)
    out[0] = 0.0
    out[1:] = z[:-1]
    return out


class Creep(CandidateEffect):
    """Linear creep terms ``sum k_i / (tau_i s + 1) U`` added to the piezo deflection.

    Signature: after each voltage step the residual keeps moving in the step's direction
    and settles over the time since the last step; it lives at low frequency and follows
    a low-pass of the voltage. Creep acts on psi, whose path to the outputs is static on
    its time scale, so the low-passed voltage times the static gain is the regressor;
    the static piezo gain ``dp`` is refitted with it when the model had no creep (an
    identification without creep puts part of it into ``dp``). Polished on the simulator.

    Added to a model without creep: one or two terms at free time constants, or terms
    spread two a decade over the recording's time scales with non-negative gains
    (:func:`~piezo_force_control.physics.creep.spread_time_constants`, as ``identify``
    spreads them over a hold; a logarithmic creep's shape), the lowest BIC.
    When the model has creep, two kinds of change compete (lowest BIC): one term more
    at a new time constant (while the model has fewer than :data:`MAX_TERMS`, the
    kernel's maximum), or a re-fit of the model's own terms: their gains at their time
    constants (what an identification over a hold shorter than the test's leaves least
    certain). ``dp`` stays as identified in both (the slow sine's loop fixes it; a
    lower dp with a larger slow term is a gain rising over the recording, the shape of a
    warm-up, not of creep). Only the terms whose time constant is at most
    :data:`REFIT_SPAN` times the recording's duration are re-fitted: a slower one is a
    ramp over the recording, collinear with its neighbour and with an offset drift, and
    its gain is not what the recording can tell (re-fitted together, a 4.6 s and a 100 s
    term on a 4 s recording went to +1.6 and -19.5 um/V); the re-fitted gains stay
    >= 0 (:meth:`_refit_floor`). A model with the kernel's maximum of terms, as
    ``identify`` writes them over a 10 s hold, can still have its creep re-fitted; being
    the model's own block, either is a refinement (``switch``), never missing physics.
    """

    name = 'creep'
    blocks = ('creep',)
    summary = 'linear creep operator (slow drift after voltage steps)'
    relative_cost = 1.2
    switch = 'creep.enabled'
    min_evidence = 0.01

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """Each creep term (m/V) keeps moving the deflection the step's way: gain >= 0
        (their total at most :data:`MAX_CREEP_SHARE` of the static gain,
        :meth:`inadmissible`); time constants (s) from two samples to
        :data:`MAX_CREEP_TAU_S`; ``dp`` (m/V) positive."""
        return {'creep.gains': (0.0, math.inf),
                'creep.time_constants': (2.0 * ctx.T, MAX_CREEP_TAU_S),
                'dynamics.dp': (1e-30, math.inf)}

    def inadmissible(self, ctx: DiagnosisContext, fit: CandidateFit) -> str | None:
        """Also: the creep terms together at most :data:`MAX_CREEP_SHARE` of the static
        gain (the fitted ``dp``, else the model's): real piezo creep adds a few per cent
        per decade of time, never more than the deflection itself."""
        reason = super().inadmissible(ctx, fit)
        if reason:
            return reason
        gains = fit.parameters.get('creep.gains')
        if gains is None:
            return None
        dp = float(fit.parameters.get('dynamics.dp',
                                      ctx.replay.params_with(ctx.accepted)['dynamics.dp']))
        total = float(np.sum(gains))
        if total > MAX_CREEP_SHARE * dp:
            return (f'creep.gains total {total * 1e9:.4g} nm/V is more than '
                    f'{MAX_CREEP_SHARE:g} x the static gain dynamics.dp ({dp * 1e9:.4g} nm/V)')
        return None

    def _model(self, ctx: DiagnosisContext) -> tuple[list[float], list[float], float, bool]:
        p = ctx.replay.params_with(ctx.accepted)
        gains = list(p['creep.gains']) if p['creep.enabled'] else []
        taus = list(p['creep.time_constants']) if p['creep.enabled'] else []
        return gains, taus, float(p['dynamics.dp']), bool(p['creep.enabled'])

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        if np.ptp(ctx.u) <= 0:
            return 'the voltage never changes'
        return None

    def _taus(self, ctx: DiagnosisContext) -> np.ndarray:
        duration = ctx.n * ctx.T
        lo = max(0.02, 200 * ctx.T)
        hi = max(2 * lo, 1.5 * duration)
        return np.geomspace(lo, hi, 8)

    def _spread_taus(self, ctx: DiagnosisContext) -> np.ndarray:
        """s, time constants two a decade over the range of :meth:`_taus` (whose
        ends are at least a factor 2 apart: two terms at least)."""
        taus = self._taus(ctx)
        return np.asarray(spread_time_constants(taus[0], taus[-1]))

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        gains_map = static_gains(ctx)
        gains0, taus0, dp, on = self._model(ctx)
        taus = self._taus(ctx) if len(gains0) < MAX_TERMS else np.zeros(0)
        u_pre = ctx.replay.voltage            # the whole simulated input
        cols_tau = [creep_response(u_pre, tau, ctx.T)[ctx.replay.n_pre:] for tau in taus]
        results = []
        base_cols = []
        if not on:
            base_cols = ['dp']
        subsets = [(i,) for i in range(taus.size)]
        if not on:
            subsets += list(itertools.combinations(range(taus.size), 2))
        n_est = int(np.count_nonzero(ctx.est)) * len(ctx.signals)
        for sub in subsets:
            cols = {}
            for k in ctx.signals:
                g = gains_map[k]
                mat = [cols_tau[i] * g for i in sub]
                if base_cols:
                    mat.insert(0, ctx.prediction.outputs[k] / dp)
                cols[k] = np.column_stack(mat)
            # each term's gain >= 0 (dp free): an admissible creep only
            coef, share = ctx.linear_fit(cols, lower=np.r_[np.full(len(base_cols), -np.inf),
                                                            np.zeros(len(sub))])
            k_par = len(sub) * 2 + len(base_cols)
            crit = bic_delta(max(1.0 - share, 1e-12), 1.0, n_est, k_par)
            results.append((crit, share, sub, coef))
        spread = self._spread_taus(ctx) if not on else np.zeros(0)
        if spread.size:
            cols_spread = [creep_response(u_pre, tau, ctx.T)[ctx.replay.n_pre:]
                           for tau in spread]
            cols = {k: np.column_stack([ctx.prediction.outputs[k] / dp]
                                       + [c * gains_map[k] for c in cols_spread])
                    for k in ctx.signals}
            lower = np.r_[-np.inf, np.zeros(spread.size)]
            coef, share = ctx.linear_fit(cols, lower=lower)
            crit = bic_delta(max(1.0 - share, 1e-12), 1.0, n_est, spread.size + 1)
            results.append((crit, share, 'spread', coef))
        free = self._refittable(ctx, taus0) if on else []
        if free:
            # the model's own terms re-fitted: a gain change per term, dp as identified
            own = [creep_response(u_pre, taus0[i], ctx.T)[ctx.replay.n_pre:] for i in free]
            cols = {k: np.column_stack([c * gains_map[k] for c in own])
                    for k in ctx.signals}
            coef, share = ctx.linear_fit(cols, lower=self._refit_floor(gains0, free))
            crit = bic_delta(max(1.0 - share, 1e-12), 1.0, n_est, len(own))
            results.append((crit, share, 'refit', coef))
        if not results:
            return Evidence(score=0.0, text='no creep change to try', statistics={},
                            hint={'refit': False, 'taus': [], 'gains': [], 'dp_rel': 0.0})
        crit, share, sub, coef = min(results, key=lambda r: r[0])
        if sub == 'refit':
            dk = [float(c) for c in coef]
            text = ', '.join(f'{gains0[i] * 1e9:.3g} -> {(gains0[i] + d) * 1e9:.3g} nm/V '
                             f'at {taus0[i]:.3g} s' for i, d in zip(free, dk))
            text = (f'the model\'s creep terms re-fitted ({text}) explain '
                    f'{100 * share:.0f} % of the residual')
            return Evidence(score=share, text=text,
                            statistics={'time_constants_s': [taus0[i] for i in free],
                                        'gain_changes_m_per_v': dk},
                            hint={'refit': True, 'dk': dk, 'terms': free})
        dp_rel = float(coef[0]) if base_cols else 0.0
        ks = [float(c) for c in coef[len(base_cols):]]
        is_spread = sub == 'spread'
        tau_best = ([float(t) for t in spread] if is_spread else
                    [float(taus[i]) for i in sub])
        # time since the last step: where the residual energy sits
        reg = ctx.regimes
        k = ctx.primary
        r2 = ctx.residual[k] ** 2
        since = reg.time_since_step
        early = np.isfinite(since) & (since < 3 * max(tau_best))
        steps_txt = ''
        if reg.step_index.size and np.count_nonzero(early):
            e_share = float(r2[early].sum() / max(r2.sum(), 1e-300))
            t_share = float(np.count_nonzero(early) / ctx.n)
            steps_txt = (f'{100 * e_share:.0f} % of the residual energy within '
                         f'{3 * max(tau_best):.2g} s after a voltage step '
                         f'({100 * t_share:.0f} % of the time); ')
        spec = ctx.spectra(k)
        f, prr = spec['f'], spec['residual']
        f_low = max(1.0, float(f[min(2, f.size - 1)]))
        low = float(prr[f <= f_low].sum() / max(prr.sum(), 1e-300))
        if is_spread:
            terms = (f'{len(ks)} terms two a decade, {tau_best[0]:.2g}-{tau_best[-1]:.2g} s, '
                     f'{sum(ks) * 1e9:.3g} nm/V in all')
        else:
            terms = ', '.join(f'{kk * 1e9:.3g} nm/V at {tt:.3g} s'
                              for kk, tt in zip(ks, tau_best))
        text = (f'{steps_txt}{100 * low:.0f} % of the residual power below {f_low:.2g} Hz; '
                f'creep terms ({terms}) explain {100 * share:.0f} %')
        return Evidence(score=share, text=text,
                        statistics={'time_constants_s': tau_best, 'gains_m_per_v': ks,
                                    'dp_relative_change': dp_rel, 'low_frequency_share': low},
                        hint={'refit': False, 'spread': is_spread, 'taus': tau_best,
                              'gains': ks, 'dp_rel': dp_rel})

    @staticmethod
    def _refit_floor(gains0: list[float], free: list[int]) -> np.ndarray:
        """m/V, the lowest change of each re-fitted gain: a creep term's gain stays >= 0
        (the deflection keeps moving the step's way). Without it, terms two a decade,
        as ``identify`` writes them, are close to collinear and a re-fit alternates
        their signs (-18, +20, -14, +28 nm/V ...: a warm-up's shape, not creep's)."""
        return -np.array([max(gains0[i], 0.0) for i in free])

    @staticmethod
    def _refittable(ctx: DiagnosisContext, taus0: list[float]) -> list[int]:
        """Indices of the model's creep terms the recording can re-fit: time constant
        at most :data:`REFIT_SPAN` times its duration."""
        duration = ctx.n * ctx.T
        return [i for i, tau in enumerate(taus0) if tau <= REFIT_SPAN * duration]

    def _fit_refit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit:
        """The model's own creep gains re-fitted at their time constants (dp kept)."""
        gains0, taus0, dp, _ = self._model(ctx)
        free = list(evidence.hint['terms'])
        m = len(free)

        def changes(x):
            gains = list(gains0)
            for i, v in zip(free, x):
                gains[i] = float(gains0[i] + v * dp)
            return {'creep.enabled': True, 'creep.gains': gains,
                    'creep.time_constants': list(taus0)}

        x0 = [d / dp for d in evidence.hint['dk']]
        floor = self._refit_floor(gains0, free) / dp
        x, _, pred = self.least_squares(ctx, changes, x0, np.maximum(floor, -1.0), [1.0] * m,
                                        [2e-3] * m, max_nfev=6)
        ch = changes(x)
        params = {'creep.gains': ch['creep.gains']}
        return self.finish(ctx, ch, params, m, variant=f'{m} terms re-fitted',
                           evidence=evidence, prediction=pred)

    def _fit_spread(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit:
        """Terms at the spread time constants added (their gains >= 0) with dp."""
        _, _, dp, _ = self._model(ctx)
        taus = list(evidence.hint['taus'])
        m = len(taus)

        def changes(x):
            return {'creep.enabled': True, 'creep.gains': [float(v) * dp for v in x[:m]],
                    'creep.time_constants': taus, 'dynamics.dp': float(dp * (1.0 + x[m]))}

        x0 = [max(kk, 0.0) / dp for kk in evidence.hint['gains']] + [evidence.hint['dp_rel']]
        x, _, pred = self.least_squares(ctx, changes, x0, [0.0] * m + [-0.8],
                                        [1.0] * m + [0.8], [2e-3] * m + [1e-3], max_nfev=4)
        ch = changes(x)
        params = {'creep.gains': ch['creep.gains'], 'creep.time_constants': taus,
                  'dynamics.dp': ch['dynamics.dp']}
        return self.finish(ctx, ch, params, m + 1, variant=f'{m} terms two a decade',
                           evidence=evidence, prediction=pred)

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        if evidence.hint.get('refit'):
            return self._fit_refit(ctx, evidence)
        if evidence.hint.get('spread'):
            return self._fit_spread(ctx, evidence)
        if not evidence.hint.get('taus'):
            return None
        gains0, taus0, dp, on = self._model(ctx)
        taus = list(evidence.hint['taus'])
        ks = list(evidence.hint['gains'])
        dp_rel = evidence.hint['dp_rel']
        m = len(taus)
        refit_dp = not on
        duration = ctx.n * ctx.T

        def changes(x):
            new_k = [float(v) * dp for v in x[:m]]
            new_tau = [float(math.exp(v)) for v in x[m:2 * m]]
            ch = {'creep.enabled': True, 'creep.gains': gains0 + new_k,
                  'creep.time_constants': taus0 + new_tau}
            if refit_dp:
                ch['dynamics.dp'] = float(dp * (1.0 + x[2 * m]))
            return ch

        x0 = [max(kk, 0.0) / dp for kk in ks] + [math.log(t) for t in taus]
        # a term's gain >= 0 (a negative one is not creep: see :meth:`ranges`)
        lo = [0.0] * m + [math.log(max(10 * ctx.T, 1e-3))] * m
        hi = [1.0] * m + [math.log(10 * duration + 1.0)] * m
        steps = [2e-3] * m + [0.05] * m
        if refit_dp:
            x0.append(dp_rel)
            lo.append(-0.8)
            hi.append(0.8)
            steps.append(1e-3)
        x, _, pred = self.least_squares(ctx, changes, x0, lo, hi, steps, max_nfev=6)
        ch = changes(x)
        params = {'creep.gains': ch['creep.gains'], 'creep.time_constants':
                  ch['creep.time_constants']}
        if refit_dp:
            params['dynamics.dp'] = ch['dynamics.dp']
        return self.finish(ctx, ch, params, 2 * m + int(refit_dp),
                           variant=f'{m} term{"s" if m > 1 else ""}', evidence=evidence,
                           prediction=pred)
