"""The paper's experiments, in one place: the per-figure runs of the demo and the
identification run (Section III) of ``identify``, the live ``identifier`` and the benchmark.

- :func:`slow_sine`, :func:`weight_test`, :func:`step_response`, :func:`creep`,
  :func:`harmonic`: one experiment of the paper each (Fig. 6, 7, 10, 11, 12), run
  in-process on a plant, returned as an :class:`Experiment` with the figures the paper
  reports for it.
- :class:`IdentificationExperiment`: the three tests in one run, the same excitation for
  the tests, the benchmark and the ``identifier`` node:

  1. weight test: U = 0, the tip load ``load`` (N) hung from ``load_on`` for ``load_hold`` s;
  2. slow sine: ``amplitude`` V at ``frequency`` Hz for ``periods`` periods (Fig. 10);
  3. step: 0 -> ``step_voltage`` V held ``step_hold`` s (D(s) from its first milliseconds,
     creep from the rest, Fig. 7 and 12), then back to 0 V for ``rest`` s.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np
import scipy.signal

from .. import contract
from ..physics import CantileverPlant, SimResult
from ..sim.recording import write_simulation_bag
from .quadrilateral import quadrilateral_slopes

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


@dataclass
class IdentificationExperiment:
    """Timing and amplitudes of the identification run (SI units)."""

    load: float = 20.72e-3          #: N, the paper's weight
    load_on: float = 0.2            #: s
    load_hold: float = 0.8          #: s
    amplitude: float = 50.0         #: V, the documented working range
    frequency: float = 0.1          #: Hz, the paper's slow sine
    periods: float = 2.5            #: four complete branches after the run-in quarter
    pause: float = 1.5              #: s at 0 V after the sine
    step_voltage: float = 30.0      #: V
    step_hold: float = 20.0         #: s
    rest: float = 5.0               #: s at 0 V at the end

    def schedule(self) -> dict[str, tuple[float, float]]:
        """(start, stop) in s of each part."""
        w0, w1 = 0.0, self.load_on + self.load_hold + 0.5
        s0 = w1
        s1 = s0 + self.periods / self.frequency
        p1 = s1 + self.pause
        t1 = p1 + self.step_hold
        return {'weight': (w0, w1), 'sine': (s0, s1), 'step': (p1, t1),
                'end': (t1, t1 + self.rest)}

    @property
    def duration(self) -> float:
        return self.schedule()['end'][1]

    def signals(self, sample_rate: float = 10000.0,
                duration: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t s, voltage V, tip load N) sampled at ``sample_rate``; with ``duration`` longer
        than one run, the run is repeated."""
        sch = self.schedule()
        total = self.duration if duration is None else float(duration)
        n = int(round(total * sample_rate))
        t = np.arange(n) / sample_rate
        tau = np.mod(t, self.duration)
        u = np.zeros(n)
        s0, s1 = sch['sine']
        in_sine = (tau >= s0) & (tau < s1)
        u[in_sine] = self.amplitude * np.sin(2 * np.pi * self.frequency * (tau[in_sine] - s0))
        p0, p1 = sch['step']
        u[(tau >= p0) & (tau < p1)] = self.step_voltage
        load = np.where((tau >= self.load_on) & (tau < self.load_on + self.load_hold),
                        self.load, 0.0)
        return t, u, load

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def simulate_experiment(params: Mapping[str, Any] | None = None,
                        experiment: IdentificationExperiment | None = None,
                        seed: int = 0, duration: float | None = None):
    """Run the experiment on the free simulated cantilever.

    Returns
    -------
    (SimResult, voltage V, tip load N)
    """
    experiment = experiment or IdentificationExperiment()
    merged = dict(params or {})
    merged['object.preset'] = 'none'
    plant = CantileverPlant(merged, seed=seed)
    _, u, load = experiment.signals(1.0 / plant.sample_period, duration)
    res = plant.simulate(u, tip_force=load)
    return res, u, load


def write_experiment_bag(path, result, voltage, tip_load) -> None:
    """The experiment as a bag with the contract's topics plus ``cantilever/tip_load``."""
    write_simulation_bag(path, result, voltage, extra_float64={contract.TIP_LOAD.name: tip_load})
