"""The object measured in contact: its compliance from the measured force against the
compression, and what the amplifier can reach on it.

While the finger presses the object against the force cantilever, each sample gives the
measured force Fm against the compression c = q + delta - gap (the finger's tip position
plus the force cantilever's deflection toward the object, less the unknown gap; see
:mod:`piezo_force_control.physics.micro_object`). :func:`estimate_object` fits the
statics of Eq. 4-6, c = se Fm + c0 (c0 absorbs the gap), with the standard error of se.
:func:`required_voltage` and :func:`feasible_force` use Eq. 15's static gain
alpha/(se + sp) at the low edge of the gain (alpha_o - alpha_e).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InputError

__all__ = ['ObjectEstimate', 'estimate_object', 'required_voltage', 'feasible_force']


@dataclass(frozen=True)
class ObjectEstimate:
    """A fitted object: compliance se (m/N) with its standard error, and ke = 1/se (N/m;
    inf when se is within its uncertainty of 0: stiffer than the sensors resolve)."""

    compliance: float                 #: se, m/N
    compliance_std: float             #: m/N
    offset: float                     #: m, compression at zero force (the gap's share)
    samples: int                      #: in-contact samples used
    residual_rms: float               #: m
    force_span: float                 #: N, the force range the fit saw

    @property
    def stiffness(self) -> float:
        """ke, N/m (inf: not distinguishable from rigid)."""
        return 1.0 / self.compliance if self.compliance > 2 * self.compliance_std else math.inf

    @property
    def stiffness_bounds(self) -> tuple[float, float]:
        """ke's 2-sigma interval, N/m (upper bound inf when se - 2 sigma <= 0)."""
        lo = self.compliance + 2 * self.compliance_std
        hi = self.compliance - 2 * self.compliance_std
        return (1.0 / lo, 1.0 / hi if hi > 0 else math.inf)

    def loop_gain_factor(self, sp: float) -> float:
        """sp/(se + sp): the object's share of the cantilever's static gain (Eq. 15)."""
        return sp / (max(self.compliance, 0.0) + sp)

    def as_dict(self) -> dict:
        return {**asdict(self), 'stiffness': self.stiffness,
                'stiffness_bounds': list(self.stiffness_bounds)}


def estimate_object(force, compression, threshold: float = 5e-5,
                    min_samples: int = 20) -> ObjectEstimate:
    """Fit the compliance se to the in-contact samples: compression = se Fm + c0.

    The compliance, not the stiffness, is fitted: it is what the loop gain depends on
    (sp/(se + sp)), and a stiff object's se is a small number near zero with a clear
    uncertainty where its ke would be a large, ill-conditioned one. The fit wants a force
    range well above the sensors' noise: measured on the in-process gripper, the touch
    alone (0.1-0.5 mN) gives ke 50 % off on the soft object and nothing on the stiff ones,
    the first millinewtons of the squeeze give all three within 3 %.

    Parameters
    ----------
    force, compression : array_like
        Measured force (N) and compression (m, any constant offset) at each sample.
    threshold : float
        N; samples below it are not in contact and are left out.
    min_samples : int
        Fewest in-contact samples to fit.

    Raises
    ------
    InputError
        Too few samples in contact, or a force that did not change.
    """
    F = np.asarray(force, float)
    c = np.asarray(compression, float)
    if F.shape != c.shape:
        raise InputError(f'object estimate: force and compression differ in length '
                         f'({F.size} vs {c.size})')
    use = np.isfinite(F) & np.isfinite(c) & (F > threshold)
    n = int(np.count_nonzero(use))
    if n < min_samples:
        raise InputError(f'object estimate: {n} samples in contact above {threshold:g} N, '
                         f'need {min_samples}')
    Fu, cu = F[use], c[use]
    span = float(np.ptp(Fu))
    if span <= 0:
        raise InputError('object estimate: the force did not change while in contact')
    X = np.column_stack([Fu - Fu.mean(), np.ones(n)])
    coef, *_ = np.linalg.lstsq(X, cu, rcond=None)
    residual = cu - X @ coef
    sigma2 = float(residual @ residual) / max(1, n - 2)
    se = float(coef[0])
    se_std = math.sqrt(sigma2 / float(X[:, 0] @ X[:, 0]))
    return ObjectEstimate(compliance=se, compliance_std=se_std,
                          offset=float(coef[1] - se * Fu.mean()), samples=n,
                          residual_rms=math.sqrt(sigma2), force_span=span)


def required_voltage(force: float, stiffness: float, alpha: float, sp: float) -> float:
    """V of voltage swing that ``force`` N needs on an object of ``stiffness`` N/m at the
    piezo gain ``alpha`` m/V (Eq. 15 statics: Fm = alpha U / (se + sp))."""
    se = 1.0 / stiffness if stiffness > 0 else math.inf
    return force * (se + sp) / alpha


def feasible_force(stiffness: float, alpha_o: float, alpha_e: float, sp: float,
                   available_voltage: float, margin: float = 0.9) -> float:
    """N, the largest force reachable with ``available_voltage`` V of swing on the object,
    at the low edge of the gain (alpha_o - alpha_e) and keeping ``margin`` of the swing
    (the rest for the transient and the hysteresis)."""
    se = 1.0 / stiffness if stiffness > 0 else math.inf
    return margin * available_voltage * (alpha_o - alpha_e) / (se + sp)
