"""Parameter declaration and the refusal adapter of nodes._params, through the ``echo`` node
and rclpy's parameter services (as ``ros2 param set`` uses them)."""
from __future__ import annotations

import pytest

from piezo_force_control.errors import InputError
from piezo_force_control.params import ParamSpec, one_of, positive

READY = r'echo ready'


@pytest.mark.ros
def test_bad_change_is_refused_with_reason_and_old_value_kept(launcher, ros_node, tmp_path):
    from rcl_interfaces.msg import ParameterType
    from std_msgs.msg import Float64

    from piezo_force_control.nodes._params import RemoteParameters
    from piezo_force_control.nodes._running import spin_until, wait_for_matched

    params = tmp_path / 'echo.yaml'
    params.write_text('echo:\n  ros__parameters:\n    gain: 3\n')   # YAML int for a float
    echo = launcher.start('echo', params_file=params)
    assert echo.wait_for_output(READY, 30), echo.output()
    assert 'gain 3.0' in echo.output()
    remote = RemoteParameters(ros_node, ros_node.executor, '/echo', timeout=15.0)

    described = remote.describe(['gain'])['gain']
    assert described.type == ParameterType.PARAMETER_DOUBLE
    assert described.description == 'factor applied to every echoed value [1]'

    # checked by the ParamSpec (coerce): must be > 0
    (refused,) = remote.set({'gain': -1.0})
    assert not refused.successful
    assert refused.reason == 'echo: gain: must be > 0, got -1.0'
    assert remote.get(['gain']) == {'gain': 3.0}
    # checked by the node's apply function
    (refused,) = remote.set({'gain': 2e6})
    assert not refused.successful
    assert refused.reason == 'echo: gain: must be <= 1e6, got 2000000.0'
    # wrong type
    (refused,) = remote.set({'gain': 'big'})
    assert not refused.successful and 'type' in refused.reason
    # a batch with one bad value changes nothing
    batch = remote.set_atomically({'gain': 5.0, 'crash_on_nan': 'yes'})
    assert not batch.successful
    assert remote.get(['gain', 'crash_on_nan']) == {'gain': 3.0, 'crash_on_nan': False}

    # a good change (an int, as `ros2 param set /echo gain 4` sends it) is applied
    (accepted,) = remote.set({'gain': 4})
    assert accepted.successful, accepted.reason
    assert remote.get(['gain']) == {'gain': 4.0}
    replies = []
    pub = ros_node.create_publisher(Float64, 'ping', 10)
    ros_node.create_subscription(Float64, 'pong', lambda m: replies.append(m.data), 10)
    assert wait_for_matched(ros_node, pub, 1, 15)
    for _ in range(20):           # re-sent until echo's publisher has matched us too
        pub.publish(Float64(data=0.5))
        if spin_until(ros_node.executor, lambda: replies, 0.5):
            break
    assert replies and set(replies) == {2.0}

    launcher.check()                        # the refusals did not take the node down
    result = launcher.stop_process(echo)
    assert result.returncode == 0, result.describe()
    assert 'refused parameter change: echo: gain: must be > 0, got -1.0' in echo.output()


@pytest.mark.ros
@pytest.mark.parametrize('content, message', [
    ('gain: -2.0', 'echo: error: gain: must be > 0, got -2.0'),
    ('gian: 2.0', 'echo: error: gian: unknown parameter'),
    ('gain: fast', "echo: error: gain: expected float, got 'fast'"),
    ('crash_on_nan: 1', 'echo: error: crash_on_nan: expected bool, got 1'),
])
def test_bad_start_value_exits_2_with_one_line(launcher, tmp_path, content, message):
    params = tmp_path / 'echo.yaml'
    params.write_text(f'echo:\n  ros__parameters:\n    {content}\n')
    echo = launcher.start('echo', params_file=params)
    assert launcher.wait_for_exit(echo, 30) == 2, echo.output()
    errors = [line for line in echo.stderr_tail() if 'error' in line]
    assert errors == [message], echo.output()
    assert 'Traceback' not in echo.output()


@pytest.mark.ros
def test_a_key_given_twice_in_a_nodes_params_file_exits_2_naming_file_and_line(launcher,
                                                                             tmp_path):
    """rcl itself takes the last of two values silently (the echo node ran with gain 3.0):
    the node reads its params files as the package does and refuses."""
    params = tmp_path / 'echo.yaml'
    params.write_text('echo:\n  ros__parameters:\n    gain: 2.0\n    gain: 3.0\n')
    echo = launcher.start('echo', params_file=params)
    assert launcher.wait_for_exit(echo, 30) == 2, echo.output()
    errors = [line for line in echo.stderr_tail() if 'error' in line]
    assert errors == [f"echo: error: {params}: line 4: key 'gain' given twice"], echo.output()
    assert 'Traceback' not in echo.output()


def _node(context, name='t'):
    import rclpy
    return rclpy.create_node(name, context=context)


