"""Parameter transactions on the real controller node: retunes in idle, hold and inactive
read back from the bag (an independent reader: mcap + mcap_ros2), from get_parameters
and /diagnostics; the grasp's limit follows the controller's; 100 asynchronous grasp
calls all answered. (The full matrix in-process: test_retune.py.)"""
from __future__ import annotations

import glob
import os
import time

import pytest

from test_ros_commanded import COMMANDED, WAIT, _Client, graph_in_background

pytestmark = pytest.mark.ros


def _bag_series(folder: str) -> dict[str, list[float]]:
    """Voltages (V) and forces (N) of the bag, in the order recorded (one per sample)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (path,) = glob.glob(os.path.join(folder, '*.mcap'))
    out: dict[str, list[float]] = {'voltage': [], 'force': []}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/cantilever/voltage', '/cantilever/force']):
            if channel.topic.endswith('voltage'):
                out['voltage'].append(float(msg.data))
            else:
                out['force'].append(float(msg.wrench.force.x))
    return out


class _Gripper(_Client):
    """The commanded gripper's client, with get_parameters and the diagnostics."""

    def __init__(self, node):
        super().__init__(node)
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.srv import GetParameters
        self.get = node.create_client(GetParameters, '/controller/get_parameters')
        self.diagnostics: dict[str, dict[str, str]] = {}
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            values['_message'] = status.message
            self.diagnostics[status.name.split(': ')[-1]] = values

    def value(self, name: str) -> float:
        from rcl_interfaces.srv import GetParameters
        reply = self.call(self.get, GetParameters.Request(names=[name]))
        return reply.values[0].double_value

    def ok(self, name: str, value: float) -> None:
        result = self.set_force(name, value)
        assert result.successful, (name, value, result.reason)
        assert self.value(name) == value

    def diag(self, part: str, key: str, wanted: str) -> None:
        assert self.spin_until(lambda: self.diagnostics.get(part, {}).get(key) == wanted), \
            (part, key, wanted, self.diagnostics.get(part))

    def started(self) -> str:
        reply = self.trigger(self.grasp)
        assert reply.success, reply.message
        return reply.message


