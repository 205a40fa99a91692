"""The switch for sensor filtering and offset drift (the fields live on each sensor)."""
from __future__ import annotations

from .block import PhysicsBlock


class SensorDynamics(PhysicsBlock):
    """Switch for the sensors' filtering and offset drift (fields live per sensor)."""

    name = 'sensor_dynamics'
    summary = 'sensor filtering and offset drift'
    default_enabled = False
