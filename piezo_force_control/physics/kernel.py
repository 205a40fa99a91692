"""The one simulation kernel: every enabled block, one sample period per call.

Compiled with numba so that the batch simulation (``simulate``), the in-process closed
loop and the ``cantilever`` node all run this same code: the node calls it one sample at
a time, the batch path in one loop. Coefficients come packed from
:class:`~piezo_force_control.physics.plant.CantileverPlant`; the layouts below are the
contract between the two.

Per sample period, with the voltage u_k held (zero-order hold) over [t_k, t_k + T):
delay -> amplifier (limits, bandwidth, slew) -> Bouc-Wen hysteresis (exact in U) ->
creep (exact) -> thermal gain -> cantilever modes + micro-object (exact ZOH, in contact
or free) -> unilateral contact switching -> acquisition latency (the state at
t_k - latency, exact) -> sensors (filter, offset, noise, resolution).
The measurement at t_k is taken just before u_k is applied.

``sub`` holds 8 matrices: the free and contact (phi, gamma) over a touch sub-step
(``sub[0:4]``) and over the period less the acquisition latency (``sub[4:8]``).
"""
from __future__ import annotations

import math

import numba
import numpy as np

# --- p: scalar coefficients ----------------------------------------------------------
P_T = 0            # sample period, s
P_DP = 1           # piezo gain dp, m/V
P_HYST_ON = 2
P_BW_ALPHA = 3
P_BW_BETA = 4
P_BW_GAMMA = 5
P_CREEP_N = 6      # number of creep terms (<= 4)
P_CREEP_DECAY = 7  # 4 slots: exp(-T/tau_i)
P_CREEP_GAIN = 11  # 4 slots: k_i (1 - exp(-T/tau_i))
P_THERM_ON = 15
P_THERM_AMP = 16
P_THERM_TAU = 17
P_AMP_ON = 18
P_VMIN = 19
P_VMAX = 20
P_AMP_ALPHA = 21   # exp(-2 pi f T)
P_SLEW_STEP = 22   # slew rate * T, V
P_OBJ_PRESENT = 23
P_GAP = 24
P_KE = 25
P_CN_ON = 26
P_CN_EXP = 27
P_CN_CREF = 28
P_SD_ON = 29
P_F_ALPHA = 30
P_D_ALPHA = 31
P_F_DRIFT = 32     # N per sample
P_D_DRIFT = 33     # m per sample
P_F_NOISE = 34
P_F_RES = 35
P_D_NOISE = 36
P_D_RES = 37
P_DELAY_N = 38
P_SP = 39
P_SUBSTEPS = 40    # sub-steps of the sample in which the object is first touched
P_LAT_ON = 41      # 1.0: the sensors see the state at t_k - latency (sub[4:8])
P_SIZE = 42

# --- z: state ----------------------------------------------------------------------
Z_MECH = 0         # 4 slots: x1, v1, x2, v2 (modal deflections and rates)
Z_C = 4            # object compression, m
Z_CD = 5           # object compression rate, m/s
Z_H = 6            # Bouc-Wen state h, V
Z_UPREV = 7        # voltage applied over the last period, V
Z_CREEP = 8        # 4 slots, m
Z_UAMP = 12        # amplifier output state, V
Z_YF_F = 13        # force sensor filter state, N
Z_YF_D = 14        # deflection sensor filter state, m
Z_OFF_F = 15       # force sensor offset, N
Z_OFF_D = 16       # deflection sensor offset, m
Z_PSI = 17         # held static deflection psi, m
Z_FEXT = 18        # held external tip force, N
Z_QG = 19          # held finger position minus gap, m
Z_FNL = 20         # held contact-nonlinearity force, N
Z_CONTACT = 21     # 1.0 in contact
Z_FM = 22          # true manipulation force at the current time, N
Z_TIME = 23        # current time t_k, s
Z_DELAY_I = 24     # ring-buffer index
Z_LAT_D = 25       # deflection at t_k - latency, m
Z_LAT_F = 26       # manipulation force at t_k - latency, N
Z_SIZE = 27

