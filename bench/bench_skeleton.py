"""The message-pattern ceiling of the gripper graph's lockstep: the graph's exchange with
no physics and no controller.

Bare rclpy roles exchange exactly the messages that the real graph exchanges per
simulated step, with callbacks that do nothing but the exchange (count, parse the 8 bytes
they need, patch a serialized template, publish). Their rate is the ceiling that the
message contract alone allows on this machine; the real graph's rate
(:mod:`bench.bench_graph`) divided by it is what the node code costs on top, and this
rate divided by the two-process Float64 ping-pong (:func:`bench.bench_ros.two_process`)
is what the contract's pattern (8 publishes, 7 deliveries a step, two waits) costs against
one round trip.

Per step k (as the nodes do: ``piezo_force_control/nodes/``; topic names from
:mod:`piezo_force_control.contract`, QoS as the nodes create them):

- ``cantilever``: once it holds the voltage and the finger actuation answering sample
  k-1 (k = 0: once everything is matched), publishes sample k: ``/clock``
  (rosgraph_msgs/Clock), ``cantilever/deflection`` (Float64), ``finger/position``
  (Float64), ``cantilever/force`` (geometry_msgs/WrenchStamped, stamp k * 100 µs), in
  the order of ``CantileverNode._publish_sample`` (``order='node'``; ``order='force
  first'``: force, deflection, /clock, finger/position);
- ``controller``: on each force sample, ``cantilever/voltage``, ``force/reference``,
  ``finger/position_reference`` (Float64);
- ``finger``: answers sample k with one ``finger/actuation`` (Float64) once it holds the
  force and the finger position of sample k and both references of sample k-1;
- ``listener`` (optional, the recorder's role): subscribes all 8 topics, counts.

Everything as the real nodes use it: ``rclpy.experimental.EventsExecutor``, ``raw=True``
subscriptions, pre-serialized CDR bytes patched by
:class:`~piezo_force_control.nodes._wire.CdrTemplate`, the QoS of the nodes
(subscriptions :data:`~piezo_force_control.nodes._wire.DATA_QOS`, every output's writer
:data:`~piezo_force_control.nodes._wire.OUTPUT_QOS`, the listener the recorder's depth
10000), and the Fast DDS profile that bringup gives its nodes
(:func:`~piezo_force_control.fastdds.write_fastdds_profile`).

Variants, each in its own ROS domain, each role a process started by the launcher (the
bench process plays no role): ``processes`` (cantilever, controller, finger), with the
listener as a fourth process, and ``composed`` (the roles as nodes of one process on one
EventsExecutor), with the listener as a fourth node. After every publisher and
subscription is matched, a warm-up of :data:`WARMUP` steps, then ``steps`` timed steps;
the cantilever times them (the wall time from publishing sample k to sample k+1). Each
process measures its own CPU time (utime + stime of all its threads,
``CLOCK_PROCESS_CPUTIME_ID``) over the timed steps (the others from the force sample
that starts the timed part to the one that ends it).

Run ``python bench/bench_skeleton.py [--quick]`` (prints the JSON), or
``piezo-force bench --only skeleton``. A role alone:
``python -m bench.bench_skeleton ROLE --steps N [--listener] [--go FILE]`` (from the
repository root, in a ROS domain of its own).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import struct
import sys
import tempfile
import time

try:
    import bench  # noqa: F401
except ImportError:                                    # run as a script from bench/
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: timed steps (``quick``: :data:`QUICK_STEPS`)
STEPS = 5000
QUICK_STEPS = 1500
#: steps before the timed part
WARMUP = 300
#: sim time of one step, ns (10 kHz)
PERIOD_NS = 100_000
ROLES = ('cantilever', 'controller', 'finger', 'listener')
#: the cantilever's publishing orders of a sample
ORDERS = {'node': ('clock', 'deflection', 'finger_position', 'force'),
          'force first': ('force', 'deflection', 'clock', 'finger_position')}
READY_TAG = 'SKELETON_READY'
RESULT_TAG = 'SKELETON_RESULT'
#: wall s: all matched (start-up of a process and discovery: 3-10 s here)
MATCH_TIMEOUT = 60.0
#: wall s without a step after which the cantilever gives up (a lost message)
STALL_TIMEOUT = 5.0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_STAMP = struct.Struct('<iI')           # header.stamp / Clock: sec, nanosec (CDR_LE)
_DOUBLE = struct.Struct('<d')


def _cpu_now() -> float:
    """CPU s of this process, all threads (utime + stime)."""
    return time.clock_gettime(time.CLOCK_PROCESS_CPUTIME_ID)


def _stamp_of(data: bytes) -> int:
    """``header.stamp`` (ns) of a serialized WrenchStamped / Clock (little-endian CDR)."""
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def _value_of(data: bytes) -> float:
    """The value of a serialized Float64 (little-endian CDR)."""
    return _DOUBLE.unpack_from(data, 4)[0]


# --- QoS and templates (as the nodes make them) --------------------------------------

def _qos() -> dict:
    """The QoS profiles of the real nodes: their subscriptions (``data``), the writers of
    every lockstep output (``output``), the recorder's subscriptions (``listener``)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from piezo_force_control.nodes._wire import DATA_QOS, OUTPUT_QOS
    listener = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST)
    return {'data': DATA_QOS, 'output': OUTPUT_QOS, 'listener': listener}


