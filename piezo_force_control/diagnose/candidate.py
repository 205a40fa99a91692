"""The small base class of the candidate effects, and the fitting helpers they share.

A candidate effect is one physical effect a model may have left out, mapped onto one
block of the simulator (``delay``, ``second_mode``, ...). Like a pysindy library term it
is interchangeable: the engine only calls

- :meth:`CandidateEffect.applicable` (can this recording show the effect at all?),
- :meth:`CandidateEffect.evidence` (the cheap signature statistic that points to it,
  with a one-line text, a score 0..1 and starting values for the fit),
- :meth:`CandidateEffect.fit` (the block switched on in the simulator and its parameters
  fitted on the estimation part; the result is always scored on a real simulation),
- :meth:`CandidateEffect.predict` and :meth:`CandidateEffect.score` (held-out gain,
  information criterion).

Signatures use fast surrogates (a shifted or filtered model output, linear regressors)
where the physics makes them exact or close; every reported number comes from the
simulator itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping

import numpy as np
from scipy import optimize
from scipy import signal as sps

from .context import DiagnosisContext, Evaluation
from .replay import Prediction


@dataclass
class Evidence:
    """The signature statistic of one candidate.

    ``score`` is the share (0..1) of the current residual energy that the candidate's
    cheap signature explains; ``text`` says in one line what was measured; ``statistics``
    holds the numbers; ``hint`` starting values for :meth:`CandidateEffect.fit`.
    """

    score: float
    text: str
    statistics: dict = field(default_factory=dict)
    hint: dict = field(default_factory=dict)


@dataclass
class CandidateFit:
    """A candidate block fitted on the estimation part and simulated.

    ``changes`` are the parameter changes (flat dotted names) that switch the block on
    with its fitted values; ``parameters`` the values reported (SI); ``n_params`` how many
    were fitted; ``evaluation`` the simulator's score; ``outputs`` its prediction.
    """

    effect: str
    changes: dict[str, Any]
    parameters: dict[str, Any]
    n_params: int
    evaluation: Evaluation
    outputs: dict[str, np.ndarray]
    variant: str = ''
    simulations: int = 0
    evidence: Evidence | None = None


def first_order(x: np.ndarray, alpha: float, y_init: float = 0.0) -> np.ndarray:
    """``y[k] = alpha y[k-1] + (1 - alpha) x[k]`` from ``y[-1] = y_init`` (the kernel's
    sensor and amplifier filter)."""
    return sps.lfilter([1.0 - alpha], [1.0, -alpha], x, zi=[alpha * y_init])[0]


def alpha_of(bandwidth_hz: float, sample_period: float) -> float:
    """Pole ``exp(-2 pi f T)`` of the kernel's first-order filter."""
    return math.exp(-2.0 * math.pi * bandwidth_hz * sample_period)


def bic_delta(sse_new: float, sse_old: float, n: int, k: int) -> float:
    """Change of the Bayesian information criterion ``N ln(SSE/N) + k ln N`` when a
    k-parameter block brings the residual energy from ``sse_old`` to ``sse_new``."""
    if sse_new <= 0 or sse_old <= 0:
        return -math.inf
    return n * math.log(sse_new / sse_old) + k * math.log(max(n, 2))


