"""The diagnosis: replay, locate, name, model, repeat while an added block pays for itself.

:func:`diagnose` runs the whole procedure on a
:class:`~piezo_force_control.recording.Recording` and a model (flat ``cantilever``
parameters) and returns a :class:`Diagnosis`:

1. replay the recording's voltage through the model (noise-free) and form the residual of
   every output the recording has (a constant sensor offset fitted per output);
2. locate the mismatch: time windows, frequency bands, operating regimes;
3. for every applicable candidate effect of the library: its signature statistic
   (evidence) and a fit of the simulator with that block switched on, on the estimation
   part (in parallel processes);
4. rank them on the held-out part (BIC of the held-out residual), and accept the best if
   it pays for itself: it must remove at least ``min_gain`` of the held-out residual
   energy and lower the information criterion on both parts;
5. with that block in the model, repeat from 3 (so two missing effects are both found),
   re-fitting earlier blocks once the later ones are in; stop when nothing pays.

Practical significance, so that ``none`` means "nothing worth changing in this model": a
block is added only if its held-out NRMSE fit gain is at least ``max(MIN_FIT_GAIN,
FIT_GAIN_SE_FACTOR x its standard error)``, on top of removing ``min_gain`` of the held-out
residual energy and ``MIN_EXPLAINED`` of the mismatch above the noise and lowering the BIC
on both parts. The standard error is what the measurement noise gives the gain (the
estimated sensor noise against the block's change of the held-out prediction,
:meth:`DiagnosisContext.fit_gain_se`); ``MIN_FIT_GAIN`` (0.4 points) stands for the
model's own identified uncertainty: identify's simulator fit reaches 99-99.8 % on its
segments, and a change under half a point of held-out fit is within what identifying the
same device again moves. (Measured: the smallest real missing block of the simulator-made
suite gains 0.51 points, spurious blocks on independently simulated clean devices
0.24-0.40 points, and 0.6-0.9 points for a first-order lag near 3 kHz that their
acquisition chain does show.) (A block-jackknife of the gain was tried: an effect seen only
at a few voltage steps is concentrated in one or two held-out blocks, and its gain's
spread over blocks is then as large as the gain, however certain the effect.) A block the model already has
switched on (hysteresis, creep, ... re-fitted) is a *refinement*: kept in the augmented
model when it is significant, reported apart (``Diagnosis.refinements``), never in the
verdict; the verdict lists only the physics the model left out, or ``none``.

Confidence of a finding: the share of the held-out excess residual (above the noise
floor) it removes, times its separation from the competing candidates, ``p_c / sum p``
with ``p_c = explained_c / max(1 - explained_c, resolution)`` (the resolution: three
standard deviations of the noise floor's own energy, relative to the excess): close to 1
when one block explains the mismatch and the others leave a significant part, about 1/2
each for two that are indistinguishable in this recording.
"""
from __future__ import annotations

import copy
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InputError
from ..recording import Recording
from .candidate import CandidateFit, Evidence
from .candidates import CANDIDATES
from .context import DiagnosisContext
from .localize import mismatch_bands, mismatch_windows, regimes, spectral_match
from .metrics import residual_tests
from .replay import Replay
from .unexplained import ResidualAssessment, assess_residual

#: an added block must remove at least this share of the held-out residual energy
MIN_GAIN = 0.05
#: an added block must improve the held-out NRMSE fit by at least this many points ...
MIN_FIT_GAIN = 0.4
#: ... and by this many standard errors of that gain (the noise's, see module docstring)
FIT_GAIN_SE_FACTOR = 3.0


@dataclass
class CandidateResult:
    """One candidate in one iteration: its evidence, fit and score (or why not)."""

    effect: str
    evidence: Evidence | None = None
    fit: CandidateFit | None = None
    score: dict | None = None
    confidence: float = 0.0
    skipped: str = ''
    seconds: float = 0.0
    simulations: int = 0
    #: the declared range of each fitted parameter (:meth:`CandidateEffect.ranges`)
    ranges: dict = field(default_factory=dict)


@dataclass
class Finding:
    """One named effect (or ``none``), as the JSON lists it."""

    effect: str
    evidence: str
    confidence: float
    parameters: dict
    fit_gain: float
    accepted: bool = False
    variant: str = ''
    #: a re-fit of a block the model already has (not missing physics)
    refinement: bool = False
    #: standard error of ``fit_gain`` (points)
    fit_gain_se: float = 0.0
    #: the range a real device can have, per fitted parameter ([low, high], SI; in the
    #: JSON an unbounded side is null)
    ranges: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {'effect': self.effect, 'evidence': self.evidence,
                'confidence': round(float(self.confidence), 4),
                'parameters': self.parameters, 'fit_gain': round(float(self.fit_gain), 4),
                'fit_gain_se': round(float(self.fit_gain_se), 4),
                'refinement': bool(self.refinement),
                'ranges': {k: [_bound(v[0]), _bound(v[1])] for k, v in self.ranges.items()}}


def _bound(value: float) -> float | None:
    """A range bound for JSON: None for an unbounded side (JSON has no infinity)."""
    return float(value) if math.isfinite(value) else None


