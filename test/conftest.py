"""Shared pytest options and fixtures (generic; rclpy is imported lazily, inside fixtures).

- ``--run-slow``: run tests marked ``slow`` (skipped otherwise).
- a test that uses ``ros_env``, ``launcher`` or ``ros_node`` is marked ``ros``.
- ``ros_env``: a unique ``ROS_DOMAIN_ID`` and a ``ROS_LOG_DIR`` in ``tmp_path``; the
  environment dict for child processes.
- ``launcher``: a :class:`piezo_force_control.bringup.launch.Launcher` on that environment;
  at teardown it stops everything and asserts that no started PID is left.
- ``ros_node``: an rclpy node in the test process, in the test's domain, with its own
  context and an EventsExecutor (``ros_node.executor``).
- at the end of the session, the leftover Fast DDS port files of the leased domains are
  removed (only unlocked and unmapped ones, as the launcher does).
"""
from __future__ import annotations

import os
import tempfile

import pytest

#: the object-matching bank's design cache of this test session (not the user's ~/.cache):
#: the first graph test designs it, the others and their nodes read it
os.environ.setdefault('PIEZO_FORCE_CACHE', tempfile.mkdtemp(prefix='pfc_test_cache_'))

#: ROS domains leased by this session's tests: their Fast DDS port files are swept at the
#: end (the test process's own nodes are not a Launcher's, so no launcher sweeps them)
_DOMAINS: set[int] = set()


def pytest_addoption(parser):
    parser.addoption('--run-slow', action='store_true', default=False,
                     help='also run tests marked slow')


#: fixtures that start ROS: a test using any of them is marked ``ros`` (make test-fast
#: leaves it out) whether or not its module says so
_ROS_FIXTURES = frozenset({'ros_env', 'launcher', 'ros_node'})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _ROS_FIXTURES.intersection(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.ros)
    if config.getoption('--run-slow'):
        return
    skip = pytest.mark.skip(reason='slow: run with --run-slow')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def ros_env(tmp_path):
    """Environment for ROS processes of one test: own domain id, logs in ``tmp_path``."""
    from piezo_force_control.bringup.launch import DomainLease, child_environment
    log_dir = tmp_path / 'ros_log'
    log_dir.mkdir()
    with DomainLease() as lease:
        _DOMAINS.add(lease.id)
        yield child_environment(domain_id=lease.id, log_dir=log_dir)


def pytest_sessionfinish(session, exitstatus):
    """Remove the unlocked, unmapped Fast DDS port files of the domains the tests used."""
    if not _DOMAINS:
        return
    from piezo_force_control.fastdds import clean_shm
    for domain_id in sorted(_DOMAINS):
        clean_shm(domain_id, min_age=0.0)


@pytest.fixture
def launcher(ros_env, tmp_path):
    """A Launcher in the test's domain (logs in ``tmp_path/launch``); stopped at teardown."""
    from piezo_force_control.bringup.launch import Launcher, pid_alive
    launch = Launcher(env=ros_env, log_dir=tmp_path / 'launch')
    try:
        yield launch
    finally:
        report = launch.stop()
        left = [pid for pid in launch.pids if pid_alive(pid)]
        assert not left, f'processes left behind: {left}\n{report.summary()}'


@pytest.fixture
def ros_node(ros_env, launcher):
    """An rclpy node ``test_probe`` in the test's domain; its executor is ``.executor``.

    It depends on ``launcher`` so that it is shut down first: the launcher's final sweep
    then finds the shared-memory ports this process no longer maps."""
    import rclpy
    from piezo_force_control.nodes._running import close_executor, make_executor
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('test_probe', context=context)
    executor = make_executor('events', context=context)
    executor.add_node(node)             # sets node.executor
    try:
        yield node
    finally:
        close_executor(executor, [node])
        context.try_shutdown()
