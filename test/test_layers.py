"""The package's layers: every import runs downward (or stays inside its own layer).

The order, bottom to top, is written here once; docs/ARCHITECTURE.md draws it. A module
of a lower layer that imports a higher one fails the test with the offending line.
rclpy (and the ROS message packages) may be imported only by the ROS wing: ``nodes`` and
``bringup``.
"""
from __future__ import annotations

import ast
import os

import pytest

PACKAGE = 'piezo_force_control'
ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), PACKAGE)

#: bottom to top; each entry a layer, a layer a set of top-level parts of the package
LAYERS = (
    {'errors', 'contract'},
    {'params', 'fastdds', 'metrics', 'files'},
    {'bag', 'report'},
    {'recording'},
    {'physics'},
    {'control'},
    {'sim'},
    {'ident'},
    {'diagnose'},
    {'nodes'},
    {'bringup'},
    {'cli'},
)
ROS_WING = {'nodes', 'bringup'}
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'std_msgs', 'geometry_msgs', 'diagnostic_msgs',
               'rosgraph_msgs', 'std_srvs', 'lifecycle_msgs', 'builtin_interfaces')


def _layer_of(part: str) -> int:
    for index, parts in enumerate(LAYERS):
        if part in parts:
            return index
    raise AssertionError(f'{PACKAGE}.{part} is in no layer: add it to LAYERS')


def _modules():
    for folder, _, files in os.walk(ROOT):
        for name in sorted(files):
            if name.endswith('.py'):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, '.')
                yield path, rel


def _imports(path: str, rel: str):
    """(line, imported absolute module) of every import in the file, relative ones
    resolved."""
    tree = ast.parse(open(path, encoding='utf-8').read(), path)
    package = [PACKAGE] + rel.split('.')
    package = package if rel.endswith('__init__') else package[:-1]
    if rel.endswith('__init__'):
        package = package[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                module = '.'.join(base + ([node.module] if node.module else []))
                names = [module] if node.module else [f'{module}.{a.name}' for a in node.names]
            else:
                names = [node.module]
            for name in names:
                yield node.lineno, name


def _is_part(name: str) -> bool:
    return os.path.isdir(os.path.join(ROOT, name)) or os.path.isfile(os.path.join(ROOT, name + '.py'))


def _part(rel: str) -> str:
    return rel.split('.')[0]


def test_every_part_of_the_package_has_a_layer():
    for _, rel in _modules():
        if rel != '__init__':
            _layer_of(_part(rel))


def test_no_import_runs_up_the_layers():
    upward = []
    for path, rel in _modules():
        if rel == '__init__':
            continue
        own = _layer_of(_part(rel))
        for line, module in _imports(path, rel):
            if not module.startswith(PACKAGE + '.'):
                continue
            target = module.split('.')[1]
            if not _is_part(target):          # a name of the package's __init__
                continue
            if _layer_of(target) > own:
                upward.append(f'{PACKAGE}/{rel.replace(".", "/")}.py:{line} imports {module}')
    assert not upward, 'imports that run up the layers:\n' + '\n'.join(upward)


def test_only_the_ros_wing_imports_rclpy():
    found = []
    for path, rel in _modules():
        if _part(rel) in ROS_WING:
            continue
        for line, module in _imports(path, rel):
            if module.split('.')[0] in ROS_MODULES:
                found.append(f'{PACKAGE}/{rel.replace(".", "/")}.py:{line} imports {module}')
    assert not found, 'ROS imports outside nodes/ and bringup/:\n' + '\n'.join(found)


@pytest.mark.parametrize('probe', ['import', 'from'])
def test_the_checker_sees_an_upward_import(tmp_path, probe):
    """The check is not vacuous: an upward import in a core file is reported."""
    path = tmp_path / 'fake.py'
    path.write_text('import piezo_force_control.cli\n' if probe == 'import'
                    else 'from ..cli import main\n')
    found = [m for _, m in _imports(str(path), 'physics.fake')]
    assert found == ['piezo_force_control.cli']
    assert _layer_of('cli') > _layer_of('physics')
