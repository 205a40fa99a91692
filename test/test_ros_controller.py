"""The ``controller`` node with the ``cantilever`` node, both as separate processes in
lockstep: the graph reproduces ``run_closed_loop`` bit for bit (also through a retune at
a known sample), refused changes leave the loop untouched, and the ``ros2 run`` path."""
from __future__ import annotations

import os

import numpy as np
import pytest
from ros_probes import DiagnosticsLog, spin_rounds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANTILEVER = os.path.join(ROOT, 'config', 'cantilever.yaml')
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
RATE = 10_000.0
READY = r'controller ready'
NOISE_STD = 2e-6          # N, force_sensor.noise_std of config/cantilever.yaml


DEEP = 10000             # reader history of the probe: it listens outside the loop


class Probe:
    """Listens to the loop from the test process: voltages, /diagnostics and (``forces``)
    the force samples, kept by stamp, so order and gaps are checked.

    ``start_subscribers: 2`` makes the controller wait for the voltage subscription;
    with ``forces``, ``start_force_subscribers: 2`` makes it wait for this force
    subscription before it advertises the voltage that lets the plant start (else the
    plant could start on this subscriber before the controller's own is matched).
    """

    def __init__(self, node, forces: bool = False):
        from geometry_msgs.msg import WrenchStamped
        from std_msgs.msg import Float64

        from piezo_force_control.nodes._wire import float64_from_cdr
        self.node = node
        self.voltages: list[float] = []
        self.force_stamps: list[int] = []
        self.forces: list[float] = []
        self.log = DiagnosticsLog(node)
        self.diagnostics = self.log.items
        self._f64 = float64_from_cdr
        self.voltage_sub = node.create_subscription(Float64, 'cantilever/voltage',
                                                    self._on_voltage, DEEP, raw=True)
        self.force_sub = node.create_subscription(
            WrenchStamped, 'cantilever/force', self._on_force, DEEP, raw=True) \
            if forces else None

    def _on_voltage(self, data) -> None:
        self.voltages.append(self._f64(data))

    def _on_force(self, data) -> None:
        from piezo_force_control.nodes._wire import wrench_stamped_from_cdr
        sec, nanosec, _frame, wrench = wrench_stamped_from_cdr(data)
        self.force_stamps.append(sec * 1_000_000_000 + nanosec)
        self.forces.append(wrench[0])

    def spin(self, until, timeout: float) -> bool:
        return spin_rounds(self.node, until, timeout)


def _start_pair(launcher, probe, n, controller_params=None, cantilever_params=None):
    ctrl = launcher.start('controller', params_file=CONTROLLER, parameters={
        'use_sim_time': True, 'start_subscribers': 2, 'diagnostics_rate': 5.0,
        'start_force_subscribers': 2 if probe.force_sub is not None else 0,
        **(controller_params or {})})
    assert ctrl.wait_for_output(READY, 60), ctrl.output()
    plant = launcher.start('cantilever', params_file=CANTILEVER, parameters={
        'duration': n / RATE, 'lockstep_timeout': 10.0, 'start_timeout': 60.0,
        'use_sim_time': True,
        # the probe's force subscription too: else it can miss the first samples (seen:
        # all but the last 323 of 3000 in a CI run)
        'start_subscribers': 2 if probe.force_sub is not None else 1,
        **(cantilever_params or {})})
    return ctrl, plant


def _finish(launcher, probe, ctrl, plant, n):
    assert probe.spin(lambda: len(probe.voltages) >= n, 180), \
        (len(probe.voltages), plant.output()[-800:], ctrl.output()[-800:])
    assert launcher.wait_for_exit(plant, 30) == 0, plant.output()
    final = probe.log.wait('controller: force loop', lambda d: d['samples'] == str(n))
    assert f'stopped after {n} steps, sim time {n / RATE:.6f} s; voltages: {n} received, ' \
           f'0 refused (NaN/inf), 0 late, 0 missing' in plant.output()
    return final


def _check_forces(probe, expected_force, n):
    """Forces seen by the probe (outside the loop, it may drop samples when it lags by
    more than the cantilever's 100-sample writer history): in order, no duplicates, each
    equal to the in-process run at its sample time."""
    stamps = np.array(probe.force_stamps)
    k = np.round(stamps / 1e9 * RATE).astype(int)
    assert np.array_equal(stamps, np.round(k / RATE * 1e9).astype(np.int64))
    assert len(k) > 0.3 * n and k[-1] == n - 1 and np.all(np.diff(k) > 0), len(k)
    np.testing.assert_allclose(probe.forces, expected_force[k], rtol=1e-9, atol=0)


