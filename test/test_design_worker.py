"""The controller node's design worker: idle until its first request (its imports must
not share the CPU with a starting graph), then a design as in-process."""
import os
import select

import numpy as np

from piezo_force_control.control.designer import DesignWorker, design_in_process


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{task}/children', encoding='ascii') as stream:
                out += [int(c) for c in stream.read().split()]
        except OSError:
            pass
    return out


def test_a_fresh_worker_imports_nothing_until_its_first_request():
    worker = DesignWorker()
    try:
        proc = worker.worker.proc
        # nothing written (no 'ready' before a request) and no synthesis worker started,
        # within a bound in which an eager worker's imports would have shown
        readable, _, _ = select.select([proc.stdout.fileno()], [], [], 1.5)
        assert readable == [] and proc.poll() is None
        assert _children(worker.pid) == []
        result = worker.design({'loop_rate': 10_000.0}, where='test')
        # the first request: the imports, the synthesis worker, then the design
        assert _children(worker.pid)
        reference = design_in_process({'loop_rate': 10_000.0}, where='test')
        assert result.kind == reference.kind
        assert result.summary['gamma'] == reference.summary['gamma']
        np.testing.assert_allclose(result.A, reference.A, rtol=1e-12, atol=0.0)
        # and the next request is served by the same, warm worker
        pid = worker.pid
        worker.design({'loop_rate': 10_000.0}, where='test')
        assert worker.pid == pid and worker.restarts == 0
    finally:
        proc = worker.worker.proc
        worker.close()
    assert proc.poll() is not None          # ended and reaped by close()