@dataclass
class Diagnosis:
    """Everything the diagnosis found (see :func:`diagnose`)."""

    recording: Recording
    replay: Replay
    signals: list[str]
    fit_before: dict[str, float]
    fit_after: dict[str, float]
    windows: list[dict]
    windows_after: list[dict]
    bands: list[dict]
    bands_after: list[dict]
    regimes: list[dict]
    findings: list[Finding]
    verdict: list[str]
    changes: dict[str, Any]
    baseline: DiagnosisContext
    final: DiagnosisContext
    iterations: list[list[CandidateResult]]
    tests_before: dict[str, dict]
    tests_after: dict[str, dict]
    seconds: float = 0.0
    simulations: int = 0
    notes: list[str] = field(default_factory=list)
    #: significant re-fits of blocks the model already has (kept in ``changes``)
    refinements: list[Finding] = field(default_factory=list)
    #: what the final model's held-out residual is (noise, a small rest, or material)
    residual: ResidualAssessment | None = None

    @property
    def sentence(self) -> str:
        """The verdict in one sentence (the report's and the command line's)."""
        named = [v for v in self.verdict if v not in ('none', 'unexplained')]
        rest = self.residual.sentence(named) if self.residual is not None else ''
        if named:
            head = f'missing physics: {", ".join(named)}'
            return head + ('; ' + rest if rest and self.residual.material else '')
        if self.verdict == ['unexplained']:
            return f'unexplained: {rest}'
        refined = (f' (re-fitted: {", ".join(f.effect for f in self.refinements)})'
                   if self.refinements else '')
        return f'none{refined}: {rest}' if rest else f'none{refined}'

    def to_json(self) -> dict:
        """The contract's JSON (these keys, in this order; ``refinements``, ``residual``,
        ``burn_in`` and ``summary`` added last)."""
        return {'fit_before': {k: round(v, 4) for k, v in self.fit_before.items()},
                'fit_after': {k: round(v, 4) for k, v in self.fit_after.items()},
                'mismatch_windows': [{'t_start': round(w['t_start'], 6),
                                      't_end': round(w['t_end'], 6),
                                      'share': round(w['share'], 4)} for w in self.windows],
                'findings': [f.to_json() for f in self.findings],
                'verdict': list(self.verdict),
                'refinements': [f.to_json() for f in self.refinements],
                'residual': self.residual.to_json() if self.residual is not None else None,
                'burn_in': {'seconds': round(self.replay.n_skip / self.replay.sample_rate, 6),
                            'found_from_recording': bool(self.replay.burn_in_found),
                            'reason': self.replay.burn_in_found},
                'summary': self.sentence}

    def augmented_params(self) -> dict[str, Any]:
        """The model's parameters with the accepted blocks (noise as in the model)."""
        return self.replay.model_with(self.changes)


# ---------------------------------------------------------------- parallel fits
_CTX: DiagnosisContext | None = None


def _evaluate_candidate(name: str) -> CandidateResult:
    ctx = _CTX
    cand = CANDIDATES[name]()
    t0 = time.perf_counter()
    sims0 = ctx.simulations
    result = CandidateResult(effect=name)
    try:
        result.ranges = {k: [float(lo), float(hi)] for k, (lo, hi) in cand.ranges(ctx).items()}
        result.evidence = cand.evidence(ctx)
        gate = cand.gate(ctx)
        if gate is not None and result.evidence.score < gate:
            result.skipped = (f'signature absent (explains {100 * result.evidence.score:.1f} '
                              f'% of the residual)')
            result.fit = None
        else:
            result.fit = cand.fit(ctx, result.evidence)
            reason = cand.inadmissible(ctx, result.fit) if result.fit is not None else None
            if reason:
                result.skipped = f'fit rejected: {reason}'
                result.fit = None
            elif result.fit is not None:
                result.score = cand.score(ctx, result.fit)
            else:
                result.skipped = cand.why_not or 'nothing to fit'
    except Exception as exc:     # noqa: BLE001 - one candidate must not end the diagnosis
        # e.g. parameters that leave the plant's valid range, or a diverging simulation:
        # that candidate cannot explain the recording; the reason goes into the report
        text = str(exc).splitlines()[0] if str(exc) else ''
        result.skipped = f'fit failed: {type(exc).__name__}: {text}'[:300]
        result.fit = None
        result.score = None
    result.seconds = time.perf_counter() - t0
    result.simulations = ctx.simulations - sims0
    return result


def _run_candidates(ctx: DiagnosisContext, names: list[str], workers: int,
                    report: Callable[[int, int, str], None]) -> list[CandidateResult]:
    global _CTX
    _CTX = ctx
    order = sorted(names, key=lambda n: -CANDIDATES[n].relative_cost)
    results: dict[str, CandidateResult] = {}
    try:
        if workers <= 1 or len(order) <= 1:
            for i, name in enumerate(order):
                results[name] = _evaluate_candidate(name)
                report(i + 1, len(order), name)
        else:
            context = multiprocessing.get_context('fork')
            with ProcessPoolExecutor(max_workers=min(workers, len(order)),
                                     mp_context=context) as pool:
                futures = {pool.submit(_evaluate_candidate, n): n for n in order}
                for i, fut in enumerate(as_completed(futures)):
                    name = futures[fut]
                    results[name] = fut.result()
                    report(i + 1, len(order), name)
    finally:
        _CTX = None
    ctx.simulations += sum(r.simulations for r in results.values())
    return [results[n] for n in names]


