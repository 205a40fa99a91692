"""Controller order reduction (Section IV-C, Eq. 24) and fast-mode residualization.

Balanced truncation (:func:`balanced_truncation`, SLICOT AB09AD through
``control.balred``): the full-order controller (5) has two near pole-zero cancellations
(the W2 poles at -10 and -333 rad/s, Hankel singular values ~1e-2 and ~3e-5 against
~2e6 for the slow mode); truncating them gives the order-3 controller of Eq. 24 with a
frequency-response error below 1e-6. gamma and closed-loop stability are recomputed on
the generalized plant after reduction (:func:`reduce_controller`).

Fast modes (:func:`residualize_fast_modes`): a controller pole far beyond the loop's
Nyquist frequency (the gamma-optimal controller has one near -3e10 rad/s; a tiny effort
weight puts the roll-off near 1e6 rad/s) is an almost instantaneous mode at the loop
rate, but Tustin maps it next to z = -1 (a sign-alternating, barely damped mode) and ZOH
to z = 0 (one sample of delay). Before discretizing, such modes are split off in real
Schur form (block-diagonalized with a Sylvester equation) and *residualized*: replaced by
their DC contribution ``-C2 A22^-1 B2`` added to D (singular perturbation). This keeps
the DC gain (the static error) exactly and changes the frequency response only near the
removed poles. It cannot rescue a controller whose roll-off itself lies beyond Nyquist
(the notch at the plant resonance needs those poles): that is reported as a warning by
:mod:`.discretize`, and the cure is a larger effort weight or a faster loop.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.linalg

from ..errors import SynthesisError
from .synthesis import closed_loop_norm

__all__ = ['balanced_truncation', 'residualize_fast_modes', 'reduce_controller',
           'ReductionResult']


def balanced_truncation(K: ct.StateSpace, order: int, method: str = 'truncate'
                        ) -> tuple[ct.StateSpace, np.ndarray]:
    """Balanced truncation (or ``method='matchdc'``: balanced residualization) of ``K``.

    Returns
    -------
    (StateSpace, ndarray)
        Reduced controller (unchanged if ``order >= K.nstates``) and the Hankel singular
        values of the stable part of K.
    """
    if method not in ('truncate', 'matchdc'):
        raise ValueError(f"method must be 'truncate' or 'matchdc', got {method!r}")
    stable = bool(np.all(np.linalg.eigvals(K.A).real < 0))
    try:
        with np.errstate(invalid='ignore'), warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            hsv = np.asarray(ct.hankel_singular_values(K)) if stable else np.array([])
        hsv = np.nan_to_num(hsv, nan=0.0)      # tiny negative Gramian eigenvalues
    except Exception:  # pragma: no cover - numerical failure of the Gramians
        hsv = np.array([])
    if order >= K.nstates:
        return K, hsv
    try:
        Kr = ct.balred(K, order, method=method)
    except Exception as exc:
        raise SynthesisError(f'balanced reduction to order {order} failed: {exc}') from None
    Kr = ct.ss(Kr.A, Kr.B, Kr.C, Kr.D, inputs='e', outputs='U', name='K_reduced')
    return Kr, hsv


def residualize_fast_modes(K: ct.StateSpace, limit: float
                           ) -> tuple[ct.StateSpace, np.ndarray]:
    """Residualize the modes of ``K`` with |pole| > ``limit`` (rad/s), keeping K(0).

    Returns
    -------
    (StateSpace, ndarray)
        The controller without those modes, and the poles removed.
    """
    if K.nstates == 0:
        return K, np.array([])
    poles = np.linalg.eigvals(K.A)
    fast = np.abs(poles) > limit
    if not np.any(fast):
        return K, np.array([])
    if np.any(poles[fast].real >= 0):
        raise SynthesisError('controller has an unstable mode beyond the residualization '
                             f'limit ({limit:.3g} rad/s): cannot residualize it')
    T, Q, nslow = scipy.linalg.schur(np.asarray(K.A, float), output='real',
                                     sort=lambda re, im: abs(complex(re, im)) <= limit)
    B = Q.T @ np.asarray(K.B, float)
    C = np.asarray(K.C, float) @ Q
    D = np.asarray(K.D, float)
    s, f = slice(0, nslow), slice(nslow, K.nstates)
    A11, A12, A22 = T[s, s], T[s, f], T[f, f]
    # block-diagonalize: A11 X - X A22 + A12 = 0
    X = scipy.linalg.solve_sylvester(A11, -A22, -A12) if nslow else np.zeros((0, 0))
    B1 = B[s] - (X @ B[f] if nslow else 0.0)
    C2 = (C[:, s] @ X if nslow else 0.0) + C[:, f]
    D_new = D - C2 @ np.linalg.solve(A22, B[f])
    Kn = ct.ss(A11, B1, C[:, s], D_new, inputs=K.input_labels, outputs=K.output_labels,
               name=f'{K.name}_slow' if K.name else None)
    return Kn, poles[fast]


@dataclass
class ReductionResult:
    """Outcome of :func:`reduce_controller`.

    Attributes
    ----------
    controller : StateSpace
        Reduced controller (order ``order``).
    gamma : float
        ``||Fl(P, K_reduced)||_inf`` (inf if the loop is unstable).
    stable : bool
        Closed loop with the reduced controller stable on the generalized plant.
    hankel_singular_values : ndarray
        Of the full-order controller.
    max_relative_error : float
        max |K_r/K - 1| over 1e-2 .. 1e6 rad/s.
    """

    controller: ct.StateSpace
    gamma: float
    stable: bool
    hankel_singular_values: np.ndarray
    max_relative_error: float
    notes: list[str] = field(default_factory=list)

    @property
    def order(self) -> int:
        return self.controller.nstates


def _relative_error(K: ct.StateSpace, Kr: ct.StateSpace) -> float:
    w = np.logspace(-2, 6, 400)
    full = np.asarray(K(1j * w)).reshape(-1)
    red = np.asarray(Kr(1j * w)).reshape(-1)
    mag = np.abs(full)
    ok = mag > 1e-300
    return float(np.max(np.abs(red[ok] / full[ok] - 1.0))) if np.any(ok) else 0.0


def reduce_controller(P: ct.StateSpace, K: ct.StateSpace, order: int = 3,
                      method: str = 'truncate') -> ReductionResult:
    """Balanced reduction of ``K`` to ``order``, gamma and stability rechecked on ``P``.

    Raises
    ------
    SynthesisError
        The reduced controller destabilizes the loop.
    """
    Kr, hsv = balanced_truncation(K, order, method)
    gamma, stable, CL = closed_loop_norm(P, Kr)
    if not stable:
        worst = np.linalg.eigvals(CL.A)
        worst = worst[np.argmax(worst.real)]
        raise SynthesisError(f'the controller reduced to order {order} destabilizes the '
                             f'loop (closed-loop pole at {worst:.4g}); raise '
                             f'reduction.order')
    return ReductionResult(Kr, gamma, stable, hsv, _relative_error(K, Kr))
