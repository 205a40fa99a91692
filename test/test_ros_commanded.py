"""The gripper as a component of a larger graph (issue 12): commanded grasps through the
controller's services and parameters, refusals with reasons, the bag and the in-process
twin replayed with the logged (sample, command) pairs; the managed nodes' lifecycle."""
import contextlib
import json
import os
import signal
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.ros

# short windows for short tests; the finger's opening kept at the defaults (2 mm/s, 10 ms
# at rest): opened at 5 mm/s and re-grasped 2 ms after, the finger still rings when it
# touches and a grasp overshot by 0.62 % (a CI run; the in-process sweep: up to 0.47 %).
# The step window is 0.1 s: the static error is judged at its end, and at 50 ms the creep
# still moved it across the 0.1 % spec with the sample a commanded grasp starts at
# (0.1008 % once in CI)
COMMANDED = {'grasp.enabled': True, 'grasp.commanded': True, 'grasp.settle_time': 0.01,
             'grasp.regulate_time': 0.1, 'grasp.analysis.frequencies': [0.0],
             'grasp.release_time': 0.005, 'grasp.open_settle': 0.01,
             'grasp.open_speed': 2e-3, 'grasp.approach_speed': 5e-4}
WAIT = 30.0


def assert_within_specs(reached: dict) -> None:
    """A 'reached' grasp result within the controller specs: 5 % settling <= 10 ms,
    overshoot <= 0.5 %, static error <= 0.1 %."""
    assert reached['outcome'] == 'reached', reached
    assert reached['response_time_s'] <= 10e-3, reached
    assert reached['overshoot'] <= 5e-3, reached
    assert abs(reached['static_error']) <= 1e-3, reached


@contextlib.contextmanager
def graph_in_background(setup, ros_env, log_dir, progress=None):
    """``run_graph(setup)`` in a thread of the test; yields ``(procs, out)`` once the graph
    runs (``procs``: its processes; ``out['result']``: the GraphResult after the block).
    At the end the cantilever is stopped (SIGINT: the run ends with it) and the thread
    joined."""
    from piezo_force_control.bringup.graph import run_graph
    procs, out = {}, {}
    started = threading.Event()

    def fault(launcher, processes):          # called once the graph runs
        procs.update(processes)
        started.set()
    runner = threading.Thread(target=lambda: out.setdefault('result', run_graph(
        setup, domain_id=int(ros_env['ROS_DOMAIN_ID']), log_dir=str(log_dir),
        fault=fault, progress=progress)), daemon=True)
    runner.start()
    try:
        assert started.wait(90), 'the graph did not start'
        yield procs, out
    finally:
        if 'cantilever' in procs:
            os.kill(procs['cantilever'].pid, signal.SIGINT)
        runner.join(120)


class _Client:
    """The test's view of the gripper: its public services, parameters and topics."""

    def __init__(self, node, ns=''):
        from rcl_interfaces.srv import SetParameters
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from piezo_force_control import contract
        from piezo_force_control.nodes._wire import PHASE_QOS
        self.node = node
        self.grasp = node.create_client(Trigger, '/controller/grasp')
        self.release = node.create_client(Trigger, '/controller/release')
        self.params = node.create_client(SetParameters, '/controller/set_parameters')
        self.results, self.phases = [], []
        node.create_subscription(String, contract.GRASP_RESULT.name,
                                 lambda m: self.results.append(json.loads(m.data)), PHASE_QOS)
        node.create_subscription(String, contract.GRASP_PHASE.name,
                                 lambda m: self.phases.append(m.data), PHASE_QOS)

    def spin_until(self, predicate, timeout=WAIT):
        from piezo_force_control.nodes._running import spin_rounds
        return spin_rounds(self.node.executor, predicate, timeout)

    def call(self, client, request):
        assert client.wait_for_service(timeout_sec=WAIT), client.srv_name
        future = client.call_async(request)
        assert self.spin_until(future.done), client.srv_name
        return future.result()

    def trigger(self, client):
        from std_srvs.srv import Trigger
        return self.call(client, Trigger.Request())

    def set_force(self, name, value):
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        reply = self.call(self.params, SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))]))
        return reply.results[0]

    def result(self, grasp, outcome):
        def find():
            return next((r for r in self.results if r['grasp'] == grasp
                         and r['outcome'] in (outcome, 'aborted')), None)
        assert self.spin_until(lambda: find() is not None), (grasp, outcome, self.results)
        return find()


