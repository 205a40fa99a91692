"""Files and command lines that lose nothing and say everything.

- ``demo --out`` deletes and overwrites only what a demo wrote;
- ``import`` refuses two sources for one topic, and reads units case-sensitively;
- a YAML key given twice is refused with its file and line, wherever YAML is read;
- a NaN or inf for a float option is refused naming the option (one argparse type);
- a FIFO (or a device, a directory) given as an input file is refused up front;
- ``simulate`` says a clipped voltage and records the voltage the plant got.

Bags are read back with rosbags (an independent reader).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from piezo_force_control import params
from piezo_force_control.cli import SUBCOMMANDS, build_parser, main
from piezo_force_control.cli import _common, demo
from piezo_force_control.errors import InputError
from piezo_force_control.physics import CantileverPlant

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / 'config' / 'cantilever.yaml')
#: s a case may take before it counts as a hang (a FIFO read blocks forever)
LIMIT = 20.0


def run_cli(argv) -> tuple[int, list[str]]:
    """(exit code, stderr lines) of ``piezo-force ARGV`` in-process, under :data:`LIMIT`."""
    def expire(signum, frame):
        raise TimeoutError(f'no answer within {LIMIT} s: {argv}')
    err = io.StringIO()
    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, LIMIT)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in argv])
            except SystemExit as exc:           # argparse's usage errors
                code = exc.code
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    return code, err.getvalue().splitlines()


def error_line(lines: list[str]) -> str:
    errors = [ln for ln in lines if ': error: ' in ln]
    assert len(errors) == 1, lines
    assert not any('Traceback' in ln for ln in lines), lines
    return errors[0]


def read_with_rosbags(bag) -> dict[str, list]:
    from rosbags.highlevel import AnyReader
    out: dict[str, list] = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def tree(folder: Path) -> dict[str, bytes | None]:
    """{relative path: bytes, or None for a directory} of everything under ``folder``."""
    out = {}
    for base, dirs, files in os.walk(folder):
        for d in dirs:
            out[os.path.relpath(os.path.join(base, d), folder)] = None
        for f in files:
            path = os.path.join(base, f)
            out[os.path.relpath(path, folder)] = Path(path).read_bytes()
    return out


TABLE = 't,voltage,deflection\n' + ''.join(f'{k * 1e-3:g},{k % 7},{1e-7 * (k % 7)}\n'
                                           for k in range(50))


# ---------------------------------------------------------------- demo --out

@pytest.fixture
def quick_demo(monkeypatch):
    """The demo with its experiments replaced by stand-ins that write their own names
    (the output rules are what is tested, not the physics)."""
    experiments = ('slow_sine', 'weight_test', 'step_response', 'creep')

    def open_loop(params_, out, total=None):
        for name in experiments:
            os.makedirs(os.path.join(out, 'bags', name))
            Path(out, 'bags', name, 'metadata.yaml').write_text('x')
        for name in experiments + ('harmonic',):
            Path(out, 'plots', f'{name}.png').write_bytes(b'png')
        return [('alpha_o [nm/V]', 1.0, 1.0)]

    def graph_part(out, first, total):
        for preset in ('soft', 'flexible', 'rigid'):
            for folder in ('bags', 'logs'):
                os.makedirs(os.path.join(out, folder, f'grasp_{preset}'))
                Path(out, folder, f'grasp_{preset}', 'file').write_text('x')
        for name in ('grasp_fig15', 'grasp_fig16'):
            Path(out, 'plots', f'{name}.png').write_bytes(b'png')
        return [], {'objects': {}}

    def sweep(out, step, total):
        Path(out, 'plots', 'stiffness_sweep.png').write_bytes(b'png')
        return [], {}

    monkeypatch.setattr(demo, 'run_open_loop', open_loop)
    monkeypatch.setattr(demo, 'run_graph_part', graph_part)
    monkeypatch.setattr(demo, 'run_stiffness_sweep', sweep)


def test_demo_writes_exactly_its_own_names(tmp_path, quick_demo):
    out = tmp_path / 'demo'
    assert run_cli(['demo', '--out', out])[0] == 0
    leaves = {p for p in tree(out) if p.count(os.sep) <= 1 and p not in ('bags', 'plots',
                                                                         'logs')}
    assert leaves == set(demo.own_names('all')) | {demo.MARKER}
    marker = json.loads((out / demo.MARKER).read_text())
    assert marker['names'] == demo.own_names('all')


def test_demo_rerun_keeps_every_file_it_did_not_write(tmp_path, quick_demo):
    out = tmp_path / 'demo'
    assert run_cli(['demo', '--out', out])[0] == 0
    foreign = {'notes.txt': 'mine', os.path.join('plots', 'my_figure.png'): 'mine too',
               os.path.join('bags', 'my_bag', 'metadata.yaml'): 'a bag of mine'}
    for rel, text in foreign.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(text)
    code, lines = run_cli(['demo', '--out', out, '--parts', 'open-loop'])
    assert code == 0, lines
    for rel, text in foreign.items():
        assert (out / rel).read_text() == text, rel
    # its own names of the first run that this run does not write are gone, not kept stale
    assert not (out / 'bags' / 'grasp_rigid').exists()
    assert not (out / 'plots' / 'stiffness_sweep.png').exists()
    assert (out / 'plots' / 'slow_sine.png').exists()


def test_demo_refuses_a_foreign_file_at_one_of_its_names(tmp_path, quick_demo):
    out = tmp_path / 'demo'
    assert run_cli(['demo', '--out', out, '--parts', 'open-loop'])[0] == 0
    (out / 'plots' / 'grasp_fig15.png').write_bytes(b'my own figure')
    before = tree(out)
    code, lines = run_cli(['demo', '--out', out])
    assert code == 2
    line = error_line(lines)
    assert '--out' in line and 'plots/grasp_fig15.png was not written by piezo-force demo' \
        in line, line
    assert tree(out) == before                  # refused before anything was removed


def test_demo_refuses_a_folder_it_did_not_make(tmp_path, quick_demo):
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'data.txt').write_text('x')
    code, lines = run_cli(['demo', '--out', other])
    assert code == 2 and 'not a demo folder' in error_line(lines)
    assert tree(other) == {'data.txt': b'x'}


def test_demo_marker_cannot_make_it_delete_other_names(tmp_path, quick_demo):
    """A marker edited to list other paths: only the demo's own names are ever removed."""
    out = tmp_path / 'demo'
    assert run_cli(['demo', '--out', out, '--parts', 'open-loop'])[0] == 0
    (out / 'keep.txt').write_text('x')
    victim = tmp_path / 'victim.txt'
    victim.write_text('y')
    (out / demo.MARKER).write_text(json.dumps(
        {'names': ['keep.txt', '../victim.txt'] + demo.own_names('open-loop')}))
    assert run_cli(['demo', '--out', out, '--parts', 'open-loop'])[0] == 0
    assert (out / 'keep.txt').read_text() == 'x' and victim.read_text() == 'y'


