"""``hysteresis``: the rate-independent loop between voltage and deflection."""
from __future__ import annotations

import math

import numpy as np

from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext


def direction_statistic(ctx: DiagnosisContext, k: str) -> dict:
    """How much of the residual depends on the direction of motion at equal voltage.

    The direction is that of the last voltage change (a hold after an up-step sits on the
    rising branch). The residual is regressed on the voltage level (1, U, U^2) and on the
    direction (d, d U); ``share`` is the part of the residual energy the direction terms
    explain beyond the level terms, ``rising``/``falling`` the mean residual on each
    branch (signal unit). Works for sines (both branches at every level) and for steps
    (levels approached from below or above).
    """
    reg = ctx.regimes
    known = reg.last_direction != 0
    idx = np.flatnonzero(known)
    idx = idx[::max(1, idx.size // 60_000)]
    if idx.size < 50:
        return {'share': 0.0, 'with_level': 0.0, 'rising': 0.0, 'falling': 0.0}
    r = ctx.residual[k][idx]
    u = ctx.u[idx]
    d = reg.last_direction[idx].astype(float)
    span = max(float(np.ptp(u)), 1e-12)
    x = (u - u.mean()) / span
    level = np.column_stack([np.ones_like(x), x, x * x])
    both = np.column_stack([level, d, d * x])
    e0 = r - level @ np.linalg.lstsq(level, r, rcond=None)[0]
    e1 = r - both @ np.linalg.lstsq(both, r, rcond=None)[0]
    s0, s1 = float(e0 @ e0), float(e1 @ e1)
    total = float(np.dot(r - r.mean(), r - r.mean()))
    share = (s0 - s1) / total if total > 0 else 0.0
    return {'share': max(0.0, share), 'with_level': max(0.0, 1.0 - s1 / total) if total > 0
            else 0.0,
            'rising': float(r[d > 0].mean()) if np.any(d > 0) else 0.0,
            'falling': float(r[d < 0].mean()) if np.any(d < 0) else 0.0}


def turning_point_statistic(ctx: DiagnosisContext, k: str) -> dict:
    """What the residual does at the voltage's major turning points: a rate-independent
    loop or a linear lag.

    At a turning point ``t0`` the voltage is ``u0 + u''(t - t0)^2 / 2``. A lag (creep, a
    filter, a delay) leaves a residual proportional to the rate, odd and *linear* in
    ``tau = t - t0``; a rate-independent loop leaves one proportional to ``u - u0`` with
    a different slope on the branch before and after the reversal (the loop's corner),
    odd and *quadratic*: ``tau |tau|``. Around each major turning point (a voltage
    extremum with a prominence of a fifth of the range), the residual is regressed on
    ``(1, tau^2)`` (level and a gain error) and both shapes; the share of what the level
    leaves that only ``tau`` explains (``lag_share``) and that only ``tau |tau|`` explains
    (``loop_share``; the two are correlated) is pooled over the turning points.
    ``rate_independent`` when the loop's own share is more than twice the lag's and at
    least 1 %.
    """
    from scipy.signal import find_peaks
    u = ctx.u
    span = max(float(np.ptp(u)), 1e-12)
    peaks = np.concatenate([find_peaks(s * u, prominence=0.2 * span)[0] for s in (1, -1)])
    peaks.sort()
    out = {'turning_points': int(peaks.size), 'lag_share': 0.0, 'loop_share': 0.0,
           'rate_independent': False}
    if peaks.size < 2:
        return out
    half = max(5, int(0.15 * float(np.min(np.diff(peaks)))))
    r_all = ctx.residual[k]
    unique = {'lag': 0.0, 'loop': 0.0}
    base_total = 0.0

    def sse(a, r):
        e = r - a @ np.linalg.lstsq(a, r, rcond=None)[0]
        return float(e @ e)

    for p in peaks:
        lo, hi = p - half, p + half + 1
        if lo < 0 or hi > ctx.n:
            continue
        tau = (np.arange(lo, hi) - p) / half
        r = r_all[lo:hi]
        base = np.column_stack([np.ones_like(tau), tau ** 2])
        lag, loop = tau, tau * np.abs(tau)
        base_total += sse(base, r)
        s_full = sse(np.column_stack([base, lag, loop]), r)
        # what each shape explains that the other does not (the two are correlated)
        unique['lag'] += sse(np.column_stack([base, loop]), r) - s_full
        unique['loop'] += sse(np.column_stack([base, lag]), r) - s_full
    if base_total <= 0:
        return out
    lag, loop = unique['lag'] / base_total, unique['loop'] / base_total
    out.update(lag_share=float(lag), loop_share=float(loop),
               rate_independent=bool(loop > 2.0 * lag and loop >= 0.01))
    return out


class Hysteresis(CandidateEffect):
    """Rate-independent hysteresis ``psi = dp (U - h)``: added as Bouc-Wen
    (``hysteresis.alpha``, ``beta``, ``gamma``), re-fitted in the model's own law.

    Signature: at equal voltage the residual differs between rising and falling voltage,
    whatever the rate (a rate-dependent lag such as creep or a filter also splits the
    branches, but by an amount that scales with the rate). ``h`` is proportional to
    ``alpha`` for fixed ``beta``, ``gamma``, so for a grid of loop shapes ``alpha`` and the
    piezo gain ``dp`` are solved linearly from two simulations each, then all four are
    polished on the simulator. A model that already has hysteresis gets it re-fitted: a
    Bouc-Wen loop's shape on the simulator, a Prandtl-Ishlinskii one's play-operator
    weights by bounded linear least squares (``h`` is linear in them; ``w_i >= 0``).
    """

    name = 'hysteresis'
    blocks = ('hysteresis',)
    summary = 'rate-independent Bouc-Wen hysteresis'
    relative_cost = 2.0
    switch = 'hysteresis.enabled'
    min_evidence = 0.01       # only when re-fitting a hysteresis the model has

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """Bouc-Wen: the hysteretic weight ``alpha`` within 0..3 of the static gain,
        ``beta`` (1/V) positive, ``|gamma| <= beta`` (a loop that closes); play-operator
        weights >= 0; ``dp`` (m/V) positive."""
        return {'hysteresis.alpha': (0.0, 3.0), 'hysteresis.beta': (0.0, math.inf),
                'hysteresis.play_weights': (0.0, math.inf),
                'dynamics.dp': (1e-30, math.inf)}

    def inadmissible(self, ctx: DiagnosisContext, fit: CandidateFit) -> str | None:
        reason = super().inadmissible(ctx, fit)
        if reason:
            return reason
        beta, gamma = fit.parameters.get('hysteresis.beta'), fit.parameters.get(
            'hysteresis.gamma')
        if beta is not None and gamma is not None and abs(gamma) > beta * (1 + 1e-9):
            return (f'hysteresis.gamma = {gamma:.4g} exceeds beta = {beta:.4g} in size '
                    f'(the Bouc-Wen loop would not close)')
        return None

    def _model(self, ctx: DiagnosisContext) -> dict:
        p = ctx.replay.params_with(ctx.accepted)
        return {'on': bool(p['hysteresis.enabled']), 'alpha': float(p['hysteresis.alpha']),
                'beta': float(p['hysteresis.beta']), 'gamma': float(p['hysteresis.gamma']),
                'dp': float(p['dynamics.dp']),
                'law': str(p.get('hysteresis.law', 'bouc_wen')),
                'play_weights': [float(w) for w in p.get('hysteresis.play_weights', [])]}

    def gate(self, ctx: DiagnosisContext) -> float | None:
        return self.min_evidence if self._model(ctx)['on'] else None

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        du = np.diff(ctx.u)
        moves = du[np.abs(du) > 1e-6 * max(float(np.ptp(ctx.u)), 1e-12)]
        reversals = int(np.count_nonzero(np.diff(np.sign(moves)) != 0))
        if reversals < 2:
            return 'the voltage never reverses its direction'
        return None

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        stats = {k: direction_statistic(ctx, k) for k in ctx.signals}
        k = ctx.primary
        s = stats[k]
        unit = 'N' if k == 'force' else 'm'
        text = (f'at equal voltage the {k} residual depends on the direction of the last '
                f'voltage change: mean {s["rising"]:+.3g} {unit} on rising, '
                f'{s["falling"]:+.3g} {unit} on falling branches; direction explains '
                f'{100 * s["share"]:.0f} % of the residual beyond the voltage level')
        turning = turning_point_statistic(ctx, k)
        if turning['turning_points'] >= 2:
            text += (f'; at the {turning["turning_points"]} turning points the residual has '
                     f'a loop\'s corner (tau |tau|: {100 * turning["loop_share"]:.0f} %) '
                     f'{"rather than" if turning["rate_independent"] else "against"} a '
                     f'lag\'s slope (tau: {100 * turning["lag_share"]:.0f} %)')
        # added with a re-fitted dp it also takes up a gain error; re-fitted, only the loop
        key = 'share' if self._model(ctx)['on'] else 'with_level'
        score = float(np.mean([v[key] for v in stats.values()]))
        return Evidence(score=score, text=text, statistics={**stats, 'turning': turning})

    def _refit_play_weights(self, ctx: DiagnosisContext, m: dict,
                            evidence: Evidence) -> CandidateFit:
        """The model's Prandtl-Ishlinskii weights re-fitted: one simulation per weight
        (exact columns: the output is linear in them), bounded least squares, then the
        simulator's score of the result."""
        w = np.asarray(m['play_weights'], float)
        base = ctx.prediction
        step = 0.01
        cols = {k: np.empty((ctx.n, w.size)) for k in ctx.signals}
        for i in range(w.size):
            wi = w.copy()
            wi[i] += step
            pred = ctx.simulate({'hysteresis.play_weights': wi.tolist()})
            for k in ctx.signals:
                cols[k][:, i] = (pred.outputs[k] - base.outputs[k]) / step
        coef, _ = ctx.linear_fit(cols, lower=-w)
        weights = [float(v) for v in np.maximum(w + coef, 0.0)]
        ch = {'hysteresis.enabled': True, 'hysteresis.play_weights': weights}
        return self.finish(ctx, ch, {'hysteresis.play_weights': weights}, w.size,
                           variant='re-fitted', evidence=evidence)

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        m = self._model(ctx)
        if m['on'] and m['law'] == 'prandtl_ishlinskii':
            return self._refit_play_weights(ctx, m, evidence)
        dp = m['dp']
        amp = max(float(np.max(np.abs(ctx.u - np.median(ctx.u)))), 1e-6)
        if m['on']:
            # re-fit the loop's shape only: a gain error is not hysteresis
            x0 = [0.0, m['alpha'], math.log(m['beta'] + 1e-9), m['gamma'] / max(m['beta'],
                                                                                 1e-12)]
        else:
            # grid of loop shapes: beta * amplitude (saturation) and gamma / beta
            base = ctx.prediction
            pred_dp = ctx.simulate({'dynamics.dp': dp * 1.01})
            col_dp = {k: (pred_dp.outputs[k] - base.outputs[k]) / 0.01 for k in ctx.signals}
            best = None
            alpha_unit = 0.05
            for bu in (0.3, 1.0, 3.0):
                beta = bu / amp
                for ratio in (0.5, -0.5):
                    pred = ctx.simulate({'hysteresis.enabled': True,
                                         'hysteresis.law': 'bouc_wen',
                                         'hysteresis.alpha': alpha_unit,
                                         'hysteresis.beta': beta,
                                         'hysteresis.gamma': ratio * beta})
                    cols = {k: np.column_stack([col_dp[k], (pred.outputs[k] - base.outputs[k])
                                                / alpha_unit]) for k in ctx.signals}
                    coef, share = ctx.linear_fit(cols)
                    if best is None or share > best[0]:
                        best = (share, beta, ratio, coef)
            _, beta, ratio, coef = best
            a_rel = float(coef[0])
            alpha = float(coef[1]) / (1.0 + a_rel)
            x0 = [a_rel, max(alpha, 1e-4), math.log(beta), ratio]

        refit_dp = not m['on']

        def changes(x):
            beta = math.exp(x[2])
            ch = {'hysteresis.enabled': True, 'hysteresis.law': 'bouc_wen',
                  'hysteresis.alpha': float(x[1]),
                  'hysteresis.beta': float(beta), 'hysteresis.gamma': float(x[3] * beta)}
            if refit_dp:
                ch['dynamics.dp'] = float(dp * (1.0 + x[0]))
            return ch

        lo = [-0.8, 0.0, math.log(1e-4 / amp), -1.0]
        hi = [2.0, 3.0, math.log(100.0 / amp), 1.0]
        steps = [1e-3, 2e-3, 0.05, 0.05]
        if not refit_dp:
            # dp fixed: optimize (alpha, log beta, gamma/beta) only
            def changes3(x3):
                return changes(np.concatenate(([0.0], x3)))
            x3, _, pred = self.least_squares(ctx, changes3, x0[1:], lo[1:], hi[1:],
                                             steps=steps[1:], max_nfev=6)
            ch = changes3(x3)
        else:
            x, _, pred = self.least_squares(ctx, changes, x0, lo, hi, steps=steps,
                                            max_nfev=6)
            ch = changes(x)
        params = {k: v for k, v in ch.items() if k not in ('hysteresis.enabled',
                                                            'hysteresis.law')}
        return self.finish(ctx, ch, params, 3 + int(refit_dp),
                           variant='re-fitted' if m['on'] else 'added',
                           evidence=evidence, prediction=pred)
