"""The controller node's parts in this process, without the graph: the fast path's
sensor policy, /clock answers, references and hand-over, fed with serialized messages;
and the node's parameter handling (limits without a re-design, re-design in the worker,
refusals, the loop thread and the worker ended with the node)."""
from __future__ import annotations

import math
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
T_NS = 100_000


@pytest.fixture
def context(ros_env):
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture(scope='module')
def design():
    from piezo_force_control.control.designer import design_in_process
    from piezo_force_control.params import load_params_file
    return design_in_process(load_params_file(CONTROLLER, 'controller'))


def _force_cdr(k: int, force: float) -> bytes:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    msg = WrenchStamped()
    msg.header.frame_id = 'force_cantilever_tip'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * T_NS, 1_000_000_000)
    msg.wrench.force.x = force
    return serialize_message(msg)


def _clock_cdr(k: int) -> bytes:
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(k * T_NS, 1_000_000_000)
    return serialize_message(msg)


def _float_cdr(value: float) -> bytes:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64
    return serialize_message(Float64(data=value))


def _loop(context, controller, **kwargs):
    from piezo_force_control.nodes.controller_loop import ControlLoop
    options = dict(mode='lockstep', sensor_timeout=5e-4, reference=8e-3, enabled=True,
                   start_subscribers=0)
    options.update(kwargs)
    loop = ControlLoop(name='_test_loop', namespace='/', context=context,
                       topics={'force': '/cantilever/force', 'reference': '/force/reference',
                               'voltage': '/cantilever/voltage', 'clock': '/clock'},
                       controller=controller, notify=lambda: None, **options)
    sent: list[tuple[int, float]] = []
    original = loop._publish

    def record(voltage):
        sent.append((loop.samples, voltage))
        original(voltage)
    loop._publish = record
    return loop, sent


@pytest.mark.ros
def test_fast_path_sensor_policy_and_clock_answers(context, design):
    """NaN < timeout: last voltage held; >= timeout: safe; silent: answered on /clock;
    each sample answered once; resume bumpless; same numbers as the runtime alone."""
    ctrl = design.controller(safe_voltage=-1.5)
    loop, sent = _loop(context, ctrl)
    model = design.controller(safe_voltage=-1.5)
    force = lambda k: 2e-3 + 1e-4 * math.sin(k / 7.0)          # noqa: E731
    expect = []
    for k in range(40):
        loop._on_clock(_clock_cdr(k))
        if k in range(10, 20):
            loop._on_force_lockstep(_force_cdr(k, math.nan))
            expect.append(model.hold() if k >= 14 else model.step(math.nan, 8e-3))
        elif k in range(25, 32):                               # silent
            if k >= 29:                                        # 5 periods after k = 24
                expect.append(model.hold())                    # answered on /clock
        elif k == 32:                                          # back: /clock answered it
            expect.append(model.hold())
            loop._on_force_lockstep(_force_cdr(k, force(k)))
            model.step(force(k), 8e-3)
        else:
            loop._on_force_lockstep(_force_cdr(k, force(k)))
            expect.append(model.step(force(k), 8e-3))
    voltages = [v for _, v in sent]
    assert voltages == expect                                  # bit for bit
    assert voltages[14] == -1.5 and voltages[13] == voltages[9]   # safe at 5 periods
    assert len(sent) == 40 - 4                                 # 25..28: nobody answered
    assert (loop.nan_samples, loop.sensor_timeouts, loop.resumes) == (10, 2, 2)
    assert (loop.clock_answers, loop.unanswered, loop.samples) == (4, 1, 33)
    assert loop.sensor_state == 'ok' and loop.sample_period_ns == T_NS
    loop.destroy_node()


