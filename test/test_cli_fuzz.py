"""Hostile but fair input to every subcommand: a table of bad command lines.

Each case runs in-process through ``piezo_force_control.cli.main`` under a time limit and
must give exit 2, exactly one ``piezo-force NAME: error: ...`` line naming the culprit (the
file, field or flag), no traceback, every input's bytes unchanged, and no output or
partial file left. The fixtures (a tiny bag from ``simulate``, params files, CSVs, damaged
copies) are built once per module. The counts are in README.md (Command line).
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import os
import shutil
import signal
import stat
import subprocess
import sys
import time

import pytest

from piezo_force_control.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config')
#: s one in-process case may take (the slowest reads a bag and fails)
CASE_LIMIT = 20.0


class CaseTimeout(BaseException):
    """A case overran :data:`CASE_LIMIT` (a hang)."""


@contextlib.contextmanager
def time_limit(seconds: float):
    def expire(signum, frame):
        raise CaseTimeout()
    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err), \
            time_limit(CASE_LIMIT):
        try:
            code = main(argv)
        except SystemExit as exc:          # argparse's own usage errors
            code = exc.code
    return code, err.getvalue()


def tree_state(folder: str) -> dict[str, str]:
    """{relative path: sha256} of every file (and '/' for every directory) under folder."""
    out = {}
    for base, dirs, files in os.walk(folder):
        for d in dirs:
            out[os.path.relpath(os.path.join(base, d), folder)] = '/'
        for f in files:
            path = os.path.join(base, f)
            if os.path.islink(path):
                out[os.path.relpath(path, folder)] = '->' + os.readlink(path)
                continue
            if not stat.S_ISREG(os.stat(path).st_mode):      # a FIFO: never opened
                out[os.path.relpath(path, folder)] = f'mode {os.stat(path).st_mode:o}'
                continue
            with open(path, 'rb') as stream:
                out[os.path.relpath(path, folder)] = hashlib.sha256(stream.read()).hexdigest()
    return out


# ---------------------------------------------------------------- fixtures

def _write(path: str, data: bytes | str) -> str:
    mode = 'wb' if isinstance(data, bytes) else 'w'
    with open(path, mode) as stream:
        stream.write(data)
    return path


def _rosbags_empty_bag(path: str) -> str:
    """A valid bag with the contract's topics and no message, from rosbags' writer (what
    ``ros2 bag record`` leaves when nothing was published)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msgtype in (('/cantilever/voltage', 'std_msgs/msg/Float64'),
                               ('/cantilever/force', 'geometry_msgs/msg/WrenchStamped'),
                               ('/cantilever/deflection', 'std_msgs/msg/Float64')):
            writer.add_connection(topic, msgtype, typestore=store)
    return path


