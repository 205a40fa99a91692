"""``controller``: the H-infinity force controller as a ROS 2 node (a thin adapter of
:func:`~piezo_force_control.control.design_controller` and
:class:`~piezo_force_control.control.ForceController`).

Topics (relative names, so a namespace or remap moves them):

- subscribes ``cantilever/force`` (geometry_msgs/WrenchStamped, N on ``wrench.force.x``),
  ``force/reference`` (std_msgs/Float64, N) and, in lockstep while no force sample
  comes, ``/clock`` (rosgraph_msgs/Clock);
- publishes ``cantilever/voltage`` (std_msgs/Float64, V) and ``/diagnostics``
  (diagnostic_msgs/DiagnosticArray: ``<name>: force loop`` and ``<name>: design``);
- service ``~/enable`` (std_srvs/SetBool): hand ``cantilever/voltage`` over to another
  node (False: publish nothing) and take it back (True: bumpless from the voltage the
  other node applied last). Same as setting the ``enabled`` parameter; True also
  clears a trip of the safety envelope (below).
- the safety envelope, in every mode: a measured force beyond ``±max_force`` trips the
  controller (latched, ``ForceController.arm_trip``): the safe voltage from that sample
  on, ``/diagnostics`` ERROR with the force and the sample (``tripped``, ``trip_*``),
  until ``~/enable`` true resumes regulation bumplessly from the safe voltage.
- commanded grasps (``grasp.commanded``): services ``~/grasp`` and ``~/release``
  (std_srvs/Trigger: start a grasp at ``grasp.force_setpoint``, release it; refused with
  the reason when unsafe or out of order), the parameters ``grasp.force_setpoint``
  (ramped while holding) and ``grasp.max_force`` (at most the controller's
  ``max_force``, checked at every change of either: a change that breaks it is refused);
  the phase on ``grasp/phase``, each outcome as JSON on ``grasp/result`` (with
  ``setpoint_requested_n`` and ``setpoint_note`` when the set-point held is lower than
  the one asked; both transient local) and in ``/diagnostics`` (``<name>: grasp``).
  Every command is applied at the next sample boundary and logged with its sample
  (:mod:`~piezo_force_control.control.grasp`); the services keep 1000 requests
  (:data:`SERVICE_QUEUE_DEPTH`), and a call the loop cannot take is refused with the
  reason ("busy: N commands queued", or no force sample), none left unanswered.
- managed (``managed:=true``, :mod:`~piezo_force_control.nodes._lifecycle`): inactive,
  every sample is answered with the safe voltage and the finger held where it is.

Clock modes (``clock_mode``, fixed while running):

``lockstep``
    Every force sample is answered with exactly one voltage, computed from that sample
    and the latest reference (``ForceController.step``), so the ``cantilever`` +
    ``controller`` graph reproduces :func:`~piezo_force_control.sim.closed_loop.run_closed_loop`
    bit for bit. ``cantilever/voltage`` is advertised only once a force publisher is
    matched, and the first answer waits (bounded) for ``start_subscribers`` matched
    voltage subscribers, so that no sample and no voltage is lost at the start.
``wall``
    A steady timer at the controller's rate (``loop_rate``) steps on the latest sample
    (hardware).

Sensor supervision (:mod:`~piezo_force_control.control.supervisor`, parameters
``supervisor.*``): a NaN force holds the last voltage; no valid sample for
``sensor_timeout`` (sample/sim time in lockstep, wall time in wall mode) applies
``safe_voltage`` and reports ERROR on /diagnostics with the reason; the next valid sample
resumes bumplessly. A sample stamped zero, backwards, far in the future or jumping is
refused and counted (``stamps_*``); a stuck sensor or the voltage at the rail with the
force not following trips like the envelope (``~/enable`` true clears both), and a trip
aborts the grasp under way and refuses new ones until cleared; a sensor slower than
``sensor_timeout`` allows is said once (log, ``sensor_notes``) and the time-out in force
(``sensor_timeout_effective_s``) is at least ``supervisor.timeout_periods`` of its
periods.

Parameters: every controller parameter (:func:`controller_parameter_specs`, from
``config/controller.yaml``, section ``controller:``) and the node's own
(:data:`NODE_SPECS`). Changing any of them while running (``ros2 param set``, or a batch
``set_parameters_atomically`` as a params-file load) is validated first; limits
(voltage, reference, safe voltage, anti-windup) are in force from the next sample in
every state (idle, holding, tripped, inactive), never through a swap; anything else
(weights, model, specs, loop rate, design, ...) is re-designed in a worker process (off
the control path: the loop keeps answering in its own thread) and swapped in bumplessly,
the swap carrying the matrices only
(:class:`~piezo_force_control.control.retune.ParameterTransaction`).

The parameter services (``~/set_parameters`` and the other five) are served from a helper
node ``_<name>_params`` in a thread of its own
(:class:`~piezo_force_control.nodes._params.ParameterServer`), not from this node's
executor: a request that needs a re-design is designed in a worker thread first (the
design itself in the designer's process) and answered once its design is done (accepted,
or refused with the reason); a request meanwhile that changes no re-designed parameter
(a limit, the node's own) is answered at once, in force from the next sample. Re-designs
are answered one at a time, in the order they came; a refused one changes nothing, and
the limits set during a design stay in force after its swap. This holds in every scheme
(``one-executor`` and the composed graph too: the helper never joins the process's
executor). A second executor for this node was not the way: rclpy spins a node in one
executor only, and the EventsExecutor of rclpy 7.1.6 cannot await in a service callback.
A change that fails (invalid value, synthesis error or time-out, unstable sampled loop)
is refused with the reason (``SetParametersResult.successful = False``) and the running
controller stays.
"""
from __future__ import annotations

