"""The measured recordings in data/real/ (none made by this project) through
``piezo-force import`` and ``piezo-force identify``: what the data allow is identified,
the rest comes back null with a reason, and the nominal model's NRMSE fit is reported."""
import json
import math
import os

import pytest

from piezo_force_control.cli import main

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy

#: the recordings shipped in data/real/ (PIEZO_REAL_DATA: another copy, same layout)
REAL = os.path.abspath(os.environ.get('PIEZO_REAL_DATA') or os.path.join(
    os.path.dirname(__file__), '..', 'data', 'real'))


def import_and_identify(tmp_path, name, table, *flags):
    bag = tmp_path / name
    assert main(['import', os.path.join(REAL, table), '--out', str(bag), *flags]) == 0
    js = tmp_path / f'{name}.json'
    assert main(['identify', str(bag), '--out', str(tmp_path / f'{name}.yaml'),
                 '--json', str(js)]) == 0
    return json.loads(js.read_text())


def assert_null(report, names, words):
    for name in names:
        assert report[name]['value'] is None, name
        assert words in report[name]['reason'], (name, report[name]['reason'])


def test_piezo_actuator_150v_1hz_loop(tmp_path):
    """5 kHz, a 150 V 1 Hz sine: alpha_o, alpha_e from the loop; no step, no weight."""
    rep = import_and_identify(tmp_path, 'actuator',
                              'piezo-actuator-150V-1Hz/hysteresis_v_150_1hz.csv',
                              '--time', '2', '--deflection', '3', '--deflection-unit', 'um',
                              '--voltage', '4')
    ao, ae = rep['alpha_o']['value'], rep['alpha_e']['value']
    assert 1.1e-7 < ao < 1.5e-7                    # ~0.13 um/V over +-150 V
    assert 0.05 * ao < ae < 0.3 * ao
    assert rep['alpha_o']['uncertainty'] < 0.01 * ao
    assert_null(rep, ('a', 'b'), 'no voltage step')
    assert_null(rep, ('sp',), 'no weight test')
    fit = rep['model_fit_percent']
    assert 'static' in fit['model'] and 75 < fit['sine'] < 99
    # the fitted simulator (Bouc-Wen + an input delay of the measurement chain) is better
    sim = rep['simulator']
    assert sim['ok'] and sim['fit_percent']['sine'] > 97 > fit['sine']
    assert 0.005 < sim['params']['delay.time'] < 0.03
    assert sim['params']['amplifier.voltage_max'] >= 150


@pytest.mark.parametrize('table, columns', [
    ('Model_Vi_Do.dat', ()),
    ('Test_Vi_Do_Di.dat', ('--extra', 'cantilever/deflection_reference=9')),
])
def test_piezo_micromanipulator_200hz(table, columns, tmp_path):
    """200 Hz capacitive sensor, 1 Hz sines (the Test file: the compensation run)."""
    rep = import_and_identify(tmp_path, table.split('.')[0],
                              f'piezo-micromanipulator/{table}', '--rate', '200',
                              '--voltage', '1', '--deflection', '5', '--deflection-unit', 'um',
                              *columns)
    ao, ae = rep['alpha_o']['value'], rep['alpha_e']['value']
    assert 1.0e-5 < ao < 1.5e-5                    # ~12 um/V
    assert 0.1 * ao < ae < 0.4 * ao
    assert_null(rep, ('a', 'b'), 'no voltage step')
    assert rep['model_fit_percent']['sine'] > 70
    assert rep['simulator']['fit_percent']['sine'] > 90


def test_fine_steering_mirror_multisine_gives_a_resonance_not_a_loop(tmp_path):
    """6.4 kHz multisines: D(s) from the frequency response, no slow loop."""
    fsm = 'fsm-piezo-mirror'
    rep = import_and_identify(tmp_path, 'fsm', f'{fsm}/u_300mV_train.npy',
                              '--deflection-npy', os.path.join(REAL, fsm, 'y_300mV_train.npy'),
                              '--rate', '6400', '--channel', '0', '--realisation', '0')
    assert_null(rep, ('alpha_o', 'alpha_e'), 'no slow-sine')
    dyn = rep['dynamics']
    assert dyn['method'] == 'frequency response'
    assert 500 < dyn['natural_frequency_hz'] < 2000
    assert 0.005 < dyn['damping_ratio'] < 0.5
    a, b = rep['a']['value'], rep['b']['value']
    assert a == pytest.approx(1 / (2 * math.pi * dyn['natural_frequency_hz']) ** 2)
    assert b > 0 and rep['a']['uncertainty'] < 0.25 * a
    # a SISO second order of a 3x3 mirror with several modes fits poorly: reported, low
    assert math.isfinite(dyn['fit_percent']) and dyn['fit_percent'] < 50
    assert rep['simulator']['ok'] is False and 'slow-sine' in rep['simulator']['reason']


def test_real_recordings_ship_with_their_source_and_licence():
    """The three recordings travel with the repository (data/real/), each beside the
    SOURCE file that names its origin and the licence it is published under, and the
    attribution file credits each one (MIT notices, CC BY 4.0 credit and link)."""
    attribution = open(os.path.join(REAL, 'ATTRIBUTION.md'), encoding='utf-8').read()
    for folder, data, licence in (
            ('piezo-actuator-150V-1Hz', 'hysteresis_v_150_1hz.csv', 'MIT License'),
            ('piezo-micromanipulator', 'Test_Vi_Do_Di.dat', 'MIT License'),
            ('fsm-piezo-mirror', 'y_300mV_train.npy', 'CC BY 4.0')):
        files = os.listdir(os.path.join(REAL, folder))
        assert data in files and 'SOURCE.txt' in files, folder
        texts = [open(os.path.join(REAL, folder, f), encoding='utf-8').read()
                 for f in files if f.startswith('LICENSE')]
        assert any(licence in t or 'Creative Commons Attribution 4.0' in t for t in texts)
        assert f'`{folder}/`' in attribution
    assert 'https://creativecommons.org/licenses/by/4.0/' in attribution
