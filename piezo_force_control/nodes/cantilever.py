"""``cantilever``: the simulated force cantilever as a ROS 2 node (a thin adapter of
:class:`~piezo_force_control.physics.CantileverPlant`).

Topics (relative names, so a namespace or remap moves them):

- subscribes ``cantilever/voltage`` (std_msgs/Float64, V) and the finger: with
  ``paired_finger`` (the gripper: the finger's tip simulated here, with the object)
  ``finger/actuation`` (std_msgs/Float64, m: the finger piezo's psi_f), else
  ``finger/position`` (std_msgs/Float64, m: where the object's far side is); with
  ``finger`` in ``lockstep_inputs`` each step waits for it;
- subscribes ``cantilever/tip_load`` (std_msgs/Float64, N): an external load at the tip
  (the weight test of the identification), latest finite value held, default 0; it is
  not a lockstep input (send it before the voltage it should accompany);
- publishes ``cantilever/force`` (geometry_msgs/WrenchStamped: Fm on ``wrench.force.x``,
  N; ``header.stamp`` = sample time), ``cantilever/deflection`` (std_msgs/Float64, m),
  with ``paired_finger`` ``finger/position`` (std_msgs/Float64, m: the finger's tip),
  ``/clock`` (rosgraph_msgs/Clock, lockstep only) and ``/diagnostics``.

Clock modes (``clock_mode``):

``lockstep``
    Sim time. Sample k (time t_k) goes out as /clock, deflection, finger tip (paired),
    force, in that order (/clock first: a recorder logs what follows at t_k; force last:
    a reader that answers the force has the rest of the same sample already); then the
    node waits for the voltage answering it, u_k (and the finger's psi_f,k), steps the
    plant over [t_k, t_k + T) and publishes sample k+1. If u_k has not come within
    ``lockstep_timeout`` (wall s), it steps with the last valid voltage ("missing"). A
    voltage sent (DDS source time) before the sample it would answer was published
    answers an earlier sample: it is dropped ("late"). The run starts when a voltage
    publisher and a force (or deflection) subscriber are matched, or after
    ``start_timeout``; not while two instances of one driver (two controllers of the
    same name) or another node of this one's name are in the graph (another gripper on
    the same names). Then only the first instance that sends drives the piezo, any other
    is ignored and named (node, GID, PID: :class:`~._drivers.DriverFilter`); after
    ``start_timeout`` beside another gripper it exits 1 with the reason. The samples are
    then exactly those of ``CantileverPlant.simulate`` for the same voltages and seed,
    whatever the machine load.
``wall``
    Wall clock: samples at ``sample_rate`` (produced in ticks of at least 1 ms, each
    stamped with its own sample time), using the latest voltage.

The plant's own guard (the simulated amplifier's protection, whoever drives it): while
the last measured force is beyond ``±max_force`` (N, default 0.05: well above any grasp
and the controller's own envelope), the plant steps with the safe voltage 0 V instead
of the commanded one; such steps are counted (``guard_steps``, with the first one's
time and force) and named on /diagnostics (WARN).

A NaN/inf voltage is refused and counted; the last valid voltage is held (in lockstep it
still answers its sample). ``duration`` > 0 ends the node after that much sim time
(``round(duration · sample_rate)`` samples and voltages). Counters go to /diagnostics
(1 Hz and at shutdown) and to the log at shutdown. Parameters (the plant's, from
``config/cantilever.yaml``) can be changed while running; an invalid change is refused with
the reason and the node runs on with the old values.
"""
from __future__ import annotations

import math
import os
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from .. import contract
from ..errors import InputError
from ..physics import NODE_SPECS, CantileverPlant
from ._lifecycle import ManagedNode
from ._params import CLOCK_MODES, AdapterParams
from ..fastdds import gid_of_process, gid_pid
from ._attributed import AttributedSubscription, attribution_available, gid_text
from ._drivers import DriverFilter, publishers_of
from ._wire import DATA_QOS, OUTPUT_QOS, CdrTemplate, float64_from_cdr
from ._running import diagnostics_array, publish_final_diagnostics, request_shutdown, run_node

__all__ = ['CantileverNode', 'main', 'CLOCK_MODES', 'LOCKSTEP_INPUTS']

LOCKSTEP_INPUTS = ('voltage', 'finger')
#: shortest wall-mode timer period, s (Python timers cannot tick at 10 kHz)
WALL_TICK = 1e-3
#: most samples a wall-mode tick produces to catch up; beyond, samples are skipped
WALL_MAX_CATCH_UP = 200


