"""A force controller matched to the object, chosen at the squeeze (no rclpy).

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
   needed in the decision's ``reason``, and said on the sequencer: ``setpoint_lowered``
   (asked, kept; N) and ``setpoint_note``, which its results carry), and the bank's design
   for that object takes over bumplessly (:meth:`~.runtime.ForceController.swap`).

A swap carries matrices only: the bank's designs run under the limits in force in the
controller when they are applied (``voltage_max`` for the feasibility too is the
controller's at the decision, not the bank's). After a re-design of the controller
(:meth:`ObjectMatchedBank.retarget`) the bank's object designs belong to the old
parameters: until a bank is designed for the new ones, every grasp runs the new fixed
design, and the decisions say so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from . import design_cache
from .object_estimate import ObjectEstimate, estimate_object, feasible_force, required_voltage

__all__ = ['ObjectMatchedBank', 'ObjectMatcher', 'MatchDecision', 'matcher_from_params']

#: a bank design whose gamma exceeds the specs' allowance serves objects at least this
#: much softer than its own stiffness (see :meth:`ObjectMatchedBank.select_safe`)
WEAK_DESIGN_FACTOR = 2.5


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
                 rigid_above: float = 3.0e4, ratio: float = 2.0,
                 cache_dir: str | None = None):
        if not (0 < stiffness_min < rigid_above and ratio > 1):
            raise InputError(f'object bank: need 0 < stiffness_min < rigid_above and ratio '
                             f'> 1, got {stiffness_min:g}, {rigid_above:g}, {ratio:g}')
        self.params = dict(params)
        self.rigid_above = float(rigid_above)
        count = int(math.floor(math.log(rigid_above / stiffness_min) / math.log(ratio))) + 1
        self.stiffness = stiffness_min * ratio ** np.arange(count)
        self.cache_dir = cache_dir
        self.cache_path = design_cache.cache_path(
            'object_bank', self.params, [repr(float(k)) for k in self.stiffness], cache_dir)
        self.from_cache = False
        #: why the object designs are not used ('' when they are)
        self.stale = ''
        designs = design_cache.load(self.cache_path)
        if designs is None:
            designs = self._design()
            design_cache.store(self.cache_path, designs)
        else:
            self.from_cache = True
        self.fixed, *self.designs = designs

    def _design(self) -> list:
        """The fixed design (the one the controller node starts with, from the same
        cache), then one per grid stiffness (a few seconds)."""
        from .designer import design_in_process
        fixed = design_cache.cached_design(self.params, 'object bank', self.cache_dir)
        return [fixed] + [design_in_process({**self.params, 'model.object.stiffness': float(k)},
                                            f'object bank ({k:.4g} N/m)')
                          for k in self.stiffness]

    def retarget(self, params: Mapping[str, Any], fixed, reason: str) -> None:
        """The controller was re-designed: ``fixed`` (its DesignResult, of ``params``)
        becomes the fixed design; the object designs, posed with the old parameters, are
        not used any more (``reason`` says why in each decision)."""
        self.params = dict(params)
        self.fixed = fixed
        self.stale = reason

    def select(self, stiffness: float):
        """(design stiffness N/m or None for the fixed design, DesignResult) nearest in log."""
        if self.stale or not stiffness < self.rigid_above:
            return None, self.fixed
        i = int(np.argmin(np.abs(np.log(self.stiffness) - math.log(max(stiffness, 1e-9)))))
        return float(self.stiffness[i]), self.designs[i]

    def select_safe(self, estimate: ObjectEstimate):
        """The design for the stiffest object ``estimate`` allows: its 2-sigma upper
        stiffness bound rounded up to the grid (None and the fixed design when that bound
        reaches ``rigid_above``).

        A design posed for a softer object than the real one has too much loop gain on it:
        measured on the flexible object (4 000 N/m) squeezed right after the previous
        release (the tips still moving, the fit's residual 16x the usual), the 3 200 N/m
        design overshot by 0.62 %, the 6 400 N/m one by 0.11 %, the fixed one by 0.01 %.
        Rounding toward stiffer costs speed only (slower, never an overshoot)."""
        upper = estimate.stiffness_bounds[1]
        if self.stale or not upper < self.rigid_above:
            return None, self.fixed
        i = int(np.searchsorted(self.stiffness, upper * (1 - 1e-9)))
        # a design that missed its weights (gamma above the specs' design_margin: the
        # softest ones, where the amplifier limits what can be asked) is not robust to
        # the stiffness error it was posed with: only for objects 2.5x softer than it
        # (measured, the 200 N/m design, gamma 1.41: 1.6 % overshoot on 194 N/m and
        # 0.8 % on 150 N/m at 4 mN; on 100 N/m a 0.07 % smoothed overshoot but a +1.7 %
        # raw peak, the finger ringing; the 400 N/m design there: +0.11 %, 9.5 ms)
        while i < self.stiffness.size and self._gamma_exceeded(i) and \
                self.stiffness[i] < WEAK_DESIGN_FACTOR * upper * (1 - 1e-9):
            i += 1
        if i >= self.stiffness.size:
            return None, self.fixed
        return float(self.stiffness[i]), self.designs[i]

    def _gamma_exceeded(self, i: int) -> bool:
        allowance = float(self.params.get('specs.design_margin', 1.1))
        return float(self.designs[i].summary.get('gamma', 1.0)) > allowance


@dataclass
class MatchDecision:
    """What the matcher decided at the probe (SI)."""

    sample: int
    estimate: ObjectEstimate | None       #: None: the estimate failed (reason says why)
    design_stiffness: float | None       #: N/m of the chosen design; None: the fixed one
    setpoint: float                      #: N, the set-point kept (lowered if infeasible)
    required_voltage: float              #: V of swing the asked set-point needs
    available_voltage: float             #: V of swing left at the step
    feasible: bool
    reason: str = ''
    at_touch: bool = False               #: decided on the touch press, before the squeeze

    def as_dict(self) -> dict[str, Any]:
        return {'sample': self.sample, 'at_touch': self.at_touch,
                'estimate': self.estimate.as_dict() if self.estimate else None,
                'design_stiffness': self.design_stiffness, 'setpoint_n': self.setpoint,
                'required_voltage_v': self.required_voltage,
                'available_voltage_v': self.available_voltage, 'feasible': self.feasible,
                'reason': self.reason}


@dataclass
class ObjectMatcher:
    """Per-sample companion of a grasp sequencer that matches the controller to the object.

    The same calls, in the same order, in the in-process gripper
    (:func:`~piezo_force_control.sim.gripper.run_gripper`) and in the controller node, so
    the graph reproduces the in-process run: :meth:`observe` after each
    ``sequencer.step``; the compression of sample i (finger tip position q_i, as the
    finger publishes it, plus the measured deflection delta_i) is read only for samples
    at least ``lag`` samples old (:meth:`needs` says which one must have arrived), so a
    node never waits for a value that depends on its own answer.

    Parameters
    ----------
    bank : ObjectMatchedBank
    probe_fraction : float
        Share of the set-point the force reaches under the fixed design before the object
        is estimated (0.25: measured, the compliance within ~20 % on the soft object).
    margin : float
        Share of the voltage swing an infeasible set-point is lowered to use, at the piezo
        gain's low edge alpha_o - alpha_e (the rest for the transient). A set-point is
        feasible when that edge's swing reaches it (the amplifier's limit).
    lag : int
        Samples between the probe and the decision (the compression data's age).
    touch_spread : float
        A decision at the touch (the sequencer's ``touch_force`` press, in ``settle``)
        needs an estimate whose 2-sigma stiffness interval spans at most this ratio and
        stays below ``rigid_above``: a soft object, which the press resolves (0: never
        decide at the touch). Otherwise the squeeze's probe decides, as without a press.
    """

    bank: ObjectMatchedBank
    probe_fraction: float = 0.25
    margin: float = 0.9
    lag: int = 5
    touch_spread: float = 4.0
    decision: MatchDecision | None = None
    decisions: list = field(default_factory=list)
    _start: int | None = field(default=None, repr=False)
    _forces: list = field(default_factory=list, repr=False)
    _probe: int | None = field(default=None, repr=False)
    _step_voltage: float | None = field(default=None, repr=False)
    _touch_tried: bool = field(default=False, repr=False)

    def needs(self, k: int) -> int:
        """The sample whose compression must be known before sample ``k`` is processed
        (-1: none)."""
        if self.decision is None and self._probe is not None and k >= self._probe + self.lag:
            return self._probe
        return -1

    def observe(self, sequencer, k: int, force: float, compression, controller) -> None:
        """Sample ``k`` (after ``sequencer.step``): ``force`` N measured; ``compression(i)``
        m of an older sample i <= :meth:`needs`; at the decision, ``controller`` is swapped
        to the matched design (and back to the fixed one when the next grasp approaches)."""
        phase = sequencer.phase
        if phase == 'approach' and self._start is not None and self.decision is not None:
            controller.swap(self.bank.fixed.controller())     # a new grasp: start robust
            self._reset()
        if phase == 'approach' and self._start is None:
            self._start = k
            self._forces = []
        if self._start is None or self.decision is not None:
            return
        if phase in ('idle', 'done', 'aborted', 'open'):
            self._reset()
            return
        self._forces.append(force)
        if phase == 'settle' and self.touch_spread > 0 and not self._touch_tried and \
                sequencer.press_force > 0:
            if self._probe is None:               # the press is over: its last sample
                self._probe = k
            if k >= self._probe + self.lag:
                self._touch_tried = True
                self._decide(sequencer, k, compression, controller, at_touch=True)
                if self.decision is None:
                    self._probe = None            # unresolved: the squeeze's probe
            return
        if phase != 'regulate':
            return
        if self._probe is not None and self.decision is None and not self._touch_tried:
            self._touch_tried, self._probe = True, None     # settle too short to decide
        if self._step_voltage is None:
            self._step_voltage = float(controller.voltage)
        if self._probe is None and force >= self.probe_fraction * sequencer.setpoint:
            self._probe = k
        if self._probe is not None and k >= self._probe + self.lag:
            self._decide(sequencer, k, compression, controller)

    def _reset(self) -> None:
        self._start, self._forces, self._probe, self._step_voltage = None, [], None, None
        self._touch_tried = False
        self.decision = None

    def _decide(self, sequencer, k: int, compression, controller,
                at_touch: bool = False) -> None:
        """The estimate from the approach to the probe, then the feasibility and the
        design; at the touch, only an estimate that resolves the object decides (else
        no decision: the squeeze's probe will)."""
        p = self.bank.params
        start, probe = self._start, self._probe
        forces = np.asarray(self._forces[:probe - start + 1])
        comp = np.array([compression(i) for i in range(start, probe + 1)])
        try:
            estimate = estimate_object(forces, comp)
        except InputError as exc:              # keep the fixed design, say why
            estimate = None
            reason = f'object estimate: {exc}; the fixed design goes on'
        if at_touch and not self._resolves(estimate):
            return
        if estimate is None:
            self.decision = MatchDecision(k, None, None, sequencer.setpoint, math.nan,
                                          math.nan, True, reason)
            self.decisions.append(self.decision)
            return
        if at_touch:
            self._step_voltage = float(controller.voltage)
        ke = estimate.stiffness
        alpha_o, alpha_e, sp = p['model.alpha_o'], p['model.alpha_e'], p['model.sp']
        # the voltage limit in force now (a retune since the bank was designed included)
        available = float(controller.voltage_max) - self._step_voltage
        asked = sequencer.setpoint
        needed = required_voltage(asked, ke, alpha_o - alpha_e, sp)
        # feasible: the amplifier's swing reaches the set-point even at the gain's low
        # edge; else the largest safe force keeps ``margin`` of the swing for the
        # transient (a lowered set-point at 100 % of it saturated the step: 1.8 %
        # overshoot at 170 N/m, measured)
        feasible = needed <= available
        reachable = feasible_force(ke, alpha_o, alpha_e, sp, available, self.margin)
        reason = ''
        design_ke, design = self.bank.select_safe(estimate)
        where = 'measured at the touch, before the squeeze' if at_touch else 'at the squeeze'
        if not feasible:
            sequencer.setpoint = reachable
            if at_touch:
                # lowered before the squeeze: the matched design squeezes to it
                how = ('with the design matched to it' if design_ke is not None
                       else 'with the fixed design')
            else:
                # lowered mid-squeeze, the fast matched design overshoots the new set-point
                # (2.5 % measured at 200 N/m): the fixed, slower design finishes the squeeze
                design_ke, how = None, 'with the fixed design'
            reason = (f'set-point {asked * 1e3:.3g} mN needs {needed:.0f} V of swing on this '
                      f'object (ke ~ {ke:.3g} N/m, {where}), {available:.0f} V left '
                      f'(voltage_max {controller.voltage_max:g} V): holding '
                      f'{reachable * 1e3:.3g} mN {how}')
            sequencer.setpoint_lowered = (asked, reachable)
            sequencer.setpoint_note = reason
        if self.bank.stale:
            reason = '; '.join(r for r in (reason, self.bank.stale) if r)
        if design_ke is not None:
            controller.swap(design.controller())
        self.decision = MatchDecision(k, estimate, design_ke, sequencer.setpoint, needed,
                                      available, feasible, reason, at_touch)
        self.decisions.append(self.decision)

    def _resolves(self, estimate: ObjectEstimate | None) -> bool:
        """The touch's estimate decides: a soft object, its interval within
        ``touch_spread`` (a stiffness ratio) and below ``rigid_above``."""
        if estimate is None:
            return False
        lo, hi = estimate.stiffness_bounds
        return hi < self.bank.rigid_above and hi <= self.touch_spread * lo


def matcher_from_params(grasp: Mapping[str, Any], design_params: Mapping[str, Any]
                        ) -> ObjectMatcher | None:
    """The :class:`ObjectMatcher` of resolved ``grasp.match.*`` parameters (None when
    ``grasp.match.enabled`` is false), its bank designed from ``design_params`` (the
    controller's; a few seconds)."""
    if not grasp.get('grasp.match.enabled', False):
        return None
    bank = ObjectMatchedBank(design_params, grasp['grasp.match.stiffness_min'],
                             grasp['grasp.match.rigid_above'], grasp['grasp.match.grid_ratio'])
    return ObjectMatcher(bank, grasp['grasp.match.probe_fraction'],
                         grasp['grasp.match.margin'], int(grasp['grasp.match.lag']),
                         grasp['grasp.match.touch_spread'])
