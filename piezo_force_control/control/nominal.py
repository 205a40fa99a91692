"""Linear models of the voltage → force transfer (Eq. 6 and Eq. 18 of the paper).

- :func:`nominal_model`: the design model G(s) = (alpha_o/sp)·D(s), D = 1/(a s² + b s + 1)
  (Eq. 18). It neglects the object (se = 0, Eq. 17): its gain is uncertain by
  ±alpha_e/alpha_o, and the object's compliance lowers the static gain by sp/(se + sp).
- :func:`object_model`: the exact linear transfer for an object (me, ce, ke) in contact,
  hysteresis and creep off (Eq. 6 with psi(U) = alpha·U·D(s))::

      H(s) = alpha / ( (a s² + b s + 1)/(me s² + ce s + ke) + sp )

  what the simulator computes with hysteresis and creep switched off; the robustness
  checks use it, and a design matched to a measured object (``model.object.*``, Eq. 15)
  is posed with it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import control as ct
import numpy as np

from ..physics.micro_object import OBJECT_PRESETS as _PHYSICS_PRESETS

from ..errors import InputError

__all__ = ['nominal_model', 'object_model', 'ObjectParams', 'OBJECT_PRESETS',
           'resonance_frequency', 'interpolate_object', 'nominal_from_params',
           'design_object', 'static_gain', 'loop_gain_floor']


@dataclass(frozen=True)
class ObjectParams:
    """A micro-object in contact: stiffness ke (N/m), damping ce (N s/m), mass me (kg)."""

    stiffness: float
    damping: float
    mass: float

    @property
    def compliance(self) -> float:
        """se = 1/ke (m/N)."""
        return 1.0 / self.stiffness


#: the simulator's object presets (config/cantilever.yaml ``object.preset``), from the one
#: table in :mod:`piezo_force_control.physics.micro_object`.
OBJECT_PRESETS = {name: ObjectParams(stiffness=ke, damping=ce, mass=me)
                  for name, (ke, ce, me) in _PHYSICS_PRESETS.items()}


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)
                and value > 0):
            raise InputError(f'{name}: must be a finite number > 0, got {value!r}')


def nominal_model(alpha_o: float, sp: float, a: float, b: float) -> ct.TransferFunction:
    """G(s) = (alpha_o/sp) / (a s² + b s + 1) in N/V (Eq. 18).

    Parameters
    ----------
    alpha_o : float
        Nominal piezo gain (m/V).
    sp : float
        Elastic constant of the cantilever (m/N).
    a, b : float
        Coefficients of D(s) (s², s).
    """
    _check_positive(**{'model.alpha_o': alpha_o, 'model.sp': sp, 'model.a': a,
                       'model.b': b})
    return ct.tf([alpha_o / sp], [a, b, 1.0], inputs='U', outputs='Fm', name='G')


def design_object(params: Mapping[str, Any]) -> ObjectParams | None:
    """The object the design is matched to (``model.object.*``), or None (Eq. 17)."""
    ke = params.get('model.object.stiffness', 0.0)
    if not ke:
        return None
    return ObjectParams(stiffness=float(ke), damping=float(params['model.object.damping']),
                        mass=float(params['model.object.mass']))


def nominal_from_params(params: Mapping[str, Any], alpha: float | None = None
                        ) -> ct.TransferFunction:
    """The design model from flat ``model.*`` parameters (``alpha`` overrides alpha_o):
    :func:`nominal_model` (Eq. 18), or :func:`object_model` (Eq. 15) when
    ``model.object.stiffness`` names the object in contact."""
    alpha = params['model.alpha_o'] if alpha is None else alpha
    obj = design_object(params)
    if obj is None:
        return nominal_model(alpha, params['model.sp'], params['model.a'], params['model.b'])
    return object_model(alpha, params['model.sp'], params['model.a'], params['model.b'], obj)


def static_gain(alpha: float, sp: float, stiffness: float | None) -> float:
    """Static voltage -> force gain alpha/(se + sp) in N/V (se = 1/ke; None or 0: rigid)."""
    se = 1.0 / stiffness if stiffness else 0.0
    return alpha / (se + sp)


def loop_gain_floor(params: Mapping[str, Any]) -> float:
    """Lowest loop gain relative to the design model that the design must tolerate:
    alpha_o - alpha_e, and for a matched object also its stiffness (1 - uncertainty)."""
    floor = 1.0 - params['model.alpha_e'] / params['model.alpha_o']
    obj = design_object(params)
    if obj is not None:
        u = params['model.object.stiffness_uncertainty']
        sp = params['model.sp']
        floor *= static_gain(1.0, sp, obj.stiffness * (1.0 - u)) / static_gain(
            1.0, sp, obj.stiffness)
    return floor


def object_model(alpha: float, sp: float, a: float, b: float, obj: ObjectParams | None
                 ) -> ct.TransferFunction:
    """Voltage → force transfer with an object in contact (Eq. 6), in N/V.

    ``obj=None`` is the infinitely rigid limit of the paper's Eq. 17 (se = 0), i.e. the
    nominal model G(s); an object's compliance adds ``(a s² + b s + 1)/(me s² + ce s + ke)``
    to sp in the denominator, so the static gain is alpha/(se + sp).
    """
    if obj is None:
        return nominal_model(alpha, sp, a, b)
    _check_positive(alpha=alpha, sp=sp, a=a, b=b, **{'object.stiffness': obj.stiffness})
    for name, value in (('object.damping', obj.damping), ('object.mass', obj.mass)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(f'{name}: must be >= 0, got {value!r}')
    me, ce, ke = obj.mass, obj.damping, obj.stiffness
    # H = alpha (me s² + ce s + ke) / ((a s² + b s + 1) + sp (me s² + ce s + ke))
    num = alpha * np.array([me, ce, ke])
    den = np.array([a + sp * me, b + sp * ce, 1.0 + sp * ke])
    return ct.tf(num, den, inputs='U', outputs='Fm', name='H')


def resonance_frequency(a: float, b: float | None = None) -> float:
    """Undamped natural frequency of D(s) = 1/(a s² + b s + 1) in Hz (about 732 Hz)."""
    return 1.0 / (2.0 * math.pi * math.sqrt(a))


def interpolate_object(fraction: float, soft: ObjectParams = OBJECT_PRESETS['flexible'],
                       hard: ObjectParams = OBJECT_PRESETS['rigid']) -> ObjectParams:
    """Object between ``soft`` (fraction 0) and ``hard`` (1), log-linearly in each value."""
    def mix(x: float, y: float) -> float:
        if x <= 0 or y <= 0:
            return (1 - fraction) * x + fraction * y
        return math.exp((1 - fraction) * math.log(x) + fraction * math.log(y))
    return ObjectParams(stiffness=mix(soft.stiffness, hard.stiffness),
                        damping=mix(soft.damping, hard.damping),
                        mass=mix(soft.mass, hard.mass))
