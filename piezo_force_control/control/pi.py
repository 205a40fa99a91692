"""A PI force controller tuned on the nominal model, as a user would first try.

Tuning rule (documented so the comparison with H-infinity is fair and reproducible):
``PI(s) = ki (1 + s/wz)/s`` with

1. the PI zero ``wz = zero_ratio x w_r`` above the plant resonance w_r (4600 rad/s):
   a proportional gain large enough to act below the resonance lifts the 24 dB resonance
   peak (zeta = 0.03) and destabilizes the loop, so the PI is integral-dominant;
2. ``ki`` as large as the gain margin ``gain_margin`` (dB) allows, found by bisection on
   the computed margin of the continuous loop G·PI. The phase crosses -180 deg at the
   resonance, so this is "raise the gain until the resonance rings, then back off".

With the paper's model (6 dB, zero_ratio 2): ki ≈ 5.5e5 V/(N s), crossover ≈ 140 rad/s,
5 % settling ≈ 22 ms, no overshoot, zero static error (a true integrator); the usual
decade-below-resonance rule (crossover 460 rad/s) would be unstable.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np

from ..errors import SynthesisError

__all__ = ['pi_controller', 'pi_gains']


def _gain_margin_db(G: ct.LTI, ki: float, wz: float) -> float:
    C = ct.tf([ki / wz, ki], [1.0, 0.0])
    gm, *_ = ct.stability_margins(ct.tf(G) * C)
    return 20 * math.log10(gm) if gm and math.isfinite(gm) and gm > 0 else math.inf


def pi_gains(G: ct.LTI, gain_margin_db: float = 6.0, zero_ratio: float = 2.0
             ) -> tuple[float, float]:
    """(kp, ki) of the rule above for the plant ``G`` (N/V)."""
    poles = ct.ss(G).poles()
    if not len(poles):
        raise SynthesisError('PI tuning needs a dynamic plant model')
    w_r = float(np.max(np.abs(poles)))
    wz = zero_ratio * w_r
    g0 = abs(float(np.real(ct.dcgain(G))))
    lo, hi = 1e-6 * w_r / g0, 1e3 * w_r / g0
    if _gain_margin_db(G, lo, wz) < gain_margin_db:
        raise SynthesisError('PI tuning: no integral gain reaches the gain margin')
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if _gain_margin_db(G, mid, wz) >= gain_margin_db:
            lo = mid
        else:
            hi = mid
    ki = lo
    return ki / wz, ki


def pi_controller(G: ct.LTI, gain_margin_db: float = 6.0, zero_ratio: float = 2.0
                  ) -> ct.StateSpace:
    """The PI of :func:`pi_gains` as a 1-state StateSpace (input e in N, output V)."""
    kp, ki = pi_gains(G, gain_margin_db, zero_ratio)
    return ct.ss([[0.0]], [[1.0]], [[ki]], [[kp]], inputs='e', outputs='U', name='K_pi')
