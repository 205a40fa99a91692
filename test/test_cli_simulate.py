"""`piezo-force simulate`: bags an independent reader opens, and bad input refused."""
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from piezo_force_control.cli import main
from piezo_force_control.physics import CantileverPlant

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / 'config' / 'cantilever.yaml')


def write_csv(path, header, rows):
    path.write_text(header + '\n' + '\n'.join(','.join(str(v) for v in r) for r in rows) + '\n')
    return str(path)


def read_with_rosbags(bag):
    from rosbags.highlevel import AnyReader
    out = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((t_ns, msg))
    return out


def test_simulate_writes_a_bag_rosbags_reads(tmp_path):
    csv = write_csv(tmp_path / 'v.csv', 't,voltage', [(0.0, 0.0), (0.01, 25.0), (0.03, 25.0)])
    bag = tmp_path / 'bag'
    assert main(['simulate', '--model', MODEL, '--object', 'rigid', '--voltage', csv,
                 '--out', str(bag), '--seed', '3', '--json', str(tmp_path / 's.json')]) == 0
    topics = read_with_rosbags(bag)
    assert set(topics) == {'/clock', '/cantilever/voltage', '/cantilever/force',
                           '/cantilever/deflection'}
    n = 301
    assert all(len(v) == n for v in topics.values())
    forces = topics['/cantilever/force']
    stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for _, m in forces]
    assert stamps == [t for t, _ in forces] == [k * 100_000 for k in range(n)]
    # the same physics in-process, same seed: identical samples
    u = np.where(np.arange(n) * 1e-4 < 0.01 - 1e-12, 0.0, 25.0)
    expected = CantileverPlant.from_file(MODEL, overrides={'object.preset': 'rigid'},
                                         seed=3).simulate(u)
    assert np.array_equal([m.wrench.force.x for _, m in forces], expected.force)
    assert np.array_equal([m.data for _, m in topics['/cantilever/voltage']], u)
    assert np.array_equal([m.data for _, m in topics['/cantilever/deflection']],
                          expected.deflection)
    assert (tmp_path / 's.json').exists()


