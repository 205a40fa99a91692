"""One time rule for every reader of a recording (piezo_force_control.recording): a bag
written the way ``ros2 bag record`` writes it (wall-clock log times from an arbitrary epoch
with receive jitter, sim-time header stamps on the force, ``/clock`` recorded, Float64 with
only its log time; written by ``rosbags``, an independent implementation) loads to the same
grid as its sim-time twin, and ``diagnose`` gives both the same verdict."""
import json

import numpy as np
import pytest

from piezo_force_control.bag import read_bag
from piezo_force_control.cli import main
from piezo_force_control.contract import DEFLECTION, FORCE, VOLTAGE
from piezo_force_control.diagnose.suite import CaseSpec, generate_case, write_case
from piezo_force_control.metrics import nrmse_fit
from piezo_force_control.recording import Recording, load_recording, to_uniform

from synthetic_cantilevers import write_rosbags_bag

pytest.importorskip('rosbags')


@pytest.fixture(scope='module')
def twins(tmp_path_factory):
    """(sim-time bag, ros2-bag-record bag, case dir): a pressed object the model lacks."""
    root = tmp_path_factory.mktemp('twins')
    case = generate_case(CaseSpec(31, ('object_dynamics',), 'multisine', 'contact', seed=4))
    write_case(case, str(root))
    base = root / 'case_0031'
    twin = read_bag(str(base / 'recording'))
    t = twin[VOLTAGE.name].log_time
    signals = {'voltage': twin[VOLTAGE.name].values, 'force': twin[FORCE.name].values,
               'deflection': twin[DEFLECTION.name].values}
    record_style = root / 'ros2_bag_record'
    write_rosbags_bag(str(record_style), t, signals, seed=3, wall_start=1.7e9 + 0.123,
                      wall_rate=1.37, jitter=40e-6)
    return base / 'recording', record_style, base


def test_ros2_bag_record_style_bag_loads_to_its_sim_time_twins_grid(twins):
    sim_time, record_style, _ = twins
    a = load_recording(str(sim_time))
    b = load_recording(str(record_style))
    assert any('not sample times' in n for n in b.notes)
    assert len(a) == len(b) and a.period == pytest.approx(b.period, rel=1e-9)
    assert abs(a.start_time - b.start_time) < 0.5 * a.period
    np.testing.assert_array_equal(a.voltage, b.voltage)
    for name in ('force', 'deflection'):
        ya, yb = a.outputs[name], b.outputs[name]
        assert np.isfinite(yb).all()
        noise = np.std(np.diff(ya)) / np.sqrt(2)
        assert np.max(np.abs(ya - yb)) <= noise, name     # at noise level (exact here)
        assert nrmse_fit(ya, yb) > 99.99


@pytest.mark.heavy
def test_diagnose_gives_the_twins_the_same_verdict(twins, tmp_path):
    sim_time, record_style, base = twins
    verdicts = []
    for bag in (sim_time, record_style):
        out = tmp_path / f'{bag.name}.json'
        assert main(['diagnose', str(bag), '--model', str(base / 'model.yaml'),
                     '--json', str(out), '--quiet', '--workers', '1']) == 0
        verdicts.append(json.loads(out.read_text()))
    a, b = verdicts
    assert a['verdict'] == b['verdict'] and a['verdict'][0] == 'object_dynamics'
    for key in ('fit_before', 'fit_after'):
        for name, value in a[key].items():
            assert -100.0 < b[key][name] <= 100.0
            assert b[key][name] == pytest.approx(value, abs=0.05), (key, name)


def test_a_force_whose_stamps_miss_the_grid_is_reported_missing_not_compared():
    n = 4000
    t = np.arange(n) * 1e-4
    rec = to_uniform({'voltage': (t, np.sin(t)), 'deflection': (t, np.cos(t)),
                      'force': (t + 1.7e9, np.sin(t))})
    assert rec.force is None and 'no sample within' in rec.missing['force']
    assert isinstance(rec, Recording) and rec.deflection is not None


def test_an_output_ending_a_period_early_shortens_the_grid_instead_of_a_hole():
    """Rule 5 at the edges: receive jitter of two periods (``ros2 bag record`` at 10 kHz)
    puts the deflection's last mapped time before the force's last stamp; the grid ends
    at the deflection's last sample, so no output has a hole there (diagnose refuses
    holes) and nothing is extrapolated. An output missing over more than ``max_gap``
    periods keeps its NaN."""
    T, n = 1e-4, 2000
    k = np.arange(n)
    rng = np.random.default_rng(2)
    t_d = k * T + rng.uniform(-T, T, n)
    t_d[-1] = (n - 1.6) * T
    t_d[0] = 0.7 * T
    t_d = np.sort(t_d)
    y = np.sin(2 * np.pi * 30 * k * T)
    chans = {'voltage': (k * T, np.ones(n)), 'force': (k * T, y), 'deflection': (t_d, y)}
    rec = to_uniform(chans, reference='force')
    assert np.isfinite(rec.deflection).all() and np.isfinite(rec.force).all()
    assert len(rec) == n - 2 and rec.start_time == pytest.approx(T)
    assert any('grid shortened by 1' in note for note in rec.notes)
    # a deflection ending 20 periods early does not cut the recording: NaN there
    short = dict(chans, deflection=(t_d[:-20], y[:-20]))
    rec2 = to_uniform(short, reference='force')
    assert len(rec2) == n - 1 and np.isnan(rec2.deflection[-1])