# --- out: one column per sample ----------------------------------------------------------
O_FORCE = 0        # measured force, N
O_DEFL = 1         # measured deflection, m
O_FORCE_TRUE = 2   # true manipulation force Fm, N
O_DEFL_TRUE = 3    # true deflection delta, m
O_CONTACT = 4      # 1.0 in contact
O_VOLTAGE = 5      # voltage applied over the period before this sample, V
O_PSI = 6          # static deflection psi(U) held over that period, m
O_SIZE = 7


@numba.njit(cache=True, inline='always')
def bouc_wen_update(h, u0, u1, alpha, beta, gamma):
    """Exact Bouc-Wen state after a monotonic voltage move from u0 to u1 (V).

    Along a monotonic move, dh/dv = s alpha - (beta + gamma s sign(h)) h with v = |u - u0|
    and s the direction: exponential in v, with at most one sign change of h.
    """
    du = u1 - u0
    if du == 0.0:
        return h
    s = 1.0 if du > 0.0 else -1.0
    v = abs(du)
    for _ in range(2):
        sign_h = 1.0 if (h > 0.0 or (h == 0.0 and s > 0.0)) else -1.0
        kappa = beta + gamma * s * sign_h
        if kappa <= 1e-300:
            h_new = h + s * alpha * v
            if h_new * h < 0.0 and h != 0.0:
                used = abs(h) / max(abs(alpha), 1e-300)
                v -= used
                h = 0.0
                continue
            return h_new
        h_inf = s * alpha / kappa
        h_new = h_inf + (h - h_inf) * math.exp(-kappa * v)
        if h != 0.0 and h_new * h < 0.0 and h_inf * h < 0.0:
            # crosses zero at v* where h(v*) = 0; continue from there with the other kappa
            v_star = math.log((h_inf - h) / h_inf) / kappa
            v -= v_star
            h = 0.0
            if v <= 0.0:
                return 0.0
            continue
        return h_new
    return h


@numba.njit(cache=True, inline='always')
def _quantize(y, res):
    if res > 0.0:
        return math.floor(y / res + 0.5) * res
    return y


@numba.njit(cache=True, inline='always')
def measure(p, wv, z, noise_f, noise_d, out, k):
    """Fill column ``k`` of ``out`` with the measurement at the current time (updates the
    sensor states)."""
    if p[P_LAT_ON] > 0.5:
        delta = z[Z_LAT_D]
        fm = z[Z_LAT_F]
    else:
        delta = wv[0] * z[Z_MECH] + wv[1] * z[Z_MECH + 2]
        fm = z[Z_FM]
    if p[P_SD_ON] > 0.5:
        af = p[P_F_ALPHA]
        ad = p[P_D_ALPHA]
        z[Z_YF_F] = af * z[Z_YF_F] + (1.0 - af) * fm
        z[Z_YF_D] = ad * z[Z_YF_D] + (1.0 - ad) * delta
        z[Z_OFF_F] += p[P_F_DRIFT]
        z[Z_OFF_D] += p[P_D_DRIFT]
        yf = z[Z_YF_F] + z[Z_OFF_F]
        yd = z[Z_YF_D] + z[Z_OFF_D]
    else:
        yf = fm
        yd = delta
    out[O_FORCE, k] = _quantize(yf + p[P_F_NOISE] * noise_f, p[P_F_RES])
    out[O_DEFL, k] = _quantize(yd + p[P_D_NOISE] * noise_d, p[P_D_RES])
    out[O_FORCE_TRUE, k] = z[Z_FM]
    out[O_DEFL_TRUE, k] = wv[0] * z[Z_MECH] + wv[1] * z[Z_MECH + 2]
    out[O_CONTACT, k] = z[Z_CONTACT]
    out[O_VOLTAGE, k] = z[Z_UPREV]
    out[O_PSI, k] = z[Z_PSI]


@numba.njit(cache=True, inline='always')
def contact_force(kz, ku, z, m):
    """Manipulation force in contact: Fm = kz . mech_state + ku . inputs (N)."""
    f = 0.0
    for j in range(4):
        f += kz[j] * z[Z_MECH + j] + ku[j] * m[4 + j]
    return f


@numba.njit(cache=True, inline='always')
def _zoh_row(phi, gam, work, r):
    """Row ``r`` of phi @ state + gam @ inputs (``work[0:4]``, ``work[4:8]``)."""
    acc = 0.0
    for j in range(4):
        acc += phi[r, j] * work[j] + gam[r, j] * work[4 + j]
    return acc


