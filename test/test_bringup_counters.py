"""bringup's lockstep check reads the nodes' /diagnostics, not their log text: rewording
a node's final log line cannot disable it (no ROS needed)."""
import inspect

import pytest

from piezo_force_control.bringup import graph
from piezo_force_control.bringup.graph import BROKEN_LOCKSTEP, lockstep_counters


def _statuses(ns='', **changes):
    """Final statuses of a clean run in namespace ``ns``, with ``changes``
    (``'node:status:key': text``) applied."""
    values = {('cantilever', 'plant'): {'steps': '700', 'voltage_late': '0',
                                        'voltage_missing': '0', 'finger_missing': '0',
                                        'sim_time_s': '0.07'},
              ('finger', 'finger'): {'steps': '699', 'run_wall_s': '0.5',
                                     'stamp_mismatch': '0',
                                     'position_reference_missing': '0',
                                     'force_reference_missing': '0'},
              ('controller', 'force loop'): {'samples': '700',
                                             'voltages_published': '700'}}
    for where, text in changes.items():
        node, status, key = where.split(':')
        values[(node, status)][key] = text
    return {f'{ns}/{node}': {f'{node}: {status}': v}
            for (node, status), v in values.items()}


def test_counters_come_from_the_final_statuses_of_the_namespace():
    statuses = _statuses('/g1') | _statuses('/g2', **{'cantilever:plant:voltage_late': '3'})
    counters, unheard = lockstep_counters(statuses, '/g1')
    assert not unheard
    assert counters['cantilever_steps'] == 700 and counters['finger_steps'] == 699
    assert counters['finger_run_wall_s'] == 0.5
    assert not any(counters[k] for k in BROKEN_LOCKSTEP)
    counters, _ = lockstep_counters(statuses, '/g2')
    assert counters['voltages_late'] == 3


@pytest.mark.parametrize('where', ['cantilever:plant:voltage_late',
                                   'cantilever:plant:voltage_missing',
                                   'cantilever:plant:finger_missing',
                                   'finger:finger:stamp_mismatch'])
def test_each_broken_lockstep_counter_is_read(where):
    counters, _ = lockstep_counters(_statuses(**{where: '1'}))
    assert [k for k in BROKEN_LOCKSTEP if counters[k]]


def test_a_node_without_a_final_status_is_reported_unheard():
    statuses = _statuses()
    del statuses['/finger']
    counters, unheard = lockstep_counters(statuses)
    assert unheard == ['finger'] and 'finger_stamp_mismatch' not in counters


def test_no_log_text_parser_is_left():
    source = inspect.getsource(graph)
    assert 'import re\n' not in source and 'stopped after' not in source
    assert not hasattr(graph, '_counters') and not hasattr(graph, '_CANTILEVER_DONE')