import math
import os
import sys
import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool, Trigger

from .. import contract
from ..control.parameters import controller_parameter_specs
from ..errors import InputError, SynthesisError
from ..control.grasp import PREFIX as GRASP_PREFIX
from ..control.grasp import GraspSequencer, grasp_parameter_specs
from ..control.object_matching import matcher_from_params
from ..control.supervisor import PREFIX as SUPERVISOR_PREFIX
from ..control.supervisor import SENSOR_TIMEOUT, supervisor_parameter_specs
from ..params import ParamSpec, finite, non_negative, one_of, positive
from ._params import ParameterServer, add_param_validator, coerced_changes, declare_params
from ..errors import one_line
from ._running import publish_final_diagnostics, run_node, run_nodes
from ..control.designer import DesignResult, DesignWorker
from ..control.retune import RUNTIME_LIMITS, InProcessDesigner, ParameterTransaction
from ..control.design_cache import cached_design
from .controller_loop import START_GRACE, ControlLoop
from ._lifecycle import ManagedNode

__all__ = ['ControllerNode', 'NODE_SPECS', 'RUNTIME_LIMITS', 'SCHEME_ENV', 'SCHEMES',
           'DESIGN_GATE_ENV', 'main']

CLOCK_MODES = ('lockstep', 'wall')
#: Environment variable choosing how the fast path and re-designs share the process, for
#: bench/bench_controller_node.py (the default is the design this node is built for):
#: ``loop-thread``: fast path in its own thread + EventsExecutor, designs in a worker
#: process; ``design-in-thread``: the same, but designs in this process (GIL contention);
#: ``one-executor``: fast path on this node's executor (no thread hand-over per sample; the
#: parameter services and re-designs stay in their own threads, so a design stops nothing).
SCHEME_ENV = 'PIEZO_FORCE_CONTROLLER_SCHEME'
SCHEMES = ('loop-thread', 'design-in-thread', 'one-executor')
#: Test hook: a file path; every re-design then returns only once that file exists (at
#: most :data:`DESIGN_GATE_WAIT` s), so that a test holds a re-design running while it
#: sends other changes. Unset (the default): no gate.
DESIGN_GATE_ENV = 'PIEZO_FORCE_CONTROLLER_DESIGN_GATE'
#: s, the longest a gated re-design waits for its file
DESIGN_GATE_WAIT = 120.0


def _scheme() -> str:
    scheme = os.environ.get(SCHEME_ENV, '').strip() or SCHEMES[0]
    if scheme not in SCHEMES:
        raise InputError(f'{SCHEME_ENV}: must be one of {", ".join(SCHEMES)}, got {scheme!r}')
    return scheme


class _GatedDesigner:
    """The designer, each design returned only once the file ``path`` exists (at most
    :data:`DESIGN_GATE_WAIT` s; the test hook :data:`DESIGN_GATE_ENV`)."""

    def __init__(self, designer, path: str):
        self.designer = designer
        self.path = path

    @property
    def pid(self):
        return self.designer.pid

    def design(self, params, where: str = '', timeout: float | None = None):
        import time
        try:
            return self.designer.design(params, where, timeout)
        finally:
            deadline = time.monotonic() + DESIGN_GATE_WAIT
            while not os.path.exists(self.path) and time.monotonic() < deadline:
                time.sleep(0.01)

    def close(self) -> None:
        self.designer.close()


def _int_at_least(low: int):
    def check(value: Any) -> str | None:
        return None if value >= low else f'must be >= {low}'
    return check


