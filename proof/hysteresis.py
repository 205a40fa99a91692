"""Rate-independent hysteresis laws of the reference device, and the paper's slopes.

Three laws, all evaluated on the sequence of input values only (rate independence):

- :class:`PrandtlIshlinskii`: a weighted sum of play (backlash) operators
  (Krasnosel'skii & Pokrovskii 1989; Kuhnen 2003), ``psi_h = sum_i w_i P_{r_i}[U]``;
- :class:`BoucWen`: ``psi_h = dp (U - h)``, ``dh/dt = A U' - beta |U'| h - gamma U' |h|``
  (Bouc 1971, Wen 1976; the form used by Rakotondrabe's group), integrated in closed form
  along each monotonic run of ``U`` (for a fixed sign of ``h`` the law is linear in ``h``);
- :func:`quadrilateral_slopes`: the paper's quadrilateral approximation (Eq. 9-10) of a
  loop, each full branch fitted by two joined straight lines (minimal slope after the
  reversal, maximal slope before the next one).

:func:`calibrate_pi` and :func:`calibrate_bouc_wen` choose the law's parameters so that a
0.1 Hz, +-50 V sine gives the wanted alpha_o and alpha_e (m/V).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.optimize


def monotone_runs(u: np.ndarray) -> list[tuple[int, int, int]]:
    """Monotonic runs of ``u`` as ``(start, stop, direction)``, ``u[start-1]`` the run's
    starting value (the previous reversal or the first sample), ``direction`` +1 or -1.

    Samples that do not move belong to the run they are in; the first sample forms a run
    of its own with direction 0.
    """
    u = np.asarray(u, dtype=float)
    d = np.sign(np.diff(u))
    runs = [(0, 1, 0)]
    if u.size < 2:
        return runs
    nz = np.flatnonzero(d)
    if nz.size == 0:
        return [(0, u.size, 0)]
    # carry the last non-zero direction over flat samples
    filled = d.copy()
    idx = np.where(d != 0, np.arange(d.size), 0)
    np.maximum.accumulate(idx, out=idx)
    filled = d[idx]
    filled[:nz[0]] = d[nz[0]]
    change = np.flatnonzero(np.diff(filled)) + 1
    bounds = np.concatenate([[0], change, [d.size]])
    for s, e in zip(bounds[:-1], bounds[1:]):
        runs.append((int(s) + 1, int(e) + 1, int(filled[s])))
    return runs


@dataclass
class PrandtlIshlinskii:
    """Prandtl-Ishlinskii hysteresis: weighted play operators.

    Parameters
    ----------
    thresholds : array
        Play radii ``r_i >= 0`` (V); ``r_0 = 0`` gives the purely elastic part.
    weights : array
        Weight of each play operator (m/V).
    offset : float
        Output offset (m).

    Notes
    -----
    Play operator: ``y = max(U - r, min(U + r, y_prev))``, started at ``y = 0`` (the
    virgin state at U = 0). Along a monotonically increasing run from ``y0`` it is
    ``max(y0, U - r)``, along a decreasing one ``min(y0, U + r)``: evaluated run by run,
    vectorized over the samples of the run and the operators.
    """

    thresholds: np.ndarray
    weights: np.ndarray
    offset: float = 0.0
    state: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        self.thresholds = np.asarray(self.thresholds, dtype=float)
        self.weights = np.asarray(self.weights, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Back to the virgin state (every play at 0)."""
        self.state = np.zeros_like(self.thresholds)

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Deflection (m) for the input sequence ``u`` (V), continuing from the state."""
        u = np.asarray(u, dtype=float)
        out = np.empty(u.size)
        r = self.thresholds
        y = self.state
        for s, e, direction in monotone_runs(u):
            seg = u[s:e]
            if direction >= 0:
                ys = np.maximum(y[None, :], seg[:, None] - r[None, :])
                if direction == 0:
                    ys = np.minimum(ys, seg[:, None] + r[None, :])
            else:
                ys = np.minimum(y[None, :], seg[:, None] + r[None, :])
            out[s:e] = ys @ self.weights
            y = ys[-1]
        self.state = y.copy()
        return out + self.offset


@dataclass
class BoucWen:
    """Bouc-Wen hysteresis ``psi_h = dp (U - h)``.

    Parameters
    ----------
    dp : float
        Piezoelectric gain (m/V).
    A : float
        Initial ``dh/dU`` after a reversal (dimensionless).
    beta, gamma : float
        Saturation and asymmetry of the loop (1/V), ``|gamma| <= beta``.

    Notes
    -----
    Along a run of direction ``s = sign(U')``, ``dh/dU = A - c h`` with
    ``c = s beta + sign(h) gamma``: exponential in ``U`` while ``h`` keeps its sign, with
    at most one sign change per run (``dh/dU = A > 0`` at ``h = 0``) found in closed form.
    """

    dp: float
    A: float
    beta: float
    gamma: float
    h: float = 0.0

    def reset(self) -> None:
        self.h = 0.0

    @staticmethod
    def _branch(h0: float, du: np.ndarray, A: float, c: float) -> np.ndarray:
        if abs(c) < 1e-300:
            return h0 + A * du
        hinf = A / c
        return hinf + (h0 - hinf) * np.exp(-c * du)

    def _run(self, h0: float, u0: float, seg: np.ndarray, s: int) -> np.ndarray:
        A, beta, gamma = self.A, self.beta, self.gamma
        du = np.abs(seg - u0)           # travelled input, V
        sigma = 1.0 if h0 > 0 else (-1.0 if h0 < 0 else float(s))
        # in units of travelled |U|: dh/d|U| = s (A - s beta h - gamma |h|) ... with U' sign s
        # dh/dU = A - s beta h - gamma |h|  =>  dh/d|U| = s A - beta h - s gamma |h|
        c = beta + s * gamma * sigma
        hinf = s * A / c if c != 0 else np.inf
        if c != 0:
            h = hinf + (h0 - hinf) * np.exp(-c * du)
        else:
            h = h0 + s * A * du
        if h0 != 0 and np.sign(h0) != s:
            # h moves towards 0 and may cross it: time (travel) of the crossing
            cross = h * sigma <= 0
            if np.any(cross):
                if c != 0:
                    ustar = np.log((h0 - hinf) / (-hinf)) / c
                else:
                    ustar = -h0 / (s * A)
                c2 = beta + gamma        # sign(h) = s after the crossing
                hinf2 = s * A / c2
                h2 = hinf2 * (1.0 - np.exp(-c2 * np.maximum(du - ustar, 0.0)))
                h = np.where(cross, h2, h)
        return h

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Deflection (m) for the input sequence ``u`` (V), continuing from the state."""
        u = np.asarray(u, dtype=float)
        out = np.empty(u.size)
        h = self.h
        u_prev = getattr(self, '_u_prev', 0.0)
        for s, e, direction in monotone_runs(u):
            seg = u[s:e]
            if direction == 0:
                # first sample: moves from the previous value
                d = np.sign(seg[0] - u_prev)
                hs = (self._run(h, u_prev, seg[:1], int(d)) if d != 0 else np.array([h]))
                hs = np.full(seg.size, hs[-1]) if seg.size > 1 else hs
            else:
                hs = self._run(h, u[s - 1], seg, direction)
            out[s:e] = self.dp * (seg - hs)
            h = float(hs[-1])
        self.h = h
        self._u_prev = float(u[-1]) if u.size else u_prev
        return out


@dataclass
class QuadFit:
    """Quadrilateral slopes (m/V): ``alpha_o = (M + m)/2``, ``alpha_e = (M - m)/2``."""

    alpha_m: float
    alpha_M: float

    @property
    def alpha_o(self) -> float:
        return 0.5 * (self.alpha_M + self.alpha_m)

    @property
    def alpha_e(self) -> float:
        return 0.5 * (self.alpha_M - self.alpha_m)


def _two_lines(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Continuous two-piece line through a branch (x from the reversal): slopes before
    and after the best breakpoint, and its residual."""
    best = (np.inf, 0.0, 0.0)
    x0, x1 = x.min(), x.max()
    for xb in np.linspace(x0 + 0.1 * (x1 - x0), x0 + 0.9 * (x1 - x0), 161):
        basis = np.column_stack([np.ones_like(x), x - x0, np.maximum(x - xb, 0.0)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        res = float(np.sum((basis @ coef - y) ** 2))
        if res < best[0]:
            best = (res, coef[1], coef[1] + coef[2])
    return best[1], best[2], best[0]


def quadrilateral_slopes(u: np.ndarray, y: np.ndarray, min_span: float = 0.8) -> QuadFit:
    """The paper's quadrilateral slopes of a (U, delta) loop (Eq. 9-10).

    Every monotonic branch spanning at least ``min_span`` of the input's range is fitted by
    two joined straight lines in the travelled input; the slopes are averaged over the
    branches.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    span = np.ptp(u)
    lows, highs = [], []
    for s, e, direction in monotone_runs(u):
        if direction == 0:
            continue
        s0 = s - 1
        seg_u, seg_y = u[s0:e], y[s0:e]
        if np.ptp(seg_u) < min_span * span:
            continue
        x = np.abs(seg_u - seg_u[0])
        yy = direction * (seg_y - seg_y[0])
        m, M, _ = _two_lines(x, yy)
        lows.append(m)
        highs.append(M)
    if not lows:
        raise ValueError('no full branch in the loop')
    return QuadFit(float(np.mean(lows)), float(np.mean(highs)))


def sine_loop(amplitude: float = 50.0, cycles: float = 2.25, points: int = 1000
              ) -> np.ndarray:
    """Input of a rate-independent loop: ``amplitude sin`` sampled ``points`` per cycle (V)."""
    n = int(round(cycles * points))
    return amplitude * np.sin(2 * np.pi * np.arange(n + 1) / points)


def pi_operator(alpha_o: float, alpha_e: float, amplitude: float = 50.0, n: int = 12,
                decay: float = 0.35, asymmetry: float = 0.0) -> PrandtlIshlinskii:
    """A Prandtl-Ishlinskii operator whose +-``amplitude`` loop has the given slopes.

    Thresholds ``r_i = i * 2 amplitude / n`` (i < n); weights ``w_0`` (elastic) and
    ``w_i = g * exp(-decay * i)`` for i > 0; ``w_0`` and ``g`` are solved so that the
    quadrilateral slopes of the loop are ``alpha_o``, ``alpha_e`` (m/V). ``asymmetry``
    skews the weights (0: symmetric density).
    """
    r = np.arange(n) * 2.0 * amplitude / n
    shape = np.exp(-decay * np.arange(n)) * (1.0 + asymmetry * np.linspace(-1, 1, n))
    shape[0] = 0.0
    u = sine_loop(amplitude)

    def slopes(w0: float, g: float) -> QuadFit:
        w = g * shape
        w[0] = w0
        op = PrandtlIshlinskii(r, w)
        return quadrilateral_slopes(u, op.apply(u))

    # the loop is linear in the weights: fit of the elastic part alone and of the plays
    f_el = slopes(1.0, 0.0)
    target_ratio = alpha_e / alpha_o

    def ratio_err(g):
        q = slopes(1.0, g)
        return q.alpha_e / q.alpha_o - target_ratio

    g = scipy.optimize.brentq(ratio_err, 1e-6, 50.0, xtol=1e-10)
    q = slopes(1.0, g)
    scale = alpha_o / q.alpha_o
    del f_el
    w = g * shape * scale
    w[0] = scale
    return PrandtlIshlinskii(r, w)


def calibrate_bouc_wen(alpha_o: float, alpha_e: float, amplitude: float = 50.0,
                       beta_over_gamma: float = 2.0, beta: float = 0.02) -> BoucWen:
    """Bouc-Wen ``(dp, A)`` with given ``beta`` (1/V) and ``gamma = beta/beta_over_gamma``
    so that the +-``amplitude`` loop has the quadrilateral slopes (m/V)."""
    gamma = beta / beta_over_gamma
    u = sine_loop(amplitude)

    def fit(A: float) -> QuadFit:
        bw = BoucWen(1.0, A, beta, gamma)
        return quadrilateral_slopes(u, bw.apply(u))

    target = alpha_e / alpha_o
    A = scipy.optimize.brentq(lambda A: fit(A).alpha_e / fit(A).alpha_o - target, 1e-4,
                              0.95, xtol=1e-10)
    q = fit(A)
    return BoucWen(alpha_o / q.alpha_o, A, beta, gamma)
