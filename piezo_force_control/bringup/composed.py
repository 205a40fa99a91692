"""The gripper graph's ROS side for ``piezo-force bringup``: a graph probe and the composed
mode (every node of the gripper in one process, one EventsExecutor).

- :class:`GraphProbe`: a small rclpy node of the bringup process itself, in the graph's
  domain, made before any node starts: counts publishers and subscribers per topic
  (bounded waits), follows the grasp sequence's ``grasp/phase`` (std_msgs/String: the
  phase, ``aborted: <reason>``) and keeps each node's latest ``/diagnostics`` status
  (:class:`DiagnosticsWatcher`; the last one is the node's final status, published and
  acknowledged at its shutdown); configures and activates managed nodes
  (:meth:`GraphProbe.change_state`, lifecycle_msgs ChangeState).
- :func:`main` (``python -m piezo_force_control.bringup.composed SPEC.json``): the same
  node classes as the separate executables (cantilever, finger, controller, recorder),
  each with its own ROS arguments (params files, ``-p``, namespace, remaps), spun by
  :func:`~piezo_force_control.nodes._running.run_nodes`; ends when the cantilever's
  ``duration`` is reached, the grasp sequence finishes, or on SIGINT/SIGTERM.
"""
from __future__ import annotations

import json
import sys
import time
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from .. import contract
from ..errors import InputError
from ..nodes._running import close_executor, make_executor, request_shutdown, run_nodes
from ..nodes._wire import PHASE_QOS

__all__ = ['GraphProbe', 'PhaseWatcher', 'DiagnosticsWatcher', 'main', 'NODE_CLASSES']


def _node_class(kind: str):
    if kind == 'cantilever':
        from ..nodes.cantilever import CantileverNode
        return CantileverNode
    if kind == 'finger':
        from ..nodes.finger import FingerNode
        return FingerNode
    if kind == 'controller':
        from ..nodes.controller import ControllerNode
        return ControllerNode
    if kind == 'recorder':
        from ..nodes.recorder import RecorderNode
        return RecorderNode
    raise InputError(f'unknown node kind {kind!r}')


NODE_CLASSES = ('cantilever', 'finger', 'controller', 'recorder')


def _subscription(node: Node, msg_type, topic: str, qos, callback: Callable,
                  sender: Callable[[bytes], bool] | None, refused: Callable[[], None]):
    """``callback(msg)`` for the messages on ``topic``; with ``sender``
    (``sender(gid) -> bool``) only for those of the publishers it accepts (each message
    attributed to its publisher's GID, ``refused()`` called for the others), where GIDs
    can be read here."""
    from ..nodes._attributed import AttributedSubscription, attribution_available
    if sender is None or attribution_available():
        return node.create_subscription(msg_type, topic, callback, qos)
    from rclpy.serialization import deserialize_message

    def attributed(data: bytes, gid: bytes, sent_ns: int) -> None:
        if sender(gid):
            callback(deserialize_message(data, msg_type))
        else:
            refused()
    return AttributedSubscription(node, msg_type, topic, qos, attributed)


class PhaseWatcher:
    """Follows ``grasp/phase`` on ``node`` (latest phase, reason, all phases seen); with
    ``sender``, of the publishers it accepts only (:func:`_subscription`)."""

    def __init__(self, node: Node, topic: str, on_finished: Callable[[str], None] | None = None,
                 sender: Callable[[bytes], bool] | None = None):
        self.phase = ''
        self.reason = ''
        self.history: list[str] = []
        self.on_finished = on_finished
        self.ignored = 0                 # messages of publishers ``sender`` refused
        self.sub = _subscription(node, String, topic, PHASE_QOS, self._on_phase, sender,
                                 self._refused)

    def _refused(self) -> None:
        self.ignored += 1

    def _on_phase(self, msg: String) -> None:
        text = msg.data
        phase, _, reason = text.partition(':')
        self.phase = phase.strip()
        self.reason = reason.strip()
        self.history.append(text)
        if self.finished and self.on_finished is not None:
            self.on_finished(text)

    @property
    def finished(self) -> bool:
        return self.phase in ('done', 'aborted')


