"""The whole identification of one recording: segments -> estimators -> one params set.

:func:`identify_recording` runs, in order: segment detection (or the given windows);
D(s) from the largest usable step (else from a broadband segment); alpha_o, alpha_e from
the longest slow sine; sp from the weight test (transient of the identified D(s) left
out); the simulator's hysteresis and creep blocks fitted by simulation; and the nominal
model's NRMSE fit (Eq. 14 + the tip-load term: ``alpha_o D(s) U + sp D(s) F + offset``).
Its :class:`Identification` gives the ``cantilever:`` and ``controller:`` params sections
and the JSON report.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .. import contract
from ..errors import InputError
from ..metrics import nrmse_fit
from ..physics import CantileverPlant
from ..recording import Recording
from .dynamics_frf import fit_frequency_response
from .dynamics_model import DynamicsFit, respond
from .dynamics_step import fit_step_response
from .elastic_gain import estimate_elastic_gain
from .piezo_gain import PiezoGainResult, estimate_piezo_gain
from .result import DEFAULT_MAX_RELATIVE_UNCERTAINTY, Estimate
from .segments import SegmentSet, detect_segments
from .simulator_fit import MIN_TRANSIENT, SimulatorFit, fit_simulator

#: shortest acquisition latency taken, as a share of the sample period: 1 % (1 us at
#: 10 kHz) shifts the phase at 1 kHz by 0.36 deg (a 0.6 % error of that tone)
MIN_LATENCY_PERIODS = 0.01

#: the JSON / controller names and their units
PARAMETERS = {'alpha_o': 'm/V', 'alpha_e': 'm/V', 'sp': 'm/N', 'a': 's^2', 'b': 's'}


@dataclass
class Identification:
    """Everything identified from one recording."""

    estimates: dict[str, Estimate]
    segments: SegmentSet
    recording: Recording
    dynamics: DynamicsFit | None = None
    piezo: PiezoGainResult | None = None
    simulator: SimulatorFit | None = None
    model_fit: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: a force sensor read a contact force during the experiments (the object is unknown)
    contact_seen: bool = False
    #: when the simulator fit failed: the blocks it would have set, from the experiments'
    #: own figures (Bouc-Wen from alpha_o, alpha_e) or switched off, and why (one line)
    fallback: dict[str, Any] = field(default_factory=dict)
    fallback_reason: str = ''
    #: the acquisition's sub-sample latency measured by the step fit, or null with why
    latency: Estimate | None = None

    def cantilever_notes(self) -> list[str]:
        """Lines for the params file: what the cantilever section does not take from the
        simulator fit, and why."""
        sim = self.simulator
        lines = []
        if sim is not None and sim.reason:
            lines.append(f'simulator: {sim.reason}')
        if self.fallback_reason:
            lines.append(self.fallback_reason)
        return lines

    def controller_params(self) -> dict[str, float]:
        """``model.*`` of the controller for every identified parameter."""
        return {f'model.{name}': float(est.value) for name, est in self.estimates.items()
                if est.ok}

    def cantilever_params(self) -> dict[str, Any]:
        """Every simulator parameter: the defaults with the identified ones replaced.

        The identification experiments are on the free cantilever: ``object.preset`` is
        ``none`` unless a force sensor saw a contact (then the default object is kept,
        and a note says the cantilever was not free).
        """
        params = {s.name: s.default for s in CantileverPlant.parameter_specs()}
        if not self.contact_seen:
            params['object.preset'] = 'none'
        for name, key in (('a', 'dynamics.a'), ('b', 'dynamics.b'), ('sp', 'dynamics.sp')):
            if self.estimates[name].ok:
                params[key] = float(self.estimates[name].value)
        if self.simulator is not None and self.simulator.ok:
            params.update(self.simulator.params)
        params.update(self.fallback)
        if self.latency is not None and self.latency.ok:
            params['acquisition.latency'] = float(self.latency.value)
        noise = self.sensor_noise()
        if noise is not None:
            params['deflection_sensor.noise_std'] = noise
        return params

    def sensor_noise(self) -> float | None:
        """Deflection sensor noise (m): the step fit's residual when it is white."""
        dyn = self.dynamics
        if dyn is None or not dyn.ok or dyn.method != 'step':
            return None
        if abs(dyn.details.get('residual_lag1_corr', 1.0)) > 0.3:
            return None
        return float(dyn.details['residual_rms_m'])

    def identified_cantilever_names(self) -> list[str]:
        names = [k for n, k in (('a', 'dynamics.a'), ('b', 'dynamics.b'),
                                ('sp', 'dynamics.sp')) if self.estimates[n].ok]
        if self.simulator is not None and self.simulator.ok:
            names += list(self.simulator.params)
        names += [k for k in self.fallback if k not in names]
        if self.latency is not None and self.latency.ok:
            names.append('acquisition.latency')
        if self.sensor_noise() is not None:
            names.append('deflection_sensor.noise_std')
        return names

    def params_sections(self) -> dict[str, dict[str, Any]]:
        return {'cantilever': self.cantilever_params(), 'controller': self.controller_params()}

    def as_json(self) -> dict[str, Any]:
        rec = self.recording
        out: dict[str, Any] = {name: self.estimates[name].as_dict() for name in PARAMETERS}
        out['dynamics'] = self.dynamics.as_dict() if self.dynamics else None
        out['simulator'] = self.simulator.as_dict() if self.simulator else None
        out['simulator_fallback'] = ({'params': self.fallback, 'reason': self.fallback_reason}
                                     if self.fallback_reason else None)
        out['acquisition_latency'] = self.latency.as_dict() if self.latency else None
        out['deflection_noise_std_m'] = self.sensor_noise()
        out['model_fit_percent'] = self.model_fit
        out['segments'] = self.segments.as_list(rec)
        out['recording'] = {'source': rec.source, 'sample_rate_hz': rec.sample_rate,
                            'duration_s': rec.duration, 'samples': len(rec),
                            'timing': rec.timing, 'nan_dropped': rec.nan_dropped,
                            'signals': sorted(rec.signals)}
        out['notes'] = list(rec.notes) + list(self.segments.notes) + list(self.notes)
        return out

    def summary_lines(self) -> list[str]:
        lines = [str(self.estimates[n]) for n in PARAMETERS]
        if self.model_fit:
            figures = ', '.join(f'{k} {v:.1f} %' for k, v in self.model_fit.items()
                                if isinstance(v, float) and math.isfinite(v))
            lines.append(f'nominal model fit (NRMSE): {figures}')
        if self.simulator is not None:
            figures = ', '.join(f'{k} {v:.1f} %' for k, v in self.simulator.fit_percent.items())
            state = 'ok' if self.simulator.ok else self.simulator.reason
            lines.append(f'simulator fit: {figures} ({state})' if figures
                         else f'simulator fit: {state}')
        if self.fallback_reason:
            lines.append(self.fallback_reason)
        if self.latency is not None:
            lines.append(str(self.latency))
        return lines


