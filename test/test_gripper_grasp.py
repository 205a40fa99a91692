"""The gripper in-process: position loop, grasp sequence, object between the tips (no ROS)."""

import numpy as np
import pytest

from piezo_force_control.control.position_loop import PositionLoop
from piezo_force_control.errors import InputError
from piezo_force_control.physics import CantileverPlant
from piezo_force_control.bringup.setup import GripperSetup, run_in_process
from piezo_force_control.control.grasp import PHASE_CODES, GraspSequencer
from piezo_force_control.sim.gripper import Finger, run_gripper

T = 1e-4


@pytest.fixture(scope='module')
def controller_factory():
    from piezo_force_control.control.designer import design_in_process
    design = design_in_process(GripperSetup.default().controller_design_params())
    return design.controller


def _grasp(preset, controller_factory, **grasp):
    overrides = {'controller': {f'grasp.{k}': v for k, v in grasp.items()}}
    setup = GripperSetup.default(object_preset=preset, overrides=overrides)
    result, seq = run_in_process(setup, controller_factory(), stop_when_finished=True)
    return setup, result, seq


# --- position loop ------------------------------------------------------------------------

def test_position_loop_margins_and_limits():
    loop = PositionLoop(T)
    m = loop.margins()
    assert 95 < m['crossover_hz'] < 105
    assert m['phase_margin_deg'] > 70 and m['gain_margin_db'] > 15
    for scale in (1 - 0.127, 1 + 0.127):          # the piezo gain's uncertainty
        mm = loop.margins(gain_scale=scale)
        assert mm['phase_margin_deg'] > 70 and mm['gain_margin_db'] > 15
    assert loop.margins(resonance_scale=0.9)['gain_margin_db'] > 8
    with pytest.raises(InputError, match='position_loop.crossover'):
        PositionLoop(T, {'position_loop.crossover': 400.0})
    with pytest.raises(InputError, match='crossover'):           # no notch: < 14 Hz
        PositionLoop(T, {'position_loop.notch': False, 'position_loop.crossover': 50.0})
    with pytest.raises(InputError, match='voltage_max'):
        PositionLoop(T, {'position_loop.voltage_max': -200.0})


@pytest.mark.parametrize('bad, reason', [
    ({'contact.stiffness': 1e3}, 'the finger has no such block'),
    ({'object.preset': 'rigid'}, 'the finger has no such block'),
    ({'second_mode.enabled': True}, 'one mode, sensed at t_k'),
    ({'acquisition.latency': 5e-5}, 'one mode, sensed at t_k'),
    ({'position_loop.crossover': 400.0}, 'position_loop.crossover'),
    ({'dynamics.a': -1.0}, 'dynamics.a'),
])
def test_bringup_refuses_a_bad_finger_as_the_finger_does_without_kernels(bad, reason):
    """``Finger.check`` (bringup's check before any node starts, no plant built) refuses
    what the finger's constructor refuses, with the same line; a good file gives the
    finger's sample period."""
    with pytest.raises(InputError, match=reason) as built:
        Finger(bad, where='finger.yaml')
    with pytest.raises(InputError, match=reason) as checked:
        Finger.check(bad, where='finger.yaml')
    assert str(checked.value) == str(built.value)
    with pytest.raises(InputError, match=reason):
        GripperSetup.default(object_preset='flexible', overrides={'finger': bad})
    assert Finger.check({'sample_rate': 5000.0}) == Finger({'sample_rate': 5000.0}).sample_period
    with pytest.raises(InputError, match='must equal the cantilever'):
        GripperSetup.default(overrides={'finger': {'sample_rate': 5000.0}})


class _FreeTip:
    """The finger's tip alone, the test's own: ``a q'' + b q' + q = psi - sp F`` over a
    sample with psi and the load F held (exact ZOH), from the finger's dynamics.*."""

    def __init__(self, params):
        import scipy.linalg
        a, b, self.sp = params['dynamics.a'], params['dynamics.b'], params['dynamics.sp']
        block = np.zeros((3, 3))
        block[:2, :2] = [[0.0, 1.0], [-1.0 / a, -b / a]]
        block[1, 2] = 1.0 / a
        e = scipy.linalg.expm(block * T)
        self.phi, self.gam = e[:2, :2], e[:2, 2]
        self.x = np.zeros(2)

    @property
    def q(self) -> float:
        return float(self.x[0])

    def advance(self, psi: float, load: float = 0.0) -> None:
        self.x = self.phi @ self.x + self.gam * (psi - self.sp * load)