def test_demo_folder_of_an_older_demo_keeps_foreign_files(tmp_path, quick_demo):
    """A marker without a list (older demos wrote one line of text): its names are every
    name a demo writes, anything else stays."""
    out = tmp_path / 'demo'
    (out / 'plots').mkdir(parents=True)
    (out / demo.MARKER).write_text('written by piezo-force demo\n')
    (out / 'plots' / 'harmonic.png').write_bytes(b'old')
    (out / 'plots' / 'mine.png').write_bytes(b'mine')
    assert run_cli(['demo', '--out', out, '--parts', 'open-loop'])[0] == 0
    assert (out / 'plots' / 'harmonic.png').read_bytes() == b'png'
    assert (out / 'plots' / 'mine.png').read_bytes() == b'mine'


# ---------------------------------------------------------------- import

@pytest.mark.parametrize('extra,sources,topic', [
    (['--extra', 'cantilever/voltage=deflection'],
     ('--voltage voltage', '--extra cantilever/voltage=deflection'), '/cantilever/voltage'),
    (['--extra', '/cantilever/deflection=voltage'],
     ('--deflection deflection', '--extra /cantilever/deflection=voltage'),
     '/cantilever/deflection'),
    (['--extra', 'probe=voltage', '--extra', '/probe=deflection'],
     ('--extra probe=voltage', '--extra /probe=deflection'), '/probe'),
])
def test_import_refuses_two_sources_for_one_topic(tmp_path, extra, sources, topic):
    table = write(tmp_path / 't.csv', TABLE)
    code, lines = run_cli(['import', table, '--out', tmp_path / 'b', '--time', 't',
                           '--voltage', 'voltage', '--deflection', 'deflection', *extra])
    assert code == 2
    line = error_line(lines)
    assert all(s in line for s in sources) and f'two sources for the topic {topic}' in line, \
        line
    assert sorted(os.listdir(tmp_path)) == ['t.csv']


