"""The one simulation kernel: every enabled block, one sample period per call.

Compiled with numba so that the batch simulation (``simulate``), the in-process closed
loop and the ``cantilever`` node all run this same code: the node calls it one sample at
a time, the batch path in one loop. Coefficients come packed from
:class:`~piezo_force_control.physics.plant.CantileverPlant`; the layouts below are the
contract between the two.

Per sample period, with the voltage u_k held (zero-order hold) over [t_k, t_k + T):
delay -> amplifier (limits, bandwidth, slew) -> hysteresis (Bouc-Wen or
Prandtl-Ishlinskii, exact in U) ->
creep (exact) -> thermal gain (:func:`actuate`, the front end) -> cantilever modes +
micro-object, and with the ``paired_finger`` block the finger's tip (exact ZOH, in contact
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

from .creep import MAX_TERMS as MAX_CREEP_TERMS
from .hysteresis import MAX_PLAY_OPERATORS

# --- p: scalar coefficients ----------------------------------------------------------
P_T = 0            # sample period, s
P_DP = 1           # piezo gain dp, m/V
P_HYST_ON = 2
P_BW_ALPHA = 3
P_BW_BETA = 4
P_BW_GAMMA = 5
P_CREEP_N = 6      # number of creep terms (<= MAX_CREEP_TERMS)
P_CREEP_DECAY = 7  # 8 slots: exp(-T/tau_i)
P_CREEP_GAIN = 15  # 8 slots: k_i (1 - exp(-T/tau_i))
P_THERM_ON = 23
P_THERM_AMP = 24
P_THERM_TAU = 25
P_AMP_ON = 26
P_VMIN = 27
P_VMAX = 28
P_AMP_ALPHA = 29   # exp(-2 pi f T)
P_SLEW_STEP = 30   # slew rate * T, V
P_OBJ_PRESENT = 31
P_GAP = 32
P_KE = 33
P_CN_ON = 34
P_CN_EXP = 35
P_CN_CREF = 36
P_SD_ON = 37
P_F_ALPHA = 38
P_D_ALPHA = 39
P_F_DRIFT = 40     # N per sample
P_D_DRIFT = 41     # m per sample
P_F_NOISE = 42
P_F_RES = 43
P_D_NOISE = 44
P_D_RES = 45
P_DELAY_N = 46
P_SP = 47
P_SUBSTEPS = 48    # sub-steps of the sample in which the object is first touched
P_LAT_ON = 49      # 1.0: the sensors see the state at t_k - latency (sub[4:8])
P_PAIRED = 50      # 1.0: the finger's tip is a mode of the state (paired_finger block)
P_THERM_DRIVE = 51  # 1.0: self-heating by the drive (theta in Z_THETA), 0.0: warm-up in t
P_THERM_DECAY = 52  # exp(-T / tau_thermal)
P_THERM_VREF = 53   # reference voltage of the self-heating, V
P_HYST_PI = 54      # 1.0: Prandtl-Ishlinskii hysteresis (play operators), 0.0: Bouc-Wen
P_PLAY_N = 55       # number of play operators (<= MAX_PLAY_OPERATORS)
P_PLAY_R = 56       # 12 slots: thresholds r_i, V
P_PLAY_W = 68       # 12 slots: weights w_i
P_SIZE = 80
assert P_CREEP_GAIN - P_CREEP_DECAY == P_THERM_ON - P_CREEP_GAIN == MAX_CREEP_TERMS
assert P_PLAY_W - P_PLAY_R == P_SIZE - P_PLAY_W == MAX_PLAY_OPERATORS

# --- z: state ----------------------------------------------------------------------
Z_MECH = 0         # 6 slots: x1, v1, x2, v2 (modal deflections and rates), y, y' (the
                   # paired finger's tip minus the gap, and its rate; unused unpaired)
Z_C = 6            # object compression, m
Z_CD = 7           # object compression rate, m/s
Z_H = 8            # hysteretic state h, V (psi = dp (U - h), either law)
Z_UPREV = 9        # voltage applied over the last period, V
Z_CREEP = 10       # 8 slots, m
Z_UAMP = 18        # amplifier output state, V
Z_YF_F = 19        # force sensor filter state, N
Z_YF_D = 20        # deflection sensor filter state, m
Z_OFF_F = 21       # force sensor offset, N
Z_OFF_D = 22       # deflection sensor offset, m
Z_PSI = 23         # held static deflection psi, m
Z_FEXT = 24        # held external tip force, N
Z_QG = 25          # held finger input minus gap (position, or paired: its psi), m
Z_FNL = 26         # held contact-nonlinearity force, N
Z_CONTACT = 27     # 1.0 in contact
Z_FM = 28          # true manipulation force at the current time, N
Z_TIME = 29        # current time t_k, s
Z_DELAY_I = 30     # ring-buffer index
Z_LAT_D = 31       # deflection at t_k - latency, m
Z_LAT_F = 32       # manipulation force at t_k - latency, N
Z_THETA = 33       # relative temperature of the self-heating, 1
Z_PLAY = 34        # 12 slots: the play operators' outputs F_ri[U], V
Z_SIZE = 46
assert Z_UAMP - Z_CREEP == MAX_CREEP_TERMS
assert Z_SIZE - Z_PLAY == MAX_PLAY_OPERATORS

# --- out: one column per sample ----------------------------------------------------------
O_FORCE = 0        # measured force, N
O_DEFL = 1         # measured deflection, m
O_FORCE_TRUE = 2   # true manipulation force Fm, N
O_DEFL_TRUE = 3    # true deflection delta, m
O_CONTACT = 4      # 1.0 in contact
O_VOLTAGE = 5      # voltage applied over the period before this sample, V
O_PSI = 6          # static deflection psi(U) held over that period, m
O_FINGER = 7       # finger tip position, m (paired: the simulated tip; else the input)
O_SIZE = 8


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
def play_update(p, z, u):
    """Prandtl-Ishlinskii: move every play operator to the voltage ``u`` (V), exact for
    any move (rate-independent); returns ``h = sum_i w_i (u - F_ri[u])`` (V)."""
    h = 0.0
    for i in range(int(p[P_PLAY_N])):
        r = p[P_PLAY_R + i]
        f = min(max(z[Z_PLAY + i], u - r), u + r)
        z[Z_PLAY + i] = f
        h += p[P_PLAY_W + i] * (u - f)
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
    out[O_FINGER, k] = (z[Z_MECH + 4] if p[P_PAIRED] > 0.5 else z[Z_QG]) + p[P_GAP]


#: offset of the held inputs in the ``work`` scratch (``work[0:W_IN]``: the state)
W_IN = 6
#: size of the ``work`` scratch: state slots + 4 inputs [psi, F_ext, finger - gap, F_nl]
W_SIZE = W_IN + 4


@numba.njit(cache=True, inline='always')
def contact_force(kz, ku, z, m):
    """Manipulation force in contact: Fm = kz . mech_state + ku . inputs (N)."""
    f = 0.0
    for j in range(4):          # (interleaved as the unpaired plant always summed)
        f += kz[j] * z[Z_MECH + j] + ku[j] * m[W_IN + j]
    for j in range(4, kz.shape[0]):
        f += kz[j] * z[Z_MECH + j]
    return f


@numba.njit(cache=True, inline='always')
def _zoh_row(phi, gam, work, r):
    """Row ``r`` of phi @ state + gam @ inputs (``work[0:ns]``, ``work[W_IN:W_IN+4]``)."""
    acc = 0.0
    for j in range(4):          # (interleaved as the unpaired plant always summed)
        acc += phi[r, j] * work[j] + gam[r, j] * work[W_IN + j]
    for j in range(4, phi.shape[0]):
        acc += phi[r, j] * work[j]
    return acc


@numba.njit(cache=True, inline='always')
def _mech_step(phi, gam, work, z):
    for r in range(phi.shape[0]):
        z[Z_MECH + r] = _zoh_row(phi, gam, work, r)


@numba.njit(cache=True, inline='always')
def _closure(p, wv, x, qg):
    """How far the tips have closed on the object (its compression when in contact), m:
    the deflection plus the finger (its simulated tip when paired, else the held input
    ``qg``); ``x`` holds the state from ``Z_MECH`` (the kernel state or a scratch)."""
    delta = wv[0] * x[0] + wv[1] * x[2]
    if p[P_PAIRED] > 0.5:
        return delta + x[4]
    return delta + qg


@numba.njit(cache=True, inline='always')
def _closure_rate(p, wv, x):
    """Rate of :func:`_closure`, m/s (the held finger input does not move)."""
    rate = wv[0] * x[1] + wv[1] * x[3]
    if p[P_PAIRED] > 0.5:
        return rate + x[5]
    return rate


@numba.njit(cache=True, inline='always')
def _latent(sub, kz, ku, wv, z, work, contact, present):
    """The deflection and force at the end of the period less the acquisition latency
    (``sub[4:8]``), from the state at its start and the same held inputs, into
    ``Z_LAT_D``, ``Z_LAT_F``: the signals the sensors sample at the period's end. The
    contact mode is the period's start's (a touch inside that fraction is not split)."""
    base = 6 if contact else 4
    phi, gam = sub[base], sub[base + 1]
    delta = 0.0
    f = 0.0
    for r in range(phi.shape[0]):
        x_r = _zoh_row(phi, gam, work, r)
        f += kz[r] * x_r
        if r == 0:
            delta += wv[0] * x_r
        elif r == 2:
            delta += wv[1] * x_r
    z[Z_LAT_D] = delta
    if present and contact:
        for j in range(4):
            f += ku[j] * work[W_IN + j]
        if f < 0.0:
            f = 0.0
    else:
        f = 0.0
    z[Z_LAT_F] = f


@numba.njit(cache=True, inline='always')
def _touch_step(p, sub, phi_os, wv, z, work, c0, cd0):
    """The sample in which the object is first touched, in ``P_SUBSTEPS`` sub-steps.

    Detected at the end of a free step, a touch would otherwise start with the object
    already compressed by up to a sample's relative travel (at 10 kHz and 0.25 mm/s on
    the rigid object: up to 2.5 mN, not physical). Re-run from the state at t_k
    (``work[0:ns]``, object ``c0``, ``cd0``) with the same held inputs, free until the
    sub-step at which the tip meets the object, in contact after it: the compression
    at the touch is then at most a sub-step's travel. Returns whether the sample ends
    in contact.
    """
    n = int(p[P_SUBSTEPS])
    qg = work[W_IN + 2]
    ns = sub[0].shape[0]
    c, cd = c0, cd0
    contact = False
    for _ in range(n):
        if contact:
            _mech_step(sub[2], sub[3], work, z)
        else:
            _mech_step(sub[0], sub[1], work, z)
            c, cd = phi_os[0, 0] * c + phi_os[0, 1] * cd, phi_os[1, 0] * c + phi_os[1, 1] * cd
            contact = _closure(p, wv, z[Z_MECH:], qg) - c >= 0.0
        for j in range(ns):
            work[j] = z[Z_MECH + j]
    if not contact:
        z[Z_C] = c
        z[Z_CD] = cd
    return contact


@numba.njit(cache=True, inline='always')
def actuate(p, z, dbuf, u_cmd):
    """The piezo's front end over one period with ``u_cmd`` (V) held: delay, amplifier,
    hysteresis, creep, thermal gain. Updates their states; returns the static deflection
    psi held over the period, m (the mechanics' input; the paired finger's whole step)."""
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
        if p[P_HYST_PI] > 0.5:
            h = play_update(p, z, u)
        else:
            h = bouc_wen_update(h, z[Z_UPREV], u, p[P_BW_ALPHA], p[P_BW_BETA],
                                p[P_BW_GAMMA])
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
        if p[P_THERM_DRIVE] > 0.5:
            # self-heating: the temperature at t_k held over the period, then moved on
            # exactly under the held drive
            theta = z[Z_THETA]
            psi *= 1.0 + p[P_THERM_AMP] * theta
            r = u / p[P_THERM_VREF]
            z[Z_THETA] = p[P_THERM_DECAY] * theta + (1.0 - p[P_THERM_DECAY]) * r * r
        else:
            psi *= 1.0 + p[P_THERM_AMP] * (1.0 - math.exp(-z[Z_TIME] / p[P_THERM_TAU]))
    return psi


@numba.njit(cache=True)
def actuate_only(p, z, dbuf, u_cmd):
    """One period of the front end alone (:func:`actuate`), the clock moved on: the
    paired finger, whose tip is a mode of the force cantilever's mechanics. Returns psi."""
    psi = actuate(p, z, dbuf, u_cmd)
    z[Z_PSI] = psi
    z[Z_TIME] += p[P_T]
    return psi


