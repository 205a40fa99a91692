"""The gripper's finger as a mode of the force cantilever's mechanics.

The two tips squeeze the object between them: one mechanical system. Exchanging the
finger's position and the force once per sample between two separately integrated plants
is an explicit coupling through the object's stiffness, and at 10 kHz it diverges on
lightly damped objects (a finger pressing a 10 kN/m, 0.1 N s/m object reached 1e15 N,
where the same press settles at 0.49 mN at 100 kHz). With this block on, the finger's tip
is integrated together with the cantilever's modes and the object, in the same exact
zero-order hold; the finger's own piezo (delay, amplifier, hysteresis, creep: the
``finger`` node) gives only its static deflection psi_f, held over the sample.

The tip ``y`` (m, toward the object, zero at rest) obeys
``a y'' + b y' + y = psi_f - sp Fm`` with the finger's own ``D(s)`` and elastic constant;
the object's compression is ``c = delta + y - gap``.
"""
from __future__ import annotations

from ..params import ParamSpec, positive
from .block import PhysicsBlock
from .dynamics import PAPER_A, PAPER_B, PAPER_SP


class PairedFinger(PhysicsBlock):
    """The finger's tip mode ``1 / (a s^2 + b s + 1)``, pushed back by ``sp`` Fm."""

    name = 'paired_finger'
    summary = "the finger's tip integrated with the cantilever and the object"
    default_enabled = False
    PARAMETERS = (
        ParamSpec('a', PAPER_A, 's^2', "the finger's D(s) inertial parameter (its "
                  'dynamics.a)', (positive,)),
        ParamSpec('b', PAPER_B, 's', "the finger's D(s) viscous parameter (its dynamics.b)",
                  (positive,)),
        ParamSpec('sp', PAPER_SP, 'm/N', "the finger's elastic constant: tip deflection per "
                  'tip force (its dynamics.sp)', (positive,)),
    )

    @classmethod
    def from_finger(cls, finger_plant_params) -> dict[str, object]:
        """``paired_finger.*`` parameters for a finger plant's flat parameters."""
        return {'paired_finger.enabled': True,
                **{f'paired_finger.{f}': float(finger_plant_params.get(f'dynamics.{f}',
                                                                      default))
                   for f, default in (('a', PAPER_A), ('b', PAPER_B), ('sp', PAPER_SP))}}
