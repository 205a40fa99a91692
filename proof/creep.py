"""Creep laws of the reference device: the slow drift of the deflection after a step.

Both act on the hysteretic deflection ``psi_h`` as a linear hereditary operator (Boltzmann
superposition of step responses), ``creep(t) = integral g(t - tau) d psi_h(tau)``:

- :class:`LogCreep`: ``g(t) = gamma log10(1 + t / t0)``, the logarithmic law piezo
  actuators follow after a step (Jung & Gweon 2000, Changhai & Lining 2008):
  ``delta(t) ~ delta0 [1 + gamma log10(t / t0)]`` for ``t >> t0``; ``t0`` of tens of ms gives
  the fast part;
- :class:`MultiExpCreep`: ``g(t) = sum_i k_i (1 - exp(-t / tau_i))``, several time
  scales (e.g. 20 ms, 0.5 s, 5 s, 50 s).

Evaluated by FFT convolution at the output sample rate (creep is slow).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


def _hereditary(psi_h: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    d = np.diff(np.concatenate([[0.0], psi_h]))
    return scipy.signal.fftconvolve(d, kernel)[:psi_h.size]


@dataclass
class LogCreep:
    """Logarithmic creep.

    Parameters
    ----------
    gamma : float
        Relative drift per decade of time (0.01-0.03 typical).
    t0 : float
        Time scale of the fast part (s).
    """

    gamma: float = 0.02
    t0: float = 0.03

    def kernel(self, t: np.ndarray) -> np.ndarray:
        """Relative step response beyond the instantaneous one, at times ``t`` (s)."""
        return self.gamma * np.log10(1.0 + np.asarray(t) / self.t0)

    def apply(self, psi_h: np.ndarray, period: float) -> np.ndarray:
        """Creep deflection (m) for the hysteretic deflection ``psi_h`` (m) sampled every
        ``period`` s (held between samples)."""
        t = np.arange(psi_h.size) * period
        return _hereditary(psi_h, self.kernel(t))


@dataclass
class MultiExpCreep:
    """Multi-time-scale creep: relative gains ``gains`` with time constants ``taus`` (s)."""

    gains: tuple = (0.006, 0.008, 0.01, 0.012)
    taus: tuple = (0.02, 0.5, 5.0, 50.0)

    def kernel(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t)[..., None]
        return np.sum(np.asarray(self.gains) * (1.0 - np.exp(-t / np.asarray(self.taus))),
                      axis=-1)

    def apply(self, psi_h: np.ndarray, period: float) -> np.ndarray:
        t = np.arange(psi_h.size) * period
        return _hereditary(psi_h, self.kernel(t))
