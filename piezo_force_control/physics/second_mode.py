"""A second bending mode of the cantilever, which D(s) of the paper leaves out."""
from __future__ import annotations

import math

from ..params import ParamSpec, positive, probability
from .block import PhysicsBlock


class SecondMode(PhysicsBlock):
    """A second resonance in parallel with D(s): ``(1-w) D(s) + w D2(s)``, DC gain kept 1.

    ``D2(s) = 1 / (s^2/w2^2 + 2 zeta s / w2 + 1)`` with ``w2 = 2 pi frequency``.
    """

    name = 'second_mode'
    summary = 'second bending mode'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('frequency', 4600.0, 'Hz', 'natural frequency of the second mode',
                  (positive,)),
        ParamSpec('damping', 0.02, '1', 'damping ratio zeta of the second mode',
                  (positive,)),
        ParamSpec('weight', 0.05, '1', 'share w of the static deflection in the mode',
                  (probability,)),
    )

    def modal_coefficients(self) -> tuple[float, float]:
        """``(a2, b2)`` of ``a2 s^2 + b2 s + 1``: s^2 and s."""
        omega = 2.0 * math.pi * self['frequency']
        return 1.0 / omega ** 2, 2.0 * self['damping'] / omega