def _set(path: str):
    """A setter of the dotted field ``path`` (for CdrTemplate)."""
    *parents, last = path.split('.')

    def setter(msg, value) -> None:
        for name in parents:
            msg = getattr(msg, name)
        setattr(msg, last, value)
    return setter


def _packers() -> dict:
    """``name -> pack(*values) -> bytes`` for the force, a Float64 and the clock."""
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from piezo_force_control.nodes._wire import CdrTemplate
    force = WrenchStamped()
    force.header.frame_id = 'force_cantilever_tip'
    return {
        'force': CdrTemplate(force, {'sec': ('i', _set('header.stamp.sec')),
                                     'nanosec': ('I', _set('header.stamp.nanosec')),
                                     'fx': ('d', _set('wrench.force.x'))}
                             ).packer('sec', 'nanosec', 'fx'),
        'float64': CdrTemplate(Float64(), {'data': ('d', _set('data'))}).packer('data'),
        'clock': CdrTemplate(Clock(), {'sec': ('i', _set('clock.sec')),
                                       'nanosec': ('I', _set('clock.nanosec'))}
                             ).packer('sec', 'nanosec'),
    }


# --- the roles -------------------------------------------------------------------------

class _Role:
    """A role on a node: its publishers and subscriptions with the peer counts they must
    reach before the first step (``entities``), its CPU over the timed part."""

    name = ''

    def __init__(self, node, warmup: int, steps: int, listener: bool):
        self.node = node
        self.warmup = warmup
        self.steps = steps
        self.last = warmup + steps      # index of the last sample (samples 0..last)
        self.listeners = 1 if listener else 0
        self.entities: list[tuple[object, int]] = []
        self.cpu0 = self.cpu1 = None
        self.t0 = self.t1 = None
        self.reported = False

    def _mark(self, k: int) -> None:
        """Sample ``k`` is here (or goes out): the timed part starts or ends."""
        if k == self.warmup:
            self.cpu0, self.t0 = _cpu_now(), time.perf_counter_ns()
        elif k == self.last:
            self.cpu1, self.t1 = _cpu_now(), time.perf_counter_ns()

    def complete(self) -> bool:
        return self.cpu1 is not None

    def result(self) -> dict:
        out = {'role': self.name, 'complete': self.complete(), 'pid': os.getpid()}
        if self.cpu0 is not None and self.cpu1 is not None:
            out['cpu_s'] = self.cpu1 - self.cpu0
            out['window_s'] = (self.t1 - self.t0) / 1e9
        return out

    def matched(self, timeout: float) -> list[str]:
        """Wait (bounded) until every entity has its peers; the ones that did not."""
        from piezo_force_control.nodes._running import wait_for_matched
        deadline = time.monotonic() + timeout
        missing = []
        for entity, count in self.entities:
            if not wait_for_matched(self.node, entity, count,
                                    max(0.0, deadline - time.monotonic())):
                missing.append(f'{self.name}: {entity.topic_name} '
                               f'{type(entity).__name__.lower()} has '
                               f'{_peers(entity)}/{count} peers')
        return missing