def _set_data(msg, value) -> None:
    msg.data = value


def _set_clock_sec(msg, value) -> None:
    msg.clock.sec = value


def _set_clock_nanosec(msg, value) -> None:
    msg.clock.nanosec = value


def _set_stamp_sec(msg, value) -> None:
    msg.header.stamp.sec = value


def _set_stamp_nanosec(msg, value) -> None:
    msg.header.stamp.nanosec = value


def _set_force_x(msg, value) -> None:
    msg.wrench.force.x = value


def _force_packer(frame_id: str):
    """``pack(sec, nanosec, fx) -> bytes``: a serialized force sample in ``frame_id``."""
    msg = WrenchStamped()
    msg.header.frame_id = frame_id
    template = CdrTemplate(msg, {'sec': ('i', _set_stamp_sec),
                                 'nanosec': ('I', _set_stamp_nanosec),
                                 'fx': ('d', _set_force_x)})
    return template.packer('sec', 'nanosec', 'fx')


class _Input:
    """One lockstep input (voltage, finger position): last valid value and counters."""

    def __init__(self, name: str, initial: float):
        self.name = name
        self.value = initial      # last valid value, held on timeouts and NaN
        self.ready = False        # an answer to the current sample has arrived
        self.awaited = False      # in lockstep_inputs: a lockstep step waits for it
        self.received = 0
        self.rejected = 0         # NaN/inf
        self.late = 0             # sent before the sample it could answer
        self.missing = 0          # steps taken without an answer (timeout)


