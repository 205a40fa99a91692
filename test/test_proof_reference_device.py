"""The proof's reference device (proof/reference_device.py) against the paper, and the
package's simulator against it (the independent check of the simulator)."""
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from proof.acquisition import Channel
from proof.hysteresis import BoucWen, quadrilateral_slopes
from proof.mechanics import MicroObject
from proof.reference_device import PAPER, WEIGHT_FORCE, DeviceSpec, ReferenceDevice, \
    draw_device, resonance_hz

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy

FS = 10000.0
IDEAL = dict(deflection_channel=Channel(anti_alias=None),
             force_channel=Channel(anti_alias=None))
PROOF = Path(__file__).resolve().parents[1] / 'proof'


def nrmse_fit(y, yhat):
    y, yhat = np.asarray(y), np.asarray(yhat)
    return 100.0 * (1.0 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))


def slow_sine(cycles=2.25, amplitude=50.0, f=0.1):
    t = np.arange(int(cycles / f * FS)) / FS
    return amplitude * np.sin(2 * np.pi * f * t)


@pytest.mark.parametrize('law', ['pi', 'bouc_wen'])
def test_slow_sine_gives_the_paper_slopes(law):
    """Its own 0.1 Hz +-50 V sine (with log creep, noise, acquisition): alpha_o, alpha_e."""
    dev = ReferenceDevice(DeviceSpec(hysteresis=law))
    u = slow_sine()
    rec = dev.run(u)
    q = quadrilateral_slopes(u, rec['deflection'])
    assert q.alpha_o == pytest.approx(PAPER['alpha_o'], rel=0.02)
    assert q.alpha_e == pytest.approx(PAPER['alpha_e'], rel=0.05)


def test_drawn_device_has_its_drawn_slopes():
    spec = draw_device(5)
    assert abs(spec.alpha_o / PAPER['alpha_o'] - 1) <= 0.3
    dev = ReferenceDevice(spec)
    u = slow_sine()
    q = quadrilateral_slopes(u, dev.run(u)['deflection'])
    assert q.alpha_o == pytest.approx(spec.alpha_o, rel=0.02)
    assert q.alpha_e == pytest.approx(spec.alpha_e, rel=0.05)