@numba.njit(cache=True, inline='always')
def _mech_step(phi, gam, work, z):
    for r in range(4):
        z[Z_MECH + r] = _zoh_row(phi, gam, work, r)


@numba.njit(cache=True, inline='always')
def _latent(sub, kz, ku, wv, z, work, contact, present):
    """The deflection and force at the end of the period less the acquisition latency
    (``sub[4:8]``), from the state at its start and the same held inputs, into
    ``Z_LAT_D``, ``Z_LAT_F``: the signals the sensors sample at the period's end. The
    contact mode is the period's start's (a touch inside that fraction is not split)."""
    base = 6 if contact else 4
    phi, gam = sub[base], sub[base + 1]
    x0 = _zoh_row(phi, gam, work, 0)
    x1 = _zoh_row(phi, gam, work, 1)
    x2 = _zoh_row(phi, gam, work, 2)
    x3 = _zoh_row(phi, gam, work, 3)
    z[Z_LAT_D] = wv[0] * x0 + wv[1] * x2
    f = 0.0
    if present and contact:
        f = (kz[0] * x0 + kz[1] * x1 + kz[2] * x2 + kz[3] * x3 + ku[0] * work[4]
             + ku[1] * work[5] + ku[2] * work[6] + ku[3] * work[7])
        if f < 0.0:
            f = 0.0
    z[Z_LAT_F] = f


@numba.njit(cache=True, inline='always')
def _touch_step(p, sub, phi_os, wv, z, work, c0, cd0):
    """The sample in which the object is first touched, in ``P_SUBSTEPS`` sub-steps.

    Detected at the end of a free step, a touch would otherwise start with the object
    already compressed by up to a sample's relative travel (at 10 kHz and 0.25 mm/s on
    the rigid object: up to 2.5 mN, not physical). Re-run from the state at t_k
    (``work[0:4]``, object ``c0``, ``cd0``) with the same held inputs, free until the
    sub-step at which the tip meets the object, in contact after it: the compression
    at the touch is then at most a sub-step's travel. Returns whether the sample ends
    in contact.
    """
    n = int(p[P_SUBSTEPS])
    qg = work[6]
    c, cd = c0, cd0
    contact = False
    for _ in range(n):
        if contact:
            _mech_step(sub[2], sub[3], work, z)
        else:
            _mech_step(sub[0], sub[1], work, z)
            c, cd = phi_os[0, 0] * c + phi_os[0, 1] * cd, phi_os[1, 0] * c + phi_os[1, 1] * cd
            delta = wv[0] * z[Z_MECH] + wv[1] * z[Z_MECH + 2]
            contact = delta + qg - c >= 0.0
        for j in range(4):
            work[j] = z[Z_MECH + j]
    if not contact:
        z[Z_C] = c
        z[Z_CD] = cd
    return contact


