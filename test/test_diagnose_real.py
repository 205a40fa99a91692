"""``piezo-force diagnose`` on measured recordings (data/real/, none made by this project):
import -> identify -> diagnose, as a user's lab data would go. In the default run: the
three tests take ~30 s together (the identification fits the simulator)."""
import json
import os

import pytest

from admissible import outside_ranges
from piezo_force_control.cli import main
from piezo_force_control.params import dump_params_file, load_params_sections

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy

#: the recordings shipped in data/real/ (PIEZO_REAL_DATA: another copy, same layout)
REAL = os.path.abspath(os.environ.get('PIEZO_REAL_DATA') or os.path.join(
    os.path.dirname(__file__), '..', 'data', 'real'))


def identified_models(tmp_path, bag):
    """The identified model (free tip) and the paper's nominal one (Eq. 18: alpha_o U)."""
    ident = tmp_path / 'ident.yaml'
    assert main(['identify', str(bag), '--out', str(ident)]) == 0
    sections = load_params_sections(ident)
    cant = dict(sections['cantilever'], **{'object.preset': 'none'})
    model = tmp_path / 'model.yaml'
    dump_params_file(model, {'cantilever': cant})
    nominal = dict(cant, **{'hysteresis.enabled': False, 'creep.enabled': False,
                            'delay.enabled': False,
                            'dynamics.dp': float(sections['controller']['model.alpha_o'])})
    nominal_path = tmp_path / 'nominal.yaml'
    dump_params_file(nominal_path, {'cantilever': nominal})
    return model, nominal_path


def import_actuator(tmp_path):
    """The 150 V actuator's 1 Hz table as a bag (time s, deflection um, voltage V)."""
    bag = tmp_path / 'act'
    assert main(['import', os.path.join(REAL, 'piezo-actuator-150V-1Hz',
                                        'hysteresis_v_150_1hz.csv'), '--out', str(bag),
                 '--time', '2', '--deflection', '3', '--deflection-unit', 'um',
                 '--voltage', '4']) == 0
    return bag


def import_micromanipulator(tmp_path):
    """The micromanipulator's model and test runs as bags (200 Hz, voltage, deflection um)."""
    flags = ['--rate', '200', '--voltage', '1', '--deflection', '5', '--deflection-unit', 'um']
    bags = {}
    for name, table in (('model_run', 'Model_Vi_Do.dat'), ('test_run', 'Test_Vi_Do_Di.dat')):
        bags[name] = tmp_path / name
        assert main(['import', os.path.join(REAL, 'piezo-micromanipulator', table),
                     '--out', str(bags[name]), *flags]) == 0
    return bags


def without_hysteresis(tmp_path, bag):
    """The identified model with its hysteresis block switched off (creep, delay and the
    rest as identified): what a user whose calibration had no slow sine would hold."""
    ident = tmp_path / 'ident_nohyst.yaml'
    assert main(['identify', str(bag), '--out', str(ident)]) == 0
    cant = dict(load_params_sections(ident)['cantilever'],
                **{'object.preset': 'none', 'hysteresis.enabled': False})
    path = tmp_path / 'model_nohyst.yaml'
    dump_params_file(path, {'cantilever': cant})
    return path


def diagnose(tmp_path, bag, model, name, skip=None):
    """``piezo-force diagnose`` as a user runs it (``skip`` None: no ``--skip``, the
    burn-in is found from the recording)."""
    js = tmp_path / f'{name}.json'
    aug = tmp_path / f'{name}_augmented.yaml'
    extra = [] if skip is None else ['--skip', str(skip)]
    assert main(['diagnose', str(bag), '--model', str(model), *extra, '--json',
                 str(js), '--out', str(aug), '--report', str(tmp_path / name),
                 '--quiet']) == 0
    return json.loads(js.read_text())


