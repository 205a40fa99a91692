"""The cantilever's voltage-publisher filter (``nodes/_drivers.py``) on a fake graph: who is
accepted, who is ignored, and that the log names an intruder once its node resolves."""
from __future__ import annotations

import types

import pytest

pytest.importorskip('rclpy')
from piezo_force_control.nodes._drivers import DriverFilter  # noqa: E402

DRIVER_GID = bytes(range(16))
INTRUDER_GID = bytes(range(16, 32))


class _Logger:
    def __init__(self):
        self.warnings: list[str] = []

    def warning(self, text: str) -> None:
        self.warnings.append(text)


class _FakeGraph:
    """What DriverFilter asks of its node: namespace, topic names, publishers, logger."""

    def __init__(self):
        self.publishers: dict[bytes, str] = {}     # GID -> node name ('' unresolved)
        self.logger = _Logger()

    def get_namespace(self) -> str:
        return '/'

    def resolve_topic_name(self, name: str) -> str:
        return '/' + name

    def get_logger(self):
        return self.logger

    def get_publishers_info_by_topic(self, topic):
        return [types.SimpleNamespace(endpoint_gid=list(gid), node_namespace='/',
                                      node_name=name or '_NODE_NAME_UNKNOWN_')
                for gid, name in self.publishers.items()]


def test_only_the_driver_and_its_loop_helper_drive_the_piezo():
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'controller', INTRUDER_GID: 'intruder'}
    drivers = DriverFilter(graph, ['controller'])
    assert drivers.driver_present()
    assert drivers.accepts(DRIVER_GID)
    assert not drivers.accepts(INTRUDER_GID) and not drivers.accepts(INTRUDER_GID)
    assert drivers.foreign == {INTRUDER_GID: 2} and drivers.ignored == 2
    assert len(graph.logger.warnings) == 1                 # named once, not per voltage
    assert graph.logger.warnings[0].startswith(
        '/cantilever/voltage: ignoring voltages from /intruder (gid 10.11.')
    assert graph.logger.warnings[0].endswith('only controller may drive the piezo')
    assert drivers.describe_foreign().endswith('): 2')


def test_an_intruder_first_seen_unresolved_is_named_once_its_node_resolves(monkeypatch):
    """On a loaded machine the first voltage arrives before the graph knows its node (the
    CI failure of stop 16): the log says so, then names the node once it is known."""
    clock = {'now': 100.0}
    monkeypatch.setattr('piezo_force_control.nodes._drivers.time.monotonic',
                        lambda: clock['now'])
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'controller', INTRUDER_GID: ''}
    drivers = DriverFilter(graph, ['controller'])
    assert not drivers.accepts(INTRUDER_GID)
    assert graph.logger.warnings == [
        '/cantilever/voltage: ignoring voltages from an unresolved publisher (gid '
        '10.11.12.13.14.15.16.17.18.19.1a.1b.1c.1d.1e.1f): only controller may drive the piezo']
    graph.publishers[INTRUDER_GID] = 'intruder'
    assert not drivers.accepts(INTRUDER_GID)            # within RESOLVE_INTERVAL: no look-up
    assert len(graph.logger.warnings) == 1
    clock['now'] += 1.0
    for _ in range(3):
        assert not drivers.accepts(INTRUDER_GID)
    assert len(graph.logger.warnings) == 2              # named once more, by name, only once
    assert 'ignoring voltages from /intruder (gid 10.11.' in graph.logger.warnings[1]
    assert drivers.foreign == {INTRUDER_GID: 5}


def test_a_driver_resolved_late_is_accepted_from_then_on(monkeypatch):
    clock = {'now': 0.0}
    monkeypatch.setattr('piezo_force_control.nodes._drivers.time.monotonic',
                        lambda: clock['now'])
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: ''}
    drivers = DriverFilter(graph, ['controller'])
    assert not drivers.driver_present()
    assert not drivers.accepts(DRIVER_GID)
    graph.publishers[DRIVER_GID] = '_controller_loop'      # the loop helper drives too
    clock['now'] += 1.0
    assert drivers.accepts(DRIVER_GID) and drivers.driver_present()


