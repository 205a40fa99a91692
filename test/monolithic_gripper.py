"""Both tips and the object integrated together: a reference for the gripper's coupling.

Written for the tests from the paper's equations, independently of the package's
mechanics (no kernel, no ``Finger`` contact block, no exchange between two integrators):
one linear system holds the force cantilever's tip, the finger's tip and the object
between them, and is discretized exactly (zero-order hold, ``scipy.linalg.expm``) over a
sample with both piezos' static deflections held::

    a_c' s'' + b_c s' + s = psi_c - sp_c Fm        (force cantilever tip, toward the object)
    a_f  q'' + b_f q' + q = psi_f - sp_f Fm        (finger tip, toward the object)
    Fm = ke (s + q) + ce (s' + q')                 (the object, pressed: no unilateral loss)

with ``a_c' = a_c + me sp_c`` (the object's mass moves with the force cantilever's tip).
What comes from the package is only what this reference does not check: the piezos'
static deflections psi (hysteresis and creep, read from each :class:`CantileverPlant` fed
the same voltages) and the controllers (:class:`ForceController`, :class:`PositionLoop`),
which act on the reference's tip positions and force at each sample, as the nodes do.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

from piezo_force_control.bringup.setup import GripperSetup
from piezo_force_control.physics import CantileverPlant
from piezo_force_control.physics import kernel as K
from piezo_force_control.sim.gripper import Finger


def _zoh(A: np.ndarray, B: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A, B
    e = scipy.linalg.expm(block * period)
    return e[:n, :n], e[:n, n:]


def _two_tips(cantilever: dict, finger: dict, ke: float, ce: float, mass: float,
              period: float) -> tuple[np.ndarray, np.ndarray]:
    """The module docstring's system, exactly discretized over ``period`` s: state
    [s, s', q, q'], inputs [psi_c, psi_f] (the plants' flat parameters give a, b, sp)."""
    ac = cantilever['dynamics.a'] + mass * cantilever['dynamics.sp']
    bc, spc = cantilever['dynamics.b'], cantilever['dynamics.sp']
    af, bf, spf = finger['dynamics.a'], finger['dynamics.b'], finger['dynamics.sp']
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [(-1 - spc * ke) / ac, (-bc - spc * ce) / ac, -spc * ke / ac, -spc * ce / ac],
                  [0.0, 0.0, 0.0, 1.0],
                  [-spf * ke / af, -spf * ce / af, (-1 - spf * ke) / af, (-bf - spf * ce) / af]])
    B = np.array([[0.0, 0.0], [1.0 / ac, 0.0], [0.0, 0.0], [0.0, 1.0 / af]])
    return _zoh(A, B, period)


def squeeze(stiffness: float, damping: float, mass: float, controller, *,
            setpoint: float = 8e-3, press: float = 0.2e-6, step_at: int = 300,
            steps: int = 1500, load_feedforward: bool = True) -> dict[str, np.ndarray]:
    """The finger holds ``press`` (m) into the object, then the force loop steps to
    ``setpoint`` (N) at sample ``step_at`` with the finger's load feedforward on (as
    :meth:`Finger.step` switches it on while squeezing). Returns per-sample arrays (SI):
    ``t``, ``force`` (Fm at t_k), ``finger`` (q), ``cantilever`` (s), ``voltage``."""
    setup = GripperSetup.default(object_preset='custom', overrides={'cantilever': {
        'object.stiffness': stiffness, 'object.damping': damping, 'object.mass': mass}})
    piezo_c = CantileverPlant({**setup.cantilever_plant_params(), 'object.preset': 'none'})
    finger = Finger(setup.finger_params())
    piezo_f, loop = finger.plant, finger.loop
    ke, ce = stiffness, damping
    phi, gam = _two_tips(piezo_c.params, piezo_f.params, ke, ce, mass,
                         piezo_c.sample_period)
    run_c, run_f = piezo_c.start_run(steps), piezo_f.start_run(steps)
    x = np.zeros(4)
    out = {k: np.empty(steps) for k in ('force', 'finger', 'cantilever', 'voltage')}
    for k in range(steps):
        force = ke * (x[0] + x[2]) + ce * (x[1] + x[3])
        squeezing = k >= step_at
        u = controller.step(force, setpoint) if squeezing else 0.0
        uf = loop.step(x[2], press, force if (squeezing and load_feedforward) else 0.0)
        run_c.step(k, u)
        run_f.step(k, uf)
        psi = np.array([run_c.out[K.O_PSI, k + 1], run_f.out[K.O_PSI, k + 1]])
        out['force'][k], out['cantilever'][k], out['finger'][k] = force, x[0], x[2]
        out['voltage'][k] = u
        x = phi @ x + gam @ psi
    out['t'] = np.arange(steps) * piezo_c.sample_period
    return out


def pressed(stiffness: float, damping: float, voltage_cantilever: np.ndarray,
            voltage_finger: np.ndarray) -> np.ndarray:
    """Open loop: both piezos driven by the given voltages (V, one per sample) with the
    object between the tips from t = 0 (gap 0, massless), kept pressed. Returns Fm at
    t_k (N) from this reference's own mechanics; the piezos' psi as in :func:`squeeze`."""
    setup = GripperSetup.default(object_preset='none')
    pc = CantileverPlant({**setup.cantilever_plant_params(), 'object.preset': 'none'})
    pf = Finger(setup.finger_params()).plant         # the finger's piezo (its psi)
    psi_c = pc.simulate(voltage_cantilever)
    psi_f = pf.simulate(voltage_finger)
    # psi over period k is the one the sample after it reports (O_PSI: the period before)
    psi = np.stack([np.append(psi_c.psi[1:], pc.measure().psi),
                    np.append(psi_f.psi[1:], pf.measure().psi)])
    ke, ce = stiffness, damping
    phi, gam = _two_tips(pc.params, pf.params, ke, ce, 0.0, pc.sample_period)
    x = np.zeros(4)
    force = np.empty(psi.shape[1])
    for k in range(psi.shape[1]):
        force[k] = ke * (x[0] + x[2]) + ce * (x[1] + x[3])
        x = phi @ x + gam @ psi[:, k]
    return force
