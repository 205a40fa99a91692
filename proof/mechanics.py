"""The cantilever's mechanics (Eq. 2-6 of the paper), integrated in continuous time.

Modes: ``a_i x_i'' + b_i x_i' + x_i = p + sp (F_ext - Fm)``, ``p = psi``, deflection
``delta = sum_i w_i x_i`` (``w`` sums to 1: the first bending mode D(s) = 1/(a s^2+b s+1)
and, optionally, a lightly damped second one). Micro-object (Eq. 4-6): in contact, the
object is compressed by ``c = delta - gap`` and pushes back with
``Fm = me c'' + ce c' + f(c)``, ``f(c) = ke c`` (linear) or ``k_h c^1.5`` (Hertz); an
object cannot pull: contact is lost when ``Fm`` would be negative, the free surface then
relaxes with ``ce / ke`` and contact resumes when the tip reaches it again.

Integration: exact zero-order hold of the linear dynamics over internal steps ``h`` (the
input ``psi`` held over each), with the contact's nonlinear remainder
``f(c) - k_lin c`` held over the step (explicit), ``k_lin`` the tangent stiffness at the
reference compression. Free motion, and linear contact that is never lost, are linear
time-invariant: computed in modal form with ``scipy.signal.lfilter``; otherwise a loop
over the internal steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal


@dataclass
class MicroObject:
    """Micro-object of Eq. 4-5.

    Parameters
    ----------
    ke : float
        Linear stiffness (N/m); with ``hertz`` the tangent stiffness at ``c_ref``.
    ce : float
        Damping (N s/m).
    me : float
        Effective mass (kg).
    gap : float
        Distance from the tip at rest to the surface (m); negative: pre-pressed.
    hertz : bool
        Hertz contact ``f = k_h c^1.5`` with ``k_h = ke / (1.5 sqrt(c_ref))``.
    c_ref : float
        Compression (m) at which the Hertz contact's tangent stiffness is ``ke``.
    """

    ke: float = 4000.0
    ce: float = 0.2
    me: float = 1e-6
    gap: float = 0.0
    hertz: bool = False
    c_ref: float = 2e-6

    @property
    def k_hertz(self) -> float:
        """Hertz coefficient k_h (N/m^1.5)."""
        return self.ke / (1.5 * np.sqrt(self.c_ref))

    def elastic(self, c: float) -> float:
        """Elastic force (N) at compression ``c`` (m)."""
        if c <= 0:
            return 0.0
        return self.k_hertz * c ** 1.5 if self.hertz else self.ke * c


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


class Mechanics:
    """Modes and object.

    Parameters
    ----------
    sp : float
        Elastic constant (m/N).
    a, b : sequence of float
        Inertial (s^2) and viscous (s) parameters of each mode.
    w : sequence of float
        Share of each mode in the static deflection (sums to 1).
    obj : MicroObject or None
        Object in front of the tip.
    """

    def __init__(self, sp: float, a, b, w, obj: MicroObject | None = None):
        self.sp = float(sp)
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float)
        self.w = np.asarray(w, float)
        self.obj = obj
        n = self.a.size
        self.n = 2 * n
        # free: x' = A0 x + Bp p
        A0 = np.zeros((2 * n, 2 * n))
        Bp = np.zeros((2 * n, 1))
        for i in range(n):
            A0[2 * i, 2 * i + 1] = 1.0
            A0[2 * i + 1, 2 * i] = -1.0 / self.a[i]
            A0[2 * i + 1, 2 * i + 1] = -self.b[i] / self.a[i]
            Bp[2 * i + 1, 0] = 1.0 / self.a[i]
        self.A0, self.Bp = A0, Bp
        self.Cd = np.zeros(2 * n)
        self.Cd[0::2] = self.w
        self.Cv = np.zeros(2 * n)
        self.Cv[1::2] = self.w

    def contact_system(self, k_lin: float):
        """(A, B, Cf, Df) in contact: inputs [p, gap, F_nl]; Fm = Cf x + Df u."""
        o = self.obj
        S = float(np.sum(self.w / self.a))
        D = 1.0 + o.me * self.sp * S
        # R_i = (p - x_i - b_i v_i)/a_i;  Fm = (me sum w R + ce c' + k c - k gap + F_nl)/D
        n = self.a.size
        Cf = np.zeros(2 * n)
        for i in range(n):
            Cf[2 * i] = (-o.me * self.w[i] / self.a[i] + k_lin * self.w[i]) / D
            Cf[2 * i + 1] = (-o.me * self.w[i] * self.b[i] / self.a[i]
                             + o.ce * self.w[i]) / D
        Df = np.array([o.me * S, -k_lin, 1.0]) / D
        A = self.A0 - self.sp * self.Bp @ Cf[None, :]
        B = np.zeros((2 * n, 3))
        B[:, 0] = self.Bp[:, 0]
        B -= self.sp * self.Bp @ Df[None, :]
        return A, B, Cf, Df

    @staticmethod
    def _lti(A, B, C, D, u: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Outputs C x + D u of x' = A x + B u, x(0) = 0, u held over steps ``h``; output
        k is taken at t_k before u_k applies. Modal form, one complex lfilter per mode."""
        lam, V = np.linalg.eig(A)
        Vi = np.linalg.inv(V)
        Bm = Vi @ B                      # modal inputs
        Cm = C @ V                       # (outputs, modes)
        ed = np.exp(lam * h)
        gain = np.where(np.abs(lam) > 1e-300, (ed - 1.0) / np.where(lam == 0, 1, lam), h)
        drive = u @ Bm.T                 # (samples, modes)
        z = np.empty_like(drive)
        for j in range(lam.size):
            # z_{k+1} = ed z_k + gain drive_k; output at k uses z_k (before u_k)
            zz = scipy.signal.lfilter([0.0, gain[j]], [1.0, -ed[j]], drive[:, j])
            z[:, j] = zz
        y = np.real(z @ Cm.T)
        return y + u @ D.T, z

    def run(self, p: np.ndarray, h: float, f_ext: np.ndarray | None = None
            ) -> dict[str, np.ndarray]:
        """Deflection, velocity and manipulation force over internal steps ``h`` (s).

        ``p`` is psi (m) at each internal step, ``f_ext`` the tip load (N). Outputs at
        index k are the state at t_k, before ``p[k]`` applies.
        """
        p = np.asarray(p, float)
        if f_ext is not None:
            p = p + self.sp * np.asarray(f_ext, float)
        N = p.size
        if self.obj is None:
            C = np.vstack([self.Cd, self.Cv])
            y, _ = self._lti(self.A0, self.Bp, C, np.zeros((2, 1)), p[:, None], h)
            return {'deflection': y[:, 0], 'velocity': y[:, 1], 'force': np.zeros(N),
                    'contact': np.zeros(N, bool)}
        o = self.obj
        if not o.hertz:
            A, B, Cf, Df = self.contact_system(o.ke)
            u = np.column_stack([p, np.full(N, o.gap), np.zeros(N)])
            C = np.vstack([self.Cd, self.Cv, Cf])
            Dm = np.vstack([np.zeros(3), np.zeros(3), Df])
            y, _ = self._lti(A, B, C, Dm, u, h)
            if np.all(y[1:, 0] - o.gap > -1e-12) and np.all(y[1:, 2] > -1e-9) \
                    and o.gap <= 0:
                return {'deflection': y[:, 0], 'velocity': y[:, 1], 'force': y[:, 2],
                        'contact': np.ones(N, bool)}
        return self._loop(p, h)

    def _loop(self, p: np.ndarray, h: float) -> dict[str, np.ndarray]:
        o = self.obj
        k_lin = o.ke                       # tangent stiffness at c_ref (== ke)
        A, B, Cf, Df = self.contact_system(k_lin)
        Pc, Gc = _zoh(A, B, h)
        Pf, Gf = _zoh(self.A0, self.Bp, h)
        relax = np.exp(-h * o.ke / o.ce) if o.ce > 0 else 0.0
        N = p.size
        x = np.zeros(self.n)
        out_d = np.empty(N)
        out_v = np.empty(N)
        out_f = np.empty(N)
        out_c = np.zeros(N, bool)
        Cd, Cv = self.Cd, self.Cv
        surface = 0.0                      # free surface's compression, m
        gap = o.gap
        contact = -gap > 0
        for k in range(N):
            d = float(Cd @ x)
            v = float(Cv @ x)
            if contact:
                c = d - gap
                fnl = o.elastic(c) - k_lin * c if o.hertz else 0.0
                u = np.array([p[k], gap, fnl])
                fm = float(Cf @ x + Df @ u)
                if c <= 0 or fm < 0:
                    contact = False
                    surface = max(c, 0.0)
            else:
                surface *= relax
                if d - gap > surface:
                    contact = True
                    c = d - gap
                    fnl = o.elastic(c) - k_lin * c if o.hertz else 0.0
                    u = np.array([p[k], gap, fnl])
                    fm = max(float(Cf @ x + Df @ u), 0.0)
            out_d[k], out_v[k], out_c[k] = d, v, contact
            if contact:
                out_f[k] = fm
                x = Pc @ x + Gc @ u
            else:
                out_f[k] = 0.0
                x = Pf @ x + Gf[:, 0] * p[k]
        return {'deflection': out_d, 'velocity': out_v, 'force': out_f, 'contact': out_c}