# ---------------------------------------------------------------- ranking
#: an added block must also explain this share of the held-out mismatch above the noise
MIN_EXPLAINED = 0.10


def significant(fit_gain: float, fit_gain_se: float) -> bool:
    """True if a held-out fit gain (points) is worth a change of the model (see the
    module docstring)."""
    return fit_gain >= max(MIN_FIT_GAIN, FIT_GAIN_SE_FACTOR * fit_gain_se)


def _pays(score: dict, min_gain: float) -> bool:
    return (score['gain'] >= min_gain and score['explained'] >= MIN_EXPLAINED
            and score['dbic_est'] < 0 and score['dbic_val'] < 0
            and significant(score['fit_gain'], score.get('fit_gain_se', 0.0)))


def _confidences(ctx: DiagnosisContext, results: list[CandidateResult],
                 min_gain: float) -> None:
    scored = [r for r in results if r.score is not None]
    # the resolution of the held-out residual energy: the noise floor's own spread
    # (3 sigma of a chi-square with N_val degrees of freedom), relative to the excess
    n_val = max(int(np.count_nonzero(ctx.val)) * len(ctx.signals), 1)
    floor = 3.0 * math.sqrt(2.0 / n_val) * ctx.noise_energy[1] / ctx.excess_val()
    floor = min(max(floor, 1e-4), 0.5)
    p = {}
    for r in scored:
        e = r.score['explained']
        if e > 0:
            p[r.effect] = e / max(1.0 - e, floor)
    total = sum(p.values())
    for r in scored:
        if r.effect in p and total > 0:
            strength = min(1.0, max(r.score['gain'], 0.0) / min_gain)
            r.confidence = float(r.score['explained'] * p[r.effect] / total * strength)
        else:
            r.confidence = 0.0


def _pair_search(ctx: DiagnosisContext, results: list[CandidateResult], min_gain: float,
                 workers: int, fixed: dict, recording, replay) -> list | None:
    """Two effects that hide each other: where they partly cancel (a saturation and a
    rising gain at the same peaks), neither alone improves the held-out part, though
    each improves the estimation part. The three candidates with the largest estimation
    gain are tried in pairs (the second fitted with the first in the model); the best
    pair that pays for itself on the held-out part is returned, first effect first."""
    base = ctx.baseline
    n_est = int(np.count_nonzero(ctx.est)) * len(ctx.signals)
    n_val = int(np.count_nonzero(ctx.val)) * len(ctx.signals)
    scored = []
    for r in results:
        if r.score is None or r.fit is None:
            continue
        est_gain = (base.sse_est - r.fit.evaluation.sse_est) / base.sse_est
        if est_gain >= min_gain and r.score['dbic_est'] < 0:
            scored.append((est_gain, r))
    scored.sort(key=lambda x: -x[0])
    top = [r for _, r in scored[:3]]
    best = None
    for i, a in enumerate(top):
        sub = DiagnosisContext(recording, replay, accepted={**ctx.accepted, **a.fit.changes},
                               **fixed)
        others = [b.effect for b in top if b.effect != a.effect]
        for b in _run_candidates(sub, others, workers, lambda *x: None):
            if b.fit is None:
                continue
            ev = b.fit.evaluation
            k = a.fit.n_params + b.fit.n_params
            gain = (base.sse_val - ev.sse_val) / base.sse_val
            dbic_v = n_val * math.log(max(ev.sse_val, 1e-300) / base.sse_val) + k * math.log(n_val)
            dbic_e = n_est * math.log(max(ev.sse_est, 1e-300) / base.sse_est) + k * math.log(n_est)
            explained = (base.sse_val - ev.sse_val) / ctx.excess_val()
            fit_gain = float(np.mean([ev.fit_val[k] - base.fit_val[k] for k in ctx.signals]))
            fit_gain_se = ctx.fit_gain_se(b.fit.outputs, ev)
            if (gain >= 2 * min_gain and dbic_v < 0 and dbic_e < 0 and explained >= 0.2
                    and significant(fit_gain, fit_gain_se)
                    and (best is None or dbic_v < best[0])):
                # the pair's confidence: its share of the mismatch (each re-scored later)
                a.confidence = b.confidence = float(min(max(explained, 0.0), 1.0))
                b.score = dict(b.score or {}, gain=gain, explained=min(explained, 1.0))
                best = (dbic_v, [a, b])
    return None if best is None else best[1]


def _mean_fit(evaluation, signals) -> float:
    """The held-out NRMSE fit (%) of an :class:`Evaluation`, mean over ``signals``."""
    return float(np.mean([evaluation.fit_val[k] for k in signals]))


def _rank_key(r: CandidateResult) -> float:
    return r.score['dbic_val'] if r.score is not None else math.inf