@pytest.fixture(scope='module')
def fx(tmp_path_factory):
    """The fixture folder: every input of the table (read-only for the cases)."""
    d = str(tmp_path_factory.mktemp('fuzz_inputs'))
    f = {'dir': d}
    f['model'] = shutil.copy(os.path.join(CONFIG, 'cantilever.yaml'), os.path.join(d, 'model.yaml'))
    f['controller'] = shutil.copy(os.path.join(CONFIG, 'controller.yaml'),
                                  os.path.join(d, 'controller.yaml'))
    f['voltage'] = _write(os.path.join(d, 'voltage.csv'),
                          't,voltage\n' + ''.join(f'{k * 1e-3:g},{10.0 * (k > 5)}\n'
                                                  for k in range(30)))
    f['reference'] = _write(os.path.join(d, 'reference.csv'), 't,force\n0,0\n0.01,0.001\n')
    f['table'] = _write(os.path.join(d, 'table.csv'), 't,voltage,deflection\n' + ''.join(
        f'{k * 1e-3:g},{k % 7},{1e-7 * (k % 7)}\n' for k in range(50)))
    f['bag'] = os.path.join(d, 'bag')
    code, err = run_cli(['simulate', '--model', f['model'], '--voltage', f['voltage'],
                         '--out', f['bag']])
    assert code == 0, err
    f['mcap'] = os.path.join(f['bag'], sorted(n for n in os.listdir(f['bag'])
                                              if n.endswith('.mcap'))[0])
    f['metadata'] = os.path.join(f['bag'], 'metadata.yaml')
    # damaged copies
    f['truncated'] = os.path.join(d, 'truncated')
    shutil.copytree(f['bag'], f['truncated'])
    mcap = os.path.join(f['truncated'], os.path.basename(f['mcap']))
    size = os.path.getsize(mcap)
    with open(mcap, 'r+b') as stream:
        stream.truncate(size // 3)
    # a bag whose chunks are mostly intact: the tail (summary, last chunk) cut off
    f['long_voltage'] = _write(os.path.join(d, 'long_voltage.csv'),
                               't,voltage\n' + ''.join(f'{k * 1e-3:g},{10.0 * (k > 50)}\n'
                                                       for k in range(301)))
    f['tail_cut'] = os.path.join(d, 'tail_cut')
    code, err = run_cli(['simulate', '--model', f['model'], '--voltage', f['long_voltage'],
                         '--out', f['tail_cut']])
    assert code == 0, err
    mcap = os.path.join(f['tail_cut'], sorted(n for n in os.listdir(f['tail_cut'])
                                              if n.endswith('.mcap'))[0])
    with open(mcap, 'r+b') as stream:
        stream.truncate(os.path.getsize(mcap) * 3 // 4)
    f['rosbags_empty'] = _rosbags_empty_bag(os.path.join(d, 'rosbags_empty'))
    f['empty_bag'] = os.path.join(d, 'empty_bag')
    os.makedirs(f['empty_bag'])
    f['badmeta'] = os.path.join(d, 'badmeta')
    shutil.copytree(f['bag'], f['badmeta'])
    _write(os.path.join(f['badmeta'], 'metadata.yaml'), b'\xff\xfe\x00bad metadata\x81\n')
    f['not_mcap'] = _write(os.path.join(d, 'not_mcap.mcap'), b'this is not an mcap file\n' * 20)
    # bad params files
    f['nonutf8'] = _write(os.path.join(d, 'nonutf8.yaml'), b'cantilever:\n  ros__parameters:\n'
                                                        b'    seed: 1 # \xe9\xff\n')
    f['bom_bad'] = _write(os.path.join(d, 'bom_bad.yaml'),
                          '\ufeffcantilever:\n  ros__parameters:\n    seed: -1\n')
    f['empty'] = _write(os.path.join(d, 'empty.yaml'), '')
    f['binary'] = _write(os.path.join(d, 'binary.bin'), bytes(range(256)) * 4)
    f['list_yaml'] = _write(os.path.join(d, 'list.yaml'), '- 1\n- 2\n')
    f['bad_yaml'] = _write(os.path.join(d, 'bad.yaml'), 'a: [1, 2\n')
    f['no_section'] = _write(os.path.join(d, 'no_section.yaml'),
                             'other:\n  ros__parameters:\n    x: 1\n')
    f['no_ros'] = _write(os.path.join(d, 'no_ros.yaml'), 'cantilever:\n  seed: 1\n')
    for name, body in (('neg_seed', 'seed: -1'), ('huge_seed', 'seed: 9223372036854775808'),
                       ('str_seed', 'seed: abc'), ('float_seed', 'seed: 1.5'),
                       ('rate_1e12', 'sample_rate: 1.0e+12'), ('rate_neg', 'sample_rate: -1'),
                       ('unknown', 'bogus_parameter: 1'),
                       ('stiff_neg', 'object: {stiffness: -3}'),
                       ('preset_bad', 'object: {preset: bogus}')):
        f[name] = _write(os.path.join(d, f'{name}.yaml'),
                         f'cantilever:\n  ros__parameters:\n    {body}\n')
    for name, body in (('c_loop10', 'loop_rate: 10.0'), ('c_order50', 'reduction: {order: 50}'),
                       ('c_vmax', 'voltage_max: -200.0'), ('c_unknown', 'bogus: 1'),
                       ('c_design', 'design: magic'), ('c_tl', 'synthesis: {time_limit: 0}')):
        f[name] = _write(os.path.join(d, f'{name}.yaml'),
                         f'controller:\n  ros__parameters:\n    {body}\n')
    # bad CSVs
    for name, body in (('csv_nan', 't,voltage\n0,1\n0.001,nan\n0.002,3\n'),
                       ('csv_text', 't,voltage\n0,1\n0.001,abc\n'),
                       ('csv_decreasing', 't,voltage\n0,1\n0.002,2\n0.001,3\n'),
                       ('csv_span', 't,voltage\n0,1\n1e9,2\n'),
                       ('csv_one_row', 't,voltage\n0,1\n'),
                       ('csv_no_column', 'time,volts\n0,1\n1,2\n'),
                       ('csv_missing_cell', 't,voltage\n0,1\n0.001\n'),
                       ('csv_inf', 't,voltage\n0,1\ninf,2\n'),
                       ('csv_header_only', 't,voltage\n'),
                       ('csv_bom_bad', '\ufefft,voltage\n0,1\n0.001,x\n'),
                       ('csv_negative_time', 't,voltage\n-0.002,0\n-0.001,1\n0,2\n'),
                       ('ref_negative_time', 't,force\n# a comment\n-0.01,0\n0,0.001\n')):
        f[name] = _write(os.path.join(d, f'{name}.csv'), body)
    f['csv_nonutf8'] = _write(os.path.join(d, 'csv_nonutf8.csv'), b't,voltage\n0,\xff\xfe\n')
    for name, body in (('table_nan_time', 't,voltage,deflection\n0,1,0\nnan,2,0\n0.002,3,0\n'),
                       ('table_decreasing', 't,voltage,deflection\n0,1,0\n0.002,2,0\n0.001,3,0\n'),
                       ('table_text', 't,voltage,deflection\n0,1,0\n0.001,x,0\n')):
        f[name] = _write(os.path.join(d, f'{name}.csv'), body)
    f['table_nonutf8'] = _write(os.path.join(d, 'table_nonutf8.csv'), b'\xff\xfe\x00\x01' * 50)
    f['hardlink'] = os.path.join(d, 'hardlink.yaml')
    os.link(f['model'], f['hardlink'])
    f['symlink'] = os.path.join(d, 'symlink.yaml')
    os.symlink(f['model'], f['symlink'])
    f['missing'] = os.path.join(d, 'no_such_file.yaml')
    # inputs that are no regular file (a read of a FIFO waits for a writer forever)
    f['fifo'] = os.path.join(d, 'fifo.yaml')
    os.mkfifo(f['fifo'])
    f['fifo_csv'] = os.path.join(d, 'fifo.csv')
    os.mkfifo(f['fifo_csv'])
    f['fifo_npy'] = os.path.join(d, 'fifo.npy')
    os.mkfifo(f['fifo_npy'])
    f['fifo_bag'] = os.path.join(d, 'fifo_bag')
    shutil.copytree(f['bag'], f['fifo_bag'])
    mcap = os.path.join(f['fifo_bag'], os.path.basename(f['mcap']))
    os.unlink(mcap)
    os.mkfifo(mcap)
    f['fifo_meta'] = os.path.join(d, 'fifo_meta')
    shutil.copytree(f['bag'], f['fifo_meta'])
    os.unlink(os.path.join(f['fifo_meta'], 'metadata.yaml'))
    os.mkfifo(os.path.join(f['fifo_meta'], 'metadata.yaml'))
    # a key given twice: in a params file, in a bag's metadata.yaml
    f['dup_yaml'] = _write(os.path.join(d, 'dup.yaml'),
                           'cantilever:\n  ros__parameters:\n    seed: 1\n    seed: 2\n')
    f['dup_meta'] = os.path.join(d, 'dup_meta')
    shutil.copytree(f['bag'], f['dup_meta'])
    meta = os.path.join(f['dup_meta'], 'metadata.yaml')
    text = open(meta, encoding='utf-8').read()
    _write(meta, text.replace('  version: 9\n', '  version: 9\n  version: 9\n', 1))
    # a demo folder holding someone else's file at one of the demo's names
    f['demo_foreign'] = os.path.join(d, 'demo_foreign')
    os.makedirs(os.path.join(f['demo_foreign'], 'plots'))
    _write(os.path.join(f['demo_foreign'], '.piezo-force-demo'),
           '{"written_by": "piezo-force demo", "names": ["summary.json"]}\n')
    _write(os.path.join(f['demo_foreign'], 'plots', 'slow_sine.png'), 'my own figure\n')
    return f


# ---------------------------------------------------------------- the table

#: (subcommand, the command line without its outputs, {output flag: kind}); kind 'file'
#: or 'dir'; the inputs each reads
SUBCOMMANDS = {
    'simulate': (lambda f, w: ['simulate', '--model', f['model'], '--voltage', f['voltage']],
                 {'--out': 'dir', '--json': 'file'}, ('model', 'voltage')),
    'synthesize': (lambda f, w: ['synthesize', '--params', f['controller'], '--no-robustness'],
                   {'--json': 'file'}, ('controller',)),
    'identify': (lambda f, w: ['identify', f['bag']], {'--out': 'file', '--json': 'file'},
                 ('bag', 'mcap')),
    'import': (lambda f, w: ['import', f['table'], '--time', 't', '--voltage', 'voltage',
                             '--deflection', 'deflection'],
               {'--out': 'dir', '--json': 'file'}, ('table',)),
    'diagnose': (lambda f, w: ['diagnose', f['bag'], '--model', f['model'], '--quiet'],
                 {'--out': 'file', '--json': 'file', '--report': 'dir'}, ('bag', 'model')),
    'repair': (lambda f, w: ['repair', f['bag'], '--dry-run'], {'--json': 'file'},
               ('bag', 'mcap')),
    'demo': (lambda f, w: ['demo', '--model', f['model'], '--parts', 'open-loop'],
             {'--out': 'dir', '--json': 'file'}, ('model',)),
    'bringup': (lambda f, w: ['bringup', '--duration', '0.01', '--domain-id', '231'],
                {'--bag': 'dir', '--json': 'file', '--log-dir': 'dir'}, ()),
    'bench': (lambda f, w: ['bench', '--only', 'nothing_runs'], {'--out': 'file', '--json': 'file'},
              ()),
}

#: a valid default for each output a subcommand must have
REQUIRED = {'simulate': ('--out',), 'identify': ('--out',), 'import': ('--out',)}


def _default_output(kind: str, work: str, flag: str) -> str:
    return os.path.join(work, flag.strip('-') + ('' if kind == 'dir' else '.out'))


def _output_cases():
    """Every output flag pointed at every way of destroying an input or failing late."""
    cases = []
    for name, (base, outputs, inputs) in SUBCOMMANDS.items():
        for flag, kind in outputs.items():
            targets = [(f'{i} itself', (lambda i: lambda f, w: f[i])(i), flag) for i in inputs]
            if name in ('simulate', 'diagnose', 'demo'):
                targets += [('hard link of the model', lambda f, w: f['hardlink'], flag),
                            ('symlink to the model', lambda f, w: f['symlink'], flag)]
            if 'bag' in inputs:
                targets += [('file in the input bag',
                             lambda f, w: os.path.join(f['bag'], 'new.json'), flag),
                            ('metadata.yaml of the input bag', lambda f, w: f['metadata'], flag)]
            if kind == 'dir' and inputs:
                targets.append(('folder holding the inputs', lambda f, w: f['dir'], flag))
            targets += [
                ('under /proc', lambda f, w: '/proc/self/fuzz_out', '/proc'),
                ('under /proc, missing folder', lambda f, w: '/proc/nope/deeper/out', '/proc'),
                ('under /sys', lambda f, w: '/sys/fuzz_out', '/sys'),
                ('/dev/null', lambda f, w: '/dev/null', '/dev'),
                ('below a regular file', lambda f, w: os.path.join(f['voltage'], 'x', 'out'),
                 'not a directory'),
            ]
            if kind == 'file':
                targets.append(('an existing directory', lambda f, w: f['empty_bag'],
                                'is a directory'))
            else:
                targets.append(('an existing regular file', lambda f, w: f['reference'],
                                flag))
            for label, target, culprit in targets:
                def argv(f, w, base=base, flag=flag, target=target, name=name,
                         outputs=outputs):
                    line = base(f, w) + [flag, target(f, w)]
                    for other in REQUIRED.get(name, ()):
                        if other != flag:
                            line += [other, _default_output(outputs[other], w, other)]
                    return line
                cases.append((f'{name} {flag} -> {label}', argv, culprit))
    # two outputs on one path
    cases.append(('identify --out == --json', lambda f, w: [
        'identify', f['bag'], '--out', os.path.join(w, 'p.yaml'), '--json',
        os.path.join(w, 'p.yaml')], '--json'))
    cases.append(('diagnose --out == --json', lambda f, w: [
        'diagnose', f['bag'], '--model', f['model'], '--out', os.path.join(w, 'a.yaml'),
        '--json', os.path.join(w, 'a.yaml')], '--json'))
    return cases


def _params_file_cases():
    """Every params-file flag given a bad file."""
    bad = [('missing', 'missing', 'no_such_file.yaml'), ('directory', 'empty_bag', 'empty_bag'),
           ('not UTF-8', 'nonutf8', 'nonutf8.yaml'), ('BOM, bad seed', 'bom_bad', 'seed'),
           ('empty', 'empty', 'empty.yaml'), ('binary', 'binary', 'binary.bin'),
           ('a YAML list', 'list_yaml', 'list.yaml'), ('not YAML', 'bad_yaml', 'bad.yaml'),
           ('no section', 'no_section', 'no_section.yaml'), ('no ros__parameters', 'no_ros',
                                                             'no_ros.yaml'),
           ('a key given twice', 'dup_yaml', "dup.yaml: line 4: key 'seed' given twice"),
           ('a FIFO', 'fifo', 'fifo.yaml: is a FIFO (named pipe), expected a regular file'),
           ('a character device', 'dev_zero', '/dev/zero: is a character device')]
    users = {
        'simulate --model': lambda f, w, p: ['simulate', '--model', p, '--voltage', f['voltage'],
                                             '--out', os.path.join(w, 'b')],
        'diagnose --model': lambda f, w, p: ['diagnose', f['bag'], '--model', p, '--quiet'],
        'demo --model': lambda f, w, p: ['demo', '--model', p, '--out', os.path.join(w, 'd')],
        'synthesize --params': lambda f, w, p: ['synthesize', '--params', p, '--node',
                                                'cantilever', '--no-robustness'],
        'simulate --controller': lambda f, w, p: ['simulate', '--model', f['model'],
                                                  '--reference', f['reference'], '--controller',
                                                  p, '--out', os.path.join(w, 'b')],
    }
    cases = []
    for user, line in users.items():
        for label, key, culprit in bad:
            if key == 'bom_bad' and user in ('simulate --controller',):
                continue
            cases.append((f'{user}: {label}', (lambda line, key: lambda f, w: line(
                f, w, '/dev/zero' if key == 'dev_zero' else f[key]))(line, key), culprit))
    return cases


def _value_cases():
    """Bad values: seeds, model fields, --set, flags of each subcommand."""
    sim = lambda extra: (lambda f, w: ['simulate', '--model', f['model'], '--voltage',  # noqa
                                       f['voltage'], '--out', os.path.join(w, 'b')] + extra)
    sim_model = lambda key: (lambda f, w: ['simulate', '--model', f[key], '--voltage',  # noqa
                                           f['voltage'], '--out', os.path.join(w, 'b')])
    sim_csv = lambda key: (lambda f, w: ['simulate', '--model', f['model'], '--voltage',  # noqa
                                         f[key], '--out', os.path.join(w, 'b')])
    syn = lambda *items: (lambda f, w: ['synthesize', '--no-robustness'] + [  # noqa
        x for item in items for x in ('--set', item)])
    ident = lambda extra, bag='bag': (lambda f, w: ['identify', f[bag], '--out',  # noqa
                                                    os.path.join(w, 'p.yaml')] + extra)
    diag = lambda extra, bag='bag': (lambda f, w: ['diagnose', f[bag], '--model',  # noqa
                                                   f['model'], '--quiet'] + extra)
    imp = lambda key, extra=(): (lambda f, w: ['import', f[key], '--out',  # noqa
                                               os.path.join(w, 'ib'), '--voltage', 'voltage',
                                               '--deflection', 'deflection'] + (
        list(extra) if extra else ['--time', 't']))
    bring = lambda extra: (lambda f, w: ['bringup', '--no-record', '--domain-id', '231']  # noqa
                           + extra)
    cases = [
        ('simulate --seed -1', sim(['--seed', '-1']), '--seed'),
        ('simulate --seed 2**63', sim(['--seed', str(2**63)]), '--seed'),
        ('simulate --seed 2**100', sim(['--seed', str(2**100)]), '--seed'),
        ('simulate --seed abc', sim(['--seed', 'abc']), '--seed'),
        ('simulate --seed 1.5', sim(['--seed', '1.5']), '--seed'),
        ('simulate --object bogus', sim(['--object', 'bogus']), '--object'),
        ('simulate --voltage and --controller', lambda f, w: [
            'simulate', '--model', f['model'], '--voltage', f['voltage'], '--controller',
            f['controller'], '--out', os.path.join(w, 'b')], '--controller'),
        ('simulate --reference without --controller', lambda f, w: [
            'simulate', '--model', f['model'], '--reference', f['reference'], '--out',
            os.path.join(w, 'b')], '--reference'),
        ('simulate without a source', lambda f, w: ['simulate', '--model', f['model'],
                                                    '--out', os.path.join(w, 'b')], '--voltage'),
        ('simulate --out exists', lambda f, w: ['simulate', '--model', f['model'], '--voltage',
                                                f['voltage'], '--out', f['empty_bag']],
         'empty_bag'),
        ('simulate controller loop_rate 10', lambda f, w: [
            'simulate', '--model', f['model'], '--reference', f['reference'], '--controller',
            f['c_loop10'], '--out', os.path.join(w, 'b')], 'loop_rate'),
        ('simulate controller reduction.order 50', lambda f, w: [
            'simulate', '--model', f['model'], '--reference', f['reference'], '--controller',
            f['c_order50'], '--out', os.path.join(w, 'b')], 'reduction.order'),
        ('simulate controller voltage_max', lambda f, w: [
            'simulate', '--model', f['model'], '--reference', f['reference'], '--controller',
            f['c_vmax'], '--out', os.path.join(w, 'b')], 'voltage_max'),
    ]
    for key, culprit in (('neg_seed', 'seed'), ('huge_seed', 'seed'), ('str_seed', 'seed'),
                         ('float_seed', 'seed'), ('rate_1e12', 'sample_rate'),
                         ('rate_neg', 'sample_rate'), ('unknown', 'bogus_parameter'),
                         ('stiff_neg', 'object.stiffness'), ('preset_bad', 'preset'),
                         ('bom_bad', 'seed')):
        cases.append((f'simulate model {key}', sim_model(key), culprit))
    for key, culprit in (('csv_nan', 'csv_nan.csv'), ('csv_text', 'csv_text.csv'),
                         ('csv_decreasing', 'csv_decreasing.csv'), ('csv_span', 'csv_span.csv'),
                         ('csv_one_row', 'csv_one_row.csv'), ('csv_no_column', 'csv_no_column'),
                         ('csv_missing_cell', 'csv_missing_cell'), ('csv_inf', 'csv_inf.csv'),
                         ('csv_header_only', 'csv_header_only'), ('csv_bom_bad', 'csv_bom_bad'),
                         ('csv_nonutf8', 'csv_nonutf8'), ('binary', 'binary.bin'),
                         ('missing', 'no_such_file'), ('empty_bag', 'empty_bag'),
                         ('csv_negative_time', 'csv_negative_time.csv: line 2: t: time must '
                                               'be >= 0 s')):
        cases.append((f'simulate --voltage {key}', sim_csv(key), culprit))
    cases.append(('simulate --reference ref_negative_time', lambda f, w: [
        'simulate', '--model', f['model'], '--reference', f['ref_negative_time'],
        '--controller', f['controller'], '--out', os.path.join(w, 'b')],
        'ref_negative_time.csv: line 3: t: time must be >= 0 s'))
    for item, culprit in (('loop_rate=10', 'loop_rate'), ('loop_rate=1', 'loop_rate'),
                          ('loop_rate=20', 'loop_rate'), ('loop_rate=1e12', 'loop_rate'),
                          ('loop_rate=-1', 'loop_rate'), ('loop_rate=abc', 'loop_rate'),
                          ('loop_rate=.nan', 'loop_rate'), ('loop_rate=.inf', 'loop_rate'),
                          ('reduction.order=50', 'reduction.order'),
                          ('reduction.order=0', 'reduction.order'),
                          ('reduction.order=2.5', 'reduction.order'),
                          ('bogus=1', 'bogus'), ('noequals', 'noequals'), ('=3', '=3'),
                          ('design=magic', 'design'), ('synthesis.time_limit=0', 'time_limit'),
                          ('voltage_max=-200', 'voltage_max'), ('model.a=-1', 'model.a'),
                          ('model.alpha_e=1', 'model.alpha_e'), ('weights.effort=[1', 'weights'),
                          ('safe_voltage=500', 'safe_voltage'), ('max_force=-1', 'max_force'),
                          ('discretization.method=euler', 'discretization.method'),
                          ('reduction.method=cut', 'reduction.method'),
                          ('synthesis.gamma_backoff=-1', 'gamma_backoff'),
                          ('model.sp=0', 'model.sp'), ('antiwindup.enabled=3', 'antiwindup')):
        cases.append((f'synthesize --set {item}', syn(item), culprit))
    cases += [
        ('synthesize --design bogus', lambda f, w: ['synthesize', '--design', 'bogus'],
         '--design'),
        ('synthesize --params c_loop10', lambda f, w: ['synthesize', '--params', f['c_loop10']],
         'loop_rate'),
        ('synthesize --params c_order50', lambda f, w: ['synthesize', '--params',
                                                        f['c_order50']], 'reduction.order'),
        ('synthesize --params c_unknown', lambda f, w: ['synthesize', '--params',
                                                        f['c_unknown']], 'bogus'),
        ('synthesize --params c_design', lambda f, w: ['synthesize', '--params',
                                                       f['c_design']], 'design'),
        ('synthesize --params c_tl', lambda f, w: ['synthesize', '--params', f['c_tl']],
         'time_limit'),
    ]
    for label, line, culprit in (
            ('missing bag', ident([], 'missing'), 'no_such_file'),
            ('truncated bag', ident([], 'truncated'), 'truncated'),
            ('empty bag folder', ident([], 'empty_bag'), 'empty_bag'),
            ('non-UTF-8 metadata.yaml', ident([], 'badmeta'), 'metadata.yaml'),
            ('not an mcap', ident([], 'not_mcap'), 'not_mcap'),
            ('a params file as bag', ident([], 'model'), 'model.yaml'),
            ('--weight-force -1', ident(['--weight-force', '-1']), '--weight-force'),
            ('--weight-force 0', ident(['--weight-force', '0']), '--weight-force'),
            ('--weight-force nan', ident(['--weight-force', 'nan']), '--weight-force'),
            ('--sine bad', ident(['--sine', 'bad']), '--sine'),
            ('--step 2:1', ident(['--step', '2:1']), '--step'),
            ('--weight 1', ident(['--weight', '1']), '--weight'),
            ('--max-relative-uncertainty 0', ident(['--max-relative-uncertainty', '0']),
             '--max-relative-uncertainty'),
            ('--max-relative-uncertainty x', ident(['--max-relative-uncertainty', 'x']),
             '--max-relative-uncertainty'),
            ('--voltage-topic missing', ident(['--voltage-topic', '/nothing/here']),
             '/nothing/here'),
            ('--namespace missing', ident(['--namespace', '/nobody']), '--namespace /nobody'),
            ('--namespace not a name', ident(['--namespace', 'bad ns!']), '--namespace'),
            ('tail cut off', ident([], 'tail_cut'), '(9003 msgs in 3 chunks, of the 12004'),
            ('empty rosbags bag', ident([], 'rosbags_empty'),
             'rosbags_empty: no messages on /cantilever/voltage'),
            ('--step nan:1', ident(['--step', 'nan:1']), 'argument --step'),
            ('--step 0:inf', ident(['--step', '0:inf']), 'argument --step'),
            ('--sine -inf:0', ident(['--sine=-inf:0']), 'argument --sine'),
            ('--weight :nan', ident(['--weight', ':nan']), 'argument --weight'),
            ('--weight-force inf', ident(['--weight-force', 'inf']), 'argument --weight-force'),
            ('--weight-force -inf', ident(['--weight-force=-inf']), 'argument --weight-force'),
            ('--max-relative-uncertainty nan', ident(['--max-relative-uncertainty', 'nan']),
             'argument --max-relative-uncertainty: must be a finite number'),
            ('--max-relative-uncertainty inf', ident(['--max-relative-uncertainty', 'inf']),
             'argument --max-relative-uncertainty: must be a finite number'),
            ('a FIFO as bag', ident([], 'fifo'), 'BAG: '),
            ('a FIFO .mcap in the bag', ident([], 'fifo_bag'), 'is a FIFO'),
            ('a FIFO metadata.yaml', ident([], 'fifo_meta'), 'metadata.yaml: is a FIFO'),
            ('a key given twice in metadata.yaml', ident([], 'dup_meta'),
             "key 'version' given twice"),
            ('/dev/zero as bag', lambda f, w: ['identify', '/dev/zero', '--out',
                                               os.path.join(w, 'p.yaml')],
             '/dev/zero: is a character device')):
        cases.append((f'identify {label}', line, culprit))
    for label, line, culprit in (
            ('missing bag', diag([], 'missing'), 'no_such_file'),
            ('truncated bag', diag([], 'truncated'), 'truncated'),
            ('empty bag folder', diag([], 'empty_bag'), 'empty_bag'),
            ('non-UTF-8 metadata.yaml', diag([], 'badmeta'), 'metadata.yaml'),
            ('not an mcap', diag([], 'not_mcap'), 'not_mcap'),
            ('--effects bogus', diag(['--effects', 'bogus']), '--effects'),
            ('--max-effects -1', diag(['--max-effects', '-1']), '--max-effects'),
            ('--min-gain 2', diag(['--min-gain', '2']), '--min-gain'),
            ('--min-gain 0', diag(['--min-gain', '0']), '--min-gain'),
            ('--blocks 1', diag(['--blocks', '1']), '--blocks'),
            ('--workers 0', diag(['--workers', '0']), '--workers'),
            ('--report exists', diag(['--report', 'REPORT_NOT_EMPTY']), 'fuzz_inputs'),
            ('--namespace missing', diag(['--namespace', '/nobody']), '--namespace /nobody'),
            ('--namespace not a name', diag(['--namespace', 'bad ns!']), '--namespace'),
            ('--namespace with a digit', diag(['--namespace', '/1st']), '--namespace'),
            ('tail cut off', diag([], 'tail_cut'), '(9003 msgs in 3 chunks, of the 12004'),
            ('empty rosbags bag', diag([], 'rosbags_empty'),
             'rosbags_empty: no messages on /cantilever/voltage')):
        cases.append((f'diagnose {label}', line, culprit))
    for label, line, culprit in (
            ('missing table', imp('missing'), 'no_such_file'),
            ('binary table', imp('table_nonutf8'), 'table_nonutf8'),
            ('NaN time', imp('table_nan_time'), 'table_nan_time'),
            ('decreasing time', imp('table_decreasing'), 'table_decreasing'),
            ('text cell', imp('table_text'), 'table_text'),
            ('--rate 0', imp('table', ['--rate', '0']), '--rate'),
            ('--rate -5', imp('table', ['--rate', '-5']), '--rate'),
            ('--rate nan', imp('table', ['--rate', 'nan']), '--rate'),
            ('--time and --rate', imp('table', ['--time', 't', '--rate', '5']), '--rate'),
            ('--time-unit furlong', imp('table', ['--time', 't', '--time-unit', 'furlong']),
             'furlong'),
            ('--voltage-unit kV?', imp('table', ['--time', 't', '--voltage-unit', 'parsec']),
             'parsec'),
            ('--scale bogus', imp('table', ['--time', 't', '--scale', 'bogus=2']), '--scale'),
            ('--scale voltage=0', imp('table', ['--time', 't', '--scale', 'voltage=0']),
             '--scale'),
            ('--scale voltage=x', imp('table', ['--time', 't', '--scale', 'voltage=x']),
             '--scale'),
            ('--time missing column', imp('table', ['--time', 'nope']), 'nope'),
            ('--extra no =', imp('table', ['--time', 't', '--extra', 'x']), '--extra'),
            ('npy without --rate', lambda f, w: ['import', f['binary'].replace('.bin', '.npy'),
                                                 '--out', os.path.join(w, 'ib'), '--time', 't'],
             '--rate'),
            ('--out exists', lambda f, w: ['import', f['table'], '--out', f['empty_bag'],
                                           '--time', 't', '--voltage', 'voltage',
                                           '--deflection', 'deflection'], 'empty_bag'),
            ('--rate inf', imp('table', ['--rate', 'inf']), 'argument --rate'),
            ('--rate -inf', imp('table', ['--rate=-inf']), 'argument --rate'),
            ('--voltage-unit mv', imp('table', ['--time', 't', '--voltage-unit', 'mv']),
             'did you mean MV or mV?'),
            ('--voltage-unit v', imp('table', ['--time', 't', '--voltage-unit', 'v']),
             '--voltage-unit'),
            ('--time-unit MS', imp('table', ['--time', 't', '--time-unit', 'MS']),
             '--time-unit'),
            ('--deflection-unit UM', imp('table', ['--time', 't', '--deflection-unit', 'UM']),
             '--deflection-unit'),
            ('--extra onto --voltage', imp('table', ['--time', 't', '--extra',
                                                     'cantilever/voltage=deflection']),
             '--voltage voltage and --extra cantilever/voltage=deflection: two sources for '
             'the topic /cantilever/voltage'),
            ('--extra twice on one topic', imp('table', ['--time', 't', '--extra', 'a=t',
                                                         '--extra', '/a=voltage']),
             'two sources for the topic /a'),
            ('--extra with a .npy', lambda f, w: [
                'import', f['fifo_npy'].replace('fifo', 'no_such'), '--out',
                os.path.join(w, 'ib'), '--rate', '10', '--extra', 'a=1'], '--extra'),
            ('a FIFO table', imp('fifo_csv'), 'fifo.csv: is a FIFO'),
            ('a FIFO .npy', lambda f, w: ['import', f['fifo_npy'], '--out',
                                          os.path.join(w, 'ib'), '--rate', '10'],
             'fifo.npy: is a FIFO'),
            ('a FIFO --deflection-npy', lambda f, w: [
                'import', f['fifo_npy'].replace('fifo', 'no_such'), '--deflection-npy',
                f['fifo_npy'], '--out', os.path.join(w, 'ib'), '--rate', '10'],
             '--deflection-npy: '),
            ('a folder as table', imp('empty_bag'), 'is a directory, expected a text table')):
        cases.append((f'import {label}', line, culprit))
    for label, line, culprit in (
            ('missing bag', lambda f, w: ['repair', f['missing']], 'no_such_file'),
            ('not an mcap', lambda f, w: ['repair', f['not_mcap']], 'not_mcap'),
            ('empty bag folder', lambda f, w: ['repair', f['empty_bag']], 'empty_bag'),
            ('empty file', lambda f, w: ['repair', f['empty']], 'empty.yaml'),
            ('a FIFO', lambda f, w: ['repair', f['fifo']], 'is a FIFO'),
            ('a FIFO .mcap in the bag', lambda f, w: ['repair', f['fifo_bag'], '--dry-run'],
             'is a FIFO')):
        cases.append((f'repair {label}', line, culprit))
    for label, line, culprit in (
            ('--voltage a FIFO', sim_csv('fifo_csv'), '--voltage: '),
            ('--reference a FIFO', lambda f, w: [
                'simulate', '--model', f['model'], '--reference', f['fifo_csv'],
                '--controller', f['controller'], '--out', os.path.join(w, 'b')],
             '--reference: '),
            ('--voltage /dev/zero', lambda f, w: [
                'simulate', '--model', f['model'], '--voltage', '/dev/zero', '--out',
                os.path.join(w, 'b')], '/dev/zero: is a character device')):
        cases.append((f'simulate {label}', line, culprit))
    cases.append(('synthesize --set with a key given twice', syn('weights={a: 1, a: 2}'),
                  "line 1: key 'a' given twice"))
    for label, line, culprit in (
            ('--duration -1', bring(['--duration', '-1']), '--duration'),
            ('--duration 0', bring(['--duration', '0']), '--duration'),
            ('--duration nan', bring(['--duration', 'nan']), '--duration'),
            ('--duration inf', bring(['--duration', 'inf']), '--duration'),
            ('--gap -1', bring(['--gap', '-1']), '--gap'),
            ('--gap nan', bring(['--gap', 'nan']), '--gap'),
            ('--object bogus', bring(['--object', 'bogus']), '--object'),
            ('--domain-id 999', bring(['--domain-id', '999']), '--domain-id'),
            ('--domain-id -1', bring(['--domain-id', '-1']), '--domain-id'),
            ('--cantilever-params missing', lambda f, w: [
                'bringup', '--no-record', '--cantilever-params', f['missing']], 'no_such_file'),
            ('--controller-params missing', lambda f, w: [
                'bringup', '--no-record', '--controller-params', f['missing']], 'no_such_file'),
            ('--bag exists', lambda f, w: ['bringup', '--bag', f['empty_bag']], 'empty_bag'),
            ('--bag is the input bag', lambda f, w: ['bringup', '--bag', f['bag']], '--bag'),
            ('--json over a params file', lambda f, w: [
                'bringup', '--no-record', '--cantilever-params', f['model'], '--json',
                f['model']], '--json')):
        cases.append((f'bringup {label}', line, culprit))
    cases += [
        ('demo --out a file', lambda f, w: ['demo', '--out', f['voltage']], '--out'),
        ('demo --out not a demo folder', lambda f, w: ['demo', '--out', f['bag']], '--out'),
        ('demo --out with a foreign file at its names', lambda f, w: [
            'demo', '--out', f['demo_foreign'], '--parts', 'open-loop'],
         'plots/slow_sine.png was not written by piezo-force demo'),
        ('demo --model rate_neg', lambda f, w: ['demo', '--model', f['rate_neg'], '--out',
                                                 os.path.join(w, 'd')], 'sample_rate'),
        ('demo --parts bogus', lambda f, w: ['demo', '--parts', 'bogus'], '--parts'),
        ('bench --only bogus', lambda f, w: ['bench', '--only', 'bogus', '--out',
                                             os.path.join(w, 'r.json')], '--only'),
        ('no subcommand', lambda f, w: [], 'COMMAND'),
        ('unknown subcommand', lambda f, w: ['explode'], 'explode'),
    ]
    return cases


CASES = _output_cases() + _params_file_cases() + _value_cases()


def test_the_table_is_large_enough():
    assert len(CASES) >= 200, len(CASES)
    assert len({label for label, _, _ in CASES}) == len(CASES)


@pytest.fixture(scope='module')
def tally():
    counts = {'cases': 0, 'destroyed': 0, 'tracebacks': 0, 'hangs': 0, 'partial': 0,
              'accepted': 0, 'silent': 0}
    yield counts
    print(f'\n{counts["cases"]} bad inputs: {counts["destroyed"]} destroyed, '
          f'{counts["tracebacks"]} tracebacks, {counts["hangs"]} hangs, '
          f'{counts["partial"]} partial outputs; {counts["accepted"]} inputs taken with a '
          f'change: {counts["silent"]} silent')


@pytest.mark.parametrize('label,argv,culprit', CASES, ids=[c[0] for c in CASES])
def test_bad_input(label, argv, culprit, fx, tmp_path, monkeypatch, tally):
    work = str(tmp_path / 'work')
    os.makedirs(work)
    monkeypatch.chdir(work)                 # relative defaults (bench/results.json) land here
    report = os.path.join(fx['dir'], 'REPORT_NOT_EMPTY')
    os.makedirs(report, exist_ok=True)
    _write(os.path.join(report, 'keep.txt'), 'a user file\n')
    line = [a.replace('REPORT_NOT_EMPTY', report) for a in argv(fx, work)]
    before = tree_state(fx['dir'])
    tally['cases'] += 1
    start = time.monotonic()
    try:
        code, err = run_cli(line)
    except CaseTimeout:
        tally['hangs'] += 1
        pytest.fail(f'no answer within {CASE_LIMIT:g} s: {line}')
    seconds = time.monotonic() - start
    after = tree_state(fx['dir'])
    left = sorted(os.listdir(work))
    if after != before:
        tally['destroyed'] += 1
    if left:
        tally['partial'] += 1
    if 'Traceback' in err:
        tally['tracebacks'] += 1
    assert 'Traceback' not in err, err
    assert after == before, sorted(set(after.items()) ^ set(before.items()))
    assert not left, left
    assert code == 2, (code, err)
    errors = [ln for ln in err.splitlines() if ': error: ' in ln]
    assert len(errors) == 1, err
    assert culprit in errors[0], errors[0]
    assert 'np.float64' not in errors[0] and 'np.int64' not in errors[0], errors[0]
    assert seconds < CASE_LIMIT


# ---------------------------------------------------------------- beyond the table

def test_loop_rate_10_is_refused_within_the_time_limit():
    """Run in a subprocess: a hang in SLICOT could not be interrupted in-process. The
    refusal comes before any design (the subprocess's timeout bounds a hang; its speed is
    no assertion on a shared machine)."""
    proc = subprocess.run([sys.executable, '-m', 'piezo_force_control.cli', 'synthesize',
                           '--set', 'loop_rate=10'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        'piezo-force synthesize: error: defaults: loop_rate: must be >= 73 Hz (0.1 x the '
        'plant resonance of model.a: below it the design cannot be discretized), got 10.0']


def test_a_design_that_overruns_is_stopped_at_the_time_limit():
    """The whole design (not only SB10AD) runs under synthesis.time_limit."""
    from piezo_force_control.control.designer import design_within_time_limit
    from piezo_force_control.errors import SynthesisError
    start = time.monotonic()
    with pytest.raises(SynthesisError, match=r'no design within synthesis.time_limit'):
        # 1e6 Hz is allowed but its sampled-loop checks take ~2.4 s here: over 0.5 s
        design_within_time_limit({'loop_rate': 1e6, 'synthesis.time_limit': 0.5})
    assert time.monotonic() - start < 0.5 + 120.0     # plus the worker's start-up at most


def test_seeds_of_any_size_one_rule(fx, tmp_path):
    from piezo_force_control.physics import CantileverPlant
    from piezo_force_control.physics.noise import NoiseStream
    assert (NoiseStream(2**32, 0).take(8) != NoiseStream(0, 0).take(8)).all()
    assert (NoiseStream(2**62, 1).take(8) != NoiseStream(0, 1).take(8)).all()
    code, err = run_cli(['simulate', '--model', fx['model'], '--voltage', fx['voltage'],
                         '--out', str(tmp_path / 'b'), '--seed', '-1'])
    assert code == 2
    cli_reason = err.strip().split('--seed: ', 1)[1]
    code, err = run_cli(['simulate', '--model', fx['neg_seed'], '--voltage', fx['voltage'],
                         '--out', str(tmp_path / 'b')])
    assert code == 2
    yaml_reason = err.strip().split('seed: ', 1)[1]
    assert cli_reason == yaml_reason == ('must be an integer within 0..9223372036854775807, '
                                         'got -1')
    plant = CantileverPlant(seed=2**32)
    assert plant.seed == 2**32


def test_a_bom_is_dropped(fx, tmp_path):
    model = _write(str(tmp_path / 'bom.yaml'), '\ufeff' + open(fx['model']).read())
    csv = _write(str(tmp_path / 'bom.csv'), '\ufeff' + open(fx['voltage']).read())
    code, err = run_cli(['simulate', '--model', model, '--voltage', csv, '--out',
                         str(tmp_path / 'b')])
    assert code == 0, err


def test_sigterm_during_a_write_leaves_no_partial_output(fx, tmp_path):
    """simulate of a long CSV killed by SIGTERM: exit 143, neither the bag nor a partial."""
    long_csv = _write(str(tmp_path / 'long.csv'), 't,voltage\n0,0\n300,10\n')
    out = tmp_path / 'bag'
    proc = subprocess.Popen([sys.executable, '-m', 'piezo_force_control.cli', 'simulate',
                             '--model', fx['model'], '--voltage', long_csv, '--out', str(out),
                             '--json', str(tmp_path / 's.json')],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not os.path.exists(f'{out}.partial') and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert 'Traceback' not in err, err
    assert sorted(os.listdir(tmp_path)) == ['long.csv'], os.listdir(tmp_path)


def test_a_bag_with_its_tail_cut_is_used_where_allowed(fx, tmp_path):
    """The chunks before the cut are read: diagnose --allow-damaged runs on them (the lost
    last chunk held the deflection: the force is compared alone); identify, which needs the
    deflection, says it has none readable, naming the damage."""
    code, err = run_cli(['diagnose', fx['tail_cut'], '--model', fx['model'], '--quiet',
                         '--allow-damaged', '--json', str(tmp_path / 'd.json')])
    assert code == 0, err
    import json
    with open(tmp_path / 'd.json') as stream:
        result = json.load(stream)
    assert set(result['fit_before']) == {'force'}, result['fit_before']
    code, err = run_cli(['identify', fx['tail_cut'], '--allow-damaged', '--out',
                         str(tmp_path / 'p.yaml')])
    assert code == 2 and 'Traceback' not in err
    assert 'tail_cut: no readable messages on /cantilever/deflection (bag damaged: ' in err, err
    assert 'readable: cantilever/voltage 3001 msgs' in err, err
    assert sorted(os.listdir(tmp_path)) == ['d.json']


def test_an_empty_bag_from_rosbags_is_valid(fx, tmp_path):
    """rosbags writes a chunk with only the schemas and channels (message times: its
    "none yet" values): an intact bag of zero messages, not a corrupt one."""
    from piezo_force_control.bag import read_bag, repair_bag
    rec = read_bag(fx['rosbags_empty'], strict=True)
    assert rec.problems == [] and rec.counts == {
        '/cantilever/voltage': 0, '/cantilever/force': 0, '/cantilever/deflection': 0}
    assert rec['cantilever/force'].count == 0
    bag = shutil.copytree(fx['rosbags_empty'], tmp_path / 'copy')
    before = tree_state(str(bag))
    assert repair_bag(bag).repaired is False and tree_state(str(bag)) == before


# ---------------------------------------------------------------- taken, and said

def _bag_voltage(bag: str) -> list[float]:
    """cantilever/voltage of a bag, read with rosbags (an independent reader)."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == '/cantilever/voltage']
        return [reader.deserialize(raw, c.msgtype).data
                for c, _, raw in reader.messages(connections=conns)]


def _accepted_cases():
    """Inputs a subcommand takes while changing or dropping something: each must say so
    (a ``warning``/``kept`` line) and the output must hold what was really done.
    (label, files to write {name: text}, argv, words of the line, check of the output)."""
    amp50 = ('cantilever:\n  ros__parameters:\n    amplifier: {voltage_min: -50.0, '
             'voltage_max: 50.0}\n')
    sim = lambda csv, model=None: (lambda f, w: [  # noqa
        'simulate', '--model', model and os.path.join(w, model) or f['model'], '--voltage',
        os.path.join(w, csv), '--out', os.path.join(w, 'b')])
    within = lambda low, high: (lambda w: low <= min(_bag_voltage(  # noqa
        os.path.join(w, 'b'))) and max(_bag_voltage(os.path.join(w, 'b'))) <= high)
    return [
        ('simulate a 1e6 V CSV', {'v.csv': 't,voltage\n0,0\n0.001,1e6\n0.002,1e6\n'},
         sim('v.csv'), "11 of 21 samples outside the amplifier's range -100..100 V",
         within(-100, 100)),
        ('simulate a -1e6 V CSV', {'v.csv': 't,voltage\n0,-1e6\n0.002,0\n'},
         sim('v.csv'), "20 of 21 samples outside the amplifier's range", within(-100, 100)),
        ('simulate 80 V on a 50 V amplifier', {'v.csv': 't,voltage\n0,80\n0.002,-80\n',
                                              'm.yaml': amp50},
         sim('v.csv', 'm.yaml'), "range -50..50 V (given -80..80 V): clipped",
         within(-50, 50)),
        ('import with NaN cells', {'t.csv': 't,voltage,deflection\n0,1,0\n0.001,,0\n'
                                             '0.002,3,nan\n'},
         lambda f, w: ['import', os.path.join(w, 't.csv'), '--out', os.path.join(w, 'b'),
                       '--time', 't', '--voltage', 'voltage', '--deflection', 'deflection'],
         "NaN cells kept: {'voltage': 1, 'deflection': 1}",
         lambda w: [str(v) for v in _bag_voltage(os.path.join(w, 'b'))] == ['1.0', 'nan',
                                                                              '3.0']),
    ]


ACCEPTED = _accepted_cases()


@pytest.mark.parametrize('label,files,argv,words,check', ACCEPTED,
                         ids=[c[0] for c in ACCEPTED])
def test_a_changed_input_is_said(label, files, argv, words, check, fx, tmp_path, tally):
    work = str(tmp_path)
    for name, text in files.items():
        _write(os.path.join(work, name), text)
    tally['accepted'] += 1
    before = tree_state(work)
    code, err = run_cli(argv(fx, work))
    said = [ln for ln in err.splitlines() if words in ln]
    if code == 0 and not said:
        tally['silent'] += 1
    after = tree_state(work)
    if any(after.get(name) != digest for name, digest in before.items()):
        tally['destroyed'] += 1
    assert all(after.get(name) == digest for name, digest in before.items())
    assert code == 0 and 'Traceback' not in err, err
    assert len(said) == 1, err
    assert check(work), label
