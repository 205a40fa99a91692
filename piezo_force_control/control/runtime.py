"""The one runtime force controller: ``voltage = ctrl.step(force_measured_N, reference_N)``.

Used by the ``controller`` node and the in-process simulation alike. It runs any discrete
SISO state-space controller (H-infinity design, the paper's K, a PI)::

    e_k = clamp(r_k, reference_min, max_force) - y_k
    u_k = C x_k + D e_k                     v_k = clamp(u_k, voltage_min, voltage_max)
    x_{k+1} = A x_k + B e_k + L (v_k - u_k)

Anti-windup (observer form, Åström & Wittenmark, *Computer-Controlled Systems*, 9.4):
while the voltage saturates, ``L (v_k - u_k)`` drives the controller state towards the
state consistent with the voltage actually applied, at the speed of the poles of
``A - L C``: the controller's slow modes moved to ``antiwindup_bandwidth`` Hz, its fast
modes kept (:func:`antiwindup_gain`; for a PI this is classic back-calculation with a
tracking time constant 1/(2 pi f)). Unsaturated, the term is
zero and the controller is exactly the linear design. Without it the slow mode of K
(pole at -0.3 rad/s, a leaky integrator with DC gain ~4e6 V/N) integrates the error for
as long as the voltage is limited, and the force overshoots once the limit releases.

Bumpless transfer (:meth:`ForceController.swap`, :meth:`reset`, resume after an invalid
sample): the new state is the one that (1) gives exactly the voltage that would have been
applied, ``C x + D e = v`` and (2) is as stationary as possible, min ||(A - I) x + B e||
(a least-squares problem with one equality constraint, solved with its KKT system), so
the voltage neither jumps at the swap nor drifts right after it. A swap requested from
another thread (a synthesis finished off the control path) takes effect at the next
:meth:`step`.

Limits are not part of a swap: :meth:`ForceController.set_limits` (voltage, reference,
safe voltage) and :meth:`ForceController.set_antiwindup` may be called from any thread and
are in force from the next sample, whatever the controller does then (step, hold, trip,
a swap pending); a swap only replaces the matrices, and the new matrices run under the
limits in force when the swap is applied (their anti-windup gain is recomputed for the
running anti-windup bandwidth if theirs differs).

A non-finite force sample never enters the state: the controller holds the last voltage
and counts it (``invalid_samples``); :meth:`hold` applies a chosen voltage (e.g. the safe
voltage after a sensor time-out) and the next valid sample resumes bumplessly.

The safety envelope (:meth:`ForceController.arm_trip`, armed by the controller node and the
in-process gripper): a measured force beyond ``±max_force`` trips the controller, latched:
from that sample on every :meth:`step` holds the safe voltage and the state is not
updated, until :meth:`ForceController.clear_trip` (the node: ``~/enable`` true). The
voltage limits are the kernel's clamp: no output ever leaves [voltage_min, voltage_max]; a
non-finite output (a broken design) trips as well. ``trip`` says why, at which force and
sample.

Speed: :meth:`step` is one call of a numba kernel (``@njit(cache=True)``) that does the
reference clamp, the NaN check, the output, the limits and the state update on three
packed arrays (few arguments: numba's dispatch cost grows with each one); the slow path
(swap, re-initialization, hold) is taken only when flagged. Without numba the same kernel
runs as pure Python. bench/bench_control.py measures the µs per step.
"""
from __future__ import annotations

import math
import threading
from typing import Any, Mapping

import numpy as np

__all__ = ['ForceController', 'bumpless_state', 'antiwindup_gain', 'runtime_options']

try:  # pragma: no cover - exercised through the backend switch
    from numba import njit
    _HAVE_NUMBA = True
except Exception:  # pragma: no cover
    _HAVE_NUMBA = False

# layout of the parameter/status vector shared with the kernel
P_VMIN, P_VMAX, P_RMIN, P_RMAX, P_AW = 0, 1, 2, 3, 4
P_V, P_U, P_R, P_SAT, P_RCLAMP, P_STEPS = 5, 6, 7, 8, 9, 10
P_SIZE = 11