#: a spectral match this much better lets a linear timing candidate take the place of
#: the one the information criterion ranks first
SPECTRAL_MARGIN = 0.05


def _linear_timing(r: CandidateResult) -> bool:
    """A delay or a first-order lag (amplifier bandwidth, sensor filter): linear filters
    of the same residual whose phase below the corner looks alike."""
    if r.fit is None:
        return False
    if r.effect == 'delay':
        return True
    return (r.effect in ('amplifier', 'sensor_dynamics')
            and ('bandwidth' in r.fit.variant or 'filter' in r.fit.variant))


#: effects whose residual is a lag of the input (rate-dependent), that a loop is told from
_RATE_DEPENDENT = ('creep', 'delay', 'amplifier', 'sensor_dynamics', 'thermal_drift')


def _rate_independent_loop(first: CandidateResult, paying: list[CandidateResult]
                           ) -> CandidateResult | None:
    """The hysteresis result, when a rate-dependent block ranks first but the residual
    at the voltage's turning points has a loop's corner rather than a lag's slope
    (:func:`~.candidates.hysteresis.turning_point_statistic`) and the loop removes at
    least half the held-out residual energy the first does: at one rate a lag imitates
    a loop, at the turning points it does not."""
    if first.effect not in _RATE_DEPENDENT:
        return None
    loop = next((r for r in paying if r.effect == 'hysteresis'), None)
    if loop is None or loop.evidence is None:
        return None
    turning = loop.evidence.statistics.get('turning') or {}
    if turning.get('rate_independent') and loop.score['gain'] >= 0.5 * first.score['gain']:
        return loop
    return None


def _best(ctx: DiagnosisContext, paying: list[CandidateResult]) -> CandidateResult:
    """The best of the paying candidates: lowest held-out BIC, except that among a delay
    and first-order lags the one whose predicted residual spectrum matches the
    residual's (:func:`~.localize.spectral_match`) by ``SPECTRAL_MARGIN`` more is
    preferred, if it removes at least half the held-out residual energy the first one
    does (a lag's roll-off and a delay's flat magnitude differ where the residual is
    coherent with the input, even when their held-out gains are close)."""
    first = min(paying, key=_rank_key)
    loop = _rate_independent_loop(first, paying)
    if loop is not None:
        return loop
    if not _linear_timing(first):
        return first
    family = [r for r in paying if _linear_timing(r)]
    if len(family) < 2:
        return first
    for r in family:
        r.score['spectral_match'] = spectral_match(ctx, r.fit.outputs)
    best = max(family, key=lambda r: r.score['spectral_match'])
    if (best is not first and best.score['gain'] >= 0.5 * first.score['gain']
            and best.score['spectral_match'] >= first.score['spectral_match']
            + SPECTRAL_MARGIN):
        return best
    return first


def _evidence_text(r: CandidateResult) -> str:
    parts = []
    if r.evidence is not None and r.evidence.text:
        parts.append(r.evidence.text)
    if r.score is not None:
        variant = f' ({r.fit.variant})' if r.fit is not None and r.fit.variant else ''
        parts.append(f'fitted block{variant} removes {100 * r.score["explained"]:.0f} % of '
                     f'the held-out mismatch ({100 * r.score["gain"]:.0f} % of the residual '
                     f'energy), held-out fit {r.score["fit_gain"]:+.2f} points '
                     f'(standard error {r.score.get("fit_gain_se", 0.0):.2f})')
        if 'spectral_match' in r.score:
            parts.append(f'its predicted residual spectrum matches the residual\'s '
                         f'input-coherent part to {100 * r.score["spectral_match"]:.0f} %')
    elif r.skipped:
        parts.append(r.skipped)
    return '; '.join(parts)


def _held_out_tests(ctx: DiagnosisContext, outputs: Mapping[str, np.ndarray],
                    offsets: Mapping[str, float]) -> dict[str, dict]:
    out = {}
    for k in ctx.signals:
        r = (ctx.y[k] - outputs[k] - offsets[k])[ctx.val]
        out[k] = residual_tests(r, ctx.u[ctx.val])
    return out


