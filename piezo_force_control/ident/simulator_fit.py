"""The simulator's own hysteresis and creep parameters, fitted by simulating it.

The recorded voltage drives :class:`~piezo_force_control.physics.CantileverPlant` (free
cantilever, no sensor noise) and ``scipy.optimize.least_squares`` adjusts

- the piezo gain ``dynamics.dp`` (m/V) and the hysteresis, from the slow-sine segment,
  in both of the simulator's laws: Bouc-Wen (``hysteresis.alpha``, ``hysteresis.beta``
  1/V, ``hysteresis.gamma`` 1/V, ``|gamma| <= beta``) and Prandtl-Ishlinskii
  (``hysteresis.play_weights`` of :data:`PI_OPERATORS` play operators, thresholds spread
  evenly over the sine's half range); the law with the lower information criterion is
  kept (``details['hysteresis_laws']`` has both). A device's minor loops tell the laws
  apart (a Bouc-Wen loop drifts, play operators close and nest), and the model that
  follows the calibration loop's shape better follows them better too;
- ``delay.time`` (s): an input delay (interpolated, so continuous in the fit), as real rigs
  and measurement chains have;
- creep ``creep.gains`` (m/V) and ``creep.time_constants`` (s): when a step is held for
  10 s or more, up to eight terms spread over the decades from 10 ms to ten times the
  hold, two a decade, time constants fixed and their gains fitted (a piezo's creep is close
  to logarithmic in time);
  one fitted term for a 1 to 10 s hold; none (creep off, its effect folded into the
  hysteresis parameters) without such a hold,

so that the simulated deflection matches the measured one (one free sensor offset per
fitted segment: each experiment has its own zero, and a constant is not what the slow
blocks are fitted for). Hysteresis and creep are slow (rate-independent, seconds), so the
plant runs at ``fit_rate`` (at least 200 Hz, more for short recordings) on the
block-averaged voltage with a quasi-static D(s); the D(s) transient after each voltage
jump is left out (``transient``: five decay times of the identified D(s), at least
:data:`MIN_TRANSIENT`). Stretches start up to ``warmup`` s before their segment so that
the hysteresis
and creep state carry the recorded history. A weight test is simulated too, its tip load
through the identified ``dynamics.sp``, and its fit reported beside the fitted segments
(not fitted: sp is the weight test's own estimate; the relaxation after the step back to
0 V that it holds checks the creep law). Each segment's fit is measured on
:data:`FIT_MEAN_SPAN` means: the slow blocks' time scale, so that the sensor's white
noise, which they cannot and should not follow, does not set the figure (the grid's own
figures are in ``details['fit_percent_grid']``).
Uncertainties (1 sigma) from the Jacobian, inflated for correlated residuals; the Bouc-Wen
parameters are strongly correlated, so read them with ``correlation`` in the details.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np
from scipy.optimize import least_squares

from ..metrics import nrmse_fit
from ..physics import CantileverPlant
from ..recording import Recording
from ..physics.creep import spread_time_constants
from ..physics.dynamics import CALIBRATED_DP, PAPER_ALPHA_E, PAPER_ALPHA_O
from .elastic_gain import correlation_inflation
from .result import Estimate
from .segments import Segment

DEFAULT_ALPHA = 0.24378013     # the simulator's calibrated default (config/cantilever.yaml)
#: s, the least left out of the fit after each voltage or load jump (the D(s) ringing)
MIN_TRANSIENT = 0.02


@dataclass
class SimulatorFit:
    """Fitted simulator parameters (flat dotted names) and how well they fit."""

    params: dict[str, Any]
    estimates: dict[str, Estimate]
    fit_percent: dict[str, float]
    creep_terms: int
    ok: bool
    reason: str = ''
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {'ok': self.ok, 'reason': self.reason, 'params': self.params,
                'fit_percent': self.fit_percent, 'creep_terms': self.creep_terms,
                'estimates': {k: v.as_dict() for k, v in self.estimates.items()},
                **self.details}


@dataclass
class _Stretch:
    start: int                 # grid index where the simulation starts
    stop: int
    regions: list[tuple[int, int, str]]   # (start, stop, name) cost regions (grid idx)


def _linear_lag(u: np.ndarray, y: np.ndarray, period: float, max_delay: float) -> float:
    """Lag (s, >= 0) maximizing the covariance of y(t) and u(t - lag): a start value for
    the delay (a hysteresis loop alone also gives a small lag)."""
    ok = np.isfinite(u) & np.isfinite(y)
    if np.count_nonzero(ok) < 16:
        return 0.0
    uu = np.where(ok, u - np.mean(u[ok]), 0.0)
    yy = np.where(ok, y - np.mean(y[ok]), 0.0)
    n = uu.size
    L = int(min(max_delay / period, n // 2))
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.fft.rfft(yy, nfft) * np.conj(np.fft.rfft(uu, nfft)), nfft)[:L + 1]
    return float(np.argmax(xc) * period)


def _block_mean(x: np.ndarray, start: int, q: int, m: int) -> np.ndarray:
    seg = x[start:start + q * m]
    return np.nanmean(seg.reshape(m, q), axis=1) if q > 1 else seg.copy()


@dataclass
class _Blocks:
    """One stretch on the fit grid: the voltage of block j, the measured deflection over
    block j-1, which blocks count in the cost, and the region kind of each block."""

    voltage: np.ndarray
    measured: np.ndarray
    mask: np.ndarray            #: the blocks counted in the cost
    names: np.ndarray
    region: np.ndarray          #: index of the region of each block (-1: none)
    load: np.ndarray            #: tip load over block j, N (0 without a weight test)
    shown: np.ndarray           #: the blocks only evaluated (the weight test)

    weight: np.ndarray | None = None   #: per counted block, see :func:`_weigh_regions`

    def offsets_removed(self, r: np.ndarray) -> np.ndarray:
        """``r`` (on the counted blocks) with each region's mean removed: every
        experiment has its own sensor zero."""
        ids = self.region[self.mask]
        out = r.copy()
        for i in np.unique(ids):
            sel = ids == i
            out[sel] -= out[sel].mean()
        return out


def _weigh_regions(blocks: list[_Blocks], scale: float) -> None:
    """Each fitted segment weighs the same in the cost relative to its own variation
    (its NRMSE, not its length: a 10 s hold's creep counts as much as a sine's 20 s
    loop), scaled so that the weights average one measured ``scale`` (m)."""
    sizes, spreads = [], []
    for b in blocks:
        ids = b.region[b.mask]
        for i in np.unique(ids):
            y = b.measured[b.mask][ids == i]
            sizes.append(y.size)
            spreads.append(float(np.std(y)) or scale)
    total = float(sum(sizes))
    k = 0
    for b in blocks:
        ids = b.region[b.mask]
        w = np.ones(ids.size)
        for i in np.unique(ids):
            w[ids == i] = scale / spreads[k] * math.sqrt(total / (len(sizes) * sizes[k]))
            k += 1
        b.weight = w


@dataclass
class _Plan:
    """What the fit runs on: the grid (``q`` recording samples per block of ``Tf`` s),
    the creep terms and the holds they are fitted on, the stretches simulated and their
    block data."""

    q: int
    Tf: float
    long_steps: list[Segment]
    hold_max: float            #: s, the longest hold among ``long_steps``
    n_creep: int
    creep_taus: list[float] | None   #: s, fixed time constants (None: fitted)
    skip: int                  #: recording samples left out after a voltage jump
    stretches: list[_Stretch]
    blocks: list[_Blocks]


@dataclass
class _Start:
    """The fitted vector: names, start value, bounds (log scales for positive values)."""

    names: list[str]
    x0: np.ndarray
    lo: list[float]
    hi: list[float]
    max_delay: float           #: s, the delay's upper bound
    d_lin: float               #: s, the lag of the linear cross-covariance

    def without(self, i: int) -> '_Start':
        """This start without the fitted value ``i`` (a value held instead)."""
        keep = [j for j in range(len(self.names)) if j != i]
        return _Start([self.names[j] for j in keep], self.x0[keep],
                      [self.lo[j] for j in keep], [self.hi[j] for j in keep],
                      self.max_delay, self.d_lin)


#: the play operators of a Prandtl-Ishlinskii fit, their thresholds spread evenly over
#: (0, half the sine's range): a loop's shape to about 1/16 of its range
PI_OPERATORS = 8


def fit_simulator(rec: Recording, sine: Segment | None, steps: list[Segment],
                  base_params: Mapping[str, Any] | None = None,
                  alpha_o: float | None = None, alpha_e: float | None = None,
                  fit_rate: float = 200.0, warmup: float = 30.0,
                  max_nfev: int = 60, step_delay: float | None = None,
                  weights: list[Segment] | None = None,
                  tip_load: np.ndarray | None = None,
                  transient: float = MIN_TRANSIENT) -> SimulatorFit:
    """Fit the hysteresis (both laws, see the module) and creep blocks to the sine and
    step segments of ``rec``.

    The steps: :func:`_plan` (grid, creep terms, stretches and their blocks),
    :func:`_start_values` (from the sine loop and the longest hold),
    :func:`_fixed_params` (the rest of the plant), :func:`_solve` (least squares from
    one or two starts; Bouc-Wen, then :func:`_play_operator_variant`, the law of lower
    BIC kept, :func:`_law_summary`), :func:`_uncertainty`, :func:`_fit_percent` and
    :func:`_estimates`.

    Parameters
    ----------
    base_params : mapping, optional
        Other plant parameters (flat), e.g. the identified ``dynamics.sp``; kept as given.
    alpha_o, alpha_e : float, optional
        The quadrilateral slopes (m/V), for the start values.
    step_delay : float, optional
        The input delay (s) the D(s) fit measured at the recording's rate; the fitted
        delay is enabled only when it agrees (see :func:`_delay`).
    weights : list of Segment, optional
        Weight tests, simulated with ``tip_load`` (N, one value per recording sample)
        through ``base_params['dynamics.sp']`` and reported as the ``weight`` fit.
    transient : float
        s left out after each voltage or load jump: the D(s) ringing, which the
        quasi-static fit cannot follow (a lightly damped cantilever rings for more than
        20 ms: the paper's decays with 2a/b = 7 ms).

    The fit has failed (``ok`` false, ``reason`` says why in one line) when a segment
    fits below :data:`MIN_SEGMENT_FIT` % or dp or a creep gain ends at a bound: the
    parameters are then not a description of the device and must not be written.
    """
    base = dict(base_params or {})
    if sine is None:
        return SimulatorFit({}, {}, {}, 0, False, 'no slow-sine segment: the hysteresis '
                            'parameters need one (the simulator keeps its defaults)')
    with_weight = bool(weights) and tip_load is not None and 'dynamics.sp' in base
    plan = _plan(rec, sine, steps, fit_rate, warmup, weights[:1] if with_weight else [],
                 tip_load if with_weight else None, transient)
    if not plan.blocks or sum(int(b.mask.sum()) for b in plan.blocks) < 20:
        return SimulatorFit({}, {}, {}, 0, False, 'segments too short for the simulator fit')
    u_all, y_all = rec.voltage, rec.deflection
    us, ys = u_all[sine.start:sine.stop], y_all[sine.start:sine.stop]
    slope = _sine_slope(us, ys)
    if not slope > 0:
        return SimulatorFit({}, {}, {}, 0, False, 'the sine loop has a negative or zero gain: '
                            'the simulator needs dp > 0 (re-import with the deflection sign '
                            'flipped)')
    start = _start_values(rec, sine, plan, slope, alpha_o, alpha_e)
    fixed, limits = _fixed_params(base, u_all, plan.Tf)
    amp = max(float(sine.info.get('amplitude_v') or 0.0),
              0.5 * float(np.nanmax(us) - np.nanmin(us)), 1e-6)
    scale = float(np.nanstd(ys)) or 1.0
    _weigh_regions(plan.blocks, scale)
    # the held step's D(s) fit measures the delay at the recording's rate: when it finds
    # none (under one plant sample), the slow fit holds it at 0 rather than let a delay
    # take up a misfit of the slow blocks that would then be written without it
    plant_period = 1.0 / float(base.get('sample_rate', 10000.0))
    fit_delay = step_delay is None or step_delay >= plant_period
    model = _SimulatorModel(fixed, amp, plan.n_creep, plan.Tf, plan.blocks, scale,
                            plan.creep_taus, fit_delay=fit_delay)
    if not fit_delay:
        start = start.without(model.i_delay)
    sol = _solve(model, start, max_nfev)
    pi_model, pi_start = _play_operator_variant(model, start, sol, us)
    pi_sol = _solve(pi_model, pi_start, max_nfev)
    laws = {m.law: _law_summary(m, st, so) for m, st, so in
            ((model, start, sol), (pi_model, pi_start, pi_sol))}
    if laws[pi_model.law]['bic'] < laws[model.law]['bic']:
        model, start, sol = pi_model, pi_start, pi_sol
    s2, r1, sd, corr = _uncertainty(sol, model.scale)
    simulated = model.simulate(sol.x)
    fit_percent = _fit_percent(model.blocks, simulated, max(1, round(FIT_MEAN_SPAN / plan.Tf)))
    fit_grid = _fit_percent(model.blocks, simulated, 1)
    out_params, est, creep_reason = _estimates(model, sol.x, sd)
    out_params.update(limits)
    delay_reason = _delay(out_params, est, model, sol.x, sd, base, step_delay)
    failure = _failure(fit_percent, sol.x, start)
    ok = not failure
    reason = '; '.join(r for r in (failure, creep_reason, delay_reason) if r)
    details = {'fit_rate_hz': 1.0 / plan.Tf, 'fit_mean_span_s': FIT_MEAN_SPAN,
               'fit_percent_grid': fit_grid, 'hysteresis_law': model.law,
               'hysteresis_laws': laws,
               'nfev': int(sol.nfev), 'cost': float(sol.cost),
               'residual_rms_m': math.sqrt(s2), 'residual_lag1_corr': r1,
               'parameters': start.names,
               'correlation': np.nan_to_num(corr).round(3).tolist(),
               'stretches_s': [[st.start * rec.period, st.stop * rec.period]
                               for st in plan.stretches]}
    return SimulatorFit(out_params, est, fit_percent, plan.n_creep, ok, reason, details)


def _plan(rec: Recording, sine: Segment, steps: list[Segment], fit_rate: float,
          warmup: float, weights: list[Segment] = (),
          tip_load: np.ndarray | None = None, transient: float = MIN_TRANSIENT) -> _Plan:
    """The fit grid (at least ``fit_rate``, more for short recordings: about 20000
    fitted samples at most), the creep terms from the longest holds (see
    :func:`_creep_time_constants`; one for 1-10 s), the stretches (each region with
    ``warmup`` s of history before it, overlapping ones merged; the ``weights`` regions
    evaluated only) and their block data."""
    span_s = (max(sine.stop, max((s.stop for s in steps), default=0)) - sine.start) * rec.period
    rate = min(1.0 / rec.period, max(fit_rate, 20000.0 / max(span_s, 1e-9)))
    q = max(1, int(round(1.0 / (rate * rec.period))))
    Tf = q * rec.period
    long_steps = [s for s in steps if s.info.get('step_index') is not None
                  and s.info.get('hold_samples', 0) * rec.period >= 1.0]
    long_steps = sorted(long_steps, key=lambda s: -s.info['hold_samples'])[:2]
    hold_max = max((s.info['hold_samples'] * rec.period for s in long_steps), default=0.0)
    creep_taus = _creep_time_constants(hold_max, Tf)
    n_creep = len(creep_taus) if creep_taus else (1 if hold_max >= 1.0 else 0)
    skip = int(math.ceil(transient / rec.period))
    regions = [(sine.start, sine.stop, 'sine')]
    for s in long_steps:
        regions.append((s.info['step_index'] + skip, s.stop, 'step'))
    for w in weights:
        regions.append((w.start + skip, w.stop, 'weight'))
    regions.sort()
    stretches = _stretches(regions, int(warmup / rec.period))
    load = np.zeros(len(rec)) if tip_load is None else np.nan_to_num(tip_load)
    blocks = [b for st in stretches
              if (b := _blocks(st, rec.voltage, rec.deflection, load, q,
                               Tf, transient)) is not None]
    return _Plan(q, Tf, long_steps, hold_max, n_creep, creep_taus, skip, stretches, blocks)


def _creep_time_constants(hold_max: float, Tf: float) -> list[float] | None:
    """Fixed creep time constants, two a decade
    (:func:`~piezo_force_control.physics.creep.spread_time_constants`) from 10 ms (at least 4 fit
    periods) to ten times the hold, for a hold of 10 s or more (None below: one fitted
    term). A piezo's creep is close to logarithmic in time (a constant rise per decade);
    terms spread over the decades follow it, where sparser ones leave a ripple around
    the creep curve that the other blocks (the delay, the hysteresis) then absorb."""
    if hold_max < 10.0:
        return None
    return spread_time_constants(max(0.01, 4 * Tf), 10 * hold_max)


def _stretches(regions: list[tuple[int, int, str]], warmup_samples: int) -> list[_Stretch]:
    """The simulated stretches: each region from ``warmup_samples`` before it; a region
    whose stretch starts inside the previous one extends it."""
    stretches: list[_Stretch] = []
    for a, b, name in regions:
        start = max(0, a - warmup_samples)
        if stretches and start <= stretches[-1].stop:
            stretches[-1].stop = max(stretches[-1].stop, b)
            stretches[-1].regions.append((a, b, name))
        else:
            stretches.append(_Stretch(start, b, [(a, b, name)]))
    return stretches


def _blocks(st: _Stretch, u_all: np.ndarray, y_all: np.ndarray, load_all: np.ndarray,
            q: int, Tf: float, transient: float = MIN_TRANSIENT) -> _Blocks | None:
    """The block-averaged data of a stretch (None below 10 blocks); the blocks of its
    regions count (a weight test's are shown only), except the ``transient`` s after
    each voltage or load jump (the D(s) ringing)."""
    m = (st.stop - st.start) // q
    if m < 10:
        return None
    v = _block_mean(u_all, st.start, q, m)
    v = np.where(np.isfinite(v), v, 0.0)
    load = _block_mean(load_all, st.start, q, m)
    yb = _block_mean(y_all, st.start, q, m)
    ymeas = np.full(m, np.nan)
    ymeas[1:] = yb[:-1]
    mask = np.zeros(m, dtype=bool)
    names = np.full(m, '', dtype=object)
    region = np.full(m, -1)
    for i, (a, b, name) in enumerate(st.regions):
        j0 = int(math.ceil((a - st.start) / q)) + 1
        j1 = (b - st.start) // q
        mask[j0:j1] = True
        names[j0:j1] = name
        region[j0:j1] = i
    jumps = np.flatnonzero(np.abs(np.diff(v)) > 0.05 * (np.ptp(v) or 1.0)) + 1
    if np.ptp(load) > 0:
        jumps = np.union1d(jumps, np.flatnonzero(np.abs(np.diff(load))
                                                 > 0.05 * np.ptp(load)) + 1)
    for jj in jumps:
        mask[jj:jj + int(math.ceil(transient / Tf)) + 1] = False
    mask &= np.isfinite(ymeas)
    shown = mask & (names == 'weight')
    return _Blocks(v, ymeas, mask & ~shown, names, region, load, shown)


def _sine_slope(us: np.ndarray, ys: np.ndarray) -> float:
    """m/V, the straight-line gain of the sine loop (0 with too few finite samples)."""
    fin = np.isfinite(us) & np.isfinite(ys)
    return float(np.polyfit(us[fin], ys[fin], 1)[0]) if np.count_nonzero(fin) > 2 else 0.0


def _start_values(rec: Recording, sine: Segment, plan: _Plan, slope: float,
                  alpha_o: float | None, alpha_e: float | None) -> _Start:
    """Start values and bounds: dp and alpha from the quadrilateral slopes (else the
    sine's gain), the creep gains and time constants from the drift during the longest
    hold, the delay's bound from the sine's period (and a second start at the linear
    lag, see :func:`_solve`)."""
    y_all = rec.deflection
    n_creep, hold_max, Tf = plan.n_creep, plan.hold_max, plan.Tf
    ao = alpha_o if alpha_o and alpha_o > 0 else slope
    ae = alpha_e if alpha_e and alpha_e > 0 else 0.1 * ao
    dp0 = ao * CALIBRATED_DP / PAPER_ALPHA_O
    alpha0 = float(np.clip(DEFAULT_ALPHA * (ae / ao) / (PAPER_ALPHA_E / PAPER_ALPHA_O),
                           0.01, 2.0))
    betaA0 = 1.0
    k0, tau0 = [], []
    if n_creep:
        s = plan.long_steps[0]
        skip = plan.skip
        i_s = s.info['step_index']
        jump = float(s.info['jump_v']) or 1.0
        early = float(np.nanmean(y_all[i_s + skip:i_s + 2 * skip]))
        late = float(np.nanmean(y_all[max(i_s + skip, s.stop - skip):s.stop]))
        ktot = max(abs((late - early) / jump), 1e-3 * dp0)
        k0 = [ktot / n_creep] * n_creep
        tau0 = [] if plan.creep_taus else [hold_max / 8]
    period_sine = float(sine.info.get('period_samples') or (sine.stop - sine.start)) * rec.period
    max_delay = min(0.5, 0.2 * period_sine)
    d_lin = _linear_lag(rec.voltage[sine.start:sine.stop],
                        y_all[sine.start:sine.stop], rec.period, max_delay)
    names = ['log_dp', 'alpha', 'log_betaA', 'gamma_ratio', 'delay_s'] + \
        [f'k{i}' for i in range(n_creep)] + [f'log_tau{i}' for i in range(len(tau0))]
    x0 = [math.log(dp0), alpha0, math.log(betaA0), 0.5, 0.0] + \
        list(k0) + [math.log(t) for t in tau0]
    lo = [math.log(dp0 / 5), 0.0, math.log(1e-3), -0.999, 0.0] + \
        [0.0] * n_creep + [math.log(2 * Tf)] * len(tau0)
    hi = [math.log(dp0 * 5), 5.0, math.log(50.0), 0.999, max_delay] + \
        [10 * dp0] * n_creep + [math.log(max(20 * hold_max, 10 * Tf))] * len(tau0)
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    return _Start(names, x0, lo, hi, max_delay, d_lin)


def _fixed_params(base: Mapping[str, Any], u_all: np.ndarray,
                  Tf: float) -> tuple[dict[str, Any], dict[str, float]]:
    """The plant parameters the fit does not move: ``base`` without the fitted blocks,
    the amplifier widened to the recorded voltages (``limits``, also returned: the
    simulator's amplifier always clips), no object, no sensor noise, the fit grid's
    rate and a quasi-static D(s)."""
    fixed = dict(base)
    for key in list(fixed):
        if key.startswith(('hysteresis.', 'creep.')) or key in ('dynamics.dp',):
            fixed.pop(key)
    u_lo, u_hi = float(np.nanmin(u_all)), float(np.nanmax(u_all))
    limits = {}
    vmin = float(base.get('amplifier.voltage_min', -100.0))
    vmax = float(base.get('amplifier.voltage_max', 100.0))
    if u_lo < vmin:
        limits['amplifier.voltage_min'] = math.floor(u_lo * 1.05)
    if u_hi > vmax:
        limits['amplifier.voltage_max'] = math.ceil(u_hi * 1.05)
    fixed.update(limits)
    fixed.update({'object.preset': 'none', 'sample_rate': 1.0 / Tf,
                  'deflection_sensor.noise_std': 0.0, 'deflection_sensor.resolution': 0.0,
                  'force_sensor.noise_std': 0.0, 'force_sensor.resolution': 0.0,
                  # quasi-static D(s): critically damped, 1/20 of a fit period
                  'dynamics.a': (Tf / 20) ** 2, 'dynamics.b': 2 * Tf / 20})
    return fixed, limits


@dataclass
class _SimulatorModel:
    """The plant on the fit grid as a function of the fitted vector ``x``.

    ``x`` is ``log_dp``, the hysteresis law's parameters (Bouc-Wen: ``alpha``,
    ``log_betaA``, ``gamma_ratio``; Prandtl-Ishlinskii: one weight per threshold of
    ``play_thresholds``), ``delay_s``, the creep gains ``k*`` (m/V, linear: a term may
    vanish) and, when not fixed, their ``log_tau*``. ``amp`` (V) scales beta
    (``log_betaA`` is log(beta A)); ``scale`` (m) normalizes the residuals; each stretch
    has its own free sensor offset (its residual's mean).
    """

    fixed: dict[str, Any]
    amp: float
    n_creep: int
    Tf: float
    blocks: list[_Blocks]
    scale: float
    creep_taus: list[float] | None = None     #: s, fixed (None: fitted, in ``x``)
    play_thresholds: list[float] | None = None   #: V; None: the Bouc-Wen law
    fit_delay: bool = True                    #: False: ``delay_s`` is held at 0

    @property
    def law(self) -> str:
        return 'bouc_wen' if self.play_thresholds is None else 'prandtl_ishlinskii'

    @property
    def i_delay(self) -> int:
        """Index of ``delay_s`` in ``x`` (after log_dp and the hysteresis law's values)."""
        return 4 if self.play_thresholds is None else 1 + len(self.play_thresholds)

    @property
    def i_creep(self) -> int:
        """Index of the first creep gain in ``x`` (after ``delay_s`` when it is fitted)."""
        return self.i_delay + int(self.fit_delay)

    def to_params(self, x) -> dict[str, Any]:
        """The flat plant parameters of ``x``."""
        n_creep, nc = self.n_creep, self.i_creep
        p = dict(self.fixed)
        p.update({'dynamics.dp': math.exp(x[0]), 'hysteresis.enabled': True,
                  'hysteresis.law': self.law})
        if self.play_thresholds is None:
            beta = math.exp(x[2]) / self.amp
            p.update({'hysteresis.alpha': float(x[1]), 'hysteresis.beta': beta,
                      'hysteresis.gamma': float(x[3]) * beta})
        else:
            p.update({'hysteresis.play_thresholds': list(self.play_thresholds),
                      'hysteresis.play_weights': [float(v) for v in x[1:self.i_delay]]})
        if n_creep:
            p.update({'creep.enabled': True,
                      'creep.gains': [float(v) for v in x[nc:nc + n_creep]],
                      'creep.time_constants': list(self.creep_taus) if self.creep_taus
                      else [math.exp(v) for v in x[nc + n_creep:]]})
        else:
            p['creep.enabled'] = False
        return p

    def simulate(self, x) -> list[np.ndarray]:
        """The simulated deflection (m) of every stretch, its voltage delayed by
        ``x[i_delay]``."""
        p = self.to_params(x)
        shift = float(x[self.i_delay]) / self.Tf if self.fit_delay else 0.0
        outs = []
        for block in self.blocks:
            v = block.voltage
            plant = CantileverPlant(p)
            if shift > 1e-6:
                j = np.arange(v.size, dtype=float)
                v = np.interp(j - shift, j, v)
            outs.append(plant.simulate(v, tip_force=block.load).deflection_true)
        return outs

    def residuals(self, x) -> np.ndarray:
        """The counted blocks' residuals, each region's mean removed and weighed
        (:func:`_weigh_regions`), over ``scale``."""
        parts = []
        for block, ysim in zip(self.blocks, self.simulate(x)):
            r = (ysim - block.measured)[block.mask]
            parts.append(block.offsets_removed(r) * block.weight / self.scale)
        return np.concatenate(parts)


def _solve(model: _SimulatorModel, start: _Start, max_nfev: int):
    """Least squares from the start values and, when the linear lag is more than two
    grid periods, from a second start at that delay; the lower cost wins."""
    starts = [start.x0]
    if model.fit_delay and start.d_lin > 2 * model.Tf:
        x1 = start.x0.copy()
        x1[model.i_delay] = min(start.d_lin, start.max_delay * 0.99)
        starts.append(x1)
    sol = None
    for x_start in starts:
        cand = least_squares(model.residuals, x_start, bounds=(start.lo, start.hi),
                             x_scale='jac', max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
        if sol is None or cand.cost < sol.cost:
            sol = cand
    return sol


def _play_operator_variant(model: _SimulatorModel, start: _Start, sol, us: np.ndarray
                           ) -> tuple[_SimulatorModel, _Start]:
    """The Prandtl-Ishlinskii twin of the Bouc-Wen ``model``: :data:`PI_OPERATORS`
    thresholds spread evenly over (0, half the sine's range ``us``, V), started from the
    Bouc-Wen solution ``sol`` (its dp, delay and creep; the weights share its alpha)."""
    half = 0.5 * float(np.nanmax(us) - np.nanmin(us)) or 1.0
    n = PI_OPERATORS
    thresholds = [half * (i + 0.5) / n for i in range(n)]
    pi = replace(model, play_thresholds=thresholds)
    x_bw = np.asarray(sol.x)
    w0 = min(max(float(x_bw[1]), 0.05), 0.9) / n
    tail = slice(model.i_delay, None)            # (delay), creep gains, creep taus
    x0 = np.concatenate(([x_bw[0]], [w0] * n, x_bw[tail]))
    lo = [start.lo[0]] + [0.0] * n + start.lo[model.i_delay:]
    hi = [start.hi[0]] + [1.0] * n + start.hi[model.i_delay:]
    names = [start.names[0]] + [f'w{i}' for i in range(n)] + start.names[model.i_delay:]
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    return pi, _Start(names, x0, lo, hi, start.max_delay, start.d_lin)


def _law_summary(model: _SimulatorModel, start: _Start, sol) -> dict:
    """The cost (weighed residuals, see :meth:`_SimulatorModel.residuals`) of a law's
    solution and its Bayesian information criterion ``N ln(SSE/N) + k ln N``."""
    r = np.asarray(sol.fun)
    n, k = r.size, len(start.names)
    sse = float(r @ r)
    bic = n * math.log(max(sse, 1e-300) / max(n, 1)) + k * math.log(max(n, 2))
    return {'cost': 0.5 * sse, 'bic': bic, 'parameters': k, 'nfev': int(sol.nfev)}


def _uncertainty(sol, scale: float):
    """(residual variance m², lag-1 correlation, 1-sigma of each fitted value,
    correlation matrix) from the Jacobian, inflated for correlated residuals."""
    r = sol.fun * scale
    dof = max(1, r.size - len(sol.x))
    s2 = float(r @ r) / dof
    inflation, r1 = correlation_inflation(r)
    J = sol.jac * scale
    cov = np.linalg.pinv(J.T @ J) * s2 * inflation
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(sd, sd)
    return s2, r1, sd, corr


#: s, the span of the means each segment's fit is measured on (the fastest creep term's
#: time scale): on a 10 s hold whose creep rises 200-500 nm, the sensor's 4 nm white noise
#: alone holds the grid's NRMSE near 99 % (measured: 98.7 % on the grid, 99.55 % on 10 ms
#: means, for the same fit of a reference device)
FIT_MEAN_SPAN = 0.01


def _means(x: np.ndarray, k: int) -> np.ndarray:
    """Means of ``k`` consecutive values (the tail that does not fill one dropped)."""
    n = (x.size // k) * k
    return x[:n].reshape(-1, k).mean(axis=1) if k > 1 and n else x


def _fit_percent(blocks: list[_Blocks], simulated: list[np.ndarray], k: int = 1
                 ) -> dict[str, float]:
    """% NRMSE fit per region kind (sine, step, weight) of the ``simulated`` deflection
    of each stretch (:meth:`_SimulatorModel.simulate`), each region with its best
    offset, on means of ``k`` consecutive blocks of each unbroken run of a region."""
    fits: dict[str, list] = {}
    for block, ysim in zip(blocks, simulated):
        ymeas, sel_all = block.measured, block.mask | block.shown
        for i in np.unique(block.region[sel_all]):
            sel = sel_all & (block.region == i)
            kind = str(block.names[sel][0])
            off = float(np.mean((ymeas - ysim)[sel]))
            # unbroken runs: a mean never spans a left-out transient
            idx = np.flatnonzero(sel)
            runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
            for run in runs:
                a, b = _means(ymeas[run], k), _means(ysim[run] + off, k)
                if a.size:
                    fits.setdefault(kind, []).append((a, b))
    return {kind: nrmse_fit(np.concatenate([a for a, _ in v]),
                            np.concatenate([b for _, b in v]))
            for kind, v in fits.items() if sum(a.size for a, _ in v) > 2}


def _estimates(model: _SimulatorModel, x, sd: np.ndarray
               ) -> tuple[dict[str, Any], dict[str, Estimate], str]:
    """The fitted plant parameters, their estimates (1 sigma through the log scales),
    and why creep is off ('' when fitted)."""
    params = model.to_params(x)
    n_creep, creep_taus, nc = model.n_creep, model.creep_taus, model.i_creep
    law_keys = (('hysteresis.alpha', 'hysteresis.beta', 'hysteresis.gamma')
                if model.law == 'bouc_wen' else
                ('hysteresis.play_thresholds', 'hysteresis.play_weights'))
    out_params = {k: params[k] for k in ('dynamics.dp', 'hysteresis.enabled',
                                         'hysteresis.law', *law_keys, 'creep.enabled')}
    est: dict[str, Estimate] = {}
    dp = params['dynamics.dp']
    est['dynamics.dp'] = Estimate('dynamics.dp', dp, dp * sd[0], 'm/V', 'simulator fit')
    if model.law == 'bouc_wen':
        beta = params['hysteresis.beta']
        est['hysteresis.alpha'] = Estimate('hysteresis.alpha', float(x[1]), float(sd[1]),
                                           '1', 'simulator fit')
        est['hysteresis.beta'] = Estimate('hysteresis.beta', beta, beta * sd[2], '1/V',
                                          'simulator fit')
        g_sd = math.hypot(x[3] * beta * sd[2], beta * sd[3])
        est['hysteresis.gamma'] = Estimate('hysteresis.gamma', params['hysteresis.gamma'],
                                           g_sd, '1/V', 'simulator fit')
    else:
        for i, w in enumerate(params['hysteresis.play_weights']):
            name = f'hysteresis.play_weights[{i}]'
            est[name] = Estimate(name, w, float(sd[1 + i]), '1',
                                 f'simulator fit (play operator of '
                                 f'{model.play_thresholds[i]:.3g} V)')
    if n_creep:
        out_params['creep.gains'] = params['creep.gains']
        out_params['creep.time_constants'] = params['creep.time_constants']
        for i in range(n_creep):
            k, tau = params['creep.gains'][i], params['creep.time_constants'][i]
            est[f'creep.gains[{i}]'] = Estimate(f'creep.gains[{i}]', k, float(sd[nc + i]),
                                                'm/V', 'simulator fit')
            est[f'creep.time_constants[{i}]'] = Estimate(
                f'creep.time_constants[{i}]', tau,
                0.0 if creep_taus else tau * sd[nc + n_creep + i], 's',
                'fixed: one per decade' if creep_taus else 'simulator fit')
        return out_params, est, ''
    creep_reason = ('no step held >= 1 s: creep not identifiable; creep.enabled false, '
                    'its effect on the loop folded into the hysteresis parameters')
    est['creep'] = Estimate.null('creep', creep_reason)
    return out_params, est, creep_reason


#: %, the NRMSE fit below which a fitted segment says the simulator fit failed: the
#: simulator's blocks describe a piezo cantilever's slow response far better than this,
#: a lower figure means the fit went astray (or the model lacks a block)
MIN_SEGMENT_FIT = 90.0


def _failure(fit_percent: dict[str, float], x, start: _Start) -> str:
    """Why the fit failed, in one line ('' when it did not): a fitted segment below
    :data:`MIN_SEGMENT_FIT`, or dp or a creep gain at its bound (the weight test, shown
    only, tells of sp, which the fit does not move)."""
    low = [f'{k} {v:.1f} %' for k, v in fit_percent.items()
           if k != 'weight' and not (np.isfinite(v) and v >= MIN_SEGMENT_FIT)]
    pinned = []
    for i, name in enumerate(start.names):
        if name == 'log_dp' or name.startswith('k'):
            width = start.hi[i] - start.lo[i]
            if x[i] >= start.hi[i] - 1e-3 * width or (
                    name == 'log_dp' and x[i] <= start.lo[i] + 1e-3 * width):
                pinned.append(name.removeprefix('log_'))
    parts = []
    if low:
        parts.append(f'segment fit {", ".join(low)} (< {MIN_SEGMENT_FIT:.0f} %)')
    if pinned:
        parts.append(f'{", ".join(pinned)} at the bound')
    if not parts:
        return ''
    return 'simulator fit failed: ' + ' and '.join(parts)


def _delay(out_params: dict[str, Any], est: dict[str, Estimate], model: _SimulatorModel,
           x, sd: np.ndarray, base: Mapping[str, Any], step_delay: float | None) -> str:
    """The input delay's estimate into ``est``; into ``out_params`` enabled only when the
    recording shows it: at least half a plant sample, its 95 % interval excluding zero,
    and, when the D(s) fit measured a delay, that delay at least one plant sample (a
    shorter one is the acquisition's lag, written as ``acquisition.latency``) and
    agreeing with it (within the interval, or a quarter of it, or one plant sample). A
    slow fit's misfit (e.g. a creep faster than its terms, a hysteresis law not the
    simulator's) can pull the delay off zero; the step's sharp edge cannot be fooled so.
    Returns the reason it is off ('' when enabled or below half a sample)."""
    plant_period = 1.0 / float(base.get('sample_rate', 10000.0))
    out_params['delay.enabled'] = False
    if not model.fit_delay:
        est['delay.time'] = Estimate('delay.time', 0.0, 0.0, 's',
                                     'held at 0: the D(s) fit measures none')
        return (f'input delay held at 0: the D(s) fit measures {step_delay * 1e3:.3g} ms, '
                f'under one plant sample')
    delay, sd_d = float(x[model.i_delay]), float(sd[model.i_delay])
    est['delay.time'] = Estimate('delay.time', delay, sd_d, 's',
                                 'simulator fit (input delay)')
    if delay < 0.5 * plant_period:
        return ''
    half_width = 1.96 * sd_d if np.isfinite(sd_d) else math.inf
    if delay - half_width <= 0:
        return (f'fitted input delay {delay * 1e3:.3g} ms not enabled: its 95 % interval '
                f'+-{half_width * 1e3:.3g} ms includes zero')
    # (a D(s) delay under one plant sample held the fitted one at 0, above)
    if step_delay is not None and abs(delay - step_delay) > max(
            half_width, 0.25 * abs(step_delay), plant_period):
        return (f'fitted input delay {delay * 1e3:.3g} ms not enabled: the D(s) fit '
                f'measures {step_delay * 1e3:.3g} ms')
    out_params['delay.enabled'] = True
    out_params['delay.time'] = delay
    return ''
