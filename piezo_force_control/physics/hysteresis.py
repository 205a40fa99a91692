"""Rate-independent hysteresis of the piezo: the Bouc-Wen operator.

Normalized form used by the same lab (Rakotondrabe et al.): the static deflection is
``psi = dp * (U - h)`` (dp of the dynamics block) with the hysteretic state ``h`` (V) obeying

    dh/dt = alpha * dU/dt - beta * |dU/dt| * h - gamma * dU/dt * |h|.

It is rate-independent, so the simulator integrates it exactly in U (piecewise
exponential in |dU|), not in time: a 100 V step in one sample is as exact as a slow sine.
The defaults are calibrated so that a 0.1 Hz, +-50 V sine gives the paper's quadrilateral
slopes alpha_o = 502e-9 m/V and alpha_e = 64e-9 m/V
(:func:`piezo_force_control.ident.bouc_wen_calibration.calibrate_bouc_wen`); the loop is
then 11 % of its height wide at 0 V.
"""
from __future__ import annotations

from ..errors import InputError
from ..params import ParamSpec, finite, non_negative
from .block import PhysicsBlock


class BoucWenHysteresis(PhysicsBlock):
    """Bouc-Wen hysteresis ``psi = dp (U - h)``; ``dp`` lives in the dynamics block."""

    name = 'hysteresis'
    summary = 'Bouc-Wen rate-independent hysteresis'
    default_enabled = True
    PARAMETERS = (
        ParamSpec('alpha', 0.24378013, '1', 'Bouc-Wen alpha: initial dh/dU after a reversal',
                  (finite,)),
        ParamSpec('beta', 0.02, '1/V', 'Bouc-Wen beta (saturation)', (non_negative,)),
        ParamSpec('gamma', 0.01, '1/V', 'Bouc-Wen gamma (asymmetry of the saturation)',
                  (finite,)),
    )

    def check(self, where: str) -> None:
        if abs(self['gamma']) > self['beta']:
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}hysteresis.gamma: |gamma| must not exceed beta '
                             f'({self["beta"]}) for a bounded loop, got {self["gamma"]}')
