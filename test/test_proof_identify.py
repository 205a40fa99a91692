"""identify on the independent reference device (proof/): the paper's experiments in the
paper's order (slow sine, held step, back to 0 V, weight test at U = 0), the hung weight
seen only by the force sensor (no tip-load topic, no --weight-force)."""
import pytest

from piezo_force_control.ident.identify import identify_recording
from piezo_force_control.recording import load_recording
from proof import user_path as up
from proof.recordings import calibration_program, record, write_bag
from proof.reference_device import ReferenceDevice


@pytest.fixture(scope='module')
def identified(tmp_path_factory):
    cal, _, _, truth = up.devices(up.Case('x', 0, 'none', 'force', 'multisine'))
    sig = record(ReferenceDevice(cal), calibration_program())
    bag = write_bag(tmp_path_factory.mktemp('cal') / 'bag', sig, force=True, tip_load=False)
    return identify_recording(load_recording(str(bag))), truth


def test_the_weight_seen_by_the_force_sensor_gives_sp(identified):
    result, truth = identified
    (weight,) = result.segments.weight
    assert weight.info['load_from'].startswith('force sensor')
    assert result.estimates['sp'].value == pytest.approx(truth['sp'], rel=0.01)
    for name in ('alpha_o', 'alpha_e', 'a', 'b'):
        assert result.estimates[name].value == pytest.approx(truth[name], rel=0.02), name


def test_no_step_is_fitted_over_the_weight_test(identified):
    result, _ = identified
    (weight,) = result.segments.weight
    assert result.segments.step
    assert all(s.stop <= weight.start for s in result.segments.step)


def test_the_simulator_fit_holds_and_enables_no_delay_the_device_lacks(identified):
    result, _ = identified
    sim = result.simulator
    assert sim.ok, sim.reason
    assert sim.fit_percent['sine'] > 99 and sim.fit_percent['step'] > 90
    cant = result.cantilever_params()
    assert cant['delay.enabled'] is False
    assert 'not enabled' in sim.reason          # the reason is given, in one line
