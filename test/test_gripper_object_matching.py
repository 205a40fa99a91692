"""The force controller matched to the object at the squeeze, on the in-process gripper
(issue 14): soft to stiff objects squeezed within the specs where the fixed design is 2-4x
slower, robust over alpha_o +- alpha_e, and an infeasible set-point lowered to the largest
safe force with the voltage it would have needed. (On the graph: test_ros_gripper.py.)"""
import pytest

from piezo_force_control.bringup.setup import grasp_on_object
from piezo_force_control.control.object_matching import ObjectMatchedBank
from piezo_force_control.params import load_params_file
from piezo_force_control.physics import OBJECT_PRESETS

ALPHA_E = 64 / 502


@pytest.fixture(scope='module')
def bank():
    return ObjectMatchedBank(load_params_file('config/controller.yaml', 'controller'))


def grasp(bank, ke, ce, me, matched=True, alpha=1.0, setpoint=8e-3):
    run = grasp_on_object(ke, ce, me, bank=bank if matched else None, alpha_scale=alpha,
                          setpoint=setpoint)
    assert run['phase'] == 'done', run['reason']
    return run['figures'], run['decision']


@pytest.mark.parametrize('name, ke, ce, me', [
    ('soft', *OBJECT_PRESETS['soft']), ('1000 N/m', 1000.0, 0.1, 1e-8),
    ('flexible', *OBJECT_PRESETS['flexible'])])
def test_matched_squeeze_meets_the_specs_where_the_fixed_one_is_slow(bank, name, ke, ce, me):
    fixed, _ = grasp(bank, ke, ce, me, matched=False)
    matched, decision = grasp(bank, ke, ce, me)
    assert decision['feasible'] and decision['design_stiffness'] is not None
    # the estimate (first quarter of the squeeze) within the designs' +-30 % and a grid step
    assert 0.7 * ke < decision['estimate']['stiffness'] < 2.0 * ke
    assert matched['response_time_s'] <= 0.010
    assert matched['overshoot'] <= 0.005 and matched['static_error'] <= 0.001
    assert matched['response_time_s'] < fixed['response_time_s']
    if name == 'soft':
        assert fixed['response_time_s'] > 0.015
        assert fixed['response_time_s'] > 2.5 * matched['response_time_s']


@pytest.mark.parametrize('alpha', [1 - ALPHA_E, 1 + ALPHA_E])
@pytest.mark.parametrize('preset', ['soft', 'flexible'])
def test_matched_squeeze_is_robust_to_the_piezo_gain(bank, preset, alpha):
    figures, decision = grasp(bank, *OBJECT_PRESETS[preset], alpha=alpha)
    assert figures['response_time_s'] <= 0.010
    assert figures['overshoot'] <= 0.005 and figures['static_error'] <= 0.001


def test_stiff_objects_keep_the_fixed_design(bank):
    _, decision = grasp(bank, 5.0e4, 0.5, 1e-7)
    assert decision['design_stiffness'] is None        # se < 2.5 % of sp: Eq. 17 holds
    _, decision = grasp(bank, 2.0e4, 0.5, 1e-7)        # se 2.6 % of sp: matched
    assert decision['design_stiffness'] is not None


def test_infeasible_setpoint_is_lowered_before_the_squeeze_with_the_voltage_it_needs(bank):
    """The issue's case (8 mN on 100 N/m at +-100 V), decided on the touch press: the
    set-point is lowered before the squeeze starts, with the voltage it would need, and the
    design matched to the object squeezes to the lowered one."""
    figures, decision = grasp(bank, 100.0, 0.03, 1e-9)
    assert decision['at_touch'] and not decision['feasible']
    assert decision['required_voltage_v'] > 150       # ~200 V at alpha_o - alpha_e
    assert 'needs' in decision['reason'] and ' V ' in decision['reason']
    assert 'before the squeeze' in decision['reason']
    assert 2e-3 < decision['setpoint_n'] < 8e-3
    assert decision['design_stiffness'] is not None
    assert figures['setpoint_n'] == decision['setpoint_n']   # the step went to it
    assert figures['overshoot'] <= 0.005                # nothing saturates into an overshoot
    assert figures['peak_force_n'] <= 1.005 * decision['setpoint_n']
    assert figures['response_time_s'] <= 0.010


def test_infeasible_at_the_squeeze_without_the_touch_press(bank):
    """Without the press (touch_force 0) the probe at a quarter of the squeeze finds it:
    lowered there, the fixed design finishes (the fast matched one overshoots a set-point
    lowered mid-squeeze: 2.5 % measured at 200 N/m)."""
    run = grasp_on_object(100.0, 0.03, 1e-9, bank=bank, overrides={'grasp.touch_force': 0.0})
    decision, figures = run['decision'], run['figures']
    assert not decision['at_touch'] and not decision['feasible']
    assert decision['design_stiffness'] is None and 'at the squeeze' in decision['reason']
    assert figures['overshoot'] <= 0.005


