"""The force loop in-process: the plant (one kernel) and the controller (one runtime).

The ``cantilever`` and ``controller`` nodes run exactly these two objects over topics in
lockstep; this module runs them in one Python loop, sample for sample the same: at t_k the
controller reads the force measured at t_k and the reference r_k, answers u_k, and the
plant holds u_k over [t_k, t_k + T).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from ..physics import CantileverPlant, SimResult


@dataclass
class ClosedLoopResult:
    """A closed-loop run: the plant's samples, the reference (N) and the voltages (V)."""

    sim: SimResult
    reference: np.ndarray
    voltage_command: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return self.sim.t


def run_closed_loop(plant: CantileverPlant, controller, reference,
                    finger_position=None, tip_force=None,
                    on_step: Callable[[int], None] | None = None) -> ClosedLoopResult:
    """Run ``len(reference)`` samples of the loop from the plant's current state.

    Parameters
    ----------
    plant : CantileverPlant
    controller : object with ``step(force_measured_N, reference_N) -> voltage_V``
        e.g. :class:`piezo_force_control.control.ForceController`.
    reference : array_like
        Force set-point Fmc at each sample, N.
    finger_position, tip_force : array_like, optional
        Finger tip position (m) and external tip load (N) per sample.
    on_step : callable, optional
        Called with k before sample k (retuning during a run, progress).
    """
    r = np.ascontiguousarray(reference, dtype=float)
    n = r.size
    q = np.zeros(n) if finger_position is None else np.ascontiguousarray(finger_position,
                                                                          dtype=float)
    f = np.zeros(n) if tip_force is None else np.ascontiguousarray(tip_force, dtype=float)
    u = np.empty(n)
    run = plant.start_run(n)
    y = run.force(0)
    step = controller.step
    advance = run.step
    for k in range(n):
        if on_step is not None:
            on_step(k)
        v = step(y, r[k])
        u[k] = v
        y = advance(k, v, q[k], f[k])
    return ClosedLoopResult(sim=run.finish(), reference=r, voltage_command=u)


IDEAL_SENSORS = {'force_sensor.noise_std': 0.0, 'force_sensor.resolution': 0.0,
                 'deflection_sensor.noise_std': 0.0, 'deflection_sensor.resolution': 0.0}


def force_step(plant_params: Mapping[str, Any], controller, amplitude: float = 8e-3,
               duration: float = 0.06, delay: float = 0.005, preset: str | None = None,
               ideal_sensors: bool = False) -> ClosedLoopResult:
    """Fig. 15: a step of the force set-point (default 8 mN) at ``delay`` s."""
    params = dict(plant_params)
    if preset is not None:
        params['object.preset'] = preset
    if ideal_sensors:
        params.update(IDEAL_SENSORS)
    plant = CantileverPlant(params)
    n = int(round(duration / plant.sample_period))
    t = np.arange(n) * plant.sample_period
    reference = np.where(t >= delay - 1e-12, amplitude, 0.0)
    return run_closed_loop(plant, controller, reference)


def frequency_analysis(plant_params: Mapping[str, Any], controller_factory,
                       frequencies, preset: str, mean: float = 4e-3,
                       amplitude: float = 2e-3, ideal_sensors: bool = True) -> np.ndarray:
    """Fig. 16: |Fm/Fmc| for sine set-points ``mean + amplitude sin(2 pi f t)`` (N), one
    fresh loop per frequency, after a run-in at ``mean``. Returns the magnitude ratios."""
    params = dict(plant_params, **{'object.preset': preset})
    if ideal_sensors:
        params.update(IDEAL_SENSORS)
    gains = []
    for f_hz in frequencies:
        plant = CantileverPlant(params)
        T = plant.sample_period
        controller = controller_factory()
        settle = int(round(0.05 / T))
        run_closed_loop(plant, controller, np.full(settle, mean))
        cycles = max(2, int(np.ceil(0.03 * f_hz)))
        n_run_in = int(round(max(0.02, 1.0 / f_hz) / T))
        n = int(round(cycles / f_hz / T))
        t = np.arange(n_run_in + n) * T
        ref = mean + amplitude * np.sin(2 * np.pi * f_hz * t)
        res = run_closed_loop(plant, controller, ref)
        tt = t[n_run_in:]
        y = res.sim.force_true[n_run_in:]
        basis = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt),
                                 np.ones_like(tt)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        gains.append(np.hypot(coef[0], coef[1]) / amplitude)
    return np.array(gains)