@numba.njit(cache=True, inline='always')
def _contact_correction(p, c):
    """The power law's force beyond the linear ``ke c`` at compression ``c`` (m), N, and
    its derivative in c, N/m."""
    if c <= 0.0:
        return 0.0, 0.0
    ke, e = p[P_KE], p[P_CN_EXP]
    ratio = (c / p[P_CN_CREF]) ** (e - 1.0)
    return ke * c * (ratio - 1.0), ke * (e * ratio - 1.0)


@numba.njit(cache=True, inline='always')
def _held_contact_correction(p, phi_c, gam_c, wv, work, c0, qg):
    """The contact correction force held over the period, N: the power law's at the
    period's mid compression, ``f = F((c0 + c1(f)) / 2)``, with the end compression
    ``c1`` affine in the held ``f`` through the contact ZOH (implicit: a stiff Hertz
    contact, whose stiffness grows with the compression, stays stable where a force held
    from the period's start, ``F(c0)``, rings up and diverges). Newton on the scalar
    equation, from ``F(c0)``; ``work`` holds the state and the other inputs, the
    correction's slot at 0."""
    # the end state with f = 0 (``work[W_IN + 3]`` is 0): rows 0, 2 and, paired, 4
    paired = p[P_PAIRED] > 0.5
    c_a = (wv[0] * _zoh_row(phi_c, gam_c, work, 0) + wv[1] * _zoh_row(phi_c, gam_c, work, 2)
           + (_zoh_row(phi_c, gam_c, work, 4) if paired else qg))
    c_b = wv[0] * gam_c[0, 3] + wv[1] * gam_c[2, 3] + (gam_c[4, 3] if paired else 0.0)
    f, _ = _contact_correction(p, c0)
    for _ in range(20):
        cm = 0.5 * (c0 + c_a + c_b * f)
        g, dg = _contact_correction(p, cm)
        r = f - g
        d = 1.0 - 0.5 * c_b * dg
        f_new = f - r / d if d > 1e-12 else g
        if abs(f_new - f) <= 1e-12 * (abs(f_new) + 1e-30):
            return f_new
        f = f_new
    return f