def test_free_finger_tracks_a_step_without_ringing_and_rejects_its_load():
    finger = Finger(GripperSetup.default(object_preset='none').finger_params())
    tip = _FreeTip(finger.plant.params)

    def step(reference, load=0.0, force_reference=0.0):
        tip.advance(finger.step(tip.q, reference, load, force_reference), load)

    n = 600
    q = np.empty(n)
    for k in range(n):
        q[k] = tip.q
        step(5e-6 if k >= 100 else 0.0)
    after = q[100:]
    # the notch: a 5 um step settles within 5 ms and does not ring the 732 Hz resonance
    assert np.max(after) < 5e-6 * 1.05
    settled = np.nonzero(np.abs(after - 5e-6) > 0.02 * 5e-6)[0]
    assert settled[-1] * T < 5e-3
    assert abs(q[-1] - 5e-6) < 2e-8
    assert finger.position == q[-1]                    # what the finger sensed last
    # a tip load with its feedforward (force set-point > 0): the finger holds
    for k in range(300):
        step(5e-6, 8e-3 if k >= 10 else 0.0, force_reference=8e-3)
    assert abs(tip.q - 5e-6) < 2e-7
    # voltage limits: a reference out of reach saturates, and the loop recovers
    for _ in range(300):
        step(1e-3)
    assert finger.loop.voltage == 100.0 and finger.loop.saturated_samples > 0
    for _ in range(600):
        step(5e-6)
    assert abs(tip.q - 5e-6) < 1e-7          # anti-windup: no long excursion


# --- the sequencer alone ------------------------------------------------------------------

def test_sequencer_detects_contact_and_runs_the_script():
    seq = GraspSequencer({'grasp.start_delay': 0.001, 'grasp.settle_time': 0.002,
                          'grasp.regulate_time': 0.003, 'grasp.hold_time': 0.001,
                          'grasp.release_time': 0.001, 'grasp.open_settle': 0.001}, T)
    forces = [0.0] * 40 + [1e-4] * 2 + [0.0] + [1e-4] * 200   # a 2-sample blip: no contact
    cmds = [seq.step(f) for f in forces]
    assert seq.contact_sample == 45                  # 3rd consecutive sample above 50 uN
    assert seq.step_sample == seq.contact_sample + 20
    assert cmds[seq.step_sample].force_reference == pytest.approx(8e-3)
    assert not cmds[seq.step_sample].hold and cmds[seq.step_sample - 1].hold
    # the finger stopped where contact was detected
    assert cmds[60].finger_reference == seq.contact_position
    assert cmds[5].hold and cmds[5].finger_reference == 0.0            # idle
    assert cmds[20].finger_reference == pytest.approx(11 * 2.5e-4 * T)  # approach speed
    phases = [p for _, p in seq.events]
    assert phases[:5] == ['idle', 'approach', 'settle', 'regulate', 'hold']
    for _ in range(500):
        seq.step(0.0)
    assert seq.phase == 'done' and seq.finished and seq.step(0.0).hold


def test_sequencer_presses_on_to_the_touch_force_then_settles():
    """After the contact the reference goes on until the force has been at touch_force
    (at most half the set-point) for contact_samples samples; on an object too soft to
    reach it, until the travel limit plus settle_time; without touch_force, at once."""
    base = {'grasp.start_delay': 0.0, 'grasp.settle_time': 0.002, 'grasp.touch_force': 2e-4}
    seq = GraspSequencer(base, T)
    assert seq.press_force == 2e-4
    ramp = [min(1e-5 * k, 1e-2) for k in range(400)]          # 10 uN a sample
    cmds = [seq.step(f) for f in ramp]
    assert seq.contact_sample == 8                              # 3rd above 50 uN (k = 6..)
    settle = next(k for k, p in seq.events if p == 'settle')
    assert settle == 22                                         # 3rd at >= 200 uN (k = 20..)
    assert cmds[settle - 1].finger_reference > cmds[seq.contact_sample].finger_reference
    assert cmds[settle + 5].finger_reference == cmds[settle].finger_reference
    assert GraspSequencer({**base, 'grasp.force_setpoint': 3e-4}, T).press_force == 1.5e-4
    assert GraspSequencer({**base, 'grasp.force_setpoint': 1e-4}, T).press_force == 0.0
    # too soft: the reference reaches its travel limit, settle_time later the press ends
    soft = GraspSequencer({**base, 'grasp.approach_travel': 1e-7}, T)
    for _ in range(60):
        soft.step(1e-4)
    events = dict((p, k) for k, p in soft.events)
    assert 'settle' in events and events['settle'] > soft.n_settle   # not before the limit
    with pytest.raises(InputError, match='touch_force'):
        GraspSequencer({'grasp.touch_force': 1e-5}, T)