def _step_python(M, x, p, y, r):
    """One sample. ``M = [[A, B, L], [C, D, 0]]`` ((n+1) x (n+2)), ``x`` = state and
    scratch (2n), ``p`` = limits and status (see P_*). Returns the voltage, or NaN for a
    non-finite measurement (state untouched)."""
    n = M.shape[0] - 1
    if math.isfinite(r):
        if r < p[2]:
            r = p[2]
            p[9] = 1.0
        elif r > p[3]:
            r = p[3]
            p[9] = 1.0
        else:
            p[9] = 0.0
        p[7] = r
    else:
        r = p[7]
    if not math.isfinite(y):
        return math.nan
    e = r - y
    u = M[n, n] * e
    for i in range(n):
        u += M[n, i] * x[i]
    v = u
    if v < p[0]:
        v = p[0]
    elif v > p[1]:
        v = p[1]
    corr = (v - u) * p[4]
    for i in range(n):
        acc = M[i, n] * e + M[i, n + 1] * corr
        for j in range(n):
            acc += M[i, j] * x[j]
        x[n + i] = acc
    for i in range(n):
        x[i] = x[n + i]
    p[5] = v
    p[6] = u
    p[8] = 1.0 if v != u else 0.0
    p[10] += 1.0
    return v


if _HAVE_NUMBA:
    _step_numba = njit(cache=True)(_step_python)
else:  # pragma: no cover
    _step_numba = None


