"""``finger``: the gripper's position-controlled finger as a ROS 2 node (a thin adapter of
:class:`~piezo_force_control.sim.gripper.Finger`: its own piezo, its position sensor, the
position loop of :mod:`piezo_force_control.control.position_loop`). Its tip is simulated
with the force cantilever and the object, in the ``cantilever`` node (``paired_finger``:
one mechanical system, integrated together); this node gives it its piezo's static
deflection psi_f.

Topics (relative names, so a namespace or remap moves them):

- subscribes ``cantilever/force`` (geometry_msgs/WrenchStamped, N: the load
  feedforward), ``finger/position`` (std_msgs/Float64, m: the tip, from the cantilever
  node), ``finger/position_reference`` (std_msgs/Float64, m) and ``force/reference``
  (std_msgs/Float64, N: > 0 while the force loop squeezes);
- publishes ``finger/actuation`` (std_msgs/Float64, m: psi_f held over the sample) and
  ``/diagnostics``.

Clock modes (``clock_mode``, fixed while running):

``lockstep``
    The finger answers the force sample k (stamp t_k) with psi_f,k once it holds, for
    sample k, the force and the tip position, and (if in ``lockstep_inputs``) the
    position reference and force set-point of sample k-1 (the finger acts on the previous
    sample's: :mod:`~piezo_force_control.sim.gripper`), the k-th (k-1-th) message of each
    topic. The ``cantilever`` node (``lockstep_inputs: [voltage, finger]``) steps once it
    has u_k and psi_f,k; the controller answers sample k with u_k (and, running the grasp
    sequence, p_k and r_k). Nobody waits for a value that depends on its own answer, so
    the exchange cannot deadlock, and every value is matched to its sample by order (and
    the force by its stamp: a mismatch is counted as ``stamp_mismatch``), so arrival order
    between topics does not matter. A force sample that is not the next one is refused
    before it is queued, so that it cannot shift the pairing: one from another publisher
    than the cantilever (the first publisher whose sample carries the expected stamp is
    kept; any other is ignored, counted as ``force_foreign`` and named with its node,
    GID and PID) or one whose stamp is not the next sample time (within half a period;
    ``force_foreign_stamps``, the first one named in ``force_foreign_stamp_first``).
    The result is the in-process :func:`~piezo_force_control.sim.gripper.run_gripper`,
    sample for sample. A reference
    that does not come within ``lockstep_timeout`` (wall s) is replaced by the last one
    (``*_missing``).
``wall``
    A steady timer (ticks of at least 1 ms) steps the finger at ``sample_rate`` with the
    latest values; the latest psi_f is published every tick (hardware-like).

Parameters: the finger's (``config/finger.yaml``, section ``finger:``) and the node's own
(:data:`~piezo_force_control.sim.gripper.FINGER_NODE_SPECS`); changes while running are
validated (refused with the reason) and applied keeping the state.
"""
from __future__ import annotations

import math
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from std_msgs.msg import Float64

from .. import contract
from ..errors import InputError
from ..sim.gripper import FINGER_NODE_SPECS, Finger, finger_parameter_specs
from ._lifecycle import ManagedNode
from ._params import CLOCK_MODES, AdapterParams
from ._attributed import AttributedSubscription, attribution_available
from ._drivers import DriverFilter
from ._wire import DATA_QOS, OUTPUT_QOS, CdrTemplate, float64_from_cdr, force_from_cdr
from ._running import diagnostics_array, publish_final_diagnostics, request_shutdown, run_node

__all__ = ['FingerNode', 'main', 'LOCKSTEP_INPUTS', 'CLOCK_MODES']

LOCKSTEP_INPUTS = ('force', 'position', 'position_reference', 'force_reference')
WALL_TICK = 1e-3
WALL_MAX_CATCH_UP = 200
START_WAIT = 10.0          # s, longest wait for matched finger/actuation subscribers


def _set_data(msg, value) -> None:
    msg.data = value