def test_import_one_source_per_topic_still_writes_extras(tmp_path):
    table = write(tmp_path / 't.csv', TABLE)
    bag = tmp_path / 'b'
    code, lines = run_cli(['import', table, '--out', bag, '--time', 't', '--voltage',
                           'voltage', '--deflection', 'deflection', '--extra',
                           'probe=deflection'])
    assert code == 0, lines
    topics = read_with_rosbags(bag)
    assert set(topics) == {'/cantilever/voltage', '/cantilever/deflection', '/probe'}
    assert [m.data for m in topics['/probe']] == [1e-7 * (k % 7) for k in range(50)]


@pytest.mark.parametrize('unit,factor', [('MV', 1e6), ('mV', 1e-3), ('kV', 1e3),
                                         ('V', 1.0), ('uV', 1e-6), ('µV', 1e-6)])
def test_import_units_are_case_sensitive_si_prefixes(tmp_path, unit, factor):
    table = write(tmp_path / 't.csv', TABLE)
    bag = tmp_path / 'b'
    code, lines = run_cli(['import', table, '--out', bag, '--time', 't', '--voltage',
                           'voltage', '--deflection', 'deflection', '--voltage-unit', unit])
    assert code == 0, lines
    voltage = [m.data for m in read_with_rosbags(bag)['/cantilever/voltage']]
    assert voltage == [(k % 7) * factor for k in range(50)]


@pytest.mark.parametrize('flag,unit,meant', [('--voltage-unit', 'mv', 'MV or mV'),
                                             ('--voltage-unit', 'v', 'V'),
                                             ('--deflection-unit', 'UM', 'um'),
                                             ('--time-unit', 'MS', 'Ms or ms'),
                                             ('--voltage-unit', 'volt', None)])
def test_import_refuses_an_unknown_or_ambiguous_unit(tmp_path, flag, unit, meant):
    table = write(tmp_path / 't.csv', TABLE)
    code, lines = run_cli(['import', table, '--out', tmp_path / 'b', '--time', 't',
                           '--voltage', 'voltage', '--deflection', 'deflection', flag, unit])
    assert code == 2
    line = error_line(lines)
    assert f'{flag}: unknown unit {unit!r}' in line and '(one of ' in line, line
    assert (f'did you mean {meant}?' in line) if meant else 'did you mean' not in line, line
    assert sorted(os.listdir(tmp_path)) == ['t.csv']


# ---------------------------------------------------------------- YAML keys given twice

DUPLICATE = 'cantilever:\n  ros__parameters:\n    seed: 1\n    dynamics:\n      a: 4.7e-8\n' \
            '      b: 1.0e-4\n      a: 5.0e-8\n'


