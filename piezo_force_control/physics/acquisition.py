"""The acquisition's latency: the sensors' samples taken a fraction of a period late."""
from __future__ import annotations

from ..params import ParamSpec, non_negative
from .block import PhysicsBlock


class AcquisitionLatency(PhysicsBlock):
    """Latency of the measurement chain (both sensors), shorter than one sample period.

    A real acquisition samples its channels after an analog anti-alias filter (a 2nd-order
    Butterworth at f_c delays by sqrt(2)/(2 pi f_c) at low frequencies: 11 us at 20 kHz)
    and a converter's own latency: the sample labelled t_k is the signal at t_k - latency.
    The kernel takes it exactly on the mechanical state (the modes and the object
    propagated over T - latency of the period before t_k, the same held inputs), so it is
    a true delay of the sensed signals, not a low-pass. Whole periods of delay belong to
    the ``delay`` block. Always applied (0: none); ``identify`` measures it from the step
    response when the step fit's 95 % interval excludes zero.
    """

    name = 'acquisition'
    summary = 'latency of the sensors\' acquisition'
    default_enabled = None
    PARAMETERS = (
        ParamSpec('latency', 0.0, 's',
                  'the sensors sample the signal this long before t_k (below one period)',
                  (non_negative,)),
    )