def _peers(entity) -> int:
    from rclpy.publisher import Publisher
    return (entity.get_subscription_count() if isinstance(entity, Publisher)
            else entity.get_publisher_count())


class Cantilever(_Role):
    """Publishes sample k once both answers of sample k-1 are in; times the steps."""

    name = 'cantilever'

    def __init__(self, node, warmup, steps, listener, order: str = 'node'):
        super().__init__(node, warmup, steps, listener)
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64

        from piezo_force_control import contract
        qos = _qos()
        packers = _packers()
        pubs = {
            'force': node.create_publisher(WrenchStamped, contract.FORCE.name, qos['output']),
            'deflection': node.create_publisher(Float64, contract.DEFLECTION.name,
                                                qos['output']),
            'clock': node.create_publisher(Clock, contract.CLOCK.name, qos['output']),
            'finger_position': node.create_publisher(Float64, contract.FINGER_POSITION.name,
                                                     qos['output']),
        }
        self.voltage_sub = node.create_subscription(Float64, contract.VOLTAGE.name,
                                                    self._on_voltage, qos['data'], raw=True)
        self.actuation_sub = node.create_subscription(
            Float64, contract.FINGER_ACTUATION.name, self._on_actuation, qos['data'],
            raw=True)
        n = self.listeners
        self.entities = [(pubs['force'], 2 + n), (pubs['deflection'], n),
                         (pubs['clock'], n), (pubs['finger_position'], 1 + n),
                         (self.voltage_sub, 1), (self.actuation_sub, 1)]
        pack_force, pack_float, pack_clock = (packers['force'], packers['float64'],
                                              packers['clock'])
        publish = {name: pub.publish for name, pub in pubs.items()}
        force, deflection, clock, finger = (publish['force'], publish['deflection'],
                                            publish['clock'], publish['finger_position'])
        calls = {'force': lambda sec, ns, k: force(pack_force(sec, ns, 1e-3)),
                 'deflection': lambda sec, ns, k: deflection(pack_float(1e-6)),
                 'clock': lambda sec, ns, k: clock(pack_clock(sec, ns)),
                 'finger_position': lambda sec, ns, k: finger(pack_float(2e-6))}
        self._sends = tuple(calls[name] for name in ORDERS[order])
        self.order = order
        self.published = 0              # samples out
        self.voltages = 0               # answers in
        self.actuations = 0
        self.times: list[int] = []      # perf_counter_ns when each sample went out
        self.started = False
        self.voltage_sum = 0.0

    def start(self) -> None:
        self.started = True
        self._publish_sample()

    def _publish_sample(self) -> None:
        k = self.published
        self.times.append(time.perf_counter_ns())
        if k == self.warmup or k == self.last:
            self._mark(k)
        sec, nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
        for send in self._sends:
            send(sec, nanosec, k)
        self.published = k + 1

    def _on_voltage(self, data: bytes) -> None:
        self.voltage_sum += _value_of(data)
        self.voltages += 1
        if self.voltages == self.published and self.actuations == self.published:
            self._next()

    def _on_actuation(self, data: bytes) -> None:
        _value_of(data)
        self.actuations += 1
        if self.voltages == self.published and self.actuations == self.published:
            self._next()

    def _next(self) -> None:
        if self.published <= self.last:
            self._publish_sample()

    def stalled(self) -> bool:
        return (self.started and not self.complete() and
                time.perf_counter_ns() - self.times[-1] > STALL_TIMEOUT * 1e9)

    def result(self) -> dict:
        out = super().result()
        out.update(order=self.order, published=self.published, voltages=self.voltages,
                   actuations=self.actuations)
        if self.complete():
            from bench.bench_ros import _stats
            timed = self.times[self.warmup:self.last + 1]
            stats = _stats([b - a for a, b in zip(timed, timed[1:])],
                           (timed[-1] - timed[0]) / 1e9)
            out.update({k.replace('round_trips', 'steps'): v for k, v in stats.items()})
        return out


