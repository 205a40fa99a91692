"""The generalized plant P of Fig. 13/14 (Eq. 21-22), with the control-effort output.

Signals (Fig. 13): reference Fmc (N), normalized disturbance i (N, through W2 into the
voltage), control U (V); error e = Fmc - Fm with Fm = G (U + W2 i). Outputs::

    o  = W1 e = W1 S Fmc - W1 S G W2 i      (Eq. 21, with U = K e)
    zu = rho U                              (effort weight, makes D12 full column rank)
    e  = Fmc - G U - G W2 i                 (the measurement given to K)

Partition: inputs [Fmc, i | U], outputs [o, zu | e]; ``nmeas = ncon = 1``.
States: G (2), W1 (1), W2 (2): order 5, hence a full-order controller of order 5.
"""
from __future__ import annotations

import control as ct
import numpy as np

from .weights import Weights

__all__ = ['generalized_plant']


def _ss(tf: ct.TransferFunction) -> ct.StateSpace:
    sys = ct.ss(tf)
    return sys


def generalized_plant(G: ct.TransferFunction | ct.StateSpace, weights: Weights,
                      effort: float | None = None) -> ct.StateSpace:
    """Build P for :func:`~piezo_force_control.control.synthesis.hinf_synthesis`.

    Parameters
    ----------
    G : LTI
        Nominal voltage → force model (N/V), strictly proper.
    weights : Weights
        W1, W2 and the effort weight.
    effort : float, optional
        Overrides ``weights.effort`` (0 gives the rank-deficient problem of the paper).

    Returns
    -------
    StateSpace
        Inputs ``Fmc, i, U``; outputs ``o, zu, e``.
    """
    rho = weights.effort if effort is None else float(effort)
    g, w1, w2 = _ss(G), _ss(weights.W1()), _ss(weights.W2())
    ng, n1, n2 = g.nstates, w1.nstates, w2.nstates
    n = ng + n1 + n2
    ig, i1, i2 = slice(0, ng), slice(ng, ng + n1), slice(ng + n1, n)
    Dg = float(g.D[0, 0])
    A = np.zeros((n, n))
    B = np.zeros((n, 3))          # columns: Fmc, i, U
    C = np.zeros((3, n))          # rows: o, zu, e
    D = np.zeros((3, 3))
    # W2: i -> d
    A[i2, i2] = w2.A
    B[i2, 1:2] = w2.B
    # G: (U + d) -> Fm,  d = C2 x2 + D2 i
    A[ig, ig] = g.A
    A[ig, i2] = g.B @ w2.C
    B[ig, 1:2] = g.B * w2.D[0, 0]
    B[ig, 2:3] = g.B
    # e = Fmc - Fm = Fmc - Cg xg - Dg (U + d)
    Ce = np.zeros((1, n))
    Ce[:, ig] = -g.C
    Ce[:, i2] = -Dg * w2.C
    De = np.array([[1.0, -Dg * w2.D[0, 0], -Dg]])
    # W1: e -> o
    A[i1, :] += w1.B @ Ce
    A[i1, i1] += w1.A
    B[i1, :] = w1.B @ De
    C[0:1, :] = w1.D[0, 0] * Ce
    C[0:1, i1] += w1.C
    D[0:1, :] = w1.D[0, 0] * De
    # zu = rho U
    D[1, 2] = rho
    # measurement
    C[2:3, :] = Ce
    D[2:3, :] = De
    return ct.ss(A, B, C, D, inputs=['Fmc', 'i', 'U'], outputs=['o', 'zu', 'e'],
                 name='P')