@numba.njit(cache=True, inline='always')
def advance(p, phi_f, gam_f, phi_c, gam_c, kz, ku, wv, phi_o, sub, phi_os, z, dbuf, work,
            u_cmd, q, fext):
    """Advance the state by one sample period with the voltage ``u_cmd`` (V) held.

    ``work`` is scratch space of 8 floats (no allocation per sample); ``sub`` (the free
    and contact phi, gamma) and ``phi_os`` (the object): a sub-step's, for the touch."""
    # transport delay (ring buffer of whole samples)
    n_delay = int(p[P_DELAY_N])
    if n_delay > 0:
        i = int(z[Z_DELAY_I])
        u_d = dbuf[i]
        dbuf[i] = u_cmd
        z[Z_DELAY_I] = (i + 1) % n_delay
    else:
        u_d = u_cmd
    # amplifier: limits always, then optional bandwidth and slew rate
    u_c = min(max(u_d, p[P_VMIN]), p[P_VMAX])
    if p[P_AMP_ON] > 0.5:
        target = z[Z_UAMP] + (1.0 - p[P_AMP_ALPHA]) * (u_c - z[Z_UAMP])
        step = target - z[Z_UAMP]
        lim = p[P_SLEW_STEP]
        step = min(max(step, -lim), lim)
        u = z[Z_UAMP] + step
    else:
        u = u_c
    z[Z_UAMP] = u
    # hysteresis, exact in U
    h = z[Z_H]
    if p[P_HYST_ON] > 0.5:
        h = bouc_wen_update(h, z[Z_UPREV], u, p[P_BW_ALPHA], p[P_BW_BETA], p[P_BW_GAMMA])
        z[Z_H] = h
    else:
        h = 0.0
    z[Z_UPREV] = u
    # creep, exact first-order terms (value at t_k held over the period)
    creep = 0.0
    for i in range(int(p[P_CREEP_N])):
        creep += z[Z_CREEP + i]
        z[Z_CREEP + i] = p[P_CREEP_DECAY + i] * z[Z_CREEP + i] + p[P_CREEP_GAIN + i] * u
    psi = p[P_DP] * (u - h) + creep
    if p[P_THERM_ON] > 0.5:
        psi *= 1.0 + p[P_THERM_AMP] * (1.0 - math.exp(-z[Z_TIME] / p[P_THERM_TAU]))
    qg = q - p[P_GAP]
    contact = z[Z_CONTACT] > 0.5
    # nonlinear contact stiffness: correction force held over the period
    fnl = 0.0
    if contact and p[P_CN_ON] > 0.5:
        c = max(z[Z_C], 0.0)
        fnl = p[P_KE] * c * ((c / p[P_CN_CREF]) ** (p[P_CN_EXP] - 1.0) - 1.0)
    # work[0:4]: mechanical state before the step, work[4:8]: inputs held over it
    for j in range(4):
        work[j] = z[Z_MECH + j]
    work[4] = psi
    work[5] = fext
    work[6] = qg
    work[7] = fnl
    if p[P_LAT_ON] > 0.5:
        _latent(sub, kz, ku, wv, z, work, contact, p[P_OBJ_PRESENT] > 0.5)
    if contact:
        _mech_step(phi_c, gam_c, work, z)
    else:
        _mech_step(phi_f, gam_f, work, z)
    delta = wv[0] * z[Z_MECH] + wv[1] * z[Z_MECH + 2]
    delta_rate = wv[0] * z[Z_MECH + 1] + wv[1] * z[Z_MECH + 3]
    fm = 0.0
    if p[P_OBJ_PRESENT] > 0.5:
        if not contact:
            c0 = z[Z_C]
            cd0 = z[Z_CD]
            z[Z_C] = phi_o[0, 0] * c0 + phi_o[0, 1] * cd0
            z[Z_CD] = phi_o[1, 0] * c0 + phi_o[1, 1] * cd0
            contact = delta + qg - z[Z_C] >= 0.0
            if contact and p[P_SUBSTEPS] > 1.5:
                contact = _touch_step(p, sub, phi_os, wv, z, work, c0, cd0)
                delta = wv[0] * z[Z_MECH] + wv[1] * z[Z_MECH + 2]
                delta_rate = wv[0] * z[Z_MECH + 1] + wv[1] * z[Z_MECH + 3]
        if contact:
            z[Z_C] = delta + qg
            z[Z_CD] = delta_rate
            fm = contact_force(kz, ku, z, work)
            if fm < 0.0:          # an object cannot pull: contact is lost
                contact = False
                fm = 0.0
    z[Z_CONTACT] = 1.0 if contact else 0.0
    z[Z_FM] = fm
    z[Z_PSI] = psi
    z[Z_FEXT] = fext
    z[Z_QG] = qg
    z[Z_FNL] = fnl
    z[Z_TIME] += p[P_T]


@numba.njit(cache=True)
def run(p, phi_f, gam_f, phi_c, gam_c, kz, ku, wv, phi_o, sub, phi_os, z, dbuf, work, u_cmd,
        q, fext, noise_f, noise_d, out):
    """Advance ``len(u_cmd)`` periods; column ``k + 1`` of ``out`` (shape O_SIZE x n+1) is
    the measurement after period k."""
    for k in range(u_cmd.shape[0]):
        advance(p, phi_f, gam_f, phi_c, gam_c, kz, ku, wv, phi_o, sub, phi_os, z, dbuf, work,
                u_cmd[k], q[k], fext[k])
        measure(p, wv, z, noise_f[k], noise_d[k], out, k + 1)
