"""The paper's reduced H-infinity controller (Eq. 24), ready for the same runtime::

    K(s) = 2e-7 (s + 2.7e15)(s² + 344 s + 2.5e7) / ((s + 0.3)(s² + 2.1e5 s + 1.2e10))

K(0) = 3.75e6 V/N (loop gain ≈ 975 at DC with G(0) = 2.6e-4 N/V: static error ≈ 0.1 %).
The zero at -2.7e15 rad/s is far beyond any frequency of interest: K is effectively
5.4e8 (s² + 344 s + 2.5e7)/((s + 0.3)(s² + 2.1e5 s + 1.2e10)), strictly proper with a
2e-7 V/N feedthrough. Its roll-off pair (|s| = 1.1e5 rad/s, 17 kHz) lies beyond the
Nyquist frequency of a 10 kHz loop: use the default ``matched`` discretization (with
``tustin`` those poles land next to z = -1, see :mod:`.discretize`). Its notch
zeros sit at 795 Hz, not at the 732 Hz resonance (the paper's 2-digit rounding).
"""
from __future__ import annotations

import control as ct
import numpy as np

__all__ = ['paper_controller', 'PAPER_GAMMA', 'PAPER_ORDER_FULL', 'PAPER_ORDER_REDUCED',
           'paper_zpk']

PAPER_GAMMA = 1.04
PAPER_ORDER_FULL = 5
PAPER_ORDER_REDUCED = 3


def paper_zpk() -> tuple[np.ndarray, np.ndarray, float]:
    """(zeros, poles, gain) of Eq. 24, in rad/s and V/N."""
    zeros = np.concatenate([[-2.7e15], np.roots([1.0, 344.0, 2.5e7])])
    poles = np.concatenate([[-0.3], np.roots([1.0, 2.1e5, 1.2e10])])
    return zeros, poles, 2e-7


def paper_controller() -> ct.StateSpace:
    """Eq. 24 as a balanced 3-state realization (input e = Fmc - Fm in N, output V)."""
    num = 2e-7 * np.polymul([1.0, 2.7e15], [1.0, 344.0, 2.5e7])
    den = np.polymul([1.0, 0.3], [1.0, 2.1e5, 1.2e10])
    K = ct.ss(ct.tf(num, den))
    # balanced realization (same order): well-scaled states for the runtime
    Kb = ct.balred(K, K.nstates, method='truncate')
    return ct.ss(Kb.A, Kb.B, Kb.C, K.D, inputs='e', outputs='U', name='K_paper')
