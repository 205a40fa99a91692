"""Voltage amplifier: output limits (always applied), optional bandwidth and slew rate."""
from __future__ import annotations

from ..errors import InputError
from ..params import ParamSpec, finite, positive
from .block import PhysicsBlock


class VoltageAmplifier(PhysicsBlock):
    """The piezo's voltage amplifier.

    ``voltage_min``/``voltage_max`` clip the commanded voltage whether or not the block is
    enabled (a real amplifier always saturates). Enabled, it adds a first-order bandwidth
    and a slew-rate limit, which the paper's model does not have.
    """

    name = 'amplifier'
    summary = 'amplifier bandwidth and slew rate'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('voltage_min', -100.0, 'V', 'lowest output voltage (always applied)',
                  (finite,)),
        ParamSpec('voltage_max', 100.0, 'V', 'highest output voltage (always applied)',
                  (finite,)),
        ParamSpec('bandwidth', 2000.0, 'Hz', 'first-order -3 dB bandwidth', (positive,)),
        ParamSpec('slew_rate', 1e5, 'V/s', 'largest output rate of change', (positive,)),
    )

    def check(self, where: str) -> None:
        if self['voltage_min'] >= self['voltage_max']:
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}amplifier.voltage_min: must be below voltage_max '
                             f'({self["voltage_max"]}), got {self["voltage_min"]}')

