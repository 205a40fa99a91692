"""identify on the independent reference device (proof/): the paper's experiments in the
paper's order (slow sine, held step, back to 0 V, weight test at U = 0), the hung weight
seen only by the force sensor (no tip-load topic, no --weight-force)."""
import pytest

from piezo_force_control.ident.identify import identify_recording
from piezo_force_control.recording import load_recording
from proof import user_path as up
from proof.recordings import calibration_program, record, write_bag
from proof.reference_device import ReferenceDevice

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy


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
    # every segment replayed at 99 % or better (10 ms means), the weight test included
    assert set(sim.fit_percent) == {'sine', 'step', 'weight'}
    assert min(sim.fit_percent.values()) >= 99.0, sim.fit_percent
    cant = result.cantilever_params()
    assert cant['delay.enabled'] is False
    # the step's D(s) fit finds no delay: the slow fit holds it at 0 and says so
    assert 'input delay held at 0' in sim.reason and '\n' not in sim.reason
    assert sim.estimates['delay.time'].value == 0.0


def test_the_device_hysteresis_law_is_recognized(identified):
    """The device's play operators (Prandtl-Ishlinskii) fit better in the model's own
    play-operator law than in Bouc-Wen: the lower BIC picks it, and the params say so."""
    result, _ = identified
    sim = result.simulator
    laws = sim.details['hysteresis_laws']
    assert laws['prandtl_ishlinskii']['bic'] < laws['bouc_wen']['bic']
    cant = result.cantilever_params()
    assert cant['hysteresis.law'] == 'prandtl_ishlinskii' == sim.details['hysteresis_law']
    assert all(w >= 0 for w in cant['hysteresis.play_weights'])
    assert 0.05 < sum(cant['hysteresis.play_weights']) < 1.0


def _device_lag(channel, oversample, rate):
    """Low-frequency lag (s) of the device's deflection channel: the 2nd-order
    Butterworth's group delay sqrt(2)/(2 pi f_c), its exact-ZOH discretization at the
    internal step (half a step), and the transport latency."""
    import math
    lag = channel.latency
    if channel.anti_alias:
        lag += math.sqrt(2) / (2 * math.pi * channel.anti_alias) + 0.5 / (oversample * rate)
    return lag


def test_the_acquisition_lag_is_measured_and_written(identified):
    """The device's anti-alias filter delays the sensed deflection by a sixth of a
    sample: identify measures it from the step and writes ``acquisition.latency``."""
    result, _ = identified
    cal, _, _, _ = up.devices(up.Case('x', 0, 'none', 'force', 'multisine'))
    lag = _device_lag(cal.deflection_channel, cal.oversample, cal.sample_rate)
    assert result.latency.ok
    assert result.latency.value == pytest.approx(lag, abs=1e-6)
    assert result.cantilever_params()['acquisition.latency'] == result.latency.value


def test_no_latency_on_a_device_without_an_acquisition_lag(tmp_path):
    """Without an anti-alias filter the device samples its deflection at t_k: no latency
    is written (the params keep the default 0)."""
    from proof.acquisition import Channel
    cal, _, _, _ = up.devices(up.Case('x', 1, 'none', 'topic', 'multisine'))
    cal = cal.with_(deflection_channel=Channel(noise_std=4e-9, resolution=1e-9,
                                               anti_alias=None))
    sig = record(ReferenceDevice(cal), calibration_program(hold=3.0))
    bag = write_bag(tmp_path / 'bag', sig, force=True, tip_load=True)
    result = identify_recording(load_recording(str(bag)))
    assert not result.latency.ok, result.latency
    assert result.cantilever_params()['acquisition.latency'] == 0.0


