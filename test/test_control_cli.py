"""``piezo-force synthesize``: output, JSON, exit codes."""
import json
import os

import pytest

from piezo_force_control.cli import build_parser, main

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config', 'controller.yaml')


def test_registered():
    parser = build_parser()
    ns = parser.parse_args(['synthesize', '--params', CONFIG])
    assert ns._name == 'synthesize'


def test_synthesize_prints_and_writes_json(tmp_path, capsys):
    out = tmp_path / 'syn.json'
    assert main(['synthesize', '--params', CONFIG, '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'gamma: 1.0' in text and 'paper 1.04' in text
    assert 'order: full 5 (paper 5), reduced 3 (paper 3)' in text
    assert 'paper K (Eq. 24)' in text and 'reduced K (Eq. 24 form)' in text
    data = json.loads(out.read_text())
    assert 1.0 <= data['gamma'] <= 1.1
    assert data['order_full'] == 5 and data['order_reduced'] == 3
    step = data['step']
    assert step['settling_time_s'] <= 0.010
    assert step['overshoot'] <= 0.01
    assert step['static_error'] <= 1e-3
    assert data['robustness']['all_stable'] is True
    assert data['robustness']['worst']['static_error']['value'] <= 1e-3
    assert len(data['poles_reduced']) == 3
    assert data['paper']['gamma'] == 1.04
    assert not [p for p in os.listdir(tmp_path) if '.tmp' in p]


def test_overrides_and_designs(tmp_path, capsys):
    out = tmp_path / 'pi.json'
    assert main(['synthesize', '--design', 'pi', '--set', 'loop_rate=20000',
                 '--no-robustness', '--json', str(out)]) == 0
    data = json.loads(out.read_text())
    assert data['design'] == 'pi' and data['loop_rate_hz'] == 20000.0
    assert 'robustness' not in data


@pytest.mark.parametrize('content, field', [
    ('controller:\n  ros__parameters:\n    weights:\n      effort: -1\n', 'weights.effort'),
    ('controller:\n  ros__parameters:\n    loop_rat: 5\n', 'loop_rat'),
    ('controller:\n  ros__parameters:\n    reduction:\n      order: 0\n', 'reduction.order'),
    ('controller: [1, 2\n', 'not valid YAML'),
    ('other:\n  ros__parameters: {}\n', 'no section for node "controller"'),
])
def test_bad_params_file_exit_2(tmp_path, capsys, content, field):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(content)
    out = tmp_path / 'x.json'
    assert main(['synthesize', '--params', str(bad), '--json', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and str(bad) in err[0]
    assert not out.exists()


def test_bad_set_exit_2(capsys):
    assert main(['synthesize', '--set', 'loop_rate', '--no-robustness']) == 2
    assert 'NAME=VALUE' in capsys.readouterr().err
