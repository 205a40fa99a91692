"""Bringup's one up-front check of every node's params files (issue 21 item 8): a typo, a
bad value, ``clock_mode: wall`` or a ``loop_rate`` that is not the ``sample_rate`` is
refused before any process starts (one line naming the file and the field, exit 2,
nothing written), the same rule for every node."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')


def _file(tmp_path, node: str, body: str) -> str:
    path = tmp_path / f'{node}_extra.yaml'
    path.write_text(f'{node}:\n  ros__parameters:\n' + ''.join(
        f'    {line}\n' for line in body.splitlines()))
    return str(path)


def _bringup(tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = '0'            # nothing may start: no domain is used
    return subprocess.run([sys.executable, '-m', 'piezo_force_control.cli', 'bringup',
                           '--bag', str(tmp_path / 'bag'), '--log-dir',
                           str(tmp_path / 'logs'), '--duration', '0.1', *args],
                          env=env, capture_output=True, text=True, timeout=120,
                          cwd=str(tmp_path))


@pytest.mark.parametrize('node, body, said', [
    ('controller', 'voltage_maxx: 20.0', '{path}: voltage_maxx: unknown parameter'),
    ('controller', 'sensor_timeout: -1.0', '{path}: sensor_timeout: must be > 0, got -1.0'),
    ('finger', 'lockstep_timout: 1.0', '{path}: lockstep_timout: unknown parameter'),
    ('cantilever', 'clock_mode: wall', '{path}: clock_mode: wall: bringup runs the graph in '
                                       'lockstep sim time'),
    ('controller', 'loop_rate: 5000.0', '{path}: loop_rate: 5000 Hz must equal sample_rate '
                                        '10000 Hz of ')])
def test_a_bad_params_file_is_refused_before_any_process_starts(tmp_path, node, body, said):
    """The controller's typo was found only after all four processes had started (a
    partial bag left); now every node's files are checked first: exit 2, one line naming
    the file and the field, no bag and no log folder written."""
    path = _file(tmp_path, node, body)
    done = _bringup(tmp_path, f'--{node}-params', path)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr[-3000:]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('piezo-force bringup: error: ' + said.format(path=path)), \
        lines[0]
    assert not (tmp_path / 'bag').exists() and not (tmp_path / 'logs').exists()


def test_the_check_names_both_files_of_a_rate_mismatch(tmp_path):
    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.errors import InputError
    rate = _file(tmp_path, 'cantilever', 'sample_rate: 20000.0')
    finger = tmp_path / 'finger_rate.yaml'
    finger.write_text('finger:\n  ros__parameters:\n    sample_rate: 20000.0\n')
    setup = GripperSetup.default(extra_files={'cantilever': [rate], 'finger': [str(finger)]},
                                 grasp=False, duration=0.1)
    with pytest.raises(InputError) as refused:
        setup.check_params_files()
    text = str(refused.value)
    assert text.endswith(f'config/controller.yaml: loop_rate: 10000 Hz must equal '
                         f'sample_rate 20000 Hz of {rate} (the controller answers every '
                         f'force sample)'), text


def test_the_package_configuration_passes_the_check():
    from piezo_force_control.bringup.setup import GripperSetup
    GripperSetup.default().check_params_files()
    GripperSetup.default(orchestrator={}, managed=True).check_params_files()