@pytest.mark.ros
def test_fast_path_references_swap_and_hand_over(context, design):
    ctrl = design.controller()
    loop, sent = _loop(context, ctrl, reference=1e-3)
    model = design.controller()
    loop._on_reference(_float_cdr(3e-3))
    loop._on_reference(_float_cdr(math.nan))                   # rejected, 3 mN kept
    loop._on_force_lockstep(_force_cdr(0, 1e-3))
    assert sent[-1][1] == model.step(1e-3, 3e-3)
    loop._on_reference(_float_cdr(0.5))                        # above max_force: clamped
    loop._on_force_lockstep(_force_cdr(1, 1e-3))
    assert sent[-1][1] == model.step(1e-3, 0.5) and ctrl.reference == 0.02
    assert loop.clamped_samples == 1 and loop.references_rejected == 1
    loop.reference_table = ([0.0, 3e-4], [4e-3, 6e-3])        # a reference_file
    loop._on_reference(_float_cdr(1e-3))                       # ignored while it is set
    for k in (2, 3):
        loop._on_force_lockstep(_force_cdr(k, 1e-3))
        assert sent[-1][1] == model.step(1e-3, 6e-3 if k >= 3 else 4e-3)
    assert loop.references_rejected == 2
    # a swap (another thread may request it) runs at the next sample, which is reported
    ctrl.swap(design.controller())
    model.swap(design.controller())
    loop._on_force_lockstep(_force_cdr(4, 1e-3))
    assert sent[-1][1] == model.step(1e-3, 6e-3) and loop.last_swap_sample == 4
    # hand-over: disabled, nothing published; back bumplessly from the observed voltage
    loop.set_enabled(False)
    assert loop.voltage_sub is not None
    loop._on_force_lockstep(_force_cdr(5, 1e-3))
    loop._on_voltage_observed(_float_cdr(42.0))
    assert len(sent) == 5 and loop.observed_voltage == 42.0
    loop.set_enabled(True)
    assert loop.voltage_sub is None
    loop._on_force_lockstep(_force_cdr(6, 1.5e-3))
    assert sent[-1][1] == pytest.approx(42.0, abs=1e-9)        # resumed from 42 V
    loop.destroy_node()


@pytest.mark.ros
def test_node_parameters_limits_redesign_and_refusals(context):
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes.controller import ControllerNode
    node = ControllerNode(context=context, parameter_overrides=[
        Parameter('reference', value=4e-3), Parameter('start_subscribers', value=0)])
    try:
        assert node.loop.running and node.loop.reference == 4e-3
        worker_pid = node.worker.pid
        ctrl = node.controller
        # limits: no re-design and no swap, in force at once
        (ok,) = node.set_parameters([Parameter('max_force', value=5e-3)])
        assert ok.successful and not ctrl.swap_pending and ctrl.max_force == 5e-3
        assert node.last_retune.startswith('accepted (max_force): limits')
        # refused: fixed, invalid, cross-field; every refusal counted, nothing changed
        results = node.set_parameters([Parameter('clock_mode', value='wall'),
                                       Parameter('antiwindup.bandwidth', value=-1.0),
                                       Parameter('model.alpha_e', value=6e-7)])
        assert [r.successful for r in results] == [False, False, False]
        assert 'clock_mode: cannot change while running' in results[0].reason
        assert results[1].reason == 'controller: antiwindup.bandwidth: must be > 0, got -1.0'
        assert results[2].reason.startswith('controller: model.alpha_e: must be < '
                                            'model.alpha_o')
        assert node.retunes_refused == 3 and node.get_parameter('model.alpha_e').value == 64e-9
        # a wrong type (ros2 param set max_force abc): rclpy refuses it against the declared
        # type before the node's check runs; the node's pre-set callback counts it, once
        # per request, and an integer for a float is no wrong type (widened)
        (typed,) = node.set_parameters([Parameter('max_force', value='abc')])
        assert not typed.successful and typed.reason.startswith('Wrong parameter type')
        assert node.retunes_refused == 4 and node.get_parameter('max_force').value == 5e-3
        assert node.last_retune == ('refused: controller: max_force: wrong type string, '
                                    'expected double')
        typed = node.set_parameters_atomically([Parameter('reduction.order', value=2.5),
                                                Parameter('loop_rate', value='fast')])
        assert not typed.successful and node.retunes_refused == 5
        assert node.last_retune == ('refused: controller: reduction.order: wrong type '
                                    'double, expected integer (and 1 more)')
        (whole,) = node.set_parameters([Parameter('max_force', value=0)])
        assert not whole.successful and whole.reason.startswith('controller: max_force:')
        assert node.retunes_refused == 6
        # a batch (a params file): re-designed in the worker, applied together
        batch = node.set_parameters_atomically([Parameter('design', value='paper'),
                                                Parameter('sensor_timeout', value=1e-3)])
        assert batch.successful, batch.reason
        assert node.design.kind == 'paper' and node.loop.sensor_timeout_ns == 1_000_000
        assert node.last_retune.startswith('accepted (design): re-designed')
        assert node.design.params['max_force'] == 5e-3            # earlier change kept
        level, message, values = node.design_status()
        assert message.startswith('paper:') and values['retunes_accepted'] == 2
        level, message, values = node.loop_status()
        from diagnostic_msgs.msg import DiagnosticStatus
        assert values['sensor_status'] == 'waiting' and level == DiagnosticStatus.WARN
    finally:
        node.destroy_node()
    assert not node.loop.running
    from piezo_force_control.bringup.launch import pid_alive
    assert not pid_alive(worker_pid)