class Controller(_Role):
    """Answers each force sample with the voltage and the two references."""

    name = 'controller'

    def __init__(self, node, warmup, steps, listener):
        super().__init__(node, warmup, steps, listener)
        from geometry_msgs.msg import WrenchStamped
        from std_msgs.msg import Float64

        from piezo_force_control import contract
        qos = _qos()
        pack = _packers()['float64']
        voltage = node.create_publisher(Float64, contract.VOLTAGE.name, qos['output'])
        reference = node.create_publisher(Float64, contract.FORCE_REFERENCE.name,
                                          qos['output'])
        finger = node.create_publisher(Float64, contract.FINGER_REFERENCE.name,
                                       qos['output'])
        self.force_sub = node.create_subscription(WrenchStamped, contract.FORCE.name,
                                                  self._on_force, qos['data'], raw=True)
        n = self.listeners
        self.entities = [(self.force_sub, 1), (voltage, 1 + n), (reference, 1 + n),
                         (finger, 1 + n)]
        self.received = 0
        self.stamp_mismatch = 0
        self._pack = pack
        self._voltage, self._reference, self._finger = (voltage.publish, reference.publish,
                                                        finger.publish)

    def _on_force(self, data: bytes) -> None:
        k = self.received
        if k == self.warmup or k == self.last:
            self._mark(k)
        if _stamp_of(data) != k * PERIOD_NS:
            self.stamp_mismatch += 1
        pack = self._pack
        self._voltage(pack(30.0))
        self._reference(pack(8e-3))
        self._finger(pack(1e-6))
        self.received = k + 1

    def result(self) -> dict:
        out = super().result()
        out.update(received=self.received, stamp_mismatch=self.stamp_mismatch)
        return out


class Finger(_Role):
    """Answers sample k once it holds force and position of k and the references of
    k-1."""

    name = 'finger'

    def __init__(self, node, warmup, steps, listener):
        super().__init__(node, warmup, steps, listener)
        from geometry_msgs.msg import WrenchStamped
        from std_msgs.msg import Float64

        from piezo_force_control import contract
        qos = _qos()
        self._pack = _packers()['float64']
        actuation = node.create_publisher(Float64, contract.FINGER_ACTUATION.name,
                                          qos['output'])
        subs = [node.create_subscription(msg_type, topic.name, callback, qos['data'],
                                         raw=True)
                for msg_type, topic, callback in (
                    (WrenchStamped, contract.FORCE, self._on_force),
                    (Float64, contract.FINGER_POSITION, self._on_position),
                    (Float64, contract.FINGER_REFERENCE, self._on_position_reference),
                    (Float64, contract.FORCE_REFERENCE, self._on_force_reference))]
        self.entities = [(actuation, 1 + self.listeners)] + [(sub, 1) for sub in subs]
        self._publish = actuation.publish
        self.forces = self.positions = self.position_refs = self.force_refs = 0
        self.answered = 0
        self.stamp_mismatch = 0
        self.value = 0.0

    def _advance(self) -> None:
        k = self.answered
        while k < self.forces and k < self.positions and (
                k == 0 or (self.position_refs >= k and self.force_refs >= k)):
            self._publish(self._pack(self.value))
            k += 1
        self.answered = k

    def _on_force(self, data: bytes) -> None:
        k = self.forces
        if k == self.warmup or k == self.last:
            self._mark(k)
        if _stamp_of(data) != k * PERIOD_NS:
            self.stamp_mismatch += 1
        self.forces = k + 1
        self._advance()

    def _on_position(self, data: bytes) -> None:
        self.value = _value_of(data)
        self.positions += 1
        self._advance()

    def _on_position_reference(self, data: bytes) -> None:
        _value_of(data)
        self.position_refs += 1
        self._advance()

    def _on_force_reference(self, data: bytes) -> None:
        _value_of(data)
        self.force_refs += 1
        self._advance()

    def result(self) -> dict:
        out = super().result()
        out.update(answered=self.answered, stamp_mismatch=self.stamp_mismatch)
        return out


