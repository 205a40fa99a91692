"""Thermal drift: the piezo gain drifts slowly as the actuator warms up."""
from __future__ import annotations

from ..params import ParamSpec, finite, one_of, positive
from .block import PhysicsBlock

#: what heats the actuator: the time since power-on, or the drive itself
DRIVES = ('time', 'voltage')


class ThermalDrift(PhysicsBlock):
    """Slow drift of the piezo gain as the actuator warms up.

    The static deflection is multiplied by ``1 + amplitude * theta``, with the relative
    temperature ``theta`` (0 cold, 1 at equilibrium) either

    - ``drive: time``: a warm-up from power-on, ``theta = 1 - exp(-t / time_constant)``;
    - ``drive: voltage``: self-heating by the drive (dielectric and leakage losses grow
      with the voltage squared), ``time_constant * theta' = (U / reference_voltage)^2 -
      theta`` from a cold start: it heats while a high voltage is held and cools after.
    """

    name = 'thermal_drift'
    summary = 'slow drift of the piezo gain'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('amplitude', 0.03, '1', 'relative gain change at thermal equilibrium',
                  (finite,)),
        ParamSpec('time_constant', 30.0, 's', 'warm-up time constant', (positive,)),
        ParamSpec('drive', 'time', '', 'what heats the actuator: time (a warm-up from '
                  'power-on) or voltage (self-heating by the drive)', (one_of(*DRIVES),)),
        ParamSpec('reference_voltage', 30.0, 'V', 'drive: voltage; the voltage whose '
                  'equilibrium temperature gives the gain change amplitude', (positive,)),
    )
