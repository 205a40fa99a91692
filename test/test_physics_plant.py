"""The plant's mechanics against Eq. 4-6 of the paper, exactness and determinism."""
import math

import numpy as np
import pytest

from piezo_force_control.errors import InputError
from piezo_force_control.physics import OBJECT_PRESETS, CantileverPlant

IDEAL = {'force_sensor.noise_std': 0.0, 'force_sensor.resolution': 0.0,
         'deflection_sensor.noise_std': 0.0, 'deflection_sensor.resolution': 0.0}
LINEAR = dict(IDEAL, **{'hysteresis.enabled': False, 'creep.enabled': False})


def settle(plant, voltage, seconds):
    n = int(seconds / plant.sample_period)
    return plant.simulate(np.full(n, voltage))


def test_no_object_gives_no_force():
    plant = CantileverPlant(dict(IDEAL, **{'object.preset': 'none'}))
    result = settle(plant, 40.0, 0.2)
    assert np.all(result.force_true == 0.0)
    assert not result.in_contact.any()
    assert result.deflection_true[-1] > 15e-6       # the tip moves freely instead


@pytest.mark.parametrize('preset', ['flexible', 'rigid'])
def test_static_force_is_psi_over_se_plus_sp(preset):
    """Eq. 6 at DC: Fm = psi(U) / (se + sp), with hysteresis and creep on."""
    plant = CantileverPlant(dict(IDEAL, **{'object.preset': preset}))
    result = settle(plant, 35.0, 0.3)
    ke = OBJECT_PRESETS[preset][0]
    sp = plant.params['dynamics.sp']
    expected = result.psi[-1] / (1.0 / ke + sp)
    assert result.force_true[-1] == pytest.approx(expected, rel=1e-6)
    assert 5e-3 < result.force_true[-1] < 12e-3


def test_very_rigid_object_tends_to_psi_over_sp():
    sp = CantileverPlant().params['dynamics.sp']
    ratios = []
    for ke in (1e4, 1e6, 1e8):
        plant = CantileverPlant(dict(LINEAR, **{'object.preset': 'custom',
                                                 'object.stiffness': ke,
                                                 'object.damping': 1.0, 'object.mass': 1e-7}))
        result = settle(plant, 30.0, 0.05)
        ratios.append(result.force_true[-1] / (result.psi[-1] / sp))
    assert ratios[0] < ratios[1] < ratios[2] <= 1.0
    assert ratios[2] == pytest.approx(1.0, rel=1e-4)


def eq6_response(f_hz, dp, sp, a, b, ke, ce, me):
    """Voltage -> force of Eq. 6 with psi = dp U: H = dp / ((a s^2+b s+1)/(me s^2+ce s+ke) + sp)."""
    s = 2j * np.pi * f_hz
    return dp / ((a * s ** 2 + b * s + 1) / (me * s ** 2 + ce * s + ke) + sp)


