"""Nonlinear (Hertz-like) contact stiffness, which the paper's linear ke leaves out."""
from __future__ import annotations

from ..params import ParamSpec, positive
from .block import PhysicsBlock


class ContactNonlinearity(PhysicsBlock):
    """Elastic force ``ke * c * (c / reference_compression) ** (exponent - 1)``.

    At ``c = reference_compression`` the stiffness equals the object's ke; Hertz contact
    has ``exponent = 1.5``. The correction to the linear ``ke * c`` is applied as a force
    held over each sample period (semi-explicit), exact in the linear limit.
    """

    name = 'contact_nonlinearity'
    summary = 'nonlinear contact stiffness'
    default_enabled = False
    PARAMETERS = (
        ParamSpec('exponent', 1.5, '1', 'power law of the elastic force (1: linear)',
                  (positive,)),
        ParamSpec('reference_compression', 2e-6, 'm',
                  'compression at which the stiffness equals ke', (positive,)),
    )
