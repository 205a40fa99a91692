"""The library of candidate effects: one class per file, one vocabulary word each.

``CANDIDATES`` maps the vocabulary (``hysteresis``, ``creep``, ``object_dynamics``,
``second_mode``, ``delay``, ``amplifier``, ``thermal_drift``, ``sensor_dynamics``,
``contact_nonlinearity``) to the class; add an effect by adding a file and a line here.
"""
from .amplifier import Amplifier
from .contact_nonlinearity import ContactNonlinearity
from .creep import Creep
from .delay import Delay
from .hysteresis import Hysteresis
from .object_dynamics import ObjectDynamics
from .second_mode import SecondMode
from .sensor_dynamics import SensorDynamics
from .thermal_drift import ThermalDrift

CANDIDATES = {cls.name: cls for cls in (
    Hysteresis, Creep, ObjectDynamics, SecondMode, Delay, Amplifier, ThermalDrift,
    SensorDynamics, ContactNonlinearity)}

#: the vocabulary, with ``none`` for an adequate model
VOCABULARY = tuple(CANDIDATES) + ('none',)

__all__ = ['CANDIDATES', 'VOCABULARY', 'Amplifier', 'ContactNonlinearity', 'Creep', 'Delay',
           'Hysteresis', 'ObjectDynamics', 'SecondMode', 'SensorDynamics', 'ThermalDrift']