class _Stream:
    """One lockstep input: values queued in order, the latest value, counters."""

    def __init__(self, name: str, initial: float, hold_nan: bool = True):
        self.name = name
        self.hold_nan = hold_nan     # references: a NaN is replaced by the last value
        self.queue: deque = deque()
        self.latest = initial
        self.received = 0
        self.rejected = 0          # non-finite
        self.missing = 0           # steps taken without it (timeout)
        self.awaited = False       # lockstep: queued, a step waits for it (else latest)

    def push(self, value: float) -> None:
        self.received += 1
        if not math.isfinite(value):
            self.rejected += 1
            if self.hold_nan:
                value = self.latest     # a NaN reference: the last one
        else:
            self.latest = value
        self.queue.append(value)        # a NaN force/tip: Finger.step handles it


class FingerNode(ManagedNode):
    """The position-controlled finger (see the module docstring); managed
    (:mod:`~piezo_force_control.nodes._lifecycle`): it steps and answers only while active."""

    def __init__(self, **kwargs):
        super().__init__('finger', **kwargs)
        self.params = AdapterParams(self, FINGER_NODE_SPECS, finger_parameter_specs(),
                                    self._check_node_params)
        self.mode = self.params.mode
        self.finger = Finger(self.params.core, where=self.get_name())
        Finger.warm_up(self.params.core)          # (the node's own finger untouched)
        self.params.watch(self._reconfigure_finger, self._changed)

        reference = self.params.node['reference']
        self.streams = {'force': _Stream('force', 0.0, hold_nan=False),
                        'position': _Stream('position', 0.0, hold_nan=False),
                        'position_reference': _Stream('position_reference', reference),
                        'force_reference': _Stream('force_reference', 0.0)}
        self._refresh_awaited()
        self.stamps: deque = deque()
        self.steps = 0
        self.published = 0
        self.stamp_mismatch = 0
        self.foreign_stamps = 0         # force samples refused: not the next sample time
        self.foreign_stamp_first = ''
        self._expected_ns = int(round(self.finger.time * 1e9))   # the next force's stamp
        self._period_ns = self.finger.sample_period * 1e9
        self.extra_samples = 0
        self.skipped_samples = 0
        self.finished = False
        self._start_checked = False
        self._wait_since = None         # monotonic s: since when a reference is awaited
        self._wall_start = 0.0
        self._last_force_stamp = -1
        self._first_rx = None           # monotonic s: the first force sample (run span)
        self._last_step = None          # monotonic s: the last step

        self._pack = CdrTemplate(Float64(), {'data': ('d', _set_data)}).packer('data')
        self.actuation_pub = self.create_publisher(Float64, contract.FINGER_ACTUATION.name,
                                                   OUTPUT_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray,
                                                     contract.DIAGNOSTICS.name, 10)
        # one cantilever: force samples attributed to their publisher (GID)
        self.force_source = DriverFilter(self, ['*'], contract.FORCE, 'the finger',
                                         'force samples', single=True)
        self._force_attributed = not attribution_available()
        self.force_sub = (
            AttributedSubscription(self, WrenchStamped, contract.FORCE.name, DATA_QOS,
                                   self._on_force_from) if self._force_attributed else
            self.create_subscription(WrenchStamped, contract.FORCE.name, self._on_force,
                                     DATA_QOS, raw=True))
        self.position_sub = self.create_subscription(
            Float64, contract.FINGER_POSITION.name,
            self._on_position, DATA_QOS, raw=True)
        self.reference_sub = self.create_subscription(
            Float64, contract.FINGER_REFERENCE.name,
            self._on_position_reference, DATA_QOS, raw=True)
        self.force_reference_sub = self.create_subscription(
            Float64, contract.FORCE_REFERENCE.name,
            self._on_force_reference, DATA_QOS, raw=True)

        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._timer = None
        if self.mode == 'lockstep':
            period = min(max(self.params.node['lockstep_timeout'] / 4.0, 1e-3), 0.05)
            self._timer = self.create_timer(period, self._check_timeout, clock=self._steady)
        else:
            self._wall_start = time.monotonic()
            self._timer = self.create_timer(max(self.finger.sample_period, WALL_TICK),
                                            self._on_wall_tick, clock=self._steady)
        self._diag_timer = self.create_timer(1.0, self.publish_diagnostics,
                                             clock=self._steady)
        self.init_lifecycle()
        loop = self.finger.loop
        self.get_logger().info(
            f'finger ready: {self.mode}, {1 / self.finger.sample_period:g} Hz, position '
            f'loop {loop.crossover_hz:g} Hz, awaiting {", ".join(self._awaited_names())}')

    # --- parameters -------------------------------------------------------------------
    def _check_node_params(self, params: dict) -> None:
        where = self.get_name()
        inputs = params['lockstep_inputs']
        if any(name not in LOCKSTEP_INPUTS for name in inputs) or \
                not {'force', 'position'} <= set(inputs):
            raise InputError(f'{where}: lockstep_inputs: must contain force and position '
                             f'and only names of {", ".join(LOCKSTEP_INPUTS)}, got {inputs!r}')
        if not math.isfinite(params['reference']):
            raise InputError(f'{where}: reference: must be finite, got '
                             f'{params["reference"]!r}')

    def _reconfigure_finger(self, changes: dict) -> None:
        self.finger.reconfigure(changes, where=self.get_name())   # or InputError

    def _changed(self, old: dict, node_changes: dict) -> None:
        self._period_ns = self.finger.sample_period * 1e9
        if 'reference' in node_changes:
            self.streams['position_reference'].latest = float(node_changes['reference'])
        self._refresh_awaited()

    def _awaited_names(self) -> list[str]:
        return [n for n in LOCKSTEP_INPUTS if n in self.params.node['lockstep_inputs']]

    def _refresh_awaited(self) -> None:
        """What the hot path reads, after a change: the reference streams each lockstep
        step waits for, which streams are queued, and the steps wanted (``duration``)."""
        names = self._awaited_names()
        lockstep = self.mode == 'lockstep'
        for name, stream in self.streams.items():
            stream.awaited = lockstep and name in names
        self._awaited_refs = [self.streams[n] for n in names
                              if n in ('position_reference', 'force_reference')]
        duration = self.params.node['duration']
        self._steps_wanted = (max(1, int(round(duration / self.finger.sample_period)))
                              if duration > 0 else None)

    # --- inputs -----------------------------------------------------------------------
    def _on_force_from(self, data: bytes, gid: bytes, sent_ns: int) -> None:
        """A force sample with its publisher's GID: only the cantilever's is taken (the
        first publisher whose sample is the expected one, see the module docstring)."""
        source = self.force_source
        if source.holds(gid):
            self._on_force(data, gid)
        elif not source.kept and (self.mode == 'wall' or self._next_sample(
                force_from_cdr(data)[0])):
            source.keep(gid)
            self._on_force(data, gid)
        else:
            source.ignore(gid)

    def _next_sample(self, stamp: int) -> bool:
        """``stamp`` is the next sample's time (within half a period)."""
        return abs(stamp - self._expected_ns) <= 0.5 * self._period_ns

    def _on_force(self, data: bytes, gid: bytes | None = None) -> None:
        stamp, fx = force_from_cdr(data)
        if self.finished:
            self.extra_samples += 1
            return
        if self.mode == 'lockstep':
            if not self._next_sample(stamp):
                self._refuse_stamp(stamp, gid)
                return
            self._expected_ns = stamp + self._period_ns
        if stamp <= self._last_force_stamp:
            self.stamp_mismatch += 1            # duplicated or reordered sample
        self._last_force_stamp = stamp
        if self._first_rx is None:
            self._first_rx = time.monotonic()
        if self.mode == 'wall':
            self.streams['force'].received += 1
            if math.isfinite(fx):
                self.streams['force'].latest = fx
            return
        self.streams['force'].push(fx)
        self.stamps.append(stamp)
        self._advance()

    def _refuse_stamp(self, stamp: int, gid: bytes | None) -> None:
        """A force sample that is not the next one: refused (it would shift the pairing),
        counted, the first ones logged with their sender."""
        self.foreign_stamps += 1
        who = self.force_source.who(gid) if gid is not None else 'its publisher'
        text = (f'stamp {stamp} ns from {who}, expected {int(round(self._expected_ns))} ns '
                f'(the next sample)')
        if self.foreign_stamps == 1:
            self.foreign_stamp_first = text
        if self.foreign_stamps <= 5 or self.foreign_stamps % 1000 == 0:
            self.get_logger().warning(
                f'{self.force_source.topic}: refused a force sample: {text} '
                f'({self.foreign_stamps} so far)')

    def _on_position(self, data: bytes) -> None:
        self._on_value('position', data)

    def _on_position_reference(self, data: bytes) -> None:
        self._on_value('position_reference', data)

    def _on_force_reference(self, data: bytes) -> None:
        self._on_value('force_reference', data)

    def _on_value(self, name: str, data: bytes) -> None:
        value = float64_from_cdr(data)
        stream = self.streams[name]
        if not stream.awaited:              # wall clock, or a reference not waited for
            stream.received += 1
            if math.isfinite(value):
                stream.latest = value
            else:
                stream.rejected += 1
            return
        if self.finished:
            self.extra_samples += 1
            return
        stream.push(value)
        self._advance()

    def _step_ready(self) -> bool:
        """Every input of the next step is queued (the references: the previous
        sample's, none before the first step)."""
        streams = self.streams
        if not (streams['force'].queue and streams['position'].queue):
            return False
        if self.steps == 0:
            return True
        for stream in self._awaited_refs:
            if not stream.queue:
                if self._wait_since is None:
                    self._wait_since = time.monotonic()
                return False
        return True

    # --- lockstep ---------------------------------------------------------------------
    def _wait_for_subscribers(self) -> None:
        self._start_checked = True
        node = self.params.node
        wanted, diagnosed = node['start_subscribers'], node['start_diagnostics_subscribers']
        deadline = time.monotonic() + START_WAIT
        while (self.actuation_pub.get_subscription_count() < wanted or
               self.diagnostics_pub.get_subscription_count() < diagnosed) and \
                time.monotonic() < deadline:
            time.sleep(0.002)

    def _publish(self, value: float) -> None:
        self.actuation_pub.publish(self._pack(value))
        self.published += 1

    def _lifecycle_activate(self) -> str:
        """Catch up with what was queued while inactive."""
        if self.mode == 'lockstep':
            self.lifecycle_active = True
            self._advance()
        return ''

    def _advance(self) -> None:
        """Answer and step as far as the queued inputs allow (see the module docstring)."""
        if not self.lifecycle_active:           # inactive: queue, answer nothing
            return
        awaited = self._awaited_refs
        while not self.finished and self._step_ready():
            if not self._start_checked:
                self._wait_for_subscribers()
            values = ([s.queue.popleft() for s in awaited] if self.steps else
                      [s.latest for s in awaited])
            self._step_with(values, awaited)

    def _step_with(self, values: list, awaited: list) -> None:
        """Step k on the force and tip of sample k and the references ``values`` (of
        sample k-1), and answer with psi_f,k."""
        streams = self.streams
        stamp = self.stamps.popleft()
        expected = int(round(self.finger.time * 1e9))
        if stamp != expected:
            self.stamp_mismatch += 1
        F = streams['force'].queue.popleft()
        tip = streams['position'].queue.popleft()
        p = streams['position_reference'].latest
        r = streams['force_reference'].latest
        for stream, value in zip(awaited, values):
            if stream.name == 'position_reference':
                p = value
            else:
                r = value
        self._publish(self.finger.step(tip, p, F, r))
        self._count_step()
        self._last_step = time.monotonic()
        self._wait_since = None

    def _count_step(self) -> bool:
        """Count a step; True (and the node finishes) once ``duration`` is reached."""
        self.steps += 1
        wanted = self._steps_wanted
        if wanted is not None and self.steps >= wanted:
            self._finish()
            return True
        return False

    def _check_timeout(self) -> None:
        """A reference that did not come in time: step with the last one (counted)."""
        if self.finished or self._wait_since is None or not self.lifecycle_active:
            return
        if time.monotonic() - self._wait_since < self.params.node['lockstep_timeout']:
            return
        streams = self.streams
        if not (streams['force'].queue and streams['position'].queue):
            return                              # nothing to step on: the plant is silent
        awaited = self._awaited_refs
        values = []
        for stream in awaited:
            if stream.queue:
                values.append(stream.queue.popleft())
            else:
                stream.missing += 1
                values.append(stream.latest)
                if stream.missing <= 5 or stream.missing % 1000 == 0:
                    self.get_logger().warning(
                        f'no {stream.name} for t = {self.finger.time:.6f} s within '
                        f'lockstep_timeout; using {stream.latest!r} ({stream.missing} '
                        f'missing so far)')
        self._step_with(values, awaited)
        self._advance()

    def _finish(self) -> None:
        self.finished = True
        self.get_logger().info(f'duration {self.params.node["duration"]:g} s reached')
        request_shutdown(self, 0, 'duration reached')

    # --- wall clock -------------------------------------------------------------------
    def _on_wall_tick(self) -> None:
        period = self.finger.sample_period
        behind = time.monotonic() - self._wall_start - self.finger.time
        due = int(math.floor(behind / period + 1e-9)) + 1 if behind >= 0 else 0
        if due > WALL_MAX_CATCH_UP:
            skip = due - WALL_MAX_CATCH_UP
            self.skipped_samples += skip
            self._wall_start += skip * period
            due = WALL_MAX_CATCH_UP
        s = self.streams
        psi = None
        for _ in range(max(0, due)):
            psi = self.finger.step(s['position'].latest, s['position_reference'].latest,
                                   s['force'].latest, s['force_reference'].latest)
            if self._count_step():
                break
        if psi is not None:
            self._publish(psi)

    # --- diagnostics ------------------------------------------------------------------
    def counters(self) -> dict:
        out = {'steps': self.steps, 'actuations_published': self.published,
               'sim_time_s': self.finger.time, 'clock_mode': self.mode,
               'position_m': self.finger.position,
               'voltage_V': self.finger.loop.voltage,
               'saturated_samples': self.finger.loop.saturated_samples,
               'stamp_mismatch': self.stamp_mismatch, 'extra_samples': self.extra_samples,
               'force_foreign': self.force_source.ignored,
               'force_foreign_publishers': self.force_source.describe_foreign(),
               'force_foreign_stamps': self.foreign_stamps,
               'force_foreign_stamp_first': self.foreign_stamp_first,
               'skipped_samples': self.skipped_samples,
               'run_wall_s': (self._last_step - self._first_rx
                              if self._last_step is not None and self._first_rx is not None
                              else 0.0)}
        for stream in self.streams.values():
            for counter in ('received', 'rejected', 'missing'):
                out[f'{stream.name}_{counter}'] = getattr(stream, counter)
            out[f'{stream.name}_queued'] = len(stream.queue)
        return out

    def publish_diagnostics(self) -> None:
        c = self.counters()
        trouble = [k for k in c if k.endswith(('_rejected', '_missing')) or k in (
            'stamp_mismatch', 'skipped_samples', 'force_foreign', 'force_foreign_stamps')]
        self.diagnostics_pub.publish(diagnostics_array(
            f'{self.get_name()}: finger', self.get_fully_qualified_name(), c, trouble,
            'running' if self.steps else 'waiting for the first force sample',
            int(round(self.finger.time * 1e9))))

    def destroy_node(self):
        """Destroy the node, its attributed subscriptions first (rclpy's ``destroy_node``
        leaves waitables, whose subscription would keep the node alive)."""
        for sub in (self.force_sub,):
            if isinstance(sub, AttributedSubscription):
                sub.destroy()
        return super().destroy_node()

    def on_shutdown(self) -> None:
        """Final diagnostics and a summary line in the log."""
        publish_final_diagnostics(self)
        c = self.counters()
        missing = c['position_reference_missing'] + c['force_reference_missing']
        self.get_logger().info(
            f'stopped after {c["steps"]} steps, sim time {c["sim_time_s"]:.6f} s, '
            f'{c["run_wall_s"]:.6f} s wall from the first force sample; forces '
            f'{c["force_received"]} received, stamp mismatches {c["stamp_mismatch"]}, '
            f'references missing {missing}')


def main(args=None) -> int:
    return run_node(FingerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
