"""The force cantilever's linear part: Eq. 1-4 and 19 of the paper.

    a * d2(delta)/dt2 + b * d(delta)/dt + delta = sp * F + psi(U),
    D(s) = 1 / (a s^2 + b s + 1),

with ``dp`` the anhysteretic piezo gain (``psi = dp * U`` with hysteresis and creep off).
"""
from __future__ import annotations

from ..params import ParamSpec, positive
from .block import PhysicsBlock

#: the paper's identified values (Section III), SI
PAPER_ALPHA_O = 502e-9   # m/V
PAPER_ALPHA_E = 64e-9    # m/V
PAPER_SP = 1.931e-3      # m/N
PAPER_A = 4.722e-8       # s^2
PAPER_B = 1.304e-5       # s

#: dp of the Bouc-Wen calibration (ident.bouc_wen_calibration, beta 0.02 1/V, gamma 0.01
#: 1/V, default creep): the 0.1 Hz +-50 V loop then has alpha_o 502e-9, alpha_e 64e-9 m/V.
CALIBRATED_DP = 5.9438611e-7


class CantileverDynamics(PhysicsBlock):
    """Elastic constant ``sp``, piezo gain ``dp`` and the second-order D(s)."""

    name = 'dynamics'
    summary = 'cantilever D(s), sp, dp'
    PARAMETERS = (
        ParamSpec('a', PAPER_A, 's^2', 'inertial parameter of D(s) = 1/(a s^2 + b s + 1)',
                  (positive,)),
        ParamSpec('b', PAPER_B, 's', 'viscous parameter of D(s)', (positive,)),
        ParamSpec('sp', PAPER_SP, 'm/N', 'elastic constant: tip deflection per tip force',
                  (positive,)),
        ParamSpec('dp', CALIBRATED_DP, 'm/V',
                  'anhysteretic piezo gain (slope of psi with hysteresis off)', (positive,)),
    )
