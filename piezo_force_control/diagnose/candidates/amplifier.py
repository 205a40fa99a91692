"""``amplifier``: the voltage amplifier's bandwidth, slew rate or saturation."""
from __future__ import annotations

import math

import numpy as np

from ..candidate import (CandidateEffect, CandidateFit, Evidence, alpha_of, bic_delta,
                         first_order)
from ..context import DiagnosisContext


def _with_slew(changes: dict, log_rate: float) -> dict:
    """``changes`` with the amplifier's slew rate ``exp(log_rate)`` (V/s)."""
    return dict(changes, **{'amplifier.slew_rate': float(math.exp(log_rate))})


class Amplifier(CandidateEffect):
    """The amplifier between the commanded and the applied voltage
    (``amplifier.bandwidth``, ``slew_rate``, ``voltage_min``/``voltage_max``).

    Three variants, each with its own signature:

    - bandwidth: every output droops and lags alike (first order), since the filter acts
      on the common input (a sensor filter acts on one output only); searched on the
      model output filtered by the kernel's recursion (exact for the linear part);
    - slew rate: residual concentrated in the first milliseconds after large voltage
      steps, growing faster than the step size (a linear filter's grows in proportion);
    - saturation: residual only where the voltage is near its extremes, the recording
      short of the model there.

    Slew and saturation are fitted on the simulator when their signature is present,
    the slew rate also beside the fitted bandwidth (an amplifier that lags limits its
    rate too); the best variant by information criterion is kept.
    """

    name = 'amplifier'
    blocks = ('amplifier',)
    summary = 'amplifier bandwidth, slew rate or saturation'
    relative_cost = 2.0
    switch = 'amplifier.enabled'
    min_evidence = 0.01

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """An amplifier's bandwidth (Hz) and slew rate (V/s) are positive."""
        return {'amplifier.bandwidth': (0.0, math.inf), 'amplifier.slew_rate': (0.0, math.inf)}

    def _model(self, ctx: DiagnosisContext) -> dict:
        p = ctx.replay.params_with(ctx.accepted)
        return {'on': bool(p['amplifier.enabled']), 'bw': float(p['amplifier.bandwidth']),
                'slew': float(p['amplifier.slew_rate']),
                'vmin': float(p['amplifier.voltage_min']),
                'vmax': float(p['amplifier.voltage_max'])}

    # -------------------------------------------------------------- signatures
    def _bandwidth_search(self, ctx: DiagnosisContext) -> tuple[float, float]:
        """Best common first-order bandwidth (Hz) on the model outputs and its share."""
        idx = ctx.est_index

        def cost(fc):
            a = alpha_of(fc, ctx.T)
            out = {k: first_order(ctx.prediction.outputs[k], a,
                                  ctx.prediction.outputs[k][0])[idx] for k in ctx.signals}
            return ctx.sse_at(out)

        grid = np.geomspace(max(1.0, 1e-3 * ctx.fs), 0.45 * ctx.fs, 24)
        costs = np.array([cost(fc) for fc in grid])
        i = int(np.argmin(costs))
        # parabolic refinement in log frequency
        fc = float(grid[i])
        if 0 < i < grid.size - 1:
            x = np.log(grid[i - 1:i + 2])
            c = costs[i - 1:i + 2]
            den = (c[0] - 2 * c[1] + c[2])
            if den > 0:
                step = 0.5 * (c[0] - c[2]) / den * (x[1] - x[0])
                fc_try = float(math.exp(x[1] + step))
                if cost(fc_try) < costs[i]:
                    fc = fc_try
        base = ctx._baseline_at
        share = max(0.0, 1.0 - cost(fc) / base) if base > 0 else 0.0
        return fc, share

    def _edge_statistic(self, ctx: DiagnosisContext) -> dict:
        """Residual energy share within 3 ms after the large steps, and how it scales
        with the step size (log-log slope of energy against size)."""
        reg = ctx.regimes
        k = ctx.primary
        r = ctx.residual[k]
        total = float(np.dot(r, r)) or 1e-300
        sizes = np.abs(reg.step_size)
        if sizes.size == 0:
            return {'share': 0.0, 'time_share': 0.0, 'exponent': 0.0, 'steps': 0,
                    'max_rate': 0.0}
        w = max(2, int(0.003 * ctx.fs))
        energies = []
        mask = np.zeros(ctx.n, bool)
        for i in reg.step_index:
            sl = slice(i, min(i + w, ctx.n))
            mask[sl] = True
            energies.append(float(np.dot(r[sl], r[sl])))
        energies = np.array(energies)
        ok = (sizes > 0) & (energies > 0)
        exponent = 0.0
        if np.count_nonzero(ok) >= 3 and np.ptp(np.log(sizes[ok])) > 0.3:
            exponent = float(np.polyfit(np.log(sizes[ok]), np.log(energies[ok]), 1)[0])
        max_rate = float(np.max(np.abs(np.diff(ctx.u)))) / ctx.T
        return {'share': float(r[mask] @ r[mask] / total), 'time_share': float(mask.mean()),
                'exponent': exponent, 'steps': int(sizes.size), 'max_rate': max_rate}

    def _saturation_surrogate(self, ctx: DiagnosisContext) -> dict:
        """Best clipping levels on a static surrogate: the output changes by its static
        gain from the voltage times the clipped-off voltage (exact for slow signals)."""
        idx = ctx.est_index
        u = ctx.u[idx]
        gains = {}
        contact = ctx.prediction.in_contact[idx]
        for k in ctx.signals:
            y = ctx.prediction.outputs[k][idx]
            g = np.zeros(idx.size)
            for state in (True, False):
                m = contact == state
                if np.count_nonzero(m) > 10:
                    uu = u[m] - u[m].mean()
                    den = float(np.dot(uu, uu))
                    g[m] = float(np.dot(uu, y[m] - y[m].mean()) / den) if den > 0 else 0.0
            gains[k] = g
        u_mid = float(np.median(ctx.u))
        best = {'share': 0.0, 'limits': {}}
        hi_grid = u_mid + (float(np.max(ctx.u)) - u_mid) * np.linspace(0.3, 1.0, 15)
        lo_grid = u_mid + (float(np.min(ctx.u)) - u_mid) * np.linspace(0.3, 1.0, 15)
        for hi in hi_grid:
            for lo in lo_grid[::2]:
                du = np.clip(u, lo, hi) - u
                out = {k: ctx.prediction.outputs[k][idx] + gains[k] * du for k in ctx.signals}
                share = ctx.share_at(out)
                if share > best['share']:
                    best = {'share': share, 'limits': {'amplifier.voltage_max': float(hi),
                                                       'amplifier.voltage_min': float(lo)}}
        return best

    def _extreme_statistic(self, ctx: DiagnosisContext) -> dict:
        """Residual share where the voltage is in its top (bottom) 10 % and its sign."""
        k = ctx.primary
        r = ctx.residual[k]
        total = float(np.dot(r, r)) or 1e-300
        out = {}
        for side, q in (('max', 0.9), ('min', 0.1)):
            level = float(np.quantile(ctx.u, q))
            m = ctx.u >= level if side == 'max' else ctx.u <= level
            share = float(r[m] @ r[m] / total)
            sign = float(np.sign(np.mean(r[m] * np.sign(ctx.prediction.outputs[k][m]
                                                         - np.median(ctx.prediction.outputs[k])))))
            out[side] = {'share': share, 'time_share': float(m.mean()), 'level': level,
                         'short_of_model': sign < 0}
        return out

    #: beyond a proposed voltage limit, the recording's output may follow the voltage at
    #: most this share of the model's slope there (a clipped amplifier's output is flat)
    MAX_SLOPE_BEYOND_LIMIT = 0.5

    def _still_follows(self, ctx: DiagnosisContext, limits: dict) -> str:
        """Why proposed clipping ``limits`` are refuted by the recording ('' if not): where
        the voltage goes beyond a limit (1 % of the samples at least), an output of the
        recording still rises with the voltage by more than
        :data:`MAX_SLOPE_BEYOND_LIMIT` of the model's slope there (on a staircase the
        levels above the limit differ as the model's do: a hysteresis misfit, not a
        saturation)."""
        for key, level in limits.items():
            beyond = ctx.u >= level if key.endswith('max') else ctx.u <= level
            if np.count_nonzero(beyond) < max(20, 0.01 * ctx.n):
                continue
            u = ctx.u[beyond]
            if np.ptp(u) <= 0:
                continue
            for k in ctx.signals:
                model = float(np.polyfit(u, ctx.prediction.outputs[k][beyond], 1)[0])
                rec = float(np.polyfit(u, ctx.y[k][beyond], 1)[0])
                if model != 0 and rec / model > self.MAX_SLOPE_BEYOND_LIMIT:
                    return (f'no saturation: beyond the proposed {key.split(".")[-1]} '
                            f'{level:.4g} V the recorded {k} still follows the voltage '
                            f'({100 * rec / model:.0f} % of the model\'s slope)')
        return ''

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        fc, bw_share = self._bandwidth_search(ctx)
        edge = self._edge_statistic(ctx)
        ext = self._extreme_statistic(ctx)
        sat = self._saturation_surrogate(ctx)
        parts = [f'a common first-order lag at {fc:.3g} Hz on all outputs explains '
                 f'{100 * bw_share:.0f} %']
        if sat['share'] >= 0.02:
            lim = sat['limits']
            parts.append(f'clipping the voltage to [{lim["amplifier.voltage_min"]:.3g}, '
                         f'{lim["amplifier.voltage_max"]:.3g}] V explains '
                         f'{100 * sat["share"]:.0f} % statically')
        if edge['steps'] >= 3:
            parts.append(f'{100 * edge["share"]:.0f} % of the residual within 3 ms after '
                         f'the {edge["steps"]} voltage steps ({100 * edge["time_share"]:.1f} % '
                         f'of the time), edge energy ~ step size^{edge["exponent"]:.2g}')
        for side in ('max', 'min'):
            e = ext[side]
            if e['share'] > 3 * e['time_share'] and e['short_of_model']:
                parts.append(f'{100 * e["share"]:.0f} % of the residual where the voltage '
                             f'is beyond {e["level"]:.3g} V ({100 * e["time_share"]:.0f} % '
                             f'of the time), recording short of the model')
        ext_score = max(max(0.0, ext[side]['share'] - 1.5 * ext[side]['time_share'])
                        for side in ('max', 'min'))
        score = max(bw_share, sat['share'], ext_score,
                    edge['share'] if edge['steps'] else 0.0)
        return Evidence(score=score, text='; '.join(parts),
                        statistics={'bandwidth_hz': fc, 'bandwidth_share': bw_share,
                                    'edges': edge, 'extremes': ext,
                                    'saturation_share': sat['share']},
                        hint={'fc': fc, 'edge': edge, 'ext': ext, 'sat': sat,
                              'bw_share': bw_share})

    # -------------------------------------------------------------- fit
    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        m = self._model(ctx)
        base = {'amplifier.enabled': True, 'amplifier.bandwidth': m['bw'] if m['on'] else 1e9,
                'amplifier.slew_rate': m['slew'] if m['on'] else 1e12}
        n_est = int(np.count_nonzero(ctx.est)) * len(ctx.signals)
        s0 = ctx.baseline.sse_est
        fits = []

        # bandwidth: surrogate optimum, checked on the simulator with a local refinement
        fc = evidence.hint['fc']

        def bw_changes(lf):
            ch = dict(base)
            ch['amplifier.bandwidth'] = float(math.exp(lf))
            return ch

        if evidence.hint['bw_share'] >= 0.01:
            lf, cost, pred = self.scalar_search(ctx, bw_changes, math.log(fc) - 0.15,
                                                math.log(fc) + 0.15, guess=math.log(fc),
                                                xatol=0.01, maxiter=4)
            if pred is not None:
                ch = bw_changes(lf)
                fits.append(('bandwidth', cost, 1, ch, {'amplifier.bandwidth':
                                                        ch['amplifier.bandwidth']}, pred))

        # bandwidth and slew rate together: an amplifier that lags also limits its rate,
        # and a fast multisine (no steps, no edges) reaches that limit on its peaks; the
        # slew rate searched with the fitted bandwidth held, kept when it pays
        edge = evidence.hint['edge']
        rate = float(np.max(np.abs(np.diff(ctx.u)))) / ctx.T
        if fits and rate > 0:
            bw_ch = fits[0][3]

            def pair_changes(x):
                return _with_slew(dict(bw_ch, **{'amplifier.bandwidth': float(
                    math.exp(x[0]))}), x[1])

            ls, cost, pred = self.scalar_search(ctx, lambda v: _with_slew(bw_ch, v),
                                                math.log(rate / 30.0), math.log(rate),
                                                xatol=0.02, maxiter=10)
            if pred is not None:
                # then both together (a rate limit lets the bandwidth be wider)
                x = [math.log(bw_ch['amplifier.bandwidth']), ls]
                ch = pair_changes(x)
                x2, cost2, pred2 = self.least_squares(
                    ctx, pair_changes, x, [x[0] - 1.0, math.log(rate / 30.0)],
                    [x[0] + 1.5, math.log(rate)], [0.01, 0.02], max_nfev=6)
                if pred2 is not None and cost2 < cost:
                    cost, pred, ch = cost2, pred2, pair_changes(x2)
                fits.append(('bandwidth and slew rate', cost, 2, ch,
                             {'amplifier.bandwidth': ch['amplifier.bandwidth'],
                              'amplifier.slew_rate': ch['amplifier.slew_rate']}, pred))

        # slew rate: only when the residual sits at fast edges
        if edge['steps'] and edge['max_rate'] > 0 and edge['share'] >= 0.1:
            rmax = edge['max_rate']
            ls, cost, pred = self.scalar_search(ctx, lambda v: _with_slew(base, v),
                                                math.log(rmax / 300.0), math.log(rmax),
                                                xatol=0.02, maxiter=12)
            if pred is not None:
                ch = _with_slew(base, ls)
                fits.append(('slew rate', cost, 1, ch, {'amplifier.slew_rate':
                                                        ch['amplifier.slew_rate']}, pred))

        # saturation: when the residual sits at the voltage extremes (one or both sides)
        ext = evidence.hint['ext']
        sat_hint = evidence.hint['sat']
        sides = []
        lim = sat_hint['limits']
        for side, key in (('max', 'amplifier.voltage_max'), ('min', 'amplifier.voltage_min')):
            u_ext = float(np.max(ctx.u)) if side == 'max' else float(np.min(ctx.u))
            clipped = (sat_hint['share'] >= 0.02 and key in lim
                       and abs(lim[key] - u_ext) > 1e-9 * max(abs(u_ext), 1.0))
            concentrated = ext[side]['share'] > 1.3 * ext[side]['time_share']
            if clipped or concentrated:
                sides.append((side, key))
        if sides:
            # an amplifier that clips one side usually clips the other: try both (a
            # limit that does not lower the cost is not kept)
            sides = [(side, key) for side, key in (('max', 'amplifier.voltage_max'),
                                                   ('min', 'amplifier.voltage_min'))
                     if (side, key) in sides] + [
                (side, key) for side, key in (('max', 'amplifier.voltage_max'),
                                              ('min', 'amplifier.voltage_min'))
                if (side, key) not in sides]
        sat: dict = {}
        sat_cost, sat_pred = math.inf, None
        u_mid = float(np.median(ctx.u))
        # coordinate search over the two limits: a wide pass, then a narrow one (each
        # limit's best value depends on the other)
        passes = [(side, key, None) for side, key in sides]
        if len(sides) == 2:
            passes += [(side, key, 0.1) for side, key in sides]
        for side, key, narrow in passes:
            u_ext = float(np.max(ctx.u)) if side == 'max' else float(np.min(ctx.u))
            if u_ext == u_mid:
                continue
            lo_v, hi_v = sorted((u_mid + 0.3 * (u_ext - u_mid), u_ext))
            if narrow and key in sat:
                half = narrow * abs(u_ext - u_mid)
                lo_v, hi_v = max(lo_v, sat[key] - half), min(hi_v, sat[key] + half)

            def sat_changes(v, key=key):
                # the limits apply whether or not the block is switched on
                ch = dict(sat)
                ch[key] = float(v)
                return ch

            v, cost, pred = self.scalar_search(ctx, sat_changes, lo_v, hi_v,
                                               xatol=1e-3 * abs(u_ext - u_mid) + 1e-9,
                                               maxiter=12)
            if pred is not None and cost < (sat_cost if sat else s0):
                sat = sat_changes(v)
                sat_cost, sat_pred = cost, pred
        refuted = self._still_follows(ctx, sat) if sat else ''
        if refuted:
            self.why_not = refuted
            sat = {}
        if sat:
            text = ', '.join(f'{"+" if k.endswith("max") else "-"}limit {v:.4g} V'
                             for k, v in sat.items())
            fits.append((f'saturation ({text})', sat_cost, len(sat), dict(sat), dict(sat),
                         sat_pred))

        # keep the best variant by information criterion
        if not fits:
            return None
        best = min(fits, key=lambda f: bic_delta(f[1], s0, n_est, f[2]))
        variant, _, k, ch, params, pred = best
        return self.finish(ctx, ch, params, k, variant=variant, evidence=evidence,
                           prediction=pred)
