"""What the residual left after the diagnosis is: sensor noise, a small structured rest,
or a material mismatch that no candidate explains (no rclpy).

:func:`assess_residual` looks at the held-out residual of the final model (the model
with the accepted blocks) and says which of three it is:

- **noise**: its energy is within the sensor noise's own spread (``EXCESS_SIGMAS``
  standard deviations of the noise energy) of what the estimated sensor noise alone
  gives;
- **below the practical floor**: a structured part exists, but explaining all of it
  would raise the held-out NRMSE fit by less than ``FLOOR_POINTS`` points (what an
  identification of a clean device leaves);
- **material**: otherwise. The verdict is then ``unexplained`` when no candidate was
  named, with where the rest lives (frequency bands, time windows, operating regimes),
  how much of the output it is (the RMS of the rest above the noise over the output's
  held-out RMS, as the NRMSE fit counts) and how much of it is driven by the recorded
  voltage. The input-driven part
  is the larger of the residual's linear coherence with the voltage (Welch, the
  coherence bias of unrelated signals removed) and the cross-validated share that a
  small nonlinear basis of the model's own output and the voltage explains (powers,
  a direction-dependent term, lags: a loop or a saturation the vocabulary lacks is
  driven by the input too); the rest is "another input or a disturbance".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .context import DiagnosisContext
from .localize import concentrated, regimes as regime_rows

#: a structured rest worth naming must be worth this many points of held-out fit: what
#: identification leaves on a clean device is below it (measured on the independent
#: proof's clean devices, identified by ``identify``: 0.24-1.56 points)
FLOOR_POINTS = 2.0
#: the rest must exceed the noise energy by this many of its standard deviations
EXCESS_SIGMAS = 3.0


@dataclass
class ResidualAssessment:
    """The final model's held-out residual (see module docstring).

    ``*_of_output`` are RMS ratios to the output's held-out RMS about its mean (energies
    summed over the compared outputs with the diagnosis weights, then the square root);
    ``input_*_share`` are shares of the structured rest's energy itself.
    """

    kind: str                       #: 'noise', 'below_floor' or 'material'
    excess_sigmas: float            #: rest above the noise energy, in its std devs
    structured_share_of_output: float
    ideal_fit_gain: float           #: points: the rest explained entirely
    input_driven_share: float       #: of the rest: linear coherence or nonlinear basis
    input_coherent_share: float     #: of the rest: linear coherence with the voltage
    input_nonlinear_share: float    #: of the rest: the nonlinear basis, cross-validated
    uncorrelated_share_of_output: float
    floor_points: float = FLOOR_POINTS
    bands: list = field(default_factory=list)
    windows: list = field(default_factory=list)
    regimes: list = field(default_factory=list)

    @property
    def material(self) -> bool:
        return self.kind == 'material'

    def sentence(self, named: list[str]) -> str:
        """One sentence for the report and the command line."""
        if self.kind == 'noise':
            return 'the held-out residual is the sensor noise'
        if self.kind == 'below_floor':
            return (f'a structured rest of {100 * self.structured_share_of_output:.2g} % of the '
                    f'output\'s RMS remains, worth {self.ideal_fit_gain:.2f} points of '
                    f'held-out fit, below the practical floor of {self.floor_points:g} points')
        where = []
        if self.bands:
            where.append(', '.join(f'{b["f_lo"]:.3g}-{b["f_hi"]:.3g} Hz (peak {b["f_peak"]:.3g} '
                                   f'Hz, {100 * b["share"]:.0f} %)' for b in self.bands[:3]))
        if self.windows:
            whole = len(self.windows) == 1 and self.windows[0]['share'] >= 0.999
            where.append('over the whole recording' if whole else
                         'in ' + ', '.join(f'{w["t_start"]:.3g}-{w["t_end"]:.3g} s'
                                           for w in self.windows[:3]))
        if self.regimes:
            where.append('concentrated ' + ', '.join(f'{r["regime"]} {r["bin"]}'
                                                      for r in self.regimes[:2]))
        head = ('no candidate explains a structured residual' if not named else
                f'with {", ".join(named)} added, a structured residual remains')
        text = (f'{head} of {100 * self.structured_share_of_output:.3g} % of the output\'s '
                f'RMS (worth {self.ideal_fit_gain:.1f} points of held-out fit)')
        if where:
            text += ', ' + '; '.join(where)
        unc = 100 * self.uncorrelated_share_of_output
        text += (f'; {100 * self.input_driven_share:.0f} % of it follows the recorded voltage'
                 f', and another input or a disturbance drives {unc:.3g} % of the output')
        return text

    def to_json(self) -> dict:
        def r(x):
            return round(float(x), 4)
        return {'kind': self.kind, 'material': self.material,
                'excess_sigmas': r(self.excess_sigmas),
                'structured_share_of_output': r(self.structured_share_of_output),
                'ideal_fit_gain': r(self.ideal_fit_gain),
                'floor_points': self.floor_points,
                'input_driven_share': r(self.input_driven_share),
                'input_coherent_share': r(self.input_coherent_share),
                'input_nonlinear_share': r(self.input_nonlinear_share),
                'uncorrelated_share_of_output': r(self.uncorrelated_share_of_output),
                'bands': [{k: r(v) for k, v in b.items()} for b in self.bands],
                'windows': [{k: r(v) for k, v in w.items()} for w in self.windows],
                'regimes': [{'regime': g['regime'], 'bin': g['bin'],
                             'energy_share': r(g['energy_share']), 'ratio': r(g['ratio'])}
                            for g in self.regimes]}


def _coherent_share(ctx: DiagnosisContext) -> float:
    """Share of the residual's power above the noise that is linearly coherent with the
    voltage (Welch, weighted and summed over the outputs; the coherence an unrelated
    pair shows with K segments, about 1/K, removed)."""
    n_seg = max(1.0, 2.0 * ctx.n / ctx.nperseg - 1.0)
    bias = min(1.0 / n_seg, 0.5)
    coherent = excess = 0.0
    for k in ctx.signals:
        spec = ctx.spectra(k)
        level = 2.0 * ctx.noise[k] ** 2 / ctx.fs
        w = 1.0 / ctx.scales[k] ** 2
        coh = np.clip((np.nan_to_num(spec['coherence_input']) - bias) / (1.0 - bias), 0, 1)
        coherent += float(np.sum(coh[1:] * spec['residual'][1:])) * w
        excess += float(np.sum(np.maximum(spec['residual'][1:] - level, 0.0))) * w
    return float(min(coherent / excess, 1.0)) if excess > 0 else 0.0


def _nonlinear_basis(ctx: DiagnosisContext) -> dict[str, np.ndarray]:
    """Per output, regressors that a rest driven by the voltage through a nonlinearity
    the vocabulary lacks would follow: powers of the model's output and the voltage, a
    direction-dependent term (a loop), and the model's output at a few lags."""
    u = ctx.u
    span = max(float(np.ptp(u)), 1e-30)
    un = (u - float(np.mean(u))) / span
    direction = ctx.regimes.last_direction.astype(float)
    cols = {}
    for k in ctx.signals:
        p = ctx.prediction.outputs[k]
        pn = (p - float(np.mean(p))) / max(float(np.ptp(p)), 1e-30)
        lags = [max(1, int(round(ctx.fs * s))) for s in (1e-3, 1e-2)]
        lagged = []
        for lag in lags:
            x = np.empty_like(pn)
            x[lag:] = pn[:-lag]
            x[:lag] = pn[0]
            lagged.append(x)
        basis = [pn, pn ** 2, pn ** 3, un, un ** 2, un ** 3, np.abs(un),
                 direction, direction * pn, direction * pn ** 2] + lagged
        cols[k] = np.column_stack(basis) * ctx.scales[k]
    return cols