def acquisition_latency(dyn: DynamicsFit | None, period: float) -> Estimate:
    """The acquisition's latency (s) from the step fit's delay, when its data show one.

    The D(s) step fit (:func:`~.dynamics_step.fit_step_response`) fits a delay ``d``
    (fractional samples) of the sensed deflection against the applied voltage; its first
    samples after the step fix it to a few microseconds. A delay below one sample period
    is what a real acquisition has (the anti-alias filter's group delay, a converter's
    latency): it is taken as ``acquisition.latency`` when its 95 % interval
    ``d +- 1.96 sigma`` excludes zero and it is at least :data:`MIN_LATENCY_PERIODS` of a
    period (the Jacobian interval of a 3000:1 step is a few ns wide, narrower than what
    model error moves the delay by: a lag too small to change any fit is not worth a
    block). A delay of a period or more is a transport delay,
    the ``delay`` block's (the simulator fit's, cross-checked with this one), and no
    latency is taken then; nor without a step fit.

    Parameters
    ----------
    dyn : DynamicsFit or None
        The D(s) fit; only a successful ``step`` fit measures a delay.
    period : float
        Sample period of the recording (s).

    Returns
    -------
    Estimate
        ``acquisition.latency`` (s) with its standard uncertainty, or null with the reason.
    """
    name, unit = 'acquisition.latency', 's'
    if dyn is None or not dyn.ok or dyn.method != 'step':
        return Estimate.null(name, 'no step fit of D(s): the latency is not measured', unit)
    d = dyn.details.get('delay_samples')
    se = dyn.details.get('delay_se_samples')
    if d is None or se is None or not (math.isfinite(d) and math.isfinite(se)):
        return Estimate.null(name, 'the step fit gives no delay interval', unit)
    value, sigma = float(d) * period, float(se) * period
    details = {'step_delay_s': value, 'step_delay_ci95_s': [value - 1.96 * sigma,
                                                            value + 1.96 * sigma]}
    if value - 1.96 * sigma <= 0.0:
        return Estimate.null(name, f'the step fit\'s delay {value * 1e6:.3g} us: its 95 % '
                             f'interval includes zero (no latency taken)', unit, **details)
    if value < MIN_LATENCY_PERIODS * period:
        return Estimate.null(name, f'the step fit\'s delay {value * 1e6:.3g} us is below '
                             f'{100 * MIN_LATENCY_PERIODS:.0f} % of a sample period: no '
                             f'latency worth modelling', unit, **details)
    if value >= period:
        return Estimate.null(name, f'the step fit\'s delay {value * 1e6:.3g} us is a sample '
                             f'period or more: a transport delay (delay block), not the '
                             f'acquisition\'s latency', unit, **details)
    return Estimate(name, value, sigma, unit,
                    'step response fit: the sensed deflection lags the applied voltage by '
                    'less than a sample (acquisition latency)', details)


