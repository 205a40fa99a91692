"""Parameter transactions that cannot be lost, in-process (no DDS).

The controller node's parameter transaction (:class:`ParameterTransaction`) runs here
between two samples of the in-process gripper, as the node runs it between two samples
of its loop: every runtime limit and every re-designed parameter, changed in each of
idle / approach / hold / tripped, then the next grasp with the object matcher (whose
swap at the next grasp overwrote a pending retune): the limit in force is read back from
the recorded voltages, forces and references, none lost. (The node's own matrix, with
inactive: test_retune_ros.py.)"""
from __future__ import annotations

import math

import numpy as np
import pytest

from piezo_force_control.bringup.setup import GripperSetup
from piezo_force_control.control.command_queue import CommandAdmission
from piezo_force_control.control.design_cache import cached_design
from piezo_force_control.control.grasp import PHASES, REGULATING, GraspSequencer
from piezo_force_control.control.object_matching import ObjectMatchedBank, ObjectMatcher
from piezo_force_control.control.retune import ParameterTransaction
from piezo_force_control.control.runtime import ForceController, antiwindup_gain
from piezo_force_control.errors import InputError
from piezo_force_control.physics import CantileverPlant
from piezo_force_control.sim.gripper import Finger, run_gripper

SETUP = GripperSetup.default(overrides={'controller': {
    'grasp.commanded': True, 'grasp.analysis.frequencies': [0.0]}})
STEPS = 5600                      # two commanded grasps of ~1 650 samples, with margins
HOLD_SAMPLES = 250                # held this long before the release (a ramp: 100)


@pytest.fixture(scope='module')
def params():
    return SETUP.controller_design_params()


@pytest.fixture(scope='module')
def fixed(params):
    return cached_design(params, 'test')


class Run:
    """Two commanded grasps on the default object, ``changes`` applied through the
    transaction in ``state`` of the first (idle: between the two)."""

    def __init__(self, params, fixed, state: str, changes: dict, matched: bool = True):
        self.plant = CantileverPlant(SETUP.cantilever_plant_params())
        self.seq = GraspSequencer(SETUP.grasp_params(), self.plant.sample_period)
        self.ctrl = fixed.controller()
        self.ctrl.arm_trip()
        bank = ObjectMatchedBank(params) if matched else None   # from the design cache
        self.matcher = ObjectMatcher(bank) if matched else None
        self.tx = ParameterTransaction(fixed, self.ctrl, sequencer=self.seq,
                                       grasp_params=SETUP.grasp_params(),
                                       matcher=self.matcher, where='test')
        self.state, self.changes = state, dict(changes)
        self.k_change: int | None = None
        self.trip_k: int | None = None
        self.cleared_k: int | None = None
        self.grasp2_k: int | None = None
        self.references = np.full(STEPS, np.nan)     # the clamped reference each step used
        self._hold_k: int | None = None
        self._done_k: int | None = None
        self.finger = Finger(SETUP.finger_params())
        self.result = run_gripper(self.plant, self.finger, self.ctrl,
                                  STEPS, sequencer=self.seq, on_step=self._script,
                                  matcher=self.matcher)

    def apply(self, k: int, changes: dict) -> None:
        ctrl = {n: v for n, v in changes.items() if not n.startswith('grasp.')}
        grasp = {n: v for n, v in changes.items() if n.startswith('grasp.')}
        self.tx.apply(ctrl, grasp)

    def change(self, k: int) -> None:
        if self.k_change is None:
            self.apply(k, self.changes)
            self.k_change = k

    def _script(self, k: int) -> None:
        seq, ctrl = self.seq, self.ctrl
        if k and not ctrl.holding:                   # sample k - 1 was stepped
            self.references[k - 1] = ctrl.reference
        phase = seq.phase
        if k == 10:
            assert seq.command('grasp') == ''
        if self.state == 'approach' and phase == 'approach' and k == 60 and seq.grasps == 1:
            self.change(k)
        if phase == 'hold' and self._hold_k is None:
            self._hold_k = k
            if seq.grasps == 1 and self.state == 'hold':
                self.change(k)
            if seq.grasps == 1 and self.state == 'tripped':
                # a sample beyond the envelope (-1 N: the grasp's own limit, which aborts
                # first on a positive force, does not see it): the controller trips
                ctrl.step(-1.0, 0.0)
        if self.state == 'tripped' and ctrl.trip is not None and self.trip_k is None:
            self.trip_k = k
        if self.trip_k is not None and k == self.trip_k + 10:
            self.change(k)
        if self.trip_k is not None and k == self.trip_k + 20 and self.cleared_k is None:
            assert ctrl.clear_trip()                 # the node's ~/enable true
            self.cleared_k = k
        if phase == 'hold' and self._hold_k is not None and k == self._hold_k + HOLD_SAMPLES:
            assert seq.command('release') == ''
        if phase in ('done', 'aborted') and self._done_k is None and seq.grasps == 1:
            self._done_k = k
        if self._done_k is not None and self.grasp2_k is None:
            if self.state == 'idle' and k == self._done_k + 10:
                self.change(k)
            if k >= self._done_k + 20 and ctrl.trip is not None and \
                    self.state != 'tripped':
                # the change itself tripped the envelope (max_force lowered below the
                # held force): the operator clears it (~/enable true) before a grasp
                assert ctrl.clear_trip()
                return
            if k >= self._done_k + 20 and not seq.tripped and (
                    self.cleared_k is not None or self.state != 'tripped'):
                assert seq.command('grasp') == ''
                self.grasp2_k = k
                self._hold_k = None

    # --- read back from the recording ------------------------------------------------
    def after(self, array: np.ndarray) -> np.ndarray:
        return np.asarray(array)[self.k_change:]

    def phases_after(self) -> list[str]:
        return [PHASES[c] for c in self.after(self.result.phase)]

    def grasp2_results(self) -> list[dict]:
        return [r for r in self.seq.results if r['grasp'] == 2]