def _controller(overrides=None):
    from piezo_force_control.control import design_controller
    from piezo_force_control.params import load_params_file
    params = load_params_file(CONTROLLER, 'controller')
    params.update(overrides or {})
    return design_controller(params, emit_warnings=False).controller()


@pytest.mark.ros
def test_lockstep_graph_reproduces_run_closed_loop(launcher, ros_node, tmp_path):
    """Fig. 15-like step from a reference CSV, hysteresis and creep on."""
    from piezo_force_control.physics import CantileverPlant
    from piezo_force_control.sim.closed_loop import run_closed_loop
    from piezo_force_control.sim.signals import read_signal_csv
    n = 3000
    csv = tmp_path / 'reference.csv'
    csv.write_text('t,force\n0,0\n0.00205,0.008\n0.15,0.004\n1,0.004\n')
    probe = Probe(ros_node, forces=True)
    ctrl, plant = _start_pair(launcher, probe, n, {'reference_file': str(csv)})
    assert ctrl.argv[0].endswith(os.path.join('lib', 'piezo_force_control', 'controller'))
    final = _finish(launcher, probe, ctrl, plant, n)

    _, reference = read_signal_csv(csv, 'force').zoh(1 / RATE, (n - 1) / RATE)
    assert reference.size == n and reference[20] == 0 and reference[21] == 0.008
    res = run_closed_loop(CantileverPlant.from_file(CANTILEVER), _controller(), reference)
    assert len(probe.voltages) == n                          # one voltage per sample
    np.testing.assert_allclose(probe.voltages, res.voltage_command, rtol=1e-9, atol=0)
    _check_forces(probe, res.sim.force, n)
    assert np.max(res.sim.force_true) > 7.9e-3                # a real step was run
    assert final['voltages_published'] == str(n) and final['invalid_samples'] == '0'
    assert final['answered_on_clock'] == '0' and final['swaps'] == '0'
    assert final['reference_source'] == 'file' and final['sensor_status'] == 'ok'
    assert final['_level'] == 0 and float(final['sample_period_s']) == pytest.approx(1e-4)
    assert 0 < float(final['step_ns_total']) / int(final['timed_steps_total']) < 1e5
    design = probe.log.find('controller: design')
    assert design['order_full'] == '5' and design['order_implemented'] == '3'
    assert 1.0 <= float(design['gamma']) <= 1.1 and design['loop_rate_hz'] == '10000.0'


@pytest.mark.ros
def test_retune_during_hold_and_refused_changes(launcher, ros_node):
    """Retune (model.alpha_o) during an 8 mN hold: accepted, swapped bumplessly at a
    sample the node reports, the run equal to the in-process loop swapped at that sample;
    an invalid, a non-converging, an unstable and a wrong-typed change (refused by rclpy
    before the node's check, counted all the same): refused, loop untouched."""
    from piezo_force_control.nodes._params import RemoteParameters
    from piezo_force_control.physics import CantileverPlant
    from piezo_force_control.sim.closed_loop import run_closed_loop
    # long enough for four refusals and a re-design on a loaded machine (20 000 samples
    # ran out before the swap once, with another job on the machine)
    n = 60000
    probe = Probe(ros_node, forces=True)
    ctrl, plant = _start_pair(launcher, probe, n, {'reference': 8e-3})
    remote = RemoteParameters(ros_node, ros_node.executor, '/controller', timeout=60)
    assert probe.spin(lambda: len(probe.voltages) >= 1000, 120), ctrl.output()[-800:]

    # refused first: the bit-exact run below shows the loop ran on untouched
    (bad,) = remote.set({'model.sp': -1.0})                     # as ros2 param set does
    assert not bad.successful and bad.reason == 'controller: model.sp: must be > 0, got -1.0'
    hang = remote.set_atomically({'weights.effort': 1e-20, 'synthesis.time_limit': 1.0})
    assert not hang.successful and 'time limit of 1 s' in hang.reason, hang.reason
    assert hang.reason.startswith('controller: synthesis.time_limit, weights.effort: ')
    (slow,) = remote.set({'loop_rate': 300.0})
    assert not slow.successful and 'unstable' in slow.reason, slow.reason
    (typed,) = remote.set({'model.sp': 'abc'})      # a string for a float: rclpy refuses it
    assert not typed.successful and typed.reason.startswith('Wrong parameter type')
    assert remote.get(['model.alpha_o', 'model.sp', 'weights.effort', 'loop_rate',
                       'synthesis.time_limit']) == {
        'model.alpha_o': 502e-9, 'model.sp': 1.931e-3, 'weights.effort': 1e-4,
        'loop_rate': 10000.0, 'synthesis.time_limit': 10.0}
    (ok,) = remote.set({'model.alpha_o': 530e-9})               # accepted: re-designed
    assert ok.successful, ok.reason
    assert remote.get(['model.alpha_o']) == {'model.alpha_o': 530e-9}
    final = _finish(launcher, probe, ctrl, plant, n)

    assert final['swaps'] == '1' and final['sensor_status'] == 'ok'
    swap_at = int(final['last_swap_sample'])
    assert 1000 <= swap_at < n - 1000
    design = probe.log.find('controller: design')
    assert (design['retunes_accepted'], design['retunes_refused']) == ('1', '4')
    assert design['last_retune'].startswith('accepted (model.alpha_o): re-designed')

    controller = _controller()
    retuned = _controller({'model.alpha_o': 530e-9})

    def on_step(k):
        if k == swap_at:
            controller.swap(retuned, take_limits=True, allow_rate_change=True)

    res = run_closed_loop(CantileverPlant.from_file(CANTILEVER), controller,
                          np.full(n, 8e-3), on_step=on_step)
    np.testing.assert_allclose(probe.voltages, res.voltage_command, rtol=1e-9, atol=0)
    _check_forces(probe, res.sim.force, n)
    # bumpless: the voltage moves at the swap no more than it does per sample anyway,
    # and the true force stays within the sensor noise of the hold before it
    u = res.voltage_command
    assert abs(u[swap_at] - u[swap_at - 1]) <= np.max(np.abs(np.diff(u[swap_at - 500:swap_at])))
    hold = res.sim.force_true[swap_at - 1000:swap_at]
    after = res.sim.force_true[swap_at:swap_at + 1000]
    assert abs(hold.mean() - 8e-3) < 1e-5
    assert np.max(np.abs(after - hold.mean())) < NOISE_STD


