"""Run a computation in a worker process that is killed when it overruns a time limit.

SLICOT's SB10AD can loop forever in compiled code on an ill-posed problem (D12 rank
deficient): no Python-level timeout can interrupt it, so every synthesis runs in a worker
process, and the caller kills that worker (by its PID) on time-out.

The worker (``python -m piezo_force_control.control._worker``, the protocol of
:mod:`.worker_process`) imports only numpy and slycot (about 0.3 s) and then serves
requests over pipes, so later syntheses pay about a millisecond of overhead. One idle
worker is kept for reuse; a worker that timed out or failed is killed and replaced.
"""
from __future__ import annotations

import atexit
import subprocess
import threading
import time
from dataclasses import dataclass
from typing import Any

from ..errors import SynthesisError
from .worker_process import WorkerDied, WorkerProcess, WorkerTimeout

__all__ = ['run_with_time_limit', 'ChildRun', 'prestart_worker', 'shutdown_workers']

_MODULE = 'piezo_force_control.control._worker'
_lock = threading.Lock()
_idle: list['_Worker'] = []
_MAX_IDLE = 1


class _Worker(WorkerProcess):
    """A synthesis worker, reusable while the thread that started it lives."""

    def __init__(self) -> None:
        super().__init__(_MODULE)
        self.owner = threading.current_thread()

    def reusable(self) -> bool:
        return self.ready and self.alive() and self.owner.is_alive()


def _acquire() -> _Worker:
    with _lock:
        while _idle:
            worker = _idle.pop()
            if worker.reusable():
                return worker
            worker.kill()
    return _Worker()


def _release(worker: _Worker) -> None:
    with _lock:
        if worker.reusable() and len(_idle) < _MAX_IDLE:
            _idle.append(worker)
            return
    worker.close()


def prestart_worker() -> None:
    """Start an idle worker now (e.g. when a node starts), so the first synthesis does
    not pay the 0.3 s start-up."""
    worker = _acquire()
    try:
        worker.wait_ready(time.monotonic() + 30.0)
    except (WorkerTimeout, WorkerDied):
        worker.kill()
        return
    _release(worker)


def shutdown_workers() -> None:
    """End all idle workers (registered with atexit)."""
    with _lock:
        workers = list(_idle)
        _idle.clear()
    for worker in workers:
        worker.close()


atexit.register(shutdown_workers)


@dataclass(frozen=True)
class ChildRun:
    """Result of :func:`run_with_time_limit`: payload and timings (s)."""

    payload: Any
    wall_time: float        # request sent (incl. worker start if any) to reply read
    compute_time: float     # measured inside the worker
    worker_started: bool    # a new worker process was started for this call

    @property
    def overhead(self) -> float:
        """Process start + transfer cost: wall_time - compute_time."""
        return max(0.0, self.wall_time - self.compute_time)


def run_with_time_limit(job: str, args: tuple, time_limit: float,
                        what: str = 'synthesis') -> ChildRun:
    """Run ``_worker.JOBS[job](*args)`` in a worker process within ``time_limit`` s.

    The limit covers everything, including the start of a new worker.

    Raises
    ------
    SynthesisError
        On time-out (the worker is killed), when the job raises (its exception, one
        line) or the worker dies (exit code).
    """
    if not (isinstance(time_limit, (int, float)) and time_limit > 0):
        raise SynthesisError(f'{what}: time limit must be > 0 s, got {time_limit!r}')
    start = time.perf_counter()
    deadline = time.monotonic() + float(time_limit)
    for attempt in range(2):
        worker = _acquire()
        started = not worker.ready
        try:
            worker.wait_ready(deadline)
            worker.send((job, args))
            status, payload, compute = worker.read(deadline)
        except WorkerTimeout:
            worker.kill()
            raise SynthesisError(
                f'{what}: no result within the time limit of {time_limit:g} s (worker '
                f'killed); the problem may be ill-posed (e.g. no control-effort weight, '
                f'D12 rank deficient) or the limit too short') from None
        except WorkerDied:
            try:
                code = worker.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                code = None
            worker.kill()
            # a reused worker can have been killed with the thread that started it:
            # retry once with a fresh worker if time remains
            if attempt == 0 and not started and time.monotonic() < deadline:
                continue
            raise SynthesisError(f'{what}: the worker process died (exit code '
                                 f'{code})') from None
        except BaseException:
            worker.kill()
            raise
        _release(worker)
        if status != 'ok':
            raise SynthesisError(f'{what} failed: {payload}')
        return ChildRun(payload, time.perf_counter() - start, compute, started)
    raise SynthesisError(f'{what}: the worker process died')  # pragma: no cover
