"""The controller's parameter transaction: a batch of changes, all or nothing (no rclpy).

One :class:`ParameterTransaction` holds the parameters in force (``ctrl_params``, the
commanded grasp's ``grasp_params``), the running design and the :class:`ForceController`,
and applies a batch of changes in three steps:

1. **check** everything first: each value (:func:`resolve_controller_params`), the grasp's
   limit against the controller's (``grasp.max_force`` <= ``max_force``, whichever side
   changes; the other side is never moved behind the operator's back, so a change that
   breaks it is refused with the reason, and a batch may change both), and a re-design
   when anything but a runtime limit changes (:data:`RUNTIME_LIMITS`; the designer's
   error refuses the batch);
2. the grasp's commands (``grasp.force_setpoint``, ``grasp.max_force`` of a commanded
   grasp) through ``submit``, which applies them at the next sample boundary and may
   still refuse (the sequencer's own checks);
3. **commit**, which cannot fail: the limits straight into the running controller
   (:meth:`ForceController.set_limits`, :meth:`ForceController.set_antiwindup`: in force
   from the next sample in every state, whether a swap is pending or not), a re-design's
   matrices swapped in bumplessly (matrices only: they run under the limits in force),
   and the object matcher's bank retargeted to the new design, so that the matcher's
   swap at the next grasp takes the new design and not the one the bank was made from.

Batches may come from several threads: a limit change checks and commits under a short
lock and is in force at once, also while another batch re-designs (the re-design runs
outside that lock; its commit merges into the parameters in force then, so the limit
changed meanwhile stays). A caller that must not block while a design runs (the node's
parameter service) calls :meth:`ParameterTransaction.prepare` first, in a thread of its
own: it designs the batch (or keeps the designer's refusal), and the :meth:`apply` of the
same batch that follows takes that design instead of designing again.

The ``controller`` node calls it from its parameter callback (the designer is a worker
process there); the in-process tests call it between two samples of
:func:`~piezo_force_control.sim.gripper.run_gripper` with :func:`design_in_process`.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from ..errors import InputError, SynthesisError, one_line
from .grasp import PREFIX as GRASP_PREFIX
from .parameters import resolve_controller_params

__all__ = ['ParameterTransaction', 'RetuneOutcome', 'RUNTIME_LIMITS', 'COMMANDED_PARAMS',
           'InProcessDesigner', 'sequencer_submit']

#: controller parameters applied without a new design (the runtime's limits)
RUNTIME_LIMITS = frozenset({'voltage_min', 'voltage_max', 'reference_min', 'max_force',
                            'safe_voltage', 'antiwindup.enabled', 'antiwindup.bandwidth'})
#: the grasp parameters a commanded grasp takes while running
COMMANDED_PARAMS = frozenset({GRASP_PREFIX + 'force_setpoint', GRASP_PREFIX + 'max_force'})

#: ``submit(command, value) -> (accepted, message)``: a grasp command at a sample boundary
Submit = Callable[[str, float], 'tuple[bool, str]']


class InProcessDesigner:
    """The designer's interface (``design(params, where)``), designing in this process."""

    pid = None

    def design(self, params: Mapping[str, Any], where: str = '',
               timeout: float | None = None):
        from .designer import design_in_process
        return design_in_process(params, where)

    def close(self) -> None:
        pass


def sequencer_submit(sequencer) -> Submit:
    """``submit`` for a caller that is itself at a sample boundary (in-process runs):
    the command applied to ``sequencer`` at once."""
    def submit(command: str, value: float) -> tuple[bool, str]:
        refusal = sequencer.command(command, value)
        return (False, refusal) if refusal else (True, f'{command} {value:.6g}')
    return submit


@dataclass
class RetuneOutcome:
    """What one accepted batch changed."""

    ctrl_changes: dict[str, Any] = field(default_factory=dict)
    grasp_changes: dict[str, Any] = field(default_factory=dict)
    how: str = ''                    #: '', 'limits' or 're-designed'
    rate_changed: bool = False       #: the re-design runs at another sample period
    messages: list[str] = field(default_factory=list)   #: the grasp commands' replies
    warnings: list[str] = field(default_factory=list)   #: the re-design's warnings

    @property
    def changed(self) -> bool:
        return bool(self.ctrl_changes or self.grasp_changes)


