"""The safety envelope (issue 11, item 2): the controller's latched trip beyond
``max_force``, the same gripper configuration with or without the grasp, and a graph run
whose force left the envelope ending with the reason, exit 1."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRESETS = ('soft', 'flexible', 'rigid')
#: s of sim time of each envelope run (3000 samples)
DURATION = 0.3


@pytest.fixture(scope='module')
def design():
    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.control.designer import design_in_process
    return design_in_process(GripperSetup.default(grasp=False, duration=DURATION)
                             .controller_design_params())


def test_an_armed_controller_trips_latched_and_resumes_when_cleared(design):
    ctrl = design.controller()
    ctrl.step(0.1, 0.0)                                     # unarmed: no envelope
    assert ctrl.trip is None and not ctrl.holding
    ctrl = design.controller()
    ctrl.arm_trip()
    ctrl.step(0.0, 0.005)
    ctrl.step(0.001, 0.005)
    assert ctrl.trip is None
    v = ctrl.step(-1.5 * ctrl.max_force, 0.005)
    assert v == ctrl.safe_voltage and ctrl.trip is not None
    assert ctrl.trip['force_N'] == -1.5 * ctrl.max_force and ctrl.trip['sample'] == 2
    assert 'max_force' in ctrl.trip['reason']
    for force in (0.0, 0.001, math.nan, 0.004):            # latched: safe voltage held
        assert ctrl.step(force, 0.005) == ctrl.safe_voltage
    assert ctrl.trip['sample'] == 2
    assert ctrl.clear_trip() and ctrl.trip is None and not ctrl.clear_trip()
    v = ctrl.step(0.001, 0.005)
    assert v == pytest.approx(ctrl.safe_voltage, abs=5.0)   # bumpless from the held voltage
    assert ctrl.trip is None


def test_the_gripper_configuration_is_the_same_with_or_without_the_grasp():
    from piezo_force_control.bringup.setup import GripperSetup
    with_grasp = GripperSetup.default()
    without = GripperSetup.default(grasp=False, duration=DURATION)
    assert without.params('cantilever') == with_grasp.params('cantilever')
    assert without.params('cantilever')['object.gap'] == 1e-5
    assert without.params('finger') == with_grasp.params('finger')
    assert not without.grasp and with_grasp.grasp


def _in_process(preset, gap=None):
    from piezo_force_control.bringup.setup import GripperSetup, run_in_process
    setup = GripperSetup.default(object_preset=preset, gap=gap, grasp=False,
                                 duration=DURATION)
    return run_in_process(setup)[0]


@pytest.mark.parametrize('preset', PRESETS)
def test_in_process_duration_runs_stay_within_the_envelope(preset):
    result = _in_process(preset)
    assert np.max(np.abs(result.force)) < 0.02       # the controller's max_force
    assert np.all(np.abs(result.voltage_command) <= 100.0)


@pytest.mark.ros
@pytest.mark.parametrize('preset', PRESETS)
def test_bringup_duration_stays_within_the_envelope(preset, tmp_path):
    """``bringup --duration 0.3 --object PRESET``: exit 0, nothing tripped."""
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup
    setup = GripperSetup.default(object_preset=preset, grasp=False, duration=DURATION)
    result = run_graph(setup, log_dir=str(tmp_path / 'logs'))
    assert result.ok, result.error
    assert 'safety envelope' not in result.error
    assert result.counters['voltages_late'] == 0
    assert result.counters['finger_stamp_mismatch'] == 0


@pytest.mark.ros
def test_a_run_leaving_the_envelope_stops_with_the_reason_exit_1(tmp_path):
    """The issue's run (the object touching, gap 0): the controller trips, bringup names
    the trip and exits 1; the in-process twin trips at the same sample."""
    gap = 0.0
    twin = _in_process('flexible', gap)
    force = np.abs(twin.force)
    over = np.flatnonzero(force > 0.02)
    proc = subprocess.run(
        [sys.executable, '-m', 'piezo_force_control.cli', 'bringup', '--duration',
         str(DURATION), '--object', 'flexible', '--gap', str(gap), '--no-record',
         '--log-dir', str(tmp_path / 'logs')],
        cwd=str(tmp_path), capture_output=True, text=True, timeout=240)
    if over.size == 0:          # this configuration stays inside: the run must say done
        assert proc.returncode == 0, proc.stderr
        return
    assert proc.returncode == 1, proc.stderr
    error = [line for line in proc.stderr.splitlines() if 'error:' in line]
    assert error and 'safety envelope' in error[0], proc.stderr
    assert f'controller tripped at sample {over[0]} ' in error[0], (over[0], error[0])
    assert 'Traceback' not in proc.stderr


@pytest.mark.ros
def test_a_limit_lowered_below_the_held_force_aborts_the_grasp_it_knows(ros_env, ros_node,
                                                                      tmp_path):
    """The issue's case on the commanded graph: the force limits lowered below the held
    force. The controller's max_force alone is refused while grasp.max_force is above it
    (the grasp's limit must follow the controller's); both in one batch (with a set-point
    below them) are accepted and
    the grasp aborts on the next sample: grasp/phase 'aborted: ...' with the reason (it
    stayed 'hold'), the result 'aborted' (it was 'released'); the envelope trips on the
    same held sample, so the next grasp is refused naming ~/enable true (it was accepted
    and 'reached' 0.40 mN), and after ~/enable true a grasp below the new limits is
    reached."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParametersAtomically
    from std_srvs.srv import SetBool
    from test_ros_commanded import COMMANDED, _Client, graph_in_background

    from piezo_force_control.bringup.setup import GripperSetup

    def double(name, value):
        return Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))

    setup = GripperSetup.default(object_preset='flexible', gap=4e-6,
                                 overrides={'controller': COMMANDED})
    with graph_in_background(setup, ros_env, tmp_path / 'logs') as (procs, out):
        gripper = _Client(ros_node)
        reply = gripper.trigger(gripper.grasp)
        assert reply.success, reply.message
        assert gripper.result(1, 'reached')['outcome'] == 'reached'
        assert gripper.spin_until(lambda: gripper.phases[-1:] == ['hold'])
        alone = gripper.set_force('max_force', 4e-3)           # below the held 8 mN
        assert not alone.successful and 'grasp.max_force' in alone.reason, alone.reason
        batch = ros_node.create_client(SetParametersAtomically,
                                       '/controller/set_parameters_atomically')
        lowered = gripper.call(batch, SetParametersAtomically.Request(parameters=[
            double('grasp.force_setpoint', 3e-3), double('grasp.max_force', 4e-3),
            double('max_force', 4e-3)])).result
        assert lowered.successful, lowered.reason
        aborted = gripper.result(1, 'aborted')
        assert aborted['outcome'] == 'aborted', aborted
        assert 'max_force' in aborted['reason'], aborted
        assert gripper.spin_until(lambda: gripper.phases[-1].startswith('aborted: '))
        assert not any(r['outcome'] == 'released' for r in gripper.results)
        # the held force was beyond the controller's new max_force too: the envelope
        # tripped on the same sample (latched), so the next grasp waits for ~/enable
        again = gripper.trigger(gripper.grasp)
        assert not again.success and '~/enable true' in again.message, again.message
        enable = ros_node.create_client(SetBool, '/controller/enable')
        cleared = gripper.call(enable, SetBool.Request(data=True))
        assert cleared.success, cleared.message
        reply = gripper.trigger(gripper.grasp)
        assert reply.success and 'grasp 2 started' in reply.message, reply.message
        assert 'max_force 0.004 N' in reply.message, reply.message
        second = gripper.result(2, 'reached')
        assert second['outcome'] == 'reached', (second, gripper.phases[-5:])
        assert second['peak_force_n'] < 4e-3, second
    result = out['result']
    assert result.ok or 'trip' in result.error, result.error
