"""Transport delay between the commanded and the applied voltage."""
from __future__ import annotations

from ..params import ParamSpec, non_negative
from .block import PhysicsBlock


class TransportDelay(PhysicsBlock):
    """A pure delay between the commanded voltage and the piezo (DAC, amplifier, bus)."""

    name = 'delay'
    summary = 'input transport delay'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('time', 5e-4, 's', 'delay, rounded to whole sample periods',
                  (non_negative,)),
    )