def test_actuator_150v_nominal_model_misses_the_hysteresis(tmp_path):
    """The recording taken whole, as a user has it (at rest 3.3 s, then the sine starts
    with a jump), no --skip: the burn-in is found from the recording and said."""
    bag = import_actuator(tmp_path)
    model, nominal = identified_models(tmp_path, bag)
    d = diagnose(tmp_path, bag, nominal, 'nominal')
    assert d['burn_in']['found_from_recording'] and 3.3 < d['burn_in']['seconds'] < 4.3
    assert 'at rest for 3.257 s' in d['burn_in']['reason']
    assert 'burn-in found from the recording' in (tmp_path / 'nominal' / 'summary.md'
                                                  ).read_text()
    assert d['verdict'][0] == 'hysteresis'
    # measured 86.7 -> 98.8 % taken whole (99.4 % with --skip 4.3, a whole period more)
    assert d['fit_before']['deflection'] < 90 < 98.5 < d['fit_after']['deflection']
    # the identified simulator leaves little: `none` or refinements only, never worse
    d = diagnose(tmp_path, bag, model, 'identified')
    assert d['fit_before']['deflection'] > 99
    assert d['verdict'] == ['none'], d['summary']
    assert d['fit_after']['deflection'] >= d['fit_before']['deflection']


def test_micromanipulator_model_from_one_run_diagnosed_on_another(tmp_path):
    bags = import_micromanipulator(tmp_path)
    model, nominal = identified_models(tmp_path, bags['model_run'])
    d = diagnose(tmp_path, bags['test_run'], nominal, 'nominal', 2.0)
    assert d['verdict'][0] == 'hysteresis'
    assert d['fit_after']['deflection'] > d['fit_before']['deflection'] + 10
    d = diagnose(tmp_path, bags['test_run'], model, 'identified', 2.0)
    assert d['fit_after']['deflection'] >= d['fit_before']['deflection']


def test_identified_models_without_hysteresis_are_diagnosed_hysteresis(tmp_path):
    """Issue 13 on the real recordings: the identified model with only its hysteresis
    block switched off; diagnose names hysteresis first, as missing physics (not a
    refinement), with a held-out gain (measured: actuator 85.6 -> 99.5 %,
    micromanipulator 67.7 -> 97.0 %)."""
    bag = import_actuator(tmp_path)
    # taken whole (no --skip): a creep with a negative term and one twice the static gain
    # once imitated the loop there (creep named first, +9.1 points); a creep's gains are
    # now >= 0 and bounded, and the burn-in is found from the recording
    d = diagnose(tmp_path, bag, without_hysteresis(tmp_path, bag), 'act_nohyst')
    assert d['verdict'][0] == 'hysteresis' and not d['refinements'], d['summary']
    assert outside_ranges(d['findings']) == []
    assert d['fit_after']['deflection'] > d['fit_before']['deflection'] + 5
    bags = import_micromanipulator(tmp_path)
    (tmp_path / 'mm').mkdir()
    model = without_hysteresis(tmp_path / 'mm', bags['model_run'])
    d = diagnose(tmp_path, bags['test_run'], model, 'mm_nohyst', 2.0)
    assert d['verdict'][0] == 'hysteresis' and not d['refinements']
    assert d['fit_after']['deflection'] > d['fit_before']['deflection'] + 10


def test_fine_steering_mirror_is_unexplained_with_the_input_uncorrelated_share(tmp_path):
    """The mirror's actuator 1 -> point 1 model, diagnosed on the 300 mV test: the other
    two actuators drive most of the output; the verdict says so (`unexplained`, not
    `none`) with the share another input or a disturbance drives."""
    from bench.real_data_diagnose import _fix_model
    fsm = os.path.join(REAL, 'fsm-piezo-mirror')
    bags = {}
    for name, level in (('train', '300mV_train'), ('test', '300mV_test')):
        bags[name] = tmp_path / name
        assert main(['import', os.path.join(fsm, f'u_{level}.npy'), '--out', str(bags[name]),
                     '--deflection-npy', os.path.join(fsm, f'y_{level}.npy'), '--rate', '6400',
                     '--channel', '0', '--realisation', '0', '--scale',
                     'deflection=-1']) == 0
    ident = tmp_path / 'ident.yaml'
    assert main(['identify', str(bags['train']), '--out', str(ident)]) == 0
    model = tmp_path / 'model.yaml'
    _fix_model(str(ident), str(model), (str(bags['train']), 'deflection'))
    d = diagnose(tmp_path, bags['test'], model, 'fsm')
    assert d['verdict'] == ['unexplained'], d['summary']
    r = d['residual']
    assert r['material'] and r['structured_share_of_output'] > 0.9
    assert r['uncorrelated_share_of_output'] > 0.5
    assert 'another input or a disturbance drives' in d['summary']
