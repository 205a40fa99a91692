"""The second-order D(s) = 1/(a s^2 + b s + 1) sampled exactly, and the fit measures.

The sampled model is the exact zero-order-hold discretization of ``K e^{-s d} D(s)`` (the
voltage held over each period, the deflection sampled before the next voltage: strictly
proper, as the simulator and the loop work). A delay ``d`` (s) that is not a whole number
of periods is exact as well (the modified z-transform), so the fit can absorb an actuator
or logging latency without biasing a and b.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from .result import Estimate


def _expm2(A: np.ndarray, t: float) -> np.ndarray:
    """e^{A t} of a real 2x2 matrix in closed form (scipy's expm costs ms per call)."""
    s = 0.5 * (A[0, 0] + A[1, 1])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    q = cmath.sqrt(s * s - det)
    qt = q * t
    if abs(qt) < 1e-8:
        c, sh = 1.0 + 0j, t + 0j
    else:
        c, sh = cmath.cosh(qt), cmath.sinh(qt) / q
    e = math.exp(s * t)
    M = A - s * np.eye(2)
    return (e * (c.real * np.eye(2) + sh.real * M)).astype(float)


def _gamma(A: np.ndarray, B: np.ndarray, h: float) -> np.ndarray:
    """Integral of e^{A s} B over [0, h] (A invertible)."""
    if h <= 0:
        return np.zeros(2)
    return np.linalg.solve(A, (_expm2(A, h) - np.eye(2)) @ B)


def discrete_second_order(a: float, b: float, period: float, delay: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) in powers of z^-1 of the exact ZOH model of e^{-s delay} / (a s^2 + b s + 1).

    Static gain 1; ``num[0] == 0`` (strictly proper).
    """
    A = np.array([[0.0, 1.0], [-1.0 / a, -b / a]])
    B = np.array([0.0, 1.0 / a])
    T = float(period)
    m = int(math.floor(delay / T + 1e-12)) if delay > 0 else 0
    f = delay / T - m if delay > 0 else 0.0
    f = min(max(f, 0.0), 1.0)
    Phi = _expm2(A, T)
    Ga = _gamma(A, B, (1.0 - f) * T)
    Gb = (_expm2(A, (1.0 - f) * T) @ _gamma(A, B, f * T)) if f > 0 else np.zeros(2)
    tr = Phi[0, 0] + Phi[1, 1]
    det = Phi[0, 0] * Phi[1, 1] - Phi[0, 1] * Phi[1, 0]
    den = np.array([1.0, -tr, det])

    def numer(G):
        # C adj(zI - Phi) G with C = [1, 0]: (z - Phi11) G0 + Phi01 G1
        return np.array([0.0, G[0], -Phi[1, 1] * G[0] + Phi[0, 1] * G[1]])

    na = numer(Ga)
    nb = numer(Gb)
    num = np.zeros(4)
    num[:3] += na
    num[1:4] += nb
    num = np.concatenate([np.zeros(m), num])
    return num, den


def respond(u: np.ndarray, a: float, b: float, period: float, delay: float = 0.0,
            u_initial: float | None = None) -> np.ndarray:
    """Response of the sampled D(s) (static gain 1) to the held voltage ``u``, starting in
    steady state for ``u_initial`` (default ``u[0]``)."""
    num, den = discrete_second_order(a, b, period, delay)
    L = max(num.size, den.size)
    num = np.pad(num, (0, L - num.size))
    den = np.pad(den, (0, L - den.size))
    u0 = float(u[0] if u_initial is None else u_initial)
    zi = scipy.signal.lfilter_zi(num, den) * u0
    y, _ = scipy.signal.lfilter(num, den, u, zi=zi)
    return y


def frequency_response(freqs: np.ndarray, a: float, b: float, period: float,
                       delay: float = 0.0) -> np.ndarray:
    """Complex response of the sampled model at ``freqs`` (Hz)."""
    num, den = discrete_second_order(a, b, period, delay)
    z1 = np.exp(-2j * np.pi * np.asarray(freqs) * period)      # z^-1
    return np.polyval(num[::-1], z1) / np.polyval(den[::-1], z1)


def natural_frequency_and_damping(a: float, b: float) -> tuple[float, float]:
    """(f_n Hz, zeta) of 1/(a s^2 + b s + 1)."""
    wn = 1.0 / math.sqrt(a)
    return wn / (2 * math.pi), 0.5 * b * wn


def a_b_from(fn: float, zeta: float) -> tuple[float, float]:
    wn = 2 * math.pi * fn
    return 1.0 / wn ** 2, 2.0 * zeta / wn


@dataclass
class DynamicsFit:
    """D(s) identified: a (s^2), b (s), with the fit's other figures."""

    a: Estimate
    b: Estimate
    method: str = ''
    gain: float | None = None                #: m/V of the fitted segment (step gain, ...)
    delay: float | None = None               #: s
    natural_frequency: float | None = None   #: Hz
    damping_ratio: float | None = None
    fit_percent: float | None = None         #: NRMSE fit on the fitted window
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.a.ok and self.b.ok

    @property
    def decay_time(self) -> float | None:
        """s, the time constant ``2a/b`` of the ringing's envelope (None unless a and b
        are identified and b > 0)."""
        if not self.ok or not self.b.value > 0:
            return None
        return 2.0 * self.a.value / self.b.value

    def as_dict(self) -> dict:
        out = {'method': self.method, 'gain_m_per_v': self.gain, 'delay_s': self.delay,
               'natural_frequency_hz': self.natural_frequency,
               'damping_ratio': self.damping_ratio, 'fit_percent': self.fit_percent}
        out.update(self.details)
        return out


def covariance_ab(a: float, b: float, cov_logfn_logzeta: np.ndarray
                  ) -> tuple[float, float, float]:
    """(sigma_a, sigma_b, corr) from the covariance of (log fn, log zeta)."""
    J = np.array([[-2 * a, 0.0], [-b, b]])
    c = J @ cov_logfn_logzeta @ J.T
    sa, sb = math.sqrt(max(c[0, 0], 0.0)), math.sqrt(max(c[1, 1], 0.0))
    corr = c[0, 1] / (sa * sb) if sa > 0 and sb > 0 else 0.0
    return sa, sb, float(corr)