def diagnose(recording: Recording, model: Mapping[str, Any], *,
             candidates: list[str] | None = None, max_effects: int = 3,
             min_gain: float = MIN_GAIN, blocks: int = 16, workers: int | None = None,
             preroll_s: float | None = None, skip_s: float | None = None,
             progress: Callable[[float, str], None] | None = None,
             where: str = '') -> Diagnosis:
    """Diagnose why ``model`` does not match ``recording`` (see module docstring).

    Parameters
    ----------
    recording : Recording
        Voltage (V) and measured force (N) and/or deflection (m).
    model : mapping
        Flat ``cantilever`` parameters (a params file's section).
    candidates : list of str, optional
        Vocabulary words to consider (default: the whole library).
    max_effects : int
        At most this many blocks are added.
    min_gain : float
        Share of the held-out residual energy a block must remove to be added.
    blocks : int
        Interleaved estimation/held-out blocks.
    workers : int, optional
        Processes for the candidate fits (default: the CPU count, at most 2).
    preroll_s : float, optional
        Hold the first voltage this long before the recording (default: 0 when it starts
        near 0 V, else 2 s).
    skip_s : float, optional
        Simulate but do not score the first ``skip_s`` seconds (burn-in). Default: the
        burn-in the recording's voltage shows
        (:func:`~piezo_force_control.diagnose.replay.find_burn_in`: at rest, then a jump
        into an excitation that is not a held step), said in the notes; 0 when none.
    progress : callable, optional
        ``progress(fraction, message)``.
    """
    # one BLAS thread: thousands of tiny matrix operations, each 10-1000x slower on a loaded
    # machine with OpenBLAS's thread pool (the parallelism that pays is the candidate fits')
    with threadpool_limits(limits=1, user_api='blas'):
        return _diagnose(recording, model, candidates=candidates, max_effects=max_effects,
                         min_gain=min_gain, blocks=blocks, workers=workers,
                         preroll_s=preroll_s, skip_s=skip_s, progress=progress, where=where)


def _gain_note(ctx: DiagnosisContext) -> str | None:
    """A note when the model's output is far off the recording's scale (a mis-identified
    gain is not a missing effect; the findings are then relative to that model)."""
    k = ctx.primary
    p = ctx.prediction.outputs[k][ctx.est]
    y = ctx.y[k][ctx.est]
    p = p - p.mean()
    den = float(np.dot(p, p))
    if den <= 0:
        return None
    g = float(np.dot(p, y - y.mean()) / den)
    if 0.8 <= g <= 1.25:
        return None
    return (f'the recording\'s {k} is {g:.3g} x the model\'s (least squares): the model\'s '
            f'gain (dynamics.dp, the object) looks mis-identified; the findings are relative '
            f'to the model as given')


