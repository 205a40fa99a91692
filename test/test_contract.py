"""The topic contract (:mod:`piezo_force_control.contract`) is the one source of the
topic names, and what it says is what runs.

- the package source spells a contract topic name (relative or absolute) as a string
  literal only in ``contract.py``;
- every contract type is a real ROS message type;
- the cantilever, finger and controller nodes, built in this process under a namespace,
  publish and subscribe the contract's names with the contract's types;
- :func:`~piezo_force_control.contract.absolute` with and without a namespace.
"""
from __future__ import annotations

import ast
import importlib
import os

import pytest

from piezo_force_control import contract

PACKAGE = 'piezo_force_control'
ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), PACKAGE)
NAMESPACE = '/gripper1'



def _topic_literals(path: str):
    """(line, value) of every string constant in the file that is a contract topic name,
    relative or absolute (f-string pieces included)."""
    names = {topic.name for topic in contract.TOPICS}
    names |= {contract.absolute(topic) for topic in contract.TOPICS}
    with open(path, encoding='utf-8') as stream:
        tree = ast.parse(stream.read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value in names:
            yield node.lineno, node.value


def test_topic_names_are_spelled_only_in_the_contract():
    found = []
    for folder, _, files in os.walk(ROOT):
        for name in sorted(files):
            if not name.endswith('.py'):
                continue
            path = os.path.join(folder, name)
            rel = os.path.relpath(path, ROOT).replace(os.sep, '/')
            if rel == 'contract.py':
                continue
            found += [f'{PACKAGE}/{rel}:{line}: {value!r}'
                      for line, value in sorted(_topic_literals(path))]
    assert not found, ('topic names spelled outside contract.py (use its constants):\n'
                       + '\n'.join(found))


def test_the_scan_sees_a_literal():
    """The scan itself: contract.py spells every name (else the test above proves nothing)."""
    seen = {value for _, value in _topic_literals(os.path.join(ROOT, 'contract.py'))}
    assert seen == {topic.name for topic in contract.TOPICS}


def test_topic_sets_are_made_of_contract_topics():
    names = [topic.name for topic in contract.TOPICS]
    assert len(set(names)) == len(names)
    assert set(contract.DATA_TOPICS) <= set(contract.TOPICS)
    assert set(contract.RECORDED_TOPICS) <= set(contract.TOPICS)
    for topic in contract.TOPICS:
        assert str(topic) == topic.name and topic.meaning


def _message_class(type_name: str):
    package, kind, name = type_name.split('/')
    assert kind == 'msg', type_name
    return getattr(importlib.import_module(f'{package}.msg'), name)


def _type_name(msg_class) -> str:
    """``package/msg/Name`` of a generated rclpy message class."""
    return f'{msg_class.__module__.split(".")[0]}/msg/{msg_class.__name__}'


def test_contract_types_are_ros_message_types():
    pytest.importorskip('rclpy')
    pytest.importorskip('std_msgs.msg')
    for topic in contract.TOPICS:
        msg_class = _message_class(topic.type)
        assert _type_name(msg_class) == topic.type
        msg_class()                                    # a message can be built


def test_absolute():
    assert contract.absolute(contract.VOLTAGE) == '/cantilever/voltage'
    assert contract.absolute(contract.FORCE, NAMESPACE) == '/gripper1/cantilever/force'
    assert contract.absolute(contract.FORCE, 'gripper1/') == '/gripper1/cantilever/force'
    assert contract.absolute(contract.FORCE, '/') == '/cantilever/force'
    assert contract.absolute('grasp/phase', '/a/b') == '/a/b/grasp/phase'
    # /clock and /diagnostics are absolute: a namespace does not move them
    assert contract.absolute(contract.CLOCK, NAMESPACE) == '/clock'
    assert contract.absolute(contract.DIAGNOSTICS) == '/diagnostics'


# --- the nodes on the contract -----------------------------------------------------------
#: rclpy's own topics of every node
_ROS_OWN = {'/rosout', '/parameter_events'}


def _wiring(*nodes) -> tuple[dict[str, str], dict[str, str]]:
    """({topic: type} published, {topic: type} subscribed) by ``nodes``, rclpy's own
    topics left out."""
    published = {pub.topic_name: _type_name(pub.msg_type)
                 for node in nodes for pub in node.publishers}
    subscribed = {sub.topic_name: _type_name(sub.msg_type)
                  for node in nodes for sub in node.subscriptions}
    # subscriptions of their own (the cantilever's voltage, attributed to its publisher)
    subscribed.update({w.topic_name: _type_name(w.msg_type) for node in nodes
                       for w in node.waitables if hasattr(w, 'topic_name')})
    return ({t: m for t, m in published.items() if t not in _ROS_OWN},
            {t: m for t, m in subscribed.items() if t not in _ROS_OWN})


def _expected(*topics) -> dict[str, str]:
    return {contract.absolute(topic, NAMESPACE): topic.type for topic in topics}


@pytest.fixture
def ros_context(ros_env):
    rclpy = pytest.importorskip('rclpy')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.mark.ros
def test_cantilever_node_is_wired_by_the_contract(ros_context):
    from piezo_force_control.nodes.cantilever import CantileverNode
    node = CantileverNode(context=ros_context, namespace=NAMESPACE)
    try:
        published, subscribed = _wiring(node)
    finally:
        node.destroy_node()
    assert published == _expected(contract.FORCE, contract.DEFLECTION, contract.CLOCK,
                                  contract.DIAGNOSTICS)
    assert subscribed == _expected(contract.VOLTAGE, contract.FINGER_POSITION,
                                   contract.TIP_LOAD)


@pytest.mark.ros
def test_paired_cantilever_simulates_the_fingers_tip_by_the_contract(ros_context):
    """In the gripper (paired_finger) the cantilever publishes the finger's tip and is
    driven by the finger's psi_f, not by its position."""
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes.cantilever import CantileverNode
    node = CantileverNode(context=ros_context, namespace=NAMESPACE, parameter_overrides=[
        Parameter('paired_finger.enabled', value=True)])
    try:
        published, subscribed = _wiring(node)
    finally:
        node.destroy_node()
    assert published == _expected(contract.FORCE, contract.DEFLECTION, contract.CLOCK,
                                  contract.FINGER_POSITION, contract.DIAGNOSTICS)
    assert subscribed == _expected(contract.VOLTAGE, contract.FINGER_ACTUATION,
                                   contract.TIP_LOAD)


@pytest.mark.ros
def test_finger_node_is_wired_by_the_contract(ros_context):
    from piezo_force_control.nodes.finger import FingerNode
    node = FingerNode(context=ros_context, namespace=NAMESPACE)
    try:
        published, subscribed = _wiring(node)
    finally:
        node.destroy_node()
    assert published == _expected(contract.FINGER_ACTUATION, contract.DIAGNOSTICS)
    assert subscribed == _expected(contract.FORCE, contract.FINGER_POSITION,
                                   contract.FINGER_REFERENCE, contract.FORCE_REFERENCE)


@pytest.mark.ros
def test_controller_node_is_wired_by_the_contract(ros_context):
    """The controller running the grasp sequence: its loop's topics, and what it has
    advertised before a cantilever is there (the voltage comes once the force is matched,
    the /clock subscription only while no force sample comes)."""
    from rclpy.parameter import Parameter

    from piezo_force_control.nodes.controller import ControllerNode
    node = ControllerNode(context=ros_context, namespace=NAMESPACE, parameter_overrides=[
        Parameter('grasp.enabled', value=True), Parameter('start_subscribers', value=0)])
    try:
        topics = dict(node.loop.topics)
        published, subscribed = _wiring(node, node.loop)
    finally:
        node.destroy_node()
    assert topics == {key: contract.absolute(topic, NAMESPACE) for key, topic in (
        ('force', contract.FORCE), ('reference', contract.FORCE_REFERENCE),
        ('voltage', contract.VOLTAGE), ('clock', contract.CLOCK),
        ('finger_reference', contract.FINGER_REFERENCE), ('phase', contract.GRASP_PHASE),
        ('result', contract.GRASP_RESULT), ('deflection', contract.DEFLECTION),
        ('finger_position', contract.FINGER_POSITION))}
    assert published == _expected(contract.FORCE_REFERENCE, contract.FINGER_REFERENCE,
                                  contract.GRASP_PHASE, contract.GRASP_RESULT,
                                  contract.DIAGNOSTICS)
    # (the deflection and the finger's position only while matching to the object; /clock
    # once a check period passed without a force sample: a slow start gets there)
    if subscribed.get(contract.CLOCK.name) == contract.CLOCK.type:
        del subscribed[contract.CLOCK.name]
    assert subscribed == _expected(contract.FORCE)