def test_three_commanded_grasps_on_one_graph(ros_env, ros_node, tmp_path):
    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.setup import GripperSetup
    setup = GripperSetup.default(object_preset='flexible', gap=4e-6,
                                 overrides={'controller': COMMANDED},
                                 bag=str(tmp_path / 'bag'))
    with graph_in_background(setup, ros_env, tmp_path / 'logs') as (procs, out):
        gripper = _Client(ros_node)
        # out of order and unsafe, refused with the reason; the loop runs on
        reply = gripper.trigger(gripper.release)
        assert not reply.success and 'nothing held' in reply.message, reply.message
        refused = gripper.set_force('grasp.force_setpoint', 0.02)
        assert not refused.successful and 'max_force' in refused.reason, refused.reason
        refused = gripper.set_force('grasp.max_force', 0.05)
        assert not refused.successful and "controller's max_force" in refused.reason
        for i, force in enumerate((4e-3, 6e-3, 8e-3), start=1):
            assert gripper.set_force('grasp.force_setpoint', force).successful
            reply = gripper.trigger(gripper.grasp)
            assert reply.success and f'grasp {i} started' in reply.message, reply.message
            again = gripper.trigger(gripper.grasp)
            assert not again.success and 'under way' in again.message, again.message
            reached = gripper.result(i, 'reached')
            assert_within_specs(reached)
            assert reached['setpoint_n'] == pytest.approx(force)
            reply = gripper.trigger(gripper.release)
            assert reply.success, reply.message
            released = gripper.result(i, 'released')
            assert released['outcome'] == 'released', released
        assert gripper.spin_until(lambda: gripper.phases[-1:] == ['done'])
        for phase in ('idle', 'approach', 'settle', 'regulate', 'hold', 'release', 'open',
                      'done'):
            assert phase in gripper.phases
    result = out['result']
    assert result.ok, result.error
    commands = [tuple(c) for r in gripper.results for c in r['commands']]
    assert [c[1] for c in commands].count('grasp') == 3
    # the bag: every sample; the in-process twin given the same commands at the same
    # samples reproduces it
    rec = read_bag(setup.bag, strict=True)
    force = rec['cantilever/force'].values
    n = force.size
    from piezo_force_control.bringup.setup import run_in_process
    twin, seq = run_in_process(setup, steps=n, commands=commands)
    assert np.max(np.abs(force - twin.force)) <= 1e-9 * np.max(np.abs(twin.force))
    assert [r['outcome'] for r in seq.results] == ['reached', 'released'] * 3
    for r, force_n in zip(seq.results[::2], (4e-3, 6e-3, 8e-3)):
        k = r['step_sample']
        window = force[k + 400:k + 500]          # the end of the step window
        assert abs(np.mean(window) / force_n - 1) <= 1e-3


@pytest.mark.parametrize('module, cls', [('cantilever', 'CantileverNode'),
                                         ('finger', 'FingerNode'),
                                         ('controller', 'ControllerNode')])
def test_managed_node_lifecycle(ros_env, module, cls):
    """unconfigured -> (activate refused) -> configure -> activate -> deactivate ->
    cleanup -> shutdown; the node acts only while active (the controller: the loop's
    safe-voltage answer while inactive, grasps refused)."""
    import importlib

    import rclpy
    from lifecycle_msgs.msg import State
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    over = [Parameter('managed', value=True)]
    if module == 'controller':
        over += [Parameter('grasp.enabled', value=True),
                 Parameter('grasp.commanded', value=True)]
    node = getattr(importlib.import_module(f'piezo_force_control.nodes.{module}'), cls)(
        context=context, parameter_overrides=over)
    try:
        def state():
            return node._state_machine.current_state[1]
        assert state() == 'unconfigured' and not node.lifecycle_active
        with pytest.raises(Exception):           # activate before configure: refused
            node.trigger_activate()
        assert state() == 'unconfigured' and not node.lifecycle_active
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert state() == 'inactive' and not node.lifecycle_active
        if module == 'controller':
            assert not node.loop.active
            ok, why = node.loop.submit('grasp')
            assert not ok and 'inactive' in why
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert state() == 'active' and node.lifecycle_active
        if module == 'controller':
            assert node.loop.active
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert state() == 'inactive' and not node.lifecycle_active
        if module == 'controller':
            assert not node.loop.active
            assert node.controller.hold() == node.controller.safe_voltage
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert state() == 'unconfigured'
        assert node.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_FINALIZED
    finally:
        node.destroy_node()
        context.try_shutdown()