def test_retunes_on_the_graph_are_in_force_and_read_back(ros_env, ros_node, tmp_path):
    """The issue's sequence on the graph: voltage_max 20 V idle, then a grasp (33.1 V
    before); back to 100 V and the force limits lowered, the next grasp (8.0 mN held at
    max_force 5 mN before); voltage_max lowered while holding; then 100 asynchronous
    grasp calls (87 never answered before)."""
    from piezo_force_control.bringup.setup import GripperSetup
    setup = GripperSetup.default(overrides={'controller': {
        **COMMANDED, 'diagnostics_rate': 20.0}}, bag=str(tmp_path / 'bag'))
    with graph_in_background(setup, ros_env, tmp_path / 'logs') as (procs, out):
        g = _Gripper(ros_node)
        # idle: a voltage limit, in force for the next grasp, said everywhere
        g.ok('voltage_max', 20.0)
        g.diag('force loop', 'voltage_max_V', '20.0')
        message = g.started()
        assert 'grasp 1 started' in message and 'voltage -100 to 20 V' in message, message
        reached = g.result(1, 'reached')
        # the 8 mN squeeze needs ~33 V: lowered to what 20 V reach, with the reason
        assert reached['setpoint_requested_n'] == 8e-3, reached
        assert reached['setpoint_n'] < 8e-3
        assert 'voltage_max 20 V' in reached['setpoint_note'], reached
        g.diag('grasp', 'setpoint_note', reached['setpoint_note'])
        assert g.trigger(g.release).success
        assert g.result(1, 'released')['outcome'] == 'released'
        # back to 100 V; the force limits lowered, the grasp's first (both ways checked)
        g.ok('voltage_max', 100.0)
        refused = g.set_force('max_force', 5e-3)
        assert not refused.successful and 'must be >= grasp.max_force' in refused.reason
        g.ok('grasp.force_setpoint', 4e-3)
        g.ok('grasp.max_force', 5e-3)
        g.ok('max_force', 5e-3)
        refused = g.set_force('grasp.max_force', 6e-3)
        assert not refused.successful and "controller's max_force" in refused.reason
        g.diag('force loop', 'max_force_N', '0.005')
        message = g.started()
        assert 'max_force 0.005 N; controller max_force 0.005 N, voltage -100 to 100 V' \
            in message, message
        reached = g.result(2, 'reached')
        assert reached['outcome'] == 'reached' and reached['setpoint_n'] == 4e-3, reached
        assert reached['setpoint_note'] == '' and reached['peak_force_n'] <= 5e-3
        # holding 4 mN (~16 V): a lower voltage limit takes over at once
        g.ok('voltage_max', 10.0)
        g.diag('force loop', 'voltage_max_V', '10.0')
        assert g.trigger(g.release).success
        assert g.result(2, 'released')['outcome'] == 'released'
        assert g.spin_until(lambda: g.phases[-1:] == ['done'])
        # 100 asynchronous grasp calls: each answered, one grasp started
        from std_srvs.srv import Trigger
        futures = [g.grasp.call_async(Trigger.Request()) for _ in range(100)]
        assert g.spin_until(lambda: all(f.done() for f in futures), 60.0), \
            sum(f.done() for f in futures)
        replies = [f.result() for f in futures]
        started = [r for r in replies if r.success]
        assert len(started) == 1 and 'grasp 3 started' in started[0].message
        assert all('under way' in r.message or r.message.startswith('busy:')
                   for r in replies if not r.success), {r.message for r in replies}
        g.result(3, 'reached')
    result = out['result']
    assert result.ok, result.error
    commands = [tuple(c) for r in g.results for c in r['commands']]
    grasps = [k for k, name, _ in commands if name == 'grasp']
    releases = [k for k, name, _ in commands if name == 'release']
    series = _bag_series(setup.bag)
    volts, force = series['voltage'], series['force']
    assert min(len(volts), len(force)) > releases[1]
    assert max(volts[grasps[0]:releases[0]]) <= 20.0              # 20 V through grasp 1
    assert max(volts[grasps[0]:releases[0]]) > 15.0               # and it drove up to it
    assert max(force[grasps[1]:releases[1]]) <= 5e-3              # max_force 5 mN
    assert max(volts[releases[1]:]) <= 10.0                       # 10 V from the hold on
    assert max(volts[grasps[1]:releases[1]]) > 10.0               # it held above before


def test_retunes_while_inactive_are_in_force_and_survive_a_redesign(ros_env):
    """A managed controller, inactive: a voltage limit is in force at once (the safe
    voltage and every held sample within it), a re-design keeps it, the grasp's limit
    follows the controller's; active again, the same limits."""
    import rclpy
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes.controller import ControllerNode
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = ControllerNode(context=context, parameter_overrides=[
        Parameter('managed', value=True), Parameter('grasp.enabled', value=True),
        Parameter('grasp.commanded', value=True), Parameter('start_subscribers', value=0)])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert not node.loop.active
        ctrl = node.controller
        (ok,) = node.set_parameters([Parameter('voltage_max', value=20.0)])
        assert ok.successful and ctrl.voltage_max == 20.0 and ctrl.hold(90.0) == 20.0
        (ok,) = node.set_parameters([Parameter('safe_voltage', value=25.0)])
        assert not ok.successful and 'safe_voltage' in ok.reason
        (ok,) = node.set_parameters([Parameter('max_force', value=1e-3)])
        assert not ok.successful and 'grasp.max_force' in ok.reason
        assert node.get_parameter('max_force').value == 0.02 and ctrl.max_force == 0.02
        (ok,) = node.set_parameters([Parameter('design', value='paper')])
        assert ok.successful and ctrl.swap_pending and node.design.kind == 'paper'
        ctrl.step(0.0, 1e-3)                        # the next sample (no plant here)
        assert ctrl.swaps == 1 and ctrl.voltage_max == 20.0
        assert ctrl.matrices[3] == node.design.D
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        level, message, values = node.loop_status()
        assert values['voltage_max_V'] == 20.0 and values['max_force_N'] == 0.02
        assert node.design_status()[2]['retunes_accepted'] == 2
        assert node.design_status()[2]['retunes_refused'] == 2
    finally:
        node.destroy_node()
        context.try_shutdown()


