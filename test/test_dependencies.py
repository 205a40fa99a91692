"""Declared dependencies match use: what the package imports is a runtime requirement,
and what only tests and benchmarks use is not imported by the package."""
from __future__ import annotations

import ast
import os
import re
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE_DIR = os.path.join(REPO, 'piezo_force_control')
#: import name -> requirement name, where they differ
DISTRIBUTION = {'yaml': 'pyyaml', 'ament_index_python': 'ros-jazzy-ament-index-python'}
#: the ROS Python packages that the ros-jazzy-rclpy / common-interfaces wheels bring
ROS = {'rclpy', 'rcl_interfaces', 'std_msgs', 'geometry_msgs', 'diagnostic_msgs',
       'rosgraph_msgs', 'std_srvs', 'lifecycle_msgs', 'builtin_interfaces'}
TEST_ONLY = {'rosbags', 'mcap', 'mcap_ros2', 'pytest'}


def _requirements(name: str) -> set[str]:
    out = set()
    for line in open(os.path.join(REPO, name), encoding='utf-8'):
        line = line.split('#')[0].strip()
        if line and not line.startswith('-'):
            out.add(re.split(r'[\[=<>]', line)[0].strip().lower())
    return out


def _third_party_imports(folder: str) -> dict[str, str]:
    """{top-level module: first file:line importing it} outside the stdlib and the package."""
    found: dict[str, str] = {}
    for root, _, files in os.walk(folder):
        for name in files:
            if not name.endswith('.py'):
                continue
            path = os.path.join(root, name)
            for node in ast.walk(ast.parse(open(path, encoding='utf-8').read())):
                modules = []
                if isinstance(node, ast.Import):
                    modules = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    modules = [node.module]
                for module in modules:
                    top = module.split('.')[0]
                    if top in sys.stdlib_module_names or top == 'piezo_force_control':
                        continue
                    found.setdefault(top, f'{os.path.relpath(path, REPO)}:{node.lineno}')
    return found


def test_every_import_of_the_package_is_a_runtime_requirement():
    runtime = _requirements('requirements.txt')
    missing = {}
    for module, where in _third_party_imports(PACKAGE_DIR).items():
        if module in ROS:
            assert 'ros-jazzy-rclpy' in runtime and 'ros-jazzy-common-interfaces' in runtime
            continue
        if DISTRIBUTION.get(module, module).lower() not in runtime:
            missing[module] = where
    assert not missing, f'imported by the package, not in requirements.txt: {missing}'


def test_test_only_packages_are_not_imported_by_the_package():
    used = _third_party_imports(PACKAGE_DIR)
    leaked = {m: used[m] for m in TEST_ONLY if m in used}
    assert not leaked, f'test-only packages imported by the package: {leaked}'
    runtime = _requirements('requirements.txt')
    assert not {'rosbags', 'mcap', 'mcap-ros2-support', 'pytest'} & runtime
    dev = _requirements('requirements-dev.txt')
    assert {'rosbags', 'mcap', 'mcap-ros2-support', 'pytest'} <= dev


def test_package_xml_declares_the_same_split():
    text = open(os.path.join(REPO, 'package.xml'), encoding='utf-8').read()
    exec_deps = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', text))
    test_deps = set(re.findall(r'<test_depend>([^<]+)</test_depend>', text))
    assert 'python3-mcap-pip' in test_deps and 'python3-mcap-pip' not in exec_deps
    assert 'python3-rosbags-pip' in test_deps and 'python3-rosbags-pip' not in exec_deps
    assert {'rclpy', 'python3-numpy', 'python3-scipy', 'python3-zstandard'} <= exec_deps
