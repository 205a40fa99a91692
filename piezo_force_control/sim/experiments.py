"""The paper's experiments (Section III and Fig. 6, 7) as input signals + runs of the plant.

Each function takes a plant (or its params), runs one experiment in-process and returns
an :class:`Experiment`: the input signals, the simulation and the figures that the paper
reports for it. The same signals serve the live identifier and the demo.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import scipy.signal

from ..ident.quadrilateral import quadrilateral_slopes
from ..physics import CantileverPlant, SimResult


@dataclass
class Experiment:
    """One experiment: name, inputs (V, N), simulation and figures (SI)."""

    name: str
    voltage: np.ndarray
    result: SimResult
    tip_load: np.ndarray | None = None
    figures: dict[str, Any] = field(default_factory=dict)


def _plant(params: Mapping[str, Any], **overrides) -> CantileverPlant:
    merged = dict(params)
    merged.update(overrides)
    return CantileverPlant(merged)


def slow_sine(params: Mapping[str, Any], amplitude: float = 50.0, frequency: float = 0.1,
              periods: float = 2.25) -> Experiment:
    """Fig. 10: a slow sine on the free cantilever; the (U, delta) loop's quadrilateral
    slopes give alpha_o and alpha_e (Eq. 10). The first 3/4 period is a run-in."""
    plant = _plant(params, **{'object.preset': 'none'})
    fs = 1.0 / plant.sample_period
    t = np.arange(int(periods / frequency * fs)) / fs
    u = amplitude * np.sin(2 * np.pi * frequency * t)
    res = plant.simulate(u)
    keep = t >= 0.75 / frequency
    fit = quadrilateral_slopes(res.voltage[keep], res.deflection[keep])
    return Experiment('slow_sine', u, res, figures={
        'alpha_o_m_per_v': fit.alpha_o, 'alpha_e_m_per_v': fit.alpha_e,
        'alpha_m_m_per_v': fit.alpha_m, 'alpha_M_m_per_v': fit.alpha_M,
        'amplitude_v': amplitude, 'frequency_hz': frequency, 'fit': fit})


def weight_test(params: Mapping[str, Any], load: float = 20.72e-3,
                duration: float = 0.3) -> Experiment:
    """Fig. 11: electrodes short-circuited (U = 0), a weight hung at the tip: sp = delta/F."""
    plant = _plant(params, **{'object.preset': 'none'})
    n = int(duration / plant.sample_period)
    start = n // 6
    load_signal = np.where(np.arange(n) >= start, load, 0.0)
    res = plant.simulate(np.zeros(n), tip_force=load_signal)
    settled = slice(n - n // 4, n)
    sp = float(np.mean(res.deflection[settled]) - np.mean(res.deflection[:start])) / load
    return Experiment('weight_test', np.zeros(n), res, tip_load=load_signal,
                      figures={'sp_m_per_n': sp, 'load_n': load})


def step_response(params: Mapping[str, Any], voltage: float = 20.0,
                  duration: float = 0.06) -> Experiment:
    """Fig. 12: a voltage step on the free cantilever beside alpha_o D(s) (dashed in the
    paper), with the paper's a and b."""
    plant = _plant(params, **{'object.preset': 'none'})
    n = int(duration / plant.sample_period)
    start = n // 6
    u = np.where(np.arange(n) >= start, voltage, 0.0)
    res = plant.simulate(u)
    prm = plant.params
    t_rel = res.t[start:] - res.t[start]
    _, y = scipy.signal.step(([1.0], [prm['dynamics.a'], prm['dynamics.b'], 1.0]), T=t_rel)
    final = float(np.mean(res.deflection[-n // 10:]))
    model = np.concatenate([np.zeros(start), final * y])
    err = float(np.sqrt(np.mean((res.deflection - model) ** 2)) / abs(final))
    overshoot = float((res.deflection.max() - final) / final)
    return Experiment('step_response', u, res, figures={
        'final_deflection_m': final, 'overshoot': overshoot, 'rms_error_vs_D': err,
        'model_deflection_m': model, 'step_v': voltage})


def creep(params: Mapping[str, Any], voltage: float = 30.0, duration: float = 60.0,
          preset: str = 'rigid') -> Experiment:
    """Fig. 7: the force drifts after a voltage step (creep), object in contact."""
    plant = _plant(params, **{'object.preset': preset})
    n = int(duration / plant.sample_period)
    u = np.full(n, voltage)
    res = plant.simulate(u)
    fs = 1.0 / plant.sample_period
    early = float(np.mean(res.force[int(0.05 * fs):int(0.07 * fs)]))
    late = float(np.mean(res.force[-int(0.02 * fs):]))
    return Experiment('creep', u, res, figures={
        'force_after_transient_n': early, 'force_at_end_n': late,
        'creep_fraction': (late - early) / early, 'duration_s': duration})


def harmonic(params: Mapping[str, Any], presets=('flexible', 'rigid'),
             frequencies=None, amplitude: float = 5.0, offset: float = 30.0) -> dict:
    """Fig. 6: voltage -> force magnitude for each object by stepped sines (in contact,
    around ``offset`` V), normalized by the static gain, beside D(s)."""
    if frequencies is None:
        frequencies = np.logspace(0, np.log10(2000.0), 16)
    out = {'frequency_hz': np.asarray(frequencies)}
    for preset in presets:
        mags = []
        for f in frequencies:
            plant = _plant(params, **{'object.preset': preset})
            fs = 1.0 / plant.sample_period
            plant.simulate(np.full(int(0.02 * fs), offset))
            cycles = max(2, int(np.ceil(0.02 * f)))
            n_tr = int(max(0.01, 1.0 / f) * fs)
            n = int(round(cycles / f * fs))
            t = np.arange(n_tr + n) / fs
            res = plant.simulate(offset + amplitude * np.sin(2 * np.pi * f * t))
            tt, y = t[n_tr:], res.force_true[n_tr:]
            basis = np.column_stack([np.sin(2 * np.pi * f * tt), np.cos(2 * np.pi * f * tt),
                                     np.ones_like(tt)])
            coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
            mags.append(np.hypot(coef[0], coef[1]) / amplitude)
        mags = np.array(mags)
        out[preset] = mags
    prm = _plant(params).params
    out['D_frequency_hz'] = np.logspace(np.log10(frequencies[0]), np.log10(frequencies[-1]),
                                        400)
    s = 2j * np.pi * out['D_frequency_hz']
    out['D'] = np.abs(1.0 / (prm['dynamics.a'] * s ** 2 + prm['dynamics.b'] * s + 1.0))
    return out
