"""``cantilever``: the simulated force cantilever as a ROS 2 node (a thin adapter of
:class:`~piezo_force_control.physics.CantileverPlant`).

Topics (relative names, so a namespace or remap moves them):

- subscribes ``cantilever/voltage`` (std_msgs/Float64, V) and, with ``finger`` in
  ``lockstep_inputs``, ``finger/position`` (std_msgs/Float64, m);
- subscribes ``cantilever/tip_load`` (std_msgs/Float64, N): an external load at the tip
  (the weight test of the identification), latest finite value held, default 0; it is
  not a lockstep input (send it before the voltage it should accompany);
- publishes ``cantilever/force`` (geometry_msgs/WrenchStamped: Fm on ``wrench.force.x``,
  N; ``header.stamp`` = sample time), ``cantilever/deflection`` (std_msgs/Float64, m),
  ``/clock`` (rosgraph_msgs/Clock, lockstep only) and ``/diagnostics``.

Clock modes (``clock_mode``):

``lockstep``
    Sim time. Sample k (time t_k) goes out as /clock, deflection, force, in that order;
    then the node waits for the voltage answering it, u_k, steps the plant over
    [t_k, t_k + T) and publishes sample k+1. If u_k has not come within
    ``lockstep_timeout`` (wall s), it steps with the last valid voltage ("missing"). A
    voltage sent (DDS source time) before the sample it would answer was published
    answers an earlier sample: it is dropped ("late"). The run starts when a voltage
    publisher and a force (or deflection) subscriber are matched, or after
    ``start_timeout``. The samples are then exactly those of ``CantileverPlant.simulate``
    for the same voltages and seed, whatever the machine load.
``wall``
    Wall clock: samples at ``sample_rate`` (produced in ticks of at least 1 ms, each
    stamped with its own sample time), using the latest voltage.

A NaN/inf voltage is refused and counted; the last valid voltage is held (in lockstep it
still answers its sample). ``duration`` > 0 ends the node after that much sim time
(``round(duration · sample_rate)`` samples and voltages). Counters go to /diagnostics
(1 Hz and at shutdown) and to the log at shutdown. Parameters (the plant's, from
``config/cantilever.yaml``) can be changed while running; an invalid change is refused with
the reason and the node runs on with the old values.
"""
from __future__ import annotations

import math
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from ..errors import InputError
from ..physics import NODE_SPECS, CantileverPlant
from ._ros import (CdrTemplate, add_param_validator, declare_params, float64_from_cdr,
                   request_shutdown, run_node)

CLOCK_MODES = ('lockstep', 'wall')
LOCKSTEP_INPUTS = ('voltage', 'finger')
#: shortest wall-mode timer period, s (Python timers cannot tick at 10 kHz)
WALL_TICK = 1e-3
#: most samples a wall-mode tick produces to catch up; beyond, samples are skipped
WALL_MAX_CATCH_UP = 200

DATA_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)


def _stamp(seconds: float, msg: Time | None = None) -> Time:
    """``seconds`` as a builtin_interfaces/Time (rounded to the nanosecond)."""
    msg = msg if msg is not None else Time()
    msg.sec, msg.nanosec = divmod(int(round(seconds * 1e9)), 1_000_000_000)
    return msg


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


def _force_template(frame_id: str) -> CdrTemplate:
    msg = WrenchStamped()
    msg.header.frame_id = frame_id
    return CdrTemplate(msg, {'sec': ('i', _set_stamp_sec), 'nanosec': ('I', _set_stamp_nanosec),
                             'fx': ('d', _set_force_x)})


class _Input:
    """One lockstep input (voltage, finger position): last valid value and counters."""

    def __init__(self, name: str, initial: float):
        self.name = name
        self.value = initial      # last valid value, held on timeouts and NaN
        self.ready = False        # an answer to the current sample has arrived
        self.received = 0
        self.rejected = 0         # NaN/inf
        self.late = 0             # sent before the sample it could answer
        self.missing = 0          # steps taken without an answer (timeout)


