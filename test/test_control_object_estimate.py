"""The object measured in contact, on the in-process gripper's grasps (its sensors' noise
and the finger's own dynamics, the true objects of the presets), and the feasibility
figures (the issue's numbers: 8 mN on 100 N/m needs ~190 V; 1 mN on 50 N/m ~45 V)."""
import math

import numpy as np
import pytest

from piezo_force_control.bringup.setup import GripperSetup, run_in_process
from piezo_force_control.control.object_estimate import (estimate_object, feasible_force,
                                                         required_voltage)
from piezo_force_control.errors import InputError
from piezo_force_control.physics import OBJECT_PRESETS


@pytest.fixture(scope='module')
def grasps():
    out = {}
    for preset in ('soft', 'flexible', 'rigid'):
        # the fixed design's squeeze (the estimate is what the matcher is given)
        result, _ = run_in_process(GripperSetup.default(
            object_preset=preset, overrides={'controller': {'grasp.match.enabled': False}}))
        events = {e['phase']: e['sample'] for e in result.sequencer['events']}
        out[preset] = result, events
    return out


@pytest.mark.parametrize('preset', ['soft', 'flexible', 'rigid'])
def test_compliance_from_the_squeeze_gives_the_loop_gain_within_2_percent(grasps, preset):
    """What the controller needs is sp/(se + sp): se within 3 % of se + sp (a stiff
    object's se itself is a small number near zero)."""
    result, ev = grasps[preset]
    k0, k1 = ev['regulate'], ev['hold']
    force = result.sim.force[k0:k1]
    compression = result.finger_measured[k0:k1] + result.sim.deflection[k0:k1]
    est = estimate_object(force, compression)
    ke, sp = OBJECT_PRESETS[preset][0], 1.931e-3
    assert abs(est.compliance - 1 / ke) <= 0.03 * (1 / ke + sp)
    assert est.force_span > 7e-3 and est.samples > 100
    assert est.loop_gain_factor(sp) == pytest.approx(sp / (sp + 1 / ke), rel=0.02)


def test_the_touch_alone_does_not_resolve_a_stiff_object(grasps):
    """0.2-0.5 mN at the touch: a stiff object's compliance is within its noise of 0."""
    result, ev = grasps['rigid']
    k0, k1 = ev['approach'], ev['regulate']
    est = estimate_object(result.sim.force[k0:k1],
                          result.finger_measured[k0:k1] + result.sim.deflection[k0:k1])
    assert est.stiffness == math.inf and est.stiffness_bounds[1] == math.inf


def test_too_little_contact_is_a_one_line_error():
    with pytest.raises(InputError, match='samples in contact'):
        estimate_object(np.zeros(50), np.linspace(0, 1e-6, 50))


def test_feasibility_numbers():
    ao, ae, sp = 502e-9, 64e-9, 1.931e-3
    assert required_voltage(8e-3, 100.0, ao, sp) == pytest.approx(190, rel=0.01)
    assert required_voltage(1e-3, 50.0, ao, sp) == pytest.approx(43.7, rel=0.01)
    assert required_voltage(8e-3, 1e5, ao, sp) == pytest.approx(31.0, rel=0.01)
    # at +-100 V from a 0 V start: 8 mN is out of reach on 100 N/m, in reach on 1e5 N/m
    assert feasible_force(100.0, ao, ae, sp, 100.0) < 8e-3
    assert feasible_force(1e5, ao, ae, sp, 100.0) > 8e-3