def test_the_paired_fingers_filter_names_its_own_topic():
    from piezo_force_control import contract
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'finger', INTRUDER_GID: 'intruder'}
    drivers = DriverFilter(graph, ['finger'], contract.FINGER_ACTUATION, 'the finger',
                           'actuations')
    assert drivers.accepts(DRIVER_GID) and not drivers.accepts(INTRUDER_GID)
    assert graph.logger.warnings == [
        '/finger/actuation: ignoring actuations from /intruder (gid '
        '10.11.12.13.14.15.16.17.18.19.1a.1b.1c.1d.1e.1f): only finger may drive the finger']


SECOND_GID = bytes(range(32, 48))


def test_one_instance_of_a_driver_a_second_controller_of_the_same_name_is_ignored():
    """Two grippers on one namespace: two publishers named /controller. The first one
    that sends is kept; the other, the same name, is ignored, counted and named with the
    kept instance (the cross-driving of issue 21 item 5)."""
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'controller', SECOND_GID: 'controller'}
    drivers = DriverFilter(graph, ['controller'])
    assert {k: sorted(v) for k, v in drivers.instances().items()} == {
        '/controller': [DRIVER_GID, SECOND_GID]}
    assert drivers.accepts(DRIVER_GID)
    assert not drivers.accepts(SECOND_GID) and not drivers.accepts(SECOND_GID)
    assert drivers.accepts(DRIVER_GID)
    assert drivers.foreign == {SECOND_GID: 2} and drivers.ignored == 2
    assert graph.logger.warnings == [
        '/cantilever/voltage: ignoring voltages from /controller (gid 20.21.22.23.24.25.26.'
        '27.28.29.2a.2b.2c.2d.2e.2f): only one instance, /controller (gid 00.01.02.03.04.'
        '05.06.07.08.09.0a.0b.0c.0d.0e.0f), may drive the piezo (another gripper on the '
        'same names?)']


def test_a_driver_that_ended_gives_way_to_its_next_instance(monkeypatch):
    clock = {'now': 0.0}
    monkeypatch.setattr('piezo_force_control.nodes._drivers.time.monotonic',
                        lambda: clock['now'])
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'controller'}
    drivers = DriverFilter(graph, ['controller'])
    assert drivers.accepts(DRIVER_GID)
    del graph.publishers[DRIVER_GID]                  # the controller restarted
    graph.publishers[SECOND_GID] = 'controller'
    assert drivers.accepts(SECOND_GID)
    assert drivers.kept == {'/controller': SECOND_GID}
    assert not drivers.accepts(DRIVER_GID)            # the old instance is no driver now


def test_a_single_source_takes_only_the_publisher_it_keeps():
    """The finger's filter of cantilever/force: any name, one publisher."""
    from piezo_force_control import contract
    graph = _FakeGraph()
    graph.publishers = {DRIVER_GID: 'cantilever', INTRUDER_GID: 'cantilever'}
    source = DriverFilter(graph, ['*'], contract.FORCE, 'the finger', 'force samples',
                          single=True)
    assert not source.accepts(DRIVER_GID)             # nothing kept yet: the node decides
    source.keep(DRIVER_GID)
    assert source.accepts(DRIVER_GID) and not source.accepts(INTRUDER_GID)
    assert source.foreign == {DRIVER_GID: 1, INTRUDER_GID: 1}
    assert 'ignoring force samples from /cantilever (gid 10.11.' in graph.logger.warnings[-1]


def test_gid_pid_reads_the_process_id_of_a_fast_dds_gid():
    import os

    from piezo_force_control.fastdds import gid_pid
    pid = os.getpid()
    gid = b'\x01\x0f\x78\xfd' + (pid & 0xFFFF).to_bytes(2, 'little') + bytes(10)
    assert gid_pid(gid) == pid
    assert gid_pid(b'\x02\x0f' + gid[2:]) is None       # not a Fast DDS GID