#: the node's own parameters (beside the controller's)
NODE_SPECS = (
    ParamSpec('clock_mode', 'lockstep', '', 'lockstep: answer every force sample with one '
              'voltage (sim time, reproduces the in-process loop) | wall: a timer at '
              'loop_rate on the latest sample (hardware); fixed while running',
              (one_of(*CLOCK_MODES),)),
    ParamSpec('sensor_timeout', SENSOR_TIMEOUT, 's', 'no valid force sample for this long (sample '
              'time in lockstep, wall time in wall mode) applies safe_voltage and reports '
              'ERROR; 5 periods at 10 kHz', (positive,)),
    ParamSpec('diagnostics_rate', 1.0, 'Hz', f'rate of {contract.DIAGNOSTICS} (0: only on '
              'changes and at shutdown)', (non_negative,)),
    ParamSpec('enabled', True, '', f'publish {contract.VOLTAGE}; false hands the piezo '
              'over to another node (nothing published), true takes it back bumplessly'),
    ParamSpec('reference', 0.0, 'N', f'force set-point until {contract.FORCE_REFERENCE} '
              'publishes one (setting it changes the set-point)', (finite,)),
    ParamSpec('reference_file', '', '', 'CSV with columns t,force (s, N): the set-point '
              'follows it (zero-order hold; sim time in lockstep, s since the first sample '
              f'in wall mode) and {contract.FORCE_REFERENCE} is ignored; empty: none'),
    ParamSpec('start_subscribers', 1, '', 'lockstep: matched subscribers of each output '
              f'({contract.VOLTAGE}; with the grasp sequence also '
              f'{contract.FORCE_REFERENCE} and {contract.FINGER_REFERENCE}) awaited (at most '
              '10 s) before the first answer (2 with a recorder)', (_int_at_least(0),)),
    ParamSpec('start_force_subscribers', 0, '', f'lockstep: {contract.VOLTAGE} (which lets '
              f'the plant start) is advertised only once {contract.FORCE} has this many '
              'subscribers on the graph (this node, a finger, a recorder), so that none '
              'misses sample 0', (_int_at_least(0),)),
    ParamSpec('start_grace', START_GRACE, 's', f'lockstep: how long {contract.FORCE} must '
              f'show its start_force_subscribers before {contract.VOLTAGE} is advertised '
              '(the plant may start at once: this lets its writer match them first); 0 '
              'where the plant itself awaits every listener (its start_subscribers, as '
              'bringup sets them)', (non_negative, finite)),
) + tuple(supervisor_parameter_specs())
NODE_NAMES = frozenset(spec.name for spec in NODE_SPECS)
#: shortest interval between two /diagnostics messages, s (changes come in bursts)
DIAGNOSTICS_MIN_INTERVAL = 0.05
#: requests each command service keeps until it serves them (the ROS default, 10, dropped
#: 87 of 100 asynchronous calls unanswered: the reader's history overwrote them while one
#: call waited for its sample); beyond the loop's own bound a call is refused, not dropped
SERVICE_QUEUE_DEPTH = 1000
SERVICE_QOS = QoSProfile(depth=SERVICE_QUEUE_DEPTH, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: s, Python's GIL switch interval in this process (default 5 ms): the longest the loop
#: thread waits for the GIL while another thread of the node runs Python code
GIL_SWITCH_INTERVAL = 2e-4


def _load_reference_table(path: str) -> tuple[list[float], list[float]] | None:
    if not path:
        return None
    from ..sim.signals import read_signal_csv
    signal = read_signal_csv(path, 'force')
    return [float(t) for t in signal.t], [float(v) for v in signal.values]


class ControllerNode(ManagedNode):
    """The force controller (see the module docstring)."""

    def __init__(self, **kwargs):
        # the parameter services: from self.params_server's thread (module docstring)
        super().__init__('controller', start_parameter_services=False, **kwargs)
        self._param_lock = threading.RLock()    # one set_parameters at a time
        sys.setswitchinterval(GIL_SWITCH_INTERVAL)
        where = self.get_name()
        self.ctrl_specs = controller_parameter_specs()
        self.grasp_specs = grasp_parameter_specs()
        self.specs = list(NODE_SPECS) + self.ctrl_specs + self.grasp_specs
        values = declare_params(self, self.specs)
        self.node_params = {s.name: values[s.name] for s in NODE_SPECS}
        grasp_params = {s.name: values[s.name] for s in self.grasp_specs}
        self.mode = self.node_params['clock_mode']
        reference_table = _load_reference_table(self.node_params['reference_file'])
        try:
            # an earlier run's design of the same params from the cache (no
            # python-control import then: ~2 s of a cold start)
            design = cached_design({s.name: values[s.name] for s in self.ctrl_specs}, where)
        except SynthesisError as exc:         # a bad params file: exit 2, one line
            raise InputError(f'{where}: {one_line(exc)}') from None
        self.sequencer = self._make_sequencer(grasp_params, design.dt)
        self.matcher = (matcher_from_params(self.sequencer.params, design.params)
                        if self.sequencer is not None else None)
        self.controller = design.controller()
        _warm_up(design)
        self.scheme = _scheme()
        self.worker = (InProcessDesigner() if self.scheme == 'design-in-thread'
                       else DesignWorker())    # idle until the first retune
        gate = os.environ.get(DESIGN_GATE_ENV, '').strip()
        if gate:
            self.worker = _GatedDesigner(self.worker, gate)
            self.get_logger().warning(f'{DESIGN_GATE_ENV} set: every re-design waits for '
                                      f'{gate} (a test hook)')
        #: the parameter transaction: the controller's and the grasp's parameters in force
        self.tx = ParameterTransaction(
            design, self.controller, designer=self.worker, sequencer=self.sequencer,
            grasp_params=grasp_params, matcher=self.matcher, where=where,
            submit=lambda command, value: self.loop.submit(command, value,
                                                           need_active=False))
        self.tx.check()                       # grasp.max_force <= max_force, or exit 2

        self.diagnostics_pub = self.create_publisher(DiagnosticArray,
                                                     contract.DIAGNOSTICS.name, 10)
        self._diag_event = threading.Event()
        self._diag_stop = threading.Event()
        self._diag_lock = threading.Lock()
        self._timing_total = (0, 0, 0)         # (steps, step ns, callback ns) at last msg

        topics = {key: self.resolve_topic_name(topic.name) for key, topic in (
            ('force', contract.FORCE), ('reference', contract.FORCE_REFERENCE),
            ('voltage', contract.VOLTAGE), ('clock', contract.CLOCK),
            ('finger_reference', contract.FINGER_REFERENCE),
            ('phase', contract.GRASP_PHASE), ('result', contract.GRASP_RESULT),
            ('deflection', contract.DEFLECTION), ('finger_position', contract.FINGER_POSITION))}
        self.loop = ControlLoop(
            name=contract.loop_node_name(self.get_name()), namespace=self.get_namespace(),
            topics=topics, controller=self.controller, mode=self.mode,
            sensor_timeout=self.node_params['sensor_timeout'],
            reference=self.node_params['reference'], enabled=self.node_params['enabled'],
            start_subscribers=self.node_params['start_subscribers'],
            start_force_subscribers=self.node_params['start_force_subscribers'],
            start_grace=self.node_params['start_grace'],
            sequencer=self.sequencer, notify=self._diag_event.set, context=self.context,
            matcher=self.matcher, supervisor_params=self.node_params)
        self._notes_logged = 0
        self._trip_logged = None
        self.loop.reference_table = reference_table
        inner = add_param_validator(self, self.specs, self._apply_changes,
                                    refused=self._count_refusal)
        self.remove_on_set_parameters_callback(inner)
        self.add_on_set_parameters_callback(lambda params: self._count_result(inner(params)))
        self.enable_srv = self.create_service(SetBool, contract.ENABLE_SERVICE,
                                              self._on_enable, qos_profile=SERVICE_QOS)
        self.grasp_srv = self.create_service(Trigger, contract.GRASP_SERVICE,
                                             lambda req, res: self._trigger('grasp', res),
                                             qos_profile=SERVICE_QOS)
        self.release_srv = self.create_service(Trigger, contract.RELEASE_SERVICE,
                                               lambda req, res: self._trigger('release', res),
                                               qos_profile=SERVICE_QOS)
        self._clock_shared = self.mode == 'lockstep' and self._share_clock_subscription()
        self._by_name = {spec.name: spec for spec in self.specs}
        self.params_server = ParameterServer(self, self._preparation)
        self.init_lifecycle()
        self.loop.active = self.lifecycle_active
        if self.scheme != 'one-executor':        # else run_nodes spins it with this node
            self.loop.start()
        self._diag_thread = threading.Thread(target=self._diagnostics_loop,
                                             name='controller-diagnostics', daemon=True)
        self._diag_thread.start()
        self.params_server.start()
        d = self.design
        self.get_logger().info(
            f'controller ready: {d.kind}, gamma {d.summary["gamma"]:.4f}, order '
            f'{d.summary["order_full"]} -> {d.summary["order_implemented"]}, '
            f'{d.loop_rate:g} Hz, {self.mode}, voltage on {topics["voltage"]}'
            + ('' if self.scheme == SCHEMES[0] else f' (scheme {self.scheme})'))
        for message in d.warnings:
            self.get_logger().warning(message)

    def _make_sequencer(self, grasp: dict, dt: float) -> GraspSequencer | None:
        """The grasp sequence (``grasp.enabled``), at the controller's sample period."""
        if not (grasp[GRASP_PREFIX + 'enabled'] or grasp[GRASP_PREFIX + 'commanded']):
            return None
        if self.mode != 'lockstep':
            raise InputError(f'{self.get_name()}: grasp.enabled: the grasp sequence runs in '
                             f'lockstep only (clock_mode is {self.mode!r})')
        return GraspSequencer(grasp, dt, where=self.get_name())

    def _share_clock_subscription(self) -> bool:
        """With ``use_sim_time``, rclpy's TimeSource subscribes this node to /clock and
        runs a Python callback per sample in the parameter thread, which cost 25-30 % of
        the lockstep rate (GIL; bench/bench_controller_node.py). The loop already reads
        /clock: drop the TimeSource's subscription and set this node's clock from the
        loop's (:meth:`_sync_clock`, with every diagnostics message). Returns whether it
        did (rclpy internals: on any surprise it keeps rclpy's own subscription)."""
        source = getattr(self, '_time_source', None)
        sub = getattr(source, '_clock_sub', None)
        if sub is None:
            return False
        try:
            self.destroy_subscription(sub)
            source._clock_sub = None
        except Exception:  # noqa: BLE001 - keep rclpy's behaviour
            return False
        return True

    def _sync_clock(self) -> None:
        """This node's ROS clock to the latest /clock the loop saw (shared subscription)."""
        t = self.loop.clock_ns
        clock = self.get_clock()
        if not self._clock_shared or t is None or not clock.ros_time_is_active:
            return
        from rclpy.clock_type import ClockType
        from rclpy.time import Time
        now = Time(nanoseconds=t, clock_type=ClockType.ROS_TIME)
        self._time_source._last_time_set = now
        clock.set_ros_time_override(now)

    # --- parameters -------------------------------------------------------------------
    def set_parameters(self, parameter_list):
        """rclpy's, one call at a time (the parameter server's thread, ``~/enable``)."""
        with self._param_lock:
            return super().set_parameters(parameter_list)

    def set_parameters_atomically(self, parameter_list):
        """rclpy's, one call at a time (the parameter server's thread, ``~/enable``)."""
        with self._param_lock:
            return super().set_parameters_atomically(parameter_list)

    def _preparation(self, params: list[Parameter]):
        """For :class:`ParameterServer`: the re-design of a request that needs one (run
        in a worker thread before the request is served), else None (served at once).
        A request that fails its checks needs none: serving it refuses it."""
        try:
            changes = coerced_changes(self._by_name, params, self.get_name())
        except InputError:
            return None
        ctrl, grasp, _ = self.tx.split({k: v for k, v in changes.items()
                                        if k not in NODE_NAMES})
        if not self.tx.needs_design(ctrl):
            return None
        self._diag_event.set()
        return lambda: self.tx.prepare(ctrl, grasp)

    def _apply_changes(self, changes: dict) -> None:
        """Validate and apply one batch of parameter changes, all or nothing: the
        controller's and the grasp's through :class:`ParameterTransaction` (limits in
        force from the next sample, re-designs swapped in), then the node's own.

        Runs in the parameter server's thread (:class:`ParameterServer`), which has
        prepared a re-design first (:meth:`_preparation`), so that a re-design blocks
        neither the loop nor the other parameter requests (or in ``~/enable``'s thread:
        ``enabled``, never a re-design); one batch at a time (:meth:`set_parameters`).
        """
        where = self.get_name()
        node_changes = {k: v for k, v in changes.items()
                        if k in NODE_NAMES and v != self.node_params[k]}
        ctrl_changes, grasp_changes, _ = self.tx.split(
            {k: v for k, v in changes.items() if k not in NODE_NAMES})
        if not node_changes and not ctrl_changes and not grasp_changes:
            return
        if 'clock_mode' in node_changes:
            raise InputError(f'{where}: clock_mode: cannot change while running (restart '
                             f'the node), got {node_changes["clock_mode"]!r}')
        table = self.loop.reference_table
        if 'reference_file' in node_changes:
            table = _load_reference_table(node_changes['reference_file'])
        self._diag_event.set()
        try:
            outcome = self.tx.apply(ctrl_changes, grasp_changes)   # or InputError
        finally:
            self._diag_event.set()
        # --- from here on nothing can fail: commit ---------------------------------
        log = self.get_logger()
        for message in outcome.messages:
            log.info(message)
        if ctrl_changes:
            log.info(f'retune {self.tx.last}')
            for message in outcome.warnings:
                log.warning(message)
            if outcome.rate_changed and self.mode == 'wall':
                dt = self.tx.design.dt
                self.loop.post(lambda: self.loop.set_period(dt))
        loop = self.loop
        if 'sensor_timeout' in node_changes:
            loop.sensor_timeout_ns = int(round(node_changes['sensor_timeout'] * 1e9))
        if 'reference' in node_changes:
            loop.reference = float(node_changes['reference'])
        if 'reference_file' in node_changes:
            loop.reference_table = table
        supervisor = {k: v for k, v in node_changes.items()
                      if k.startswith(SUPERVISOR_PREFIX)}
        if supervisor:
            loop.sup.configure(supervisor, where)       # in force from the next sample
        if 'start_subscribers' in node_changes:
            loop.gate.subscribers = int(node_changes['start_subscribers'])
        if 'enabled' in node_changes:
            enabled = bool(node_changes['enabled'])
            loop.post(lambda: loop.set_enabled(enabled))
        self.node_params.update(node_changes)
        self._diag_event.set()
        log.info('parameters changed: ' + ', '.join(
            f'{k}={v!r}' for k, v in {**node_changes, **ctrl_changes,
                                      **grasp_changes}.items()))

    @property
    def design(self) -> DesignResult:
        """The running design (its params: the controller parameters in force)."""
        return self.tx.design

    @property
    def ctrl_params(self) -> dict:
        return self.tx.ctrl_params

    @property
    def retunes_accepted(self) -> int:
        return self.tx.accepted

    @property
    def retunes_refused(self) -> int:
        return self.tx.refused

    @property
    def last_retune(self) -> str:
        return self.tx.last

    @property
    def last_retune_s(self) -> float:
        return self.tx.last_s

    @property
    def retuning(self) -> str:
        return self.tx.retuning

    def _trigger(self, command: str, response):
        """``~/grasp``, ``~/release``: the command at the next sample, or the reason not."""
        ok, message = self.loop.submit(command)
        response.success = bool(ok)
        response.message = message
        if ok:
            self.get_logger().info(f'{command}: {message}')
        else:
            self.get_logger().warning(f'{command} refused: {message}')
        return response

    # --- lifecycle --------------------------------------------------------------------
    def _lifecycle_configure(self) -> str:
        """The design was made (and checked) at start."""
        return ''

    def _lifecycle_activate(self) -> str:
        self.loop.active = True
        self._diag_event.set()
        return ''

    def _lifecycle_deactivate(self) -> str:
        self.loop.deactivate('controller deactivated')
        self._diag_event.set()
        return ''

    def _lifecycle_cleanup(self) -> str:
        """Nothing to undo. The grasp sequence keeps its sample count, grasp numbers and
        results (a reset would number grasps from 1 again on ``grasp/result`` and break
        the run's (sample, command) log); a grasp starts again from ``aborted``."""
        return ''

    def _count_result(self, result: SetParametersResult) -> SetParametersResult:
        """Every refusal (a bad value included) counts and shows on /diagnostics."""
        if not result.successful:
            self._count_refusal(result.reason)
        return result

    def _count_refusal(self, reason: str) -> None:
        """A refused change: by the node's check (:meth:`_count_result`) or by rclpy's type
        check before it (a string for a float: seen in the pre-set callback)."""
        self.tx.count_refusal(reason)
        self._diag_event.set()

    def _on_enable(self, request, response):
        """``~/enable``: the ``enabled`` parameter, through the same validation; true
        also clears a trip of the safety envelope."""
        if request.data and self.loop.trip is not None:
            self.loop.post(lambda: self.loop.set_enabled(True))
        result: SetParametersResult = self.set_parameters(
            [Parameter('enabled', value=bool(request.data))])[0]
        response.success = bool(result.successful)
        if result.successful:
            response.message = (f'enabled: publishing {contract.VOLTAGE}' if request.data
                                else f'disabled: {contract.VOLTAGE} handed over (nothing '
                                     'published)')
        else:
            response.message = result.reason
        return response

    # --- diagnostics ------------------------------------------------------------------
    def _diagnostics_loop(self) -> None:
        """Own thread: periodic messages, and soon after each change the loop reports."""
        while not self._diag_stop.is_set():
            rate = self.node_params['diagnostics_rate']
            self._diag_event.wait(1.0 / rate if rate > 0 else 1.0)
            if self._diag_stop.is_set():
                return
            if not self._diag_event.is_set() and rate <= 0:
                continue
            self._diag_event.clear()
            notes = self.loop.sup.notes
            while self._notes_logged < len(notes):        # said once each
                self.get_logger().warning(f'force sensor: {notes[self._notes_logged]}')
                self._notes_logged += 1
            trip = self.loop.trip
            if trip is not self._trip_logged:
                self._trip_logged = trip
                if trip is not None:
                    self.get_logger().error(f'tripped at sample {trip["sample"]}: '
                                            f'{trip["reason"]} (~/enable true resumes)')
            try:
                self.publish_diagnostics()
            except Exception as exc:  # noqa: BLE001 - context going down at shutdown
                if self.context.ok():
                    self.get_logger().error(f'diagnostics failed: {one_line(exc)}')
            self._diag_stop.wait(DIAGNOSTICS_MIN_INTERVAL)

    def loop_status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) of the force loop."""
        loop, ctrl = self.loop, self.controller
        trip = loop.trip
        timing = loop.timing()
        with self._diag_lock:
            steps0, step0, cb0 = self._timing_total
            steps = timing['timed_steps'] - steps0
            self._timing_total = (timing['timed_steps'], timing['step_ns_sum'],
                                  timing['callback_ns_sum'])
        dt = ctrl.dt
        period = loop.sample_period_ns * 1e-9
        mismatch = (self.mode == 'lockstep' and period > 0
                    and abs(period - dt) > 1e-3 * dt)
        publishers = self.count_publishers(loop.topics['voltage'])
        others = publishers - (1 if loop.voltage_pub is not None else 0)
        values: dict[str, Any] = {
            'clock_mode': self.mode, 'enabled': loop.enabled,
            'sensor_status': loop.sensor_state, 'sensor_reason': loop.sensor_reason,
            'samples': loop.samples, 'voltages_published': loop.answers,
            'answered_on_clock': loop.clock_answers, 'not_answered_twice': loop.unanswered,
            'clock_subscribed': loop.clock_watch.sub is not None,
            'clock_subscriptions': loop.clock_watch.subscriptions,
            'invalid_samples': loop.nan_samples, 'sensor_timeouts': loop.sensor_timeouts,
            'sensor_resumes': loop.resumes,
            'force_foreign': loop.force_source.ignored,
            'force_foreign_publishers': loop.force_source.describe_foreign(),
            'voltage_V': ctrl.voltage, 'unsaturated_voltage_V': ctrl.unsaturated_voltage,
            'saturated': ctrl.saturated, 'saturated_samples': loop.saturated_samples,
            'reference_N': ctrl.reference, 'reference_requested_N': loop.reference,
            'reference_source': ('grasp' if self.sequencer is not None else 'file'
                                 if loop.reference_table is not None else 'topic/param'),
            'reference_clamped': ctrl.reference_clamped,
            'reference_clamped_samples': loop.clamped_samples,
            'references_received': loop.references_received,
            'references_rejected': loop.references_rejected,
            'max_force_N': ctrl.max_force, 'safe_voltage_V': ctrl.safe_voltage,
            'tripped': trip is not None,
            'trip_reason': trip['reason'] if trip else '',
            'trip_force_N': trip['force_N'] if trip else 0.0,
            'trip_sample': trip['sample'] if trip else -1,
            'trip_stamp_ns': loop.trip_stamp_ns if trip else -1,
            'voltage_min_V': ctrl.voltage_min, 'voltage_max_V': ctrl.voltage_max,
            'swaps': ctrl.swaps, 'last_swap_sample': loop.last_swap_sample,
            'last_swap_stamp_ns': loop.last_swap_stamp_ns,
            'controller_dt_s': dt, 'sample_period_s': period,
            'sensor_timeout_s': loop.sensor_timeout_ns * 1e-9,
            'ticks': loop.ticks, 'voltage_publishers_other': others,
            'grasp_phase': loop.grasp.phase or 'off',
            'grasp_reason': self.sequencer.reason if self.sequencer is not None else '',
            'step_us_mean': (timing['step_ns_sum'] - step0) / steps / 1e3 if steps else 0.0,
            'step_us_max': timing['step_us_max'],
            'callback_us_mean': ((timing['callback_ns_sum'] - cb0) / steps / 1e3
                                 if steps else 0.0),
            'callback_us_max': timing['callback_us_max'],
            'timed_steps_total': timing['timed_steps'],
            'step_ns_total': timing['step_ns_sum'],
            'callback_ns_total': timing['callback_ns_sum'],
            'publish_ns_total': timing['publish_ns_sum'],
            **loop.sup.status(),
        }
        if trip is not None:
            return DiagnosticStatus.ERROR, (f'tripped at sample {trip["sample"]}: '
                                            f'{trip["reason"]} (~/enable true '
                                            f'resumes)'), values
        if loop.sensor_state == 'timeout' and loop.enabled:
            return DiagnosticStatus.ERROR, f'force sensor: {loop.sensor_reason}', values
        warn = []
        if not loop.enabled:
            warn.append(f'disabled: {contract.VOLTAGE} handed over, nothing published')
        if loop.sensor_state == 'waiting':
            warn.append('waiting for the first force sample')
        elif loop.sensor_state == 'invalid':
            warn.append(f'force sensor: {loop.sensor_reason}')
        if loop.sup.last_refusal:
            warn.append(f'{sum(loop.sup.refused.values())} {loop.sup.last_refusal}')
        warn.extend(f'force sensor: {note}' for note in loop.sup.notes)
        if loop.force_source.ignored:
            warn.append(f'{loop.force_source.ignored} force samples from another publisher '
                        f'ignored ({loop.force_source.describe_foreign()})')
        if ctrl.saturated:
            warn.append(f'voltage saturated at {ctrl.voltage:g} V')
        if ctrl.reference_clamped:
            warn.append(f'reference clamped to {ctrl.reference:g} N (max_force '
                        f'{ctrl.max_force:g} N)')
        if mismatch:
            warn.append(f'force samples every {period:g} s, controller designed for '
                        f'{dt:g} s: set loop_rate to the sample rate')
        if loop.enabled and others > 0:
            warn.append(f'{others} other publisher(s) on {loop.topics["voltage"]}: two '
                        f'nodes drive the piezo')
        if warn:
            return DiagnosticStatus.WARN, '; '.join(warn), values
        return DiagnosticStatus.OK, 'running', values

    def design_status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) of the running design and the retunes."""
        d = self.design
        s = d.summary
        step = s.get('step', {})
        values = {'design': d.kind, 'gamma': s['gamma'], 'gamma_reduced': s['gamma_reduced'],
                  'order_full': s['order_full'], 'order_reduced': s['order_reduced'],
                  'order_implemented': s['order_implemented'], 'loop_rate_hz': d.loop_rate,
                  'settling_time_s': step.get('settling_time_s'),
                  'overshoot': step.get('overshoot'), 'static_error': step.get('static_error'),
                  'design_time_s': d.seconds, 'retunes_accepted': self.retunes_accepted,
                  'retunes_refused': self.retunes_refused, 'last_retune': self.last_retune,
                  'last_retune_s': self.last_retune_s, 'retuning': self.retuning,
                  'designer_pid': self.worker.pid, 'warnings': ' | '.join(d.warnings)}
        message = (f'{d.kind}: gamma {s["gamma"]:.4f}, order {s["order_full"]} -> '
                   f'{s["order_implemented"]}, {d.loop_rate:g} Hz')
        if self.retuning:
            message += f'; re-designing ({self.retuning})'
        if d.warnings:
            return DiagnosticStatus.WARN, message + '; ' + d.warnings[0], values
        return DiagnosticStatus.OK, message, values

    def grasp_status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) of the grasp sequence: phase, the last outcome."""
        import json
        seq = self.sequencer
        results = list(seq.results)
        last = results[-1] if results else None
        lowered = seq.setpoint_lowered
        note = seq.setpoint_note
        values = {'phase': seq.phase, 'reason': seq.reason, 'commanded': seq.commanded,
                  'active': self.loop.active, 'grasps': seq.grasps,
                  'results': len(results), 'setpoint_N': seq.setpoint,
                  'setpoint_requested_N': lowered[0] if lowered else seq.setpoint,
                  'setpoint_note': note, 'max_force_N': seq.max_force,
                  'last_result': json.dumps(last, default=str) if last else ''}
        message = f'phase {seq.phase}' + (f' ({seq.reason})' if seq.reason else '')
        if last is not None:
            message += f'; grasp {last["grasp"]}: {last["outcome"]}'
        if note:
            message += f'; set-point lowered: {note}'
        if not self.loop.active:
            return DiagnosticStatus.WARN, 'inactive: safe voltage, finger held; ' + message, \
                values
        if seq.phase == 'aborted' or note:
            return DiagnosticStatus.WARN, message, values
        return DiagnosticStatus.OK, message, values

    def publish_diagnostics(self) -> None:
        self._sync_clock()
        array = DiagnosticArray()
        stamp = self.loop.last_stamp_ns if self.mode == 'lockstep' else None
        if stamp is not None:
            array.header.stamp.sec, array.header.stamp.nanosec = divmod(stamp,
                                                                        1_000_000_000)
        else:
            array.header.stamp = self.get_clock().now().to_msg()
        parts = [('force loop', self.loop_status()), ('design', self.design_status())]
        if self.sequencer is not None:
            parts.append(('grasp', self.grasp_status()))
        for suffix, (level, message, values) in parts:
            status = DiagnosticStatus()
            status.level = level
            status.name = f'{self.get_name()}: {suffix}'
            status.message = message
            status.hardware_id = self.get_fully_qualified_name()
            status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
            array.status.append(status)
        self.diagnostics_pub.publish(array)

    # --- shutdown ---------------------------------------------------------------------
    def _stop_threads(self) -> None:
        self._diag_stop.set()
        self._diag_event.set()
        if self._diag_thread.is_alive() and self._diag_thread is not threading.current_thread():
            self._diag_thread.join(5.0)
        self.loop.stop()

    def on_shutdown(self) -> None:
        """Stop the loop, final diagnostics (delivered before exit), a summary line."""
        self._stop_threads()
        publish_final_diagnostics(self)
        loop = self.loop
        self.get_logger().info(
            f'stopped after {loop.samples} force samples: {loop.answers} voltages '
            f'published ({loop.clock_answers} on /clock), {loop.nan_samples} invalid '
            f'samples, {loop.sensor_timeouts} sensor timeouts, {self.controller.swaps} '
            f'swaps, retunes {self.retunes_accepted} accepted / {self.retunes_refused} '
            f'refused')

    def destroy_node(self):
        self._stop_threads()
        self.params_server.stop()
        self.worker.close()
        try:
            self.loop.destroy_node()
        except Exception:  # noqa: BLE001 - already destroyed
            pass
        return super().destroy_node()


def _warm_up(design: DesignResult) -> None:
    """Run the step kernel's paths once on a scratch controller: the first call of the
    numba kernel loads it from the cache (~0.1 s), which must not hit sample 0."""
    scratch = design.controller()
    for force in (0.0, math.nan, 0.0):
        scratch.step(force, 0.0)
    scratch.hold()
    scratch.step(0.0, 0.0)


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def main(args=None) -> int:
    if os.environ.get(SCHEME_ENV, '').strip() == 'one-executor':
        made: list[ControllerNode] = []

        def controller() -> ControllerNode:
            made.append(ControllerNode())
            return made[0]
        return run_nodes([controller, lambda: made[0].loop], args)
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
