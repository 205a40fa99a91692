"""The ``controller`` node (a process) against a force sensor played by the test: NaN
samples and a silent sensor drive the safe voltage within the sensor timeout, say so on
/diagnostics (ERROR, with the reason), and the loop resumes bumplessly; in lockstep the
voltages equal a sample-by-sample model of that policy; in wall-clock mode the same,
plus the hand-over of ``cantilever/voltage`` through ``~/enable``."""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from ros_probes import DiagnosticsLog, spin_rounds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANTILEVER = os.path.join(ROOT, 'config', 'cantilever.yaml')
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
READY = r'controller ready'
T_NS = 100_000                    # sample period, ns (10 kHz)
TIMEOUT_NS = 500_000              # sensor_timeout 5e-4 s = 5 periods
LOOP = 'controller: force loop'


class FakeLockstepSensor:
    """Plays the lockstep cantilever: /clock t_k, then the force of an in-process plant
    (or NaN, or nothing: ``faults[k]`` = 'nan' / 'silent'), then waits for the voltage.
    Unanswered after ``wait`` s (wall), it steps with the last voltage, as the
    cantilever node does. ``gates[k]``: publish sample k only once ``gates[k]()``."""

    def __init__(self, node, plant, n, faults, gates, wait=0.2):
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64
        self.node, self.plant, self.n = node, plant, n
        self.faults, self.gates, self.wait = faults, gates, wait
        self.k = 0
        self.u: list[float] = []
        self.missing: list[int] = []
        self.voltage = 0.0
        self.waiting_since = None
        self.gated = False
        self.clock_pub = node.create_publisher(Clock, '/clock', 100)
        self.force_pub = node.create_publisher(WrenchStamped, 'cantilever/force', 100)
        self.sub = node.create_subscription(Float64, 'cantilever/voltage', self._on_voltage,
                                            100)
        self._clock, self._force = Clock(), WrenchStamped()

    def matched(self) -> bool:
        return self.force_pub.get_subscription_count() >= 1 and \
            self.sub.get_publisher_count() >= 1

    def _publish(self) -> None:
        k = self.k
        sec, nanosec = divmod(k * T_NS, 1_000_000_000)
        self._clock.clock.sec, self._clock.clock.nanosec = sec, nanosec
        self.clock_pub.publish(self._clock)
        fault = self.faults.get(k)
        if fault != 'silent':
            self._force.header.stamp.sec, self._force.header.stamp.nanosec = sec, nanosec
            self._force.wrench.force.x = math.nan if fault == 'nan' else \
                self.plant.measure().force
            self.force_pub.publish(self._force)
        self.waiting_since = time.monotonic()

    def _advance(self, voltage: float) -> None:
        self.u.append(voltage)
        self.voltage = voltage
        self.plant.step(voltage)
        self.k += 1
        self.waiting_since = None
        if self.k < self.n:
            if self.k in self.gates:
                self.gated = True
            else:
                self._publish()

    def _on_voltage(self, msg) -> None:
        if self.waiting_since is not None:
            self._advance(msg.data)

    def poll(self) -> bool:
        """Between spins: open gates, step on time-outs. True when the run is done."""
        if self.gated and self.gates[self.k]():
            self.gated = False
            self._publish()
        elif self.waiting_since is not None and \
                time.monotonic() - self.waiting_since > self.wait:
            self.missing.append(self.k)
            self._advance(self.voltage)
        return self.k >= self.n


def _controller():
    from piezo_force_control.control import design_controller
    from piezo_force_control.params import load_params_file
    return design_controller(load_params_file(CONTROLLER, 'controller'),
                             emit_warnings=False).controller()


def _expected(plant, n, faults, reference):
    """The node's policy, sample by sample (see nodes/controller_loop.py)."""
    ctrl = _controller()
    u = []
    last_valid = last_force = 0
    answered = -1
    for k in range(n):
        t = k * T_NS
        v = None
        if t - last_force >= TIMEOUT_NS and t > answered:           # /clock: silent
            v = ctrl.hold()
            answered = t
        fault = faults.get(k)
        if fault != 'silent':
            if fault == 'nan':
                w = ctrl.hold() if t - last_valid >= TIMEOUT_NS else ctrl.step(math.nan,
                                                                                reference)
            else:
                last_valid = t
                w = ctrl.step(plant.measure().force, reference)
            last_force = t
            if t > answered:
                v, answered = w, t
        if v is None:                                                # nobody answered
            v = u[-1] if u else 0.0
        u.append(v)
        plant.step(v)
    return np.array(u)


