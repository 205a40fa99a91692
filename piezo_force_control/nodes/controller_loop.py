"""The fast path of the ``controller`` node: a hidden node with its own executor thread.

:class:`ControlLoop` is the node ``_<controller name>_loop`` (hidden: a leading
underscore) that owns the control topics and nothing else: no parameter services, no
global ROS arguments (the ``controller`` node resolves the topic names, with its
namespace and remappings, and hands them over). It is spun by its own
``EventsExecutor`` in its own thread (:meth:`ControlLoop.start`), so the ``controller``
node's parameter services can block for a whole re-design (0.3-1 s, in a worker process)
while samples keep being answered.

Per sample (lockstep, ``clock_mode = lockstep``): the force message is parsed from its
serialized bytes, ``ForceController.step(force, reference)`` computes the voltage (about
2 µs in the callback), and one Float64 goes out, serialized by patching a template; the
publish call itself (Fast DDS, reliable, to another process) takes 30-60 µs on this
2-core machine and dominates the callback (bench/bench_controller_node.py). Wall clock
(``clock_mode = wall``): a steady timer at the controller's rate steps on the latest
sample. Everything else (enable/disable, timer period changes) is posted with
:meth:`ControlLoop.post` and run by the loop thread before its next sample, so the
controller object is only ever stepped, reset or held from one thread
(``ForceController.swap`` is itself thread-safe and is called directly).

Sensor supervision: every path (lockstep, lockstep with the grasp, the wall timer) calls
the one :class:`~piezo_force_control.control.supervisor.SensorSupervisor` as the
in-process gripper does: a sample it refuses (its stamp zero, backwards, far in the
future, jumping) is neither stepped nor answered; a non-finite force holds the last
voltage; no valid sample for ``sensor_timeout`` (sample time in lockstep, steady wall
time in wall mode) applies ``safe_voltage`` until valid samples return, and the next
valid sample resumes bumplessly from the held voltage; a stuck sensor or the voltage at
the rail with the force not following trips, latched like the safety envelope (both
cleared by :meth:`ControlLoop.set_enabled` true), and a trip aborts the grasp under way
(:meth:`GraspSequencer.controller_tripped`). In lockstep a silent sensor is seen on
``/clock``: a tick ``sensor_timeout`` after the last force sample is
answered with the safe voltage (and a force sample that then comes for the same tick is
fed to the controller but not answered twice). ``/clock`` is subscribed only while the
force samples stop (a 25 ms wall-clock check), because a callback per tick costs 20-30 %
of the lockstep rate (measured); the tick pending at that moment is stepped by the
plant's own lockstep timeout.
"""
from __future__ import annotations

import bisect
import json
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, String

from .. import contract
from ..control.supervisor import SAFE, SENSOR_STATES, SensorSupervisor, drive
from ._attributed import AttributedSubscription, attribution_available
from ._drivers import DriverFilter
from ._wire import (DATA_QOS, OUTPUT_QOS, PHASE_QOS, CdrTemplate, clock_from_cdr,
                    float64_from_cdr, force_from_cdr)
from ._running import make_executor

__all__ = ['ControlLoop', 'SENSOR_STATES']
REFERENCE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           history=HistoryPolicy.KEEP_LAST)
#: s, longest wait for ``start_subscribers`` matched voltage subscribers (lockstep start)
START_WAIT = 10.0
#: s (wall), lockstep: cantilever/voltage is advertised this long after the force
#: publisher and ``start_force_subscribers`` subscribers are seen. The plant starts when it
#: sees this publisher and any force subscriber; the grace lets it learn of the other
#: subscribers first (discovery messages of a descheduled process can come late on a
#: loaded machine: a finger then missed sample 0, measured)
START_GRACE = 0.5
#: s (wall), lockstep: period of the check for a silent force sensor; /clock is
#: subscribed when no force sample came during a whole period (each /clock callback
#: costs 20-30 % of the lockstep rate, measured: so not while samples flow)
CLOCK_WATCH_PERIOD = 0.025
#: force samples answered normally after which /clock is unsubscribed again
CLOCK_UNWATCH_SAMPLES = 1000

def _set_data(msg, value) -> None:
    msg.data = value


def _frame_id(data: bytes) -> str:
    """``header.frame_id`` of a serialized WrenchStamped."""
    length = int.from_bytes(data[12:16], 'little' if data[1] == 1 else 'big')
    return data[16:15 + length].decode('utf-8', 'replace')


class _FrameCheck:
    """The frame_id of each force sample for the supervisor, cheaply: a sample whose
    serialized frame_id is the expected one's (a byte prefix compare) is not decoded."""

    __slots__ = ('prefix', 'expected')

    def __init__(self) -> None:
        self.prefix = b''
        self.expected: str | None = None

    def __call__(self, data: bytes, sup) -> str | None:
        """None: the expected frame (nothing to check), else the sample's frame_id."""
        if self.prefix and data.startswith(self.prefix, 12):
            return None
        frame = _frame_id(data)
        expected = sup.frame_id if sup.frame_id is not None else frame
        if expected != self.expected and data[1] == 1:      # little endian (CDR_LE)
            raw = expected.encode('utf-8') + b'\x00'
            self.prefix, self.expected = len(raw).to_bytes(4, 'little') + raw, expected
        return frame