class Listener(_Role):
    """Subscribes the 8 topics of a step (raw, the recorder's QoS) and counts."""

    name = 'listener'

    def __init__(self, node, warmup, steps, listener=True):
        super().__init__(node, warmup, steps, True)
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64

        from piezo_force_control import contract
        qos = _qos()['listener']
        topics = [(WrenchStamped, contract.FORCE), (Float64, contract.DEFLECTION),
                  (Clock, contract.CLOCK), (Float64, contract.FINGER_POSITION),
                  (Float64, contract.VOLTAGE), (Float64, contract.FORCE_REFERENCE),
                  (Float64, contract.FINGER_REFERENCE), (Float64, contract.FINGER_ACTUATION)]
        self.topics = [topic.name for _, topic in topics]
        self.counts = [0] * len(topics)
        self.full = 0                   # topics with every sample in
        subs = [node.create_subscription(msg_type, topic.name,
                                         self._on_force if i == 0 else self._counter(i),
                                         qos, raw=True)
                for i, (msg_type, topic) in enumerate(topics)]
        self.entities = [(sub, 1) for sub in subs]

    def _counter(self, i: int):
        counts, total = self.counts, self.last + 1

        def count(data: bytes) -> None:
            counts[i] += 1
            if counts[i] == total:
                self.full += 1
        return count

    def _on_force(self, data: bytes) -> None:
        k = self.counts[0]
        if k == self.warmup or k == self.last:
            self._mark(k)
        self.counts[0] = k + 1
        if k == self.last:
            self.full += 1

    def complete(self) -> bool:
        return self.cpu1 is not None and self.full == len(self.counts)

    def result(self) -> dict:
        out = super().result()
        out['counts'] = dict(zip(self.topics, self.counts))
        out['lost'] = sum(max(0, self.last + 1 - c) for c in self.counts)
        return out


ROLE_CLASSES = {'cantilever': Cantilever, 'controller': Controller, 'finger': Finger,
                'listener': Listener}


# --- a child process: one role, or all of them (composed) -----------------------------