def _dynamics(rec: Recording, segs: SegmentSet, max_rel: float) -> DynamicsFit:
    u, y = rec.voltage, rec.deflection
    first_failure = None
    for seg in segs.step[:3]:
        s_idx = seg.info.get('step_index')
        if s_idx is None:
            fit = DynamicsFit(Estimate.null('a', 'step window: no voltage step found', 's^2'),
                              Estimate.null('b', 'step window: no voltage step found', 's'),
                              'step')
        else:
            t0 = seg.start * rec.period
            fit = fit_step_response(u[seg.start:seg.stop], y[seg.start:seg.stop], rec.period,
                                    s_idx - seg.start, max_relative_uncertainty=max_rel,
                                    where=f'step at {s_idx * rec.period:.6g} s')
            fit.details['segment_start_s'] = t0
        if fit.ok:
            return fit
        first_failure = first_failure or fit
    if first_failure is not None and not segs.excitation:
        return first_failure
    if segs.excitation:
        seg = segs.excitation[0]
        fit = fit_frequency_response(u[seg.start:seg.stop], y[seg.start:seg.stop], rec.period,
                                     max_relative_uncertainty=max_rel,
                                     where=f'excitation at {seg.start * rec.period:.6g} s')
        fit.details['segment_start_s'] = seg.start * rec.period
        if fit.ok or first_failure is None:
            return fit
        return first_failure
    reason = 'no voltage step and no broadband excitation in the recording'
    return DynamicsFit(Estimate.null('a', reason, 's^2'), Estimate.null('b', reason, 's'), '')


def _nominal_fit(rec: Recording, segs: SegmentSet, est: dict[str, Estimate],
                 dyn: DynamicsFit | None, load: np.ndarray | None) -> dict[str, Any]:
    """NRMSE fit % of alpha_o D(s) U + sp D(s) F + offset per segment kind and overall."""
    u, y = rec.voltage, rec.deflection
    gain = est['alpha_o'].value if est['alpha_o'].ok else (dyn.gain if dyn and dyn.gain
                                                           else None)
    if gain is None:
        return {'model': 'none: no gain identified'}
    have_d = est['a'].ok and est['b'].ok
    uu = np.nan_to_num(u)
    if have_d:
        g = respond(uu, est['a'].value, est['b'].value, rec.period)
    else:
        g = np.concatenate([[uu[0]], uu[:-1]])
    pred = gain * g
    if load is not None and est['sp'].ok:
        ff = np.nan_to_num(load)
        gf = respond(ff, est['a'].value, est['b'].value, rec.period) if have_d else \
            np.concatenate([[ff[0]], ff[:-1]])
        pred = pred + est['sp'].value * gf
    out: dict[str, Any] = {
        'model': ('alpha_o D(s) U' if have_d else 'alpha_o U (static: D(s) not identified)')
        + (' + sp D(s) F' if load is not None and est['sp'].ok else '') + ' + offset',
        'gain_source': 'alpha_o' if est['alpha_o'].ok else 'gain of the D(s) fit'}

    def fit_on(sl):
        yy, pp = y[sl], pred[sl]
        ok = np.isfinite(yy)
        if np.count_nonzero(ok) < 3:
            return float('nan')
        off = float(np.mean(yy[ok] - pp[ok]))
        return nrmse_fit(yy, pp + off)

    for kind in ('sine', 'step', 'weight', 'excitation'):
        seg_list = segs.of(kind)
        if seg_list:
            s = seg_list[0]
            out[kind] = fit_on(slice(s.start, s.stop))
    out['recording'] = fit_on(slice(0, len(rec)))
    return out