def test_sequencer_analysis_is_the_schroeder_multisine_around_the_setpoint():
    freqs = [5.0, 40.0, 320.0]
    seq = GraspSequencer({'grasp.start_delay': 0.001, 'grasp.settle_time': 0.001,
                          'grasp.regulate_time': 0.001, 'grasp.hold_time': 0.001,
                          'grasp.analysis.frequencies': freqs,
                          'grasp.analysis.duration': 0.2, 'grasp.analysis.run_in': 0.0}, T)
    cmds = [seq.step(1e-4) for _ in range(2500)]
    start = dict((p, k) for k, p in seq.events)['analysis']
    ref = np.array([c.force_reference for c in cmds[start:start + 2000]])
    tau = np.arange(2000) * T
    phases = -np.pi * np.arange(3) * np.arange(1, 4) / 3
    expected = 8e-3 + 4e-4 * sum(np.sin(2 * np.pi * f * tau + ph)
                                 for f, ph in zip(freqs, phases))
    np.testing.assert_allclose(ref, expected, rtol=0, atol=1e-15)
    assert seq.phase != 'analysis'                   # 0.2 s later it moved on (release)


def test_sequencer_aborts_to_the_safe_state():
    seq = GraspSequencer({}, T)
    for _ in range(400):
        seq.step(0.0)
    for _ in range(200):
        cmd = seq.step(1e-3)
    assert seq.phase in ('settle', 'regulate')
    cmd = seq.step(0.02)                            # above max_force 15 mN
    assert seq.phase == 'aborted' and 'max_force' in seq.reason
    assert cmd.hold and cmd.finger_reference == 0.0 and cmd.phase == PHASE_CODES['aborted']
    assert seq.step(0.0).hold                         # final
    # no contact within the approach travel: abort with the reason, finger opens
    seq = GraspSequencer({'grasp.approach_travel': 5e-6}, T)
    for _ in range(3000):
        cmd = seq.step(0.0)
    assert seq.phase == 'aborted' and 'no contact within approach_travel' in seq.reason
    assert cmd.finger_reference == 0.0 and cmd.hold
    # bad scripts are refused before anything runs
    with pytest.raises(InputError, match='force_setpoint: must be < grasp.max_force'):
        GraspSequencer({'grasp.force_setpoint': 0.02}, T)
    with pytest.raises(InputError, match='whole number of periods'):
        GraspSequencer({'grasp.analysis.frequencies': [7.0]}, T)
    with pytest.raises(InputError, match='max_force'):
        GraspSequencer({'grasp.analysis.frequencies': [5.0, 10.0],
                        'grasp.analysis.amplitude': 4e-3}, T)


# --- the whole gripper in-process ---------------------------------------------------------

@pytest.mark.parametrize('preset', ['flexible', 'rigid'])
def test_grasp_in_process_reaches_8mN_without_overshoot(preset, controller_factory):
    setup, result, seq = _grasp(preset, controller_factory,
                                **{'analysis.frequencies': [0.0]})
    assert seq.phase == 'done', seq.reason
    fig = result.figures()
    # the paper: response time ~10 ms, no overshoot; the finger compresses the object too
    assert fig['response_time_s'] < 0.012, fig
    # (measured 0.04 % on both since the tips are integrated together; the rigid one
    # overshot by 0.3-0.8 % while they exchanged their positions once per sample)
    assert fig['overshoot'] < 0.002, fig
    assert fig['static_error'] < 0.001, fig
    assert fig['peak_force_grasp_n'] < 8.02e-3
    # contact: 3 consecutive samples above 50 uN made it, not earlier ones
    k = seq.contact_sample
    above = result.force > 5e-5
    assert np.all(above[k - 2:k + 1])
    assert not any(np.all(above[j - 2:j + 1]) for j in range(2, k))
    # then the press to touch_force (gripper.yaml), contact_samples in a row, and settle
    settle = next(e['sample'] for e in seq.summary()['events'] if e['phase'] == 'settle')
    assert settle >= k and seq.press_force > 0
    assert result.phase[settle] == PHASE_CODES['settle'] and result.phase[settle - 1] == \
        PHASE_CODES['approach']
    assert np.all(result.force[settle - 2:settle + 1] >= seq.press_force)
    if result.force[k] < seq.press_force:           # the flexible object: a press at all
        assert not np.all(result.force[settle - 3:settle] >= seq.press_force)
    # released and opened: no force, finger back, voltage safe
    assert result.force[-1] < 5e-5 and abs(result.finger_position[-1]) < 5e-7
    assert result.voltage_command[-1] == 0.0
    # the finger held during the squeeze (load feedforward + integral action, the latter
    # at position_loop.squeeze_integral_gain: 0.3 of it trades up to 0.7 um of drift in
    # these 60 ms for a third of the rigid object's overshoot; at 1: 0.07 um)
    squeeze = slice(seq.step_sample + 100, seq.step_sample + 600)
    assert np.ptp(result.finger_position[squeeze]) < 1e-6


