"""The force sensor's supervisor: one state machine over the force samples (no rclpy).

Every path of the ``controller`` node (lockstep, lockstep with the grasp sequence, the
wall-clock timer) and the in-process gripper (:func:`~piezo_force_control.sim.gripper.
run_gripper`) call the same :class:`SensorSupervisor`, in the same order, so that the
graph and its in-process twin take the same decision at every sample::

    ok = sup.accept(stamp_ns, force_N, now_ns)   # a force sample arrives: refused?
    d = sup.decide(now_ns, force_N)              # lockstep: per sample; wall: per tick
    v = drive(ctrl, d, force_N, reference_N, hold)
    sup.applied(v, force_N, d)                   # stuck sensor, voltage at the rail

``now_ns`` is the sample time in lockstep (the stamp: sim time) and the steady wall
clock in wall mode (the sample's arrival, the tick's time).

Decisions (:data:`STEP`, :data:`HOLD`, :data:`SAFE`; :meth:`accept` refuses)
    - a finite force: ``STEP`` (the controller steps);
    - a non-finite force (NaN, inf): ``HOLD``: the controller holds its last voltage
      (:meth:`ForceController.step` does so for a non-finite force);
    - no valid sample for the time-out (``sensor_timeout``, sim time in lockstep, wall
      time in wall mode): ``SAFE``, the safe voltage (``ForceController.hold``), until a
      valid sample comes; the controller then resumes bumplessly from the held voltage;
    - tripped (below): ``SAFE``, latched until :meth:`clear_trip` (the node: ``~/enable``
      true).

Stamps (:meth:`accept`): a sample whose stamp is zero (after the first one in lockstep,
where sample 0 is at t = 0; always in wall mode, an unset header), not after the last
accepted one (backwards, or repeated), or ahead of the expected one (the last accepted
stamp plus the time elapsed since: /clock in lockstep, the arrival times in wall mode) by
more than ``stamp_future`` (far future) or ``stamp_jump`` (a jump) is refused: counted
with its reason, neither stepped nor answered, and the supervision goes on with the next
sample. A single foreign message therefore never moves the accepted time line (a stamp
in the future would otherwise make every real sample look old). A sensor whose own clock
really jumped is followed again after :data:`RESYNC_SAMPLES` consecutive samples that
continue the jumped time line (counted as ``stamp_resyncs``).

A stuck sensor (:meth:`applied`), latched trip with the reason:
    - the reading repeats exactly for ``stuck_time`` (and :data:`STUCK_MIN_REPEATS`
      times) while the
      voltage applied since its first occurrence moved by ``stuck_voltage`` or more (a
      working sensor follows a moving voltage within the plant's response time: 1 mm
      of piezo travel at 5 V moves the force by ~1 mN, 500 times its noise);
    - a sensor that has shown noise (``stuck_repeats`` consecutive readings, each
      different from the one before) repeating one reading exactly ``stuck_repeats``
      times in a row, whatever the voltage (2 uN of noise on a 0.1 uN quantization
      repeats a reading with a probability of ~1.4 %: 100 in a row never happen).

The voltage at the rail (:meth:`applied`): regulating, the voltage clamped at
``voltage_max`` or ``voltage_min`` for ``rail_time`` (at least the time-out in force: a
slow sensor needs a few of its periods to show the force following) without the force
error having shrunk by ``rail_force`` since the voltage reached the rail, and without
the force having followed the applied voltage there (moved by ``rail_force`` or more the
way the voltage moved when it was clamped: a limit lowered below the voltage a hold
needs clamps it down, and a working sensor's force drops with it): latched trip. The
check is made once per stay at the rail: a set-point beyond the rail's reach, where the
force followed the voltage up to the rail and then stays, does not trip (it is said as
``voltage saturated`` on /diagnostics).

A sensor slower than the time-out (:attr:`timeout_ns`): the time-out in force is at
least ``timeout_periods`` periods of the sensor seen (the median stamp interval of each
block of :data:`PERIOD_BLOCK` accepted samples; the first interval until then: before
its second sample a sensor's period is unknown). A time-out below the sensor's period
cannot be met by a working sensor: between every two samples it would apply the safe
voltage and resume (a 1 kHz sensor against the default 0.5 ms: 650 time-outs in 4.5 s),
so that regulation chatters instead of failing safe. Refusing to regulate would make a
working slow sensor unusable; the raised time-out keeps the safety (a sensor that stops
is still taken to the safe voltage within ``timeout_periods`` of its periods plus one
loop period) and is said once, with the rate seen (:attr:`notes`, the node's log and
/diagnostics), and reported as ``sensor_timeout_effective_s``.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping

from ..params import ParamSpec, non_negative, positive, resolve_params

__all__ = ['SensorSupervisor', 'supervisor_parameter_specs', 'drive', 'PREFIX',
           'SENSOR_TIMEOUT', 'SUPERVISOR_NAMES',
           'STEP', 'HOLD', 'SAFE', 'SENSOR_STATES', 'REFUSALS']

PREFIX = 'supervisor.'
#: decisions of :meth:`SensorSupervisor.decide`
STEP, HOLD, SAFE = 0, 1, 2
#: sensor states: no sample yet, valid, non-finite (last voltage held), timed out (safe)
SENSOR_STATES = ('waiting', 'ok', 'invalid', 'timeout')
#: why :meth:`SensorSupervisor.accept` refuses a sample (the counters' names)
REFUSALS = ('zero', 'backwards', 'future', 'jump')
#: exact repeats (besides ``stuck_time``) that make a reading under a moving voltage
#: stuck: 2 uN of noise on a 0.1 uN quantization repeats with ~1.4 % per sample, three in
#: a row with ~3e-6 (a slow sensor's one repeat already spans stuck_time)
STUCK_MIN_REPEATS = 3
#: s, the controller node's default ``sensor_timeout`` (5 periods at 10 kHz)
SENSOR_TIMEOUT = 5e-4
#: consecutive samples continuing a jumped time line after which it is followed
RESYNC_SAMPLES = 3
#: accepted samples per block of the sensor-period estimate (its median interval)
PERIOD_BLOCK = 32


def _at_least_one(value: Any) -> str | None:
    return None if value >= 1.0 else f'must be >= 1, got {value}'


def _count(value: Any) -> str | None:
    return None if isinstance(value, int) and value >= 0 else 'must be an integer >= 0'


def supervisor_parameter_specs() -> list[ParamSpec]:
    """The supervisor's parameters (``supervisor.*``, the controller node's own)."""
    p = PREFIX
    return [
        ParamSpec(p + 'stamp_jump', 0.1, 's', 'a force sample stamped this far ahead of the '
                  'expected stamp (the last one plus the time elapsed since) is refused '
                  'and counted', (positive,)),
        ParamSpec(p + 'stamp_future', 1.0, 's', 'ahead by this much or more the refusal is '
                  'counted as a stamp in the far future (else as a jump)', (positive,)),
        ParamSpec(p + 'stuck_time', 1e-3, 's', 'a force reading repeated exactly this long '
                  'while the voltage moves by stuck_voltage trips (stuck sensor); 0: off',
                  (non_negative,)),
        ParamSpec(p + 'stuck_voltage', 5.0, 'V', 'voltage movement under an unchanged '
                  'reading that makes a stuck sensor', (positive,)),
        ParamSpec(p + 'stuck_repeats', 100, '', 'a sensor that has shown noise repeating one '
                  'reading exactly this many times in a row trips (stuck sensor); 0: off '
                  '(a noise-free simulated sensor)', (_count,)),
        ParamSpec(p + 'rail_time', 5e-3, 's', 'regulating, the voltage at voltage_max or '
                  'voltage_min this long without the force error shrinking by rail_force '
                  'trips; 0: off', (non_negative,)),
        ParamSpec(p + 'rail_force', 1e-4, 'N', 'how much the force error must shrink at '
                  'the rail within rail_time', (positive,)),
        ParamSpec(p + 'timeout_periods', 3.0, '', 'the sensor time-out in force is at least '
                  'this many sensor periods (seen on the stamps): said once when it raises '
                  'sensor_timeout', (_at_least_one,)),
        ParamSpec(p + 'frame_id', '', '', 'expected header.frame_id of the force samples '
                  '(others are counted and reported); empty: the first sample\'s'),
    ]


SUPERVISOR_NAMES = frozenset(s.name for s in supervisor_parameter_specs())


def drive(ctrl, decision: int, force: float, reference: float, hold: bool = False) -> float:
    """The voltage of one sample: the controller's step, or its safe voltage (V).

    ``hold`` (the grasp's idle/approach phases) and :data:`SAFE` apply the safe voltage;
    :data:`STEP` and :data:`HOLD` step the controller (which holds its last voltage for a
    non-finite force). A held sample is still judged by the safety envelope
    (:meth:`ForceController.check_envelope`): a force beyond ``max_force`` trips, latched,
    whatever the grasp's phase (the grasp's own abort at ``grasp.max_force`` puts it in
    the safe state on the same sample; the trip keeps the next grasp from starting until
    it is cleared)."""
    if hold or decision == SAFE:
        if force == force:
            ctrl.check_envelope(force)
        return ctrl.hold()
    return ctrl.step(force, reference)


class SensorSupervisor:
    """The force sensor's supervision (see the module docstring).

    Parameters
    ----------
    sensor_timeout : float
        s without a valid sample before the safe voltage (sim time in lockstep, wall
        time in wall mode).
    mode : {'lockstep', 'wall'}
    params : mapping, optional
        ``supervisor.*`` parameters (:func:`supervisor_parameter_specs`); others ignored.
    notify : callable, optional
        Called on every change worth a diagnostics message.
    ctrl : ForceController, optional
        The controller driven: its safe voltage (the reasons), saturation, limits and
        reference (the rail).
    where : str
        Prefix of error messages (a bad parameter).
    """

    def __init__(self, sensor_timeout: float, mode: str = 'lockstep',
                 params: Mapping[str, Any] | None = None,
                 notify: Callable[[], None] | None = None, ctrl=None, where: str = ''):
        if mode not in ('lockstep', 'wall'):
            raise ValueError(f"mode must be 'lockstep' or 'wall', got {mode!r}")
        self.mode = mode
        self.ctrl = ctrl
        self.notify = notify or (lambda: None)
        #: said once (a slow sensor, a wrong frame): the node logs each new one
        self.notes: list[str] = []
        self._noted: set[str] = set()
        self.period_ns = 0                     # the sensor's period seen (0: not yet)
        self.state = 'waiting'
        self.reason = 'no force sample yet'
        self._timeout_non_finite: bool | None = None
        self.configure(params or {}, where)
        self.set_timeout(sensor_timeout)
        self.last_stamp: int | None = None     # ns, last accepted stamp
        self.last_rx: int | None = None        # ns (now), last accepted sample
        self.last_valid: int | None = None     # ns (now), last finite sample
        self.finite_seen = False
        self.clock_ns: int | None = None       # lockstep: the last /clock seen
        self._intervals: list[int] = []        # ns, stamp intervals of this block
        self._resync: list[int] = []           # stamps continuing a jumped time line
        self.frame_id: str | None = self.params[PREFIX + 'frame_id'] or None
        # counters
        self.accepted = 0
        self.nan_samples = 0
        self.timeouts = 0
        self.resumes = 0
        self.refused = dict.fromkeys(REFUSALS, 0)
        self.last_refusal = ''
        self.stamp_resyncs = 0
        self.frame_mismatches = 0
        self.stuck_trips = 0
        self.rail_trips = 0
        #: None, or why the supervisor tripped: ``reason``, ``force_N``, ``sample``
        self.trip: dict[str, Any] | None = None
        # the stuck sensor's run of equal readings and the voltage range under it
        self._run_value = math.nan
        self._run = 0
        self._run_since = 0
        self._changes = 0
        self.noisy = False
        self._vlo = math.inf
        self._vhi = -math.inf
        self._now = 0                          # ns, of the last decision
        self._rail_since: int | None = None
        self._rail_error = 0.0
        self._rail_force = 0.0                 # N, the force when the voltage reached the rail
        self._rail_step = 0.0                  # V, the applied voltage's move onto the rail
        self._rail_checked = False
        self._v_last = math.nan                # V, the previous sample's applied voltage

    # --- configuration ----------------------------------------------------------------
    def configure(self, params: Mapping[str, Any], where: str = '') -> None:
        """Apply ``supervisor.*`` values (the rest of the defaults kept); InputError with
        the parameter's name, nothing changed, for a bad one."""
        mine = {k: v for k, v in params.items() if k.startswith(PREFIX)}
        old = getattr(self, 'params', {})
        p = resolve_params(supervisor_parameter_specs(), {**old, **mine}, where)
        self.params = p
        self.stamp_jump_ns = int(round(p[PREFIX + 'stamp_jump'] * 1e9))
        self.stamp_future_ns = max(self.stamp_jump_ns,
                                   int(round(p[PREFIX + 'stamp_future'] * 1e9)))
        self.stuck_ns = int(round(p[PREFIX + 'stuck_time'] * 1e9))
        self.stuck_voltage = p[PREFIX + 'stuck_voltage']
        self.stuck_repeats = p[PREFIX + 'stuck_repeats']
        self.rail_ns = int(round(p[PREFIX + 'rail_time'] * 1e9))
        self.rail_force = p[PREFIX + 'rail_force']
        self.timeout_periods = p[PREFIX + 'timeout_periods']
        if PREFIX + 'frame_id' in mine:
            self.frame_id = mine[PREFIX + 'frame_id'] or None
        if hasattr(self, 'sensor_timeout_ns'):
            self._effective_timeout()

    def set_timeout(self, seconds: float) -> None:
        """The configured time-out, s (the one in force: :attr:`timeout_ns`)."""
        self.sensor_timeout_ns = int(round(seconds * 1e9))
        self._effective_timeout()

    def _effective_timeout(self) -> None:
        floor = int(math.ceil(self.timeout_periods * self.period_ns))
        self.timeout_ns = max(self.sensor_timeout_ns, floor)
        if floor > self.sensor_timeout_ns:
            rate = 1e9 / self.period_ns
            self.note(f'force sensor at {rate:.4g} Hz (period {self.period_ns * 1e-6:.4g} '
                      f'ms) is slower than sensor_timeout '
                      f'{self.sensor_timeout_ns * 1e-6:.4g} ms allows: the time-out in '
                      f'force is {self.timeout_periods:g} sensor periods, '
                      f'{self.timeout_ns * 1e-6:.4g} ms', key='slow')

    def note(self, text: str, key: str | None = None) -> None:
        """Say ``text`` once (per ``key``, default the text)."""
        key = key or text
        if key not in self._noted:
            self._noted.add(key)
            self.notes.append(text)
            self.notify()

    # --- per sample -------------------------------------------------------------------
    def observe_clock(self, now_ns: int) -> None:
        """Lockstep: the time of a /clock tick (the expected stamps follow it)."""
        self.clock_ns = now_ns
        if self.last_valid is None:
            self.last_valid = now_ns

    def accept(self, stamp_ns: int, value: float, now_ns: int,
               frame_id: str | None = None) -> bool:
        """A force sample arrives (``stamp_ns``, ``value`` N) at ``now_ns``: True if it
        is taken, False if refused (counted, :attr:`last_refusal` says why).
        ``frame_id``: its header's (None: not checked)."""
        last = self.last_stamp
        if last is not None or self.mode == 'wall':
            why = self._stamp_refusal(stamp_ns, last, now_ns)
            if why is not None:
                return self._refuse(why, stamp_ns)
        if last is not None:
            intervals = self._intervals
            intervals.append(stamp_ns - last)
            if len(intervals) >= PERIOD_BLOCK or not self.period_ns:
                intervals.sort()
                period = intervals[len(intervals) // 2]
                intervals.clear()
                if period != self.period_ns:
                    self.period_ns = period
                    self._effective_timeout()
        self.last_stamp = stamp_ns
        self._resync.clear()
        self.accepted += 1
        self.last_rx = now_ns
        if self.last_valid is None:
            self.last_valid = now_ns
        if frame_id is not None:
            self._check_frame(frame_id)
        if value - value != 0.0:
            self.nan_samples += 1
            self._new_run(math.nan, now_ns)
        elif value == self._run_value:                 # an exact repeat
            self.last_valid = now_ns
            self.finite_seen = True
            self._run += 1
            self._changes = 0
            if self._run == self.stuck_repeats and self.noisy:
                self._stuck(f'stuck force sensor: the reading {value:.6g} N repeated '
                            f'exactly {self._run} times in a row (a sensor with noise)',
                            value)
        else:
            self.last_valid = now_ns
            self.finite_seen = True
            self._new_run(value, now_ns)
            self._changes += 1
            if self._changes >= self.stuck_repeats > 0:
                self.noisy = True
        return True

    def _new_run(self, value: float, now_ns: int) -> None:
        self._run_value = value
        self._run = 0
        self._run_since = now_ns
        self._vlo, self._vhi = math.inf, -math.inf

    def _stamp_refusal(self, stamp: int, last: int | None, now: int) -> str | None:
        if stamp == 0:
            return 'zero'
        if last is None:
            return None
        if stamp <= last:
            return 'backwards'
        if self.mode == 'lockstep':                   # sim time: the last /clock seen
            clock = self.clock_ns
            ahead = stamp - (clock if clock is not None and clock > last else last)
        else:                                          # the arrivals' steady clock
            ahead = stamp - last - (now - self.last_rx)
        if ahead <= self.stamp_jump_ns:
            return None
        if self._resync and 0 < stamp - self._resync[-1] <= self.stamp_jump_ns:
            self._resync.append(stamp)
        else:
            self._resync = [stamp]
        if len(self._resync) >= RESYNC_SAMPLES:       # the sensor's clock jumped: follow
            self.stamp_resyncs += 1
            self.note(f'force sample stamps jumped by {ahead * 1e-9:.6g} s and went on '
                      f'from there: followed (stamp_resyncs {self.stamp_resyncs})')
            return None
        return 'future' if ahead > self.stamp_future_ns else 'jump'

    def _refuse(self, why: str, stamp: int) -> bool:
        self.refused[why] += 1
        what = {'zero': 'stamp zero', 'backwards': 'stamp not after the last one',
                'future': 'stamp in the far future', 'jump': 'stamp jumped ahead'}[why]
        last = self.last_stamp
        self.last_refusal = (f'force sample refused: {what} ({stamp * 1e-9:.9f} s'
                             + (f', last {last * 1e-9:.9f} s)' if last is not None else ')'))
        if self.refused[why] == 1:
            self.notify()
        return False

    def _check_frame(self, frame_id: str) -> None:
        if self.frame_id is None:
            self.frame_id = frame_id
        elif frame_id != self.frame_id:
            self.frame_mismatches += 1
            self.note(f'force sample in frame_id {frame_id!r}, expected {self.frame_id!r} '
                      f'(counted as frame_mismatches)', key='frame')

    def decide(self, now_ns: int, value: float) -> int:
        """What the controller does with ``value`` (N, the sample just accepted in
        lockstep, the latest one at a wall-clock tick) at ``now_ns``."""
        self._now = now_ns
        if now_ns - self.last_valid >= self.timeout_ns:
            self.enter_timeout(now_ns - self.last_rx < self.timeout_ns)
            return SAFE
        if value - value == 0.0:
            if self.state != 'ok':
                self._set('ok', '')
            d = STEP
        else:
            if self.state == 'ok' or self.state == 'waiting':
                self._set('invalid', 'non-finite force sample: last voltage held')
            d = HOLD
        return d if self.trip is None else SAFE

    def silent(self, now_ns: int) -> bool:
        """Lockstep, at a /clock tick: no force sample (of any value) for the time-out."""
        if self.last_valid is None:
            self.last_valid = now_ns
        last = self.last_rx if self.last_rx is not None else self.last_valid
        return now_ns - last >= self.timeout_ns

    def track(self, now_ns: int) -> None:
        """Not driving (the node disabled): keep the sensor state current."""
        if self.finite_seen and now_ns - self.last_valid < self.timeout_ns \
                and self.state != 'ok':
            self._set('ok', '')

    def applied(self, voltage: float, value: float, decision: int) -> None:
        """After the voltage of a sample (or tick): the stuck sensor and the rail."""
        if voltage < self._vlo:
            self._vlo = voltage
        if voltage > self._vhi:
            self._vhi = voltage
        if self._run >= STUCK_MIN_REPEATS and self.stuck_ns and \
                self._vhi - self._vlo >= self.stuck_voltage \
                and self._now - self._run_since >= self.stuck_ns and self.trip is None:
            self._stuck(f'stuck force sensor: the reading {value:.6g} N unchanged for '
                        f'{(self._now - self._run_since) * 1e-9:.4g} s while the voltage '
                        f'moved {self._vhi - self._vlo:.4g} V', value)
        ctrl = self.ctrl
        v_before, self._v_last = self._v_last, voltage
        if decision != STEP or not self.rail_ns or ctrl is None:
            self._rail_since = None
            return
        if ctrl.saturated and (voltage >= ctrl.voltage_max or voltage <= ctrl.voltage_min):
            error = abs(ctrl.reference - value)
            if self._rail_since is None:
                self._rail_since, self._rail_error = self._now, error
                self._rail_force = value
                self._rail_step = voltage - v_before if v_before == v_before else 0.0
                self._rail_checked = False
            elif not self._rail_checked and \
                    self._now - self._rail_since >= max(self.rail_ns, self.timeout_ns):
                self._rail_checked = True
                moved = (value - self._rail_force) * math.copysign(1.0, self._rail_step)
                followed = self._rail_step != 0.0 and moved >= self.rail_force
                if self._rail_error - error < self.rail_force and not followed \
                        and self.trip is None:
                    self.rail_trips += 1
                    self._trip(f'voltage at the rail ({voltage:g} V) for '
                               f'{(self._now - self._rail_since) * 1e-9:.4g} s and the '
                               f'force {value:.6g} N not following the reference '
                               f'{ctrl.reference:.6g} N', value)
        else:
            self._rail_since = None

    # --- state ------------------------------------------------------------------------
    def _set(self, state: str, reason: str) -> None:
        if state == 'timeout' and self.state != 'timeout':
            self.timeouts += 1
        elif state == 'ok' and self.state == 'timeout':
            self.resumes += 1
        changed = state != self.state or reason != self.reason
        self.state = state
        self.reason = reason
        if changed:
            self.notify()

    def enter_timeout(self, non_finite: bool) -> None:
        """Safe voltage from now on; the reason follows what the sensor does (non-finite
        samples or none), also while already timed out."""
        if self.state != 'timeout' or self._timeout_non_finite != non_finite:
            self._timeout_non_finite = non_finite
            what = 'non-finite force samples' if non_finite else 'no force sample'
            clock = 'sim' if self.mode == 'lockstep' else 'wall'
            safe = f' {self.ctrl.safe_voltage:g} V' if self.ctrl is not None else ''
            self._set('timeout', f'{what} for {self.timeout_ns * 1e-9:g} s ({clock} '
                                 f'time): safe_voltage{safe} applied')

    def _stuck(self, reason: str, value: float) -> None:
        if self.trip is None:
            self.stuck_trips += 1
            self._trip(reason, value)

    def _trip(self, reason: str, value: float) -> None:
        self.trip = {'reason': reason + ': safe_voltage held', 'force_N': float(value),
                     'sample': self.accepted - 1}
        self.notify()

    def clear_trip(self) -> bool:
        """Regulate again (the node: ``~/enable`` true); False if not tripped."""
        if self.trip is None:
            return False
        self.trip = None
        self._run_value = math.nan
        self._run = 0
        self._changes = 0
        self._rail_since = None
        self.notify()
        return True

    def status(self) -> dict[str, Any]:
        """The counters for /diagnostics (plain values)."""
        return {'sensor_timeout_effective_s': self.timeout_ns * 1e-9,
                'sensor_period_s': self.period_ns * 1e-9,
                'stamps_zero': self.refused['zero'],
                'stamps_backwards': self.refused['backwards'],
                'stamps_future': self.refused['future'],
                'stamps_jump': self.refused['jump'],
                'stamp_resyncs': self.stamp_resyncs,
                'last_refusal': self.last_refusal,
                'frame_id': self.frame_id or '',
                'frame_mismatches': self.frame_mismatches,
                'stuck_trips': self.stuck_trips, 'rail_trips': self.rail_trips,
                'sensor_notes': ' | '.join(self.notes)}