class CandidateEffect:
    """Base of the candidate effects (see module docstring).

    Subclasses set ``name`` (the vocabulary word), ``blocks`` (simulator blocks touched),
    ``summary`` (one line) and ``relative_cost`` (for scheduling parallel fits), and
    implement :meth:`evidence` and :meth:`fit`.
    """

    name: ClassVar[str] = ''
    blocks: ClassVar[tuple[str, ...]] = ()
    summary: ClassVar[str] = ''
    relative_cost: ClassVar[float] = 1.0
    #: skip the simulator fit when the signature explains less than this share of the
    #: residual (only for candidates whose signature surrogate covers the whole effect)
    min_evidence: ClassVar[float | None] = None
    #: the parameter that switches this block on in a model ('' when the effect is not a
    #: block a model has, e.g. the object in contact: a fit of it is never a re-fit)
    switch: ClassVar[str] = ''
    #: why :meth:`fit` proposed no block (set by a fit that returns None)
    why_not: str = ''

    # ------------------------------------------------------------------ interface
    def refines(self, model: Mapping[str, Any]) -> bool:
        """True if ``model`` (flat parameters, defaults resolved) already has this block
        switched on: a fit of it is then a re-fit of the model's own block (a
        refinement), not physics the model left out."""
        return bool(self.switch) and bool(model.get(self.switch, False))

    def applicable(self, ctx: DiagnosisContext) -> str | None:
        """None if the recording can show the effect, else the reason it cannot."""
        return None

    def ranges(self, ctx: DiagnosisContext) -> dict[str, tuple[float, float]]:
        """The range a real device can have for each parameter this candidate fits
        (flat dotted names, SI units; a list-valued parameter: each element), inclusive.
        A fit outside it is rejected (:meth:`inadmissible`), whatever it gains."""
        return {}

    def inadmissible(self, ctx: DiagnosisContext, fit: CandidateFit) -> str | None:
        """Why ``fit`` is physically inadmissible (a fitted value outside
        :meth:`ranges`), or None."""
        for name, (lo, hi) in self.ranges(ctx).items():
            if name not in fit.parameters:
                continue
            values = np.atleast_1d(np.asarray(fit.parameters[name], dtype=float))
            bad = values[~np.isfinite(values) | (values < lo) | (values > hi)]
            if bad.size:
                return (f'{name} = {bad[0]:.4g} is outside what a real device can have '
                        f'[{lo:.4g}, {hi:.4g}]')
        return None

    def gate(self, ctx: DiagnosisContext) -> float | None:
        """Evidence score under which the simulator fit is skipped (None: always fit)."""
        return self.min_evidence

    def evidence(self, ctx: DiagnosisContext) -> Evidence:
        raise NotImplementedError

    def fit(self, ctx: DiagnosisContext, evidence: Evidence) -> CandidateFit | None:
        raise NotImplementedError

    def predict(self, ctx: DiagnosisContext, changes: Mapping[str, Any]) -> Prediction:
        """The current model with this block's ``changes``, simulated."""
        return ctx.simulate(changes)

    def score(self, ctx: DiagnosisContext, fit: CandidateFit) -> dict[str, float]:
        """Held-out gain and information criterion of ``fit`` against the current model.

        ``gain`` is the relative reduction of the held-out residual energy, ``explained``
        the share of the held-out excess over the noise floor that it removes,
        ``fit_gain`` the mean held-out NRMSE fit change (percentage points),
        ``fit_gain_se`` the standard error the sensor noise gives it,
        ``dbic_est`` and ``dbic_val`` the change of BIC on each part (negative: pays for
        itself).
        """
        base, ev = ctx.baseline, fit.evaluation
        n_est = int(np.count_nonzero(ctx.est)) * len(ctx.signals)
        n_val = int(np.count_nonzero(ctx.val)) * len(ctx.signals)
        gain = (base.sse_val - ev.sse_val) / base.sse_val if base.sse_val > 0 else 0.0
        explained = (base.sse_val - ev.sse_val) / ctx.excess_val()
        fit_gain = float(np.mean([ev.fit_val[k] - base.fit_val[k] for k in ctx.signals]))
        return {'gain': float(gain), 'explained': float(min(max(explained, 0.0), 1.0)),
                'explained_raw': float(explained), 'fit_gain': fit_gain,
                'fit_gain_se': ctx.fit_gain_se(fit.outputs, ev),
                'dbic_est': bic_delta(ev.sse_est, base.sse_est, n_est, fit.n_params),
                'dbic_val': bic_delta(ev.sse_val, base.sse_val, n_val, fit.n_params),
                'min_signal_gain': float(min(ev.fit_val[k] - base.fit_val[k]
                                             for k in ctx.signals))}

    # ------------------------------------------------------------------ helpers
    def finish(self, ctx: DiagnosisContext, changes: Mapping[str, Any],
               parameters: Mapping[str, Any], n_params: int, variant: str = '',
               evidence: Evidence | None = None,
               prediction: Prediction | None = None) -> CandidateFit:
        """Simulate ``changes`` and package the fit."""
        pred = prediction if prediction is not None else self.predict(ctx, changes)
        outputs = {k: pred.outputs[k] for k in ctx.signals}
        if not all(np.all(np.isfinite(v)) for v in outputs.values()):
            raise FloatingPointError(f'{self.name}: the simulation diverges with {changes}')
        return CandidateFit(effect=self.name, changes=dict(changes),
                            parameters=dict(parameters), n_params=int(n_params),
                            evaluation=ctx.evaluate(outputs), outputs=outputs,
                            variant=variant, evidence=evidence)

    def least_squares(self, ctx: DiagnosisContext,
                      make_changes: Callable[[np.ndarray], dict],
                      x0, lower, upper, steps, max_nfev: int = 8
                      ) -> tuple[np.ndarray, float, Prediction]:
        """Bounded nonlinear least squares of the weighted estimation residual over the
        simulator (forward-difference Jacobian with absolute ``steps``).

        Returns the best point seen, its cost and its prediction.
        """
        stride = ctx.stride()
        lower = np.asarray(lower, float)
        upper = np.asarray(upper, float)
        x0 = np.clip(np.asarray(x0, float), lower, upper)
        steps = np.asarray(steps, float)
        cache: dict[bytes, tuple[np.ndarray, Prediction]] = {}
        best = {'cost': math.inf, 'x': x0.copy(), 'pred': None}

        def evaluate(x):
            key = np.asarray(x, float).tobytes()
            if key not in cache:
                pred = self.predict(ctx, make_changes(np.asarray(x, float)))
                res = ctx.est_residual_vector(pred.outputs, stride)
                if not np.all(np.isfinite(res)):
                    # a diverging simulation (unstable parameters): a large, finite cost
                    res = np.full_like(res, 1e3)
                    pred = None
                cache[key] = (res, pred)
                cost = float(np.dot(res, res))
                if cost < best['cost'] and pred is not None:
                    best.update(cost=cost, x=np.array(x, float), pred=pred)
            return cache[key][0]

        def jac(x):
            f0 = evaluate(x)
            cols = []
            for i in range(x.size):
                xi = x.copy()
                h = steps[i] if x[i] + steps[i] <= upper[i] else -steps[i]
                xi[i] += h
                cols.append((evaluate(xi) - f0) / h)
            return np.column_stack(cols)

        try:
            optimize.least_squares(evaluate, x0, jac=jac, bounds=(lower, upper),
                                   method='trf', max_nfev=max_nfev, x_scale='jac',
                                   xtol=1e-4, ftol=1e-5, gtol=1e-8)
        except (ValueError, np.linalg.LinAlgError):
            evaluate(x0)
        if best['pred'] is None:
            evaluate(x0)
        return best['x'], best['cost'], best['pred']

    def scalar_search(self, ctx: DiagnosisContext, make_changes: Callable[[float], dict],
                      lower: float, upper: float, guess: float | None = None,
                      xatol: float = 0.02, maxiter: int = 10) -> tuple[float, float, Prediction]:
        """Bounded one-dimensional search (Brent) of the estimation cost over the
        simulator; returns the best point, its cost and its prediction."""
        stride = ctx.stride()
        best = {'cost': math.inf, 'x': None, 'pred': None}

        def cost(x):
            pred = self.predict(ctx, make_changes(float(x)))
            res = ctx.est_residual_vector(pred.outputs, stride)
            c = float(np.dot(res, res))
            if not math.isfinite(c):
                return 1e300
            if c < best['cost']:
                best.update(cost=c, x=float(x), pred=pred)
            return c

        if guess is not None:
            cost(min(max(guess, lower), upper))
        optimize.minimize_scalar(cost, bounds=(lower, upper), method='bounded',
                                 options={'xatol': xatol, 'maxiter': maxiter})
        return best['x'], best['cost'], best['pred']


def shifted(x: np.ndarray, lag: int) -> np.ndarray:
    """``x`` delayed by ``lag`` samples (advanced if negative), edges held."""
    if lag == 0:
        return x.copy()
    out = np.empty_like(x)
    if lag > 0:
        out[lag:] = x[:-lag]
        out[:lag] = x[0]
    else:
        out[:lag] = x[-lag:]
        out[lag:] = x[-1]
    return out


def static_gains(ctx: DiagnosisContext) -> dict[str, np.ndarray]:
    """Per-sample static gain from the piezo deflection psi (m) to each output, in
    contact and free (least squares of the model's output on psi in each state).

    Slow effects acting on psi (creep, thermal drift, hysteresis) reach the outputs
    through this gain; the fast dynamics do not matter for them.
    """
    pred = ctx.prediction
    contact = pred.in_contact
    out = {}
    for k in ctx.signals:
        y = pred.outputs[k]
        gains = np.zeros(ctx.n)
        for state in (True, False):
            m = contact == state
            if np.count_nonzero(m) < 10:
                continue
            psi = pred.psi[m]
            den = float(np.dot(psi, psi))
            gains[m] = float(np.dot(psi, y[m]) / den) if den > 0 else 0.0
        out[k] = gains
    return out
