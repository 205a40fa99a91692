"""Glover–Doyle H-infinity synthesis (Section IV-A, Eq. 20) under a time limit.

:func:`hinf_synthesis` solves ``||Fl(P, K)||_inf < gamma`` with SLICOT SB10AD (the routine
behind ``control.hinfsyn``) in a child process (:mod:`.timelimit`), because SB10AD can
loop forever in compiled code on an ill-posed problem.

Two SB10AD calls: gamma bisection (job 3) finds gamma_opt; then the central controller is
recomputed at ``gamma_opt (1 + gamma_backoff)`` (job 4). Why: as gamma → gamma_opt the
central controller's descriptor matrix becomes singular and one controller pole runs off
to infinity (|s| ≈ 3e10 here). Two percent above the optimum that pole pair comes back to
the effort-weight roll-off (≈ 2e4 rad/s for rho = 1e-4 N/V) for a 2 % larger gamma, the
usual practice (MATLAB's hinfsyn stops its bisection with a similar tolerance; the
paper's gamma = 1.04).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np

from ..errors import SynthesisError
from .timelimit import run_with_time_limit

__all__ = ['HinfResult', 'hinf_synthesis', 'closed_loop_norm', 'bare_hinfsyn']


@dataclass
class HinfResult:
    """Outcome of :func:`hinf_synthesis`.

    Attributes
    ----------
    controller : StateSpace
        Full-order controller K (u = K e), order = order of P.
    gamma : float
        Achieved ``||Fl(P, K)||_inf`` (recomputed, not SB10AD's estimate).
    gamma_optimal : float
        SB10AD's bisection result.
    gamma_used : float
        gamma at which the central controller was formed.
    closed_loop : StateSpace
        Fl(P, K).
    wall_time, compute_time, overhead : float
        Seconds: whole call, SB10AD inside the child, process overhead.
    """

    controller: ct.StateSpace
    gamma: float
    gamma_optimal: float
    gamma_used: float
    closed_loop: ct.StateSpace
    rcond: np.ndarray
    wall_time: float
    compute_time: float
    overhead: float
    notes: list[str] = field(default_factory=list)

    @property
    def order(self) -> int:
        """Number of controller states."""
        return self.controller.nstates


def closed_loop_norm(P: ct.StateSpace, K: ct.StateSpace, nmeas: int = 1, ncon: int = 1
                     ) -> tuple[float, bool, ct.StateSpace]:
    """``(||Fl(P, K)||_inf, stable, Fl(P, K))``; the norm is inf if unstable."""
    CL = P.lft(K, nu=ncon, ny=nmeas)
    poles = np.linalg.eigvals(CL.A) if CL.nstates else np.array([])
    stable = bool(np.all(poles.real < 0))
    if not stable:
        return math.inf, False, CL
    gamma = float(ct.norm(CL, p='inf', print_warning=False))
    return gamma, True, CL


def bare_hinfsyn(P: ct.StateSpace, nmeas: int = 1, ncon: int = 1):
    """``control.hinfsyn`` in this process, no time limit (benchmark reference only)."""
    return ct.hinfsyn(P, nmeas, ncon)


def hinf_synthesis(P: ct.StateSpace, nmeas: int = 1, ncon: int = 1,
                   gamma_backoff: float = 0.02, time_limit: float = 10.0
                   ) -> HinfResult:
    """H-infinity controller for the generalized plant ``P``, within ``time_limit`` s.

    Parameters
    ----------
    P : StateSpace
        Generalized plant, last ``ncon`` inputs = control, last ``nmeas`` outputs =
        measurements (see :func:`~.generalized_plant.generalized_plant`).
    gamma_backoff : float
        Relative distance to gamma_opt of the controller formed (0 = optimal).
    time_limit : float
        Seconds; the child process is killed past it.

    Raises
    ------
    SynthesisError
        Time-out, SB10AD failure (assumption violated, no stabilizing controller),
        non-finite or destabilizing controller.
    """
    if not (gamma_backoff >= 0 and math.isfinite(gamma_backoff)):
        raise SynthesisError(f'gamma_backoff must be >= 0, got {gamma_backoff!r}')
    mats = [np.ascontiguousarray(np.asarray(m, dtype=float)) for m in (P.A, P.B, P.C, P.D)]
    if not all(np.all(np.isfinite(m)) for m in mats):
        raise SynthesisError('generalized plant has non-finite entries')
    start = time.perf_counter()
    run = run_with_time_limit('sb10ad', (*mats, ncon, nmeas, float(gamma_backoff)),
                              time_limit, 'H-infinity synthesis')
    out = run.payload
    notes = [out['note']] if out['note'] else []
    Ak, Bk, Ck, Dk = (out[k] for k in ('Ak', 'Bk', 'Ck', 'Dk'))
    if not all(np.all(np.isfinite(m)) for m in (Ak, Bk, Ck, Dk)):
        raise SynthesisError('H-infinity synthesis gave a controller with non-finite '
                             'entries')
    K = ct.ss(Ak, Bk, Ck, Dk, inputs='e', outputs='U', name='K_full')
    gamma, stable, CL = closed_loop_norm(P, K, nmeas, ncon)
    if not stable:
        worst = np.linalg.eigvals(CL.A)
        worst = worst[np.argmax(worst.real)]
        raise SynthesisError(f'H-infinity synthesis gave a destabilizing controller '
                             f'(closed-loop pole at {worst:.4g})')
    return HinfResult(controller=K, gamma=gamma, gamma_optimal=out['gamma_opt'],
                      gamma_used=out['gamma_used'], closed_loop=CL, rcond=out['rcond'],
                      wall_time=time.perf_counter() - start, compute_time=run.compute_time,
                      overhead=run.overhead, notes=notes)