def test_a_yaml_key_given_twice_is_refused_with_file_and_line(tmp_path):
    path = write(tmp_path / 'm.yaml', DUPLICATE)
    with pytest.raises(InputError) as exc:
        params.load_params_file(path, 'cantilever')
    assert str(exc.value) == f"{path}: line 7: key 'a' given twice"
    # the libyaml fast path and the cache: the same answer on every read
    with pytest.raises(InputError, match="line 7: key 'a' given twice"):
        params.load_params_sections(path)
    with pytest.raises(InputError, match="here: line 1: key 'x' given twice"):
        params.parse_yaml('{x: 1, x: 2}', 'here')
    # merge keys may be overridden, as YAML allows
    assert params.parse_yaml('b: &b {x: 1, y: 2}\nc: {<<: *b, x: 3}\n', 'here')['c'] == \
        {'x': 3, 'y': 2}


def test_a_yaml_key_given_twice_is_refused_by_every_reader(tmp_path):
    model = write(tmp_path / 'm.yaml', DUPLICATE)
    csv = write(tmp_path / 'v.csv', 't,voltage\n0,0\n0.001,1\n')
    code, lines = run_cli(['simulate', '--model', model, '--voltage', csv, '--out',
                           tmp_path / 'b'])
    assert code == 2 and error_line(lines).endswith(f"{model}: line 7: key 'a' given twice")
    code, lines = run_cli(['synthesize', '--no-robustness', '--set', 'weights={a: 1, a: 2}'])
    assert code == 2 and "line 1: key 'a' given twice" in error_line(lines)
    # a bag's metadata.yaml
    good = tmp_path / 'good'
    assert run_cli(['simulate', '--model', MODEL, '--voltage', csv, '--out', good])[0] == 0
    meta = good / 'metadata.yaml'
    text = meta.read_text()
    meta.write_text(text.replace('  version: 9\n', '  version: 9\n  version: 9\n', 1))
    from piezo_force_control.bag import read_bag
    with pytest.raises(InputError, match=r"metadata.yaml: line \d+: key 'version' given "
                                         r"twice"):
        from piezo_force_control.bag.metadata import load_metadata
        load_metadata(good)
    rec = read_bag(good)                  # not strict: the problem is said, not hidden
    assert any("key 'version' given twice" in p for p in rec.problems), rec.problems


def test_a_nodes_params_files_are_read_by_the_same_rule(tmp_path):
    """rcl's parser takes a duplicate silently: a node checks its --params-file files with
    params.check_ros_params_files before rclpy reads them."""
    good = write(tmp_path / 'good.yaml', 'echo:\n  ros__parameters:\n    gain: 2.0\n')
    dup = write(tmp_path / 'dup.yaml', 'echo:\n  ros__parameters:\n    gain: 2.0\n'
                                       '    gain: 3.0\n')
    argv = ['echo', '--ros-args', '-r', '__node:=echo', '--params-file', good,
            '--params-file', dup, '--', '--params-file', 'not-a-ros-argument']
    assert params.ros_params_files(argv) == [good, dup]
    with pytest.raises(InputError) as exc:
        params.check_ros_params_files(argv)
    assert str(exc.value) == f"{dup}: line 4: key 'gain' given twice"
    params.check_ros_params_files(argv[:6])


# ---------------------------------------------------------------- non-finite numbers

def _float_options():
    """(subcommand, option) of every option of every subcommand."""
    for name in SUBCOMMANDS:
        parser = build_parser(name)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for action in sub.choices[name]._actions:
            yield name, action


def test_every_float_option_uses_the_shared_finite_type():
    typed = [(name, a.option_strings[0]) for name, a in _float_options()
             if a.type is _common.finite_float]
    assert ('identify', '--weight-force') in typed and ('import', '--rate') in typed
    assert ('diagnose', '--skip') in typed and ('bringup', '--duration') in typed
    plain = [(name, a.option_strings) for name, a in _float_options() if a.type is float]
    assert plain == []


