"""Creep: the slow drift of the deflection after a voltage step (Fig. 7 of the paper).

The linear creep operator ``psi_creep = sum_i k_i / (tau_i s + 1) * U`` adds a few percent
of the step over tens of seconds. It is linear, so it is discretized exactly.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..params import ParamSpec, finite, positive
from .block import PhysicsBlock

#: the kernel's creep slots: a logarithmic creep (a constant rise per decade of time, as
#: piezos show) over 4-5 decades needs about two terms a decade to be followed within
#: 0.1 % of its rise; one a decade leaves a ripple of ~6 %
MAX_TERMS = 8
#: creep time constants per decade of time: a logarithmic creep is followed within
#: 0.1 % of its rise by terms this dense, to ~6 % by one a decade (measured on
#: log10(1 + t/t0) over 20 ms-12 s, t0 10-50 ms: 99.9 % against 93.8 % NRMSE)
TERMS_PER_DECADE = 2


def spread_time_constants(t_lo: float, t_hi: float) -> list[float]:
    """s, creep time constants from ``t_lo`` to ``t_hi``, :data:`TERMS_PER_DECADE` a
    decade (at most :data:`MAX_TERMS`, evenly spread in log): the terms ``identify``
    fits over a hold and ``diagnose`` adds to a model without creep."""
    decades = math.log10(t_hi / t_lo)
    n = min(MAX_TERMS, int(math.ceil(TERMS_PER_DECADE * decades - 1e-9)) + 1)
    return [float(t) for t in np.geomspace(t_lo, t_hi, n)]


class LinearCreep(PhysicsBlock):
    """Sum of first-order creep terms acting on the voltage."""

    name = 'creep'
    summary = 'linear creep operator'
    default_enabled = True
    PARAMETERS = (
        ParamSpec('gains', [1.0e-8, 1.5e-8], 'm/V', 'static gain k_i of each creep term',
                  (finite,)),
        ParamSpec('time_constants', [2.0, 20.0], 's', 'time constant tau_i of each term',
                  (positive,)),
    )

    def check(self, where: str) -> None:
        if len(self['gains']) != len(self['time_constants']):
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}creep.time_constants: needs one per gain '
                             f'({len(self["gains"])}), got {len(self["time_constants"])}')
        if len(self['gains']) > MAX_TERMS:
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}creep.gains: at most {MAX_TERMS} terms, '
                             f'got {len(self["gains"])}')

