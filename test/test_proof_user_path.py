"""The user's path on the independent reference device: calibration bag -> identify ->
diagnose on a different recording (proof/user_path.py).

The default run takes a clean case and an effect case of the suite end to end (both
commands run on the device's bags, the verdict, the augmented model never fits the
held-out part worse); proof/BASELINE.md records what the whole suite shows. The whole
suite is slow and asserts the goals of issue 13."""
import json

import pytest

from admissible import outside_ranges
from proof import user_path as up
from proof.recordings import calibration_program, record, write_bag
from proof.reference_device import ReferenceDevice, draw_device

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy


def test_bags_are_read_with_the_contract_topics(tmp_path):
    """A bag written by the proof (rosbags) holds the contract's topics and types."""
    from rosbags.rosbag2 import Reader

    dev = ReferenceDevice(draw_device(0, hysteresis=None, creep=None, oversample=2))
    sig = record(dev, calibration_program(sine=False, hold=0.2))
    for base in ('sim', 'wall'):
        path = write_bag(tmp_path / base, sig, force=True, tip_load=True, time_base=base)
        with Reader(path) as r:
            topics = {c.topic: c.msgtype for c in r.connections}
            assert topics['/cantilever/voltage'] == 'std_msgs/msg/Float64'
            assert topics['/cantilever/force'] == 'geometry_msgs/msg/WrenchStamped'
            assert '/cantilever/tip_load' in topics and '/clock' in topics
            n = sum(1 for c in r.connections if c.topic == '/cantilever/deflection'
                    for _ in [0])
            assert n == 1
            counts = {c.topic: c.msgcount for c in r.connections}
            assert counts['/cantilever/deflection'] == sig['t'].size


@pytest.fixture(scope='module')
def workdir(tmp_path_factory):
    """One folder and one calibration cache for the module's cases: the seed-0 device's
    `topic` calibration is recorded and identified once (as the suite does)."""
    return tmp_path_factory.mktemp('proof'), {}


def test_one_clean_case_end_to_end(workdir):
    tmp_path, cache = workdir
    case = up.Case('none_multisine_topic_s0', 0, 'none', 'topic', 'multisine',
                   test_duration=2.0)
    out = up.run_case(case, tmp_path, cache)
    assert out.error is None, out.error
    assert out.identify_ok and out.diagnose_ok
    j = json.loads((tmp_path / case.name / 'diagnose.json').read_text())
    assert 'verdict' in j and 'findings' in j
    assert outside_ranges(j['findings']) == []
    # identify on the device: the paper's parameters within a few % of the drawn ones
    truth, found = out.truth, out.identified['summary']
    for name in ('alpha_o', 'a'):
        assert found[name] == pytest.approx(truth[name], rel=0.03), name
    # the augmented model is never worse on the held-out part
    for sig, before in out.fit_before.items():
        assert out.fit_after[sig] >= before - 1e-6
    # the device's acquisition lag is in the identified model, so nothing is missing
    # (before it was, a ~3 kHz `amplifier` lag was named on every clean multisine)
    ident = json.loads((tmp_path / 'cal_s0_topic' / 'identify.json').read_text())
    assert ident['acquisition_latency']['value'] == pytest.approx(16e-6, abs=2e-6)
    assert j['verdict'] == ['none'], j['verdict']


def test_a_self_heating_device_is_named_thermal_drift(workdir):
    """The suite's thermal case on seed 0 (30 V held 18 s then 10 V; the device heats
    by its drive, a law the package's default warm-up is not): identify on the paper's
    experiments, then diagnose names thermal_drift, with the drive, and the held-out fit
    reaches the device's own."""
    tmp_path, cache = workdir
    (case,) = [c for c in up.full_cases(0) if c.name == 'thermal_drift_s0']
    assert case.calibration == 'topic'          # the clean case's calibration, cached
    out = up.run_case(case, tmp_path, cache)
    assert out.error is None, out.error
    assert out.identified['simulator_ok']
    assert min(out.identified['simulator_fit'].values()) >= 99.0
    assert out.first == 'thermal_drift', out.named
    j = json.loads((tmp_path / case.name / 'diagnose.json').read_text())
    (found,) = [f for f in j['findings'] if f['effect'] == 'thermal_drift']
    assert found['parameters']['thermal_drift.drive'] == 'voltage'
    assert found['parameters']['thermal_drift.amplitude'] == pytest.approx(
        out.truth['thermal_amplitude'], rel=0.25)
    assert out.fit_after['deflection'] >= 99.0 > out.fit_before['deflection']


def test_a_floor_vibration_outside_the_vocabulary_is_unexplained(workdir):
    """The seed-0 device with its table shaking (15-60 Hz, 4-6 % of the output's RMS,
    not driven by the voltage): no candidate has it, so the verdict is `unexplained`
    (not `none`, not a name), located in its band and said to be driven by another
    input or a disturbance, at about its size."""
    tmp_path, cache = workdir
    (case,) = [c for c in up.full_cases(0) if c.name == 'floor_vibration_s0']
    assert case.calibration == 'topic'          # the clean case's calibration, cached
    out = up.run_case(case, tmp_path, cache)
    assert out.error is None, out.error
    assert out.first == 'unexplained', out.named
    r = out.residual
    assert r['material'] and r['input_driven_share'] < 0.3
    assert r['uncorrelated_share_of_output'] == pytest.approx(out.truth['share_of_rms'],
                                                              rel=0.35)
    lo, hi = out.truth['band_hz']
    assert lo / 2 <= r['bands'][0]['f_peak'] <= hi, r['bands']
    j = json.loads((tmp_path / case.name / 'diagnose.json').read_text())
    assert 'another input or a disturbance drives' in j['summary']
    assert outside_ranges(j['findings']) == []


@pytest.mark.slow
def test_whole_suite(tmp_path):
    """The whole independent suite: every case runs, the held-out fit improves in each
    effect case (on every output) and `none` holds on >= 95 % of the clean devices, and
    the concealed effect is named first in >= 90 % of the effect cases (issue 13's
    goals; measured 18/19 on 2026-12-23, proof/BASELINE.md phase 7); `unexplained` on
    >= 90 % of the effects outside the vocabulary (proof/outside.py); no finding with a
    fitted value outside its declared range."""
    result = up.run_suite(up.full_cases(0), tmp_path)
    cases = result['cases']
    assert len(cases) == len(up.full_cases(0))
    assert all(c['identify_ok'] and c['diagnose_ok'] for c in cases)
    hit, n = result['confusion']['effect_rate']
    assert hit >= 0.9 * n and n == 19, result['confusion']
    ok, m = result['confusion']['clean_none_rate']
    assert ok >= 0.95 * m, result['confusion']
    ok, m = result['confusion']['unexplained_rate']
    assert ok >= 0.9 * m and m == 2 * len(up.OUTSIDE), result['confusion']
    for c in cases:
        j = json.loads((tmp_path / 'work' / c['case']['name'] / 'diagnose.json').read_text())
        assert outside_ranges(j['findings']) == [], c['case']['name']
        if c['case']['effect'] != 'none':
            gains = [c['fit_after'][k] - c['fit_before'][k] for k in c['fit_before']]
            assert min(gains) > -1e-6 and max(gains) > 0, c['case']['name']