@numba.njit(cache=True, inline='always')
def advance(p, phi_f, gam_f, phi_c, gam_c, kz, ku, wv, phi_o, sub, phi_os, z, dbuf, work,
            u_cmd, q, fext):
    """Advance the state by one sample period with the voltage ``u_cmd`` (V) held.

    ``q`` (m) is the finger's position, or paired (``P_PAIRED``) its piezo's static
    deflection psi_f: the finger's tip is then a mode of the state, pushed back by the
    object. ``work`` is scratch space of ``W_SIZE`` floats (no allocation per sample);
    ``sub`` (the free and contact phi, gamma) and ``phi_os`` (the object): a sub-step's,
    for the touch."""
    psi = actuate(p, z, dbuf, u_cmd)
    qg = q - p[P_GAP]
    contact = z[Z_CONTACT] > 0.5
    # work[0:ns]: mechanical state before the step, work[W_IN:]: inputs held over it
    for j in range(phi_f.shape[0]):
        work[j] = z[Z_MECH + j]
    work[W_IN] = psi
    work[W_IN + 1] = fext
    work[W_IN + 2] = qg
    work[W_IN + 3] = 0.0
    # nonlinear contact stiffness: correction force held over the period
    fnl = 0.0
    if contact and p[P_CN_ON] > 0.5:
        fnl = _held_contact_correction(p, phi_c, gam_c, wv, work, max(z[Z_C], 0.0), qg)
    work[W_IN + 3] = fnl
    if p[P_LAT_ON] > 0.5:
        _latent(sub, kz, ku, wv, z, work, contact, p[P_OBJ_PRESENT] > 0.5)
    if contact:
        _mech_step(phi_c, gam_c, work, z)
    else:
        _mech_step(phi_f, gam_f, work, z)
    fm = 0.0
    if p[P_OBJ_PRESENT] > 0.5:
        if not contact:
            c0 = z[Z_C]
            cd0 = z[Z_CD]
            z[Z_C] = phi_o[0, 0] * c0 + phi_o[0, 1] * cd0
            z[Z_CD] = phi_o[1, 0] * c0 + phi_o[1, 1] * cd0
            contact = _closure(p, wv, z[Z_MECH:], qg) - z[Z_C] >= 0.0
            if contact and p[P_SUBSTEPS] > 1.5:
                contact = _touch_step(p, sub, phi_os, wv, z, work, c0, cd0)
        if contact:
            z[Z_C] = _closure(p, wv, z[Z_MECH:], qg)
            z[Z_CD] = _closure_rate(p, wv, z[Z_MECH:])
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
