"""The ``cantilever`` node: lockstep reproduces ``CantileverPlant.simulate`` exactly,
runtime parameter changes, NaN voltages, timeouts, wall-clock mode, the ros2 run path."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from ros_probes import DiagnosticsLog

from piezo_force_control.physics import CantileverPlant

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      'config', 'cantilever.yaml')
RATE = 10_000.0
#: the test's probe node plays the controller: the one driver the cantilever accepts
PROBE_DRIVES = {'voltage_drivers': ['test_probe']}
READY = r'cantilever ready'


def _voltages(n: int) -> np.ndarray:
    """A signal that exercises hysteresis and contact: ramp, sine, step down, ±."""
    t = np.arange(n) / RATE
    u = 40.0 * np.minimum(t / 0.05, 1.0) + 15.0 * np.sin(2 * np.pi * 60.0 * t)
    u[n // 2:] -= 50.0
    return u


class LockstepDriver:
    """Plays a controller in the test process: answers force sample k with ``u[k]``.

    ``pause_at`` holds the answer to some samples back until :meth:`resume` (to change
    parameters at a known step). ``u[k]`` may be NaN.
    """

    def __init__(self, node, voltages, pause_at=()):
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64
        self.node = node
        self.u = [float(v) for v in voltages]
        self.pause_at = set(pause_at)
        self.paused: int | None = None
        self.force: list[float] = []
        self.stamps: list[int] = []
        self.frames: set[str] = set()
        self.deflection: list[float] = []
        self.clock: list[int] = []
        self.log = DiagnosticsLog(node, spin=self.spin)
        self.msg = Float64()
        self.pub = node.create_publisher(Float64, 'cantilever/voltage', 100)
        node.create_subscription(WrenchStamped, 'cantilever/force', self._on_force, 100)
        node.create_subscription(Float64, 'cantilever/deflection',
                                 lambda m: self.deflection.append(m.data), 100)
        node.create_subscription(Clock, '/clock', lambda m: self.clock.append(
            m.clock.sec * 1_000_000_000 + m.clock.nanosec), 100)

    def _on_force(self, msg) -> None:
        k = len(self.force)
        self.force.append(msg.wrench.force.x)
        self.stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        self.frames.add(msg.header.frame_id)
        if k in self.pause_at:
            self.paused = k
        elif k < len(self.u):
            self._answer(k)

    def _answer(self, k: int) -> None:
        self.msg.data = self.u[k]
        self.pub.publish(self.msg)

    def resume(self) -> None:
        k, self.paused = self.paused, None
        self._answer(k)

    def wait_matched(self, timeout: float = 30.0) -> bool:
        from piezo_force_control.nodes._running import wait_for_matched
        return wait_for_matched(self.node, self.pub, 1, timeout)

    def spin(self, until, timeout: float) -> bool:
        from piezo_force_control.nodes._running import spin_until
        return spin_until(self.node.executor, until, timeout)

    def final_diagnostics(self, steps: int, timeout: float = 15.0) -> dict:
        return self.log.wait(lambda name: name.startswith('cantilever'),
                             lambda d: d['steps'] == str(steps), timeout)


def _reference(voltages, segments=((None, {}),), overrides=None, seed=None):
    """``simulate`` in pieces: ``segments`` = ((end, changes applied before it), ...)."""
    plant = CantileverPlant.from_file(CONFIG, overrides=overrides, seed=seed)
    parts, start = [], 0
    for end, changes in segments:
        if changes:
            plant.reconfigure(changes)
        parts.append(plant.simulate(voltages[start:end]))
        start = end if end is not None else len(voltages)
    cat = {name: np.concatenate([getattr(p, name) for p in parts])
           for name in ('t', 'force', 'deflection')}
    return cat


def _assert_same(driver, ref, n):
    assert len(driver.force) == n and len(driver.deflection) == n
    np.testing.assert_allclose(driver.force, ref['force'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(driver.deflection, ref['deflection'], rtol=0, atol=1e-12)
    assert np.array_equal(driver.stamps, np.round(ref['t'] * 1e9).astype(np.int64))
    assert driver.clock == driver.stamps             # /clock = sample times, in order
    assert np.ptp(ref['force']) > 1e-3               # a real signal, not zeros


@pytest.mark.ros
def test_lockstep_reproduces_simulate_exactly(launcher, ros_node):
    n = 3000
    u = _voltages(n)
    node = launcher.start('cantilever', params_file=CONFIG,
                          parameters={**PROBE_DRIVES, 'clock_mode': 'lockstep', 'seed': 7,
                                      'object.preset': 'rigid', 'duration': n / RATE,
                                      'use_sim_time': True})   # as a bringup may set
    assert node.argv[0].endswith(os.path.join('lib', 'piezo_force_control', 'cantilever'))
    driver = LockstepDriver(ros_node, u)
    assert driver.wait_matched(), node.output()
    assert driver.spin(lambda: len(driver.force) >= n, 120), (len(driver.force), node.output())
    assert launcher.wait_for_exit(node, 30) == 0, node.output()
    ref = _reference(u, overrides={'object.preset': 'rigid'}, seed=7)
    _assert_same(driver, ref, n)
    assert driver.frames == {'force_cantilever_tip'}
    diag = driver.final_diagnostics(n)
    assert diag['voltage_received'] == str(n)
    assert (diag['voltage_missing'], diag['voltage_late'], diag['voltage_rejected']) == \
        ('0', '0', '0')
    assert diag['object_preset'] == 'rigid'
    assert f'stopped after {n} steps, sim time {n / RATE:.6f} s; voltages: {n} received, ' \
           f'0 refused (NaN/inf), 0 late, 0 missing' in node.output()


@pytest.mark.ros
def test_runtime_change_nan_voltage_and_refused_change(launcher, ros_node):
    from piezo_force_control.nodes._params import RemoteParameters
    n, change_at, nan_at = 2400, 800, 1600
    u = _voltages(n)
    u[nan_at] = math.nan
    node = launcher.start('cantilever', params_file=CONFIG, parameters={**PROBE_DRIVES, 'duration': n / RATE})
    driver = LockstepDriver(ros_node, u, pause_at={change_at})
    assert driver.wait_matched(), node.output()
    remote = RemoteParameters(ros_node, ros_node.executor, '/cantilever', timeout=30)
    assert driver.spin(lambda: driver.paused is not None, 120), node.output()
    assert len(driver.force) == change_at + 1
    # refused: invalid value, and an unchangeable one; the node keeps its values
    (bad,) = remote.set({'object.stiffness': -1.0})
    assert not bad.successful
    assert bad.reason == 'cantilever: object.stiffness: must be >= 0, got -1.0'
    (bad,) = remote.set({'clock_mode': 'wall'})
    assert not bad.successful and 'clock_mode: cannot change while running' in bad.reason
    batch = remote.set_atomically({'object.preset': 'rigid', 'dynamics.a': -4.7e-8})
    assert not batch.successful and 'dynamics.a' in batch.reason
    assert remote.get(['object.preset', 'object.stiffness', 'clock_mode']) == {
        'object.preset': 'flexible', 'object.stiffness': 4000.0, 'clock_mode': 'lockstep'}
    # accepted: switch the object while running (applied before step `change_at`)
    (ok,) = remote.set({'object.preset': 'rigid'})
    assert ok.successful, ok.reason
    driver.resume()
    assert driver.spin(lambda: len(driver.force) >= n, 120), (len(driver.force), node.output())
    assert launcher.wait_for_exit(node, 30) == 0, node.output()

    held = u.copy()
    held[nan_at] = u[nan_at - 1]                      # NaN refused: last valid voltage held
    ref = _reference(held, segments=((change_at, {}), (None, {'object.preset': 'rigid'})))
    _assert_same(driver, ref, n)
    diag = driver.final_diagnostics(n)
    assert diag['voltage_rejected'] == '1' and diag['voltage_missing'] == '0'
    assert diag['voltage_late'] == '0' and diag['_level'] == 1     # WARN
    assert 'voltage_rejected 1' in diag['_message']
    assert 'refused non-finite voltage nan' in node.output()
    assert 'refused parameter change: cantilever: object.stiffness' in node.output()


@pytest.mark.ros
def test_lockstep_timeout_steps_with_held_voltage(launcher, ros_node):
    """A silent controller (matched, never answers): each step after lockstep_timeout."""
    n = 4
    node = launcher.start('cantilever', params_file=CONFIG,
                          parameters={**PROBE_DRIVES, 'lockstep_timeout': 0.05,
                                      'duration': n / RATE})
    driver = LockstepDriver(ros_node, [])            # listens, never answers
    assert driver.wait_matched(), node.output()
    assert driver.spin(lambda: len(driver.force) >= n, 60), node.output()
    assert launcher.wait_for_exit(node, 30) == 0, node.output()
    ref = _reference(np.zeros(n))                     # the held voltage: the initial 0 V
    np.testing.assert_allclose(driver.force, ref['force'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(driver.deflection, ref['deflection'], rtol=0, atol=1e-12)
    diag = driver.final_diagnostics(n)
    assert diag['voltage_missing'] == str(n) and diag['voltage_received'] == '0'
    assert 'no voltage for t = 0.000000 s within lockstep_timeout' in node.output()


@pytest.mark.ros
def test_wall_clock_mode_uses_the_latest_voltage(launcher, ros_node):
    from std_msgs.msg import Float64
    n, rate = 1000, 1000.0
    node = launcher.start('cantilever', params_file=CONFIG,
                          parameters={'voltage_drivers': ['*'],   # the plain subscription
                                      'clock_mode': 'wall', 'sample_rate': rate,
                                      'duration': n / rate, 'start_timeout': 30.0,
                                      'hysteresis.enabled': False, 'creep.enabled': False,
                                      'force_sensor.noise_std': 0.0,
                                      'force_sensor.resolution': 0.0})
    driver = LockstepDriver(ros_node, [])
    # 30 V every 2 ms from the start: the node runs on its own clock, whenever it hears us
    keep_sending = ros_node.create_timer(0.002, lambda: driver.pub.publish(Float64(data=30.0)))
    assert driver.wait_matched(), node.output()
    # The node does not wait for anyone in wall mode: a loaded test process may miss
    # samples, so wait for all n or for the node's exit, then drain what is in flight.
    driver.spin(lambda: len(driver.force) >= n or node.poll() is not None, 60)
    driver.spin(lambda: len(driver.force) >= n, 2.0)
    keep_sending.cancel()
    assert launcher.wait_for_exit(node, 30) == 0, node.output()
    assert n // 2 <= len(driver.force) <= n, len(driver.force)
    assert not driver.clock                                  # no /clock in wall mode
    steps = np.diff(driver.stamps)
    assert np.all(steps > 0) and np.all(steps % 1_000_000 == 0)   # sample times, in order
    plant = CantileverPlant.from_file(CONFIG, overrides={
        'hysteresis.enabled': False, 'creep.enabled': False})
    static = plant.simulate(np.full(4000, 30.0)).force[-1]   # flexible object, 30 V
    assert static > 5e-3
    settled = np.mean(driver.force[-100:])                  # the last 0.1 s
    assert 0.8 * static < settled < 1.2 * static, (settled, static)   # driven by 30 V
    diag = driver.final_diagnostics(n)
    assert diag['clock_mode'] == 'wall' and int(diag['voltage_received']) > 0


@pytest.mark.ros
def test_lockstep_bookkeeping_in_process(ros_env, monkeypatch):
    """Late, duplicate and NaN voltages and timeouts, on a node in this process."""
    import time

    import rclpy
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes.cantilever import CantileverNode
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    try:
        node = CantileverNode(context=context, parameter_overrides=[
            Parameter('start_timeout', value=0.0), Parameter('lockstep_timeout', value=0.5)])
        voltage = node.inputs['voltage']
        node._on_input(voltage, 5.0, {'source_timestamp': time.time_ns()})
        assert voltage.late == 1 and node.steps == 0          # before the first sample
        node._try_start()
        assert node.started and node.published == 1
        sent = node._sent_ns
        node._on_input(voltage, 7.0, {'source_timestamp': sent - 1})
        assert voltage.late == 2 and node.steps == 0          # sent before sample 0
        node._on_input(voltage, 7.0, {'source_timestamp': sent + 1})
        assert node.steps == 1 and voltage.value == 7.0 and node.published == 2
        node._on_input(voltage, math.inf, {'source_timestamp': time.time_ns()})
        assert node.steps == 2 and voltage.rejected == 1 and voltage.value == 7.0
        node._on_input(voltage, 9.0, {'source_timestamp': node._sent_ns - 10})
        assert voltage.late == 3 and node.steps == 2
        node._check_timeout()
        assert node.steps == 2 and voltage.missing == 0       # not yet
        monkeypatch.setattr(time, 'monotonic', lambda: node._wait_start + 0.6)
        node._check_timeout()
        assert node.steps == 3 and voltage.missing == 1 and voltage.value == 7.0
        monkeypatch.undo()
        assert node.counters()['voltage_received'] == 5
        assert abs(node.plant.time - 3 / RATE) < 1e-15
        node.destroy_node()
    finally:
        context.try_shutdown()


@pytest.mark.ros
def test_one_driver_an_intruder_before_and_during_the_run_is_named_and_ignored(
        launcher, ros_node):
    """Issue 11, one driver of the piezo: an intruder node publishing 50 V on
    cantilever/voltage before the driver exists does not start the lockstep; during the run
    its 50 V are ignored (the samples are exactly ``simulate``'s for the driver's
    voltages), and it is named (node, GID) in the log and on /diagnostics."""
    import re
    import time

    import rclpy
    from std_msgs.msg import Float64
    n = 2000
    u = _voltages(n)
    intruder = rclpy.create_node('intruder', context=ros_node.context)
    ros_node.executor.add_node(intruder)
    bad = intruder.create_publisher(Float64, 'cantilever/voltage', 100)
    try:
        node = launcher.start('cantilever', params_file=CONFIG, parameters={
            **PROBE_DRIVES, 'seed': 3, 'duration': n / RATE, 'start_timeout': 60.0,
            'start_subscribers': 3})         # the intruder's two force listeners, the driver's
        assert node.wait_for_output(READY, 60), node.output()
        from piezo_force_control.nodes._running import spin_until, wait_for_matched
        assert wait_for_matched(intruder, bad, 1, 30)
        forces = []
        from geometry_msgs.msg import WrenchStamped
        intruder.create_subscription(WrenchStamped, 'cantilever/force',
                                     lambda m: forces.append(m.wrench.force.x), 100)
        deadline = time.monotonic() + 1.5      # the intruder alone: no start
        while time.monotonic() < deadline:
            bad.publish(Float64(data=50.0))
            spin_until(ros_node.executor, lambda: False, 0.01)
        assert forces == [], 'the lockstep started on the intruder'
        driver = LockstepDriver(ros_node, u)
        sent = {'n': 0}

        def _intrude(msg) -> None:             # a 50 V for every tenth sample
            sent['n'] += 1
            if sent['n'] % 10 == 0:
                bad.publish(Float64(data=50.0))
        intruder.create_subscription(WrenchStamped, 'cantilever/force', _intrude, 100)
        assert driver.wait_matched(), node.output()
        assert driver.spin(lambda: len(driver.force) >= n, 120), (len(driver.force),
                                                                 node.output())
        assert launcher.wait_for_exit(node, 30) == 0, node.output()
        _assert_same(driver, _reference(u, seed=3), n)     # the intruder changed nothing
        diag = driver.final_diagnostics(n)
        assert int(diag['voltage_foreign']) >= n // 10, diag
        assert diag['voltage_late'] == '0' and diag['voltage_received'] == str(n)
        named = re.search(r'/intruder \(gid ([0-9a-f]{2}\.){15}[0-9a-f]{2}, pid (\d+)\): '
                          r'\d+', diag['voltage_foreign_publishers'])
        assert named and int(named.group(2)) == os.getpid(), diag   # its process
        assert diag['_level'] == 1                           # WARN
        assert re.search(r'ignoring voltages from /intruder \(gid [0-9a-f.]+, pid \d+\): '
                         r'only test_probe may drive the piezo', node.output()), node.output()
    finally:
        ros_node.executor.remove_node(intruder)
        intruder.destroy_node()
