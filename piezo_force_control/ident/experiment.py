"""The identification experiment: the paper's three tests (Section III) in one run.

The same excitation serves the tests, the benchmark and the live ``identifier`` node:

1. weight test: U = 0, the tip load ``load`` (N) hung from ``load_on`` for ``load_hold`` s;
2. slow sine: ``amplitude`` V at ``frequency`` Hz for ``periods`` periods (Fig. 10);
3. step: 0 -> ``step_voltage`` V held ``step_hold`` s (D(s) from its first milliseconds,
   creep from the rest, Fig. 7 and 12), then back to 0 V for ``rest`` s.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

TIP_LOAD_TOPIC = 'cantilever/tip_load'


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
    from ..physics import CantileverPlant
    experiment = experiment or IdentificationExperiment()
    merged = dict(params or {})
    merged['object.preset'] = 'none'
    plant = CantileverPlant(merged, seed=seed)
    _, u, load = experiment.signals(1.0 / plant.sample_period, duration)
    res = plant.simulate(u, tip_force=load)
    return res, u, load


def write_experiment_bag(path, result, voltage, tip_load) -> None:
    """The experiment as a bag with the contract's topics plus ``cantilever/tip_load``."""
    from ..sim.recording import write_simulation_bag
    write_simulation_bag(path, result, voltage, extra_float64={TIP_LOAD_TOPIC: tip_load})