@pytest.mark.ros
def test_nan_and_silent_sensor_lockstep(launcher, ros_node):
    from piezo_force_control.physics import CantileverPlant
    n = 1300
    faults = {k: 'nan' for k in range(400, 600)} | {k: 'silent' for k in range(900, 1000)}
    diag = DiagnosticsLog(ros_node)

    def error(text):
        return lambda: diag.find(LOOP, lambda d: d['_level'] == 2 and text in d['_message'])

    gates = {450: error('non-finite force samples for 0.0005 s (sim time)'),
             700: lambda: diag.find(LOOP, lambda d: d['sensor_status'] == 'ok'
                                    and d['sensor_resumes'] == '1'),
             # the controller subscribes /clock once the force samples stop: the next
             # tick goes out once that subscription is matched
             901: lambda: sensor.clock_pub.get_subscription_count() >= 1,
             950: error('no force sample for 0.0005 s (sim time)')}
    sensor = FakeLockstepSensor(ros_node, CantileverPlant.from_file(CANTILEVER), n, faults,
                                gates)
    node = launcher.start('controller', params_file=CONTROLLER, parameters={
        'reference': 8e-3, 'sensor_timeout': TIMEOUT_NS * 1e-9, 'diagnostics_rate': 20.0})
    assert node.wait_for_output(READY, 60), node.output()
    assert spin_rounds(ros_node, sensor.matched, 60), node.output()
    sensor._publish()
    assert spin_rounds(ros_node, sensor.poll, 120), (sensor.k, node.output()[-800:])

    expected = _expected(CantileverPlant.from_file(CANTILEVER), n, faults, 8e-3)
    u = np.array(sensor.u)
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-12)
    assert sensor.missing == [900, 901, 902, 903]       # silent, not yet timed out
    assert np.all(u[404:600] == 0.0) and np.all(u[904:1001] == 0.0)   # safe within 5 T
    assert np.all(u[400:404] == u[399]) and u[399] > 20.0    # NaN < timeout: held
    assert abs(u[600]) < 1e-9                                 # resumed from the held 0 V
    assert abs(u[601] - u[600]) <= np.max(np.abs(np.diff(u[:100])))   # no kick either
    final = diag.wait(LOOP, lambda d: d['samples'] == str(n - 100))
    assert (final['invalid_samples'], final['sensor_timeouts'], final['sensor_resumes']) \
        == ('200', '2', '2')
    assert final['answered_on_clock'] == '97' and final['not_answered_twice'] == '1'
    assert final['voltages_published'] == str(n - 4) and final['_level'] == 0
    assert 'safe_voltage 0 V applied' in error('no force sample')()['_message']
    assert int(final['clock_subscriptions']) >= 1


class WallSensor:
    """A force sensor on the wall clock (500 Hz): ``value`` None = silent."""

    def __init__(self, node):
        from geometry_msgs.msg import WrenchStamped
        from std_msgs.msg import Float64
        self.value: float | None = 4e-3
        self.pub = node.create_publisher(WrenchStamped, 'cantilever/force', 100)
        self.msg = WrenchStamped()
        self.voltages: list[tuple[float, float]] = []       # (monotonic s, V)
        node.create_subscription(Float64, 'cantilever/voltage', lambda m: self.voltages.append(
            (time.monotonic(), m.data)), 1000)
        self.node = node
        self.other = None            # another node's voltage publisher (hand-over)
        self.timer = node.create_timer(0.002, self._tick)

    def _tick(self) -> None:
        if self.value is not None:
            self.msg.header.stamp = time_msg(time.time())
            self.msg.wrench.force.x = self.value
            self.pub.publish(self.msg)

    def since(self, t0: float) -> list[float]:
        return [v for t, v in self.voltages if t >= t0]


