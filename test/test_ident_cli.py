"""``piezo-force identify`` and ``piezo-force import``: bad input, flags, not identifiable."""
import json
import os

import numpy as np
import pytest

from piezo_force_control.bag import BagWriter, read_bag
from piezo_force_control.cli import main
from piezo_force_control.ident.experiments import (IdentificationExperiment,
                                                   simulate_experiment, write_experiment_bag)

SHORT = IdentificationExperiment(frequency=1.0, periods=2.5, pause=0.2, step_hold=1.0,
                                 rest=0.3, load_hold=0.5)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('ident') / 'exp'
    res, u, load = simulate_experiment({'sample_rate': 5000.0}, SHORT, seed=3)
    write_experiment_bag(path, res, u, load)
    return path


def run_cli(args, capsys):
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:           # argparse's usage errors (a bad T0:T1, a bad number)
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def error_line(err):
    lines = [ln for ln in err if 'error:' in ln]
    assert len(lines) == 1, err
    return lines[0]


def test_help_exits_zero(capsys):
    for cmd in ('identify', 'import'):
        with pytest.raises(SystemExit) as exc:
            main([cmd, '--help'])
        assert exc.value.code == 0
    out = capsys.readouterr().out
    assert 'cantilever/tip_load' in out and '--weight-force' in out and '--deflection-unit' in out


def test_truncated_and_corrupt_bags_exit_2_naming_the_file(bag, tmp_path, capsys):
    mcap = next(p for p in os.listdir(bag) if p.endswith('.mcap'))
    data = (bag / mcap).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    out = tmp_path / 'p.yaml'
    code, err = run_cli(['identify', cut, '--out', out], capsys)
    line = error_line(err)
    assert code == 2 and 'cut.mcap' in line and 'readable' in line
    assert not out.exists()
    # the first half lacks the deflection: --allow-damaged says so
    code, err = run_cli(['identify', cut, '--out', out, '--allow-damaged'], capsys)
    assert code == 2 and "no topic 'cantilever/deflection'" in error_line(err)
    # the tail cut off (the tip-load chunk and the summary): the readable part is used
    tail = tmp_path / 'tail.mcap'
    tail.write_bytes(data[:int(len(data) * 0.97)])
    code, err = run_cli(['identify', tail, '--out', out], capsys)
    assert code == 2 and 'tail.mcap' in error_line(err)
    code, _ = run_cli(['identify', tail, '--out', out, '--allow-damaged',
                       '--json', tmp_path / 'p.json', '--no-simulator-fit'], capsys)
    assert code == 0
    report = json.loads((tmp_path / 'p.json').read_text())
    assert any('damaged' in n for n in report['notes'])
    corrupt = tmp_path / 'corrupt.mcap'
    raw = bytearray(data)
    mid = len(raw) // 3
    raw[mid:mid + 2000] = os.urandom(2000)
    corrupt.write_bytes(bytes(raw))
    code, err = run_cli(['identify', corrupt, '--out', out], capsys)
    assert code == 2 and 'corrupt.mcap' in error_line(err)
    code, err = run_cli(['identify', tmp_path / 'nothing', '--out', out], capsys)
    assert code == 2 and 'nothing' in error_line(err)


def test_missing_topic_lists_the_topics_there_are(tmp_path, capsys):
    path = tmp_path / 'volts_only'
    t = np.arange(1000) * 1e-4
    with BagWriter(path) as w:
        w.write_float64_series('cantilever/voltage', t, np.zeros(1000))
        w.write_float64_series('other/thing', t, np.zeros(1000))
    code, err = run_cli(['identify', path, '--out', tmp_path / 'p.yaml'], capsys)
    line = error_line(err)
    assert code == 2 and 'cantilever/deflection' in line
    assert 'cantilever/voltage' in line and 'other/thing' in line


def test_bad_flags_exit_2(bag, tmp_path, capsys):
    out = tmp_path / 'p.yaml'
    for flags, words in ((['--sine', '5:3'], 'T1 must be after T0'),
                         (['--step', 'abc'], 'T0:T1'),
                         (['--weight-force', '-1'], 'must be > 0'),
                         (['--sine', '100:200'], 'holds no samples')):
        code, err = run_cli(['identify', bag, '--out', out, *flags], capsys)
        assert code == 2 and words in error_line(err), flags
    assert not out.exists()