@pytest.mark.ros
def test_declare_params_in_process(ros_env):
    """declare_params / add_param_validator on a node in this process (no services)."""
    import rclpy
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes._params import add_param_validator, declare_params

    specs = [ParamSpec('object.stiffness', 4000.0, 'N/m', 'contact stiffness', (positive,)),
             ParamSpec('object.preset', 'flexible', '', 'preset',
                       (one_of('none', 'flexible', 'rigid'),)),
             ParamSpec('steps', 10, '', 'count', (positive,)),
             ParamSpec('enabled', True, '', 'switch'),
             ParamSpec('weights', [1.0, 2.0], '1', 'weights'),
             ParamSpec('inputs', ['voltage'], '', 'awaited topics')]
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    try:
        node = rclpy.create_node(
            'plant', context=context,
            parameter_overrides=[Parameter('object.stiffness', value=5000),
                                 Parameter('weights', value=[3, 4]),
                                 Parameter('inputs', value=['voltage', 'finger'])])
        values = declare_params(node, specs)
        assert values == {'object.stiffness': 5000.0, 'object.preset': 'flexible',
                          'steps': 10, 'enabled': True, 'weights': [3.0, 4.0],
                          'inputs': ['voltage', 'finger']}
        assert isinstance(values['object.stiffness'], float)
        descriptor = node.describe_parameter('object.stiffness')
        assert descriptor.description == 'contact stiffness [N/m]'
        assert descriptor.type == Parameter.Type.DOUBLE.value
        assert node.describe_parameter('inputs').type == Parameter.Type.STRING_ARRAY.value
        assert node.describe_parameter('weights').type == Parameter.Type.DOUBLE_ARRAY.value

        applied = []

        def apply(changes):
            if changes.get('object.preset') == 'rigid' and 'object.stiffness' in changes:
                raise InputError('plant: object.stiffness: not with preset rigid')
            applied.append(dict(changes))

        add_param_validator(node, specs, apply)
        ok = node.set_parameters_atomically([Parameter('object.preset', value='rigid')])
        assert ok.successful and applied == [{'object.preset': 'rigid'}]
        bad = node.set_parameters_atomically([Parameter('object.preset', value='rigid'),
                                              Parameter('object.stiffness', value=1.0)])
        assert not bad.successful
        assert bad.reason == 'plant: object.stiffness: not with preset rigid'
        assert node.get_parameter('object.stiffness').value == 5000.0
        bad = node.set_parameters([Parameter('object.preset', value='jelly')])[0]
        assert bad.reason == ("plant: object.preset: must be one of none, flexible, rigid, "
                              "got 'jelly'")
        assert node.get_parameter('object.preset').value == 'rigid'
        widened = node.set_parameters([Parameter('object.stiffness', value=7000)])[0]
        assert widened.successful
        assert node.get_parameter('object.stiffness').value == 7000.0
        assert applied[-1] == {'object.stiffness': 7000.0}
        node.destroy_node()

        typo = rclpy.create_node('plant2', context=context,
                                 parameter_overrides=[Parameter('object.stifness', value=1.0)])
        with pytest.raises(InputError, match=r'^plant2: object.stifness: unknown parameter$'):
            declare_params(typo, specs)
        typo.destroy_node()
    finally:
        context.try_shutdown()


def test_parameter_server_serves_while_a_preparation_runs(ros_env):
    """ParameterServer: a set request whose preparation blocks (a worker thread) does not
    hold up another set request or a get; it is served once the preparation is done, in
    the node's one set_parameters_atomically; the wrapped set services are rclpy's
    (a ParameterService that made none fails loudly)."""
    import threading

    import rclpy
    from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes._params import ParameterServer, _wrap_set_services
    from piezo_force_control.nodes._running import make_executor, spin_until

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = Node('served', context=context, start_parameter_services=False)
    node.declare_parameter('slow', 0.0)
    node.declare_parameter('fast', 0.0)
    go, started = threading.Event(), threading.Event()

    def preparation(params):
        if any(p.name == 'slow' for p in params):
            return lambda: (started.set(), go.wait(60))
        return None
    server = ParameterServer(node, preparation)
    server.start()
    client = Node('client', context=context)
    executor = make_executor('single', context=context)
    executor.add_node(client)
    try:
        setter = client.create_client(SetParameters, '/served/set_parameters')
        atomic = client.create_client(SetParametersAtomically,
                                      '/served/set_parameters_atomically')
        getter = client.create_client(GetParameters, '/served/get_parameters')
        for c in (setter, atomic, getter):
            assert c.wait_for_service(timeout_sec=30), c.srv_name
        slow = atomic.call_async(SetParametersAtomically.Request(
            parameters=[Parameter('slow', value=1.0).to_parameter_msg()]))
        assert started.wait(30)
        fast = setter.call_async(SetParameters.Request(
            parameters=[Parameter('fast', value=2.0).to_parameter_msg()]))
        assert spin_until(executor, fast.done, 30)
        assert fast.result().results[0].successful and node.get_parameter('fast').value == 2.0
        got = getter.call_async(GetParameters.Request(names=['slow']))
        assert spin_until(executor, got.done, 30)
        assert got.result().values[0].double_value == 0.0 and not slow.done()
        go.set()
        assert spin_until(executor, slow.done, 30)
        assert slow.result().result.successful and node.get_parameter('slow').value == 1.0
    finally:
        go.set()
        executor.remove_node(client)
        executor.shutdown()
        client.destroy_node()
        server.stop()
        node.destroy_node()
        context.try_shutdown()
    with pytest.raises(RuntimeError, match='set_parameters'):
        _wrap_set_services([], None, None, SetParameters, SetParametersAtomically)