def antiwindup_gain(A: np.ndarray, C: np.ndarray, dt: float, bandwidth_hz: float
                    ) -> np.ndarray:
    """L for the observer-form anti-windup: eig(A - L C) = eig(A) with every mode slower
    than ``bandwidth_hz`` moved to that speed (spread by 1.5x), faster modes kept.

    Only the slow modes (the integrator or leaky integrator that winds up) are
    conditioned; moving the fast modes (the roll-off and notch dynamics) as well, or
    placing everything slowly, produced limit cycles between the two voltage limits in
    the saturation test (measured). Returns zeros if placement fails (unobservable mode).
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    eig = np.linalg.eigvals(A)
    radius = math.exp(-2 * math.pi * bandwidth_hz * dt)
    slow = np.abs(eig) > radius
    if not np.any(slow):
        return np.zeros(n)
    target = eig.astype(complex).copy()
    rates = 2 * math.pi * bandwidth_hz * 1.5 ** np.arange(int(np.sum(slow)))
    target[slow] = np.exp(-rates * dt)
    if n == 1:
        c = float(C[0])
        return np.array([(A[0, 0] - target[0].real) / c]) if c != 0 else np.zeros(1)
    L = _ackermann_observer_gain(A, C, target)
    if L is None:               # ill-conditioned: scipy's robust placement (1.3 s import)
        try:
            from scipy.signal import place_poles
            gain = place_poles(A.T, C.reshape(-1, 1), target).gain_matrix
            L = np.asarray(gain, float).reshape(-1)
        except Exception:
            return np.zeros(n)
    if not np.all(np.abs(np.linalg.eigvals(A - np.outer(L, C))) < 1.0):
        return np.zeros(n)
    return L


def _ackermann_observer_gain(A: np.ndarray, C: np.ndarray, target: np.ndarray
                             ) -> np.ndarray | None:
    """L with eig(A - L C) = ``target`` for one output (Ackermann's formula on the dual
    system: L = p(A) O^-1 e_n, O the observability matrix, p the target polynomial), or
    None when O is ill-conditioned or the placed poles miss ``target`` by more than 1e-6
    (then :func:`antiwindup_gain` falls back to scipy's ``place_poles``). Numpy only: the
    controller node starts without importing scipy.signal."""
    n = A.shape[0]
    c = np.asarray(C, float).reshape(1, -1)
    rows = [c]
    for _ in range(n - 1):
        rows.append(rows[-1] @ A)
    O = np.vstack(rows)
    if np.linalg.cond(O) > 1e10:
        return None
    coeffs = np.real(np.poly(target))
    pA = np.zeros_like(A)
    for a in coeffs:                          # Horner: p(A) = A^n + a1 A^(n-1) + ...
        pA = pA @ A + a * np.eye(n)
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    L = pA @ np.linalg.solve(O, e_n)
    placed = np.sort_complex(np.linalg.eigvals(A - np.outer(L, c)))
    if not np.allclose(placed, np.sort_complex(np.asarray(target, complex)), atol=1e-6):
        return None
    return L


def bumpless_state(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float, error: float,
                   voltage: float) -> np.ndarray:
    """State x with ``C x + D error = voltage`` and least ||(A - I) x + B error||.

    Solves the KKT system of the equality-constrained least-squares problem (lstsq, so
    a singular A - I, e.g. the integrator of a PI, is fine).
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    M = A - np.eye(n)
    b = B * error
    kkt = np.zeros((n + 1, n + 1))
    kkt[:n, :n] = 2.0 * M.T @ M
    kkt[:n, n] = C
    kkt[n, :n] = C
    rhs = np.concatenate([-2.0 * M.T @ b, [voltage - D * error]])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    return np.ascontiguousarray(sol[:n])


class _Matrices:
    """Contiguous float arrays of one discrete controller (+ its anti-windup gain)."""

    def __init__(self, A, B, C, D, dt: float, bandwidth_hz: float):
        A = np.atleast_2d(np.asarray(A, float))
        n = A.shape[0] if A.size else 0
        A = A.reshape(n, n)
        B = np.asarray(B, float).reshape(-1)[:n] if n else np.zeros(0)
        C = np.asarray(C, float).reshape(-1)[:n] if n else np.zeros(0)
        D = float(np.asarray(D, float).reshape(-1)[0])
        if B.shape != (n,) or C.shape != (n,):
            raise ValueError('controller must be SISO: B (n x 1), C (1 x n)')
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C))
                and math.isfinite(D)):
            raise ValueError('controller matrices must be finite')
        if n and not np.all(np.abs(np.linalg.eigvals(A)) <= 1.0 + 1e-9):
            raise ValueError('controller is unstable (|eig(A)| > 1)')
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f'dt must be > 0, got {dt!r}')
        self.A = np.ascontiguousarray(A)
        self.B = np.ascontiguousarray(B)
        self.C = np.ascontiguousarray(C)
        self.D = D
        self.dt = float(dt)
        self.n = n
        self.bandwidth = float(bandwidth_hz)
        self.L = np.ascontiguousarray(antiwindup_gain(self.A, self.C, dt, bandwidth_hz))
        M = np.zeros((n + 1, n + 2))
        M[:n, :n] = self.A
        M[:n, n] = self.B
        M[:n, n + 1] = self.L
        M[n, :n] = self.C
        M[n, n] = self.D
        self.M = M

    def with_bandwidth(self, bandwidth_hz: float) -> '_Matrices':
        """These matrices with the anti-windup gain of ``bandwidth_hz`` (self if equal)."""
        if float(bandwidth_hz) == self.bandwidth:
            return self
        return _Matrices(self.A, self.B, self.C, self.D, self.dt, bandwidth_hz)