def test_segments_from_flags_and_too_short_segments_are_null(bag, tmp_path, capsys):
    sch = SHORT.schedule()
    s0 = sch['sine'][0]
    step_t = sch['step'][0]
    js = tmp_path / 'flags.json'
    code, _ = run_cli(['identify', bag, '--out', tmp_path / 'f.yaml', '--json', js,
                       '--sine', f'{s0 + 0.2}:{s0 + 0.9}',          # under one branch
                       '--step', f'{step_t - 0.01}:{step_t + 0.0016}',  # 1.6 ms hold
                       '--weight', f'{SHORT.load_on - 0.1}:{SHORT.load_on + 0.01}',
                       '--no-simulator-fit'], capsys)
    assert code == 0
    rep = json.loads(js.read_text())
    for name in ('alpha_o', 'alpha_e', 'a', 'b', 'sp'):
        assert rep[name]['value'] is None and rep[name]['uncertainty'] is None, name
        assert rep[name]['reason'], name
    assert 'branch' in rep['alpha_o']['reason']
    assert 'too short' in rep['a']['reason']
    assert 'too short' in rep['sp']['reason']
    assert {s['source'] for s in rep['segments']} == {'flag'}
    # the params file still holds every cantilever parameter and no made-up model entry
    text = (tmp_path / 'f.yaml').read_text()
    assert 'controller:' in text and 'alpha_o' not in text.split('controller:')[1]
    # the right windows give the parameters
    code, _ = run_cli(['identify', bag, '--out', tmp_path / 'g.yaml', '--json', js,
                       '--sine', f'{s0}:{sch["sine"][1]}',
                       '--step', f'{step_t - 0.05}:{sch["step"][1]}',
                       '--weight', f'0:{SHORT.load_on + SHORT.load_hold + 0.3}',
                       '--no-simulator-fit'], capsys)
    rep = json.loads(js.read_text())
    assert all(rep[n]['value'] is not None for n in ('alpha_o', 'alpha_e', 'a', 'b', 'sp'))
    assert rep['sp']['value'] == pytest.approx(1.931e-3, rel=0.01)


def test_weight_force_without_tip_load_topic(tmp_path, capsys):
    res, u, load = simulate_experiment({'sample_rate': 5000.0}, SHORT, seed=5)
    path = tmp_path / 'noload'
    with BagWriter(path) as w:
        w.write_float64_series('cantilever/voltage', res.t, u)
        w.write_float64_series('cantilever/deflection', res.t, res.deflection)
    js = tmp_path / 'w.json'
    code, _ = run_cli(['identify', path, '--out', tmp_path / 'w.yaml', '--json', js,
                       '--no-simulator-fit'], capsys)
    assert code == 0
    assert 'tip_load' in json.loads(js.read_text())['sp']['reason']
    code, err = run_cli(['identify', path, '--out', tmp_path / 'w.yaml', '--weight', '0:1'],
                        capsys)
    assert code == 2 and '--weight-force' in error_line(err)
    code, _ = run_cli(['identify', path, '--out', tmp_path / 'w.yaml', '--json', js,
                       '--weight-force', SHORT.load, '--no-simulator-fit'], capsys)
    rep = json.loads(js.read_text())
    assert rep['sp']['value'] == pytest.approx(1.931e-3, rel=0.01)


# ------------------------------------------------------------------ import

def test_import_csv_with_header_units_scale_and_nan(tmp_path, capsys):
    n = 2000
    t = np.arange(n) / 1000.0
    volts = 10 * np.sin(2 * np.pi * t)
    um = 5.0 * volts
    lines = ['time_ms,U [V],x_um,F_mN']
    for k in range(n):
        x = 'nan' if k == 7 else f'{um[k]:.9g}'
        lines.append(f'{t[k] * 1e3:.6f},{volts[k]:.9g},{x},{0.5:.3f}')
    csv = tmp_path / 'daq.csv'
    csv.write_text('\n'.join(lines) + '\n')
    out = tmp_path / 'daq_bag'
    code, err = run_cli(['import', csv, '--out', out, '--time', 'time_ms', '--time-unit', 'ms',
                         '--voltage', 'U [V]', '--deflection', 3, '--deflection-unit', 'um',
                         '--force', 'F_mN', '--force-unit', 'mN', '--scale', 'deflection=-1',
                         '--json', tmp_path / 'imp.json'], capsys)
    assert code == 0, err
    rec = read_bag(out)
    d = rec['cantilever/deflection']
    assert d.count == n and np.isnan(d.values[7])
    assert np.nanmax(np.abs(d.values + 5e-6 * volts)) < 1e-12
    assert rec['cantilever/force'].values[0] == pytest.approx(5e-4)
    assert rec['cantilever/force'].stamp[5] == pytest.approx(0.005)
    assert json.loads((tmp_path / 'imp.json').read_text())['nan_samples'] == {'deflection': 1}


