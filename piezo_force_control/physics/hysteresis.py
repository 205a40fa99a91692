"""Rate-independent hysteresis of the piezo: a Bouc-Wen or a Prandtl-Ishlinskii operator.

Both laws act through the hysteretic state ``h`` (V): the static deflection is
``psi = dp * (U - h)`` (dp of the dynamics block).

- ``law: bouc_wen``, the normalized form used by the same lab (Rakotondrabe et al.)::

      dh/dt = alpha * dU/dt - beta * |dU/dt| * h - gamma * dU/dt * |h|

  The defaults are calibrated so that a 0.1 Hz, +-50 V sine gives the paper's
  quadrilateral slopes alpha_o = 502e-9 m/V and alpha_e = 64e-9 m/V
  (:func:`piezo_force_control.ident.bouc_wen_calibration.calibrate_bouc_wen`); the loop is
  then 11 % of its height wide at 0 V.
- ``law: prandtl_ishlinskii``: a weighted sum of play (backlash) operators
  ``F_r[U]`` of thresholds ``r_i`` (V), ``h = sum_i w_i (U - F_ri[U])``, so that
  ``psi = dp ((1 - sum w_i) U + sum w_i F_ri[U])``. Its minor loops close and nest as a
  real piezo's do (a Bouc-Wen loop drifts), and its weights enter linearly, so that they
  are identified by least squares. Non-negative weights give a bounded loop whose slope
  grows along each branch; ``sum w_i`` is the drop of the slope right after a reversal
  (Bouc-Wen's alpha).

Both are rate-independent, so the simulator integrates them exactly in U, not in time:
a 100 V step in one sample is as exact as a slow sine.
"""
from __future__ import annotations

from ..errors import InputError
from ..params import ParamSpec, finite, non_negative, one_of, positive
from .block import PhysicsBlock

#: the hysteresis laws the kernel has
LAWS = ('bouc_wen', 'prandtl_ishlinskii')

#: the kernel's play-operator slots
MAX_PLAY_OPERATORS = 12

#: the default play operators: thresholds spread evenly over a +-50 V loop and weights
#: fitted (least squares, ``law: prandtl_ishlinskii``) to the default Bouc-Wen loop of a
#: 0.1 Hz, +-50 V sine, which they follow to 99.87 % NRMSE
DEFAULT_THRESHOLDS = [3.125, 9.375, 15.625, 21.875, 28.125, 34.375, 40.625, 46.875]
DEFAULT_WEIGHTS = [0.01602, 0.0394, 0.06983, 0.05638, 0.03433, 0.03026, 0.00212, 0.05007]


class Hysteresis(PhysicsBlock):
    """Rate-independent hysteresis ``psi = dp (U - h)``, Bouc-Wen or Prandtl-Ishlinskii;
    ``dp`` lives in the dynamics block."""

    name = 'hysteresis'
    summary = 'rate-independent hysteresis (Bouc-Wen or Prandtl-Ishlinskii)'
    default_enabled = True
    PARAMETERS = (
        ParamSpec('law', 'bouc_wen', '', 'the hysteresis operator: bouc_wen or '
                  'prandtl_ishlinskii (a weighted sum of play operators)',
                  (one_of(*LAWS),)),
        ParamSpec('alpha', 0.24378013, '1', 'Bouc-Wen alpha: initial dh/dU after a reversal',
                  (finite,)),
        ParamSpec('beta', 0.02, '1/V', 'Bouc-Wen beta (saturation)', (non_negative,)),
        ParamSpec('gamma', 0.01, '1/V', 'Bouc-Wen gamma (asymmetry of the saturation)',
                  (finite,)),
        ParamSpec('play_thresholds', DEFAULT_THRESHOLDS, 'V',
                  'Prandtl-Ishlinskii: threshold r_i of each play operator', (positive,)),
        ParamSpec('play_weights', DEFAULT_WEIGHTS, '1',
                  'Prandtl-Ishlinskii: weight w_i of each play operator, h = sum w_i '
                  '(U - F_ri[U])', (non_negative,)),
    )

    @property
    def law(self) -> str:
        return self['law']

    def check(self, where: str) -> None:
        prefix = f'{where}: ' if where else ''
        if abs(self['gamma']) > self['beta']:
            raise InputError(f'{prefix}hysteresis.gamma: |gamma| must not exceed beta '
                             f'({self["beta"]}) for a bounded loop, got {self["gamma"]}')
        n_r, n_w = len(self['play_thresholds']), len(self['play_weights'])
        if n_r != n_w:
            raise InputError(f'{prefix}hysteresis.play_weights: needs one per threshold '
                             f'({n_r}), got {n_w}')
        if n_r > MAX_PLAY_OPERATORS:
            raise InputError(f'{prefix}hysteresis.play_thresholds: at most '
                             f'{MAX_PLAY_OPERATORS} play operators, got {n_r}')