def _json_value(value):
    """numpy scalars in a result as plain numbers."""
    return value.item() if hasattr(value, 'item') else str(value)




@dataclass(slots=True)
class _StartGate:
    """Lockstep start: ``cantilever/voltage`` is advertised once the force publisher is
    matched and ``force_subscribers`` force subscribers are in the graph (for ``grace``
    s); the first answer waits for ``subscribers`` matched readers of each output
    (``matched``: how many it had)."""

    subscribers: int
    force_subscribers: int
    grace: float = START_GRACE           #: s (the node's start_grace)
    ready_since: float | None = None     #: monotonic s since the force side is ready
    timer: Any = None                    #: the 5 ms check, until cantilever/voltage is up
    matched: int = -1


@dataclass(slots=True)
class _ClockWatch:
    """Lockstep: ``/clock`` is subscribed only while the force samples stop."""

    sub: Any = None
    subscriptions: int = 0               #: times /clock was subscribed (start, silent sensor)
    answer_sample: int = 0               #: samples when a tick was last answered on /clock
    seen_samples: int = -1               #: samples at the previous check
    needed_from: int = 0                 #: samples when /clock was last needed
    timer: Any = None


@dataclass(slots=True)
class _GraspOutputs:
    """The grasp sequence and what it publishes: the references of each sample, the
    phase on changes."""

    sequencer: Any
    phase: str = ''                      #: the phase last published
    force_reference: float = 0.0         #: N, the last sample's
    finger_reference: float = 0.0        #: m, the last sample's
    reference_pub: Any = None
    finger_pub: Any = None
    phase_pub: Any = None
    result_pub: Any = None
    results: int = 0                     #: results published
    commands: int = 0                    #: commands already in a published result


@dataclass(slots=True)
class _Timing:
    """Inside the force callback: the controller step, the whole callback, the publish
    call (ns sums and maxima, see :meth:`ControlLoop.timing`)."""

    timed_steps: int = 0
    step_ns_sum: int = 0
    step_ns_max: int = 0
    callback_ns_sum: int = 0
    callback_ns_max: int = 0
    publish_ns_sum: int = 0


class _Matching:
    """The object matcher's inputs in the node (control/object_matching.py): the deflection
    and the finger's position of every sample, by order, and the force samples held back
    while the compression of an older sample the matcher needs has not arrived (those
    values were sent before the force sample, so the wait is short and cannot deadlock)."""

    def __init__(self, matcher) -> None:
        self.matcher = matcher
        self.deflection: list[float] = []
        self.finger: list[float] = []
        self.held: deque = deque()             # (sample index, serialized force message)
        self.resume: Callable[[bytes], None] | None = None
        self.reported = None
        self.waits = 0                         # force samples that had to wait
        self.subscriptions: list = []

    def subscribe(self, node: 'ControlLoop') -> None:
        self.resume = node._grasp_sample
        self.subscriptions = [node.create_subscription(
            Float64, node.topics[topic], lambda data, into=into: self.on_data(into, data),
            DATA_QOS, raw=True) for topic, into in (('deflection', self.deflection),
                                                    ('finger_position', self.finger))]

    def matched(self) -> bool:
        """Both inputs' publishers are on the graph (none needed without a matcher)."""
        return self.matcher is None or all(sub.get_publisher_count() >= 1
                                           for sub in self.subscriptions)

    def compression(self, i: int) -> float:
        """m, sample i: the finger's tip position plus the measured deflection."""
        return self.finger[i] + self.deflection[i]

    def _missing(self, k: int) -> bool:
        needed = self.matcher.needs(k)
        return needed >= 0 and (len(self.deflection) <= needed or len(self.finger) <= needed)

    def defer(self, k: int, data: bytes) -> bool:
        """True: sample k is held back (the matcher needs data that has not arrived, or an
        earlier sample waits); :meth:`on_data` resumes it."""
        if not self.held and not self._missing(k):
            return False
        self.waits += 1
        self.held.append((k, data))
        return True

    def on_data(self, into: list, data: bytes) -> None:
        into.append(float64_from_cdr(data))
        while self.held and not self._missing(self.held[0][0]):
            _, held = self.held.popleft()
            self.resume(held)


