"""The synthesis worker process (see :mod:`.timelimit`): ``python -m`` this module.

Imports only numpy and slycot (the package ``__init__`` files are light and lazy), so a
worker starts in about 0.3 s. Protocol (:mod:`.worker_process`): request ``(job, args)``,
reply ``(status, payload, seconds)``; EOF on stdin ends the worker.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .worker_process import die_with_parent, quiet_interrupts, read_frame, write_frame


def sb10ad_job(A, B, C, D, ncon: int, nmeas: int, gamma_backoff: float) -> dict:
    """Glover–Doyle synthesis: gamma bisection (SB10AD job 3), then, when
    ``gamma_backoff > 0``, the central controller at gamma_opt (1 + backoff) (job 4).

    Returns plain arrays: the controller and closed-loop matrices, gamma_opt, the gamma
    used and the rcond vector.
    """
    from slycot import sb10ad
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = sb10ad(n, m, p, ncon, nmeas, 1e100, A, B, C, D, job=3)
    gamma_opt = float(out[0])
    used, note = gamma_opt, ''
    if gamma_backoff > 0:
        try:
            out_b = sb10ad(n, m, p, ncon, nmeas, gamma_opt * (1.0 + gamma_backoff),
                           A, B, C, D, job=4)
            out, used = out_b, gamma_opt * (1.0 + gamma_backoff)
        except Exception as exc:  # keep the optimal controller, say why
            note = f'backed-off synthesis failed ({exc}); kept the gamma-optimal controller'
    names = ('Ak', 'Bk', 'Ck', 'Dk', 'Ac', 'Bc', 'Cc', 'Dc')
    result = {name: np.array(value) for name, value in zip(names, out[1:9])}
    result.update(gamma_opt=gamma_opt, gamma_used=float(used),
                  rcond=np.array(out[9]), note=note)
    return result


def sb10ad_bare_job(A, B, C, D, ncon: int, nmeas: int) -> float:
    """Benchmark reference: exactly the SB10AD call of ``control.hinfsyn`` (job 3 from
    gamma = 1e100); returns gamma."""
    from slycot import sb10ad
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    return float(sb10ad(n, m, p, ncon, nmeas, 1e100, A, B, C, D)[0])


def sleep_job(seconds: float) -> str:
    """Test helper: sleep (stands for a slow computation)."""
    time.sleep(seconds)
    return 'slept'


def spin_job() -> None:
    """Test helper: loop forever (stands for SB10AD looping in compiled code)."""
    while True:
        pass


def crash_job() -> None:
    """Test helper: die without replying."""
    os._exit(3)


JOBS = {'sb10ad': sb10ad_job, 'sb10ad_bare': sb10ad_bare_job, 'sleep': sleep_job, 'spin': spin_job, 'crash': crash_job}


def main() -> int:
    """Serve requests until EOF on stdin."""
    die_with_parent()
    quiet_interrupts()
    import slycot  # noqa: F401  (preload: the first synthesis does not pay for it)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr            # stray prints must not corrupt the protocol
    write_frame(stdout, ('ready', os.getpid()))
    while True:
        request = read_frame(stdin)
        if request is None:
            return 0
        job, args = request
        start = time.perf_counter()
        try:
            reply = ('ok', JOBS[job](*args), time.perf_counter() - start)
        except BaseException as exc:  # report every failure to the parent
            lines = str(exc).strip().splitlines()
            reply = ('error', f'{type(exc).__name__}: {lines[0] if lines else ""}',
                     time.perf_counter() - start)
        write_frame(stdout, reply)


if __name__ == '__main__':
    sys.exit(main())