def measured_response(preset, freqs, fs=100_000.0):
    """Steady-state voltage->force phasor ratio at each frequency, corrected for the ZOH
    staircase (its fundamental is the samples' sine times sinc(f T) exp(-j pi f T))."""
    out = []
    for f in freqs:
        plant = CantileverPlant(dict(LINEAR, **{'object.preset': preset, 'sample_rate': fs}))
        settle(plant, 30.0, 0.02)
        cycles = max(2, int(math.ceil(0.02 * f)))
        n_tr = int(max(0.01, 2.0 / f) * fs)
        n = int(round(cycles / f * fs))
        t = np.arange(n_tr + n) / fs
        u = 30.0 + 10.0 * np.sin(2 * np.pi * f * t)
        res = plant.simulate(u)
        assert res.in_contact.all()
        tt, y = t[n_tr:], res.force_true[n_tr:]
        basis = np.column_stack([np.sin(2 * np.pi * f * tt), np.cos(2 * np.pi * f * tt),
                                 np.ones_like(tt)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        # A sin + B cos = Re(Y e^{jwt}) with Y = B - jA; the input 10 sin has U = -10j
        ratio = (coef[0] + 1j * coef[1]) / 10.0
        zoh = np.sinc(f / fs) * np.exp(-1j * np.pi * f / fs)
        out.append(ratio / zoh)
    return np.array(out)


@pytest.mark.parametrize('preset', ['flexible', 'rigid'])
def test_frequency_response_matches_eq6(preset):
    freqs = np.logspace(0, np.log10(2000.0), 20)
    plant = CantileverPlant(dict(LINEAR, **{'object.preset': preset}))
    prm = plant.params
    ke, ce, me = OBJECT_PRESETS[preset]
    expected = eq6_response(freqs, prm['dynamics.dp'], prm['dynamics.sp'], prm['dynamics.a'],
                            prm['dynamics.b'], ke, ce, me)
    measured = measured_response(preset, freqs)
    rel = np.abs(measured - expected) / np.abs(expected)
    assert rel.max() < 0.01, f'worst {rel.max():.4f} at {freqs[rel.argmax()]:.0f} Hz'


def test_flexible_and_rigid_differ_as_in_fig6():
    """Normalized by their static gains, the two objects' responses differ, and both differ
    from D(s) alone (the paper's Fig. 6)."""
    freqs = np.logspace(2, np.log10(2000.0), 12)
    prm = CantileverPlant().params
    args = (prm['dynamics.dp'], prm['dynamics.sp'], prm['dynamics.a'], prm['dynamics.b'])
    norm = {}
    for preset in ('flexible', 'rigid'):
        h = eq6_response(freqs, *args, *OBJECT_PRESETS[preset])
        h0 = eq6_response(np.array([1e-6]), *args, *OBJECT_PRESETS[preset])
        norm[preset] = 20 * np.log10(np.abs(h / h0))
    s = 2j * np.pi * freqs
    d_db = 20 * np.log10(np.abs(1 / (prm['dynamics.a'] * s ** 2 + prm['dynamics.b'] * s + 1)))
    assert np.max(np.abs(norm['flexible'] - norm['rigid'])) > 1.0       # dB
    assert np.max(np.abs(norm['flexible'] - d_db)) > 6.0
    assert np.max(np.abs(norm['rigid'] - d_db)) > 6.0


def test_contact_is_unilateral_and_returns():
    plant = CantileverPlant(dict(IDEAL, **{'object.preset': 'flexible'}))
    fs = 1 / plant.sample_period
    u = np.concatenate([np.full(int(0.05 * fs), 30.0), np.full(int(0.05 * fs), -30.0),
                        np.full(int(0.05 * fs), 30.0)])
    res = plant.simulate(u)
    n = int(0.05 * fs)
    assert res.force_true.min() >= 0.0
    assert res.in_contact[n - 1] and not res.in_contact[2 * n - 1]
    assert np.all(res.force_true[n + n // 2:2 * n] == 0.0)
    assert res.in_contact[-1] and res.force_true[-1] > 5e-3


def test_gap_delays_contact():
    plant = CantileverPlant(dict(LINEAR, **{'object.preset': 'rigid', 'object.gap': 5e-6}))
    res = settle(plant, 30.0, 0.05)     # free deflection 15 um > gap
    assert not res.in_contact[0]
    assert res.in_contact[-1]
    sp, ke = plant.params['dynamics.sp'], OBJECT_PRESETS['rigid'][0]
    expected = (res.psi[-1] - 5e-6) / (1 / ke + sp)   # only psi beyond the gap compresses
    assert res.force_true[-1] == pytest.approx(expected, rel=1e-6)


def test_finger_position_compresses_the_object():
    plant = CantileverPlant(dict(LINEAR, **{'object.preset': 'flexible'}))
    n = int(0.05 / plant.sample_period)
    res = plant.simulate(np.zeros(n), finger_position=np.full(n, 2e-6))
    ke = OBJECT_PRESETS['flexible'][0]
    sp = plant.params['dynamics.sp']
    assert res.force_true[-1] == pytest.approx(2e-6 / (1 / ke + sp), rel=1e-6)


def test_step_by_step_equals_batch_and_seed_is_deterministic():
    u = 20.0 + 15.0 * np.sin(np.linspace(0, 20, 3000))
    batch = CantileverPlant(seed=7).simulate(u)
    plant = CantileverPlant(seed=7)
    first = plant.measure()
    samples = [first] + [plant.step(v) for v in u[:-1]]
    assert np.array_equal(batch.force, [s.force for s in samples])
    assert np.array_equal(batch.deflection, [s.deflection for s in samples])
    again = CantileverPlant(seed=7).simulate(u)
    assert np.array_equal(batch.force, again.force)
    other = CantileverPlant(seed=8).simulate(u)
    assert not np.array_equal(batch.force, other.force)
    assert np.array_equal(batch.force_true, other.force_true)


def test_noise_and_resolution_are_as_declared():
    plant = CantileverPlant({'object.preset': 'rigid', 'force_sensor.noise_std': 1e-5,
                             'force_sensor.resolution': 1e-6})
    res = settle(plant, 30.0, 0.5)
    tail = slice(len(res.t) // 2, None)
    err = res.force[tail] - res.force_true[tail]
    assert np.std(err) == pytest.approx(1e-5, rel=0.05)
    assert np.allclose(np.round(res.force / 1e-6) * 1e-6, res.force, atol=1e-15)


def test_a_noiseless_sensor_draws_no_noise_in_every_path_alike():
    """noise_std 0 skips the draws (the stream waits); switching the noise on mid-run
    gives the same samples stepping one at a time, in a run and in batch segments."""
    quiet = dict(IDEAL, **{'object.preset': 'rigid'})
    noisy = {'force_sensor.noise_std': 1e-5}
    u = np.full(300, 30.0)
    batch = CantileverPlant(quiet, seed=3)
    first = batch.simulate(u[:100])
    batch.reconfigure(noisy)
    second = batch.simulate(u[100:])
    stepped = CantileverPlant(quiet, seed=3)
    forces = [stepped.measure().force] + [stepped.step(v).force for v in u[:100]]
    stepped.reconfigure(noisy)                       # after sample 100, as simulate does
    forces += [stepped.step(v).force for v in u[100:-1]]
    assert np.array_equal(np.concatenate([first.force, second.force]), forces)
    assert np.array_equal(first.force, first.force_true)          # no noise before
    # after: the stream's first draws, as if the plant had been noisy from t = 0
    from piezo_force_control.physics.noise import NoiseStream
    draws = NoiseStream(3, 0).take(199)             # sample 100 was measured before
    np.testing.assert_allclose(second.force[1:] - second.force_true[1:], 1e-5 * draws,
                               rtol=0, atol=1e-15)


def test_voltage_limits_clip():
    plant = CantileverPlant(dict(IDEAL, **{'amplifier.voltage_max': 60.0}))
    res = settle(plant, 500.0, 0.01)
    assert res.voltage.max() == 60.0


@pytest.mark.parametrize('block,params', [
    ('amplifier', {'amplifier.enabled': True, 'amplifier.bandwidth': 200.0}),
    ('delay', {'delay.enabled': True, 'delay.time': 1e-3}),
    ('second_mode', {'second_mode.enabled': True}),
    ('thermal_drift', {'thermal_drift.enabled': True, 'thermal_drift.time_constant': 0.05}),
    ('sensor_dynamics', {'sensor_dynamics.enabled': True, 'force_sensor.bandwidth': 100.0}),
    ('contact_nonlinearity', {'contact_nonlinearity.enabled': True}),
])
def test_optional_blocks_change_the_response(block, params):
    base = CantileverPlant(dict(IDEAL, **{'object.preset': 'flexible'}))
    changed = CantileverPlant(dict(IDEAL, **{'object.preset': 'flexible'}, **params))
    u = np.full(2000, 30.0)
    a, b = base.simulate(u), changed.simulate(u)
    diff = np.max(np.abs(a.force - b.force)) / np.max(np.abs(a.force))
    assert diff > 0.01, f'{block} had no visible effect'
    assert np.all(np.isfinite(b.force))


def test_delay_shifts_by_whole_samples():
    u = np.concatenate([np.zeros(10), np.full(200, 30.0)])
    a = CantileverPlant(LINEAR).simulate(u)
    b = CantileverPlant(dict(LINEAR, **{'delay.enabled': True, 'delay.time': 5e-4})).simulate(u)
    assert np.allclose(b.force_true[5:], a.force_true[:-5], rtol=0, atol=1e-15)


@pytest.mark.parametrize('params,field', [
    ({'object.preset': 'custom', 'object.stiffness': -3.0}, 'object.stiffness'),
    ({'dynamics.a': float('nan')}, 'dynamics.a'),
    ({'object.preset': 'jelly'}, 'object.preset'),
    ({'amplifier.voltage_min': 10.0, 'amplifier.voltage_max': 5.0}, 'amplifier.voltage_min'),
    ({'hysteresis.gamma': 0.5}, 'hysteresis.gamma'),
    ({'creep.gains': [1e-8], 'creep.time_constants': [1.0, 2.0]}, 'creep.time_constants'),
    ({'hysteresis.law': 'preisach'}, 'hysteresis.law'),
    ({'hysteresis.play_thresholds': [1.0, 2.0], 'hysteresis.play_weights': [0.1]},
     'hysteresis.play_weights'),
    ({'hysteresis.play_weights': [0.1, -0.1, 0, 0, 0, 0, 0, 0]}, 'hysteresis.play_weights'),
    ({'hysteresis.play_thresholds': [0.0] * 8}, 'hysteresis.play_thresholds'),
    ({'hysteresis.play_thresholds': [1.0] * 13, 'hysteresis.play_weights': [0.01] * 13},
     'hysteresis.play_thresholds'),
    ({'dynamics.spp': 1.0}, 'dynamics.spp'),
])
def test_bad_parameters_are_refused_naming_the_field(params, field):
    with pytest.raises(InputError) as info:
        CantileverPlant(params)
    assert field in str(info.value)
    assert '\n' not in str(info.value)


def test_reconfigure_keeps_state_and_refuses_bad_values():
    plant = CantileverPlant(dict(IDEAL, **{'object.preset': 'flexible'}))
    settle(plant, 30.0, 0.05)
    before = plant.measure()
    with pytest.raises(InputError):
        plant.reconfigure({'object.preset': 'custom', 'object.stiffness': -1.0})
    assert plant.params['object.preset'] == 'flexible'
    plant.reconfigure({'object.preset': 'rigid'})
    assert plant.time == before.t
    res = settle(plant, 30.0, 0.05)
    assert res.force_true[-1] > before.force_true * 1.05     # stiffer object, more force


def test_non_finite_input_is_refused():
    plant = CantileverPlant()
    with pytest.raises(InputError):
        plant.step(float('nan'))
    with pytest.raises(InputError):
        plant.simulate(np.array([1.0, np.inf]))
    assert plant.time == 0.0


def test_a_run_driven_sample_by_sample_equals_simulate():
    u = 25.0 + 10.0 * np.sin(np.linspace(0, 30, 5000))
    q = 1e-7 * np.sin(np.linspace(0, 5, 5000))
    batch = CantileverPlant(seed=4).simulate(u, finger_position=q)
    plant = CantileverPlant(seed=4)
    run = plant.start_run(u.size)
    for k in range(u.size):
        run.step(k, u[k], q[k])
    result = run.finish()
    assert np.array_equal(result.force, batch.force)
    assert np.array_equal(result.deflection_true, batch.deflection_true)
    assert plant.measure().t == pytest.approx(5000 * plant.sample_period)


def test_only_the_touch_sample_is_sub_stepped():
    """touch_substeps changes nothing but the sample of a first touch, and is validated."""
    u = np.concatenate([np.zeros(50), np.full(400, 40.0)])     # touches the object once
    runs = {n: CantileverPlant(dict(IDEAL, **{'object.preset': 'rigid', 'object.gap': 5e-6,
                                              'object.touch_substeps': n})).simulate(u)
            for n in (1, 32)}
    first = int(np.argmax(runs[1].in_contact))
    assert first > 50 and first == int(np.argmax(runs[32].in_contact))
    assert np.array_equal(runs[1].force[:first], runs[32].force[:first])
    assert not np.array_equal(runs[1].force[first:], runs[32].force[first:])
    resting = {n: CantileverPlant(dict(IDEAL, **{'object.preset': 'rigid',
                                                 'object.touch_substeps': n})).simulate(u)
               for n in (1, 32)}                   # gap 0: in contact from the start
    assert np.array_equal(resting[1].force, resting[32].force)
    with pytest.raises(InputError, match='object.touch_substeps'):
        CantileverPlant({'object.touch_substeps': 0})


def test_self_heating_heats_while_the_voltage_is_held_and_cools_after():
    """thermal_drift with drive: voltage: tau theta' = (U / U_ref)^2 - theta from a cold
    start, gain 1 + A theta; against its closed form over 30 V held, then 10 V."""
    fs, tau, amp = 10_000.0, 2.0, 0.05
    n1, n2 = int(3 * fs), int(3 * fs)
    u = np.r_[np.full(n1, 30.0), np.full(n2, 10.0)]
    base = {'object.preset': 'none', 'deflection_sensor.noise_std': 0.0,
            'deflection_sensor.resolution': 0.0, 'hysteresis.enabled': False,
            'creep.enabled': False, 'acquisition.latency': 0.0}
    cold = CantileverPlant(base).simulate(u).deflection_true
    hot = CantileverPlant(dict(base, **{
        'thermal_drift.enabled': True, 'thermal_drift.drive': 'voltage',
        'thermal_drift.reference_voltage': 30.0, 'thermal_drift.amplitude': amp,
        'thermal_drift.time_constant': tau})).simulate(u).deflection_true
    t = np.arange(u.size) / fs
    theta1 = 1.0 - np.exp(-t[n1] / tau)
    theta = np.where(np.arange(u.size) < n1, 1.0 - np.exp(-t / tau),
                     1 / 9 + (theta1 - 1 / 9) * np.exp(-(t - t[n1]) / tau))
    settled = (np.arange(u.size) % n1) > 200        # the resonance's ringing left out
    ratio = hot[settled] / cold[settled]
    np.testing.assert_allclose(ratio, 1.0 + amp * theta[settled], atol=2e-4)
    # it cools after the step down: the gain falls back toward 1 + A / 9
    assert ratio[-1] < ratio[n1 - 300]