@pytest.mark.parametrize('header,rows,needle', [
    ('t,volts', [(0, 1), (1, 2)], 'missing column "voltage"'),
    ('t,voltage', [(0, 1), (1, 'nan')], 'line 3: voltage: not finite'),
    ('t,voltage', [(0, 1), (1, 'abc')], 'line 3: voltage: not a number'),
    ('t,voltage', [(0, 1), (0.5, 2), (0.4, 3)], 'line 4: t: time must increase'),
    ('t,voltage', [(0, 1)], 'at least two rows'),
])
def test_bad_csv_exits_2_naming_the_field(tmp_path, capsys, header, rows, needle):
    csv = write_csv(tmp_path / 'bad.csv', header, rows)
    out = tmp_path / 'bag'
    assert main(['simulate', '--model', MODEL, '--voltage', csv, '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and csv in err
    assert len(err.splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob('bag*'))


@pytest.mark.parametrize('edit,needle', [
    (('stiffness: 4000.0', 'stiffness: -3.0', 'preset: flexible', 'preset: custom'),
     'object.stiffness: must be >= 0'),
    (('a: 4.722e-08', 'a: .nan'), 'dynamics.a: must be finite'),
    (('cantilever:', 'force_cantilever:'), 'no section for node "cantilever"'),
    (('  ros__parameters:', '  parameters:'), 'missing "ros__parameters"'),
    (('sample_rate: 10000.0', 'sample_rate: fast'), 'sample_rate: expected float'),
])
def test_bad_params_file_exits_2_naming_the_field(tmp_path, capsys, edit, needle):
    text = Path(MODEL).read_text()
    for old, new in zip(edit[::2], edit[1::2]):
        assert old in text
        text = text.replace(old, new, 1)
    model = tmp_path / 'model.yaml'
    model.write_text(text)
    csv = write_csv(tmp_path / 'v.csv', 't,voltage', [(0, 0), (0.01, 1)])
    out = tmp_path / 'bag'
    assert main(['simulate', '--model', str(model), '--voltage', csv, '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    csv = write_csv(tmp_path / 'v.csv', 't,voltage', [(0, 0), (0.01, 1)])
    out = tmp_path / 'bag'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert main(['simulate', '--model', MODEL, '--voltage', csv, '--out', str(out)]) == 2
    assert 'already exists' in capsys.readouterr().err
    assert (out / 'keep.txt').read_text() == 'mine'


def test_installed_command_answers_help():
    exe = shutil.which('piezo-force', path=str(ROOT / '.venv' / 'bin'))
    assert exe, 'make setup puts piezo-force into .venv/bin'
    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    for args in (['--help'], ['simulate', '--help']):
        proc = subprocess.run([exe, *args], capture_output=True, text=True, timeout=60, env=env)
        assert proc.returncode == 0, proc.stderr
        assert 'simulate' in proc.stdout
    proc = subprocess.run([exe, 'simulate'], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2


def test_repair_subcommand_recovers_a_cut_bag(tmp_path, capsys):
    csv = write_csv(tmp_path / 'v.csv', 't,voltage', [(0.0, 0.0), (2.0, 10.0)])
    bag = tmp_path / 'bag'
    assert main(['simulate', '--model', MODEL, '--voltage', csv, '--out', str(bag)]) == 0
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) * 2 // 3])          # a recorder killed mid-write
    assert main(['repair', str(bag), '--json', str(tmp_path / 'r.json')]) == 0
    assert 'repaired' in capsys.readouterr().out
    topics = read_with_rosbags(bag)
    assert 0 < len(topics['/cantilever/force']) < 20001
    assert main(['repair', str(tmp_path / 'nothing')]) == 2


CONTROLLER = str(ROOT / 'config' / 'controller.yaml')


def test_closed_loop_simulation_is_the_same_loop_as_in_process(tmp_path):
    from piezo_force_control.control import design_controller
    from piezo_force_control.params import load_params_file
    from piezo_force_control.sim.closed_loop import run_closed_loop
    csv = write_csv(tmp_path / 'r.csv', 't,force', [(0.0, 0.0), (0.005, 8e-3), (0.04, 8e-3)])
    bag = tmp_path / 'bag'
    assert main(['simulate', '--model', MODEL, '--object', 'flexible', '--reference', csv,
                 '--controller', CONTROLLER, '--out', str(bag), '--seed', '5']) == 0
    topics = read_with_rosbags(bag)
    assert '/force/reference' in topics
    force = np.array([m.wrench.force.x for _, m in topics['/cantilever/force']])
    n = force.size
    assert n == 401
    reference = np.where(np.arange(n) * 1e-4 < 0.005 - 1e-12, 0.0, 8e-3)
    design = design_controller(load_params_file(CONTROLLER, 'controller'),
                               emit_warnings=False)
    plant = CantileverPlant.from_file(MODEL, overrides={'object.preset': 'flexible'}, seed=5)
    loop = run_closed_loop(plant, design.controller(), reference)
    assert np.array_equal(force, loop.sim.force)
    assert np.array_equal([m.data for _, m in topics['/cantilever/voltage']],
                          loop.voltage_command)
    assert abs(force[-50:].mean() - 8e-3) < 1e-4


def test_closed_loop_needs_a_controller_at_the_plant_rate(tmp_path, capsys):
    csv = write_csv(tmp_path / 'r.csv', 't,force', [(0.0, 0.0), (0.01, 1e-3)])
    out = tmp_path / 'bag'
    assert main(['simulate', '--model', MODEL, '--reference', csv, '--out', str(out)]) == 2
    assert '--reference: needs --controller' in capsys.readouterr().err
    slow = tmp_path / 'slow.yaml'
    slow.write_text(Path(CONTROLLER).read_text().replace('loop_rate: 10000.0',
                                                         'loop_rate: 5000.0'))
    assert main(['simulate', '--model', MODEL, '--reference', csv, '--controller', str(slow),
                 '--out', str(out)]) == 2
    assert 'loop_rate: 5000 Hz differs' in capsys.readouterr().err
    assert not out.exists()