@pytest.mark.parametrize('argv,flag', [
    (['identify', 'BAG', '--step', 'nan:1'], '--step'),
    (['identify', 'BAG', '--step', '0:inf'], '--step'),
    (['identify', 'BAG', '--sine=-inf:'], '--sine'),
    (['identify', 'BAG', '--weight', ':nan'], '--weight'),
    (['identify', 'BAG', '--weight-force', 'inf'], '--weight-force'),
    (['identify', 'BAG', '--weight-force', 'nan'], '--weight-force'),
    (['identify', 'BAG', '--max-relative-uncertainty', 'inf'], '--max-relative-uncertainty'),
    (['identify', 'BAG', '--max-relative-uncertainty', 'nan'], '--max-relative-uncertainty'),
    (['import', 'TABLE', '--rate', 'inf', '--voltage', 'voltage', '--deflection',
      'deflection'], '--rate'),
    (['import', 'TABLE', '--rate=-inf', '--voltage', 'voltage', '--deflection',
      'deflection'], '--rate'),
])
def test_a_non_finite_number_is_refused_naming_the_option(tmp_path, argv, flag):
    csv = write(tmp_path / 'v.csv', 't,voltage\n0,0\n0.01,10\n0.02,0\n')
    bag = tmp_path / 'bag'
    assert run_cli(['simulate', '--model', MODEL, '--voltage', csv, '--out', bag])[0] == 0
    table = write(tmp_path / 't.csv', TABLE)
    line = [str(bag) if a == 'BAG' else table if a == 'TABLE' else a for a in argv]
    before = tree(tmp_path)
    code, lines = run_cli(line + ['--out', tmp_path / 'out'])
    assert code == 2
    assert f'argument {flag}' in error_line(lines) or f'{flag}: ' in error_line(lines)
    assert 'finite' in error_line(lines), lines
    assert tree(tmp_path) == before


# ---------------------------------------------------------------- non-regular inputs

def _fifo(tmp_path, name='fifo') -> str:
    path = str(tmp_path / name)
    os.mkfifo(path)
    return path


@pytest.mark.parametrize('make_argv,needle', [
    (lambda d, fifo: ['simulate', '--model', fifo, '--voltage', d['csv'], '--out', d['out']],
     'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['simulate', '--model', MODEL, '--voltage', fifo, '--out', d['out']],
     'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['import', fifo, '--out', d['out'], '--rate', '10', '--voltage', '1',
                      '--deflection', '2'], 'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['synthesize', '--params', fifo, '--no-robustness'],
     'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['identify', fifo, '--out', d['out']],
     'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['repair', fifo], 'is a FIFO (named pipe), expected a regular file'),
    (lambda d, fifo: ['simulate', '--model', '/dev/zero', '--voltage', d['csv'], '--out',
                      d['out']], '/dev/zero: is a character device'),
    (lambda d, fifo: ['import', d['dir'], '--out', d['out'], '--rate', '10'],
     'is a directory, expected a text table'),
])
def test_a_fifo_or_device_as_an_input_is_refused_up_front(tmp_path, make_argv, needle):
    d = {'csv': write(tmp_path / 'v.csv', 't,voltage\n0,0\n0.001,1\n'),
         'out': str(tmp_path / 'out'), 'dir': str(tmp_path / 'folder')}
    os.makedirs(d['dir'])
    code, lines = run_cli(make_argv(d, _fifo(tmp_path)))
    assert code == 2
    assert needle in error_line(lines), lines
    assert not os.path.exists(d['out'])


def test_a_fifo_inside_a_bag_is_refused(tmp_path):
    csv = write(tmp_path / 'v.csv', 't,voltage\n0,0\n0.001,1\n')
    bag = tmp_path / 'bag'
    assert run_cli(['simulate', '--model', MODEL, '--voltage', csv, '--out', bag])[0] == 0
    mcap = next(bag.glob('*.mcap'))
    mcap.unlink()
    os.mkfifo(mcap)
    for argv in (['identify', bag, '--out', tmp_path / 'p.yaml'], ['repair', bag]):
        code, lines = run_cli(argv)
        assert code == 2 and f'{mcap}: is a FIFO' in error_line(lines), (argv, lines)
    (bag / 'metadata.yaml').unlink()
    os.mkfifo(bag / 'metadata.yaml')
    code, lines = run_cli(['identify', bag, '--out', tmp_path / 'p.yaml'])
    assert code == 2 and 'is a FIFO' in error_line(lines), lines


