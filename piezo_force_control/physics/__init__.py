"""The plant physics: named blocks composed into :class:`CantileverPlant` (no rclpy)."""
from .acquisition import AcquisitionLatency
from .amplifier import VoltageAmplifier
from .block import PhysicsBlock
from .contact_nonlinearity import ContactNonlinearity
from .creep import LinearCreep
from .delay import TransportDelay
from .dynamics import (CantileverDynamics, PAPER_A, PAPER_ALPHA_E, PAPER_ALPHA_O, PAPER_B,
                       PAPER_SP)
from .hysteresis import Hysteresis
from .micro_object import OBJECT_PRESETS, PRESET_NAMES, MicroObject
from .paired_finger import PairedFinger
from .plant import BLOCKS, NODE_SPECS, CantileverPlant, PlantConfig, PlantSample, SimResult
from .second_mode import SecondMode
from .sensor import DeflectionSensor, ForceSensor, Sensor
from .sensor_dynamics import SensorDynamics
from .thermal_drift import ThermalDrift

__all__ = [
    'AcquisitionLatency', 'BLOCKS', 'NODE_SPECS', 'OBJECT_PRESETS', 'PRESET_NAMES', 'PAPER_A', 'PAPER_ALPHA_E', 'PAPER_ALPHA_O',
    'PAPER_B', 'PAPER_SP', 'Hysteresis', 'CantileverDynamics', 'CantileverPlant',
    'ContactNonlinearity', 'DeflectionSensor', 'ForceSensor', 'LinearCreep', 'MicroObject',
    'PairedFinger',
    'PhysicsBlock', 'PlantConfig', 'PlantSample', 'SecondMode', 'Sensor', 'SensorDynamics',
    'SimResult', 'ThermalDrift', 'TransportDelay', 'VoltageAmplifier',
]
