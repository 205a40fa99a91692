"""Calibrate the simulator's Bouc-Wen hysteresis to given quadrilateral slopes.

The paper gives alpha_o and alpha_e (Eq. 10) from a 0.1 Hz sine; the simulator needs
Bouc-Wen parameters (dp, alpha, beta, gamma). With the loop's shape fixed by beta and
gamma/beta, dp and alpha are solved so that the simulated loop's quadrilateral slopes are
the requested ones (creep and the rest of the plant as given).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError
from .quadrilateral import quadrilateral_slopes


@dataclass
class BoucWenCalibration:
    dp: float        #: m/V
    alpha: float     #: 1
    beta: float      #: 1/V
    gamma: float     #: 1/V
    alpha_o: float   #: achieved, m/V
    alpha_e: float   #: achieved, m/V

    def as_params(self) -> dict[str, float]:
        return {'dynamics.dp': self.dp, 'hysteresis.alpha': self.alpha,
                'hysteresis.beta': self.beta, 'hysteresis.gamma': self.gamma}


def simulate_loop(params: Mapping[str, Any], amplitude: float, frequency: float,
                  periods: float = 2.25):
    """(U, delta) of the free cantilever under a sine, without the first quarter period
    and the first half period's transient. Returns voltage (V) and true deflection (m)."""
    from ..physics import CantileverPlant
    overrides = dict(params)
    overrides.update({'object.preset': 'none', 'deflection_sensor.noise_std': 0.0,
                      'deflection_sensor.resolution': 0.0})
    plant = CantileverPlant(overrides)
    fs = 1.0 / plant.sample_period
    t = np.arange(int(periods / frequency * fs)) / fs
    result = plant.simulate(amplitude * np.sin(2 * np.pi * frequency * t))
    keep = t >= 0.75 / frequency
    return result.voltage[keep], result.deflection_true[keep]


def calibrate_bouc_wen(alpha_o: float, alpha_e: float, amplitude: float = 50.0,
                       frequency: float = 0.1, beta: float = 0.02, gamma_ratio: float = 0.5,
                       base_params: Mapping[str, Any] | None = None) -> BoucWenCalibration:
    """Bouc-Wen parameters whose ``frequency`` Hz, +-``amplitude`` V loop has the given
    quadrilateral slopes (m/V)."""
    if not 0 < alpha_e < alpha_o:
        raise InputError(f'calibration: need 0 < alpha_e < alpha_o, got {alpha_e}, {alpha_o}')
    base = dict(base_params or {})

    def loop_slopes(x):
        params = dict(base)
        params.update({'dynamics.dp': x[0] * alpha_o, 'hysteresis.enabled': True,
                       'hysteresis.alpha': x[1], 'hysteresis.beta': beta,
                       'hysteresis.gamma': gamma_ratio * beta})
        u, d = simulate_loop(params, amplitude, frequency)
        return quadrilateral_slopes(u, d)

    def residual(x):
        q = loop_slopes(x)
        return [(q.alpha_o - alpha_o) / alpha_o, (q.alpha_e - alpha_e) / alpha_e]

    sol = least_squares(residual, [1.2, 0.25], bounds=([0.2, 0.0], [5.0, 3.0]),
                        xtol=1e-12, ftol=1e-12)
    q = loop_slopes(sol.x)
    return BoucWenCalibration(dp=float(sol.x[0] * alpha_o), alpha=float(sol.x[1]), beta=beta,
                              gamma=gamma_ratio * beta, alpha_o=q.alpha_o, alpha_e=q.alpha_e)
