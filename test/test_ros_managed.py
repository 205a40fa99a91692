"""The gripper's managed nodes on a running graph (issue 12): ``bringup --managed``
configures and activates them through lifecycle_msgs services; activate before configure
is refused with the reason while the loop runs on; the controller deactivated mid-hold
holds the safe voltage and the force does not rise (read back from the bag with the
package's reader and with rosbags); re-activated, a new grasp works."""
from pathlib import Path

import numpy as np
import pytest

from test_ros_commanded import (COMMANDED, _Client, assert_within_specs,
                                graph_in_background)

pytestmark = pytest.mark.ros


def _change_state(gripper: _Client, node: str, transition: int) -> bool:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    clients = gripper.__dict__.setdefault('lifecycle', {})
    if node not in clients:
        clients[node] = gripper.node.create_client(ChangeState, f'/{node}/change_state')
    reply = gripper.call(clients[node], ChangeState.Request(
        transition=Transition(id=transition)))
    return reply.success


def _state(gripper: _Client, node: str) -> str:
    from lifecycle_msgs.srv import GetState
    client = gripper.node.create_client(GetState, f'/{node}/get_state')
    return gripper.call(client, GetState.Request()).current_state.label


def _rosbags_series(bag: str, topic: str, field) -> np.ndarray:
    """``field(message)`` of every message on ``topic``, read with rosbags (independent)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return np.array([field(reader.deserialize(raw, c.msgtype))
                         for c, _, raw in reader.messages(connections=connections)])


def test_managed_graph_controller_deactivated_mid_hold(ros_env, ros_node, tmp_path):
    from lifecycle_msgs.msg import Transition

    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.setup import GripperSetup
    setup = GripperSetup.default(object_preset='flexible', gap=4e-6, managed=True,
                                 overrides={'controller': COMMANDED},
                                 bag=str(tmp_path / 'bag'))
    log_dir = tmp_path / 'logs'
    said = []
    # (the graph runs once bringup configured and activated the nodes)
    with graph_in_background(setup, ros_env, log_dir, progress=said.append) as (procs, out):
        assert any('configured and activated controller, finger, cantilever' in s
                   for s in said), said
        gripper = _Client(ros_node)
        assert [_state(gripper, n) for n in ('controller', 'finger', 'cantilever')] == \
            ['active'] * 3
        assert gripper.set_force('grasp.force_setpoint', 6e-3).successful
        assert gripper.trigger(gripper.grasp).success
        reached = gripper.result(1, 'reached')
        assert reached['outcome'] == 'reached', reached
        # mid-hold: the controller deactivated; the grasp aborts, the loop runs on
        assert _change_state(gripper, 'controller', Transition.TRANSITION_DEACTIVATE)
        aborted = gripper.result(1, 'aborted')
        assert 'deactivated' in aborted['reason'], aborted
        reply = gripper.trigger(gripper.grasp)
        assert not reply.success and 'inactive' in reply.message, reply.message
        # back to unconfigured: activate before configure is refused, the node lives
        assert _change_state(gripper, 'controller', Transition.TRANSITION_CLEANUP)
        assert not _change_state(gripper, 'controller', Transition.TRANSITION_ACTIVATE)
        assert _state(gripper, 'controller') == 'unconfigured'
        assert all(p.poll() is None for p in procs.values())
        gripper.spin_until(lambda: False, 1.0)     # 1 s wall inactive: the loop runs on
        n_inactive = len(gripper.phases)
        assert _change_state(gripper, 'controller', Transition.TRANSITION_CONFIGURE)
        assert _change_state(gripper, 'controller', Transition.TRANSITION_ACTIVATE)
        # re-activated: a new grasp reaches its set-point within the specs
        assert gripper.set_force('grasp.force_setpoint', 8e-3).successful
        reply = gripper.trigger(gripper.grasp)
        assert reply.success and 'grasp 2 started' in reply.message, reply.message
        reached = gripper.result(2, 'reached')
        assert_within_specs(reached)
        assert gripper.trigger(gripper.release).success
        assert gripper.result(2, 'released')['outcome'] == 'released'
        assert len(gripper.phases) > n_inactive
    result = out['result']
    assert result.ok, result.error
    log = (log_dir / 'controller.stderr.log').read_text() + \
        (log_dir / 'controller.stdout.log').read_text()
    assert "activate refused in state 'unconfigured'" in log, log[-2000:]
    # the bag: from the deactivation to the new grasp, the safe voltage on every sample
    # and the force never above the force at the deactivation
    rec = read_bag(setup.bag, strict=True)
    force = rec['cantilever/force'].values
    voltage = rec['cantilever/voltage'].values
    k_off = aborted['sample']
    k_on = reached['commands'][0][0]          # the first command once re-activated
    # the plant stepped on meanwhile (how far depends on the machine: 336 samples seen on
    # a loaded one, 1 000+ on a quiet one)
    assert k_on - k_off > 100, (k_off, k_on)
    safe = float(setup.params('controller').get('safe_voltage', 0.0))
    assert np.all(voltage[k_off + 1:k_on] == safe), np.unique(voltage[k_off + 1:k_on])
    assert np.max(force[k_off:k_on]) <= force[k_off] + 1e-6, (force[k_off],
                                                              np.max(force[k_off:k_on]))
    assert force[k_on - 1] < 0.5 * force[k_off]               # it relaxed
    # the same from the independent reader
    theirs_force = _rosbags_series(setup.bag, '/cantilever/force', lambda m: m.wrench.force.x)
    theirs_voltage = _rosbags_series(setup.bag, '/cantilever/voltage', lambda m: m.data)
    assert np.array_equal(theirs_force, force)
    assert np.array_equal(theirs_voltage, voltage)