@pytest.mark.ros
def test_ros2_run_path_parameters_and_bad_input(launcher, ros_node):
    from std_srvs.srv import SetBool

    from piezo_force_control.nodes._params import RemoteParameters
    node = launcher.start('controller', params_file=CONTROLLER,
                          parameters={'clock_mode': 'wall', 'enabled': False},
                          remappings={'cantilever/voltage': 'piezo/voltage'})
    assert node.argv[0].endswith(os.path.join('lib', 'piezo_force_control', 'controller'))
    bad = launcher.start('controller', name='bad', params_file=CONTROLLER,
                         parameters={'model.sp': -1.0})
    typo = launcher.start('controller', name='typo', node_name='typo',
                          parameters={'model.spp': 1.0})
    assert node.wait_for_output(READY, 60), node.output()
    remote = RemoteParameters(ros_node, ros_node.executor, '/controller', timeout=60)
    described = remote.describe(['max_force', 'sensor_timeout', 'clock_mode', 'loop_rate'])
    assert described['max_force'].description.endswith('[N]')
    assert described['sensor_timeout'].description.endswith('[s]')
    assert described['loop_rate'].description.endswith('[Hz]')
    assert remote.get(['clock_mode', 'enabled']) == {'clock_mode': 'wall', 'enabled': False}
    (fixed,) = remote.set({'clock_mode': 'lockstep'})
    assert not fixed.successful and 'cannot change while running' in fixed.reason
    client = ros_node.create_client(SetBool, '/controller/enable')
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(SetBool.Request(data=True))
    assert probe_spin(ros_node, future.done, 30)
    assert future.result().success and 'enabled' in future.result().message
    assert remote.get(['enabled']) == {'enabled': True}
    names = ros_node.get_node_names_and_namespaces()
    assert ('controller', '/') in names and ('_controller_loop', '/') in names
    # the remap given to the process moves the hidden loop node's topics too
    published = dict(ros_node.get_publisher_names_and_types_by_node('_controller_loop', '/'))
    subscribed = dict(ros_node.get_subscriber_names_and_types_by_node('_controller_loop', '/'))
    assert published['/piezo/voltage'] == ['std_msgs/msg/Float64']
    assert '/cantilever/voltage' not in published and '/cantilever/force' in subscribed

    assert launcher.wait_for_exit(bad, 60) == 2
    assert 'controller: error: model.sp: must be > 0, got -1.0' in bad.output()
    assert launcher.wait_for_exit(typo, 60) == 2
    assert 'error: typo: model.spp: unknown parameter' in typo.output()
    result = launcher.stop_process(node)
    assert result.returncode == 0, node.output()
    assert 'stopped after 0 force samples' in node.output()


def probe_spin(node, until, timeout):
    return spin_rounds(node, until, timeout)