class CantileverNode(ManagedNode):
    """The simulated force cantilever (see the module docstring); managed
    (:mod:`~piezo_force_control.nodes._lifecycle`): it starts and steps only while active."""

    def __init__(self, **kwargs):
        super().__init__('cantilever', **kwargs)
        self.params = AdapterParams(self, NODE_SPECS, CantileverPlant.parameter_specs(),
                                    self._check_node_params)
        self.mode = self.params.mode
        self.plant = CantileverPlant.from_params(self.params.core, where=self.get_name())
        CantileverPlant.warm_up(self.params.core)   # (the node's own plant untouched)
        self.params.watch(self._reconfigure_plant, self._changed)

        self.inputs = {'voltage': _Input('voltage', 0.0),
                       'finger': _Input('finger', 0.0)}
        self._awaited_inputs: tuple[_Input, ...] = ()
        self._steps_wanted: int | None = None
        self._refresh()
        self.steps = 0                 # plant steps taken
        self.published = 0             # samples published
        self.extra_voltages = 0        # voltages after the run ended
        self.skipped_samples = 0       # wall mode: samples not produced in time
        self.tip_load = 0.0            # N, external tip load (latest finite value)
        self.tip_loads_received = 0
        self.tip_loads_rejected = 0
        self.last_force = 0.0          # N, the force of the sample last published
        self.guard_steps = 0           # steps with 0 V: |last_force| > max_force
        self.guard_first = ''          # the first one: time and force
        self.started = False
        self.finished = False
        self._wait_start = 0.0         # monotonic s: when the current sample went out
        self._sent_ns = 0              # realtime ns: when the current sample went out
        self._wall_start = 0.0

        # Serialized once, patched per sample: ~5x cheaper publishing than messages.
        self._pack_force = _force_packer(self.params.node['frame_id'])
        self._pack_deflection = CdrTemplate(Float64(), {'data': ('d', _set_data)}).packer(
            'data')
        self._pack_clock = CdrTemplate(Clock(), {'sec': ('i', _set_clock_sec),
                                                 'nanosec': ('I', _set_clock_nanosec)}
                                       ).packer('sec', 'nanosec')
        self.force_pub = self.create_publisher(WrenchStamped, contract.FORCE.name, OUTPUT_QOS)
        self.deflection_pub = self.create_publisher(Float64, contract.DEFLECTION.name,
                                                    OUTPUT_QOS)
        self.clock_pub = (self.create_publisher(Clock, contract.CLOCK.name, OUTPUT_QOS)
                          if self.mode == 'lockstep' else None)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray,
                                                     contract.DIAGNOSTICS.name, 10)
        # one driver of the piezo: voltages attributed to their publisher (GID)
        self.drivers = DriverFilter(self, self.params.node['voltage_drivers'])
        unattributed = '' if self.drivers.any else attribution_available()
        if unattributed:
            self.get_logger().warning(
                f'{contract.VOLTAGE.name}: publishers cannot be told apart here '
                f'({unattributed}): any publisher drives the piezo')
        self.voltage_sub = self._command_subscription(
            contract.VOLTAGE.name, self.drivers, self._on_voltage,
            filtered=not (self.drivers.any or unattributed))
        # the gripper: the finger's tip is simulated here; only the finger node drives it
        self.paired = self.plant.paired
        finger_topic = contract.FINGER_ACTUATION if self.paired else contract.FINGER_POSITION
        self.finger_drivers = DriverFilter(self, self.params.node['finger_drivers'],
                                           contract.FINGER_ACTUATION, 'the finger',
                                           'actuations')
        self._finger_filtered = self.paired and not (self.finger_drivers.any or
                                                      attribution_available())
        self.finger_sub = self._command_subscription(finger_topic.name, self.finger_drivers,
                                                     self._on_finger, self._finger_filtered)
        self.finger_tip_pub = (self.create_publisher(Float64, contract.FINGER_POSITION.name,
                                                     OUTPUT_QOS) if self.paired else None)
        self.tip_load_sub = self.create_subscription(Float64, contract.TIP_LOAD.name,
                                                     self._on_tip_load, DATA_QOS, raw=True)

        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._created = time.monotonic()
        self._blocked = ''              # why the start waits: another gripper
        self._blocked_logged = False
        self._timer = None
        self._start_timer = self._steady_timer(0.005, self._try_start)
        self._diag_timer = self._steady_timer(1.0, self.publish_diagnostics)
        self.init_lifecycle()
        self.get_logger().info(
            f'cantilever ready: {self.mode}, {self.plant.params["sample_rate"]:g} Hz, '
            f'object {self.plant.params["object.preset"]}, seed {self.plant.seed}')

    def _command_subscription(self, topic: str, drivers: DriverFilter, callback,
                              filtered: bool):
        """The subscription of a topic that drives the plant (``callback(data, sent_ns)``):
        ``filtered``, each message attributed to its publisher's GID and passed on only
        from ``drivers``; else a plain one (``['*']``, or GIDs unreadable here: any
        publisher, and faster)."""
        if not filtered:
            return self.create_subscription(Float64, topic, callback, DATA_QOS, raw=True)
        accepts = drivers.accepts

        def attributed(data: bytes, gid: bytes, sent_ns: int) -> None:
            if accepts(gid):
                callback(data, sent_ns)
        return AttributedSubscription(self, Float64, topic, DATA_QOS, attributed)

    def _steady_timer(self, period: float, callback):
        """A timer on the steady clock: this node owns /clock, and with use_sim_time its
        own ROS clock would only advance when it steps."""
        return self.create_timer(period, callback, clock=self._steady)

    # --- parameters -------------------------------------------------------------------
    def _check_node_params(self, params: dict) -> None:
        where = self.get_name()
        inputs = params['lockstep_inputs']
        if not inputs or any(name not in LOCKSTEP_INPUTS for name in inputs):
            raise InputError(f'{where}: lockstep_inputs: must be a non-empty subset of '
                             f'{", ".join(LOCKSTEP_INPUTS)}, got {inputs!r}')

    def _reconfigure_plant(self, changes: dict) -> None:
        if 'paired_finger.enabled' in changes and \
                bool(changes['paired_finger.enabled']) != self.paired:
            raise InputError(f'{self.get_name()}: paired_finger.enabled: fixed while running '
                             f'(it chooses the finger\'s topics)')
        old_rate = self.plant.params['sample_rate']
        self.plant.reconfigure(changes, where=self.get_name())   # or InputError
        if self.mode == 'wall' and self._timer is not None and \
                self.plant.params['sample_rate'] != old_rate:
            self._restart_wall_timer()

    def _changed(self, old: dict, node_changes: dict) -> None:
        if self.params.node['frame_id'] != old['frame_id']:
            self._pack_force = _force_packer(self.params.node['frame_id'])
        self._refresh()

    def _refresh(self) -> None:
        """What the hot path reads, from the current parameters: the awaited inputs, the
        number of steps wanted (``duration``) and the piezo's drivers."""
        if hasattr(self, 'drivers'):
            self.drivers.set_drivers(self.params.node['voltage_drivers'])
        if hasattr(self, 'finger_drivers'):
            self.finger_drivers.set_drivers(self.params.node['finger_drivers'])
        names = self.params.node['lockstep_inputs']
        for item in self.inputs.values():
            item.awaited = item.name in names
        self._awaited_inputs = tuple(self.inputs[name] for name in names)
        duration = self.params.node['duration']
        self._steps_wanted = (max(1, int(round(duration * self.plant.params['sample_rate'])))
                              if duration > 0 else None)

    # --- start ------------------------------------------------------------------------
    def _matched(self) -> bool:
        """A driver's voltage publisher (and, paired and awaited, the finger's) is in the
        graph and the sample's publishers see their listeners (``start_subscribers`` of
        the force or the deflection, and the ``start_deflection_subscribers``,
        ``start_finger_subscribers``, ``start_clock_subscribers`` and
        ``start_diagnostics_subscribers`` of each): the first sample, and the last status,
        reach everyone, whatever order the nodes started in."""
        node = self.params.node
        force = self.force_pub.get_subscription_count()
        deflection = self.deflection_pub.get_subscription_count()
        if max(force, deflection) < max(1, int(node['start_subscribers'])):
            return False
        if deflection < int(node['start_deflection_subscribers']):
            return False
        if self.finger_tip_pub is not None and self.finger_tip_pub.get_subscription_count() \
                < int(node['start_finger_subscribers']):
            return False
        if self.clock_pub is not None and \
                self.clock_pub.get_subscription_count() < int(node['start_clock_subscribers']):
            return False
        if self.diagnostics_pub.get_subscription_count() < \
                int(node['start_diagnostics_subscribers']):
            return False      # a reader matched later may miss the final status
        if self._finger_filtered and self.inputs['finger'].awaited and \
                not self.finger_drivers.driver_present():
            return False      # the finger's publisher resolved to its node first (as the
            #                   piezo's driver's): else its first answer may look foreign
        self._blocked = self._other_gripper()
        if self._blocked:
            if not self._blocked_logged:
                self._blocked_logged = True
                self.get_logger().error(f'not starting: {self._blocked}')
            return False
        return self.drivers.driver_present()

    def _other_gripper(self) -> str:
        """'' unless another gripper on this one's names is in the graph: another node
        of this one's name publishing its force, or two instances of one driver (which
        one is this gripper's?); then the reason, naming them (PID, GID)."""
        me, mine = self.get_fully_qualified_name(), gid_of_process(os.getpid())
        others = [gid for gid, fqn in publishers_of(
            self, self.resolve_topic_name(contract.FORCE.name))
            if fqn == me and not mine(gid)]
        if others:
            return (f'another {me} publishes {contract.FORCE} ('
                    + ', '.join(f'pid {gid_pid(gid)}, gid {gid_text(gid)}' for gid in others)
                    + '): one gripper per namespace and domain')
        if self.drivers.any:
            return ''
        twins = {driver: gids for driver, gids in self.drivers.instances().items()
                 if len(gids) > 1}
        if twins:
            return (f'{self.drivers.topic}: two instances of a driver ('
                    + '; '.join(f'{driver}: ' + ', '.join(self.drivers.who(g) for g in gids)
                                for driver, gids in twins.items())
                    + '): another gripper on the same names?')
        return ''

    def _lifecycle_activate(self) -> str:
        """Resume a lockstep paused by a deactivation, if its inputs are all in."""
        if self.started and not self.finished and self.mode == 'lockstep' and all(
                item.ready for item in self._awaited_inputs):
            self.lifecycle_active = True
            self._step()
        return ''

    def _try_start(self) -> None:
        if not self.lifecycle_active:
            return
        waited = time.monotonic() - self._created
        if not self._matched():
            if waited < self.params.node['start_timeout']:
                return
            if self._blocked:                   # never run beside another gripper
                self._start_timer.cancel()
                self.get_logger().error(f'not started after start_timeout = '
                                        f'{self.params.node["start_timeout"]} s: '
                                        f'{self._blocked}')
                request_shutdown(self, 1, self._blocked)
                return
            self.get_logger().warning(
                f'starting without a matched voltage publisher and force subscriber '
                f'after start_timeout = {self.params.node["start_timeout"]} s')
        self._start_timer.cancel()
        self.destroy_timer(self._start_timer)
        self._start_timer = None
        self.started = True
        self._wall_start = time.monotonic()
        if self.mode == 'lockstep':
            self._publish_sample(self.plant.measure())
            period = min(max(self.params.node['lockstep_timeout'] / 4.0, 1e-3), 0.05)
            self._timer = self._steady_timer(period, self._check_timeout)
        else:
            self._restart_wall_timer()

    # --- lockstep ---------------------------------------------------------------------
    def _publish_sample(self, sample) -> None:
        """Sample k out: /clock, deflection, force (see the module docstring)."""
        self._sent_ns = time.time_ns()
        self._wait_start = time.monotonic()
        inputs = self.inputs
        inputs['voltage'].ready = inputs['finger'].ready = False
        stamp_ns = int(round(sample.t * 1e9))
        if self.mode == 'wall':
            stamp_ns += self._wall_epoch_ns
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        if self.clock_pub is not None:
            self.clock_pub.publish(self._pack_clock(sec, nanosec))
        self.deflection_pub.publish(self._pack_deflection(sample.deflection))
        if self.finger_tip_pub is not None:
            self.finger_tip_pub.publish(self._pack_deflection(self.plant.finger_tip))
        self.force_pub.publish(self._pack_force(sec, nanosec, sample.force))
        self.last_force = sample.force
        self.published += 1

    def _on_input(self, item: _Input, value: float, info) -> None:
        item.received += 1
        finite = math.isfinite(value)
        if not finite:
            item.rejected += 1
            if item.rejected <= 5 or item.rejected % 1000 == 0:
                self.get_logger().warning(
                    f'refused non-finite {item.name} {value!r} '
                    f'({item.rejected} so far); holding {item.value!r}')
        if self.mode == 'wall':
            if finite:
                item.value = value
            return
        if self.finished:
            self.extra_voltages += 1
            return
        sent = info if isinstance(info, int) else (
            info.get('source_timestamp', 0) if isinstance(info, dict) else 0)
        if not self.started or (sent and sent < self._sent_ns) or item.ready:
            item.late += 1            # answers an earlier sample (or none)
            return
        if finite:
            item.value = value
        item.ready = True
        for awaited in self._awaited_inputs:
            if not awaited.ready:
                return
        self._step()

    def _on_voltage(self, data: bytes, info=None) -> None:
        self._on_input(self.inputs['voltage'], float64_from_cdr(data), info)

    def _on_finger(self, data: bytes, info=None) -> None:
        item = self.inputs['finger']
        value = float64_from_cdr(data)
        if item.awaited or self.mode == 'wall':
            self._on_input(item, value, info)
        elif math.isfinite(value):
            item.value = value
        else:
            item.rejected += 1

    def _on_tip_load(self, data: bytes, info=None) -> None:
        value = float64_from_cdr(data)
        self.tip_loads_received += 1
        if math.isfinite(value):
            self.tip_load = value
        else:
            self.tip_loads_rejected += 1
            self.get_logger().warning(f'refused non-finite tip load {value!r}; holding '
                                      f'{self.tip_load!r} N')

    def _check_timeout(self) -> None:
        if self.finished or not self.started or not self.lifecycle_active:
            return
        if time.monotonic() - self._wait_start >= self.params.node['lockstep_timeout']:
            for item in self._awaited_inputs:
                if not item.ready:
                    item.missing += 1
                    if item.missing <= 5 or item.missing % 1000 == 0:
                        self.get_logger().warning(
                            f'no {item.name} for t = {self.plant.time:.6f} s within '
                            f'lockstep_timeout; holding {item.value!r} '
                            f'({item.missing} missing so far)')
            self._step()

    def _step_plant(self):
        """One plant step on the held inputs; None once ``duration`` is reached (the
        node finishes), else the new sample."""
        inputs = self.inputs
        voltage = inputs['voltage'].value
        if not abs(self.last_force) <= self.params.node['max_force']:
            voltage = self._guard()
        sample = self.plant.step(voltage,
                                 finger_position=inputs['finger'].value,
                                 tip_force=self.tip_load)
        self.steps += 1
        wanted = self._steps_wanted
        if wanted is not None and self.steps >= wanted:
            self._finish()
            return None
        return sample

    def _guard(self) -> float:
        """The safe voltage for a step whose last force left ``±max_force``."""
        self.guard_steps += 1
        if self.guard_steps == 1:
            self.guard_first = (f'|force| {abs(self.last_force):.6g} N > max_force '
                                f'{self.params.node["max_force"]:g} N at t = '
                                f'{self.plant.time:.6f} s: 0 V applied')
            self.get_logger().error(f'guard: {self.guard_first}')
            self.publish_diagnostics()
        return 0.0

    def _step(self) -> None:
        if not self.lifecycle_active:           # inactive: the lockstep pauses here
            return
        sample = self._step_plant()
        if sample is not None:
            self._publish_sample(sample)

    def _finish(self) -> None:
        self.finished = True
        if self._timer is not None:
            self._timer.cancel()
        self.get_logger().info(f'duration {self.params.node["duration"]:g} s reached')
        request_shutdown(self, 0, 'duration reached')

    # --- wall clock -------------------------------------------------------------------
    def _restart_wall_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self.destroy_timer(self._timer)
        # wall-clock stamp of sim time 0, ns (integer: a float epoch would round to 256 ns)
        self._wall_epoch_ns = time.time_ns() - int(round(self.plant.time * 1e9))
        self._wall_start = time.monotonic() - self.plant.time
        self._timer = self._steady_timer(max(self.plant.sample_period, WALL_TICK),
                                        self._on_wall_tick)

    def _on_wall_tick(self) -> None:
        period = self.plant.sample_period
        behind = time.monotonic() - self._wall_start - self.plant.time   # s of samples due
        due = int(math.floor(behind / period + 1e-9)) + 1 if behind >= 0 else 0
        if due > WALL_MAX_CATCH_UP:
            skip = due - WALL_MAX_CATCH_UP
            self.skipped_samples += skip
            self._wall_start += skip * period               # fall back in sim time,
            self._wall_epoch_ns += int(round(skip * period * 1e9))   # stamps stay wall time
            due = WALL_MAX_CATCH_UP
        for _ in range(max(0, due)):
            self._publish_sample(self.plant.measure())
            if self._step_plant() is None:
                return

    # --- diagnostics ------------------------------------------------------------------
    def counters(self) -> dict:
        """Steps, sim time and the input counters."""
        out = {'steps': self.steps, 'samples_published': self.published,
               'sim_time_s': self.plant.time, 'clock_mode': self.mode,
               'object_preset': self.plant.params['object.preset'],
               'in_contact': self.plant.in_contact,
               'extra_voltages': self.extra_voltages,
               'skipped_samples': self.skipped_samples,
               'tip_load_N': self.tip_load, 'tip_loads_received': self.tip_loads_received,
               'tip_loads_rejected': self.tip_loads_rejected,
               'max_force_N': self.params.node['max_force'],
               'guard_steps': self.guard_steps, 'guard_first': self.guard_first,
               'voltage_foreign': self.drivers.ignored,
               'voltage_foreign_publishers': self.drivers.describe_foreign(),
               'voltage_drivers': ', '.join(self.drivers.names),
               'voltage_rule': self.drivers.foreign_rule(),
               'finger_foreign': self.finger_drivers.ignored,
               'finger_foreign_publishers': self.finger_drivers.describe_foreign(),
               'finger_drivers': ', '.join(self.finger_drivers.names),
               'finger_rule': self.finger_drivers.foreign_rule()}
        elapsed = time.monotonic() - self._wall_start if self.started else 0.0
        out['real_time_factor'] = self.plant.time / elapsed if elapsed > 0 else 0.0
        for item in self.inputs.values():
            for counter in ('received', 'rejected', 'late', 'missing'):
                out[f'{item.name}_{counter}'] = getattr(item, counter)
        return out

    def publish_diagnostics(self) -> None:
        stamp_ns = (int(round(self.plant.time * 1e9)) if self.mode == 'lockstep'
                    else self.get_clock().now().nanoseconds)
        self.diagnostics_pub.publish(diagnostics_array(
            f'{self.get_name()}: plant', self.get_fully_qualified_name(), self.counters(),
            ('voltage_rejected', 'voltage_late', 'voltage_missing', 'finger_rejected',
             'finger_late', 'finger_missing', 'skipped_samples', 'guard_steps',
             'voltage_foreign', 'finger_foreign'),
            'running' if self.started else 'waiting for a controller', stamp_ns))

    def destroy_node(self):
        """Destroy the node, its attributed subscriptions first (rclpy's ``destroy_node``
        leaves waitables, whose subscription would keep the node alive)."""
        for sub in (self.voltage_sub, self.finger_sub):
            if isinstance(sub, AttributedSubscription):
                sub.destroy()
        return super().destroy_node()

    def on_shutdown(self) -> None:
        """Final diagnostics (delivered before exit) and a summary line in the log."""
        publish_final_diagnostics(self)
        c = self.counters()
        self.get_logger().info(
            f'stopped after {c["steps"]} steps, sim time {c["sim_time_s"]:.6f} s; voltages: '
            f'{c["voltage_received"]} received, {c["voltage_rejected"]} refused (NaN/inf), '
            f'{c["voltage_late"]} late, {c["voltage_missing"]} missing; real-time factor '
            f'{c["real_time_factor"]:.4g}')


def main(args=None) -> int:
    return run_node(CantileverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