def _merge(changes_by_effect: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The parameter changes of several blocks as one (later blocks win)."""
    out: dict[str, Any] = {}
    for changes in changes_by_effect.values():
        out.update(changes)
    return out


class _Search:
    """The search for the blocks that explain the mismatch, phase by phase.

    :meth:`forward` adds one block per iteration (the best that pays; a pair when no
    single one does), :meth:`eliminate` drops a block that stopped paying once later
    ones were in, :meth:`leave_one_out` lets each block's slot be competed for again
    with the others in the model. The state they share is explicit: ``accepted`` (the
    results in order), ``accepted_changes`` (their parameter changes, by effect),
    ``iterations`` (every result of the forward phase) and ``dropped_effects``.
    """

    def __init__(self, recording, replay, fixed: dict, names: list[str], min_gain: float,
                 workers: int, say: Callable[[float, str], None]):
        self.recording = recording
        self.replay = replay
        self.fixed = fixed
        self.names = names
        self.min_gain = min_gain
        self.workers = workers
        self.say = say
        self.accepted: list[CandidateResult] = []
        self.accepted_changes: dict[str, dict] = {}
        self.iterations: list[list[CandidateResult]] = []
        self.dropped_effects: list[str] = []
        self.model_params = replay.params_with({})
        #: (accepted, changes, context) after each step of the forward selection
        self.path: list[tuple[list, dict, DiagnosisContext]] = []

    def is_refinement(self, effect: str) -> bool:
        """True if the model as given already has this effect's block switched on."""
        return CANDIDATES[effect]().refines(self.model_params)

    def missing(self) -> list[CandidateResult]:
        """The accepted blocks that are physics the model left out, in order."""
        return [r for r in self.accepted if not self.is_refinement(r.effect)]

    def refinements(self) -> list[CandidateResult]:
        """The accepted re-fits of blocks the model already has, in order."""
        return [r for r in self.accepted if self.is_refinement(r.effect)]

    def context(self, changes_by_effect: Mapping[str, Mapping[str, Any]]) -> DiagnosisContext:
        """The diagnosis context with these blocks in the model."""
        return DiagnosisContext(self.recording, self.replay,
                                accepted=_merge(changes_by_effect), **self.fixed)

    def _without(self, effect: str) -> dict[str, dict]:
        return {n: c for n, c in self.accepted_changes.items() if n != effect}

    def _accept(self, result: CandidateResult) -> None:
        self.accepted.append(result)
        self.accepted_changes[result.effect] = dict(result.fit.changes)

    # --- forward selection --------------------------------------------------------
    def forward(self, ctx: DiagnosisContext, max_effects: int) -> DiagnosisContext:
        """Up to ``max_effects`` missing blocks (and one refinement more in all), one per
        iteration; returns the last context."""
        n_iter = max_effects + 2
        for it in range(n_iter):
            lo = 0.1 + 0.8 * it / n_iter
            hi = 0.1 + 0.8 * (it + 1) / n_iter
            todo, results = self._applicable(ctx)
            if not todo:
                self.iterations.append(results)
                break

            def report(done, total, name, lo=lo, hi=hi, it=it):
                self.say(lo + (hi - lo) * done / total,
                         f'iteration {it + 1}: {done}/{total} candidates fitted ({name})')

            self.say(lo, f'iteration {it + 1}: fitting {len(todo)} candidate blocks '
                         f'({", ".join(todo)})')
            results.extend(_run_candidates(ctx, todo, self.workers, report))
            _confidences(ctx, results, self.min_gain)
            self.iterations.append(results)
            paying = [r for r in results if r.score is not None and
                      _pays(r.score, self.min_gain)]
            if (len(self.missing()) >= max_effects
                    or len(self.accepted) >= max_effects + 1):
                break
            if not paying:
                if len(self.missing()) + 2 > max_effects:
                    break
                self.say(hi, f'iteration {it + 1}: no single block pays; trying pairs')
                pair = _pair_search(ctx, results, self.min_gain, self.workers, self.fixed,
                                    self.recording, self.replay)
                if pair is None:
                    break
                for r in pair:
                    self._accept(r)
                ctx = self.context(self.accepted_changes)
                self._record_step(ctx)
                continue
            self._accept(_best(ctx, paying))
            if len(self.accepted) > 1:
                self._refit_earlier()
            ctx = self.context(self.accepted_changes)
            self._record_step(ctx)
        return ctx

    def _record_step(self, ctx: DiagnosisContext) -> None:
        """Keep this step of the forward selection (:meth:`kept_if_not_worse`): the
        accepted results as they are now (a later re-fit replaces a result's parameters,
        not this copy's), their changes, the context."""
        snapshot = []
        for r in self.accepted:
            copy_ = copy.copy(r)
            if r.fit is not None:
                copy_.fit = copy.copy(r.fit)
            snapshot.append(copy_)
        self.path.append((snapshot, dict(self.accepted_changes), ctx))

    def _applicable(self, ctx: DiagnosisContext) -> tuple[list[str], list[CandidateResult]]:
        """The candidates not yet accepted that apply to ``ctx``, and a skipped result
        for each one that does not."""
        todo, skipped = [], []
        for name in self.names:
            if name in self.accepted_changes:
                continue
            reason = CANDIDATES[name]().applicable(ctx)
            if reason:
                skipped.append(CandidateResult(effect=name,
                                               skipped=f'not applicable: {reason}'))
                continue
            todo.append(name)
        return todo, skipped

    def _refit_earlier(self) -> None:
        """Re-fit the earlier blocks with the new one in place (once each); a re-fit is
        kept unless its error is ten times the first fit's."""
        for prev in self.accepted[:-1]:
            sub = self.context(self._without(prev.effect))
            redo = _run_candidates(sub, [prev.effect], 1, lambda *a: None)[0]
            if redo.fit is not None and redo.fit.evaluation.sse_est < \
                    prev.fit.evaluation.sse_est * 10:
                self.accepted_changes[prev.effect] = dict(redo.fit.changes)
                prev.fit.parameters = dict(redo.fit.parameters)
                prev.fit.changes = dict(redo.fit.changes)

    # --- backward elimination -----------------------------------------------------
    def eliminate(self, ctx: DiagnosisContext) -> DiagnosisContext:
        """Drop, one at a time, the block whose removal costs least while that is less
        than ``min_gain`` of the held-out residual or less than ``MIN_FIT_GAIN`` points
        of held-out fit (mean over the outputs: a block each accepted step paid for can
        be worth less beside the later ones, and what is not practically significant is
        not a change worth making); returns the context after."""
        while len(self.accepted) > 1:
            full_sse = ctx.baseline.sse_val
            full_fit = _mean_fit(ctx.baseline, ctx.signals)
            worst = None
            for r in self.accepted:
                others = _merge(self._without(r.effect))
                ev = ctx.evaluate(self.replay.run(others).outputs)
                without = ev.sse_val
                worth = (without - full_sse) / without if without > 0 else 0.0
                points = full_fit - _mean_fit(ev, ctx.signals)
                if worst is None or (worth, points) < worst[:2]:
                    worst = (worth, points, r)
            if worst[0] >= self.min_gain and worst[1] >= MIN_FIT_GAIN:
                break
            r = worst[2]
            self.accepted.remove(r)
            del self.accepted_changes[r.effect]
            self.dropped_effects.append(r.effect)
            ctx = self.context(self.accepted_changes)
        return ctx

    # --- leave one out ------------------------------------------------------------
    def leave_one_out(self) -> DiagnosisContext:
        """Each block's evidence, fit and confidence from a last competition for its
        slot, with the other blocks in the model (their parameters re-fitted there):
        the incumbent keeps its slot while it still pays, else the best that does."""
        for i, r in enumerate(list(self.accepted)):
            sub = self.context(self._without(r.effect))
            names_sub = [n for n in self.names
                         if n == r.effect or n not in self.accepted_changes]
            names_sub = [n for n in names_sub if not CANDIDATES[n]().applicable(sub)]
            self.say(0.9, f'leave-one-out check of {r.effect} ({len(names_sub)} candidates)')
            res = _run_candidates(sub, names_sub, self.workers, lambda *a: None)
            _confidences(sub, res, self.min_gain)
            paying = [c for c in res if c.score is not None and _pays(c.score, self.min_gain)]
            if not paying:
                continue
            mine = [c for c in paying if c.effect == r.effect]
            best = mine[0] if mine else min(paying, key=_rank_key)
            del self.accepted_changes[r.effect]
            self.accepted_changes[best.effect] = dict(best.fit.changes)
            self.accepted[i] = best
        return self.context(self.accepted_changes)

    def kept_if_not_worse(self, ctx: DiagnosisContext) -> DiagnosisContext:
        """The pruned model, unless a model the forward selection passed through fits the
        held-out part better by a practically significant amount (``MIN_FIT_GAIN``
        points, mean over the outputs); then the best of those is kept. Each elimination
        costs less than ``min_gain`` of the residual, but leave-one-out swaps and several
        eliminations can add up (the independent suite's contact_nonlinearity_s0: pruned
        92.6 % force fit, forward selection 94.0 %), and a block accepted late, with the
        earlier ones re-fitted beside it, can leave the whole worse than an earlier step
        (contact_nonlinearity_s1: object_dynamics alone 77.1 % mean held-out fit, the
        four blocks after it 66.3 %, pruned to a re-fit alone 70.0 %)."""
        if not self.path:
            return ctx

        def mean_fit(c):
            return _mean_fit(c.baseline, c.signals)

        accepted, changes, best = max(self.path, key=lambda step: mean_fit(step[2]))
        if mean_fit(best) - mean_fit(ctx) <= MIN_FIT_GAIN:
            return ctx
        self.say(0.91, f'pruning cost {mean_fit(best) - mean_fit(ctx):.2f} points of held-out '
                       f'fit: the forward selection\'s best step ({", ".join(changes)}) is '
                       f'kept')
        self.dropped_effects = [e for e in self.dropped_effects if e not in changes]
        self.accepted, self.accepted_changes = list(accepted), dict(changes)
        return best

    def prune(self, ctx: DiagnosisContext) -> DiagnosisContext:
        """Elimination, then up to twice leave-one-out and elimination again while it
        drops blocks."""
        ctx = self.eliminate(ctx)
        for _ in range(2):
            if len(self.accepted) < 2:
                break
            ctx = self.leave_one_out()
            n_before = len(self.accepted)
            ctx = self.eliminate(ctx)
            if len(self.accepted) == n_before:
                break
        return ctx


def _diagnose(recording, model, *, candidates, max_effects, min_gain, blocks, workers,
              preroll_s, skip_s, progress, where) -> Diagnosis:
    t0 = time.perf_counter()
    say = progress or (lambda fraction, message: None)
    names = list(candidates or CANDIDATES)
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        raise InputError(f'candidates: unknown effect {unknown[0]!r} '
                         f'(known: {", ".join(CANDIDATES)})')
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    say(0.0, f'replaying {recording.duration:.3g} s ({len(recording)} samples) through '
             f'the model')
    replay = Replay(model, recording, preroll_s=preroll_s, where=where, skip_s=skip_s)
    recording = replay.scored(recording)
    base_ctx = DiagnosisContext(recording, replay, blocks=blocks)
    fixed = {'signals': base_ctx.signals, 'scales': base_ctx.scales, 'noise': base_ctx.noise,
             'blocks': blocks}
    say(0.05, f'comparing {", ".join(base_ctx.signals)}; locating the mismatch')
    windows = mismatch_windows(base_ctx)
    bands = mismatch_bands(base_ctx)
    regime_rows = regimes(base_ctx)

    search = _Search(recording, replay, fixed, names, min_gain, workers, say)
    ctx = search.forward(base_ctx, max_effects)
    ctx = search.kept_if_not_worse(search.prune(ctx))
    accepted, iterations = search.accepted, search.iterations

    say(0.92, 'scoring the augmented model on the held-out part')
    final = ctx if accepted else base_ctx
    before_tests = _held_out_tests(base_ctx, base_ctx.prediction.outputs,
                                   base_ctx.baseline.offsets)
    after_tests = _held_out_tests(final, final.prediction.outputs, final.baseline.offsets)
    windows_after = mismatch_windows(final) if accepted else windows
    bands_after = mismatch_bands(final) if accepted else bands
    residual = assess_residual(final, windows_after, bands_after)
    ordered, refinements = _findings(search, base_ctx, final, before_tests, min_gain,
                                     residual)
    verdict = ([r.effect for r in search.missing()]
               or (['unexplained'] if residual.material else ['none']))
    sims = base_ctx.simulations + sum(c.simulations for it_ in iterations for c in it_)
    notes = _notes(recording, replay, base_ctx, search.dropped_effects, min_gain)
    say(1.0, f'done: verdict {", ".join(verdict)}')
    return Diagnosis(recording=recording, replay=replay, signals=list(base_ctx.signals),
                     fit_before=dict(base_ctx.baseline.fit_val),
                     fit_after=dict(final.baseline.fit_val), windows=windows,
                     windows_after=windows_after, bands=bands, bands_after=bands_after,
                     regimes=regime_rows, findings=ordered, verdict=verdict,
                     changes=_merge(search.accepted_changes), baseline=base_ctx,
                     final=final, iterations=iterations, tests_before=before_tests,
                     tests_after=after_tests, seconds=time.perf_counter() - t0,
                     simulations=sims, notes=notes, refinements=refinements,
                     residual=residual)


def _findings(search: _Search, base_ctx: DiagnosisContext, final: DiagnosisContext,
              before_tests: dict, min_gain: float, residual: ResidualAssessment
              ) -> tuple[list[Finding], list[Finding]]:
    """The findings in order, and the refinements.

    Findings: the accepted missing blocks first, then the refinements (re-fits of blocks
    the model has), then the others of the first iteration and 'none' by confidence;
    without a missing block, 'none' first, or 'unexplained' when a material structured
    residual remains (:mod:`.unexplained`)."""
    missing = search.missing()

    def accepted_finding(r: CandidateResult) -> Finding:
        return Finding(effect=r.effect, evidence=_evidence_text(r),
                       confidence=min(max(r.confidence, 0.0), 1.0),
                       parameters=dict(r.fit.parameters), fit_gain=r.score['fit_gain'],
                       accepted=True, variant=r.fit.variant,
                       refinement=search.is_refinement(r.effect),
                       fit_gain_se=r.score.get('fit_gain_se', 0.0), ranges=dict(r.ranges))

    findings = [accepted_finding(r) for r in missing]
    refinements = [accepted_finding(r) for r in search.refinements()]
    first = search.iterations[0] if search.iterations else []
    others = [r for r in first if r.effect not in search.accepted_changes]
    others.sort(key=lambda r: (-r.confidence, _rank_key(r)))
    best_gain = max([r.score['gain'] for r in first if r.score is not None] or [0.0])
    refined = (f'; re-fitted blocks the model has: '
               f'{", ".join(f.effect for f in refinements)}' if refinements else '')
    if missing:
        remaining = max(final.baseline.sse_val - final.noise_energy[1], 0.0)
        conf_none = float(min(0.5 * remaining / base_ctx.excess_val(), 0.5))
        none_text = (f'with {", ".join(r.effect for r in missing)} added, '
                     f'{100 * remaining / base_ctx.excess_val():.0f} % of the held-out '
                     f'mismatch remains' + refined)
    else:
        conf_none = float(min(max(1.0 - best_gain / (2.0 * min_gain), 0.05), 1.0))
        if refinements:
            conf_none = max(conf_none, 0.5)
        excess_share = base_ctx.excess_val() / max(base_ctx.baseline.sse_val, 1e-300)
        t = before_tests[base_ctx.primary]
        none_text = (f'no missing block improves the held-out fit by {MIN_FIT_GAIN:g} '
                     f'points and {FIT_GAIN_SE_FACTOR:g} standard errors while removing '
                     f'{100 * min_gain:.0f} % of the held-out residual (best candidate '
                     f'{100 * best_gain:.1f} %); residual '
                     f'{100 * max(excess_share, 0):.1f} % above the sensor noise floor, '
                     f'whiteness max |acf| {t["whiteness"]["max_abs"]:.3g} '
                     f'(bound {t["bound"]:.3g})' + refined)
    if not missing and residual.material:
        none_text = f'{residual.sentence([])}; {none_text}'
        conf_none = float(min(max(residual.excess_sigmas / 10.0, 0.5), 1.0))
    none_finding = Finding(effect='unexplained' if not missing and residual.material
                           else 'none', evidence=none_text, confidence=conf_none,
                           parameters={}, fit_gain=0.0, accepted=not missing)
    rest = [Finding(effect=r.effect, evidence=_evidence_text(r), confidence=r.confidence,
                    parameters=dict(r.fit.parameters) if r.fit else {},
                    fit_gain=r.score['fit_gain'] if r.score else 0.0,
                    variant=r.fit.variant if r.fit else '',
                    refinement=search.is_refinement(r.effect),
                    fit_gain_se=r.score.get('fit_gain_se', 0.0) if r.score else 0.0,
                    ranges=dict(r.ranges))
            for r in others]
    if missing:
        return (findings + refinements
                + sorted(rest + [none_finding], key=lambda f: -f.confidence)), refinements
    return [none_finding] + refinements + rest, refinements


def _notes(recording, replay, base_ctx: DiagnosisContext, dropped_effects: list[str],
           min_gain: float) -> list[str]:
    """The recording's and the replay's notes, the gain note, the outputs not compared
    and the blocks added then dropped."""
    notes = list(recording.notes) + list(replay.notes)
    gain_note = _gain_note(base_ctx)
    if gain_note:
        notes.append(gain_note)
    for k in recording.outputs:
        if k not in base_ctx.signals:
            notes.append(f'{k} not compared: neither the model nor the recording moves it '
                         f'above the noise')
    for name in dropped_effects:
        notes.append(f'{name} was added, then dropped: with the other blocks in it no longer '
                     f'removed {100 * min_gain:.0f} % of the held-out residual')
    return notes


__all__ = ['CandidateResult', 'Diagnosis', 'FIT_GAIN_SE_FACTOR', 'Finding', 'MIN_EXPLAINED',
           'MIN_FIT_GAIN', 'MIN_GAIN', 'diagnose', 'significant']
