"""The manipulated micro-object: mass, damping, stiffness, unilateral contact (Eq. 4-6).

In contact the object's compression is ``c = delta + q - gap`` (``q``: the finger's tip
position toward the object) and it pushes back with the manipulation force

    Fm = me * c'' + ce * c' + ke * c   (>= 0: an object cannot pull).

Contact is lost when Fm would turn negative; the object then relaxes on its own and
contact returns when the tip reaches its surface again. The sample in which the tip first
meets the object is integrated in ``touch_substeps`` sub-steps (exact ZOH matrices of
T/n): detected only at the sample's end, the touch would start with the object already
compressed by up to a sample's relative travel (rigid object, 10 kHz, 0.25 mm/s: a 2.2
mN spike against 0.40 mN resolved at 1 MHz).
"""
from __future__ import annotations

from ..errors import InputError
from ..params import ParamSpec, non_negative, one_of
from .block import PhysicsBlock

#: preset -> (stiffness N/m, damping N s/m, mass kg). See README "Micro-object presets".
#: - soft: a 100 um polymer/elastomer bead (E ~ 14 MPa) pressed 10 um between flat tips
#:   (Hertz, two contacts in series: ke = E* sqrt(R c/2) ~ 300 N/m; PDMS of the same size
#:   is ~10x softer), loss factor 0.15 at 100 Hz (ce = 0.15 ke / (2 pi 100 Hz)), and about
#:   its own mass; sp/(se+sp) = 0.37: the fixed design's loop gain falls to a third;
#: - flexible: sp/(se+sp) = 0.885, the softest object inside the +-alpha_e/alpha_o =
#:   +-12.7 % gain uncertainty the paper's fixed H-infinity design covers;
#: - rigid: glass or silicon, sp/(se+sp) = 0.995.
OBJECT_PRESETS = {
    'soft': (3.0e2, 0.07, 1.0e-9),
    'flexible': (4.0e3, 0.2, 1.0e-6),
    'rigid': (1.0e5, 1.0, 1.0e-7),
}
#: the preset names, softest first (every list of presets is built from this)
PRESET_NAMES = ('none', *OBJECT_PRESETS, 'custom')


def _at_least_one(value) -> str | None:
    return None if value >= 1 else f'must be >= 1, got {value}'


class MicroObject(PhysicsBlock):
    """Micro-object in contact with the tip; ``preset: none`` means no object at all."""

    name = 'object'
    summary = 'micro-object in contact'
    PARAMETERS = (
        ParamSpec('preset', 'flexible', '',
                  ' | '.join(PRESET_NAMES) + ' (custom uses stiffness/damping/mass)',
                  (one_of(*PRESET_NAMES),)),
        ParamSpec('stiffness', 4.0e3, 'N/m', 'ke of a custom object', (non_negative,)),
        ParamSpec('damping', 0.2, 'N s/m', 'ce of a custom object', (non_negative,)),
        ParamSpec('mass', 1.0e-6, 'kg', 'effective mass me of a custom object',
                  (non_negative,)),
        ParamSpec('gap', 0.0, 'm', 'distance from the tip at rest to the object surface '
                  '(0: touching)', (non_negative,)),
        ParamSpec('touch_substeps', 32, '', 'sub-steps of the sample in which the object '
                  'is first touched (1: none; the touch is then resolved to a whole sample)',
                  (_at_least_one,)),
    )

    @property
    def present(self) -> bool:
        return self['preset'] != 'none'

    def properties(self) -> tuple[float, float, float]:
        """``(ke N/m, ce N s/m, me kg)`` of the selected preset or custom values."""
        preset = self['preset']
        if preset in OBJECT_PRESETS:
            return OBJECT_PRESETS[preset]
        return self['stiffness'], self['damping'], self['mass']

    def check(self, where: str) -> None:
        if self['preset'] == 'custom' and self['stiffness'] <= 0:
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}object.stiffness: must be > 0 for a custom object, '
                             f'got {self["stiffness"]}')