def test_weight_test_gives_sp():
    """U = 0, 20.72 mN hung at the tip: settled deflection / load = sp (Fig. 11)."""
    dev = ReferenceDevice(DeviceSpec())
    n = int(1.0 * FS)
    load = np.concatenate([np.zeros(n), np.full(n, WEIGHT_FORCE)])
    rec = dev.run(np.zeros(2 * n), load)
    d = rec['deflection']
    sp = (d[-n // 2:].mean() - d[n // 2:n].mean()) / WEIGHT_FORCE
    assert sp == pytest.approx(PAPER['sp'], rel=0.005)
    # the force sensor sees the hung weight (as the tension -F)
    assert rec['force'][-n // 2:].mean() == pytest.approx(-WEIGHT_FORCE, rel=1e-3)


def test_step_rings_at_732_hz():
    """D(s) = 1/(a s^2 + b s + 1) with the paper's a, b: 732 Hz, zeta 0.03."""
    spec = DeviceSpec(hysteresis=None, creep=None, **IDEAL)
    assert resonance_hz(spec) == pytest.approx(732.4, abs=0.5)
    rec = ReferenceDevice(spec).run(np.full(int(0.05 * FS), 20.0))
    y = rec['deflection'] - 20.0 * spec.alpha_o
    spec_f = np.abs(np.fft.rfft(y * np.hanning(y.size), 50 * y.size))
    f = np.fft.rfftfreq(50 * y.size, 1 / FS)
    zeta = spec.b / (2 * math.sqrt(spec.a))
    assert zeta == pytest.approx(0.03, abs=0.001)
    assert f[np.argmax(spec_f)] == pytest.approx(732.4 * math.sqrt(1 - zeta ** 2), rel=0.01)


def test_log_creep_is_linear_in_log_time():
    """After a step, delta(t) = delta_h [1 + gamma log10(1 + t/t0)]: a straight line in
    log10(t) for t >> t0, which two exponentials follow only over a few decades."""
    spec = DeviceSpec(hysteresis=None, creep='log', creep_gamma=0.02, creep_t0=0.03,
                      oversample=2, **IDEAL)
    u = np.concatenate([np.zeros(100), np.full(int(30 * FS), 30.0)])
    rec = ReferenceDevice(spec).run(u)
    t = rec['t'][100:] - rec['t'][100]
    d = rec['deflection'][100:]
    d_h = 30.0 * spec.alpha_o
    pick = [np.searchsorted(t, x) for x in (0.3, 1.0, 3.0, 10.0, 29.9)]
    rel = d[pick] / d_h - 1.0
    expected = 0.02 * np.log10(1.0 + t[pick] / 0.03)
    np.testing.assert_allclose(rel, expected, atol=2e-4)
    # equal rise per decade
    per_decade = np.diff(rel[[1, 3]])[0], np.diff(rel[[0, 2]])[0]
    assert per_decade[0] == pytest.approx(0.02, rel=0.05)
    assert per_decade[1] == pytest.approx(0.02, rel=0.05)


@pytest.mark.parametrize('ke', [4000.0, 1e5])
def test_linear_contact_statics(ke):
    """Eq. 6 at DC: Fm = psi(U) / (se + sp), with hysteresis on."""
    spec = DeviceSpec(creep=None, obj=MicroObject(ke=ke, ce=0.2, me=1e-6), **IDEAL)
    u = np.concatenate([np.linspace(0, 35.0, 500), np.full(3000, 35.0)])
    rec = ReferenceDevice(spec).run(u)
    expected = rec['psi'][-1] / (1.0 / ke + spec.sp)
    assert rec['force_true'][-1] == pytest.approx(expected, rel=1e-4)
    assert rec['contact'][-1]


def test_hertz_contact_statics_differ_from_linear():
    """Hertz F = k_h c^1.5: psi = sp F + (F / k_h)^(2/3) at DC, stiffer at larger force."""
    obj = MicroObject(ke=6000.0, ce=0.2, me=1e-6, hertz=True, c_ref=3e-6)
    spec = DeviceSpec(creep=None, obj=obj, **IDEAL)
    forces = []
    for volts in (15.0, 45.0):
        u = np.concatenate([np.linspace(0, volts, 500), np.full(3000, volts)])
        rec = ReferenceDevice(spec).run(u)
        F, psi = rec['force_true'][-1], rec['psi'][-1]
        assert psi == pytest.approx(spec.sp * F + (F / obj.k_hertz) ** (2 / 3), rel=1e-4)
        lin = psi / (1 / obj.ke + spec.sp)
        forces.append(F / lin)
    # below c_ref the Hertz object is softer than its tangent there, above it stiffer
    assert forces[0] < forces[1]


def test_reference_device_imports_nothing_from_the_package():
    pattern = re.compile(r'^\s*(from|import)\s+(\.\.|piezo_force_control)', re.M)
    for path in PROOF.glob('*.py'):
        assert not pattern.search(path.read_text()), path.name
    code = ('import sys, proof.reference_device, proof.recordings; '
            'bad = [m for m in sys.modules if m.startswith("piezo_force_control")]; '
            'print(bad); sys.exit(1 if bad else 0)')
    root = str(PROOF.parent)
    proc = subprocess.run([sys.executable, '-c', code], cwd=root, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_bouc_wen_matches_fine_euler():
    bw = BoucWen(6e-7, 0.26, 0.02, 0.01)
    t = np.linspace(0, 3, 3001)
    u = 50 * np.sin(2 * np.pi * t) * np.exp(-t / 3) + 10 * np.sin(7 * t)
    y = bw.apply(u)
    uf = np.interp(np.linspace(0, 3, 300001), t, u)
    h, H = 0.0, np.zeros(uf.size)
    for i, d in enumerate(np.diff(uf)):
        h += 0.26 * d - 0.02 * abs(d) * h - 0.01 * d * abs(h)
        H[i + 1] = h
    assert np.max(np.abs(y - 6e-7 * (uf - H)[::100])) < 1e-4 * np.ptp(y)


def _bouc_wen_pair(obj):
    """The device with matching laws (Bouc-Wen, no creep, ideal sensors, object ``obj``)
    and the simulator's params of the same laws (no object: the caller sets it)."""
    spec = DeviceSpec(hysteresis='bouc_wen', creep=None, obj=obj, **IDEAL)
    dev = ReferenceDevice(spec)
    bw = dev.hyst
    params = {'dynamics.a': spec.a, 'dynamics.b': spec.b, 'dynamics.sp': spec.sp,
              'dynamics.dp': bw.dp, 'hysteresis.enabled': True, 'hysteresis.alpha': bw.A,
              'hysteresis.beta': bw.beta, 'hysteresis.gamma': bw.gamma,
              'creep.enabled': False, 'force_sensor.noise_std': 0.0,
              'force_sensor.resolution': 0.0, 'deflection_sensor.noise_std': 0.0,
              'deflection_sensor.resolution': 0.0}
    return dev, params


@pytest.mark.parametrize('preset', ['none', 'custom'])
def test_simulator_agrees_with_the_independent_device(preset):
    """The package's CantileverPlant and the device with matching laws (Bouc-Wen, linear
    object, no creep, ideal sensors) on the same voltage: NRMSE fit >= 99 %."""
    from piezo_force_control.physics import CantileverPlant

    obj = MicroObject(ke=5000.0, ce=0.15, me=1e-6) if preset == 'custom' else None
    dev, params = _bouc_wen_pair(obj)
    params['object.preset'] = preset
    if obj is not None:
        params.update({'object.stiffness': obj.ke, 'object.damping': obj.ce,
                       'object.mass': obj.me, 'object.gap': 0.0})
    rng = np.random.default_rng(0)
    t = np.arange(int(1.0 * FS)) / FS
    fade = np.clip(t / 0.1, 0, 1)      # contact is kept: both laws of contact loss differ
    u = fade * (30.0 + sum(
        a * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
        for f, a in ((2.0, 10.0), (40.0, 4.0), (300.0, 2.0), (730.0, 1.0), (2000.0, 1.0))))
    rec = dev.run(u)
    sim = CantileverPlant(params).simulate(u)
    assert nrmse_fit(rec['deflection'], sim.deflection_true) >= 99.0
    if obj is not None:
        assert nrmse_fit(rec['force'], sim.force_true) >= 99.0


def _hertz_pair(ke_device, c_ref, ke_model):
    """The device with a Hertz object (F = k_h c^1.5, ke its tangent stiffness at c_ref)
    and the simulator's params with the same force law written as its power law on a
    linear ``ke_model`` (exponent 1.5, reference compression 2.25 c_ref (ke_model /
    ke_device)^2)."""
    obj = MicroObject(ke=ke_device, ce=0.1, me=8e-7, hertz=True, c_ref=c_ref)
    dev, params = _bouc_wen_pair(obj)
    params.update({'object.preset': 'custom', 'object.stiffness': ke_model,
                   'object.damping': obj.ce, 'object.mass': obj.me, 'object.gap': 0.0,
                   'contact_nonlinearity.enabled': True,
                   'contact_nonlinearity.exponent': 1.5,
                   'contact_nonlinearity.reference_compression':
                       2.25 * c_ref * (ke_model / ke_device) ** 2})
    return dev, params


@pytest.mark.parametrize('ke, c_ref', [(5000.0, 3e-6), (8800.0, 1.5e-6)])
def test_simulator_hertz_contact_agrees_with_the_independent_device(ke, c_ref):
    """A Hertz object against the simulator's power-law contact with the same force
    law, pressed beyond 1.5 c_ref by a slow swing with a 300 Hz tone: NRMSE fit >= 99.5 %."""
    from piezo_force_control.physics import CantileverPlant

    dev, params = _hertz_pair(ke, c_ref, ke)
    t = np.arange(int(1.0 * FS)) / FS
    u = np.clip(t / 0.1, 0, 1) * (45.0 + 25.0 * np.sin(2 * np.pi * 4.0 * t)
                                  + 5.0 * np.sin(2 * np.pi * 300.0 * t))
    rec = dev.run(u)
    sim = CantileverPlant(params).simulate(u)
    assert float(np.max(sim.deflection_true)) > 1.5 * c_ref
    assert nrmse_fit(rec['force'], sim.force_true) >= 99.5
    assert nrmse_fit(rec['deflection'], sim.deflection_true) >= 99.5


@pytest.mark.parametrize('ke_model', [8800.0, 5869.0, 2500.0])
def test_a_stiffening_contact_stays_stable_on_a_softer_linear_stiffness(ke_model):
    """The same Hertz law written on a linear ke below its tangent stiffness (as a
    user's model with a linear object has it, and as diagnose tries it), under 50 V
    steps that ring the contact: the correction force is held at the period's mid
    compression (implicit), so the simulation stays bounded and follows the device
    (>= 94 %; the rest is the ringing at the linear ke's frequency between the
    once-a-sample corrections). Held from the period's start it diverged for every
    ke below 8800 N/m here (issue 13, contact_nonlinearity_s1)."""
    from piezo_force_control.physics import CantileverPlant

    dev, params = _hertz_pair(8800.0, 1.5e-6, ke_model)
    t = np.arange(int(1.0 * FS)) / FS
    u = np.clip(t / 0.1, 0, 1) * (45.0 + 25.0 * np.sign(np.sin(2 * np.pi * 4.0 * t))
                                  + 5.0 * np.sin(2 * np.pi * 300.0 * t))
    rec = dev.run(u)
    sim = CantileverPlant(params).simulate(u)
    assert np.all(np.isfinite(sim.force_true))
    assert nrmse_fit(rec['force'], sim.force_true) >= 94.0
    assert nrmse_fit(rec['deflection'], sim.deflection_true) >= 94.0