def _child(argv: list[str]) -> int:
    """``python -m bench.bench_skeleton ROLE ...``: run one role (or ``composed``: all
    roles as nodes of this process on one executor) until stopped; prints
    ``SKELETON_READY`` once matched and ``SKELETON_RESULT {json}`` per role when done."""
    parser = argparse.ArgumentParser(prog='bench.bench_skeleton')
    parser.add_argument('role', choices=ROLES + ('composed',))
    parser.add_argument('--steps', type=int, default=STEPS)
    parser.add_argument('--warmup', type=int, default=WARMUP)
    parser.add_argument('--listener', action='store_true',
                        help='a listener takes part (composed: as a fourth node)')
    parser.add_argument('--order', choices=sorted(ORDERS), default='node')
    parser.add_argument('--go', metavar='FILE',
                        help='cantilever: start once FILE exists (else once matched)')
    parser.add_argument('--timeout', type=float, default=600.0,
                        help='wall s after which the process gives up')
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from piezo_force_control.contract import PARENT_PID_ENV
    from piezo_force_control.nodes._running import close_executor, make_executor

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    parent = os.environ.get(PARENT_PID_ENV, '')
    parent = int(parent) if parent.isdigit() else None
    deadline = time.monotonic() + args.timeout

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor('events')
    names = ([r for r in ROLES if r != 'listener' or args.listener]
             if args.role == 'composed' else [args.role])
    nodes, roles = [], []
    code = 0
    try:
        for name in names:
            node = rclpy.create_node(f'skeleton_{name}')
            nodes.append(node)
            kwargs = {'order': args.order} if name == 'cantilever' else {}
            roles.append(ROLE_CLASSES[name](node, args.warmup, args.steps, args.listener,
                                            **kwargs))
            executor.add_node(node)
        never = Future()
        # matched: spinning meanwhile (a composed process answers its own discovery)
        missing = []
        match_deadline = time.monotonic() + MATCH_TIMEOUT
        while True:
            missing = [m for role in roles for m in role.matched(0.0)]
            if not missing or time.monotonic() >= match_deadline or stop:
                break
            executor.spin_until_future_complete(never, timeout_sec=0.05)
        if missing:
            print(f'{args.role}: not matched within {MATCH_TIMEOUT:g} s: '
                  + '; '.join(missing), file=sys.stderr, flush=True)
            return 1
        print(READY_TAG, flush=True)
        cantilever = next((r for r in roles if isinstance(r, Cantilever)), None)
        if cantilever is not None and args.go:
            while not os.path.exists(args.go):
                if stop or time.monotonic() >= deadline or (
                        parent is not None and os.getppid() != parent):
                    print('cantilever: no go', file=sys.stderr, flush=True)
                    return 1
                time.sleep(0.005)
        if cantilever is not None:
            cantilever.start()
        while not stop and time.monotonic() < deadline:
            executor.spin_until_future_complete(never, timeout_sec=0.25)
            for role in roles:
                if not role.reported and role.complete():
                    role.reported = True
                    print(f'{RESULT_TAG} {json.dumps(role.result())}', flush=True)
            if cantilever is not None and cantilever.stalled():
                print(f'cantilever: stalled at sample {cantilever.published - 1}: '
                      f'{cantilever.voltages} voltages, {cantilever.actuations} actuations; '
                      + '; '.join(json.dumps(r.result()) for r in roles),
                      file=sys.stderr, flush=True)
                return 1
            if parent is not None and os.getppid() != parent:
                print(f'{args.role}: launcher gone', file=sys.stderr, flush=True)
                return 1
        if not stop:
            print(f'{args.role}: timeout after {args.timeout:g} s', file=sys.stderr, flush=True)
            code = 1
        for role in roles:              # incomplete (e.g. a listener that lost samples)
            if not role.reported:
                role.reported = True
                print(f'{RESULT_TAG} {json.dumps(role.result())}', flush=True)
        return code
    finally:
        close_executor(executor, nodes)
        rclpy.try_shutdown()


# --- the bench process -------------------------------------------------------------------

def _wait_line(process, pattern: str, timeout: float, poll: float = 0.1):
    """Wait (bounded) until ``pattern`` matches a line of ``process``'s stdout log; the
    match, or None (timeout, or it exited first). Polls its stdout only, every ``poll``
    s: the bench process stays out of the way of the timed run."""
    regex = re.compile(pattern, re.MULTILINE)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with open(process.stdout_path, encoding='utf-8', errors='replace') as stream:
                match = regex.search(stream.read())
        except OSError:
            match = None
        if match or process.poll() is not None or time.monotonic() >= deadline:
            return match
        time.sleep(poll)


def _results_of(process) -> list[dict]:
    try:
        with open(process.stdout_path, encoding='utf-8', errors='replace') as stream:
            text = stream.read()
    except OSError:
        return []
    return [json.loads(m.group(1)) for m in re.finditer(rf'^{RESULT_TAG} (\{{.*\}})$', text,
                                                         re.MULTILINE)]