def test_import_whitespace_table_without_header_and_npy(tmp_path, capsys):
    data = np.column_stack([np.linspace(0, 1, 300), np.zeros(300), np.linspace(0, 2, 300)])
    dat = tmp_path / 'm.dat'
    np.savetxt(dat, data, fmt='%.6f', delimiter='\t')
    code, err = run_cli(['import', dat, '--out', tmp_path / 'b1', '--rate', 200,
                         '--voltage', 1, '--deflection', 3, '--deflection-unit', 'um'], capsys)
    assert code == 0, err
    rec = read_bag(tmp_path / 'b1')
    assert rec['cantilever/voltage'].log_time[1] == pytest.approx(1 / 200)
    assert rec['cantilever/deflection'].values[-1] == pytest.approx(2e-6)
    u = np.random.default_rng(0).normal(size=(64, 3, 2, 2))
    np.save(tmp_path / 'u.npy', u)
    np.save(tmp_path / 'y.npy', 2 * u)
    code, err = run_cli(['import', tmp_path / 'u.npy', '--deflection-npy', tmp_path / 'y.npy',
                         '--rate', 6400, '--channel', 2, '--realisation', 1,
                         '--out', tmp_path / 'b2'], capsys)
    assert code == 0, err
    rec = read_bag(tmp_path / 'b2')
    v = rec['cantilever/voltage'].values
    assert np.array_equal(v, np.concatenate([u[:, 2, 1, 0], u[:, 2, 1, 1]]))
    assert np.allclose(rec['cantilever/deflection'].values, 2 * v)


def test_import_bad_input_exits_2(tmp_path, capsys):
    csv = tmp_path / 'bad.csv'
    csv.write_text('t,v,x\n0,1,2\n0.1,oops,3\n0.2,1,2\n')
    code, err = run_cli(['import', csv, '--out', tmp_path / 'o', '--time', 't',
                         '--voltage', 'v', '--deflection', 'x'], capsys)
    assert code == 2 and 'line 3' in error_line(err) and 'oops' in error_line(err)
    back = tmp_path / 'back.csv'
    back.write_text('t,v,x\n0,1,2\n0.2,1,3\n0.1,1,2\n')
    code, err = run_cli(['import', back, '--out', tmp_path / 'o', '--time', 't',
                         '--voltage', 'v', '--deflection', 'x'], capsys)
    assert code == 2 and 'time must increase' in error_line(err)
    good = tmp_path / 'good.csv'
    good.write_text('t,v,x\n0,1,2\n0.1,1,3\n')
    for flags, words in ((['--voltage', 'w', '--deflection', 'x'], "no column 'w'"),
                         (['--voltage', '9', '--deflection', 'x'], 'has 3 columns'),
                         (['--voltage', '0', '--deflection', 'x'], 'numbered from 1'),
                         (['--voltage', 'v', '--deflection', 'x', '--deflection-unit',
                           'furlong'], 'unknown unit'),
                         (['--voltage', 'v'], 'deflection column is required')):
        code, err = run_cli(['import', good, '--out', tmp_path / 'o', '--time', 't', *flags],
                            capsys)
        assert code == 2 and words in error_line(err), flags
    assert not (tmp_path / 'o').exists()
    os.makedirs(tmp_path / 'exists')
    code, err = run_cli(['import', good, '--out', tmp_path / 'exists', '--time', 't',
                         '--voltage', 'v', '--deflection', 'x'], capsys)
    assert code == 2 and 'already exists' in error_line(err)