class ControlLoop(Node):
    """Force samples and references in, voltages out (see the module docstring).

    Parameters
    ----------
    name, namespace : str
        Node name (``_controller_loop``) and namespace (the controller's).
    topics : dict
        Fully resolved names for ``force``, ``reference``, ``voltage`` and ``clock``.
    controller : ForceController
        The controller to run (``swap`` replaces it bumplessly).
    mode : {'lockstep', 'wall'}
    sensor_timeout : float
        s without a valid force sample before the safe voltage is applied.
    reference : float
        Set-point (N) until ``force/reference`` publishes one.
    enabled : bool
        Publish voltages (False: hand-over, publish nothing).
    start_subscribers : int
        Lockstep: matched subscribers of each output awaited before the first answer.
    notify : callable
        Called (from the loop thread) on a change worth a diagnostics message.
    start_force_subscribers : int
        Lockstep: ``cantilever/voltage`` (which lets the plant start) is advertised only
        once ``cantilever/force`` has this many subscribers on the graph ...
    start_grace : float
        ... for this long, s (:data:`START_GRACE`; 0 where the plant awaits every
        listener itself).
    sequencer : GraspSequencer, optional
        The grasp script (:mod:`piezo_force_control.control.grasp`): one step per force
        sample gives the set-point, the finger's reference and hold/regulate, as
        :func:`~piezo_force_control.sim.gripper.run_gripper` does; ``force/reference``
        and ``finger/position_reference`` are then published (one each per sample)
        instead of the reference being subscribed, and ``grasp/phase`` on changes.
    supervisor_params : mapping, optional
        ``supervisor.*`` parameters of the sensor supervisor
        (:func:`~piezo_force_control.control.supervisor.supervisor_parameter_specs`).
    """

    def __init__(self, *, name: str, namespace: str, topics: dict, controller, mode: str,
                 sensor_timeout: float, reference: float, enabled: bool,
                 start_subscribers: int, notify: Callable[[], None], context=None,
                 start_force_subscribers: int = 0, start_grace: float = START_GRACE,
                 sequencer=None, matcher=None, supervisor_params=None):
        super().__init__(name, namespace=namespace, context=context,
                         use_global_arguments=False, start_parameter_services=False,
                         enable_rosout=False)
        if sequencer is not None and mode != 'lockstep':
            raise ValueError('the grasp sequence runs in lockstep only')
        self.ctrl = controller
        controller.arm_trip()        # the safety envelope, in every mode (ForceController)
        self.mode = mode
        self.topics = dict(topics)
        self.notify = notify
        #: the sensor supervision (one state machine, also the in-process gripper's)
        self.sup = SensorSupervisor(sensor_timeout, mode, supervisor_params, notify,
                                    ctrl=controller)
        self._frame = _FrameCheck()
        self.reference = float(reference)        # N, latest set-point (param or topic)
        self.reference_table: tuple[list[float], list[float]] | None = None
        self.enabled = bool(enabled)
        #: lifecycle: False (inactive) answers every sample with the safe voltage, the
        #: finger held where it is, the grasp sequence not stepped, its commands refused
        self.active = True
        self._commands: deque = deque()
        self._init_counters()
        self._init_sample_state(controller)
        self.gate = _StartGate(int(start_subscribers), int(start_force_subscribers),
                               float(start_grace))
        self.clock_watch = _ClockWatch()
        self.grasp = _GraspOutputs(sequencer)
        self.figures = _Timing()
        self._pack = CdrTemplate(Float64(), {'data': ('d', _set_data)}).packer('data')
        self.voltage_pub = None
        self.voltage_sub = None
        self.reference_sub = None
        on_force = self._make_reference_io()
        # one force sensor: samples attributed to their publisher (GID); the first
        # publisher is kept, any other is ignored, counted and named (a second publisher
        # on cantilever/force, with plausible stamps, would otherwise be stepped on)
        self.force_source = DriverFilter(self, ['*'], contract.FORCE, 'the controller',
                                         'force samples', single=True)
        self.force_source.topic = self.topics['force']
        self._on_force_taken = on_force
        if not attribution_available():
            self.force_sub = AttributedSubscription(self, WrenchStamped, self.topics['force'],
                                                    DATA_QOS, self._on_force_from)
        else:
            self.force_sub = self.create_subscription(WrenchStamped, self.topics['force'],
                                                      on_force, DATA_QOS, raw=True)
        self.matching = _Matching(matcher)
        if matcher is not None:
            self.matching.subscribe(self)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = None
        self._make_timers()
        if not self.enabled:
            self._on_disable()
        self._executor = None
        self._thread: threading.Thread | None = None
        self._stop = Future()

    # --- construction steps -------------------------------------------------------
    def _init_counters(self) -> None:
        """The counters the node's diagnostics read (flat: most are the hot path's)."""
        self.samples = 0                 # force messages received
        self.answers = 0                 # voltages published
        self.clock_answers = 0           # of which answered on /clock (silent sensor)
        self.unanswered = 0              # force samples already answered (not twice)
        self.saturated_samples = 0
        self.clamped_samples = 0         # references clamped to [reference_min, max_force]
        self.references_received = 0
        self.references_rejected = 0     # non-finite, or ignored (reference_file)
        self.ticks = 0                   # wall mode timer calls
        self.last_swap_sample = -1       # index of the sample at which the last swap ran
        self.last_swap_stamp_ns = -1
        self.sample_period_ns = 0        # between the last two force stamps
        self.disabled_since_ns = 0
        self.observed_voltage: float | None = None   # other publisher's, while disabled
        self._trip_reported = None                   # the trip last reported
        self.trip_stamp_ns = -1                      # the sample time of the trip
        self.started_wall_ns = time.monotonic_ns()

    def _init_sample_state(self, controller) -> None:
        """The times of the last samples and answers."""
        self.last_stamp_ns: int | None = None        # last accepted force sample
        self.clock_ns: int | None = None
        self.answered_ns = -1                        # sample time last answered (lockstep)
        self.latest_force = math.nan                 # wall mode: latest sample
        self.latest_rx_ns: int | None = None         # wall mode: its arrival (steady)
        self.first_rx_ns: int | None = None          # wall mode: t = 0 of reference_file
        self._swaps_seen = controller.swaps
        self._start_checked = False                  # the first answer's start wait done

    def _make_reference_io(self):
        """With the grasp sequence, its publishers (force and finger references, phase);
        else the ``force/reference`` subscription. Returns the force callback."""
        grasp = self.grasp
        if grasp.sequencer is not None:
            grasp.reference_pub = self.create_publisher(Float64, self.topics['reference'],
                                                        OUTPUT_QOS)
            grasp.finger_pub = self.create_publisher(
                Float64, self.topics['finger_reference'], OUTPUT_QOS)
            grasp.phase_pub = self.create_publisher(String, self.topics['phase'], PHASE_QOS)
            grasp.result_pub = self.create_publisher(String, self.topics['result'], PHASE_QOS)
            grasp.finger_reference = grasp.sequencer.finger_reference
            return self._on_force_grasp
        self.reference_sub = self.create_subscription(
            Float64, self.topics['reference'], self._on_reference, REFERENCE_QOS, raw=True)
        return self._on_force_lockstep if self.mode == 'lockstep' else self._on_force_wall

    def _make_timers(self) -> None:
        """Lockstep: the start check (cantilever/voltage is advertised only once the force
        publisher is matched, so a lockstep plant cannot start before this node hears its
        first sample) and the /clock watch (see :meth:`_watch_clock`); wall: the
        voltage publisher and the controller's timer."""
        steady = self._steady
        if self.mode == 'lockstep':
            self.gate.timer = self.create_timer(0.005, self._check_force_matched,
                                                clock=steady)
            # no force sample yet: /clock watched from the start (not only from the
            # watch's first check), so that a plant counting its /clock listeners
            # (start_clock_subscribers) counts this one always, and not in a recorder's
            # place (a plant that started on it lost the recorder's first ticks)
            self._subscribe_clock()
            self.clock_watch.timer = self.create_timer(CLOCK_WATCH_PERIOD, self._watch_clock,
                                                       clock=steady)
        else:
            self._create_voltage_pub()
            self._timer = self.create_timer(self.ctrl.dt, self._on_tick, clock=steady)

    # --- thread ---------------------------------------------------------------------
    def start(self) -> None:
        """Spin this node in its own EventsExecutor in a daemon thread."""
        self._executor = make_executor('events', context=self.context)
        self._executor.add_node(self)
        self._thread = threading.Thread(target=self._spin, name='controller-loop',
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            while not self._stop.done() and self.context.ok():
                # finite spins: EventsExecutor.spin() without timeout hangs (rclpy 7.1.6)
                self._executor.spin_until_future_complete(self._stop, timeout_sec=1.0)
        except ExternalShutdownException:
            pass

    def _on_force_from(self, data: bytes, gid: bytes, sent_ns: int) -> None:
        """A force sample with its publisher's GID: the kept publisher's is taken (the
        first that sent), any other publisher's is ignored and counted."""
        source = self.force_source
        if source.holds(gid):
            self._on_force_taken(data)
        elif not source.kept:
            source.keep(gid)
            self._on_force_taken(data)
        else:
            source.ignore(gid)

    def destroy_node(self):
        """Destroy the node, its attributed subscription first (rclpy's ``destroy_node``
        leaves waitables, whose subscription would keep the node alive)."""
        if isinstance(self.force_sub, AttributedSubscription):
            self.force_sub.destroy()
        return super().destroy_node()

    def stop(self, timeout: float = 5.0) -> None:
        """End the loop thread (bounded) and its executor."""
        if not self._stop.done():
            self._stop.set_result(True)
        if self._executor is not None:
            try:
                self._executor.wake()
            except Exception:  # noqa: BLE001 - already shut down
                pass
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self._executor is not None:
            try:
                self._executor.remove_node(self)     # before destroy_node (see close_executor)
                self._executor.shutdown()
            except Exception:  # noqa: BLE001
                pass
            self._executor = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def post(self, command: Callable[[], None]) -> None:
        """Run ``command()`` in the loop thread before its next sample (or tick)."""
        self._commands.append(command)

    def _run_commands(self) -> None:
        while self._commands:
            self._commands.popleft()()

    # --- voltage publisher ----------------------------------------------------------
    def _create_voltage_pub(self) -> None:
        if self.voltage_pub is None:
            self.voltage_pub = self.create_publisher(Float64, self.topics['voltage'],
                                                     OUTPUT_QOS)

    def _check_force_matched(self) -> None:
        gate = self.gate
        ready = (self.force_sub.get_publisher_count() >= 1 and
                 self.count_subscribers(self.topics['force']) >= gate.force_subscribers
                 and self.matching.matched())
        if not ready:
            gate.ready_since = None
            return
        now = time.monotonic()
        if gate.ready_since is None:
            gate.ready_since = now
        if now - gate.ready_since >= gate.grace:
            self._create_voltage_pub()
            gate.timer.cancel()
            self.destroy_timer(gate.timer)
            gate.timer = None

    def _wait_for_subscribers(self) -> None:
        """Lockstep, before the first answer: ``start_subscribers`` matched (bounded)."""
        self._start_checked = True
        self._create_voltage_pub()
        grasp = self.grasp
        outputs = [pub for pub in (self.voltage_pub, grasp.reference_pub, grasp.finger_pub)
                   if pub is not None]
        deadline = time.monotonic() + START_WAIT
        while any(pub.get_subscription_count() < self.gate.subscribers for pub in outputs) \
                and time.monotonic() < deadline:
            time.sleep(0.002)
        self.gate.matched = min(pub.get_subscription_count() for pub in outputs)
        if grasp.phase_pub is not None and not grasp.phase:
            # the first phase once the others listen (transient local keeps it for late
            # transient-local subscribers; a volatile recorder needs it after matching)
            self._publish_phase()

    def _publish(self, voltage: float) -> None:
        self.voltage_pub.publish(self._pack(voltage))
        self.answers += 1

    # --- sensor state (the supervisor's) -------------------------------------------
    @property
    def sensor_state(self) -> str:
        """One of :data:`SENSOR_STATES`."""
        return self.sup.state

    @property
    def sensor_reason(self) -> str:
        return self.sup.reason

    @property
    def nan_samples(self) -> int:
        """Non-finite force samples."""
        return self.sup.nan_samples

    @property
    def sensor_timeouts(self) -> int:
        """Times the safe voltage was engaged for want of valid samples."""
        return self.sup.timeouts

    @property
    def resumes(self) -> int:
        """Returns from a time-out to valid samples."""
        return self.sup.resumes

    @property
    def sensor_timeout_ns(self) -> int:
        """The configured sensor time-out, ns (the supervisor's ``timeout_ns`` is the one
        in force)."""
        return self.sup.sensor_timeout_ns

    @sensor_timeout_ns.setter
    def sensor_timeout_ns(self, value: int) -> None:
        self.sup.set_timeout(value * 1e-9)

    @property
    def trip(self) -> dict | None:
        """The controller's trip (safety envelope) or the supervisor's, or None."""
        trip = self.ctrl.trip
        return trip if trip is not None else self.sup.trip

    def _reference_at(self, t_ns: int) -> float:
        table = self.reference_table
        if table is None:
            return self.reference
        times, values = table
        t = t_ns * 1e-9 + 1e-6 * self.ctrl.dt
        return values[max(bisect.bisect_right(times, t) - 1, 0)]

    def _report_trip(self, stamp_ns: int) -> None:
        """A trip or its clearing: reported, and told to the grasp sequence."""
        trip = self.trip
        if trip is self._trip_reported:
            return
        self._trip_reported = trip
        if trip is not None:
            self.trip_stamp_ns = stamp_ns
        seq = self.grasp.sequencer
        if seq is not None:
            seq.controller_tripped(trip['reason'] if trip is not None else '')
        self.notify()

    def _after_step(self, sample: int, stamp_ns: int) -> None:
        ctrl = self.ctrl
        if (ctrl.trip if ctrl.trip is not None else self.sup.trip) is not self._trip_reported:
            self._report_trip(stamp_ns)
        if ctrl.saturated:
            self.saturated_samples += 1
        if ctrl.reference_clamped:
            self.clamped_samples += 1
        if ctrl.swaps != self._swaps_seen:
            self._swaps_seen = ctrl.swaps
            self.last_swap_sample = sample
            self.last_swap_stamp_ns = stamp_ns
            self.notify()

    # --- lockstep ---------------------------------------------------------------------
    def _take_sample(self, stamp: int) -> int | None:
        """A lockstep force sample's bookkeeping (accepted by the supervisor), after the
        posted commands: its index, or None while disabled (the sensor state is tracked,
        nothing is answered)."""
        if self._commands:
            self._run_commands()
        k = self.samples
        self.samples = k + 1
        if self.last_stamp_ns is not None:
            self.sample_period_ns = stamp - self.last_stamp_ns
        self.last_stamp_ns = stamp
        if not self.enabled:
            self.sup.track(stamp)
            return None
        return k

    def _answer(self, stamp: int, voltage: float, references: tuple[float, float] | None,
                t0: int, step_ns: int) -> None:
        """Answer the sample of ``stamp`` (unless /clock already did): the grasp's
        ``references`` (force, finger) first if any, then the voltage; then the timing
        figures (``t0``: the callback's start). References first: the finger steps on
        them and must have stepped before it can answer the next sample, the longer
        path (measured, processes: 1560 vs 1390 steps/s with the voltage first)."""
        if stamp > self.answered_ns:
            if not self._start_checked:
                self._wait_for_subscribers()
                t0 = time.perf_counter_ns()          # the start wait is not the loop's
            p0 = time.perf_counter_ns()
            if references is not None:
                self._publish_references(*references)
            self._publish(voltage)
            self.answered_ns = stamp
            t1 = time.perf_counter_ns()
            self._account(step_ns, t1 - t0, t1 - p0)
        else:
            self.unanswered += 1                     # already answered on /clock
            self._account(step_ns, time.perf_counter_ns() - t0, 0)

    def _on_force_lockstep(self, data: bytes) -> None:
        t0 = time.perf_counter_ns()
        stamp, fx = force_from_cdr(data)
        sup = self.sup
        if not sup.accept(stamp, fx, stamp, self._frame(data, sup)):
            return                                           # refused: counted, unanswered
        k = self._take_sample(stamp)
        if k is None:
            return
        ctrl = self.ctrl
        if not self.active:                                  # lifecycle: inactive
            self._after_step(k, stamp)
            self._answer(stamp, ctrl.hold(), None, t0, 0)
            return
        r = self._reference_at(stamp)
        s0 = time.perf_counter_ns()
        d = sup.decide(stamp, fx)
        v = drive(ctrl, d, fx, r)
        s1 = time.perf_counter_ns()
        sup.applied(v, fx, d)
        self._after_step(k, stamp)
        self._answer(stamp, v, None, t0, s1 - s0)

    def _on_force_grasp(self, data: bytes) -> None:
        """Lockstep with the grasp sequence: as run_gripper, sample for sample."""
        stamp, fx = force_from_cdr(data)
        if not self.sup.accept(stamp, fx, stamp, self._frame(data, self.sup)):
            return                                           # refused: counted, unanswered
        matching = self.matching
        if matching.matcher is not None and matching.defer(self.samples + len(matching.held),
                                                           data):
            return                       # resumed by matching.on_data when it has arrived
        self._grasp_sample(data)

    def _grasp_sample(self, data: bytes) -> None:
        matching = self.matching
        t0 = time.perf_counter_ns()
        stamp, fx = force_from_cdr(data)
        k = self._take_sample(stamp)
        if k is None:
            return
        ctrl = self.ctrl
        sup = self.sup
        grasp = self.grasp
        s0 = time.perf_counter_ns()
        if not self.active:           # lifecycle: inactive: safe voltage, finger held
            # (opening the finger against the object at the safe voltage makes both tips
            # bounce on it: the force rose from 6 to 13 mN in-process; held, it relaxes)
            grasp.sequencer.skip()
            r, p, hold = 0.0, grasp.finger_reference, True
        else:
            cmd = grasp.sequencer.step(fx)
            r, p, hold = cmd.force_reference, cmd.finger_reference, cmd.hold
            if matching.matcher is not None:
                matching.matcher.observe(grasp.sequencer, k, fx, matching.compression, ctrl)
                if matching.matcher.decision is not matching.reported:
                    matching.reported = matching.matcher.decision
                    self.notify()
        d = sup.decide(stamp, fx)
        v = drive(ctrl, d, fx, r, hold)
        s1 = time.perf_counter_ns()
        sup.applied(v, fx, SAFE if hold else d)
        grasp.force_reference, grasp.finger_reference = r, p
        self._after_step(k, stamp)
        self._answer(stamp, v, (r, p), t0, s1 - s0)
        seq = grasp.sequencer
        if seq.phase != grasp.phase:
            self._publish_phase()              # after this sample's answer went out
        if len(seq.results) != grasp.results:
            self._publish_results()

    def _publish_references(self, force_reference: float, finger_reference: float) -> None:
        grasp = self.grasp
        grasp.reference_pub.publish(self._pack(force_reference))
        grasp.finger_pub.publish(self._pack(finger_reference))

    def _publish_phase(self) -> None:
        grasp = self.grasp
        seq = grasp.sequencer
        grasp.phase = seq.phase
        text = f'{seq.phase}: {seq.reason}' if seq.reason else seq.phase
        grasp.phase_pub.publish(String(data=text))
        self.notify()

    def _publish_results(self) -> None:
        """The sequencer's new results on ``grasp/result`` (JSON), each with the commands
        applied since the previous one ([sample, name, value]: a replay script)."""
        grasp = self.grasp
        seq = grasp.sequencer
        for result in seq.results[grasp.results:]:
            out = dict(result)
            out['commands'] = [list(c) for c in seq.commands[grasp.commands:]]
            grasp.commands = len(seq.commands)
            grasp.result_pub.publish(String(data=json.dumps(out, default=_json_value)))
        grasp.results = len(seq.results)
        self.notify()

    # --- grasp commands (from the controller's services and parameters) -------------
    def submit(self, name: str, value: float | None = None, *, timeout: float = 2.0,
               need_active: bool = True) -> tuple[bool, str]:
        """Apply a grasp command at the next sample boundary (in the loop thread, before
        that sample's step): (accepted, message). Waits (bounded) for that sample; the
        command is dropped if none comes in ``timeout`` s, and while no sample has come
        since such a drop, a command is refused at once (a stalled loop answers every
        caller, not one per ``timeout``). At most
        :data:`~piezo_force_control.control.command_queue.COMMAND_QUEUE_LIMIT` commands
        wait at a time: one more is refused ("busy: N commands queued";
        :class:`~piezo_force_control.control.command_queue.CommandAdmission`, the
        loop's ``admission``).
        Thread: any but the loop's. In the one-executor scheme (composed), where the
        loop has no thread, the caller is a callback of the loop's own executor, between
        two samples: the command is queued and the queue run there, the same path and
        order as at a sample."""
        seq = self.grasp.sequencer
        if seq is None:
            return False, 'no grasp sequence (grasp.enabled and grasp.commanded are false)'
        if need_active and not self.active:
            return False, 'the controller is inactive: activate it first'
        from ..control.command_queue import CommandAdmission
        admission = self.__dict__.setdefault('admission', CommandAdmission())
        refusal = admission.enter(self.samples)
        if refusal:
            return False, refusal
        done = threading.Event()
        lock = threading.Lock()
        box: dict[str, Any] = {}

        def run() -> None:
            with lock:
                if 'cancelled' not in box:
                    box['reply'] = self._apply(name, value, need_active)
            done.set()
        try:
            self.post(run)
            if not self.running:               # one executor: this is a sample boundary
                self._run_commands()
            if not done.wait(timeout):
                with lock:
                    if 'reply' not in box:
                        box['cancelled'] = True
                        admission.stalled(self.samples, timeout)
                        return False, (f'not applied: no force sample within {timeout:g} s '
                                       '(is the cantilever running?)')
            return box['reply']
        finally:
            admission.leave()

    def _apply(self, name: str, value: float | None, need_active: bool) -> tuple[bool, str]:
        """One command in the loop thread; the reply of a started grasp names the limits
        in force (the grasp's and the controller's)."""
        seq = self.grasp.sequencer
        if need_active and not self.active:
            return False, 'the controller is inactive: activate it first'
        k = seq.k
        refusal = seq.command(name, value)
        if refusal:
            return False, refusal
        self.notify()
        ctrl = self.ctrl
        what = {'grasp': f'grasp {seq.grasps} started (set-point {seq.setpoint:.6g} N, '
                         f'max_force {seq.max_force:.6g} N; controller max_force '
                         f'{ctrl.max_force:.6g} N, voltage {ctrl.voltage_min:g} to '
                         f'{ctrl.voltage_max:g} V)',
                'release': f'grasp {seq.grasps} released',
                'setpoint': f'set-point {seq.setpoint:.6g} N',
                'max_force': f'max_force {seq.max_force:.6g} N',
                'abort': 'aborted'}[name]
        return True, f'{what} at sample {k}'

    def deactivate(self, reason: str) -> None:
        """Lifecycle: inactive now; a grasp under way aborts at the next sample, the
        finger kept where it is (the sequence's aborted state opens it at once)."""
        self.active = False
        grasp = self.grasp
        seq = grasp.sequencer
        if seq is None:
            return

        def abort() -> None:
            if seq.phase not in ('idle', 'done', 'aborted'):
                seq.abort(reason)
                seq.finger_reference = grasp.finger_reference
        self.post(abort)

    def _account(self, step_ns: int, callback_ns: int, publish_ns: int) -> None:
        figures = self.figures
        figures.timed_steps += 1
        figures.step_ns_sum += step_ns
        figures.callback_ns_sum += callback_ns
        figures.publish_ns_sum += publish_ns
        if step_ns > figures.step_ns_max:
            figures.step_ns_max = step_ns
        if callback_ns > figures.callback_ns_max:
            figures.callback_ns_max = callback_ns

    def _on_clock(self, data: bytes) -> None:
        t = clock_from_cdr(data)
        self.clock_ns = t
        if self._commands:
            self._run_commands()
        sup = self.sup
        sup.observe_clock(t)
        if not sup.silent(t) or t <= self.answered_ns or not self.enabled:
            return
        # silent sensor: the tick is answered with the safe voltage
        sup.enter_timeout(False)
        v = self.ctrl.hold()
        if not self._start_checked:
            self._wait_for_subscribers()
        grasp = self.grasp
        if grasp.sequencer is not None:          # one of each output per tick
            self._publish_references(grasp.force_reference, grasp.finger_reference)
        self._publish(v)
        self.answered_ns = t
        self.clock_answers += 1
        self.clock_watch.answer_sample = self.samples

    def _watch_clock(self) -> None:
        """Lockstep: subscribe /clock when no force sample came for a whole check period
        (a silent sensor: its ticks must be answered with the safe voltage), unsubscribe
        once samples flow again. The tick pending when the sensor fell silent is missed
        (a late subscriber); the plant steps it after its own lockstep_timeout, and the
        next ticks are seen."""
        samples = self.samples
        watch = self.clock_watch
        if watch.sub is None:
            if samples == watch.seen_samples:
                self._subscribe_clock()
        elif self.sensor_state == 'ok' and \
                samples - max(watch.answer_sample, watch.needed_from) >= \
                CLOCK_UNWATCH_SAMPLES:
            self.destroy_subscription(watch.sub)
            watch.sub = None
        if watch.sub is not None and samples == watch.seen_samples:
            watch.needed_from = samples
        watch.seen_samples = samples

    def _subscribe_clock(self) -> None:
        self.clock_watch.sub = self.create_subscription(
            ClockMsg, self.topics['clock'], self._on_clock, DATA_QOS, raw=True)
        self.clock_watch.subscriptions += 1

    # --- wall clock -------------------------------------------------------------------
    def _on_force_wall(self, data: bytes) -> None:
        stamp, fx = force_from_cdr(data)
        now = time.monotonic_ns()
        if not self.sup.accept(stamp, fx, now, self._frame(data, self.sup)):
            return                                      # refused: counted
        self.samples += 1
        if self.last_stamp_ns is not None:
            self.sample_period_ns = stamp - self.last_stamp_ns
        self.last_stamp_ns = stamp
        self.latest_force = fx
        self.latest_rx_ns = now
        if self.first_rx_ns is None:
            self.first_rx_ns = now

    def _on_tick(self) -> None:
        t0 = time.perf_counter_ns()
        if self._commands:
            self._run_commands()
        self.ticks += 1
        if self.latest_rx_ns is None:
            return                                      # no sample yet: no loop yet
        now = time.monotonic_ns()
        sup = self.sup
        if not self.enabled:
            sup.track(now)
            return
        ctrl = self.ctrl
        s0 = time.perf_counter_ns()
        if not self.active:                              # lifecycle: inactive
            v = ctrl.hold()
        else:
            fx = self.latest_force
            d = sup.decide(now, fx)
            v = drive(ctrl, d, fx, self._reference_at(now - self.first_rx_ns))
            sup.applied(v, fx, d)
        s1 = time.perf_counter_ns()
        self._after_step(self.ticks - 1, now)
        self._publish(v)
        self._account(s1 - s0, time.perf_counter_ns() - t0, 0)

    def set_period(self, dt: float) -> None:
        """Wall mode: a new timer period (s), in the loop thread (use :meth:`post`)."""
        if self._timer is not None:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(dt, self._on_tick, clock=self._steady)

    # --- reference ------------------------------------------------------------------
    def _on_reference(self, data: bytes) -> None:
        value = float64_from_cdr(data)
        self.references_received += 1
        if self.reference_table is not None or not math.isfinite(value):
            self.references_rejected += 1
            return
        self.reference = value

    # --- enable / disable (hand-over) --------------------------------------------------
    def set_enabled(self, enabled: bool) -> None:
        """Hand ``cantilever/voltage`` over (False) or take it back (True, bumplessly
        from the voltage the other publisher applied last, else our own last one).
        Runs in the loop thread (use :meth:`post`). True also clears a trip of the
        safety envelope (:meth:`ForceController.clear_trip`) and of the sensor
        supervisor (:meth:`SensorSupervisor.clear_trip`): regulation resumes bumplessly
        from the safe voltage, and the grasp sequence accepts grasps again."""
        cleared = enabled and self.ctrl.clear_trip()
        if enabled and self.sup.clear_trip() or cleared:
            self._report_trip(self.last_stamp_ns if self.last_stamp_ns is not None else -1)
        if enabled == self.enabled:
            return
        if enabled:
            start = self.observed_voltage
            if start is None:
                start = self.ctrl.voltage
            if self.voltage_sub is not None:
                self.destroy_subscription(self.voltage_sub)
                self.voltage_sub = None
            self.ctrl.reset(voltage=start)
            self.enabled = True
        else:
            self._on_disable()
        self.notify()

    def _on_disable(self) -> None:
        self.enabled = False
        self.disabled_since_ns = time.monotonic_ns()
        self.observed_voltage = None
        if self.voltage_sub is None:       # hear the voltage the other node applies
            self.voltage_sub = self.create_subscription(
                Float64, self.topics['voltage'], self._on_voltage_observed, DATA_QOS,
                raw=True)

    def _on_voltage_observed(self, data: bytes) -> None:
        value = float64_from_cdr(data)
        if math.isfinite(value) and not self.enabled:
            self.observed_voltage = value

    # --- figures ----------------------------------------------------------------------
    def timing(self) -> dict:
        """Cumulative step / callback time (ns) and counts, and the largest ones since
        the last call (then reset: a max may be lost to a race, never invented)."""
        f = self.figures
        out = {'timed_steps': f.timed_steps, 'step_ns_sum': f.step_ns_sum,
               'callback_ns_sum': f.callback_ns_sum, 'publish_ns_sum': f.publish_ns_sum,
               'step_us_max': f.step_ns_max / 1e3, 'callback_us_max': f.callback_ns_max / 1e3}
        f.step_ns_max = 0
        f.callback_ns_max = 0
        return out