class CantileverNode(Node):
    """The simulated force cantilever (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('cantilever', **kwargs)
        self.plant_specs = CantileverPlant.parameter_specs()
        self.node_specs = list(NODE_SPECS)
        self.specs = self.node_specs + self.plant_specs
        values = declare_params(self, self.specs)
        self.node_params = {s.name: values[s.name] for s in self.node_specs}
        self._check_node_params(self.node_params, initial=True)
        plant_params = {s.name: values[s.name] for s in self.plant_specs}
        self.plant = CantileverPlant.from_params(plant_params, where=self.get_name())
        add_param_validator(self, self.specs, self._apply_changes)

        self.mode = self.node_params['clock_mode']
        self.inputs = {'voltage': _Input('voltage', 0.0),
                       'finger': _Input('finger', 0.0)}
        self.steps = 0                 # plant steps taken
        self.published = 0             # samples published
        self.extra_voltages = 0        # voltages after the run ended
        self.skipped_samples = 0       # wall mode: samples not produced in time
        self.tip_load = 0.0            # N, external tip load (latest finite value)
        self.tip_loads_received = 0
        self.tip_loads_rejected = 0
        self.started = False
        self.finished = False
        self._wait_start = 0.0         # monotonic s: when the current sample went out
        self._sent_ns = 0              # realtime ns: when the current sample went out
        self._wall_start = 0.0

        # Serialized once, patched per sample: ~5x cheaper publishing than messages.
        self._force_cdr = _force_template(self.node_params['frame_id'])
        self._deflection_cdr = CdrTemplate(Float64(), {'data': ('d', _set_data)})
        self._clock_cdr = CdrTemplate(Clock(), {'sec': ('i', _set_clock_sec),
                                                'nanosec': ('I', _set_clock_nanosec)})
        self.force_pub = self.create_publisher(WrenchStamped, 'cantilever/force', DATA_QOS)
        self.deflection_pub = self.create_publisher(Float64, 'cantilever/deflection',
                                                    DATA_QOS)
        self.clock_pub = (self.create_publisher(Clock, '/clock', 10)
                          if self.mode == 'lockstep' else None)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.voltage_sub = self.create_subscription(Float64, 'cantilever/voltage',
                                                    self._on_voltage, DATA_QOS, raw=True)
        self.finger_sub = self.create_subscription(Float64, 'finger/position',
                                                   self._on_finger, DATA_QOS, raw=True)
        self.tip_load_sub = self.create_subscription(Float64, 'cantilever/tip_load',
                                                     self._on_tip_load, DATA_QOS, raw=True)

        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._created = time.monotonic()
        self._timer = None
        self._start_timer = self._steady_timer(0.005, self._try_start)
        self._diag_timer = self._steady_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f'cantilever ready: {self.mode}, {self.plant.params["sample_rate"]:g} Hz, '
            f'object {self.plant.params["object.preset"]}, seed {self.plant.seed}')

    def _steady_timer(self, period: float, callback):
        """A timer on the steady clock: this node owns /clock, and with use_sim_time its
        own ROS clock would only advance when it steps."""
        return self.create_timer(period, callback, clock=self._steady)

    # --- parameters -------------------------------------------------------------------
    def _check_node_params(self, params: dict, initial: bool = False) -> None:
        where = self.get_name()
        if params['clock_mode'] not in CLOCK_MODES:
            raise InputError(f'{where}: clock_mode: must be one of '
                             f'{", ".join(CLOCK_MODES)}, got {params["clock_mode"]!r}')
        if not initial and params['clock_mode'] != self.mode:
            raise InputError(f'{where}: clock_mode: cannot change while running '
                             f'(restart the node), got {params["clock_mode"]!r}')
        inputs = params['lockstep_inputs']
        if not inputs or any(name not in LOCKSTEP_INPUTS for name in inputs):
            raise InputError(f'{where}: lockstep_inputs: must be a non-empty subset of '
                             f'{", ".join(LOCKSTEP_INPUTS)}, got {inputs!r}')

    def _apply_changes(self, changes: dict) -> None:
        """Validate and apply one batch of parameter changes, all or nothing."""
        node_changes = {k: v for k, v in changes.items() if k in self.node_params}
        plant_changes = {k: v for k, v in changes.items() if k not in self.node_params}
        merged = {**self.node_params, **node_changes}
        self._check_node_params(merged)
        if plant_changes:
            old_rate = self.plant.params['sample_rate']
            self.plant.reconfigure(plant_changes, where=self.get_name())   # or InputError
            if self.mode == 'wall' and self._timer is not None and \
                    self.plant.params['sample_rate'] != old_rate:
                self._restart_wall_timer()
        if merged['frame_id'] != self.node_params['frame_id']:
            self._force_cdr = _force_template(merged['frame_id'])
        self.node_params = merged
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{k}={v!r}' for k, v in changes.items()))

    # --- start ------------------------------------------------------------------------
    def _matched(self) -> bool:
        listening = max(self.force_pub.get_subscription_count(),
                        self.deflection_pub.get_subscription_count())
        return self.voltage_sub.get_publisher_count() >= 1 and listening >= 1

    def _try_start(self) -> None:
        waited = time.monotonic() - self._created
        if not self._matched():
            if waited < self.node_params['start_timeout']:
                return
            self.get_logger().warning(
                f'starting without a matched voltage publisher and force subscriber '
                f'after start_timeout = {self.node_params["start_timeout"]} s')
        self._start_timer.cancel()
        self.destroy_timer(self._start_timer)
        self._start_timer = None
        self.started = True
        self._wall_start = time.monotonic()
        if self.mode == 'lockstep':
            self._publish_sample(self.plant.measure())
            period = min(max(self.node_params['lockstep_timeout'] / 4.0, 1e-3), 0.05)
            self._timer = self._steady_timer(period, self._check_timeout)
        else:
            self._restart_wall_timer()

    # --- lockstep ---------------------------------------------------------------------
    def _publish_sample(self, sample) -> None:
        """Sample k out: /clock, deflection, force (the controller reacts on force)."""
        self._sent_ns = time.time_ns()
        self._wait_start = time.monotonic()
        for item in self.inputs.values():
            item.ready = False
        stamp_ns = int(round(sample.t * 1e9))
        if self.mode == 'wall':
            stamp_ns += self._wall_epoch_ns
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        if self.clock_pub is not None:
            self.clock_pub.publish(self._clock_cdr.pack(sec=sec, nanosec=nanosec))
        self.deflection_pub.publish(self._deflection_cdr.pack(data=sample.deflection))
        self.force_pub.publish(self._force_cdr.pack(sec=sec, nanosec=nanosec, fx=sample.force))
        self.published += 1

    def _awaited(self) -> list[_Input]:
        return [self.inputs[name] for name in self.node_params['lockstep_inputs']]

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
        sent = info.get('source_timestamp', 0) if isinstance(info, dict) else 0
        if not self.started or (sent and sent < self._sent_ns) or item.ready:
            item.late += 1            # answers an earlier sample (or none)
            return
        if finite:
            item.value = value
        item.ready = True
        if all(i.ready for i in self._awaited()):
            self._step()

    def _on_voltage(self, data: bytes, info=None) -> None:
        self._on_input(self.inputs['voltage'], float64_from_cdr(data), info)

    def _on_finger(self, data: bytes, info=None) -> None:
        item = self.inputs['finger']
        value = float64_from_cdr(data)
        if 'finger' in self.node_params['lockstep_inputs'] or self.mode == 'wall':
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
        if self.finished or not self.started:
            return
        if time.monotonic() - self._wait_start >= self.node_params['lockstep_timeout']:
            for item in self._awaited():
                if not item.ready:
                    item.missing += 1
                    if item.missing <= 5 or item.missing % 1000 == 0:
                        self.get_logger().warning(
                            f'no {item.name} for t = {self.plant.time:.6f} s within '
                            f'lockstep_timeout; holding {item.value!r} '
                            f'({item.missing} missing so far)')
            self._step()

    def _steps_wanted(self) -> int | None:
        duration = self.node_params['duration']
        if duration <= 0:
            return None
        return max(1, int(round(duration * self.plant.params['sample_rate'])))

    def _step(self) -> None:
        sample = self.plant.step(self.inputs['voltage'].value,
                                 finger_position=self.inputs['finger'].value,
                                 tip_force=self.tip_load)
        self.steps += 1
        wanted = self._steps_wanted()
        if wanted is not None and self.steps >= wanted:
            self._finish()
            return
        self._publish_sample(sample)

    def _finish(self) -> None:
        self.finished = True
        if self._timer is not None:
            self._timer.cancel()
        self.get_logger().info(f'duration {self.node_params["duration"]:g} s reached')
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
            self.plant.step(self.inputs['voltage'].value,
                            finger_position=self.inputs['finger'].value,
                            tip_force=self.tip_load)
            self.steps += 1
            wanted = self._steps_wanted()
            if wanted is not None and self.steps >= wanted:
                self._finish()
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
               'tip_loads_rejected': self.tip_loads_rejected}
        elapsed = time.monotonic() - self._wall_start if self.started else 0.0
        out['real_time_factor'] = self.plant.time / elapsed if elapsed > 0 else 0.0
        for item in self.inputs.values():
            for counter in ('received', 'rejected', 'late', 'missing'):
                out[f'{item.name}_{counter}'] = getattr(item, counter)
        return out

    def publish_diagnostics(self) -> None:
        counters = self.counters()
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: plant'
        status.hardware_id = self.get_fully_qualified_name()
        trouble = [k for k in ('voltage_rejected', 'voltage_late', 'voltage_missing',
                               'finger_rejected', 'finger_late', 'finger_missing',
                               'skipped_samples') if counters[k]]
        if trouble:
            status.level = DiagnosticStatus.WARN
            status.message = ', '.join(f'{k} {counters[k]}' for k in trouble)
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'running' if self.started else 'waiting for a controller'
        status.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
        array = DiagnosticArray()
        if self.mode == 'lockstep':
            _stamp(self.plant.time, array.header.stamp)
        else:
            array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.diagnostics_pub.publish(array)

    def on_shutdown(self) -> None:
        """Final diagnostics (delivered before exit) and a summary line in the log."""
        self.publish_diagnostics()
        self.diagnostics_pub.wait_for_all_acked(timeout=_duration(0.5))
        c = self.counters()
        self.get_logger().info(
            f'stopped after {c["steps"]} steps, sim time {c["sim_time_s"]:.6f} s; voltages: '
            f'{c["voltage_received"]} received, {c["voltage_rejected"]} refused (NaN/inf), '
            f'{c["voltage_late"]} late, {c["voltage_missing"]} missing')


def _duration(seconds: float):
    from rclpy.duration import Duration
    return Duration(seconds=seconds)


def main(args=None) -> int:
    return run_node(CantileverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
