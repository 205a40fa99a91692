"""Thermal drift: the piezo gain drifts slowly as the actuator warms up."""
from __future__ import annotations

from ..params import ParamSpec, finite, positive
from .block import PhysicsBlock


class ThermalDrift(PhysicsBlock):
    """Slow drift of the piezo gain as the actuator warms up.

    The static deflection is multiplied by ``1 + amplitude * (1 - exp(-t / time_constant))``.
    """

    name = 'thermal_drift'
    summary = 'slow drift of the piezo gain'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('amplitude', 0.03, '1', 'relative gain change at thermal equilibrium',
                  (finite,)),
        ParamSpec('time_constant', 30.0, 's', 'warm-up time constant', (positive,)),
    )