@pytest.mark.parametrize('scheme', ['loop-thread', 'one-executor'])
def test_a_limit_is_answered_and_in_force_while_a_redesign_runs(ros_env, ros_node, tmp_path,
                                                                 monkeypatch, scheme):
    """Holding a grasp at ~33 V, a re-design (``design: paper``) is requested and held
    running (the controller's design gate, a test hook: the design returns once a file
    exists); ``voltage_max`` 10 V sent meanwhile is answered (accepted) while the design
    still runs, and every recorded voltage from then on is within it (the bag, read by
    mcap); the re-design answers only once its design is done, and its swap keeps the
    10 V. Both with the fast path in its own thread and on the node's
    one executor."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.nodes.controller import DESIGN_GATE_ENV, SCHEME_ENV
    gate = tmp_path / 'design-gate'
    monkeypatch.setenv(DESIGN_GATE_ENV, str(gate))
    monkeypatch.setenv(SCHEME_ENV, scheme)
    # held at the new 10 V rail below the set-point's ~33 V: the rail supervision off
    setup = GripperSetup.default(overrides={'controller': {
        **COMMANDED, 'diagnostics_rate': 20.0, 'supervisor.rail_time': 0.0}},
        bag=str(tmp_path / 'bag'))
    samples_seen: list[tuple[str, int]] = []     # (voltage_max_V, samples) per message

    def request(name, value):
        if isinstance(value, str):
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        return g.params.call_async(SetParameters.Request(
            parameters=[ParameterMsg(name=name, value=pv)]))

    try:
        with graph_in_background(setup, ros_env, tmp_path / 'logs') as (procs, out):
            g = _Gripper(ros_node)

            def record(msg):
                for status in msg.status:
                    if status.name.endswith(': force loop'):
                        values = {kv.key: kv.value for kv in status.values}
                        samples_seen.append((values['voltage_max_V'],
                                             int(values['samples'])))
            ros_node.create_subscription(DiagnosticArray, '/diagnostics', record, 50)
            assert g.params.wait_for_service(timeout_sec=WAIT)
            g.started()
            reached = g.result(1, 'reached')
            assert reached['setpoint_n'] == 8e-3, reached          # ~33 V held
            # the re-design, held running by the gate
            redesign = request('design', 'paper')
            g.diag('design', 'retuning', 'design')
            before = len(samples_seen)
            assert g.spin_until(lambda: len(samples_seen) > before)
            held_until = samples_seen[-1][1]          # a sample before voltage_max changes
            sent = time.monotonic()
            limit = request('voltage_max', 10.0)
            assert g.spin_until(limit.done), 'voltage_max not answered during the design'
            print(f'voltage_max answered in {time.monotonic() - sent:.3f} s, design running')
            assert limit.result().results[0].successful, limit.result().results[0].reason
            assert not redesign.done(), 'the re-design answered before its design ended'
            assert g.diagnostics['design']['retuning'] == 'design'
            # two diagnostics messages in force after the answer: the second's sample count
            # is after the limit's commit
            answered = len(samples_seen)
            assert g.spin_until(lambda: sum(v == '10.0' for v, _ in samples_seen[answered:])
                                >= 2)
            in_force_from = [s for v, s in samples_seen[answered:] if v == '10.0'][1]
            gate.touch()                                  # the design ends
            assert g.spin_until(redesign.done)
            assert redesign.result().results[0].successful, redesign.result().results[0]
            g.diag('design', 'design', 'paper')
            assert g.value('voltage_max') == 10.0
            g.diag('force loop', 'voltage_max_V', '10.0')
            assert int(g.diagnostics['force loop']['swaps']) >= 1
            after_swap = len(samples_seen)
            assert g.spin_until(lambda: len(samples_seen) > after_swap + 1)
            end = samples_seen[-1][1]
    finally:
        gate.touch()
    result = out['result']
    assert result.ok, result.error
    commands = [tuple(c) for r in g.results for c in r['commands']]
    grasp_k = next(k for k, name, _ in commands if name == 'grasp')
    volts = _bag_series(setup.bag)['voltage']
    assert len(volts) > end
    assert max(volts[grasp_k:held_until]) > 20.0          # it held above the new limit
    assert max(volts[in_force_from:end]) <= 10.0          # in force, through the swap