def _failure(what: str, processes) -> RuntimeError:
    lines = [what]
    for process in processes:
        tail = process.stdout_tail(5) + process.stderr_tail(10)
        lines.append(f'--- {process.name} (pid {process.pid}, exit {process.poll()}):')
        lines.extend('    ' + line.rstrip()[:400] for line in tail)
    return RuntimeError('\n'.join(lines))


def skeleton_rate(work: str, composed: bool, listener: bool, name: str,
                  steps: int = STEPS, warmup: int = WARMUP, order: str = 'node',
                  profile: bool = True) -> dict:
    """One run of the skeleton: its steps/s, step times and CPU per step.

    Parameters
    ----------
    work : str
        Folder for the logs (``work/name``).
    composed : bool
        All roles as nodes of one process (else one process per role).
    listener : bool
        With the listener (the recorder's role).
    name : str
        Name of this run's log folder.
    steps, warmup : int
        Timed steps, and steps before them.
    order : str
        The cantilever's publishing order (:data:`ORDERS`).
    profile : bool
        Give the processes the Fast DDS profile that bringup gives its nodes.

    Returns
    -------
    dict
        ``steps_per_s``, ``median_us``, ``p90_us`` (and p99, max), ``cpu_s_per_step``
        (summed over the processes, measured by each over the timed steps),
        ``cpu_s_per_step_by_role``, ``cores_used`` (CPU s / wall s), the listener's
        ``lost`` samples. Raises RuntimeError (with each child's last lines) on failure.
    """
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    from piezo_force_control.contract import FASTDDS_PROFILE_ENV
    from piezo_force_control.fastdds import write_fastdds_profile
    log_dir = os.path.join(work, name)
    os.makedirs(log_dir, exist_ok=True)
    env = {}
    if profile:
        env[FASTDDS_PROFILE_ENV] = write_fastdds_profile(
            os.path.join(log_dir, 'fastdds_profile.xml'))
    go = os.path.join(log_dir, 'go')
    common = ['--steps', str(steps), '--warmup', str(warmup), '--order', order]
    if listener:
        common.append('--listener')
    roles = (['composed'] if composed else
             [r for r in ROLES if r != 'listener' or listener])
    timeout = MATCH_TIMEOUT + 30.0 + (warmup + steps) / 50.0     # >= 50 steps/s
    with DomainLease() as lease, Launcher(domain_id=lease.id, log_dir=log_dir) as launch:
        processes = {}
        for role in roles:
            argv = [sys.executable, '-m', 'bench.bench_skeleton', role, *common,
                    '--timeout', f'{timeout + 30:g}']
            if role in ('cantilever', 'composed'):
                argv += ['--go', go]
            processes[role] = launch.start_command(argv, name=role, env=env, cwd=ROOT)
        everyone = list(processes.values())
        for process in everyone:
            if not _wait_line(process, rf'^{READY_TAG}$', MATCH_TIMEOUT + 30.0):
                raise _failure(f'skeleton {name}: {process.name} not ready', everyone)
        with open(go, 'w', encoding='ascii'):
            pass
        lead = processes['composed' if composed else 'cantilever']
        if not _wait_line(lead, rf'^{RESULT_TAG} .*"role": "cantilever"', timeout):
            raise _failure(f'skeleton {name}: no result from the cantilever', everyone)
        for process in everyone:                  # the others' marks (bounded)
            _wait_line(process, rf'^{RESULT_TAG} ', 10.0)
        report = launch.stop()
        if not report.ok:
            raise _failure(f'skeleton {name}: {report.summary()}', everyone)
    by_role = {r['role']: r for process in everyone for r in _results_of(process)}
    lead_result = by_role['cantilever']
    if not lead_result.get('complete'):
        raise _failure(f'skeleton {name}: cantilever incomplete: {lead_result}', everyone)
    out = {k: lead_result[k] for k in ('steps', 'seconds', 'steps_per_s', 'median_us',
                                       'p90_us', 'p99_us', 'max_us')}
    out['order'] = order
    # CPU: one figure per process (composed: the process's, from the cantilever's marks)
    cpu = ({'composed': lead_result.get('cpu_s')} if composed else
           {role: r.get('cpu_s') for role, r in by_role.items()})
    if all(v is not None for v in cpu.values()):
        total = sum(cpu.values())
        out['cpu_s_per_step'] = total / steps
        out['cpu_us_per_step'] = total / steps * 1e6
        out['cpu_us_per_step_by_process'] = {k: v / steps * 1e6 for k, v in cpu.items()}
        out['cores_used'] = total / lead_result['seconds']
    else:
        out['cpu_s_per_step'] = None
        out['cpu_missing'] = sorted(k for k, v in cpu.items() if v is None)
    out['stamp_mismatch'] = sum(r.get('stamp_mismatch', 0) for r in by_role.values())
    if listener:
        out['listener_lost'] = by_role.get('listener', {}).get('lost')
    return out