STATES = ('idle', 'approach', 'hold', 'tripped')


def _v_max(run: Run) -> None:
    u = run.after(run.result.voltage_command)
    assert u.max() <= 20.0
    if run.state != 'tripped':
        # the 8 mN squeeze needs 33 V: bound, or the set-point lowered to what 20 V
        # reach, with its reason
        notes = [r['setpoint_note'] for r in run.seq.results if r['setpoint_note']]
        assert u.max() == pytest.approx(20.0) or 'voltage_max 20 V' in notes[-1]
    assert run.ctrl.voltage_max == 20.0


def _v_min(run: Run) -> None:
    u = run.after(run.result.voltage_command)
    assert u.min() >= 2.0
    held = [v for v, p in zip(u, run.phases_after()) if p not in REGULATING]
    assert held and np.all(np.asarray(held) == 2.0)   # the safe voltage, moved with it


def _safe(run: Run) -> None:
    u = run.after(run.result.voltage_command)
    phases = run.phases_after()
    held = [v for v, p in zip(u, phases) if p not in REGULATING]
    assert held and np.all(np.asarray(held) == 3.0)
    if run.state == 'tripped':                      # tripped: the new safe voltage held
        tripped = u[:run.cleared_k - run.k_change]
        assert np.all(tripped == 3.0)


def _max_force(run: Run) -> None:
    force = run.after(run.result.force)
    beyond = np.flatnonzero(force > 6e-3)
    if beyond.size:
        # beyond the new limit (held at 8 mN when it came): the grasp aborted at once
        # (its limit, lowered with it, aborts before the envelope sees the sample)
        first = [r for r in run.seq.results if r['grasp'] == 1][-1]
        assert first['outcome'] == 'aborted' and 'max_force 0.006' in first['reason']
        assert first['sample'] == run.k_change
        u = run.after(run.result.voltage_command)
        assert u[1] == run.ctrl.safe_voltage
    reached = [r for r in run.grasp2_results() if r['outcome'] == 'reached']
    assert reached and reached[0]['setpoint_n'] == 5e-3
    assert reached[0]['peak_force_n'] <= 6e-3
    assert run.ctrl.max_force == 6e-3 and run.seq.max_force == 6e-3
    refs = run.after(run.references)
    assert np.nanmax(refs) <= 6e-3                   # every stepped sample's reference


def _ref_min(run: Run) -> None:
    low = run.changes['reference_min']
    refs = run.after(run.references)
    regulating = [r for r, p in zip(refs, run.phases_after())
                  if p in ('regulate', 'hold') and math.isfinite(r)]
    assert regulating and min(regulating) >= low
    assert run.ctrl.reference_min == low
    reached = [r for r in run.grasp2_results() if r['outcome'] == 'reached']
    assert reached and reached[0]['step_peak_force_n'] > 0.95 * low   # squeezed to it


def _aw_off(run: Run) -> None:
    assert run.ctrl.antiwindup is False


