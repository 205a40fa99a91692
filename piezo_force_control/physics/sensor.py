"""Force and deflection sensors: noise, resolution, and optional sensor dynamics."""
from __future__ import annotations

from ..params import ParamSpec, finite, non_negative, positive
from .block import PhysicsBlock


class Sensor(PhysicsBlock):
    """A measurement channel: white noise, quantization, low-pass filter, offset drift.

    Noise and resolution are always applied (set them to 0 for an ideal sensor). The
    filter and the offset drift are sensor dynamics the paper's model lacks; they are
    switched by ``sensor_dynamics.enabled`` of the plant.
    """

    default_enabled = None
    UNIT = ''

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        u = cls.UNIT
        cls.PARAMETERS = (
            ParamSpec('noise_std', cls.NOISE, u, 'standard deviation of white noise',
                      (non_negative,)),
            ParamSpec('resolution', cls.RESOLUTION, u, 'quantization step (0: none)',
                      (non_negative,)),
            ParamSpec('bandwidth', cls.BANDWIDTH, 'Hz',
                      'first-order bandwidth (with sensor_dynamics on)', (positive,)),
            ParamSpec('offset_drift', 0.0, f'{u}/s',
                      'offset drift rate (with sensor_dynamics on)', (finite,)),
        )


class ForceSensor(Sensor):
    """The force sensor measuring Fm (N)."""

    name = 'force_sensor'
    summary = 'force sensor'
    UNIT = 'N'
    NOISE = 2e-6
    RESOLUTION = 1e-7
    BANDWIDTH = 2000.0


class DeflectionSensor(Sensor):
    """The deflection sensor measuring the tip deflection delta (m)."""

    name = 'deflection_sensor'
    summary = 'deflection sensor'
    UNIT = 'm'
    NOISE = 5e-9
    RESOLUTION = 1e-9
    BANDWIDTH = 5000.0