class DiagnosticsWatcher:
    """Keeps the latest ``/diagnostics`` status of every node, as text key/values.

    ``statuses[hardware_id][status name]`` is ``{key: value}`` (the node's fully
    qualified name, e.g. ``/g1/cantilever``, and e.g. ``cantilever: plant``). Reliable,
    keep last :data:`DEPTH` (no key: one history for all nodes), so that the final
    statuses of every node stay queued while the bringup stops the others and does not
    spin. With ``sender`` (``sender(gid) -> bool``), only the statuses of the publishers
    it accepts are kept (each message attributed to its publisher's GID): another
    gripper's nodes of the same names publish statuses of the same hardware ids.
    """

    #: messages kept unread: every node's 1 Hz status during a stop of several s, and more
    DEPTH = 1000

    def __init__(self, node: Node, topic: str = contract.DIAGNOSTICS.name,
                 sender: Callable[[bytes], bool] | None = None):
        self.statuses: dict[str, dict[str, dict[str, str]]] = {}
        self.received = 0
        self.ignored = 0                 # messages of publishers ``sender`` refused
        qos = QoSProfile(depth=self.DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
        self.sub = _subscription(node, DiagnosticArray, topic, qos, self._on_array, sender,
                                 self._refused)

    def _refused(self) -> None:
        self.ignored += 1

    def _on_array(self, msg: DiagnosticArray) -> None:
        self.received += 1
        for status in msg.status:
            self.statuses.setdefault(status.hardware_id, {})[status.name] = {
                kv.key: kv.value for kv in status.values}

    def latest(self, hardware_id: str, name: str) -> dict[str, str] | None:
        """The latest values of status ``name`` of node ``hardware_id``, or None."""
        return self.statuses.get(hardware_id, {}).get(name)


class GraphProbe:
    """An rclpy node in domain ``domain_id`` to watch the gripper graph (bounded waits).

    Parameters
    ----------
    domain_id : int
    namespace : str
        The gripper's namespace ('' or '/ns'); topics given relative resolve in it.
    own_pids : callable, optional
        ``own_pids() -> PIDs`` of the gripper's processes: the statuses and phases of
        others (another gripper on the same names) are not taken
        (:class:`DiagnosticsWatcher`, :class:`PhaseWatcher`).
    """

    def __init__(self, domain_id: int, namespace: str = '',
                 own_pids: Callable[[], list[int]] | None = None):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.namespace = namespace.rstrip('/')
        self.node = rclpy.create_node('_bringup_probe', context=self.context,
                                      enable_rosout=False, start_parameter_services=False)
        try:
            self.executor = make_executor('events', context=self.context)
        except (OSError, ValueError):      # EventsExecutor's faulthandler needs a real
            self.executor = make_executor('single', context=self.context)   # stderr fd
        self.executor.add_node(self.node)
        sender = None
        if own_pids is not None:
            from ..fastdds import gid_of_process

            def sender(gid: bytes) -> bool:
                return any(gid_of_process(pid)(gid) for pid in own_pids())
        self.phase = PhaseWatcher(self.node, self.topic(contract.GRASP_PHASE.name),
                                  sender=sender)
        self.diagnostics = DiagnosticsWatcher(self.node, sender=sender)
        self._lifecycle_clients: dict[str, object] = {}

    def topic(self, name: str) -> str:
        """``name`` resolved in the gripper's namespace (an absolute name stays)."""
        return contract.absolute(name, self.namespace)

    def counts(self, topic: str) -> tuple[int, int]:
        """(publishers, subscribers) of ``topic`` in the graph now."""
        name = self.topic(topic)
        return self.node.count_publishers(name), self.node.count_subscribers(name)

    def wait_for(self, wanted: dict[str, tuple[int, int]], timeout: float,
                 alive: Callable[[], bool] | None = None) -> tuple[bool, dict]:
        """Wait until every ``topic: (publishers, subscribers)`` count is reached (at
        least); ``alive()`` false ends the wait early. Returns (ok, counts seen)."""
        deadline = time.monotonic() + timeout
        while True:
            seen = {topic: self.counts(topic) for topic in wanted}
            if all(seen[t][0] >= p and seen[t][1] >= s for t, (p, s) in wanted.items()):
                return True, seen
            if time.monotonic() >= deadline or (alive is not None and not alive()):
                return False, seen
            self.spin(0.05)

    def change_state(self, node: str, transition: str,
                     timeout: float = 10.0) -> tuple[bool, str]:
        """Ask the lifecycle node ``node`` (name relative to the namespace) for
        ``transition`` (``configure``, ``activate``, ``deactivate``, ``cleanup``,
        ``shutdown``) through its ``change_state`` service, waiting at most ``timeout`` s
        for the service and as long for the answer. Returns (success, why not)."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        ids = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
        name = self.topic(f'{node}/change_state')
        client = self._lifecycle_clients.get(name)
        if client is None:
            client = self._lifecycle_clients[name] = self.node.create_client(ChangeState,
                                                                             name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() >= deadline:
                return False, f'{name}: service not available within {timeout:g} s'
            self.spin(0.05)
        request = ChangeState.Request()
        request.transition.id = ids[transition]
        if transition == 'shutdown':          # the id depends on the state: by label
            request.transition.label = 'shutdown'
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() >= deadline:
                return False, f'{name}: no answer within {timeout:g} s'
            self.spin(0.02)
        if future.result().success:
            return True, ''
        return False, f'{name}: {transition} refused (the node logs why)'

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def drain(self, timeout: float = 1.0, until: Callable[[], bool] | None = None) -> None:
        """Take what is queued (the final statuses and phase): spin until two rounds
        bring nothing new and ``until()`` (if given: e.g. every awaited final status is
        in) holds, at most ``timeout`` s."""
        deadline = time.monotonic() + timeout
        quiet = 0
        while (quiet < 2 or (until is not None and not until())) and \
                time.monotonic() < deadline:
            before = self.diagnostics.received, len(self.phase.history)
            self.spin(0.02)
            quiet = quiet + 1 if (self.diagnostics.received,
                                  len(self.phase.history)) == before else 0

    def close(self) -> None:
        """Destroy the probe's node (its attributed subscriptions first: rclpy's
        ``destroy_node`` leaves waitables, whose subscription would keep the node, and its
        participant's shared-memory mappings, alive) and its context."""
        from ..nodes._attributed import AttributedSubscription
        try:
            try:
                self.executor.remove_node(self.node)
            except Exception:  # noqa: BLE001 - not added, or the executor is gone
                pass
            close_executor(self.executor, [])       # the executor shut down first
            for watcher in (self.phase, self.diagnostics):
                if isinstance(watcher.sub, AttributedSubscription):
                    watcher.sub.destroy()
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()


class _StopOnPhase(Node):
    """Composed mode: ends the run when the grasp sequence reports done/aborted."""

    def __init__(self, topic: str, **kwargs):
        super().__init__('_bringup_watch', enable_rosout=False,
                         start_parameter_services=False, **kwargs)
        self.watcher = PhaseWatcher(self, topic, self._finished)

    def _finished(self, text: str) -> None:
        self.get_logger().info(f'grasp finished: {text}')
        request_shutdown(self, 0, f'grasp {text}')


def main(args=None) -> int:
    """``python -m piezo_force_control.bringup.composed SPEC.json``: the composed mode.

    SPEC: ``{"nodes": [{"kind": "cantilever", "args": ["--ros-args", ...]}, ...],
    "phase_topic": "/ns/grasp/phase" or null}``.
    """
    argv = list(sys.argv[1:] if args is None else args)
    if len(argv) != 1:
        print('usage: python -m piezo_force_control.bringup.composed SPEC.json',
              file=sys.stderr)
        return 2
    with open(argv[0], encoding='utf-8') as stream:
        spec = json.load(stream)
    import os
    factories = []
    made: dict[str, Node] = {}
    for entry in spec['nodes']:
        kind = entry['kind']
        cls = _node_class(kind)
        cli = list(entry.get('args', []))

        def factory(cls=cls, cli=cli, kind=kind):
            made[kind] = cls(cli_args=cli)
            return made[kind]
        factories.append(factory)
        if kind == 'controller':
            from ..nodes.controller import SCHEME_ENV
            if os.environ.get(SCHEME_ENV, '').strip() == 'one-executor':
                # the controller's fast path on this process's one executor (no thread)
                factories.append(lambda: made['controller'].loop)
    if spec.get('phase_topic'):
        topic = spec['phase_topic']
        factories.append(lambda: _StopOnPhase(topic))
    return run_nodes(factories, [])


if __name__ == '__main__':
    raise SystemExit(main())