def time_msg(seconds: float):
    from builtin_interfaces.msg import Time
    sec, nanosec = divmod(int(seconds * 1e9), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


@pytest.mark.ros
def test_wall_clock_sensor_timeout_and_hand_over(launcher, ros_node):
    from std_msgs.msg import Float64
    from std_srvs.srv import SetBool

    from piezo_force_control.nodes._params import RemoteParameters
    diag = DiagnosticsLog(ros_node)
    sensor = WallSensor(ros_node)
    # (this fake sensor reads a constant while the voltage ramps: a stuck sensor by the
    # supervisor's rules, which are switched off here: the test is the time-out's)
    node = launcher.start('controller', params_file=CONTROLLER, parameters={
        'clock_mode': 'wall', 'loop_rate': 2000.0, 'reference': 5e-3,
        'sensor_timeout': 0.2, 'diagnostics_rate': 20.0, 'supervisor.stuck_time': 0.0,
        'supervisor.stuck_repeats': 0, 'supervisor.rail_time': 0.0})
    assert node.wait_for_output(READY, 60), node.output()
    running = diag.wait(LOOP, lambda d: d['sensor_status'] == 'ok'
                        and float(d['voltage_V']) > 1.0,
                        60)
    assert running['clock_mode'] == 'wall' and running['controller_dt_s'] == '0.0005'

    # (counts are compared with the previous state: this test's 500 Hz sensor runs in
    # a Python process on a loaded machine and may itself stall past the timeout)
    sensor.value = math.nan                                   # NaN samples
    err = diag.wait(LOOP, lambda d: d['_level'] == 2 and 'non-finite' in d['_message'])
    assert 'non-finite force samples for 0.2 s (wall time)' in err['_message']
    assert err['voltage_V'] == '0.0' and int(err['invalid_samples']) > 0
    # drain the voltages held before the timeout (a loaded test process may still have
    # some queued behind the diagnostics), so that t_resume splits before/after cleanly
    assert spin_rounds(ros_node, lambda: sensor.voltages and sensor.voltages[-1][1] == 0.0,
                       20), sensor.voltages[-3:]
    spin_rounds(ros_node, lambda: False, 0.3)
    assert sensor.voltages[-1][1] == 0.0
    sensor.value = 5e-3                                       # valid: error 0 from now on
    t_resume = time.monotonic()
    back = diag.wait(LOOP, lambda d: d['sensor_status'] == 'ok'
                     and int(d['sensor_resumes']) > int(err['sensor_resumes']))
    assert back['_level'] == 0
    resumed = sensor.since(t_resume)
    assert resumed and max(abs(v) for v in resumed) < 1e-6   # bumpless from 0 V, e = 0

    sensor.value = None                                       # silent
    err = diag.wait(LOOP, lambda d: d['_level'] == 2 and 'no force sample' in d['_message'])
    assert 'no force sample for 0.2 s (wall time)' in err['_message']
    assert int(err['sensor_timeouts']) >= 2
    sensor.value = 5e-3
    diag.wait(LOOP, lambda d: d['sensor_status'] == 'ok'
              and int(d['sensor_resumes']) > int(err['sensor_resumes']))
    remote = RemoteParameters(ros_node, ros_node.executor, '/controller', timeout=30)
    (ok,) = remote.set({'sensor_timeout': 5.0})               # a node parameter, live
    assert ok.successful, ok.reason
    diag.wait(LOOP, lambda d: d['sensor_timeout_s'] == '5.0')

    client = ros_node.create_client(SetBool, '/controller/enable')
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(SetBool.Request(data=False))   # hand over
    assert spin_rounds(ros_node, future.done, 30) and future.result().success
    off = diag.wait(LOOP, lambda d: d['enabled'] == 'False' and d['_level'] == 1)
    assert 'disabled: cantilever/voltage handed over' in off['_message']
    sensor.other = ros_node.create_publisher(Float64, 'cantilever/voltage', 100)
    for _ in range(20):                                       # the other node drives
        sensor.other.publish(Float64(data=12.5))
        spin_rounds(ros_node, lambda: False, 0.01)
    later = diag.wait(LOOP, lambda d: d['enabled'] == 'False'
                      and int(d['ticks']) > int(off['ticks']) + 100)
    assert later['voltages_published'] == off['voltages_published']   # silent meanwhile
    t_on = time.monotonic()
    future = client.call_async(SetBool.Request(data=True))    # take it back
    assert spin_rounds(ros_node, future.done, 30) and future.result().success
    on = diag.wait(LOOP, lambda d: d['enabled'] == 'True'
                   and int(d['voltages_published']) > int(off['voltages_published']) + 50)
    # bumpless from the 12.5 V the other node applied (not from its own last ~0 V); with
    # this fake sensor the error stays 0, so the controller then drifts slowly towards
    # its own e = 0 equilibrium (the leaky integrator), without a step
    taken = np.array(sensor.since(t_on))
    assert len(taken) > 50 and abs(taken[0] - 12.5) < 1e-9
    assert np.max(np.abs(np.diff(taken))) < 0.01 and abs(float(on['voltage_V']) - 12.5) < 0.5
    result = launcher.stop_process(node)
    assert result.returncode == 0, node.output()


def _run_beside_a_foreign_force_publisher(launcher, ros_node, foreign_samples, n=600):
    """A lockstep run of ``n`` samples at 8 mN on the fake sensor while a second publisher
    on cantilever/force sends ``foreign_samples[k]`` (WrenchStamped messages) just before
    real sample k. Checks that every real sample was answered with the voltages of the
    run without them; returns the loop's final /diagnostics values."""
    from geometry_msgs.msg import WrenchStamped

    from piezo_force_control.physics import CantileverPlant
    diag = DiagnosticsLog(ros_node)
    foreign = ros_node.create_publisher(WrenchStamped, 'cantilever/force', 100)

    def gate(k):
        def send():
            foreign.publish(foreign_samples[k])
            return True
        return send
    sensor = FakeLockstepSensor(ros_node, CantileverPlant.from_file(CANTILEVER), n, {},
                                {k: gate(k) for k in foreign_samples}, wait=5.0)
    node = launcher.start('controller', params_file=CONTROLLER, parameters={
        'reference': 8e-3, 'diagnostics_rate': 20.0})
    assert node.wait_for_output(READY, 60), node.output()
    assert spin_rounds(ros_node, lambda: sensor.matched()
                       and foreign.get_subscription_count() >= 1, 60), node.output()
    sensor._publish()
    assert spin_rounds(ros_node, sensor.poll, 120), (sensor.k, node.output()[-800:])
    assert sensor.missing == []                             # every sample answered
    expected = _expected(CantileverPlant.from_file(CANTILEVER), n, {}, 8e-3)
    np.testing.assert_allclose(np.array(sensor.u), expected, rtol=1e-9, atol=1e-12)
    final = diag.wait(LOOP, lambda d: d['samples'] == str(n))
    assert final['voltages_published'] == str(n) and final['tripped'] == 'False', final
    return final


def _wrench(stamp_ns: int, force: float = 0.0, frame: str = ''):
    from geometry_msgs.msg import WrenchStamped
    msg = WrenchStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = frame
    msg.wrench.force.x = force
    return msg


@pytest.mark.ros
def test_one_far_future_sample_from_a_foreign_node_does_not_stop_the_lockstep(launcher,
                                                                             ros_node):
    """The issue's case: one WrenchStamped stamped far in the future from another node
    (a second publisher on cantilever/force) in the middle of a lockstep run: every real
    sample is still answered, with the voltages of the run without it (the controller
    used to answer it and then none of the real ones: the plant held its voltage, the
    run froze). It is ignored as another publisher's before its stamp is looked at (a
    far-future stamp from the kept publisher itself is refused by the supervisor:
    test_supervisor.py)."""
    final = _run_beside_a_foreign_force_publisher(
        launcher, ros_node, {300: _wrench((2**31 - 1) * 10**9, frame='elsewhere')})
    assert final['force_foreign'] == '1', final


@pytest.mark.ros
def test_plausible_samples_from_a_second_force_publisher_are_ignored_and_named(launcher,
                                                                            ros_node):
    """A second publisher on cantilever/force sends 20 samples stamped exactly at the
    next sample times, each before the real one: the controller stepped on them (and
    refused the real ones as repeated stamps), driving the plant on a false force. Now
    they are ignored by publisher: every real sample answered with the voltages of the
    run without them, the 20 counted and the publisher named on /diagnostics."""
    final = _run_beside_a_foreign_force_publisher(
        launcher, ros_node, {k: _wrench(k * T_NS) for k in range(300, 320)})
    assert final['force_foreign'] == '20', final
    assert 'pid' in final['force_foreign_publishers'], final
    assert final['stamps_backwards'] == '0', final


class WallPlant:
    """The cantilever played in the test process on the wall clock: a 1 kHz force sensor
    (the plant itself at 10 kHz, stepped with the latest voltage over the wall time
    elapsed), whose reading can be made to stick (``stuck``: the value it reads)."""

    def __init__(self, node, plant):
        from geometry_msgs.msg import WrenchStamped
        from std_msgs.msg import Float64
        self.plant = plant
        self.stuck: float | None = None
        self.stuck_since: float | None = None
        self.voltage = 0.0
        self.voltages: list[tuple[float, float]] = []        # (monotonic s, V)
        self.true_after_stuck = 0.0                          # N, largest true force
        self.pub = node.create_publisher(WrenchStamped, 'cantilever/force', 100)
        node.create_subscription(Float64, 'cantilever/voltage', self._on_voltage, 1000)
        self.msg = WrenchStamped()
        self.msg.header.frame_id = 'force_sensor'
        self.t_plant = time.monotonic()
        self.timer = node.create_timer(0.001, self._tick)

    def _on_voltage(self, msg) -> None:
        self.voltage = msg.data
        self.voltages.append((time.monotonic(), msg.data))

    def _tick(self) -> None:
        now = time.monotonic()
        steps = min(int((now - self.t_plant) / 1e-4), 2000)
        if steps:
            run = self.plant.simulate(np.full(steps, self.voltage))
            if self.stuck is not None:
                self.true_after_stuck = max(self.true_after_stuck,
                                            float(np.max(run.force_true)))
        self.t_plant += steps * 1e-4
        value = self.plant.measure().force if self.stuck is None else self.stuck
        self.msg.header.stamp = time_msg(time.time())
        self.msg.wrench.force.x = value
        self.pub.publish(self.msg)

    def stick(self, value: float) -> None:
        self.stuck, self.stuck_since = value, time.monotonic()


@pytest.mark.ros
def test_wall_mode_a_stuck_sensor_trips_before_the_force_exceeds_max_force(launcher,
                                                                          ros_node):
    """The issue's case: wall mode, holding (6 mN), the force reads a constant 0 (for 1.5 s
    it drove 100 V and 25.9 mN > max_force 20 mN with only a 'voltage saturated' WARN).
    Now the stuck sensor trips to the safe voltage before the true force reaches
    max_force and says why on /diagnostics (ERROR)."""
    from piezo_force_control.physics import CantileverPlant
    diag = DiagnosticsLog(ros_node)
    wall = WallPlant(ros_node, CantileverPlant.from_file(CANTILEVER))
    # (a sensor played by a Python timer in a loaded test process stalls for ms at
    # times: a 50 ms time-out, as for a jittery sensor on a rig; the set-point raised in
    # steps of 2 mN to 6 mN, each once the force has followed, so that its stalls do not
    # make the start overshoot; this sensor's stalls also delay the trip by up to ~10 ms:
    # 6 mN leaves them the margin to max_force that a steady sensor does not need)
    from piezo_force_control.nodes._params import RemoteParameters
    node = launcher.start('controller', params_file=CONTROLLER, parameters={
        'clock_mode': 'wall', 'loop_rate': 2000.0, 'reference': 2e-3,
        'diagnostics_rate': 20.0, 'sensor_timeout': 0.05})
    assert node.wait_for_output(READY, 60), node.output()
    remote = RemoteParameters(ros_node, ros_node.executor, '/controller', timeout=30)
    for setpoint in (2e-3, 4e-3, 6e-3):
        (ok,) = remote.set({'reference': setpoint})
        assert ok.successful, ok.reason
        held = spin_rounds(ros_node, lambda: abs(wall.plant.measure().force_true
                                                 - setpoint) < 5e-4, 60)
        assert held, ' '.join(f'{k}={v}' for k, v in (diag.find(LOOP) or {}).items()
                              if 'trip' in k or 'sensor' in k)
    holding = diag.wait(LOOP, lambda d: d['sensor_status'] == 'ok')
    assert holding['tripped'] == 'False', holding
    wall.stick(0.0)
    t_stuck = wall.stuck_since
    tripped = diag.wait(LOOP, lambda d: d['tripped'] == 'True', 30)
    assert 'stuck force sensor' in tripped['trip_reason'] and tripped['_level'] == 2
    assert tripped['stuck_trips'] == '1'
    assert spin_rounds(ros_node, lambda: any(t > t_stuck and v == 0.0
                                             for t, v in wall.voltages), 10)
    t_safe = next(t for t, v in wall.voltages if t > t_stuck and v == 0.0)
    spin_rounds(ros_node, lambda: False, 0.3)               # the force relaxes
    print(f'stuck sensor, wall mode: safe voltage {1e3 * (t_safe - t_stuck):.1f} ms after '
          f'the fault; true force at most {1e3 * wall.true_after_stuck:.2f} mN')
    assert wall.true_after_stuck < 0.02, wall.true_after_stuck
    assert t_safe - t_stuck < 0.5                              # generous (wall clock)
    assert 'stuck force sensor' in node.output()              # said in the log too
    wall.timer.cancel()
    result = launcher.stop_process(node)
    assert result.returncode == 0, node.output()


@pytest.mark.ros
def test_wall_mode_a_sensor_slower_than_the_timeout_is_said_once_and_does_not_chatter(
        launcher, ros_node):
    """The issue's case: the default 0.5 ms sensor_timeout against a slower sensor (here
    500 Hz) chattered between the safe voltage and regulation (650 time-outs in 4.5 s,
    never said why). Now the rate seen is said once (log, /diagnostics) and the time-out
    in force is 3 of its periods."""
    diag = DiagnosticsLog(ros_node)
    sensor = WallSensor(ros_node)
    # (the fake sensor reads a constant: the stuck-sensor rules are off, as above)
    node = launcher.start('controller', params_file=CONTROLLER, parameters={
        'clock_mode': 'wall', 'reference': 4e-3, 'diagnostics_rate': 20.0,
        'supervisor.stuck_time': 0.0, 'supervisor.stuck_repeats': 0,
        'supervisor.rail_time': 0.0})
    assert node.wait_for_output(READY, 60), node.output()
    said = diag.wait(LOOP, lambda d: 'slower than sensor_timeout' in d['sensor_notes'], 60)
    # the rule, on the period the node saw (the stand-in's Python timer stamps its
    # samples when it publishes: on a loaded machine an interval can be short)
    period = float(said['sensor_period_s'])
    assert period > 5e-4, said                    # slower than the 0.5 ms time-out
    assert float(said['sensor_timeout_effective_s']) >= 3 * period * (1 - 1e-9), said
    later = diag.wait(LOOP, lambda d: int(d['samples']) >= int(said['samples']) + 500, 60)
    timeouts = int(later['sensor_timeouts']) - int(said['sensor_timeouts'])
    print(f'500 Hz sensor, wall mode: {timeouts} time-outs in '
          f'{int(later["samples"]) - int(said["samples"])} samples after the note; period '
          f'seen {float(later["sensor_period_s"]) * 1e3:.3f} ms')
    assert timeouts <= 25, later                 # a stalled test process, not chatter
    assert node.output().count('slower than sensor_timeout') == 1
    assert later['sensor_notes'].count('slower than sensor_timeout') == 1
    sensor.timer.cancel()
    result = launcher.stop_process(node)
    assert result.returncode == 0, node.output()