def identify_recording(rec: Recording, windows: dict | None = None,
                       weight_force: float | None = None, fit_simulator_blocks: bool = True,
                       max_relative_uncertainty: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY
                       ) -> Identification:
    """Identify the cantilever's parameters from a recording on a uniform grid.

    Parameters
    ----------
    windows : dict, optional
        ``{'sine'|'step'|'weight': (T0, T1)}`` in s from the recording start.
    weight_force : float, optional
        Tip load (N) of the weight test when there is no tip-load signal.
    fit_simulator_blocks : bool
        Also fit the simulator's hysteresis (both laws) and creep blocks (a few seconds).

    Raises
    ------
    InputError
        The recording has no deflection (every estimator works on it).
    """
    if rec.deflection is None:
        raise InputError(f'{rec.source or "recording"}: no deflection signal')
    # one BLAS thread: the estimators do thousands of tiny matrix operations (2x2 to 8x8
    # exponentials, 3-column least squares), each 10-1000x slower with OpenBLAS's thread
    # pool on a loaded machine (scipy expm of a 5x5: 13.8 ms vs 0.013 ms, measured here)
    with threadpool_limits(limits=1, user_api='blas'):
        return _identify(rec, windows, weight_force, fit_simulator_blocks,
                         max_relative_uncertainty)


def _identify(rec, windows, weight_force, fit_simulator_blocks, max_relative_uncertainty):
    segs = detect_segments(rec, windows, weight_force)
    u, y = rec.voltage, rec.deflection
    notes: list[str] = []
    est: dict[str, Estimate] = {}

    dyn = _dynamics(rec, segs, max_relative_uncertainty)
    est['a'], est['b'] = dyn.a, dyn.b
    latency = acquisition_latency(dyn, rec.period)

    piezo = None
    if segs.sine:
        seg = segs.sine[0]
        piezo = estimate_piezo_gain(u[seg.start:seg.stop], y[seg.start:seg.stop],
                                    max_relative_uncertainty=max_relative_uncertainty,
                                    where=f'slow sine at {seg.start * rec.period:.6g} s')
        est['alpha_o'], est['alpha_e'] = piezo.alpha_o, piezo.alpha_e
        period_s = seg.info.get('period_samples')
        if period_s and dyn.ok and dyn.natural_frequency:
            f_sine = 1.0 / (period_s * rec.period)
            if f_sine > dyn.natural_frequency / 50:
                notes.append(f'the slow sine ({f_sine:.3g} Hz) is not far below the '
                             f'resonance ({dyn.natural_frequency:.4g} Hz): the loop '
                             f'includes dynamics')
    else:
        reason = 'no slow-sine segment (needs two or more complete branches of a periodic ' \
                 'voltage)'
        est['alpha_o'] = Estimate.null('alpha_o', reason, 'm/V')
        est['alpha_e'] = Estimate.null('alpha_e', reason, 'm/V')
    if est['alpha_o'].ok and est['alpha_o'].value < 0:
        value = est['alpha_o'].value
        for name in ('alpha_o', 'alpha_e'):
            est[name] = Estimate.null(name, f'negative voltage-to-deflection gain '
                                      f'({value:.4g} m/V): the deflection axis is inverted; '
                                      f're-import with --scale deflection=-1', 'm/V')
    if est['alpha_o'].ok and est['alpha_e'].ok and est['alpha_e'].value >= est['alpha_o'].value:
        est['alpha_e'] = Estimate.null('alpha_e', f'alpha_e {est["alpha_e"].value:.4g} >= '
                                       f'alpha_o: not a quadrilateral', 'm/V')

    load = segs.tip_load
    if segs.weight:
        seg = segs.weight[0]
        settle = MIN_TRANSIENT
        if dyn.decay_time is not None:
            settle = max(settle, 8 * dyn.decay_time)
        if seg.info.get('load_problem'):
            est['sp'] = Estimate.null('sp', f'weight test: {seg.info["load_problem"]}', 'm/N')
        else:
            est['sp'] = estimate_elastic_gain(
                y[seg.start:seg.stop], load[seg.start:seg.stop], rec.period, settle=settle,
                max_relative_uncertainty=max_relative_uncertainty,
                where=f'weight test at {seg.start * rec.period:.6g} s')
            v_med = float(np.nanmedian(np.abs(u[seg.start:seg.stop])))
            if v_med > 0.01 * max(float(np.nanmax(np.abs(u))), 1e-12) and v_med > 1e-3:
                notes.append(f'weight test at {v_med:.3g} V, not 0 V: sp assumes the voltage '
                             f'stays constant')
    else:
        if rec.get('tip_load') is None and weight_force is None:
            why = f'no weight test: no {contract.TIP_LOAD} topic and no --weight-force'
        else:
            why = 'no weight test found (tip load changing while the voltage is held)'
        est['sp'] = Estimate.null('sp', why, 'm/N')

    sim = None
    if fit_simulator_blocks:
        base = {}
        if est['sp'].ok:
            base['dynamics.sp'] = est['sp'].value
        sim = fit_simulator(rec, segs.sine[0] if segs.sine else None, segs.step, base,
                            est['alpha_o'].value if est['alpha_o'].ok else None,
                            est['alpha_e'].value if est['alpha_e'].ok else None,
                            step_delay=dyn.delay if dyn.ok else None,
                            weights=segs.weight if est['sp'].ok else None,
                            tip_load=load, transient=_transient(dyn))
    fallback, fallback_reason = {}, ''
    if sim is not None and not sim.ok and segs.sine:
        fallback, fallback_reason = _blocks_without_the_fit(est, segs, rec, base)
    force = rec.force
    contact = False
    if force is not None:
        for seg in segs.sine[:1] + segs.step[:1]:
            f = force[seg.start:seg.stop]
            f = f[np.isfinite(f)]
            if f.size > 10:
                noise = 1.4826 * float(np.median(np.abs(np.diff(f)))) / math.sqrt(2)
                peak = float(np.max(np.abs(f - np.median(f))))
                if peak > 1e-4 and peak > 10 * noise:
                    contact = True
                    notes.append(f'the force sensor reads up to {peak:.3g} N during the '
                                 f'{seg.kind} at {seg.start * rec.period:.4g} s: the '
                                 f'cantilever was not free, sp F adds to the deflection')
    model_fit = _nominal_fit(rec, segs, est, dyn, load if segs.weight else None)
    return Identification(est, segs, rec, dyn, piezo, sim, model_fit, notes, contact,
                          fallback, fallback_reason, latency)


