"""Nonlinear (Hertz-like) contact stiffness, which the paper's linear ke leaves out."""
from __future__ import annotations

from ..params import ParamSpec, positive
from .block import PhysicsBlock


class ContactNonlinearity(PhysicsBlock):
    """Elastic force ``ke * c * (c / reference_compression) ** (exponent - 1)``.

    At ``c = reference_compression`` the secant stiffness equals the object's ke (a
    Hertz law ``k_h c^1.5`` with tangent stiffness ``k_t`` at ``c_t``: exponent 1.5,
    reference compression ``2.25 c_t (ke / k_t)^2``). The correction to the linear
    ``ke * c`` is a force held over each sample period at its value for the period's mid
    compression (implicit, solved by Newton in the kernel: stable however much the law
    stiffens beyond ke), exact in the linear limit.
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