def _aw_bandwidth(run: Run) -> None:
    A, _, C, _ = run.ctrl.matrices
    expected = antiwindup_gain(A, C, run.ctrl.dt, 50.0)
    assert np.allclose(run.ctrl._m.L, expected)
    assert run.ctrl.antiwindup_bandwidth == 50.0


def _redesigned(kind: str):
    def check(run: Run) -> None:
        design = run.tx.design
        assert design.kind == kind
        A, B, C, D = run.ctrl.matrices
        assert np.array_equal(A, np.atleast_2d(design.A)) and D == design.D
        assert run.grasp2_results(), 'the next grasp ran'
        # the matcher's swap at the next grasp took the new design, not the bank's old one
        assert run.matcher.bank.fixed is design and run.matcher.bank.stale
    return check


MATRIX = {
    'voltage_max': ({'voltage_max': 20.0}, _v_max),
    'voltage_min': ({'voltage_min': 2.0, 'safe_voltage': 2.0}, _v_min),
    'safe_voltage': ({'safe_voltage': 3.0}, _safe),
    'max_force': ({'max_force': 6e-3, 'grasp.max_force': 6e-3,
                   'grasp.force_setpoint': 5e-3}, _max_force),
    'reference_min': ({'reference_min': 9e-3}, _ref_min),
    'antiwindup.enabled': ({'antiwindup.enabled': False}, _aw_off),
    'antiwindup.bandwidth': ({'antiwindup.bandwidth': 50.0}, _aw_bandwidth),
    'design': ({'design': 'pi'}, _redesigned('pi')),
    'specs.response_time': ({'specs.response_time': 0.012}, _redesigned('hinf')),
}


@pytest.mark.parametrize('state', STATES)
@pytest.mark.parametrize('name', list(MATRIX))
def test_retune_matrix_every_change_in_force_through_the_next_grasp(params, fixed, name,
                                                                    state):
    changes, check = MATRIX[name]
    run = Run(params, fixed, state, changes)
    assert run.k_change is not None, f'{state} not reached'
    assert run.grasp2_k is not None and run.grasp2_k > run.k_change
    if state == 'tripped':
        assert run.trip_k is not None and run.k_change > run.trip_k
    for key, value in changes.items():                   # what get_parameters reports
        held = run.tx.grasp_params if key.startswith('grasp.') else run.tx.ctrl_params
        assert held[key] == value
    check(run)


def test_the_issue_sequence_a_limit_a_restore_and_a_lowered_force_none_lost(params, fixed):
    """voltage_max 20 V idle, a grasp; back to 100 V and the force limits lowered; the next
    grasp: each limit in force (lost before: 33.1 V, then 8.0 mN held at max_force 5 mN)."""
    run = Run(params, fixed, 'idle', {'voltage_max': 20.0})
    u = run.result.voltage_command
    assert u[run.k_change:].max() <= 20.0
    plant, finger = run.plant, run.finger
    seq, ctrl, tx = run.seq, run.ctrl, run.tx
    tx.apply({'voltage_max': 100.0, 'max_force': 5e-3},
             {'grasp.max_force': 5e-3, 'grasp.force_setpoint': 4e-3})
    while seq.phase not in ('done', 'aborted'):
        seq.command('release')
        run_gripper(plant, finger, ctrl, 200, sequencer=seq, matcher=run.matcher)
    assert seq.command('grasp') == ''
    third = run_gripper(plant, finger, ctrl, 1500, sequencer=seq, matcher=run.matcher)
    assert ctrl.voltage_max == 100.0 and ctrl.max_force == 5e-3
    assert third.force.max() <= 5e-3 or ctrl.trip is not None
    reached = [r for r in seq.results if r['grasp'] == 3 and r['outcome'] == 'reached']
    assert reached and reached[0]['setpoint_n'] == 4e-3 and reached[0]['max_force_n'] == 5e-3


# --- the controller's limits, not the swap's ------------------------------------------
def _controller(fixed, **limits) -> ForceController:
    return fixed.controller(**limits)


def test_limits_taken_with_a_swap_are_in_force_at_once_and_survive_the_next_swap(fixed):
    """The node's retune once went through the one pending swap (take_limits): idle
    samples (hold) never applied it, and the matcher's swap at the next grasp replaced it."""
    ctrl = _controller(fixed)
    ctrl.hold()
    ctrl.swap(fixed.controller(voltage_max=20.0, max_force=5e-3), take_limits=True)
    assert ctrl.hold(90.0) == 20.0                   # idle: in force before any step
    ctrl.swap(fixed.controller())                    # the matcher's, 100 V in its params
    for _ in range(50):
        v = ctrl.step(0.0, 8e-3)
    assert v <= 20.0 and ctrl.voltage_max == 20.0 and ctrl.max_force == 5e-3
    assert ctrl.reference == 5e-3