def test_a_soft_object_is_matched_at_the_touch_and_a_1_mN_step_meets_the_specs(bank):
    """The issue's 1 mN step on a 50 N/m object (~45 V): measured on the touch press, the
    matched design squeezes from the start (12.3 ms before, with the fixed design's first
    quarter)."""
    from piezo_force_control.cli.demo import sweep_object
    figures, decision = grasp(bank, *sweep_object(50.0), setpoint=1e-3)
    assert decision['at_touch'] and decision['feasible']
    assert 35.0 < decision['estimate']['stiffness'] < 70.0
    assert figures['response_time_s'] <= 0.010
    assert figures['overshoot'] <= 0.005 and figures['static_error'] <= 0.001


def test_stiffer_objects_are_left_to_the_squeeze_probe(bank):
    """The press cannot resolve the rigid object (2 nm of compression): the decision waits
    for the squeeze, as without the press. The flexible one (0.05 um) it resolves since
    the tips are simulated together (the exchange's ring at the touch blurred it)."""
    _, decision = grasp(bank, *OBJECT_PRESETS['rigid'])
    assert not decision['at_touch'] and decision['design_stiffness'] is None
    _, decision = grasp(bank, *OBJECT_PRESETS['flexible'])
    assert decision['at_touch'] and decision['design_stiffness'] is not None


def test_bank_is_cached_between_runs_and_a_changed_parameter_misses(tmp_path):
    import numpy as np
    params = load_params_file('config/controller.yaml', 'controller')
    first = ObjectMatchedBank(params, cache_dir=str(tmp_path), ratio=4.0)
    again = ObjectMatchedBank(params, cache_dir=str(tmp_path), ratio=4.0)
    assert not first.from_cache and again.from_cache
    for a, b in zip([first.fixed, *first.designs], [again.fixed, *again.designs]):
        assert np.array_equal(a.A, b.A) and a.D == b.D
    other = ObjectMatchedBank({**params, 'specs.response_time': 0.009},
                              cache_dir=str(tmp_path), ratio=4.0)
    assert not other.from_cache
    (tmp_path / 'garbage').write_text('x')
    for path in tmp_path.glob('object_bank_*.pickle'):
        path.write_bytes(b'not a pickle')               # a damaged cache is a miss
    assert not ObjectMatchedBank(params, cache_dir=str(tmp_path), ratio=4.0).from_cache


def test_the_design_is_chosen_for_the_stiffest_object_the_estimate_allows(bank):
    """Rounded toward stiffer (slower, never an overshoot): the 2-sigma upper bound rounded
    up to the grid; an estimate that does not exclude a rigid object keeps the fixed design."""
    from piezo_force_control.control.object_estimate import ObjectEstimate

    def estimate(ke, rel_std):
        return ObjectEstimate(compliance=1 / ke, compliance_std=rel_std / ke, offset=0.0,
                              samples=100, residual_rms=2e-8, force_span=2e-3)
    ke_design, _ = bank.select_safe(estimate(3800.0, 0.05))      # bounds 3 455-4 222 N/m
    assert ke_design == 6400.0 and bank.select(3800.0)[0] == 3200.0
    assert bank.select_safe(estimate(300.0, 0.01))[0] == 400.0
    assert bank.select_safe(estimate(3800.0, 0.6))[0] is None    # se - 2 sigma < 0


def test_grasps_back_to_back_each_within_the_specs():
    """An orchestrator's cycle (test_ros_orchestrator.py) in-process: grasp, hold, release,
    re-grasp 0-20 samples after 'done', at 4, 6, 8 and 4 mN on the flexible object with the
    short test windows: every grasp within the specs (a CI run overshot by 0.62 % when the
    3 200 N/m design was chosen for a 3 800 +- 500 N/m estimate of the 4 000 N/m object
    touched by a still-ringing finger)."""
    from test_ros_commanded import COMMANDED

    from piezo_force_control.bringup.setup import GripperSetup, run_in_process
    # (the 50 ms step window it was sized for: four grasps in 6 500 samples; in-process
    # the start samples are fixed, so the static error at its end is too)
    setup = GripperSetup.default(object_preset='flexible', gap=4e-6, overrides={
        'controller': {**COMMANDED, 'grasp.regulate_time': 0.05}}, orchestrator={})
    forces = (4e-3, 6e-3, 8e-3, 4e-3)
    for hold, delay in ((150, 20), (500, 3), (310, 0)):
        state = {'next': 970, 'results': 0, 'grasps': 0, 'grasp_at': None}

        def cycle(k, sequencer):
            if len(sequencer.results) > state['results']:
                state['results'] = len(sequencer.results)
                reached = sequencer.results[-1]['outcome'] == 'reached'
                state['next'] = k + (hold if reached else delay)
            if k == state['next']:
                if sequencer.phase in ('idle', 'done') and state['grasps'] < len(forces):
                    assert sequencer.command('setpoint', forces[state['grasps']]) == ''
                    state['grasps'] += 1
                    state['grasp_at'] = k + 3
                elif sequencer.phase == 'hold':
                    assert sequencer.command('release') == ''
            if k == state['grasp_at']:
                assert sequencer.command('grasp') == ''
        run, sequencer = run_in_process(setup, steps=6500, script=cycle)
        reached = [r for r in sequencer.results if r['outcome'] == 'reached']
        assert [r['setpoint_n'] for r in reached] == pytest.approx(forces), sequencer.results
        for r in reached:
            assert r['response_time_s'] <= 0.010, (hold, delay, r)
            assert r['overshoot'] <= 0.005 and abs(r['static_error']) <= 0.001, (hold, delay, r)