class ParameterTransaction:
    """The parameter changes of one controller (see the module docstring).

    Parameters
    ----------
    design : DesignResult
        The running design (its ``params`` are the controller parameters in force).
    controller : ForceController
        The running controller (the one the loop steps).
    designer : object with ``design(params, where)``, optional
        Re-designs (a :class:`~.designer.DesignWorker`; default
        :class:`InProcessDesigner`).
    sequencer : GraspSequencer, optional
        The grasp sequence (its ``max_force`` is kept <= the controller's).
    grasp_params : mapping, optional
        The grasp parameters in force (resolved).
    matcher : ObjectMatcher, optional
        Its bank is retargeted at every re-design.
    submit : callable, optional
        ``submit(command, value) -> (accepted, message)`` for the commanded grasp's
        parameters (default: :func:`sequencer_submit`, for callers at a sample boundary).
    where : str
        Prefix of the refusals (the node's name).
    """

    def __init__(self, design, controller, *, designer=None, sequencer=None,
                 grasp_params: Mapping[str, Any] | None = None, matcher=None,
                 submit: Submit | None = None, where: str = 'controller'):
        self.design = design
        self.ctrl_params: dict[str, Any] = dict(design.params)
        self.controller = controller
        self.designer = designer if designer is not None else InProcessDesigner()
        self.sequencer = sequencer
        self.grasp_params: dict[str, Any] = dict(grasp_params or {})
        self.matcher = matcher
        self.submit = submit if submit is not None else (
            sequencer_submit(sequencer) if sequencer is not None else None)
        self.where = where
        #: held while a batch checks and commits (short: never across a re-design)
        self.lock = threading.RLock()
        #: held across a re-design (one at a time; limit changes go on meanwhile)
        self.design_lock = threading.Lock()
        self.accepted = 0
        self.refused = 0
        self.last = ''                   # 'accepted (...)' or 'refused: ...'
        self.last_s = 0.0                # s, the last batch took
        self.retuning = ''               # names being re-designed ('' when none)
        #: (key, design or InputError) of the last :meth:`prepare`, taken by :meth:`apply`
        self._prepared: tuple[tuple, Any] | None = None

    # --- the batch --------------------------------------------------------------------
    def split(self, changes: Mapping[str, Any]) -> tuple[dict, dict, dict]:
        """(controller, grasp, other) changes of ``changes`` that differ from the
        values in force (``other``: names this transaction does not hold)."""
        ctrl, grasp, other = {}, {}, {}
        for name, value in changes.items():
            if name in self.ctrl_params:
                if value != self.ctrl_params[name]:
                    ctrl[name] = value
            elif name.startswith(GRASP_PREFIX):
                if value != self.grasp_params.get(name):
                    grasp[name] = value
            else:
                other[name] = value
        return ctrl, grasp, other

    def apply(self, ctrl_changes: Mapping[str, Any],
              grasp_changes: Mapping[str, Any] | None = None) -> RetuneOutcome:
        """Check, then apply, one batch of controller and grasp parameter changes.

        Returns what changed. Raises InputError (one line, naming the field) when any
        change is refused: then nothing changed (the caller that reports the refusal
        counts it, :meth:`count_refusal`).
        """
        ctrl_changes = {k: v for k, v in ctrl_changes.items() if v != self.ctrl_params.get(k)}
        grasp_changes = {k: v for k, v in (grasp_changes or {}).items()
                         if v != self.grasp_params.get(k)}
        outcome = RetuneOutcome(dict(ctrl_changes), dict(grasp_changes))
        if not outcome.changed:
            return outcome
        start = time.perf_counter()
        try:
            self._apply(ctrl_changes, grasp_changes, outcome)
        except InputError:
            self.last_s = time.perf_counter() - start
            raise
        self.last_s = seconds = time.perf_counter() - start
        self.accepted += 1
        names = ', '.join(sorted({**ctrl_changes, **grasp_changes}))
        what = outcome.how or 'grasp'
        if outcome.how:
            d = self.design
            what += f', gamma {d.summary["gamma"]:.4f}, {d.loop_rate:g} Hz'
        self.last = f'accepted ({names}): {what}, in {seconds:.3f} s'
        return outcome

    def needs_design(self, ctrl_changes: Mapping[str, Any]) -> bool:
        """Whether applying ``ctrl_changes`` re-designs (anything but a runtime limit
        changes a value in force)."""
        return any(name not in RUNTIME_LIMITS and value != self.ctrl_params.get(name)
                   for name, value in ctrl_changes.items())

    def prepare(self, ctrl_changes: Mapping[str, Any],
                grasp_changes: Mapping[str, Any] | None = None) -> None:
        """Design the batch ``ctrl_changes`` ahead of its :meth:`apply`, which then takes
        this design (or this refusal of the designer) instead of designing itself.

        Blocks for the design (under the design lock, not the short one: limit changes
        go on meanwhile); changes nothing in force. A batch that needs no design, or that
        fails its checks (:meth:`apply` refuses it then), prepares nothing.
        """
        ctrl_changes = {k: v for k, v in ctrl_changes.items()
                        if v != self.ctrl_params.get(k)}
        if not self.needs_design(ctrl_changes):
            return
        with self.design_lock:
            try:
                with self.lock:
                    params = self._checked(ctrl_changes, dict(grasp_changes or {}))
            except InputError:
                return
            key = _design_key(params)
            try:
                outcome: Any = self._redesign(params, ctrl_changes, use_prepared=False)
            except InputError as exc:
                outcome = exc
            self._prepared = (key, outcome)

    def check(self) -> None:
        """The parameters in force hold together (``grasp.max_force`` <= ``max_force``:
        a params file's), or InputError."""
        self._check_force_limits(self.ctrl_params, {}, {})

    def count_refusal(self, reason: str) -> None:
        """Count a refused change (by :meth:`apply`, or before it: a wrong type)."""
        self.refused += 1
        self.last = f'refused: {reason}'

    def _apply(self, ctrl_changes: dict, grasp_changes: dict, outcome: RetuneOutcome) -> None:
        where = self.where
        seq = self.sequencer
        commanded = seq is not None and seq.commanded
        if grasp_changes and not (commanded and set(grasp_changes) <= COMMANDED_PARAMS):
            name = sorted(set(grasp_changes) - COMMANDED_PARAMS or grasp_changes)[0]
            why = ('the grasp sequence is fixed while the node runs (restart it with the '
                   'new params file)' if seq is not None else 'no grasp sequence runs')
            raise InputError(f'{where}: {name}: {why}, got {grasp_changes[name]!r}')
        if ctrl_changes and not set(ctrl_changes) <= RUNTIME_LIMITS:
            with self.design_lock:                   # one re-design at a time
                with self.lock:
                    params = self._checked(ctrl_changes, grasp_changes)
                # designed unlocked: limits changed meanwhile are in force at once, and
                # kept by this batch's commit (it merges into the parameters then)
                design = self._redesign(params, ctrl_changes)
                with self.lock:
                    params = self._checked(ctrl_changes, grasp_changes)
                    self._grasp_then_commit(params, design, ctrl_changes, grasp_changes,
                                            outcome)
            return
        with self.lock:
            params = self._checked(ctrl_changes, grasp_changes)
            self._grasp_then_commit(params, None, ctrl_changes, grasp_changes, outcome)

    def _checked(self, ctrl_changes: dict, grasp_changes: dict) -> dict:
        """The controller parameters after the batch, checked (or InputError)."""
        params = (resolve_controller_params({**self.ctrl_params, **ctrl_changes}, self.where)
                  if ctrl_changes else self.ctrl_params)
        self._check_force_limits(params, ctrl_changes, grasp_changes)
        return params

    def _grasp_then_commit(self, params: dict, design, ctrl_changes: dict,
                           grasp_changes: dict, outcome: RetuneOutcome) -> None:
        """The grasp's commands (the sequencer may still refuse: nothing else changed
        yet), then the controller's commit, which cannot fail.

        A batch that lowers the controller's ``max_force`` (limits only) commits first:
        the envelope then judges the very next sample by the new limit, whatever the
        grasp commands do after (a held force beyond it trips, latched, and the grasp
        aborts on it), instead of racing the force the grasp's own abort lets fall. A
        refused grasp command then puts the old limits back."""
        ctrl = self.controller
        lowering = (design is None and grasp_changes and 'max_force' in ctrl_changes
                    and float(params['max_force']) < ctrl.max_force)
        if lowering:
            old_params, old_limits, old_design = dict(self.ctrl_params), ctrl.limits, \
                self.design
            self._commit(params, None, outcome)
            try:
                self._command_grasp(grasp_changes, outcome)
            except InputError:
                ctrl.set_limits(**old_limits)
                self.ctrl_params, self.design = old_params, old_design
                raise
            return
        if grasp_changes:
            self._command_grasp(grasp_changes, outcome)
        if ctrl_changes:
            self._commit(params, design, outcome)

    def _check_force_limits(self, params: Mapping[str, Any], ctrl_changes: dict,
                            grasp_changes: dict) -> None:
        """``grasp.max_force`` <= ``max_force`` after the batch, or InputError naming the
        side that changed (refused, never clamped: both read back what was set)."""
        seq = self.sequencer
        if seq is None:
            return
        name = GRASP_PREFIX + 'max_force'
        grasp_limit = float(grasp_changes.get(name, seq.max_force))
        limit = float(params['max_force'])
        if grasp_limit <= limit:
            return
        if name in grasp_changes or 'max_force' not in ctrl_changes:
            raise InputError(f'{self.where}: {name}: must be <= the controller\'s max_force '
                             f'{limit:.6g} N, got {grasp_limit!r}')
        raise InputError(f'{self.where}: max_force: must be >= {name} {grasp_limit:.6g} N '
                         f'(lower {name} first, or both in one batch), got '
                         f'{ctrl_changes["max_force"]!r}')

    def _redesign(self, params: dict, ctrl_changes: dict, use_prepared: bool = True):
        names = ', '.join(sorted(ctrl_changes))
        prepared, self._prepared = (self._prepared, None) if use_prepared else (None, None)
        if prepared is not None and prepared[0] == _design_key(params):
            if isinstance(prepared[1], InputError):
                raise prepared[1]
            return prepared[1]
        self.retuning = names
        try:
            try:
                design = self.designer.design(params, where='')
            except SynthesisError as exc:
                raise InputError(f'{self.where}: {names}: {one_line(exc)}') from None
            except InputError as exc:
                raise InputError(f'{self.where}: {one_line(exc)}') from None
            try:
                design.controller()              # the matrices run (stable, finite)
            except ValueError as exc:
                raise InputError(f'{self.where}: {names}: {exc}') from None
        finally:
            self.retuning = ''
        return design

    def _command_grasp(self, changes: dict, outcome: RetuneOutcome) -> None:
        """The commanded grasp's set-point and limit, a higher limit first; a refusal
        of the second undoes the first."""
        seq = self.sequencer
        order = [(GRASP_PREFIX + 'force_setpoint', 'setpoint'),
                 (GRASP_PREFIX + 'max_force', 'max_force')]
        limit = changes.get(GRASP_PREFIX + 'max_force')
        if limit is not None and limit > seq.max_force:
            order.reverse()
        done: list[tuple[str, str, float]] = []
        for param, command in order:
            if param not in changes:
                continue
            old = seq.setpoint if command == 'setpoint' else seq.max_force
            ok, message = self.submit(command, float(changes[param]))
            if not ok:
                for _, undo, value in reversed(done):
                    self.submit(undo, value)
                raise InputError(f'{self.where}: {param}: {message}')
            done.append((param, command, old))
            outcome.messages.append(f'{param}: {message}')
        self.grasp_params.update(changes)

    def _commit(self, params: dict, new_design, outcome: RetuneOutcome) -> None:
        ctrl = self.controller
        ctrl.set_antiwindup(bool(params['antiwindup.enabled']),
                            float(params['antiwindup.bandwidth']))
        ctrl.set_limits(params['voltage_min'], params['voltage_max'],
                        params['reference_min'], params['max_force'], params['safe_voltage'])
        old = self.design
        if new_design is None:
            from .designer import DesignResult
            self.design = DesignResult(kind=old.kind, params=dict(params), A=old.A, B=old.B,
                                       C=old.C, D=old.D, dt=old.dt, summary=old.summary,
                                       warnings=old.warnings, seconds=0.0)
            outcome.how = 'limits'
        else:
            # the design's parameters are those in force now (limits changed during it)
            new_design = dataclasses.replace(new_design, params=dict(params))
            outcome.rate_changed = not math.isclose(new_design.dt, old.dt, rel_tol=1e-12)
            ctrl.swap(new_design.controller(), allow_rate_change=True)
            self.design = new_design
            outcome.how = 're-designed'
            outcome.warnings = list(new_design.warnings)
            if self.matcher is not None:
                self.matcher.bank.retarget(
                    params, new_design, 'object designs are of the parameters before the '
                    f're-design ({", ".join(sorted(outcome.ctrl_changes))}): the fixed '
                    'design runs until the node restarts')
        self.ctrl_params = dict(params)


def _design_key(params: Mapping[str, Any]) -> tuple:
    """What a design depends on: every controller parameter but the runtime limits."""
    return tuple(sorted((name, tuple(value) if isinstance(value, list) else value)
                        for name, value in params.items() if name not in RUNTIME_LIMITS))