def test_set_limits_is_in_force_at_the_next_sample_in_every_state(fixed):
    ctrl = _controller(fixed)
    ctrl.arm_trip()
    ctrl.swap(fixed.controller())                    # a swap pending
    ctrl.set_limits(-100.0, 10.0, 0.0, 2e-3, 1.0)
    assert ctrl.step(0.0, 8e-3) <= 10.0 and ctrl.reference == 2e-3
    assert ctrl.hold() == 1.0                        # the safe voltage, clamped
    ctrl.step(3e-3, 1e-3)                            # beyond 2 mN: tripped
    assert ctrl.trip is not None
    ctrl.set_limits(-100.0, 10.0, 0.0, 2e-3, 0.5)
    assert ctrl.step(0.0, 1e-3) == 0.5               # tripped: the new safe voltage
    with pytest.raises(ValueError):
        ctrl.set_limits(5.0, 1.0, 0.0, 1e-3)
    assert ctrl.voltage_max == 10.0                  # refused: nothing changed


# --- the grasp limit follows the controller's, both ways ------------------------------
def test_grasp_max_force_at_most_max_force_at_every_change_both_ways(params, fixed):
    seq = GraspSequencer(SETUP.grasp_params(), 1e-4)
    ctrl = fixed.controller()
    tx = ParameterTransaction(fixed, ctrl, sequencer=seq, grasp_params=SETUP.grasp_params(),
                              where='controller')
    with pytest.raises(InputError, match=r'^controller: max_force: must be >= '
                                         r'grasp.max_force 0.015 N'):
        tx.apply({'max_force': 5e-3})
    assert ctrl.max_force == 0.02 and tx.ctrl_params['max_force'] == 0.02
    with pytest.raises(InputError, match=r'grasp.max_force: must be <= the controller\'s '
                                         r'max_force 0.02 N'):
        tx.apply({}, {'grasp.max_force': 0.03})
    assert seq.max_force == 0.015
    tx.apply({'max_force': 5e-3}, {'grasp.max_force': 4e-3, 'grasp.force_setpoint': 3e-3})
    assert (ctrl.max_force, seq.max_force, seq.setpoint) == (5e-3, 4e-3, 3e-3)
    # a refused grasp command (set-point above the limit) leaves the controller too
    with pytest.raises(InputError, match='force_setpoint'):
        tx.apply({'voltage_max': 50.0}, {'grasp.force_setpoint': 4.5e-3})
    assert ctrl.voltage_max == 100.0 and seq.setpoint == 3e-3
    bad = {**SETUP.grasp_params(), 'grasp.max_force': 0.03, 'grasp.force_setpoint': 8e-3}
    with pytest.raises(InputError, match='grasp.max_force: must be <='):
        ParameterTransaction(fixed, ctrl, sequencer=GraspSequencer(bad, 1e-4),
                             grasp_params=bad).check()


def test_a_failed_redesign_changes_nothing(fixed):
    ctrl = fixed.controller()
    tx = ParameterTransaction(fixed, ctrl)
    with pytest.raises(InputError, match='voltage_max'):
        tx.apply({'voltage_max': -200.0})
    with pytest.raises(InputError):
        tx.apply({'voltage_max': 30.0, 'model.alpha_e': 1.0})   # >= alpha_o: refused
    assert ctrl.voltage_max == 100.0 and tx.ctrl_params['voltage_max'] == 100.0
    assert not ctrl.swap_pending


# --- the lowered set-point says why ------------------------------------------------------
def test_a_set_point_lowered_for_the_voltage_in_force_carries_its_reason(params, fixed):
    """voltage_max 5 V at run time: the matcher's feasibility takes the 5 V in force (it
    took the bank's 100 V), lowers the 8 mN set-point and says so in every result; the
    next grasp asks for 8 mN again."""
    run = Run(params, fixed, 'idle', {'voltage_max': 5.0})
    results = run.grasp2_results()
    assert results, run.seq.results
    first = results[0]
    assert first['setpoint_requested_n'] == 8e-3
    assert first['setpoint_n'] < 2e-3
    assert 'voltage_max 5 V' in first['setpoint_note'] and 'needs' in first['setpoint_note']
    assert run.result.voltage_command[run.k_change:].max() <= 5.0
    assert run.seq.results[0]['setpoint_note'] == ''             # 100 V: not lowered
    assert run.seq.phase == 'done' and run.seq.setpoint == first['setpoint_n']
    assert run.seq.command('grasp') == ''
    assert run.seq.setpoint == 8e-3 and run.seq.setpoint_note == ''


