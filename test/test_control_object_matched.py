"""The H-infinity problem posed with the object in contact (Eq. 15, ``model.object.*``)
instead of the paper's Eq. 17 (se = 0): on a soft object the matched design squeezes as
fast as the fixed one does a stiff object, within the specs over alpha_o +- alpha_e and a
+-30 % error in the object's stiffness; the static gain sp/(se+sp) and the loop-gain
floor the weights are derived from follow the object."""
import numpy as np
import pytest

from piezo_force_control.control.design import design_controller
from piezo_force_control.control.metrics import step_figures
from piezo_force_control.control.nominal import (loop_gain_floor, nominal_from_params,
                                                 object_model, ObjectParams, static_gain)
from piezo_force_control.control.parameters import resolve_controller_params
from piezo_force_control.params import load_params_file
from piezo_force_control.physics import OBJECT_PRESETS
from piezo_force_control.sim.closed_loop import force_step

CANTILEVER = load_params_file('config/cantilever.yaml', 'cantilever')
CONTROLLER = load_params_file('config/controller.yaml', 'controller')


def _step(design, ke, ce, me, alpha_scale=1.0, amplitude=8e-3):
    plant = dict(CANTILEVER, **{'object.preset': 'custom', 'object.stiffness': ke,
                                'object.damping': ce, 'object.mass': me})
    plant['dynamics.dp'] = CANTILEVER['dynamics.dp'] * alpha_scale
    res = force_step(plant, design.controller(), amplitude=amplitude, duration=0.06,
                     ideal_sensors=True)
    k0 = 50
    return step_figures(res.t[k0:] - res.t[k0], res.sim.force_true[k0:], amplitude)


def test_design_model_is_eq15_with_an_object_and_eq18_without():
    p = resolve_controller_params(CONTROLLER)
    G18 = nominal_from_params(p)
    assert np.isclose(G18.dcgain(), p['model.alpha_o'] / p['model.sp'])
    q = resolve_controller_params({**CONTROLLER, 'model.object.stiffness': 300.0,
                                   'model.object.damping': 0.07,
                                   'model.object.mass': 1e-9})
    G15 = nominal_from_params(q)
    ref = object_model(q['model.alpha_o'], q['model.sp'], q['model.a'], q['model.b'],
                       ObjectParams(300.0, 0.07, 1e-9))
    w = np.logspace(0, 4.5, 50)
    assert np.allclose(G15(1j * w), ref(1j * w))
    assert np.isclose(G15.dcgain(), static_gain(q['model.alpha_o'], q['model.sp'], 300.0))
    assert np.isclose(static_gain(1.0, 1.931e-3, 300.0) / static_gain(1.0, 1.931e-3, None),
                      1.931e-3 / (1.931e-3 + 1 / 300.0))


def test_loop_gain_floor_adds_the_stiffness_uncertainty():
    p = resolve_controller_params(CONTROLLER)
    assert np.isclose(loop_gain_floor(p), 1 - 64e-9 / 502e-9)
    q = resolve_controller_params({**CONTROLLER, 'model.object.stiffness': 300.0})
    sp, se = 1.931e-3, 1 / 300.0
    expected = (1 - 64e-9 / 502e-9) * (se + sp) / (se / 0.7 + sp)
    assert np.isclose(loop_gain_floor(q), expected)


@pytest.mark.parametrize('bad', [{'model.object.stiffness': -1.0},
                                 {'model.object.stiffness_uncertainty': 1.0},
                                 {'model.object.damping': float('nan')}])
def test_bad_object_parameters_are_refused_with_the_field(bad):
    from piezo_force_control.errors import InputError
    with pytest.raises(InputError, match=list(bad)[0].replace('.', r'\.')):
        resolve_controller_params({**CONTROLLER, **bad})


def test_matched_design_on_the_soft_object_is_fast_and_robust():
    ke, ce, me = OBJECT_PRESETS['soft']
    fixed = design_controller(CONTROLLER)
    matched = design_controller({**CONTROLLER, 'model.object.stiffness': ke})
    # 4 mN: 8 mN on the soft object needs ~84 V of the +-100 V (feasibility, issue 14)
    slow = _step(fixed, ke, ce, me, amplitude=4e-3)
    fast = _step(matched, ke, ce, me, amplitude=4e-3)
    assert slow['settling_time_s'] > 0.015                # the fixed design: 20+ ms
    assert fast['settling_time_s'] < 0.5 * slow['settling_time_s']
    for stiffness in (0.7 * ke, ke, 1.3 * ke):           # the estimate off by +-30 %
        for alpha in (1 - 64 / 502, 1.0, 1 + 64 / 502):   # alpha_o +- alpha_e
            f = _step(matched, stiffness, ce, me, alpha, amplitude=4e-3)
            assert f['settled'] and f['settling_time_s'] <= 0.010, (stiffness, alpha, f)
            assert f['overshoot'] <= 0.005 and f['static_error'] <= 0.001, (stiffness, f)