def run(quick: bool = False) -> dict:
    """The skeleton's four variants and the ping-pong ceilings, alternated ``repeats``
    times (the machine is shared); medians of the repeats compared."""
    from bench._timing import median_of
    from bench.bench_ros import one_process, two_process
    steps = QUICK_STEPS if quick else STEPS
    round_trips = 1000 if quick else 3000
    repeats = 1 if quick else 2
    work = tempfile.mkdtemp(prefix='bench_skeleton_')
    variants = {'processes': (False, False), 'processes_listener': (False, True),
                'composed': (True, False), 'composed_listener': (True, True)}
    runs: dict[str, list] = {k: [] for k in ('ceiling_two_process', 'ceiling_one_process',
                                             *variants)}
    for i in range(repeats):
        runs['ceiling_two_process'].append(two_process('events', round_trips, work))
        for name, (composed, listener) in variants.items():
            runs[name].append(skeleton_rate(work, composed, listener, f'{name}_{i}', steps))
        runs['ceiling_one_process'].append(one_process('events', round_trips))

    def median(name: str, key: str) -> float:
        return median_of(runs[name], key)

    two = median('ceiling_two_process', 'round_trips_per_s')
    one = median('ceiling_one_process', 'round_trips_per_s')
    results = {'steps': steps, 'warmup_steps': WARMUP, 'repeats': repeats,
               'round_trips': round_trips, 'runs': runs,
               'ceiling_two_process_round_trips_per_s': two,
               'ceiling_two_process_median_us': median('ceiling_two_process', 'median_us'),
               'ceiling_one_process_round_trips_per_s': one}
    for name in variants:
        rate = median(name, 'steps_per_s')
        results[f'{name}_steps_per_s'] = rate
        results[f'{name}_median_us'] = median(name, 'median_us')
        results[f'{name}_p90_us'] = median(name, 'p90_us')
        results[f'{name}_cpu_us_per_step'] = median(name, 'cpu_us_per_step')
        results[f'{name}_ratio_to_two_process_ceiling'] = rate / two
        results[f'{name}_real_time_factor_10khz'] = rate / 10_000.0
    for name in ('composed', 'composed_listener'):
        results[f'{name}_ratio_to_one_process_ceiling'] = median(name, 'steps_per_s') / one
    results['pattern'] = ('per step: 8 publishes (force, deflection, /clock, finger/position; '
                          'voltage, force/reference, finger/position_reference; '
                          'finger/actuation), 7 deliveries (+8 with the listener)')
    shutil.rmtree(work, ignore_errors=True)
    return results


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] in ROLES + ('composed',):
        sys.exit(_child(sys.argv[1:]))
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2, default=str))