def assess_residual(ctx: DiagnosisContext, windows: list[dict], bands: list[dict]
                    ) -> ResidualAssessment:
    """Assess the held-out residual of ``ctx`` (the final model; see module docstring);
    ``windows`` and ``bands`` are where its mismatch lies (:mod:`.localize`)."""
    n_val = int(np.count_nonzero(ctx.val))
    excess_w = noise_w = spread_w = 0.0
    gains = []
    for k in ctx.signals:
        w = 1.0 / ctx.scales[k] ** 2
        yv = ctx.y[k][ctx.val]
        s = float(np.sum((yv - yv.mean()) ** 2))
        rv = ctx.residual[k][ctx.val]
        r = float(np.dot(rv, rv))
        nse = n_val * ctx.noise[k] ** 2
        excess_w += (r - nse) * w
        noise_w += nse * w
        spread_w += s * w
        if s > 0:
            gains.append(100.0 * (math.sqrt(r / s) - math.sqrt(min(nse, r) / s)))
    sigma = math.sqrt(2.0 * n_val * len(ctx.signals)) * noise_w / max(
        n_val * len(ctx.signals), 1)
    excess_sigmas = excess_w / sigma if sigma > 0 else math.inf
    share = max(excess_w, 0.0) / spread_w if spread_w > 0 else 0.0     # of the energy
    ideal = float(np.mean(gains)) if gains else 0.0
    coherent = _coherent_share(ctx)
    nonlinear = 0.0
    if excess_w > 0:
        cv = ctx.linear_fit_cv(_nonlinear_basis(ctx))
        # the basis's share of the residual energy, as a share of the rest above noise
        total_w = excess_w + noise_w
        nonlinear = float(min(cv * total_w / excess_w, 1.0))
    driven = max(coherent, nonlinear)
    if excess_sigmas < EXCESS_SIGMAS:
        kind = 'noise'
    elif ideal < FLOOR_POINTS:
        kind = 'below_floor'
    else:
        kind = 'material'
    hot = concentrated(regime_rows(ctx)) if kind == 'material' else []
    return ResidualAssessment(
        kind=kind, excess_sigmas=float(excess_sigmas),
        structured_share_of_output=math.sqrt(share), ideal_fit_gain=ideal,
        input_driven_share=driven, input_coherent_share=coherent,
        input_nonlinear_share=nonlinear,
        uncorrelated_share_of_output=math.sqrt((1 - driven) * share),
        bands=list(bands) if kind == 'material' else [],
        windows=list(windows) if kind == 'material' else [],
        regimes=[g for g in hot if g['regime'] != 'time' or g['ratio'] >= 2.0])


__all__ = ['EXCESS_SIGMAS', 'FLOOR_POINTS', 'ResidualAssessment', 'assess_residual']