def test_stiff_surprise_aborts_and_opens(controller_factory):
    # a fragile object (max_force 0.2 mN): the finger's press after the touch (0.25 mN on
    # the rigid object: the finger lags its approach ramp) exceeds it
    setup = GripperSetup.default(object_preset='rigid', overrides={'controller': {
        'grasp.max_force': 2e-4, 'grasp.force_setpoint': 1.5e-4,
        'grasp.analysis.frequencies': [0.0]}})
    result, seq = run_in_process(setup, controller_factory(), steps=1500)
    assert seq.phase == 'aborted' and 'max_force' in seq.reason and 'settle' in seq.reason
    k = [e['sample'] for e in seq.summary()['events'] if e['phase'] == 'aborted'][0]
    assert np.all(result.voltage_command[k:] == 0.0)          # safe voltage at once
    assert np.all(result.finger_reference[k:] == 0.0)         # finger opens
    assert abs(result.finger_position[-1]) < 1e-7 and abs(result.force[-1]) < 2e-5
    assert np.all(result.phase[k:] == PHASE_CODES['aborted'])
    # no contact at all: the approach gives up after its travel, and opens
    setup = GripperSetup.default(object_preset='rigid', gap=5e-5)
    result, seq = run_in_process(setup, controller_factory(), steps=2500)
    assert seq.phase == 'aborted' and 'no contact' in seq.reason
    assert abs(result.finger_position[-1]) < 1e-7 and np.all(result.force < 5e-5)


def test_coupling_converges_to_the_fine_step_solution():
    """The paired tips at 10 kHz against the same physics at 100 kHz: a finger pressing
    the object against the force cantilever at rest (the touch is sub-stepped)."""
    finals, touches = {}, {}
    for rate in (1e4, 1e5):
        for preset in ('flexible', 'rigid'):
            setup = GripperSetup.default(object_preset=preset, overrides={
                'cantilever': {'sample_rate': rate}, 'finger': {'sample_rate': rate}})
            plant = CantileverPlant(setup.cantilever_plant_params())
            finger = Finger(setup.finger_params())

            class Hold:
                def step(self, force, reference):
                    return 0.0
            n = int(0.2 * rate)
            t = np.arange(n) / rate
            p = np.minimum(11e-6, 2.5e-4 * t)
            res = run_gripper(plant, finger, Hold(), n, finger_reference=p)
            f = res.sim.force_true
            finals[preset, rate] = float(np.mean(f[-int(0.005 * rate):]))
            touch = int(np.argmax(f > 1e-6))
            touches[preset, rate] = float(np.max(f[touch:touch + int(0.005 * rate)]))
    for preset in ('flexible', 'rigid'):
        assert finals[preset, 1e4] == pytest.approx(finals[preset, 1e5], rel=0.005), finals
        assert finals[preset, 1e4] > 1e-4
        # the touch itself (sub-stepped sample): 0.35 vs 0.38 mN on the rigid object
        # (2.2 mN with the touch resolved to whole samples; 0.40 mN at 1 MHz)
        assert touches[preset, 1e4] == pytest.approx(touches[preset, 1e5], rel=0.15), touches


@pytest.mark.parametrize('stiffness, damping, mass', [
    (1e4, 0.1, 1e-8), (4e3, 0.05, 1e-8), (3e2, 0.01, 1e-9), (1e5, 0.0, 1e-7)])
