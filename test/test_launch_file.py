"""launch/gripper.launch.py, the real-install twin of ``piezo-force bringup``.

``ros2 launch`` (launch, launch_ros) is not on PyPI, so the file is run here against
minimal stand-ins of the four launch classes it uses, which only record what they are
given. The node list, params files, ``-p`` values, namespace and remaps it produces must
be those bringup starts the graph with, as ``--ros-args`` (the one thing both end in).
"""
from __future__ import annotations

import importlib.util
import os
import sys
import types

import pytest

from piezo_force_control.bringup.setup import GripperSetup
from piezo_force_control.bringup.launch import ros_arguments
from piezo_force_control.params import load_params_sections

LAUNCH_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                           'launch', 'gripper.launch.py')


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorded):
    def perform(self, context):
        return context.launch_configurations[self.args[0]]


@pytest.fixture
def launch_module(monkeypatch):
    """gripper.launch.py imported against recording stand-ins of launch and launch_ros."""
    fakes = {
        'launch': {'LaunchDescription': type('LaunchDescription', (_Recorded,), {})},
        'launch.actions': {'DeclareLaunchArgument': type('DeclareLaunchArgument', (_Recorded,), {}),
                           'OpaqueFunction': type('OpaqueFunction', (_Recorded,), {})},
        'launch.substitutions': {'LaunchConfiguration': _LaunchConfiguration},
        'launch_ros': {},
        'launch_ros.actions': {'Node': type('Node', (_Recorded,), {})},
    }
    for name, attrs in fakes.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('gripper_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(module, tmp_path, **arguments):
    """The Node actions the launch description creates for ``arguments``."""
    description = module.generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    assert set(arguments) <= set(declared), 'unknown launch argument'
    context = types.SimpleNamespace(launch_configurations={**declared, **arguments})
    opaque = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    assert len(opaque) == 1
    folder = tmp_path / 'launch_params'
    folder.mkdir()
    # the file's merged params files go to tmp_path (the module's own name for tempfile
    # is replaced, not the tempfile module itself)
    module.tempfile = types.SimpleNamespace(mkdtemp=lambda prefix='': str(folder))
    return opaque[0].kwargs['function'](context)


def _as_ros_args(node) -> list[str]:
    """A launch_ros Node's configuration as the --ros-args it stands for."""
    files = [p for p in node.kwargs['parameters'] if isinstance(p, str)]
    values = {}
    for p in node.kwargs['parameters']:
        if isinstance(p, dict):
            values.update(p)
    return ros_arguments(namespace=node.kwargs['namespace'] or None, params_file=files or None,
                         parameters=values, remappings=dict(node.kwargs['remappings']) or None)


class _Started(Exception):
    """Raised by the stand-in run_graph: carries the setup bringup would run."""


def _bringup_setup(monkeypatch, argv: list[str]) -> GripperSetup:
    """The :class:`GripperSetup` ``piezo-force bringup ARGV`` builds (its own parser and
    run(), stopped where it would start the graph)."""
    from piezo_force_control import cli
    from piezo_force_control.bringup import graph

    def started(setup, **kwargs):
        raise _Started(setup)
    monkeypatch.setattr(graph, 'run_graph', started)
    args = cli.build_parser().parse_args(['bringup', *argv])
    with pytest.raises(_Started) as caught:
        args._run(args)
    return caught.value.args[0]


@pytest.mark.parametrize('arguments, bringup', [
    ({}, ['--no-record']),
    ({'namespace': '/gripper1', 'object': 'rigid', 'bag': 'BAG'},
     ['--object', 'rigid', '--namespace', '/gripper1', '--bag', 'BAG']),
    ({'grasp': 'false', 'duration': '0.2', 'object': 'flexible'},
     ['--object', 'flexible', '--duration', '0.2', '--no-record']),
    ({'orchestrator': 'true'}, ['--orchestrator', '--no-record']),
    ({'managed': 'true'}, ['--managed', '--no-record']),
    ({'orchestrator': 'true', 'managed': 'true', 'namespace': '/gripper1', 'bag': 'BAG'},
     ['--orchestrator', '--managed', '--namespace', '/gripper1', '--bag', 'BAG']),
])
def test_launch_file_starts_what_bringup_starts(launch_module, tmp_path, monkeypatch,
                                                arguments, bringup):
    if arguments.get('bag'):
        arguments = {**arguments, 'bag': str(tmp_path / 'bag')}
        bringup = [str(tmp_path / 'bag') if a == 'BAG' else a for a in bringup]
    nodes = _run(launch_module, tmp_path, **arguments)
    setup = _bringup_setup(monkeypatch, bringup)
    setup.write_params_files(str(tmp_path / 'bringup_params'))
    assert [n.kwargs['executable'] for n in nodes] == setup.launched_nodes()
    assert all(n.kwargs['package'] == 'piezo_force_control' for n in nodes)
    for node in nodes:
        name = node.kwargs['executable']
        assert node.kwargs['name'] == name
        ours = _as_ros_args(node)
        theirs = setup.ros_args(name)
        # the params files are merged copies in two folders: compare their contents
        strip = [a for a in ours if not a.endswith(f'{name}.yaml')]
        assert strip == [a for a in theirs if not a.endswith(f'{name}.yaml')]
        ours_file = [a for a in ours if a.endswith(f'{name}.yaml')]
        theirs_file = [a for a in theirs if a.endswith(f'{name}.yaml')]
        assert len(ours_file) == len(theirs_file) == (
            0 if name in ('recorder', 'orchestrator') else 1)
        if ours_file:
            assert load_params_sections(ours_file[0]) == load_params_sections(theirs_file[0])
    if arguments.get('namespace'):
        assert all(n.kwargs['remappings'] == [('/clock', '/gripper1/clock')] for n in nodes)
    names = [n.kwargs['executable'] for n in nodes]
    assert ('recorder' in names) == bool(arguments.get('bag'))
    assert ('orchestrator' in names) == (arguments.get('orchestrator') == 'true')
    managed = arguments.get('managed') == 'true'
    for node in nodes:
        name = node.kwargs['executable']
        values = {k: v for p in node.kwargs['parameters'] if isinstance(p, dict)
                  for k, v in p.items()}
        if name in ('cantilever', 'finger', 'controller'):
            assert values.get('managed', False) == managed
        if name == 'controller':
            assert values.get('grasp.commanded', False) == ('orchestrator' in names)
        if name == 'orchestrator':     # it configures and activates the managed nodes
            assert values.get('managed_nodes', []) == (
                ['controller', 'finger', 'cantilever'] if managed else [])


def test_launch_file_is_installed_by_colcon():
    """setup.py's data_files put it where ``ros2 launch`` looks (share/<pkg>/launch)."""
    text = open(os.path.join(os.path.dirname(LAUNCH_FILE), '..', 'setup.py')).read()
    assert "'/launch', glob('launch/*.launch.py')" in text


def test_bad_launch_argument_is_refused_with_the_reason(launch_module, tmp_path):
    from piezo_force_control.errors import InputError
    with pytest.raises(InputError, match='object'):
        _run(launch_module, tmp_path, object='jelly')