# ---------------------------------------------------------------- simulate: clipped input

def test_simulate_says_a_clipped_voltage_and_records_what_the_plant_got(tmp_path):
    rows = [(0.0, 0.0), (0.002, 1e6), (0.004, -250.0), (0.006, 40.0), (0.008, 40.0)]
    csv = write(tmp_path / 'v.csv', 't,voltage\n' + ''.join(f'{t},{v}\n' for t, v in rows))
    bag = tmp_path / 'bag'
    code, lines = run_cli(['simulate', '--model', MODEL, '--voltage', csv, '--out', bag,
                           '--seed', '5', '--json', tmp_path / 's.json'])
    assert code == 0, lines
    warnings = [ln for ln in lines if 'warning' in ln]
    assert warnings == [
        f'piezo-force simulate: warning: --voltage {csv}: 40 of 81 samples outside the '
        f"amplifier's range -100..100 V (given -250..1e+06 V): clipped, the bag records the "
        f'voltage the plant got'], lines
    topics = read_with_rosbags(bag)
    recorded = np.array([m.data for m in topics['/cantilever/voltage']])
    t = np.arange(81) * 1e-4
    command = np.select([t < 0.002 - 1e-12, t < 0.004 - 1e-12, t < 0.006 - 1e-12],
                        [0.0, 1e6, -250.0], 40.0)
    assert np.array_equal(recorded, np.clip(command, -100.0, 100.0))
    # the plant was held at the rail: the same samples as simulating the clipped voltage
    expected = CantileverPlant.from_file(MODEL, seed=5).simulate(np.clip(command, -100, 100))
    assert np.array_equal([m.wrench.force.x for m in topics['/cantilever/force']],
                          expected.force)
    summary = json.loads((tmp_path / 's.json').read_text())
    assert summary['voltage_clipped_samples'] == 40
    assert summary['amplifier_range_v'] == [-100.0, 100.0]


def test_simulate_within_the_range_says_nothing(tmp_path):
    csv = write(tmp_path / 'v.csv', 't,voltage\n0,0\n0.001,100\n0.002,-100\n')
    code, lines = run_cli(['simulate', '--model', MODEL, '--voltage', csv, '--out',
                           tmp_path / 'bag'])
    assert code == 0 and not [ln for ln in lines if 'warning' in ln], lines


def test_simulate_closed_loop_records_the_voltage_the_plant_got(tmp_path):
    """The controller may command more than the amplifier gives: the bag holds what the
    plant got, and the line says so."""
    model = tmp_path / 'm.yaml'
    text = Path(MODEL).read_text()
    assert '      voltage_min: -100.0' in text and '      voltage_max: 100.0' in text
    model.write_text(text.replace('      voltage_min: -100.0', '      voltage_min: -5.0')
                     .replace('      voltage_max: 100.0', '      voltage_max: 5.0'))
    reference = write(tmp_path / 'r.csv', 't,force\n0,0\n0.002,0.008\n0.01,0.008\n')
    bag = tmp_path / 'bag'
    code, lines = run_cli(['simulate', '--model', model, '--object', 'rigid', '--reference',
                           reference, '--controller', str(ROOT / 'config' / 'controller.yaml'),
                           '--out', bag])
    assert code == 0, lines
    (warning,) = [ln for ln in lines if 'warning' in ln]
    assert "the voltage command: " in warning and "range -5..5 V" in warning, warning
    voltage = np.array([m.data for m in read_with_rosbags(bag)['/cantilever/voltage']])
    assert voltage.max() == 5.0 and voltage.min() >= -5.0