def test_coupling_stays_stable_on_a_lightly_damped_object(stiffness, damping, mass):
    """A finger pressing a lightly damped object (between the presets: the sweep's damping
    is 3.5x higher at 10 kN/m) against the force cantilever at rest, no force loop: the
    10 kHz gripper settles where the 100 kHz one does. (With the tips integrated apart and
    exchanged once per sample, until issue 14: 10 kN/m diverged to 1e15 N at 10 kHz,
    0.49 mN at 100 kHz; 4 kN/m rang at 1.2 +- 2.6 mN against 0.46 mN.)"""
    finals, spread = {}, {}
    for rate in (1e4, 1e5):
        setup = GripperSetup.default(object_preset='custom', overrides={
            'cantilever': {'sample_rate': rate, 'object.stiffness': stiffness,
                           'object.damping': damping, 'object.mass': mass},
            'finger': {'sample_rate': rate}})
        plant = CantileverPlant(setup.cantilever_plant_params())

        class Hold:
            def step(self, force, reference):
                return 0.0
        n = int(0.1 * rate)
        p = np.minimum(11e-6, 2.5e-4 * np.arange(n) / rate)
        with np.errstate(all='ignore'):
            res = run_gripper(plant, Finger(setup.finger_params()), Hold(), n,
                              finger_reference=p)
        tail = res.sim.force_true[-int(0.01 * rate):]
        finals[rate], spread[rate] = float(np.mean(tail)), float(np.std(tail))
    assert finals[1e5] > 1e-4 and spread[1e5] < 0.01 * finals[1e5], (finals, spread)
    assert finals[1e4] == pytest.approx(finals[1e5], rel=0.01), finals
    assert spread[1e4] < 0.01 * finals[1e5], spread


@pytest.mark.parametrize('stiffness, damping', [(3e2, 0.01), (4e3, 0.2), (1e4, 0.1),
                                               (1e5, 0.0)])
def test_paired_mechanics_equal_an_independent_two_tip_reference(stiffness, damping):
    """The package's paired plant (kernel, paired_finger block) against the reference's own
    equations and discretization, both piezos driven open loop, the object pressed from t
    = 0: the same force to rounding (a mistake in the kernel's coupling terms, a sign, a
    wrong compliance, shows at the 1e-3 level at once)."""
    from monolithic_gripper import pressed
    n = 3000
    t = np.arange(n) * T
    u_c = 10.0 * np.sin(2 * np.pi * 40.0 * t) - 5.0 * (t > 0.1)
    u_f = 50.0 + 15.0 * np.sin(2 * np.pi * 7.0 * t) + 20.0 * (t > 0.2)
    reference = pressed(stiffness, damping, u_c, u_f)
    setup = GripperSetup.default(object_preset='custom', gap=0.0, overrides={'cantilever': {
        'object.stiffness': stiffness, 'object.damping': damping, 'object.mass': 0.0}})
    plant = CantileverPlant(setup.cantilever_plant_params())
    finger = Finger(setup.finger_params()).plant
    force = np.empty(n)
    for k in range(n):
        force[k] = plant.measure().force_true
        plant.step(u_c[k], finger.actuate(u_f[k]))
    assert np.min(reference[50:]) > 1e-3                # pressed throughout: no loss
    scale = np.max(np.abs(reference))
    np.testing.assert_allclose(force, reference, rtol=0, atol=1e-11 * scale)   # measured: 1e-15 to 4e-13


@pytest.mark.parametrize('stiffness, damping, mass', [
    (3.0e2, 0.07, 1e-9), (4.0e3, 0.2, 1e-6), (1.0e5, 1.0, 1e-7),      # the presets
    (1e4, 0.1, 1e-8), (4e3, 0.05, 1e-8), (1e3, 0.02, 1e-9), (3e2, 0.01, 1e-9),
    (1e5, 0.1, 1e-7), (1e5, 0.0, 1e-7)])
def test_controllers_squeeze_any_object_when_both_tips_are_integrated_together(
        controller_factory, stiffness, damping, mass):
    """The controllers on an independent reference of the gripper's mechanics
    (test/monolithic_gripper.py: the two tips and the object in one system, written apart
    from the package's kernel),
    the H-infinity design and the finger's loop with its load feedforward squeeze every
    object without overshoot, the lightly damped and undamped ones included (measured:
    -0.03 to -0.2 %, i.e. none); without the feedforward the finger yields and the force
    overshoots by 4-6 % on the stiff objects, as the position loop's docstring says."""
    from monolithic_gripper import squeeze
    run = squeeze(stiffness, damping, mass, controller_factory())
    f = run['force'][300:]
    assert np.all(np.isfinite(f))
    assert f.max() <= 8e-3 * 1.002, f.max()
    assert abs(np.mean(f[-100:]) / 8e-3 - 1) < 0.003
    if stiffness >= 4e3:
        soft_jaw = squeeze(stiffness, damping, mass, controller_factory(),
                           load_feedforward=False)['force'][300:]
        assert soft_jaw.max() > 8e-3 * 1.03
