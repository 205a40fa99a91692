"""``sensor_dynamics``: a sensor's own low-pass filter, or its offset drifting in time."""
from __future__ import annotations

import math

import numpy as np
from scipy import optimize

from ..candidate import (CandidateEffect, CandidateFit, Evidence, alpha_of, bic_delta,
                         first_order)
from ..context import DiagnosisContext

SENSOR = {'force': 'force_sensor', 'deflection': 'deflection_sensor'}
#: a bandwidth so high that the kernel's filter passes the signal unchanged (alpha = 0)
NO_FILTER_HZ = 1.0e9


class SensorDynamics(CandidateEffect):
    """A measurement channel that filters (``<sensor>.bandwidth``) or drifts
    (``<sensor>.offset_drift``); ``sensor_dynamics.enabled`` switches both on.

    Signature: per signal, not shared by the other output (that would point upstream, to
    the amplifier or a delay): a first-order droop and lag of recording/model, or a
    residual ramp in time that does not depend on the input. The sensor model acts on the
    true output after all the physics, so its surrogate (the kernel's recursion on the
    model's true output) is exact; one simulation confirms.
    """

    name = 'sensor_dynamics'
    blocks = ('sensor_dynamics', 'force_sensor', 'deflection_sensor')
    summary = 'sensor filtering (bandwidth) or offset drift'
    relative_cost = 0.4
    switch = 'sensor_dynamics.enabled'

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """A sensor's first-order bandwidth (Hz) is positive (the kernel's 'no filter'
        is :data:`NO_FILTER_HZ`)."""
        return {f'{s}.bandwidth': (0.0, NO_FILTER_HZ) for s in SENSOR.values()}

    def _true(self, ctx: DiagnosisContext, k: str) -> np.ndarray:
        pred = ctx.prediction
        return pred.force_true if k == 'force' else pred.deflection_true

    def _signal_options(self, ctx: DiagnosisContext, k: str) -> dict:
        """Best filter/drift/both/none for signal ``k`` by BIC on its own residual."""
        y = ctx.y[k]
        x = self._true(ctx, k)
        est = ctx.est
        stride = max(1, ctx.stride() // 1)
        idx = np.flatnonzero(est)[::stride]
        ramp = (np.arange(ctx.n) + 1 + ctx.replay.n_pre) * ctx.T

        def sse(pred, drift: bool):
            d = y[idx] - pred[idx]
            cols = [np.ones(idx.size)]
            if drift:
                cols.append(ramp[idx])
            a = np.column_stack(cols)
            coef, *_ = np.linalg.lstsq(a, d, rcond=None)
            e = d - a @ coef
            return float(np.dot(e, e)), (float(coef[1]) if drift else 0.0)

        def filt(fc):
            return first_order(x, alpha_of(fc, ctx.T), x[0])

        results = {}
        s_none, _ = sse(x, False)
        results['none'] = (s_none, 0, None, 0.0)
        s_drift, d_rate = sse(x, True)
        results['drift'] = (s_drift, 1, None, d_rate)
        # filter: coarse log grid then bounded refinement
        f_lo, f_hi = max(1.0, ctx.fs * 1e-3), 0.45 * ctx.fs
        grid = np.geomspace(f_lo, f_hi, 24)
        costs = [sse(filt(fc), False)[0] for fc in grid]
        i = int(np.argmin(costs))
        lo = math.log(grid[max(i - 1, 0)])
        hi = math.log(grid[min(i + 1, grid.size - 1)])
        if hi > lo:
            opt = optimize.minimize_scalar(lambda lf: sse(filt(math.exp(lf)), False)[0],
                                           bounds=(lo, hi), method='bounded',
                                           options={'xatol': 0.01})
            fc = math.exp(float(opt.x))
        else:
            fc = float(grid[i])
        s_filt, _ = sse(filt(fc), False)
        results['filter'] = (s_filt, 1, fc, 0.0)
        # one variant per sensor: a filter and a drift are two effects, found one by one
        n = idx.size
        best = min(results, key=lambda v: bic_delta(results[v][0], s_none, n, results[v][1]))
        return {'best': best, 'results': results, 'n': n}

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        options = {k: self._signal_options(ctx, k) for k in ctx.signals}
        changes = self._changes(ctx, options)
        outputs = self._surrogate(ctx, options)
        share = ctx.explained(outputs)
        parts = []
        for k, opt in options.items():
            best = opt['best']
            s_none = opt['results']['none'][0]
            s_best = opt['results'][best][0]
            gain = 1.0 - s_best / s_none if s_none > 0 else 0.0
            if best == 'none':
                parts.append(f'{k} shows no sensor lag or drift')
            else:
                fc = opt['results'][best][2]
                rate = opt['results'][best][3]
                what = []
                if fc is not None:
                    what.append(f'first-order lag at {fc:.3g} Hz')
                if rate:
                    unit = 'N' if k == 'force' else 'm'
                    what.append(f'offset drift {rate:.3g} {unit}/s')
                parts.append(f'{k}: {" and ".join(what)} explains {100 * gain:.0f} % of '
                             f'its residual')
        if len(options) > 1:
            fcs = [opt['results'][opt['best']][2] for opt in options.values()]
            if all(fc is not None for fc in fcs):
                ratio = max(fcs) / min(fcs)
                parts.append(f'bandwidths differ by x{ratio:.2g}' if ratio > 1.5 else
                             'both outputs lag alike (points upstream: amplifier/delay)')
        return Evidence(score=share, text='; '.join(parts),
                        statistics={k: {'variant': o['best'],
                                        'bandwidth_hz': o['results'][o['best']][2],
                                        'offset_drift': o['results'][o['best']][3]}
                                    for k, o in options.items()},
                        hint={'options': options, 'changes': changes})

    def _surrogate(self, ctx: DiagnosisContext, options: dict) -> dict:
        outputs = {}
        ramp = (np.arange(ctx.n) + 1 + ctx.replay.n_pre) * ctx.T
        for k, opt in options.items():
            _, _, fc, rate = opt['results'][opt['best']]
            x = self._true(ctx, k)
            y = first_order(x, alpha_of(fc, ctx.T), x[0]) if fc is not None else x.copy()
            outputs[k] = y + rate * ramp
        return outputs

    def _changes(self, ctx: DiagnosisContext, options: dict) -> dict:
        changes = {'sensor_dynamics.enabled': True}
        was_on = bool(ctx.replay.params_with(ctx.accepted)['sensor_dynamics.enabled'])
        for k, sensor in SENSOR.items():
            opt = options.get(k)
            fc, rate = None, 0.0
            if opt is None and was_on:
                continue            # an output not compared keeps its sensor as it was
            if opt is not None:
                _, _, fc, rate = opt['results'][opt['best']]
            changes[f'{sensor}.bandwidth'] = float(fc) if fc is not None else NO_FILTER_HZ
            changes[f'{sensor}.offset_drift'] = float(rate)
        return changes

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        """The chosen filter or drift of each output, simulated; an output whose own
        held-out fit that change makes worse keeps its sensor as it was (a spurious
        3.6 kHz force filter beside a true 661 Hz deflection one: force 98.3 -> 97.4 %)."""
        options = dict(evidence.hint['options'])
        if all(o['best'] == 'none' for o in options.values()):
            return None
        fit = self._fit_options(ctx, options, evidence)
        changed = [k for k, o in options.items() if o['best'] != 'none']
        worse = [k for k in changed
                 if fit.evaluation.fit_val[k] < ctx.baseline.fit_val[k]]
        if worse and len(worse) < len(changed):
            for k in worse:
                options[k] = dict(options[k], best='none')
            fit = self._fit_options(ctx, options, evidence)
        return fit

    def _fit_options(self, ctx: DiagnosisContext, options: dict,
                     evidence: Evidence) -> CandidateFit:
        changes = self._changes(ctx, options)
        n_params = sum(o['results'][o['best']][1] for o in options.values())
        params = {}
        variants = []
        for k, o in options.items():
            if o['best'] == 'none':
                continue
            sensor = SENSOR[k]
            _, _, fc, rate = o['results'][o['best']]
            if fc is not None:
                params[f'{sensor}.bandwidth'] = float(fc)
            if rate:
                params[f'{sensor}.offset_drift'] = float(rate)
            variants.append(f'{k} {o["best"]}')
        return self.finish(ctx, changes, params, n_params, variant=', '.join(variants),
                           evidence=evidence)
