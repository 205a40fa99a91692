"""The sensor supervisor (control/supervisor.py) on its own: non-finite samples, the
time-out and the bumpless resume, every kind of refused stamp, the stuck sensor, the
voltage at the rail, a sensor slower than the time-out, its parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from piezo_force_control.control.runtime import ForceController
from piezo_force_control.control.supervisor import (HOLD, PREFIX, SAFE, STEP,
                                                    SensorSupervisor, drive,
                                                    supervisor_parameter_specs)
from piezo_force_control.errors import InputError

T_NS = 100_000                    # 10 kHz
TIMEOUT = 5e-4                    # s, 5 periods


def _pi(**limits) -> ForceController:
    """A PI (kp 2000 V/N, ki 2e6 V/N/s) at 10 kHz: a controller with a state."""
    dt = T_NS * 1e-9
    return ForceController([[1.0]], [[dt]], [[2e6]], [[2000.0]], dt, **limits)


def _run(sup, ctrl, values, reference=1e-3, start=0):
    """Lockstep: one sample per value (None: no sample, the /clock tick); the voltages
    and the decisions (None: refused or silent)."""
    out, decisions = [], []
    for i, y in enumerate(values):
        t = (start + i) * T_NS
        if y is None or not sup.accept(t, y, t):
            sup.observe_clock(t)
            if sup.silent(t):
                sup.enter_timeout(False)
                out.append(ctrl.hold())
            else:
                out.append(out[-1] if out else 0.0)
            decisions.append(None)
            continue
        d = sup.decide(t, y)
        v = drive(ctrl, d, y, reference)
        sup.applied(v, y, d)
        out.append(v)
        decisions.append(d)
    return np.array(out), decisions


def _noisy(n, level=1e-3, seed=0):
    return list(level + 2e-6 * np.random.default_rng(seed).standard_normal(n))


def test_nan_holds_the_last_voltage_then_the_safe_voltage_then_resumes_bumplessly():
    ctrl, sup = _pi(), SensorSupervisor(TIMEOUT, ctrl=None)
    sup.ctrl = ctrl
    values = _noisy(100) + [math.nan] * 20 + _noisy(50, seed=1)
    u, d = _run(sup, ctrl, values, reference=2e-3)
    assert d[99] == STEP and d[100:104] == [HOLD] * 4 and d[104:120] == [SAFE] * 16
    assert np.all(u[100:104] == u[99]) and abs(u[99]) > 1.0      # held for < timeout
    assert np.all(u[104:120] == ctrl.safe_voltage)                # 5 periods: safe
    assert d[120] == STEP and abs(u[120] - u[119]) < 0.1          # resumed bumplessly
    assert (sup.nan_samples, sup.timeouts, sup.resumes) == (20, 1, 1)
    assert sup.state == 'ok' and sup.trip is None


def test_a_silent_sensor_is_safe_within_the_timeout_plus_one_period():
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl)
    u, d = _run(sup, ctrl, _noisy(50) + [None] * 30)
    first_safe = next(i for i in range(50, 80) if u[i] == ctrl.safe_voltage)
    assert (first_safe - 49) * T_NS <= TIMEOUT * 1e9 + T_NS       # fault -> safe
    assert np.all(u[first_safe:80] == ctrl.safe_voltage)
    assert 'no force sample for 0.0005 s (sim time): safe_voltage 0 V applied' in sup.reason
    assert sup.state == 'timeout' and sup.timeouts == 1
    u, d = _run(sup, ctrl, _noisy(10, seed=2), start=80)
    assert d[0] == STEP and sup.resumes == 1 and sup.state == 'ok'


@pytest.mark.parametrize('mode', ['lockstep', 'wall'])
@pytest.mark.parametrize('kind, stamp, counter', [
    ('zero', lambda t: 0, 'zero'),
    ('backwards', lambda t: t - 5 * T_NS, 'backwards'),
    ('repeated', lambda t: t - T_NS, 'backwards'),
    ('far future', lambda t: t + 10**18, 'future'),
    ('jump', lambda t: t + 300_000_000, 'jump'),
])
def test_a_bad_stamp_is_refused_counted_and_the_loop_goes_on(mode, kind, stamp, counter):
    sup = SensorSupervisor(TIMEOUT, mode)
    base = 10**12                        # the sensor's epoch (wall: any clock)
    for k in range(20):
        assert sup.accept(base + k * T_NS, 1e-3, base + k * T_NS)
    t = base + 20 * T_NS
    assert not sup.accept(stamp(t), 5e-3, t)
    assert sup.refused[counter] == 1 and sum(sup.refused.values()) == 1
    assert sup.last_refusal.startswith('force sample refused: ')
    for k in range(20, 40):              # the real samples keep being taken
        assert sup.accept(base + k * T_NS, 1e-3, base + k * T_NS)
    assert sup.last_stamp == base + 39 * T_NS and sup.accepted == 40
    assert sup.status()[f'stamps_{counter}'] == 1


def test_the_issue_case_one_far_future_sample_never_stops_the_answers():
    """One foreign sample stamped far ahead: every real sample after it is still
    stepped (before, 'stamp > answered' stayed false forever)."""
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl)
    _run(sup, ctrl, _noisy(100))
    assert not sup.accept(2**62, 0.0, 2**62)
    u, d = _run(sup, ctrl, _noisy(100, seed=3), start=100)
    assert d == [STEP] * 100 and sup.refused['future'] == 1 and sup.state == 'ok'


def test_a_sensor_clock_that_really_jumped_is_followed_after_three_samples():
    sup = SensorSupervisor(TIMEOUT, 'lockstep')
    for k in range(10):
        assert sup.accept(k * T_NS, 1e-3, k * T_NS)
    jumped = [10**10 + k * T_NS for k in range(5)]
    taken = [sup.accept(t, 1e-3, t) for t in jumped]
    assert taken == [False, False, True, True, True]
    assert sup.refused['jump'] + sup.refused['future'] == 2 and sup.stamp_resyncs == 1
    assert any('jumped' in note for note in sup.notes)


def test_a_silent_gap_in_sim_time_is_no_jump():
    sup = SensorSupervisor(TIMEOUT, 'lockstep')
    for k in range(10):
        assert sup.accept(k * T_NS, 1e-3, k * T_NS)
    t = 10 * T_NS + 2 * 10**9            # 2 s of sim time without a sample, /clock on
    sup.observe_clock(t)
    assert sup.accept(t, 1e-3, t) and sum(sup.refused.values()) == 0


def test_wall_mode_a_late_sample_is_no_jump_but_a_stamp_far_ahead_of_the_clock_is():
    sup = SensorSupervisor(0.2, 'wall')
    now = 5 * 10**9
    for k in range(10):
        assert sup.accept(now + k * 10**6, 1e-3, now + k * 10**6)
    # 0.5 s silent: stamps and arrivals advance together
    assert sup.accept(now + 509 * 10**6, 1e-3, now + 509 * 10**6)
    assert not sup.accept(now + 520 * 10**6 + 10**9, 1e-3, now + 510 * 10**6)


def test_a_stuck_reading_under_a_moving_voltage_trips_latched_and_clears():
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl)
    u, d = _run(sup, ctrl, _noisy(200, level=3e-3) + [0.0] * 100, reference=3e-3)
    trip_at = next(i for i in range(200, 300) if d[i] == SAFE)
    assert sup.trip is not None and 'stuck force sensor' in sup.trip['reason']
    assert 'unchanged' in sup.trip['reason'] and sup.stuck_trips == 1
    assert (trip_at - 200) * T_NS <= 1e6 + 2 * T_NS          # stuck_time + a period
    assert np.all(u[trip_at:] == ctrl.safe_voltage)           # latched
    u2, d2 = _run(sup, ctrl, _noisy(5, seed=4), start=300)
    assert d2 == [SAFE] * 5                                    # still tripped
    assert sup.clear_trip() and sup.trip is None and not sup.clear_trip()
    u3, d3 = _run(sup, ctrl, _noisy(5, seed=5), start=305)
    assert d3 == [STEP] * 5 and abs(u3[0] - ctrl.safe_voltage) < 1.0   # bumpless


def test_exact_repeats_of_a_noisy_sensor_trip_a_noise_free_one_does_not():
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl)
    for k in range(300):                          # idle: the safe voltage held
        t = k * T_NS
        y = 1e-3 + 2e-6 * math.sin(k) if k < 150 else 1e-3
        assert sup.accept(t, y, t)
        d = sup.decide(t, y)
        sup.applied(drive(ctrl, d, y, 0.0, hold=True), y, SAFE)
    assert sup.noisy and sup.trip is not None and 'repeated exactly 100 times' in \
        sup.trip['reason']
    quiet = SensorSupervisor(TIMEOUT, ctrl=_pi())
    for k in range(300):                          # a noise-free sensor at rest
        assert quiet.accept(k * T_NS, 0.0, k * T_NS)
        quiet.decide(k * T_NS, 0.0)
        quiet.applied(0.0, 0.0, SAFE)
    assert not quiet.noisy and quiet.trip is None


def test_the_voltage_at_the_rail_with_the_force_not_following_trips():
    ctrl = _pi(voltage_max=10.0)
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl)
    flat = _noisy(200, level=1e-3, seed=6)        # the force does not follow at all
    u, d = _run(sup, ctrl, flat, reference=8e-3)
    assert sup.trip is not None and sup.rail_trips == 1
    assert 'voltage at the rail (10 V)' in sup.trip['reason']
    following = SensorSupervisor(TIMEOUT, ctrl=_pi(voltage_max=10.0))
    rising = list(1e-3 + 1e-5 * np.arange(200))   # the force rises at the rail
    _run(following, following.ctrl, rising, reference=8e-3)
    assert following.trip is None


def test_a_sensor_slower_than_the_timeout_raises_it_and_says_so_once():
    """Wall mode, a 1 kHz sensor against the default 0.5 ms at 10 kHz ticks: no chatter,
    one note with the rate, the raised time-out still takes a stop to the safe voltage."""
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, 'wall', ctrl=ctrl)
    decisions = []
    for tick in range(2000):                  # 10 kHz ticks, a sample every 10th
        now = 10**9 + tick * T_NS
        if tick % 10 == 0 and tick < 1500:
            assert sup.accept(now, 1e-3 + 1e-6 * math.sin(tick), now)
        if sup.last_rx is not None:
            d = sup.decide(now, 1e-3)
            sup.applied(drive(ctrl, d, 1e-3, 1e-3), 1e-3, d)
            decisions.append((now, d))
    assert sup.period_ns == 1_000_000 and sup.timeout_ns == 3_000_000
    assert len(sup.notes) == 1 and '1000 Hz' in sup.notes[0] and '3 ms' in sup.notes[0]
    # one before the sensor's second sample (its period still unknown), one at the stop
    assert sup.timeouts == 2
    safe = [now for now, d in decisions if d == SAFE]
    assert safe and safe[0] - (10**9 + 1490 * T_NS) <= 3_000_000 + T_NS
    assert all(d != SAFE for now, d in decisions
               if 10**9 + 400 * T_NS <= now < 10**9 + 1500 * T_NS)


def test_a_wrong_frame_id_is_counted_and_said_once():
    sup = SensorSupervisor(TIMEOUT)
    for k in range(5):
        sup.accept(k * T_NS, 1e-3, k * T_NS, 'force_sensor' if k != 3 else 'other')
    assert sup.frame_id == 'force_sensor' and sup.frame_mismatches == 1
    assert len(sup.notes) == 1 and "'other'" in sup.notes[0]


def test_parameters_are_specified_checked_and_applied():
    specs = supervisor_parameter_specs()
    assert all(s.name.startswith(PREFIX) and s.description for s in specs)
    sup = SensorSupervisor(TIMEOUT)
    with pytest.raises(InputError, match='supervisor.stuck_time'):
        sup.configure({PREFIX + 'stuck_time': -1.0}, 'controller')
    assert sup.stuck_ns == 1_000_000                         # nothing changed
    sup.configure({PREFIX + 'stuck_time': 2e-3, PREFIX + 'rail_time': 0.0})
    assert sup.stuck_ns == 2_000_000 and sup.rail_ns == 0
    from piezo_force_control.bringup.setup import _CONTROLLER_NODE_NAMES
    assert {s.name for s in specs} <= set(_CONTROLLER_NODE_NAMES)


def _closed_loop(sup, ctrl, n, gain=2.6e-4, reference=8e-3, on_sample=None, seed=9):
    """A static plant (F = gain V, N/V: the rigid object's αO/sp) with 2 µN of sensor
    noise under the PI and the supervisor; ``on_sample(k)`` may change limits or return
    a reading that replaces the plant's (a broken sensor)."""
    noise = 2e-6 * np.random.default_rng(seed).standard_normal(n)
    v, forces = 0.0, []
    for k in range(n):
        t = k * T_NS
        y = gain * v + noise[k]
        if on_sample is not None:
            replaced = on_sample(k)
            if replaced is not None:
                y = replaced + noise[k]
        assert sup.accept(t, y, t)
        d = sup.decide(t, y)
        v = drive(ctrl, d, y, reference)
        sup.applied(v, y, d)
        forces.append(gain * v)
    return np.array(forces)


def test_a_voltage_limit_lowered_below_the_hold_does_not_trip_the_rail_rule():
    """Holding 8 mN (31 V) and voltage_max lowered to 20 V: the voltage is clamped down
    and the force follows it down, so the force is following; a sensor that reads nothing
    while the voltage runs to the same rail trips."""
    ctrl = _pi()
    sup = SensorSupervisor(TIMEOUT, ctrl=ctrl, params={PREFIX + 'stuck_repeats': 0})

    def lower(k):
        if k == 3000:
            ctrl.set_limits(-100.0, 20.0, ctrl.reference_min, ctrl.max_force)
    forces = _closed_loop(sup, ctrl, 6000, on_sample=lower)
    assert abs(forces[2999] - 8e-3) < 1e-4                    # held before
    assert sup.trip is None and sup.rail_trips == 0
    assert np.all(forces[3001:] <= 2.6e-4 * 20.0 + 1e-12)      # the new limit in force

    ctrl = _pi()
    broken = SensorSupervisor(TIMEOUT, ctrl=ctrl, params={PREFIX + 'stuck_repeats': 0})
    _closed_loop(broken, ctrl, 6000, on_sample=lambda k: 0.0 if k >= 3000 else None)
    assert broken.trip is not None and broken.rail_trips == 1


def test_a_held_sample_beyond_the_envelope_trips_latched():
    """The grasp's idle, approach and release phases hold the safe voltage without
    stepping the controller: the envelope judges those samples too (a force beyond
    max_force trips, latched; NaN, or a force within it, does not)."""
    ctrl = _pi(max_force=4e-3)
    ctrl.arm_trip()
    assert drive(ctrl, STEP, 3e-3, 3e-3, hold=True) == ctrl.safe_voltage
    assert drive(ctrl, HOLD, math.nan, 3e-3, hold=True) == ctrl.safe_voltage
    assert ctrl.trip is None
    assert drive(ctrl, STEP, 8e-3, 3e-3, hold=True) == ctrl.safe_voltage
    assert ctrl.trip is not None and 'max_force' in ctrl.trip['reason']
    assert drive(ctrl, STEP, 1e-3, 3e-3) == ctrl.safe_voltage      # latched
    assert ctrl.clear_trip() and ctrl.trip is None
    unarmed = _pi(max_force=4e-3)
    drive(unarmed, STEP, 8e-3, 3e-3, hold=True)
    assert unarmed.trip is None