# --- services under load ------------------------------------------------------------------
def test_command_admission_is_bounded_and_a_stall_is_refused_at_once():
    gate = CommandAdmission(limit=3)
    assert [gate.enter(0) for _ in range(3)] == ['', '', '']
    assert gate.enter(0).startswith('busy: 3 commands queued')
    gate.leave()
    gate.stalled(7, 2.0)
    assert gate.enter(7).startswith('not applied: no force sample since sample 7')
    assert gate.enter(8) == ''                       # a sample came: admitted again
    assert (gate.refused_busy, gate.refused_stalled) == (1, 1)


def test_a_limit_changed_during_a_redesign_is_in_force_at_once_and_kept(fixed):
    """Mid-design: the limit does not wait for the re-design (another thread), and the
    re-design's commit keeps it (it merged the parameters it started from before)."""
    import threading

    from piezo_force_control.control.designer import design_in_process

    class SlowDesigner:
        started, go = threading.Event(), threading.Event()

        def design(self, params, where='', timeout=None):
            self.started.set()
            assert self.go.wait(60)
            return design_in_process(params, where)
    designer = SlowDesigner()
    ctrl = fixed.controller()
    tx = ParameterTransaction(fixed, ctrl, designer=designer)
    worker = threading.Thread(target=tx.apply, args=({'design': 'pi'},))
    worker.start()
    try:
        assert designer.started.wait(60)
        tx.apply({'voltage_max': 20.0})                  # while the design runs
        assert ctrl.voltage_max == 20.0 and ctrl.hold(90.0) == 20.0
        assert tx.design.kind == 'hinf'
    finally:
        designer.go.set()
        worker.join(120)
    assert tx.design.kind == 'pi' and tx.ctrl_params['voltage_max'] == 20.0
    assert tx.design.params['voltage_max'] == 20.0 and ctrl.voltage_max == 20.0
    assert ctrl.swap_pending
    for _ in range(20):
        assert ctrl.step(0.0, 0.019) <= 20.0
    assert ctrl.swaps == 1 and ctrl.matrices[3] == tx.design.D


def test_a_prepared_redesign_is_taken_by_its_apply_and_limits_go_on_meanwhile(fixed):
    """prepare() designs ahead (once), changes nothing in force, and the apply of the same
    batch takes that design (no second design), also after a limit changed meanwhile; a
    prepared refusal refuses the apply with the designer's reason, nothing changed."""
    from piezo_force_control.control.designer import design_in_process
    from piezo_force_control.errors import InputError, SynthesisError

    class CountingDesigner:
        calls = 0
        fail = False

        def design(self, params, where='', timeout=None):
            self.calls += 1
            if self.fail:
                raise SynthesisError('no stabilizing controller (test)')
            return design_in_process(params, where)
    designer = CountingDesigner()
    ctrl = fixed.controller()
    tx = ParameterTransaction(fixed, ctrl, designer=designer)
    assert not tx.needs_design({'voltage_max': 20.0}) and tx.needs_design({'design': 'pi'})
    tx.prepare({'voltage_max': 20.0})                 # a limit: nothing to prepare
    assert designer.calls == 0
    tx.prepare({'design': 'pi'})
    assert designer.calls == 1 and tx.design.kind == 'hinf' and not ctrl.swap_pending
    tx.apply({'voltage_max': 20.0})                   # meanwhile: at once
    assert ctrl.voltage_max == 20.0
    outcome = tx.apply({'design': 'pi'})
    assert designer.calls == 1 and outcome.how == 're-designed'
    assert tx.design.kind == 'pi' and tx.design.params['voltage_max'] == 20.0
    assert ctrl.swap_pending and ctrl.voltage_max == 20.0
    # a refusal prepared: the apply refuses with it, without designing again
    designer.fail = True
    tx.prepare({'design': 'paper'})
    assert designer.calls == 2
    designer.fail = False
    with pytest.raises(InputError, match='design: no stabilizing controller'):
        tx.apply({'design': 'paper'})
    assert designer.calls == 2 and tx.design.kind == 'pi'
    # a prepared design of other parameters is not taken: designed anew
    tx.prepare({'design': 'paper'})
    tx.apply({'design': 'hinf'})
    assert designer.calls == 4 and tx.design.kind == 'hinf'