def _transient(dyn) -> float:
    """s the simulator fit leaves out after each jump: five decay times ``2a/b`` of the
    identified D(s) (its ringing to under 1 %), at least :data:`MIN_TRANSIENT`, at
    most 0.5 s."""
    if dyn is None or dyn.decay_time is None:
        return MIN_TRANSIENT
    return float(min(max(MIN_TRANSIENT, 5 * dyn.decay_time), 0.5))


def _blocks_without_the_fit(est: dict[str, Estimate], segs: SegmentSet, rec: Recording,
                            base: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """The hysteresis, creep and delay blocks when the simulator fit failed: Bouc-Wen
    calibrated to the quadrilateral's alpha_o, alpha_e on the recorded sine (else off),
    creep and delay off; never the simulator's defaults. Returns (params, one line)."""
    from .bouc_wen_calibration import calibrate_bouc_wen
    params: dict[str, Any] = {'creep.enabled': False, 'delay.enabled': False}
    seg = segs.sine[0]
    period = float(seg.info.get('period_samples') or seg.length) * rec.period
    amplitude = float(seg.info.get('amplitude_v') or 0.0)
    hysteresis = 'hysteresis off (no alpha_o, alpha_e)'
    if est['alpha_o'].ok and est['alpha_e'].ok and amplitude > 0:
        try:
            bw = calibrate_bouc_wen(est['alpha_o'].value, est['alpha_e'].value, amplitude,
                                    1.0 / period, base_params={**base, 'creep.enabled': False})
            params.update(bw.as_params())
            params['hysteresis.enabled'] = True
            params['hysteresis.law'] = 'bouc_wen'
            hysteresis = 'Bouc-Wen calibrated to the identified alpha_o, alpha_e'
        except InputError as exc:
            params['hysteresis.enabled'] = False
            hysteresis = f'hysteresis off ({exc})'
    else:
        params['hysteresis.enabled'] = False
    return params, (f'simulator fit not used: {hysteresis}; creep and delay off (not '
                    f'identified)')
