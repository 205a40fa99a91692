"""A force controller matched to the object, chosen at the squeeze (issue 14; no rclpy).

The paper's fixed design covers the object only as a gain uncertainty (Eq. 17, se = 0):
on a soft object the loop gain falls to sp/(se + sp) and the squeeze slows (20+ ms at
300 N/m). The gripper measures the object in contact, so it can do better:

1. :class:`ObjectMatchedBank`, designed ahead: one H-infinity design per stiffness of a
   log grid, each posed with the object (Eq. 15, ``model.object.stiffness``) and robust to
   alpha_o +- alpha_e and to the estimate's error (``model.object.stiffness_uncertainty``);
   above ``rigid_above`` the fixed design (the object is then <2.5 % of the gain).
2. :class:`ObjectMatcher`, per sample of a grasp: the squeeze starts with the fixed,
   robust design; once the force has risen to ``probe_fraction`` of the set-point, the
   compliance is fitted to everything since the approach
   (:func:`~.object_estimate.estimate_object`: the touch alone cannot resolve a stiff
   object, the first millinewtons of the squeeze can), the set-point is checked against
   what the amplifier can reach on that object (:func:`~.object_estimate.feasible_force`;
   an infeasible one is lowered to the largest safe force, with the voltage it would have
   needed in :attr:`ObjectMatcher.reason`), and the bank's design for that object takes
   over bumplessly (:meth:`~.runtime.ForceController.swap`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from .object_estimate import ObjectEstimate, estimate_object, feasible_force, required_voltage

__all__ = ['ObjectMatchedBank', 'ObjectMatcher', 'MatchDecision']


class ObjectMatchedBank:
    """Controller designs over a stiffness grid (N/m), designed once, ahead of the grasps.

    Parameters
    ----------
    params : mapping
        Controller parameters (the fixed design's); each entry adds
        ``model.object.stiffness``.
    stiffness_min, rigid_above : float
        N/m: the grid's softest point, and the stiffness above which the fixed design runs.
    ratio : float
        Stiffness ratio between neighbouring grid points (the estimate's error the
        designs tolerate is larger: nearest-neighbour choice is off by at most sqrt(ratio)).
    """

    def __init__(self, params: Mapping[str, Any], stiffness_min: float = 100.0,
                 rigid_above: float = 3.0e4, ratio: float = 2.0):
        from .designer import design_in_process
        if not (0 < stiffness_min < rigid_above and ratio > 1):
            raise InputError(f'object bank: need 0 < stiffness_min < rigid_above and ratio '
                             f'> 1, got {stiffness_min:g}, {rigid_above:g}, {ratio:g}')
        self.params = dict(params)
        self.rigid_above = float(rigid_above)
        count = int(math.floor(math.log(rigid_above / stiffness_min) / math.log(ratio))) + 1
        self.stiffness = stiffness_min * ratio ** np.arange(count)
        self.fixed = design_in_process({**self.params, 'model.object.stiffness': 0.0},
                                       'object bank (fixed)')
        self.designs = [design_in_process({**self.params, 'model.object.stiffness': float(k)},
                                          f'object bank ({k:.4g} N/m)')
                        for k in self.stiffness]

    def select(self, stiffness: float):
        """(design stiffness N/m or None for the fixed design, DesignResult) nearest in log."""
        if not stiffness < self.rigid_above:
            return None, self.fixed
        i = int(np.argmin(np.abs(np.log(self.stiffness) - math.log(max(stiffness, 1e-9)))))
        return float(self.stiffness[i]), self.designs[i]


@dataclass
class MatchDecision:
    """What the matcher decided at the probe (SI)."""

    sample: int
    estimate: ObjectEstimate
    design_stiffness: float | None       #: N/m of the chosen design; None: the fixed one
    setpoint: float                      #: N, the set-point kept (lowered if infeasible)
    required_voltage: float              #: V of swing the asked set-point needs
    available_voltage: float             #: V of swing left at the step
    feasible: bool
    reason: str = ''

    def as_dict(self) -> dict[str, Any]:
        return {'sample': self.sample, 'estimate': self.estimate.as_dict(),
                'design_stiffness': self.design_stiffness, 'setpoint_n': self.setpoint,
                'required_voltage_v': self.required_voltage,
                'available_voltage_v': self.available_voltage, 'feasible': self.feasible,
                'reason': self.reason}


@dataclass
class ObjectMatcher:
    """Per-sample companion of a grasp sequencer that matches the controller to the object.

    Parameters
    ----------
    bank : ObjectMatchedBank
    probe_fraction : float
        Share of the set-point the force reaches under the fixed design before the object
        is estimated (0.25: measured, the compliance within ~20 % on the soft object).
    margin : float
        Share of the voltage swing a set-point may use (the rest for the transient and the
        hysteresis).
    """

    bank: ObjectMatchedBank
    probe_fraction: float = 0.25
    margin: float = 0.9
    decision: MatchDecision | None = None
    _force: list = field(default_factory=list, repr=False)
    _compression: list = field(default_factory=list, repr=False)
    _step_voltage: float | None = field(default=None, repr=False)

    def observe(self, sequencer, force: float, compression: float, controller) -> None:
        """Feed sample k (after ``sequencer.step``): the measured force (N) and compression
        (finger position + deflection, m); at the probe, decide and swap ``controller``."""
        phase = sequencer.phase
        if self.decision is not None or phase in ('idle', 'done', 'aborted'):
            return
        if phase in ('approach', 'settle', 'regulate'):
            self._force.append(force)
            self._compression.append(compression)
        if phase != 'regulate':
            return
        if self._step_voltage is None:
            self._step_voltage = float(controller.voltage)
        if force < self.probe_fraction * sequencer.setpoint:
            return
        self._decide(sequencer, controller)

    def _decide(self, sequencer, controller) -> None:
        p = self.bank.params
        try:
            estimate = estimate_object(np.asarray(self._force), np.asarray(self._compression))
        except InputError as exc:
            self.decision = None
            sequencer.notes = getattr(sequencer, 'notes', []) + [f'object estimate: {exc}']
            self._force = [math.nan]          # decide once: keep the fixed design
            return
        ke = estimate.stiffness
        alpha_o, alpha_e, sp = p['model.alpha_o'], p['model.alpha_e'], p['model.sp']
        available = float(p['voltage_max']) - self._step_voltage
        asked = sequencer.setpoint
        needed = required_voltage(asked, ke, alpha_o - alpha_e, sp)
        reachable = feasible_force(ke, alpha_o, alpha_e, sp, available, self.margin)
        feasible = asked <= reachable
        reason = ''
        if not feasible:
            reason = (f'set-point {asked * 1e3:.3g} mN needs {needed:.0f} V of swing on this '
                      f'object (ke ~ {ke:.3g} N/m), {available:.0f} V left: holding '
                      f'{reachable * 1e3:.3g} mN')
            sequencer.setpoint = reachable
        design_ke, design = self.bank.select(ke)
        if design_ke is not None:
            controller.swap(design.controller())
        self.decision = MatchDecision(sequencer.k - 1, estimate, design_ke,
                                      sequencer.setpoint, needed, available, feasible, reason)