def _identify_drawn(seed, hysteresis, creep, variant, tmp_path):
    """identify on a device drawn within +-30 % of the paper's values, the weight test
    in the recording (its load on the tip-load topic, seen by the force sensor only, or
    given with --weight-force)."""
    from proof.reference_device import WEIGHT_FORCE, draw_device
    spec = draw_device(seed).with_(hysteresis=hysteresis, creep=creep)
    sig = record(ReferenceDevice(spec), calibration_program())
    bag = write_bag(tmp_path / 'bag', sig, force=(variant == 'force'),
                    tip_load=(variant == 'topic'))
    weight = WEIGHT_FORCE if variant == 'flag' else None
    return identify_recording(load_recording(str(bag)), weight_force=weight)


#: the default run (seed 0, PI with log creep and the weight seen by the force sensor, is
#: the module's fixture above); the slow run adds multi-exponential creep and the others
DRAWN = [(7, 'bouc_wen', 'log', 'force')]
DRAWN_SLOW = [(4, 'pi', 'multi_exp', 'flag'),
              # held step 98.9 % while the fit skipped a fixed 20 ms of D(s) ringing
              (3, 'bouc_wen', 'multi_exp', 'topic')] + [
    (s, ('pi', 'bouc_wen')[s % 2], ('log', 'multi_exp')[(s // 2) % 2],
     ('topic', 'force', 'flag')[s % 3]) for s in range(10, 16)]


@pytest.mark.parametrize('seed, hysteresis, creep, variant', DRAWN + [
    pytest.param(*d, marks=pytest.mark.slow) for d in DRAWN_SLOW])
def test_identify_on_drawn_devices_replays_every_segment(seed, hysteresis, creep, variant,
                                                         tmp_path):
    """Prandtl-Ishlinskii or Bouc-Wen hysteresis, logarithmic or multi-time-scale creep:
    the simulator fit replays the sine, the held step and the weight test at 99 % or
    better (10 ms means), keeps the device's hysteresis law and enables no delay (the
    devices have none)."""
    result = _identify_drawn(seed, hysteresis, creep, variant, tmp_path)
    sim = result.simulator
    assert sim.ok, sim.reason
    assert set(sim.fit_percent) == {'sine', 'step', 'weight'}
    assert min(sim.fit_percent.values()) >= 99.0, sim.fit_percent
    cant = result.cantilever_params()
    assert cant['delay.enabled'] is False, sim.reason
    assert cant['creep.enabled'] and cant['hysteresis.enabled']
    # the device's own hysteresis law is the one kept
    assert cant['hysteresis.law'] == {'pi': 'prandtl_ishlinskii',
                                      'bouc_wen': 'bouc_wen'}[hysteresis]
    assert result.estimates['sp'].ok


def test_the_simulator_fit_skips_the_identified_ringing_after_each_jump():
    """The slow fit's quasi-static D(s) cannot follow the ringing after a jump: it leaves
    out five of the identified D(s)'s decay times 2a/b (the paper's: 7.2 ms, so 36 ms),
    at least 20 ms, at most 0.5 s; 20 ms without a D(s) fit."""
    from piezo_force_control.ident.dynamics_model import DynamicsFit
    from piezo_force_control.ident.identify import MIN_TRANSIENT, _transient
    from piezo_force_control.ident.result import Estimate
    from piezo_force_control.physics import PAPER_A, PAPER_B

    def dyn(a, b, ok=True):
        b_est = Estimate('b', b, 0.0, 's') if ok else Estimate.null('b', 'not identified', 's')
        return DynamicsFit(Estimate('a', a, 0.0, 's^2'), b_est)

    assert _transient(dyn(PAPER_A, PAPER_B)) == pytest.approx(5 * 2 * PAPER_A / PAPER_B)
    assert 0.035 < _transient(dyn(PAPER_A, PAPER_B)) < 0.037
    assert _transient(dyn(PAPER_A, 10 * PAPER_B)) == MIN_TRANSIENT == 0.02
    assert _transient(dyn(PAPER_A, 1e-9)) == 0.5
    assert _transient(dyn(PAPER_A, PAPER_B, ok=False)) == MIN_TRANSIENT
    assert _transient(None) == MIN_TRANSIENT
