"""The sensor supervisor in the loop, in-process: the gripper twin (run_gripper) with a
sensor that stops, sends NaN or sticks; a trip while holding aborts the grasp and blocks
the next one until cleared; and the fault table (fault kind x clock mode) on the plant
with the controller node's defaults."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from piezo_force_control.control.supervisor import (SAFE, SENSOR_TIMEOUT,
                                                    SensorSupervisor, drive)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANTILEVER = os.path.join(ROOT, 'config', 'cantilever.yaml')
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
T = 1e-4                          # s, 10 kHz
MAX_FORCE = 0.02                  # N, the controller's (config/controller.yaml)


@pytest.fixture(scope='module')
def design():
    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.control.designer import design_in_process
    return design_in_process(GripperSetup.default().controller_design_params())


def _gripper(design, commanded=False):
    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.control.grasp import GraspSequencer
    from piezo_force_control.physics import CantileverPlant
    from piezo_force_control.sim.gripper import Finger
    over = {'grasp.analysis.frequencies': [0.0]}
    if commanded:
        over.update({'grasp.commanded': True, 'grasp.enabled': True})
    setup = GripperSetup.default(object_preset='flexible', overrides={'controller': over})
    plant = CantileverPlant(setup.cantilever_plant_params())
    ctrl = design.controller()
    ctrl.arm_trip()
    seq = GraspSequencer(setup.grasp_params(), plant.sample_period)
    return plant, Finger(setup.finger_params()), ctrl, seq


def _twin_fault(design, fault):
    """A scripted grasp whose sensor fails 5 ms into the hold: the result, the sample of
    the fault, the supervisor, the sequencer."""
    from piezo_force_control.sim.gripper import run_gripper
    plant, finger, ctrl, seq = _gripper(design)
    sup = SensorSupervisor(SENSOR_TIMEOUT, 'lockstep', ctrl=ctrl)
    box = {}

    def sensor(k, force):
        if 'k' not in box and seq.phase == 'hold' and k - seq.events[-1][0] >= 50:
            box['k'] = k
        if 'k' not in box or k >= box['k'] + 300:
            return force
        return {'nan': math.nan, 'silent': None, 'stuck': 0.0}[fault]
    result = run_gripper(plant, finger, ctrl, 3000, sequencer=seq, supervisor=sup,
                         sensor=sensor)
    return result, box['k'], sup, seq


@pytest.mark.parametrize('fault', ['nan', 'silent'])
def test_the_twin_takes_a_failed_sensor_to_the_safe_voltage_within_the_timeout(design,
                                                                              fault):
    result, k0, sup, seq = _twin_fault(design, fault)
    u = result.voltage_command
    assert abs(u[k0 - 1]) > 5.0                                  # holding, not at 0 V
    first_safe = k0 + int(np.argmax(u[k0:k0 + 300] == 0.0))
    assert u[first_safe] == 0.0 and (first_safe - k0 + 1) * T <= SENSOR_TIMEOUT + T
    assert np.all(u[first_safe:k0 + 300] == 0.0)
    assert np.all(u[k0:first_safe] == u[k0 - 1])                 # held until then
    assert sup.timeouts == 1 and sup.resumes == 1
    assert (sup.nan_samples == 300) == (fault == 'nan')


def test_the_twin_trips_a_stuck_sensor_before_the_force_exceeds_max_force(design):
    result, k0, sup, seq = _twin_fault(design, 'stuck')
    force = result.sim.force_true
    u = result.voltage_command
    trip = sup.trip
    assert trip is not None and 'stuck force sensor' in trip['reason']
    tripped_at = k0 + int(np.argmax(u[k0:] == 0.0))
    assert np.all(u[tripped_at:] == 0.0)                          # latched
    assert np.max(force) < MAX_FORCE, np.max(force)
    assert (tripped_at - k0) * T <= 2e-3                          # stuck_time + 1 ms
    assert seq.phase == 'aborted' and seq.reason.startswith('controller tripped: stuck')
    assert result.sequencer['phase'] == 'aborted'
    assert seq.results[-1]['outcome'] == 'aborted'
    assert 'stuck force sensor' in seq.results[-1]['reason']


def test_a_trip_while_holding_aborts_the_grasp_and_blocks_the_next_until_cleared(design):
    """The issue's case, in-process: the controller's max_force lowered below the held
    force trips the envelope; the grasp goes to aborted with the reason (not 'hold',
    'released'), a new grasp is refused with the command that clears it, and after the
    clear a grasp is accepted."""
    from piezo_force_control.sim.gripper import run_gripper
    plant, finger, ctrl, seq = _gripper(design, commanded=True)
    log = {}

    def on_step(k):
        if k == 10:
            assert seq.command('grasp') == ''
        if 'low' not in log and seq.phase == 'hold':
            log['low'] = k
            ctrl.set_limits(ctrl.voltage_min, ctrl.voltage_max, ctrl.reference_min, 4e-3)
        if 'low' in log and 'refused' not in log and seq.phase == 'aborted':
            log['refused'] = seq.command('grasp')
            log['aborted_at'] = k
            ctrl.set_limits(ctrl.voltage_min, ctrl.voltage_max, ctrl.reference_min, 0.02)
            ctrl.clear_trip()                      # what ~/enable true does
        if 'aborted_at' in log and k == log['aborted_at'] + 1:
            log['accepted'] = seq.command('grasp')
    run_gripper(plant, finger, ctrl, 4000, sequencer=seq, on_step=on_step)
    assert log['aborted_at'] <= log['low'] + 2
    aborted = next(r for r in seq.results if r['outcome'] == 'aborted')
    assert aborted['grasp'] == 1 and 'controller tripped' in aborted['reason']
    assert 'max_force 0.004 N' in aborted['reason']
    assert not any(r['outcome'] == 'released' for r in seq.results)
    assert 'the controller is tripped' in log['refused'] and '~/enable true' in \
        log['refused']
    assert log['accepted'] == '' and seq.grasps == 2 and seq.phase != 'aborted'


# --- the fault table --------------------------------------------------------------------

FAULTS = ('nan', 'silent', 'stuck', 'far_future', 'backwards', 'zero_stamp')
K_FAULT = 1500                    # sample at which the fault begins (holding 8 mN)


def _closed_loop(design, mode, fault, n=2500):
    """The cantilever on the rigid object under the controller and the supervisor, as the
    node runs them: lockstep (one decision per sample, sim time) or wall (a tick per
    period on the latest sample, arrival times jittered by up to 40 us). Returns a row of
    the table."""
    from piezo_force_control.physics import CantileverPlant
    plant = CantileverPlant.from_file(CANTILEVER)
    ctrl = design.controller()
    ctrl.arm_trip()
    sup = SensorSupervisor(SENSOR_TIMEOUT, mode, ctrl=ctrl)
    rng = np.random.default_rng(1)
    epoch = 10**12
    latest = math.nan
    v = 0.0
    safe_at = None
    peak = 0.0
    for k in range(n):
        s = plant.measure()
        t = epoch + int(round(k * T * 1e9))
        y = s.force
        faulty = k >= K_FAULT
        if faulty and fault == 'nan':
            y = math.nan
        elif faulty and fault == 'stuck':
            y = 0.0
        now = t if mode == 'lockstep' else t + int(rng.uniform(0, 40_000))
        extra = None                               # a foreign message before the sample
        if k == K_FAULT and fault == 'far_future':
            extra = (t + 10**17, 0.0)
        elif k == K_FAULT and fault == 'backwards':
            extra = (t - 10 * int(T * 1e9), 0.0)
        elif k == K_FAULT and fault == 'zero_stamp':
            extra = (0, 0.0)
        if extra is not None:
            assert not sup.accept(extra[0], extra[1], now)
        taken = not (faulty and fault == 'silent') and sup.accept(t, y, now)
        if mode == 'lockstep':
            if taken:
                d = sup.decide(t, y)
                v = drive(ctrl, d, y, 8e-3)
                sup.applied(v, y, d)
            else:
                sup.observe_clock(t)
                if sup.silent(t):
                    sup.enter_timeout(False)
                    v = ctrl.hold()
                    d = SAFE
        else:
            if taken:
                latest = y
            tick = t + 50_000                      # the timer, between two arrivals
            d = sup.decide(tick, latest)
            v = drive(ctrl, d, latest, 8e-3)
            sup.applied(v, latest, d)
        if faulty:
            peak = max(peak, s.force_true)
            if safe_at is None and (v == ctrl.safe_voltage or sup.trip or ctrl.trip):
                safe_at = k
        plant.step(v)
    said = (sup.timeouts + sup.stuck_trips + sup.rail_trips + sum(sup.refused.values())
            + (ctrl.trip is not None))
    return {'mode': mode, 'fault': fault,
            'to_safe_s': None if safe_at is None else (safe_at - K_FAULT + 1) * T,
            'said': said, 'reason': (sup.trip or {}).get('reason', '') or sup.reason
            or sup.last_refusal, 'peak_force_N': peak, 'state': sup.state,
            'voltage_end_V': v, 'answered_after': sup.accepted}


@pytest.mark.parametrize('mode', ['lockstep', 'wall'])
@pytest.mark.parametrize('fault', FAULTS)
def test_fault_table(design, mode, fault, record_property):
    row = _closed_loop(design, mode, fault)         # no traceback: it returns
    record_property('fault_row', row)
    print('FAULT-ROW', row)
    assert row['said'] >= 1, row                    # never silent
    assert row['peak_force_N'] < MAX_FORCE, row
    if fault in ('nan', 'silent'):
        assert row['to_safe_s'] is not None and row['to_safe_s'] <= SENSOR_TIMEOUT + T, row
        assert row['voltage_end_V'] == 0.0 and row['state'] == 'timeout'
    elif fault == 'stuck':
        assert 'stuck force sensor' in row['reason'] and row['to_safe_s'] <= 2e-3, row
    else:                                           # refused, the loop goes on
        assert row['to_safe_s'] is None and row['state'] == 'ok', row
        assert row['answered_after'] == 2500 and 'refused' in row['reason'], row
