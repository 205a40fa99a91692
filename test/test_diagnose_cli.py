"""``piezo-force diagnose`` end to end: bag in; JSON, augmented params file and report out;
bad input -> one line and exit 2, nothing written."""
import json
import os
import shutil

import numpy as np
import pytest

from piezo_force_control.bag import BagWriter
from piezo_force_control.cli import main
from piezo_force_control.diagnose import VOCABULARY
from piezo_force_control.metrics import nrmse_fit
from piezo_force_control.recording import load_recording
from piezo_force_control.diagnose.replay import NOISE_FREE
from piezo_force_control.diagnose.suite import CaseSpec, generate_case, write_case
from piezo_force_control.params import load_params_file, resolve_params
from piezo_force_control.physics import NODE_SPECS, CantileverPlant


@pytest.fixture(scope='module')
def case_dir(tmp_path_factory):
    """A recording of the free tip under voltage steps whose plant has an input delay
    and a thermal drift of the piezo gain that the model lacks."""
    root = tmp_path_factory.mktemp('diag_cli')
    case = generate_case(CaseSpec(21, ('delay', 'thermal_drift'), 'steps', 'free', seed=5))
    write_case(case, str(root))
    return root / 'case_0021', case


def run_cli(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as exc:
        main(['diagnose', '--help'])
    assert exc.value.code == 0
    assert '--model' in capsys.readouterr().out


@pytest.mark.heavy
def test_diagnose_writes_json_report_and_a_loadable_augmented_model(case_dir, tmp_path,
                                                                    capsys):
    base, case = case_dir
    out_yaml = tmp_path / 'augmented.yaml'
    report = tmp_path / 'report'
    js = tmp_path / 'diag.json'
    code, out, err = run_cli(['diagnose', str(base / 'recording'), '--model',
                              str(base / 'model.yaml'), '--out', str(out_yaml), '--report',
                              str(report), '--json', str(js)], capsys)
    assert code == 0, err
    assert out.startswith('verdict: ')
    assert '[diagnose]' in err and '100.0%' in err              # progress was shown
    result = json.loads(js.read_text())
    assert list(result) == ['fit_before', 'fit_after', 'mismatch_windows', 'findings',
                            'verdict', 'refinements', 'residual', 'burn_in', 'summary']
    assert set(result['verdict']) == {'delay', 'thermal_drift'}
    assert result['fit_after']['deflection'] > result['fit_before']['deflection'] + 1.0
    assert {f['effect'] for f in result['findings']} == set(VOCABULARY)
    # the report: plots and a summary that names the verdict
    files = set(os.listdir(report))
    assert {'summary.md', 'overlay.png', 'residual.png', 'spectrum.png', 'regimes.png',
            'details.json', 'diagnosis.json'} <= files
    for png in ('overlay.png', 'residual.png', 'spectrum.png'):
        assert (report / png).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    summary = (report / 'summary.md').read_text()
    assert summary.startswith('# Mismatch diagnosis: ')
    assert 'delay' in summary and 'thermal_drift' in summary and '](overlay.png)' in summary
    assert not os.path.exists(str(report) + '.partial')
    # the augmented file: loads as the plant and as the cantilever node's parameters
    plant = CantileverPlant.from_file(out_yaml)
    assert plant.params['delay.enabled'] and plant.params['thermal_drift.enabled']
    assert plant.params['delay.time'] == pytest.approx(case.truth['delay.time'], abs=1.1e-4)
    declared = NODE_SPECS + tuple(CantileverPlant.parameter_specs())
    resolve_params(declared, load_params_file(out_yaml, 'cantilever'))
    # ... and simulating with it matches the recording better than the model did
    rec = load_recording(str(base / 'recording'))
    y = rec.outputs['deflection']

    def fit_of(params):
        p = dict(params)
        p.update(NOISE_FREE)
        return nrmse_fit(y, CantileverPlant(p).simulate(rec.voltage).deflection)

    before = fit_of(load_params_file(base / 'model.yaml', 'cantilever'))
    after = fit_of(load_params_file(out_yaml, 'cantilever'))
    assert after > before + 1.0
    # piezo-force simulate takes the augmented file as it is
    csv = tmp_path / 'u.csv'
    n = 5000
    np.savetxt(csv, np.column_stack([rec.t[:n], rec.voltage[:n]]), delimiter=',',
               header='t,voltage', comments='')
    code, _, err = run_cli(['simulate', '--model', str(out_yaml), '--voltage', str(csv),
                            '--out', str(tmp_path / 'resim')], capsys)
    assert code == 0, err


def one_line_error(code, err, *words):
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith('piezo-force diagnose: error: '), err
    for w in words:
        assert w in lines[0], lines[0]


def test_missing_voltage_topic(case_dir, tmp_path, capsys):
    base, case = case_dir
    bag = tmp_path / 'no_voltage'
    rec = case.recording
    with BagWriter(str(bag)) as writer:
        writer.write_float64_series('cantilever/deflection', rec.t, rec.outputs['deflection'])
    js = tmp_path / 'x.json'
    code, _, err = run_cli(['diagnose', str(bag), '--model', str(base / 'model.yaml'),
                            '--json', str(js), '--quiet'], capsys)
    one_line_error(code, err, 'cantilever/voltage')
    assert not js.exists()


def test_no_output_topic(case_dir, tmp_path, capsys):
    base, case = case_dir
    bag = tmp_path / 'voltage_only'
    rec = case.recording
    with BagWriter(str(bag)) as writer:
        writer.write_float64_series('cantilever/voltage', rec.t, rec.voltage)
    code, _, err = run_cli(['diagnose', str(bag), '--model', str(base / 'model.yaml'),
                            '--quiet'], capsys)
    one_line_error(code, err, 'cantilever/force', 'cantilever/deflection')


def test_truncated_bag(case_dir, tmp_path, capsys):
    base, _ = case_dir
    bag = tmp_path / 'cut'
    shutil.copytree(base / 'recording', bag)
    mcap = next(p for p in bag.iterdir() if p.suffix == '.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(0.4 * len(data))])
    out_yaml = tmp_path / 'aug.yaml'
    code, _, err = run_cli(['diagnose', str(bag), '--model', str(base / 'model.yaml'),
                            '--out', str(out_yaml), '--quiet'], capsys)
    one_line_error(code, err, 'cut')
    assert not out_yaml.exists()


def test_bad_model_and_bad_options(case_dir, tmp_path, capsys):
    base, _ = case_dir
    bag = str(base / 'recording')
    code, _, err = run_cli(['diagnose', bag, '--model', str(tmp_path / 'nope.yaml')], capsys)
    one_line_error(code, err, 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('cantilever:\n  ros__parameters:\n    dynamics: {a: -1.0}\n')
    code, _, err = run_cli(['diagnose', bag, '--model', str(bad), '--quiet'], capsys)
    one_line_error(code, err, 'dynamics.a')
    code, _, err = run_cli(['diagnose', bag, '--model', str(base / 'model.yaml'),
                            '--effects', 'delay,gravity'], capsys)
    one_line_error(code, err, 'gravity')
    code, _, err = run_cli(['diagnose', bag, '--model', str(base / 'model.yaml'), '--out',
                            str(base / 'model.yaml')], capsys)
    one_line_error(code, err, 'must not overwrite')
    report = tmp_path / 'full'
    report.mkdir()
    (report / 'keep.txt').write_text('mine')
    code, _, err = run_cli(['diagnose', bag, '--model', str(base / 'model.yaml'), '--report',
                            str(report)], capsys)
    one_line_error(code, err, 'already exists')
    assert os.listdir(report) == ['keep.txt']
    code, _, err = run_cli(['diagnose', str(tmp_path / 'missing_bag'), '--model',
                            str(base / 'model.yaml')], capsys)
    one_line_error(code, err, 'missing_bag')


def test_restricted_effects_and_clean_recording(tmp_path, capsys):
    """With --effects the library is narrowed; a clean recording gives none."""
    case = generate_case(CaseSpec(3, (), 'sine', 'free', seed=2))
    write_case(case, str(tmp_path))
    base = tmp_path / 'case_0003'
    js = tmp_path / 'clean.json'
    code, out, err = run_cli(['diagnose', str(base / 'recording'), '--model',
                              str(base / 'model.yaml'), '--effects', 'delay,creep',
                              '--json', str(js), '--quiet'], capsys)
    assert code == 0, err
    result = json.loads(js.read_text())
    assert result['verdict'] == ['none'] and result['mismatch_windows'] == []
    assert [f['effect'] for f in result['findings']][0] == 'none'
    assert {f['effect'] for f in result['findings']} == {'none', 'delay', 'creep'}
    assert result['fit_after'] == result['fit_before']
    assert np.isfinite(result['fit_before']['deflection'])