class ForceController:
    """Discrete SISO force controller with limits, anti-windup and bumpless swaps.

    Parameters
    ----------
    A, B, C, D : array_like
        Discrete controller from e = r - y (N) to u (V): n x n, n x 1, 1 x n, 1 x 1.
    dt : float
        Sample period (s); the controller is only valid at this rate.
    voltage_min, voltage_max : float
        Amplifier limits (V).
    reference_min, max_force : float
        Reference clamp (N); ``max_force`` protects fragile objects.
    antiwindup : bool
        Observer-form anti-windup on the voltage limits.
    antiwindup_bandwidth : float
        Hz, speed of the state correction while saturated.
    safe_voltage : float
        Voltage for :meth:`hold` without an argument (sensor invalid).
    backend : {'auto', 'numba', 'python'}
    """

    def __init__(self, A, B, C, D, dt: float, *, voltage_min: float = -100.0,
                 voltage_max: float = 100.0, reference_min: float = 0.0,
                 max_force: float = 0.02, antiwindup: bool = True,
                 antiwindup_bandwidth: float = 100.0, safe_voltage: float = 0.0,
                 name: str = 'controller', backend: str = 'auto'):
        self.name = name
        self.antiwindup_bandwidth = float(antiwindup_bandwidth)
        self._m = _Matrices(A, B, C, D, dt, self.antiwindup_bandwidth)
        self._M = self._m.M
        self._x = np.zeros(2 * self._m.n)
        self._p = np.zeros(P_SIZE)
        self._swap_lock = threading.Lock()      # pending swap, limits, the slow flag
        self.trip: dict[str, Any] | None = None
        self.trip_armed = False
        self._trip_level = math.inf             # N; -1 once tripped (every sample holds)
        #: limit changes made (:meth:`set_limits`, :meth:`set_antiwindup`)
        self.limit_changes = -1                 # the constructor's own set_limits: 0
        self.antiwindup = bool(antiwindup)
        self.set_limits(voltage_min, voltage_max, reference_min, max_force, safe_voltage)
        if backend == 'auto':
            backend = 'numba' if _HAVE_NUMBA else 'python'
        if backend == 'numba' and not _HAVE_NUMBA:
            raise ValueError('backend numba requested but numba is not importable')
        if backend not in ('numba', 'python'):
            raise ValueError(f"backend must be 'auto', 'numba' or 'python', got {backend!r}")
        self.backend = backend
        self._kernel = _step_numba if backend == 'numba' else _step_python
        self._pending: tuple | None = None      # (matrices, name)
        self._init_target: float | None = None  # bumpless (re)initialization pending
        self._slow = False                      # next step takes the slow path
        self.invalid_samples = 0                # non-finite force samples seen
        self.holding = False
        self.swaps = 0
        #: ``trip`` is None, or why the controller tripped: ``reason``, ``force_N``,
        #: ``sample``

    # --- status (kept in the kernel's vector) ---------------------------------------
    @property
    def antiwindup(self) -> bool:
        """Anti-windup on (observer form)."""
        return bool(self._p[P_AW])

    @antiwindup.setter
    def antiwindup(self, value: bool) -> None:
        self._p[P_AW] = 1.0 if value else 0.0

    @property
    def voltage(self) -> float:
        """Last voltage returned (V)."""
        return float(self._p[P_V])

    @property
    def unsaturated_voltage(self) -> float:
        """Controller output before the voltage clamp at the last step (V)."""
        return float(self._p[P_U])

    @property
    def reference(self) -> float:
        """Last reference after the clamp (N)."""
        return float(self._p[P_R])

    @property
    def saturated(self) -> bool:
        """The last voltage was clamped."""
        return bool(self._p[P_SAT])

    @property
    def reference_clamped(self) -> bool:
        """The last reference was outside [reference_min, max_force]."""
        return bool(self._p[P_RCLAMP])

    @property
    def n_steps(self) -> int:
        """Samples processed (steps and holds)."""
        return int(self._p[P_STEPS])

    # --- construction helpers -------------------------------------------------------
    @classmethod
    def from_statespace(cls, K, **kwargs) -> 'ForceController':
        """From a discrete python-control StateSpace (``K.dt`` = sample period)."""
        if not K.dt or K.dt is True:
            raise ValueError('controller must be discrete with a numeric dt')
        return cls(K.A, K.B, K.C, K.D, float(K.dt), **kwargs)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], **kwargs) -> 'ForceController':
        """From :meth:`to_dict` output (plain numbers)."""
        opts = {k: data[k] for k in ('voltage_min', 'voltage_max', 'reference_min',
                                     'max_force', 'antiwindup', 'antiwindup_bandwidth',
                                     'safe_voltage', 'name') if k in data}
        opts.update(kwargs)
        return cls(data['A'], data['B'], data['C'], data['D'], data['dt'], **opts)

    def to_dict(self) -> dict[str, Any]:
        """Matrices and limits as plain numbers (JSON, params files)."""
        m = self._m
        return {'name': self.name, 'dt': m.dt, 'A': m.A.tolist(), 'B': m.B.tolist(),
                'C': m.C.tolist(), 'D': m.D, 'voltage_min': self.voltage_min,
                'voltage_max': self.voltage_max, 'reference_min': self.reference_min,
                'max_force': self.max_force, 'antiwindup': self.antiwindup,
                'antiwindup_bandwidth': self.antiwindup_bandwidth,
                'safe_voltage': self.safe_voltage}

    # --- configuration -------------------------------------------------------------
    def set_limits(self, voltage_min: float, voltage_max: float, reference_min: float,
                   max_force: float, safe_voltage: float | None = None) -> None:
        """Change the voltage (V) and reference (N) limits and the safe voltage (V).

        Safe from any thread: in force from the next sample on (step, hold, a trip,
        with or without a swap pending), never carried by a swap. The safe voltage is
        clamped into [voltage_min, voltage_max] (None: the current one, clamped).

        Raises
        ------
        ValueError
            A non-finite limit, voltage_max <= voltage_min or max_force <= reference_min
            (nothing changes).
        """
        values = [voltage_min, voltage_max, reference_min, max_force]
        if safe_voltage is not None:
            values.append(safe_voltage)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ValueError('limits must be finite numbers')
        if voltage_max <= voltage_min:
            raise ValueError('voltage_max must be > voltage_min')
        if max_force <= reference_min:
            raise ValueError('max_force must be > reference_min')
        vmin, vmax = float(voltage_min), float(voltage_max)
        rmin, fmax = float(reference_min), float(max_force)
        safe = getattr(self, 'safe_voltage', 0.0) if safe_voltage is None else safe_voltage
        safe = float(min(max(safe, vmin), vmax))
        with self._swap_lock:
            # one slice store and one attribute store each (atomic for the loop thread:
            # the numba kernel holds the GIL, hold() reads the tuple once)
            self._p[P_VMIN:P_RMAX + 1] = (vmin, vmax, rmin, fmax)
            self._limits = (vmin, vmax, rmin, fmax, safe)
            if self.trip is None:
                self._trip_level = fmax if self.trip_armed else math.inf
            self.limit_changes += 1

    @property
    def voltage_min(self) -> float:
        """Lowest voltage applied (V)."""
        return self._limits[0]

    @property
    def voltage_max(self) -> float:
        """Highest voltage applied (V)."""
        return self._limits[1]

    @property
    def reference_min(self) -> float:
        """Lowest reference accepted (N)."""
        return self._limits[2]

    @property
    def max_force(self) -> float:
        """Highest reference accepted and the safety envelope's trip level (N)."""
        return self._limits[3]

    @property
    def safe_voltage(self) -> float:
        """Voltage of :meth:`hold` without an argument and of a trip (V)."""
        return self._limits[4]

    @property
    def limits(self) -> dict[str, float]:
        """The limits in force: ``voltage_min``, ``voltage_max`` (V), ``reference_min``,
        ``max_force`` (N), ``safe_voltage`` (V)."""
        return dict(zip(('voltage_min', 'voltage_max', 'reference_min', 'max_force',
                         'safe_voltage'), self._limits))

    def set_antiwindup(self, enabled: bool, bandwidth_hz: float | None = None) -> None:
        """Anti-windup on or off and its bandwidth (Hz), from any thread: in force from
        the next sample (a new bandwidth re-places the gain of the running matrices,
        and of a pending swap's, through a bumpless swap of the same matrices)."""
        if bandwidth_hz is not None:
            bw = float(bandwidth_hz)
            if not (bw > 0 and math.isfinite(bw)):
                raise ValueError(f'antiwindup bandwidth must be > 0 Hz, got {bandwidth_hz!r}')
            if bw != self.antiwindup_bandwidth:
                with self._swap_lock:
                    self.antiwindup_bandwidth = bw
                    pending = self._pending
                    matrices, name = pending if pending is not None else (self._m, self.name)
                    self._pending = (matrices.with_bandwidth(bw), name)
                    self._slow = True
        self.antiwindup = bool(enabled)
        self.limit_changes += 1

    # --- the safety envelope --------------------------------------------------------
    def arm_trip(self, armed: bool = True) -> None:
        """Trip (latched, see the module docstring) when ``|force_measured| > max_force``."""
        with self._swap_lock:
            self.trip_armed = bool(armed)
            if self.trip is None:
                self._trip_level = self.max_force if armed else math.inf

    def clear_trip(self) -> bool:
        """Regulate again (bumplessly from the safe voltage held); False if not tripped."""
        if self.trip is None:
            return False
        with self._swap_lock:
            self.trip = None
            self._trip_level = self.max_force if self.trip_armed else math.inf
        return True

    def check_envelope(self, force_measured: float) -> bool:
        """Judge a sample that is not stepped (the safe voltage held: the grasp's idle,
        approach and release phases) by the armed envelope too: a finite force beyond
        ``max_force`` trips, latched, as in :meth:`step`. True if tripped (now or
        before)."""
        if self.trip is None and abs(force_measured) > self._trip_level:
            self._tripped_step(force_measured)
        return self.trip is not None

    def _tripped_step(self, force_measured: float) -> float:
        """A sample beyond the envelope (or after the trip): the safe voltage."""
        if self.trip is None:
            with self._swap_lock:
                self.trip = {'reason': f'|force| {abs(force_measured):.6g} N > max_force '
                                       f'{self.max_force:.6g} N: safe_voltage '
                                       f'{self.safe_voltage:g} V held',
                             'force_N': float(force_measured), 'sample': self.n_steps}
                self._trip_level = -1.0
        return self.hold()

    @property
    def dt(self) -> float:
        """Sample period (s)."""
        return self._m.dt

    @property
    def order(self) -> int:
        """Number of controller states."""
        return self._m.n

    @property
    def state(self) -> np.ndarray:
        """Copy of the controller state."""
        return self._x[:self._m.n].copy()

    @property
    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(A, B, C, D) of the running controller (copies)."""
        m = self._m
        return m.A.copy(), m.B.copy(), m.C.copy(), m.D

    @property
    def swap_pending(self) -> bool:
        return self._pending is not None

    # --- the loop ------------------------------------------------------------------
    def step(self, force_measured: float, reference: float) -> float:
        """One sample: measured force y_k (N) and reference r_k (N) → voltage u_k (V).

        A non-finite ``force_measured`` holds the last voltage (state untouched); a
        non-finite ``reference`` keeps the last reference. Tripped (or beyond an armed
        envelope): the safe voltage.
        """
        if not abs(force_measured) <= self._trip_level:    # beyond, tripped, or NaN
            if self.trip is not None or force_measured == force_measured:
                return self._tripped_step(force_measured)
        if self._slow:
            return self._step_slow(force_measured, reference)
        v = self._kernel(self._M, self._x, self._p, force_measured, reference)
        if v != v:
            if force_measured == force_measured and self.trip_armed:
                self.trip = {'reason': f'non-finite output for a finite force sample: '
                                       f'safe_voltage {self.safe_voltage:g} V held',
                             'force_N': float(force_measured), 'sample': self.n_steps - 1}
                self._trip_level = -1.0
                return self.hold()
            return self._invalid()
        return v

    def _step_slow(self, y: float, r: float) -> float:
        """Swap, bumpless (re)initialization or resume, then the normal step."""
        if not math.isfinite(y):
            self._kernel(self._m.M, self._x, self._p, y, r)     # reference bookkeeping
            return self._invalid()
        if math.isfinite(r):
            r_used = min(max(r, self.reference_min), self.max_force)
        else:
            r_used = self.reference
        e = r_used - y
        if self._pending is not None:
            self._apply_swap(e)
        if self._init_target is not None:
            m = self._m
            self._x[:m.n] = bumpless_state(m.A, m.B, m.C, m.D, e, self._init_target)
            self._init_target = None
        self.holding = False
        with self._swap_lock:          # a swap requested meanwhile keeps the slow path
            self._slow = self._pending is not None
        return self._kernel(self._m.M, self._x, self._p, y, r)

    def _invalid(self) -> float:
        self.invalid_samples += 1
        return self.hold(self.voltage)

    def hold(self, voltage: float | None = None) -> float:
        """Open-loop sample: apply ``voltage`` (default: the safe voltage), clamped.

        The state is not updated; the next valid :meth:`step` resumes bumplessly from the
        held voltage.
        """
        vmin, vmax, _, _, safe = self._limits
        v = safe if voltage is None else float(voltage)
        v = min(max(v, vmin), vmax)
        self._p[P_V] = v
        self._p[P_U] = v
        self._p[P_SAT] = 0.0
        self._p[P_STEPS] += 1.0
        self.holding = True
        self._init_target = v
        self._slow = True
        return v

    def reset(self, voltage: float | None = 0.0) -> None:
        """Forget the state. ``voltage``: the next step starts bumplessly from it
        (None: zero state, the controller's own output)."""
        self._x[:] = 0.0
        self._init_target = None if voltage is None else float(voltage)
        if voltage is not None:
            self._p[P_V] = float(voltage)
        self._p[P_SAT] = 0.0
        self.holding = False
        with self._swap_lock:
            self._slow = self._init_target is not None or self._pending is not None

    def swap(self, new: 'ForceController | Any', take_limits: bool = False,
             allow_rate_change: bool = False) -> None:
        """Switch to another controller's matrices at the next :meth:`step`, bumplessly.

        Safe to call from another thread than the one calling :meth:`step`. Only the
        matrices are swapped (a later swap request replaces a pending one); they run
        under the limits in force when the swap is applied, and with the anti-windup
        gain of the running anti-windup bandwidth.

        Parameters
        ----------
        new : ForceController or discrete StateSpace
            The controller to run from the next sample on.
        take_limits : bool
            Also adopt ``new``'s voltage/reference limits and safe voltage
            (ForceController only), at once (:meth:`set_limits`), not with the swap.
        allow_rate_change : bool
            Accept a different sample period (the caller then steps at the new rate).
        """
        if isinstance(new, ForceController):
            matrices, name = new._m, new.name
        else:
            if not new.dt or new.dt is True:
                raise ValueError('controller must be discrete with a numeric dt')
            matrices = _Matrices(new.A, new.B, new.C, new.D, float(new.dt),
                                 self.antiwindup_bandwidth)
            name = getattr(new, 'name', '') or self.name
        if not allow_rate_change and abs(matrices.dt - self._m.dt) > 1e-9 * self._m.dt:
            raise ValueError(f'new controller has dt {matrices.dt:g} s, the running one '
                             f'{self._m.dt:g} s (pass allow_rate_change=True)')
        if take_limits and isinstance(new, ForceController):
            self.set_limits(new.voltage_min, new.voltage_max, new.reference_min,
                            new.max_force, new.safe_voltage)
        matrices = matrices.with_bandwidth(self.antiwindup_bandwidth)
        with self._swap_lock:
            if matrices.bandwidth != self.antiwindup_bandwidth:    # changed meanwhile
                matrices = matrices.with_bandwidth(self.antiwindup_bandwidth)
            self._pending = (matrices, name)
            self._slow = True

    def _apply_swap(self, e: float) -> None:
        with self._swap_lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        new, name = pending
        old = self._m
        vmin, vmax = self._limits[0], self._limits[1]
        if self._init_target is not None:
            target = self._init_target
        else:
            # the voltage the old controller would apply now
            u = old.D * e + (float(old.C @ self._x[:old.n]) if old.n else 0.0)
            target = u
        self._m = new
        self._M = new.M
        self._x = np.zeros(2 * new.n)
        self._init_target = min(max(target, vmin), vmax)
        self.name = name
        self.swaps += 1

    def simulate(self, force: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Run :meth:`step` over arrays (open loop on recorded forces); returns volts."""
        force = np.asarray(force, float)
        reference = np.broadcast_to(np.asarray(reference, float), force.shape)
        return np.array([self.step(y, r) for y, r in zip(force, reference)])


def runtime_options(params: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """The :class:`ForceController` options of resolved controller parameters: voltage and
    reference limits (V, N), anti-windup, safe voltage (V)."""
    p = params
    return dict(voltage_min=p['voltage_min'], voltage_max=p['voltage_max'],
                reference_min=p['reference_min'], max_force=p['max_force'],
                antiwindup=p['antiwindup.enabled'],
                antiwindup_bandwidth=p['antiwindup.bandwidth'],
                safe_voltage=p['safe_voltage'], name=kind)
