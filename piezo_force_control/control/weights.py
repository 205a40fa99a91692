"""Weighting functions W1, W2 of the H-infinity problem (Section IV-B, Eq. 22-23).

The design bounds (Eq. 22), with S = 1/(1 + K G)::

    |S|     < gamma / |W1|          tracking: 1/W1 is the wanted shape of S
    |S G|   < gamma / |W1 W2|       disturbance (input) rejection

Both inverse weights are first-order lead-lags ``gain (zero_time s + 1)/(pole_time s + 1)``
(:class:`LeadLag`). The paper's choice (Eq. 23)::

    1/W1      = 1e-3 (3 s + 1)/(3e-3 s + 1)
    1/(W1 W2) = 1e-2 (0.1 s + 1)/(1e-3 s + 1)

Derivation from the specifications (:meth:`Weights.from_specs`), as the paper does:

- *No overshoot* → |S| may not exceed 1 at high frequency: 1/W1 → 1 for s → ∞, i.e.
  ``gain·zero_time/pole_time = 1``. With gamma ≈ 1 the loop is then close to
  L = 1/(tau s) and the step response close to first order with time constant tau.
- *Response time* t5 (5 % settling) → a first-order response settles to 5 % in
  ln(20)·tau ≈ 3 tau. A loop gain k times the nominal one (gain uncertainty
  alpha_o ± alpha_e, an object's compliance) slows it to tau/k, so
  ``tau = k_min·t5 / (margin·ln 20)`` = ``pole_time`` of 1/W1.
- *Static error* e0 → |S(0)| <= gamma·gain, and a loop gain k divides the loop gain at DC
  by k: ``gain = k_min·e0 / margin``; then ``zero_time = tau/gain`` (the unit HF level).
- *Disturbance rejection* low-pass at f_c → 1/(W1 W2) rises from the DC bound d0 to the
  HF bound d_inf with its pole at 2 pi f_c: ``pole_time = 1/(2 pi f_c)``,
  ``zero_time = d_inf·pole_time/d0``.

With k_min = 1 and margin 1.1 this gives 1/W1 = 9.1e-4 (3.3 s + 1)/(3.03e-3 s + 1) and
1/(W1 W2) = 1e-2 (0.0995 s + 1)/(9.95e-4 s + 1): Eq. 23 up to the paper's rounding
(tau = 3 ms, 1 ms). The defaults of controller.yaml use k_min = 1 - alpha_e/alpha_o = 0.873
so that the specs hold over the whole gain uncertainty (the paper's Eq. 23 misses them
slightly for the low-gain edge and the flexible object: 0.113 % static error, 10.3 ms).

The effort weight rho adds the output z = rho·U. Nothing else weights U, so without it
D12 = 0 (G is strictly proper), SB10AD's rank assumption (A2) fails and the routine can
loop forever. rho bounds |K S| < gamma/rho (1e-4 N/V: at most 10 V per mN of sudden
error): it sets the controller's high-frequency roll-off, a pole pair at |s| = 2.1e4
rad/s (3.4 kHz) for rho = 1e-4 N/V and 1.7e5 rad/s for 1e-6, at almost no cost in gamma
(gamma_opt 1.016 vs 1.003 with these weights, 1.013 vs 1.0006 with Eq. 23). 1e-4 keeps
that roll-off below the Nyquist frequency of loops from 7 kHz up, where the sampled
controller reproduces K; with 1e-6 the controller's gain at 5 kHz is 2.4x higher and,
discretized with Tustin, it destabilizes objects whose contact mode sits there
(measured; pole-zero matching, the default, still keeps them stable).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import control as ct
import numpy as np

from ..errors import InputError

__all__ = ['LeadLag', 'Weights', 'validate_weight']


@dataclass(frozen=True)
class LeadLag:
    """``gain (zero_time s + 1) / (pole_time s + 1)`` (times in s, both > 0 or both 0)."""

    gain: float
    zero_time: float
    pole_time: float

    def validate(self, where: str) -> None:
        """Raise InputError (naming ``where.field``) unless stable, min-phase, biproper."""
        for field in ('gain', 'zero_time', 'pole_time'):
            value = getattr(self, field)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)):
                raise InputError(f'{where}.{field}: must be a finite number, got {value!r}')
        if self.gain <= 0:
            raise InputError(f'{where}.gain: must be > 0, got {self.gain!r}')
        if self.zero_time < 0:
            raise InputError(f'{where}.zero_time: must be >= 0 (a negative time is a '
                             f'right-half-plane zero: non-minimum-phase weight), '
                             f'got {self.zero_time!r}')
        if self.pole_time < 0:
            raise InputError(f'{where}.pole_time: must be >= 0 (a negative time is an '
                             f'unstable pole), got {self.pole_time!r}')
        if (self.zero_time > 0) != (self.pole_time > 0):
            raise InputError(f'{where}.pole_time: must be > 0 exactly when zero_time is '
                             f'(else the weight is not biproper and its inverse is '
                             f'improper), got {self.pole_time!r}')

    def tf(self) -> ct.TransferFunction:
        """The lead-lag as a transfer function."""
        if self.zero_time == 0 and self.pole_time == 0:
            return ct.tf([self.gain], [1.0])
        return ct.tf([self.gain * self.zero_time, self.gain], [self.pole_time, 1.0])

    @property
    def hf_gain(self) -> float:
        """Gain for s → ∞."""
        if self.pole_time == 0:
            return self.gain
        return self.gain * self.zero_time / self.pole_time


def validate_weight(weight: ct.TransferFunction, where: str) -> None:
    """Raise InputError unless ``weight`` is SISO, finite, biproper, stable, min-phase.

    W1 and W2 enter the generalized plant and their inverses the bounds of Eq. 22: an
    unstable or imaginary-axis pole cannot be stabilized by K (SB10AD assumption A1), a
    right-half-plane zero makes the inverse unstable, and a non-biproper weight has an
    improper inverse.
    """
    if weight.ninputs != 1 or weight.noutputs != 1:
        raise InputError(f'{where}: must be SISO')
    num = np.trim_zeros(np.atleast_1d(np.asarray(weight.num[0][0], float)), 'f')
    den = np.trim_zeros(np.atleast_1d(np.asarray(weight.den[0][0], float)), 'f')
    if num.size == 0 or not np.all(np.isfinite(num)) or not np.all(np.isfinite(den)):
        raise InputError(f'{where}: coefficients must be finite and not all zero')
    if num.size != den.size:
        raise InputError(f'{where}: must be biproper (numerator degree {num.size - 1}, '
                         f'denominator degree {den.size - 1})')
    poles = np.roots(den) if den.size > 1 else np.array([])
    zeros = np.roots(num) if num.size > 1 else np.array([])
    if np.any(poles.real >= 0):
        raise InputError(f'{where}: must be stable (pole at {poles[poles.real >= 0][0]:.4g})')
    if np.any(zeros.real >= 0):
        raise InputError(f'{where}: must be minimum phase (zero at '
                         f'{zeros[zeros.real >= 0][0]:.4g})')


@dataclass(frozen=True)
class Weights:
    """The two inverse weights of Eq. 23 and the effort weight rho (N/V).

    ``W1 = 1/w1_inv``, ``W2 = w1_inv/w1w2_inv`` (so that W1 W2 = 1/w1w2_inv).
    """

    w1_inv: LeadLag
    w1w2_inv: LeadLag
    effort: float
    source: str = 'explicit'

    def validate(self, where: str = 'weights') -> 'Weights':
        """Check every weight; returns self. Raises InputError naming the field."""
        self.w1_inv.validate(f'{where}.w1_inv')
        self.w1w2_inv.validate(f'{where}.w1w2_inv')
        if not (math.isfinite(self.effort) and self.effort > 0):
            raise InputError(f'{where}.effort: must be > 0 (without an effort weight D12 '
                             f'is rank deficient and SB10AD may not terminate), '
                             f'got {self.effort!r}')
        validate_weight(self.W1(), f'{where}: W1')
        validate_weight(self.W2(), f'{where}: W2')
        return self

    def W1(self) -> ct.TransferFunction:
        """Tracking weight W1 = 1/(1/W1)."""
        return ct.tf(self.w1_inv.tf().den[0][0], self.w1_inv.tf().num[0][0])

    def W1W2(self) -> ct.TransferFunction:
        """Disturbance weight W1 W2."""
        inv = self.w1w2_inv.tf()
        return ct.tf(inv.den[0][0], inv.num[0][0])

    def W2(self) -> ct.TransferFunction:
        """W2 = (W1 W2)/W1, multiplied out exactly (order 2 for two lead-lags)."""
        a, b = self.w1_inv.tf(), self.w1w2_inv.tf()
        num = np.polymul(a.num[0][0], b.den[0][0])
        den = np.polymul(a.den[0][0], b.num[0][0])
        return ct.tf(num, den)

    def as_dict(self) -> dict[str, Any]:
        """Plain numbers for JSON and printing."""
        return {'source': self.source, 'effort': self.effort,
                'w1_inv': asdict(self.w1_inv), 'w1w2_inv': asdict(self.w1w2_inv)}

    # --- constructors ------------------------------------------------------------------
    @classmethod
    def paper(cls, effort: float = 1e-4) -> 'Weights':
        """Eq. 23 of the paper, with the effort weight it does not state."""
        return cls(LeadLag(1e-3, 3.0, 3e-3), LeadLag(1e-2, 0.1, 1e-3), effort, 'paper')

    @classmethod
    def from_specs(cls, response_time: float, static_error: float,
                   rejection_cutoff: float, rejection_dc_gain: float = 1e-2,
                   rejection_hf_gain: float = 1.0, gain_min: float = 1.0,
                   design_margin: float = 1.0, effort: float = 1e-4,
                   where: str = 'specs') -> 'Weights':
        """Weights from the specifications (see the module docstring for the derivation).

        Parameters
        ----------
        response_time : float
            Wanted 5 % settling time of a step (s).
        static_error : float
            Wanted static error (fraction of the reference).
        rejection_cutoff : float
            Cut-off of the disturbance-rejection bound (Hz).
        rejection_dc_gain, rejection_hf_gain : float
            Bounds on |S G| below and above the cut-off (N/V).
        gain_min : float
            Lowest loop gain, relative to the nominal, for which the specs must hold
            (1 - alpha_e/alpha_o for the paper's uncertainty).
        design_margin : float
            Allowance for gamma > 1 (>= 1).
        effort : float
            Control-effort weight rho (N/V).
        """
        checks = {'response_time': response_time, 'static_error': static_error,
                  'rejection_cutoff': rejection_cutoff,
                  'rejection_dc_gain': rejection_dc_gain,
                  'rejection_hf_gain': rejection_hf_gain, 'gain_min': gain_min}
        for name, value in checks.items():
            if not (math.isfinite(value) and value > 0):
                raise InputError(f'{where}.{name}: must be > 0, got {value!r}')
        if static_error >= 1:
            raise InputError(f'{where}.static_error: must be < 1, got {static_error!r}')
        if not (math.isfinite(design_margin) and design_margin >= 1):
            raise InputError(f'{where}.design_margin: must be >= 1, got {design_margin!r}')
        if rejection_hf_gain <= rejection_dc_gain:
            raise InputError(f'{where}.rejection_hf_gain: must be > rejection_dc_gain '
                             f'({rejection_dc_gain:g}), got {rejection_hf_gain!r}')
        tau = gain_min * response_time / (design_margin * math.log(20.0))
        eps = gain_min * static_error / design_margin
        w1_inv = LeadLag(gain=eps, zero_time=tau / eps, pole_time=tau)
        pole = 1.0 / (2.0 * math.pi * rejection_cutoff)
        w1w2_inv = LeadLag(gain=rejection_dc_gain,
                           zero_time=rejection_hf_gain * pole / rejection_dc_gain,
                           pole_time=pole)
        return cls(w1_inv, w1w2_inv, effort, 'specs').validate('weights')

    @classmethod
    def from_params(cls, params: Mapping[str, Any], where: str = '') -> 'Weights':
        """From resolved controller parameters (``weights.source`` chooses the form)."""
        prefix = f'{where}: ' if where else ''
        if params['weights.source'] == 'specs':
            from .nominal import loop_gain_floor
            gain_min = loop_gain_floor(params)
            try:
                return cls.from_specs(
                    params['specs.response_time'], params['specs.static_error'],
                    params['specs.rejection_cutoff'], params['specs.rejection_dc_gain'],
                    params['specs.rejection_hf_gain'], gain_min,
                    params['specs.design_margin'], params['weights.effort'])
            except InputError as exc:
                raise InputError(f'{prefix}{exc}') from None
        weights = cls(LeadLag(params['weights.w1_inv.gain'],
                              params['weights.w1_inv.zero_time'],
                              params['weights.w1_inv.pole_time']),
                      LeadLag(params['weights.w1w2_inv.gain'],
                              params['weights.w1w2_inv.zero_time'],
                              params['weights.w1w2_inv.pole_time']),
                      params['weights.effort'], 'explicit')
        try:
            return weights.validate('weights')
        except InputError as exc:
            raise InputError(f'{prefix}{exc}') from None
