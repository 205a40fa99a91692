"""``object_dynamics``: the micro-object's stiffness, damping and mass (Eq. 4-6)."""
from __future__ import annotations

import math

import numpy as np

from ...physics import OBJECT_PRESETS
from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext

#: a stiffness/damping/mass this small or large relative to the model is out of reach
LOG_RANGE = 4.0


def contact_statistic(ctx: DiagnosisContext) -> dict:
    """Where the residual lives: in contact or free; and the in-contact gain error."""
    contact = ctx.prediction.in_contact
    c_share = float(np.mean(contact))
    energy_in = energy = 0.0
    for k in ctx.signals:
        r2 = (ctx.residual[k] / ctx.scales[k]) ** 2
        energy += float(r2.sum())
        energy_in += float(r2[contact].sum())
    e_share = energy_in / energy if energy > 0 else 0.0
    k = ctx.primary
    y = ctx.prediction.outputs[k][contact]
    r = ctx.residual[k][contact]
    den = float(np.dot(y - y.mean(), y - y.mean())) if y.size else 0.0
    gain = float(np.dot(y - y.mean(), r - r.mean()) / den) if den > 0 else 0.0
    return {'time_share': c_share, 'energy_share': e_share, 'gain_error': gain}


class ObjectDynamics(CandidateEffect):
    """The object in contact is not the one modelled: ``object.preset: custom`` with
    fitted ``object.stiffness`` (ke), ``object.damping`` (ce), ``object.mass`` (me).

    Signature: the residual lives only while in contact (free motion matches), with a
    static gain error (the object's compliance se = 1/ke adds to sp, Eq. 6) and a
    frequency-dependent part near the contact mode (ce, me). Fitted on the simulator in
    log scale from the static gain error.
    """

    name = 'object_dynamics'
    blocks = ('object',)
    summary = "micro-object's stiffness, damping and mass"
    relative_cost = 2.0

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """An object's stiffness (N/m), damping (N s/m) and mass (kg) are positive."""
        return {'object.stiffness': (0.0, math.inf), 'object.damping': (0.0, math.inf),
                'object.mass': (0.0, math.inf)}

    def _model(self, ctx: DiagnosisContext) -> tuple[float, float, float] | None:
        p = ctx.replay.params_with(ctx.accepted)
        preset = p['object.preset']
        if preset == 'none':
            return None
        if preset in OBJECT_PRESETS:
            return OBJECT_PRESETS[preset]
        return (float(p['object.stiffness']), float(p['object.damping']),
                float(p['object.mass']))

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        if self._model(ctx) is None:
            return 'the model has no object (object.preset: none)'
        if np.mean(ctx.prediction.in_contact) < 0.05:
            return 'the model is hardly ever in contact'
        return None

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        s = contact_statistic(ctx)
        ke, ce, me = self._model(ctx)
        sp = float(ctx.replay.params_with(ctx.accepted)['dynamics.sp'])
        se = 1.0 / ke
        # force gain (se0 + sp) / (se + sp) = 1 + gain_error (in contact, static)
        ratio = 1.0 + s['gain_error'] if ctx.primary == 'force' else 1.0
        se_new = (se + sp) / max(ratio, 0.05) - sp
        ke_guess = 1.0 / se_new if se_new > 0 else ke * 10.0
        # share explained by a free in-contact gain (upper bound for the static part)
        cols = {k: np.where(ctx.prediction.in_contact, ctx.prediction.outputs[k], 0.0)[:, None]
                for k in ctx.signals}
        _, share = ctx.linear_fit(cols)
        score = share * min(1.0, s['energy_share'] / max(s['time_share'], 1e-9))
        text = (f'{100 * s["energy_share"]:.0f} % of the residual energy while in contact '
                f'({100 * s["time_share"]:.0f} % of the time); in contact the {ctx.primary} '
                f'gain is off by {100 * s["gain_error"]:+.2g} % (object compliance); an '
                f'in-contact gain explains {100 * share:.0f} %')
        return Evidence(score=min(score, 1.0), text=text, statistics=s,
                        hint={'ke': ke_guess})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        ke0, ce0, me0 = self._model(ctx)
        me0 = me0 if me0 > 0 else 1e-7
        ce0 = ce0 if ce0 > 0 else 1e-3

        def changes(x):
            return {'object.preset': 'custom',
                    'object.stiffness': float(ke0 * math.exp(x[0])),
                    'object.damping': float(ce0 * math.exp(x[1])),
                    'object.mass': float(me0 * math.exp(x[2]))}

        x0 = [float(np.clip(math.log(evidence.hint['ke'] / ke0), -LOG_RANGE, LOG_RANGE)),
              0.0, 0.0]
        lo, hi = [-LOG_RANGE] * 3, [LOG_RANGE] * 3
        x, _, pred = self.least_squares(ctx, changes, x0, lo, hi, steps=[0.01, 0.03, 0.03],
                                        max_nfev=7)
        ch = changes(x)
        params = {k: v for k, v in ch.items()}
        return self.finish(ctx, ch, params, 3, evidence=evidence, prediction=pred)
