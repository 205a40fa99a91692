"""``contact_nonlinearity``: a contact stiffness that depends on the compression."""
from __future__ import annotations

import math

import numpy as np

from ...physics import OBJECT_PRESETS
from ..candidate import CandidateEffect, CandidateFit, Evidence
from ..context import DiagnosisContext


def static_contact(psi: np.ndarray, qg: float, sp: float, ke: float, exponent: float,
                   c_ref: float) -> tuple[np.ndarray, np.ndarray]:
    """Static equilibrium with the power-law contact: compression c (m) and force (N).

    Solves ``c + sp ke c (c/c_ref)^(e-1) = psi + qg`` for c >= 0 (safeguarded Newton,
    vectorized, from the linear solution); no contact (c = 0) where ``psi + qg <= 0``.
    """
    drive = np.maximum(psi + qg, 0.0)
    k = sp * ke
    c = drive / (1.0 + k)
    if exponent == 1.0:
        return c, ke * c
    tiny = 1e-12 * max(float(np.max(drive)), 1e-300)
    for _ in range(30):
        cc = np.maximum(c, tiny)
        ratio = (cc / c_ref) ** (exponent - 1.0)
        g = cc + k * cc * ratio - drive
        dg = 1.0 + k * exponent * ratio
        c_new = np.clip(cc - g / dg, 0.0, drive)
        if np.max(np.abs(c_new - c)) <= 1e-12 * max(float(np.max(drive)), 1e-300):
            c = c_new
            break
        c = c_new
    cc = np.maximum(c, tiny)
    force = np.where(drive > 0, ke * cc * (cc / c_ref) ** (exponent - 1.0), 0.0)
    return np.where(drive > 0, c, 0.0), force


class ContactNonlinearity(CandidateEffect):
    """Power-law contact force ``ke c (c / c_ref)^(e - 1)`` (``contact_nonlinearity.exponent``,
    ``reference_compression``), stiffening (e >= 1, Hertz: 1.5).

    Signature: only in contact, and the in-contact residual bends with the compression
    level (a quadratic term in the output explains what a gain error cannot), so it
    changes the shape of step responses of different sizes, not just their scale. The
    static equilibrium with the power law is a fast surrogate for the search (exponent x
    reference compression grid); polished on the simulator.
    """

    name = 'contact_nonlinearity'
    blocks = ('contact_nonlinearity',)
    summary = 'nonlinear (Hertz-like) contact stiffness'
    relative_cost = 1.5
    switch = 'contact_nonlinearity.enabled'

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """A contact law's exponent lies between a linear spring (1) and 2.5 (Hertz is
        1.5); its reference compression (m) is positive."""
        return {'contact_nonlinearity.exponent': (1.0, 2.5),
                'contact_nonlinearity.reference_compression': (0.0, math.inf)}

    def _object(self, ctx: DiagnosisContext):
        p = ctx.replay.params_with(ctx.accepted)
        preset = p['object.preset']
        if preset == 'none':
            return None
        ke = OBJECT_PRESETS[preset][0] if preset in OBJECT_PRESETS else float(
            p['object.stiffness'])
        return {'ke': ke, 'sp': float(p['dynamics.sp']), 'gap': float(p['object.gap']),
                'on': bool(p['contact_nonlinearity.enabled']),
                'e': float(p['contact_nonlinearity.exponent']),
                'cref': float(p['contact_nonlinearity.reference_compression'])}

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        if self._object(ctx) is None:
            return 'the model has no object (object.preset: none)'
        if np.mean(ctx.prediction.in_contact) < 0.05:
            return 'the model is hardly ever in contact'
        return None

    def _compression(self, ctx: DiagnosisContext) -> np.ndarray:
        o = self._object(ctx)
        q = ctx.recording.get('finger_position')
        q = 0.0 if q is None else q
        return np.where(ctx.prediction.in_contact,
                        ctx.prediction.deflection_true + q - o['gap'], 0.0)

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        o = self._object(ctx)
        contact = ctx.prediction.in_contact
        k = ctx.primary
        y = ctx.prediction.outputs[k]
        cols_lin = {kk: np.where(contact, ctx.prediction.outputs[kk], 0.0)[:, None]
                    for kk in ctx.signals}
        _, share_lin = ctx.linear_fit(cols_lin)
        cols_nl = {}
        for kk in ctx.signals:
            yy = np.where(contact, ctx.prediction.outputs[kk], 0.0)
            scale = max(float(np.max(np.abs(yy))), 1e-300)
            cols_nl[kk] = np.column_stack([yy, yy ** 2 / scale, np.abs(yy) ** 3 / scale ** 2])
        _, share_nl = ctx.linear_fit(cols_nl)
        # surrogate search on the static equilibrium
        c = self._compression(ctx)
        cc = c[contact & (c > 0)]
        idx = ctx.est_index
        psi = ctx.prediction.psi[idx]
        in_c = contact[idx]
        qg = -o['gap']
        c_lin, f_lin = static_contact(psi, qg, o['sp'], o['ke'], 1.0, 1.0)
        best = (0.0, 1.0, float(np.median(cc)) if cc.size else 1e-6)
        if cc.size > 10:
            for e in (1.1, 1.25, 1.5, 1.8, 2.2):
                for q_ in (0.1, 0.3, 0.5, 0.7, 0.9):
                    cref = float(np.quantile(cc, q_))
                    if cref <= 0:
                        continue
                    c_nl, f_nl = static_contact(psi, qg, o['sp'], o['ke'], e, cref)
                    out = {}
                    for kk in ctx.signals:
                        delta = (f_nl - f_lin) if kk == 'force' else (c_nl - c_lin)
                        out[kk] = ctx.prediction.outputs[kk][idx] + np.where(in_c, delta, 0.0)
                    share = ctx.share_at(out)
                    if share > best[0]:
                        best = (share, e, cref)
        share, e, cref = best
        text = (f'in contact the {k} residual bends with the compression: a gain error '
                f'explains {100 * share_lin:.0f} %, adding quadratic/cubic terms '
                f'{100 * share_nl:.0f} %; a power-law contact (exponent {e:.3g}, '
                f'c_ref {cref * 1e6:.3g} um) explains {100 * share:.0f} % statically')
        score = max(0.0, share_nl - share_lin) + share * 0.5
        return Evidence(score=min(score, 1.0), text=text,
                        statistics={'linear_share': share_lin, 'polynomial_share': share_nl,
                                    'exponent': e, 'reference_compression_m': cref},
                        hint={'e': e, 'cref': cref})

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        o = self._object(ctx)
        e0, cref0 = evidence.hint['e'], evidence.hint['cref']
        if o['on']:
            e0, cref0 = o['e'], o['cref']
        if not cref0 or cref0 <= 0:
            return None

        def changes(x):
            return {'contact_nonlinearity.enabled': True,
                    'contact_nonlinearity.exponent': float(x[0]),
                    'contact_nonlinearity.reference_compression': float(cref0 * math.exp(x[1]))}

        x, _, pred = self.least_squares(ctx, changes, [max(e0, 1.0), 0.0], [1.0, -3.0],
                                        [2.5, 3.0], steps=[0.01, 0.03], max_nfev=7)
        if pred is None:
            return None
        ch = changes(x)
        params = {k: v for k, v in ch.items() if k != 'contact_nonlinearity.enabled'}
        return self.finish(ctx, ch, params, 2, evidence=evidence, prediction=pred)
