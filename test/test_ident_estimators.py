"""The identification estimators on numpy arrays (no bags): accuracy, identifiability, timing."""
import numpy as np
import pytest

from piezo_force_control.ident.dynamics_frf import fit_frequency_response
from piezo_force_control.ident.dynamics_model import respond
from piezo_force_control.ident.dynamics_step import fit_step_response
from piezo_force_control.ident.elastic_gain import estimate_elastic_gain
from piezo_force_control.ident.experiments import IdentificationExperiment, simulate_experiment
from piezo_force_control.ident.identify import identify_recording
from piezo_force_control.ident.piezo_gain import estimate_piezo_gain
from piezo_force_control.ident.quadrilateral import quadrilateral_slopes, split_branches
from piezo_force_control.ident.result import Estimate
from piezo_force_control.ident.segments import detect_segments
from piezo_force_control.metrics import nrmse_fit
from piezo_force_control.physics import PAPER_A, PAPER_B, CantileverPlant
from piezo_force_control.recording import Recording, to_uniform

FREE_CLEAN = {'object.preset': 'none', 'deflection_sensor.noise_std': 0.0,
              'deflection_sensor.resolution': 0.0}


def step_run(n=3000, at=500, volts=20.0, **params):
    plant = CantileverPlant({**FREE_CLEAN, **params})
    u = np.zeros(n)
    u[at:] = volts
    return u, plant.simulate(u)


def test_sampled_model_is_the_simulators_exact_zoh():
    u, res = step_run(**{'hysteresis.enabled': False, 'creep.enabled': False})
    dp = res.params['dynamics.dp']
    y = dp * respond(u, PAPER_A, PAPER_B, 1e-4)
    assert np.max(np.abs(y - res.deflection_true)) < 1e-12 * np.max(res.deflection_true) + 1e-18


def test_step_fit_recovers_a_b_with_noise_hysteresis_creep_and_a_delay():
    rng = np.random.default_rng(1)
    u, res = step_run(n=4000, **{'dynamics.a': 3.9e-8, 'dynamics.b': 1.6e-5})
    y = res.deflection_true + rng.normal(0, 2e-8, u.size)
    fit = fit_step_response(u, y, 1e-4, 500)
    assert fit.a.value == pytest.approx(3.9e-8, rel=0.005)
    assert fit.b.value == pytest.approx(1.6e-5, rel=0.03)
    # the 95 % interval covers the truth (not a made-up precision)
    lo, hi = fit.b.ci95()
    assert lo < 1.6e-5 < hi
    assert fit.fit_percent > 99
    # a 3.5-sample delay between voltage and deflection is absorbed, a and b unbiased
    delayed = np.concatenate([np.full(3, y[0]), y[:-3]])
    shift = 0.5 * (delayed[1:] + delayed[:-1])
    shift = np.concatenate([[y[0]], shift])
    fit_d = fit_step_response(u, shift, 1e-4, 500)
    assert fit_d.delay == pytest.approx(3.5e-4, abs=0.2e-4)
    assert fit_d.a.value == pytest.approx(3.9e-8, rel=0.01)


def test_step_too_short_or_unresolved_is_null_with_reason():
    u, res = step_run()
    short = fit_step_response(u[:509], res.deflection[:509], 1e-4, 500)
    assert short.a.value is None and 'too short' in short.a.reason
    # 1.7 kHz sampling: the 732 Hz resonance is above 0.4 x the sample rate (a resonance
    # above the Nyquist frequency aliases and cannot be told from the samples)
    plant = CantileverPlant({'object.preset': 'none', 'sample_rate': 1700.0})
    u = np.zeros(600)
    u[100:] = 20
    slow = fit_step_response(u, plant.simulate(u).deflection, 1 / 1700.0, 100)
    assert slow.a.value is None and slow.b.value is None
    assert 'sample rate' in slow.a.reason


def test_step_too_noisy_is_null_and_never_a_number():
    rng = np.random.default_rng(2)
    u, res = step_run(n=900)
    y = res.deflection_true + rng.normal(0, 2e-5, u.size)      # noise 2x the step
    fit = fit_step_response(u, y, 1e-4, 500)
    assert fit.a.value is None and fit.b.value is None
    assert fit.a.reason and fit.b.reason
    assert fit.a.as_dict()['value'] is None


def test_piezo_gain_needs_a_full_period_and_reports_noise():
    plant = CantileverPlant({**FREE_CLEAN, 'sample_rate': 1000.0})
    t = np.arange(22500) / 1000.0
    u = 50 * np.sin(2 * np.pi * 0.1 * t)
    y = plant.simulate(u).deflection_true
    keep = t >= 2.5
    full = estimate_piezo_gain(u[keep], y[keep])
    assert full.alpha_o.ok and full.alpha_e.ok and full.details['branches'] == 4
    assert full.alpha_o.uncertainty < 0.01 * full.alpha_o.value
    one = estimate_piezo_gain(u[(t >= 2.5) & (t < 8.0)], y[(t >= 2.5) & (t < 8.0)])
    assert one.alpha_o.value is None and 'branch' in one.alpha_o.reason
    noisy = estimate_piezo_gain(u[keep], y[keep] + np.random.default_rng(3).normal(
        0, 3e-5, keep.sum()))
    assert noisy.alpha_e.value is None and 'relative uncertainty' in noisy.alpha_e.reason
    # an inverted deflection axis keeps the magnitudes and reports the sign
    inv = estimate_piezo_gain(u[keep], -y[keep])
    assert inv.alpha_o.value == pytest.approx(-full.alpha_o.value, rel=1e-9)
    assert inv.alpha_e.value == pytest.approx(full.alpha_e.value, rel=1e-9)


def test_noisy_voltage_makes_no_spurious_branches():
    t = np.arange(29000) / 1000.0
    u = 50 * np.sin(2 * np.pi * 0.1 * t)
    clean = split_branches(u, 0.8)
    noisy = split_branches(u + np.random.default_rng(4).normal(0, 0.05, u.size), 0.8)
    assert len(clean) == len(noisy) == 5
    for a, b in zip(clean, noisy):
        assert abs(a.start - b.start) < 300 and abs(a.stop - b.stop) < 300
    fit = quadrilateral_slopes(u, 5e-7 * u)
    assert fit.alpha_o == pytest.approx(5e-7, rel=1e-9)


def test_elastic_gain_with_drift_and_too_short_load():
    n = 5000
    load = np.zeros(n)
    load[1000:3000] = 0.02
    t = np.arange(n) * 1e-4
    y = 1.9e-3 * load + 3e-6 * t + np.random.default_rng(5).normal(0, 5e-9, n)
    sp = estimate_elastic_gain(y, load, 1e-4, settle=0.01)
    assert sp.value == pytest.approx(1.9e-3, rel=1e-3)
    short = np.zeros(n)
    short[1000:1105] = 0.02
    sp_short = estimate_elastic_gain(y, short, 1e-4, settle=0.01)
    assert sp_short.value is None and 'too short' in sp_short.reason
    none = estimate_elastic_gain(y, np.zeros(n), 1e-4)
    assert none.value is None and 'zero' in none.reason


def test_frequency_response_fit_on_broadband_excitation():
    plant = CantileverPlant({'object.preset': 'none', 'hysteresis.enabled': False,
                             'dynamics.a': 5.5e-8, 'dynamics.b': 1.1e-5})
    rng = np.random.default_rng(6)
    u = np.repeat(rng.normal(0, 10, 2500), 8) + 20
    fit = fit_frequency_response(u, plant.simulate(u).deflection, 1e-4)
    assert fit.a.value == pytest.approx(5.5e-8, rel=0.01)
    assert fit.b.value == pytest.approx(1.1e-5, rel=0.05)
    assert fit.fit_percent > 90


def test_timebase_snaps_jitter_exactly_resamples_uneven_and_counts_nan():
    rng = np.random.default_rng(7)
    n = 20000
    t = np.arange(n) * 1e-4
    v = np.sin(2 * np.pi * 3 * t)
    d = np.cos(2 * np.pi * 3 * t)
    d_nan = d.copy()
    d_nan[[10, 500, 501]] = np.nan
    jit = {'voltage': (t + rng.uniform(0, 4e-5, n), v),
           'deflection': (t + 12.0 + rng.uniform(0, 4e-5, n) - 12.0, d_nan)}
    rec = to_uniform(jit)
    assert rec.timing == 'snapped'
    assert rec.period == pytest.approx(1e-4, rel=1e-6)
    assert rec.nan_dropped == {'deflection': 3}
    assert np.array_equal(rec.signals['voltage'], v[:len(rec)])
    ok = np.isfinite(rec.signals['deflection'])
    assert ok.all()     # 1- and 2-sample holes interpolated
    assert np.max(np.abs(rec.signals['deflection'] - d[:len(rec)])) < 1e-3
    # uneven (random intervals): resampled, values follow the signal
    tu = np.cumsum(rng.uniform(0.5e-4, 1.5e-4, n))
    un = to_uniform({'voltage': (tu, np.sin(tu)), 'deflection': (tu, np.cos(tu))})
    assert un.timing == 'resampled'
    grid = un.start_time + un.t
    assert np.nanmax(np.abs(un.signals['deflection'] - np.cos(grid))) < 1e-6


def test_segments_of_the_identification_experiment_are_found():
    exp = IdentificationExperiment(frequency=1.0, periods=2.5, step_hold=1.0, rest=0.3)
    res, u, load = simulate_experiment({}, exp, seed=1)
    rec = Recording.from_arrays(u, 1e4, deflection=res.deflection, tip_load=load)
    segs = detect_segments(rec)
    sch = exp.schedule()
    (sine,) = segs.sine
    assert sine.info['branches'] == 4
    assert sine.window(rec)[0] == pytest.approx(sch['sine'][0] + 0.25, abs=1e-3)
    assert [round(s.info['jump_v']) for s in segs.step] == [30, -30]
    assert segs.step[0].info['step_index'] * 1e-4 == pytest.approx(sch['step'][0], abs=1e-4)
    (weight,) = segs.weight
    assert weight.window(rec)[0] < exp.load_on < exp.load_on + exp.load_hold < \
        weight.window(rec)[1] <= sch['sine'][0] + 0.01
    assert segs.excitation == []
    # without the tip-load topic, --weight-force rebuilds the load from the deflection
    rec2 = Recording.from_arrays(u, 1e4, deflection=res.deflection)
    segs2 = detect_segments(rec2, weight_force=exp.load)
    assert len(segs2.weight) == 1
    on = segs2.tip_load > 0
    assert abs(np.flatnonzero(on)[0] * 1e-4 - exp.load_on) < 2e-3


def test_identify_recording_in_memory_and_params_sections():
    res, u, load = simulate_experiment({}, seed=2)
    rec = Recording.from_arrays(u, 1e4, deflection=res.deflection, force=res.force,
                                tip_load=load)
    result = identify_recording(rec)
    est = result.estimates
    assert est['sp'].value == pytest.approx(1.931e-3, rel=0.002)
    assert est['a'].value == pytest.approx(PAPER_A, rel=0.005)
    assert est['b'].value == pytest.approx(PAPER_B, rel=0.02)
    assert est['alpha_o'].value == pytest.approx(502e-9, rel=0.01)
    assert est['alpha_e'].value == pytest.approx(64e-9, rel=0.05)
    sections = result.params_sections()
    assert set(sections['controller']) == {'model.alpha_o', 'model.alpha_e', 'model.sp',
                                           'model.a', 'model.b'}
    cant = sections['cantilever']
    # the fitted simulator reproduces the recording, and its blocks are the simulator's
    assert result.simulator.ok and result.simulator.fit_percent['sine'] > 99
    assert cant['hysteresis.alpha'] == pytest.approx(0.2438, rel=0.02)
    assert cant['dynamics.dp'] == pytest.approx(5.944e-7, rel=0.01)
    # creep: fixed time constants over the decades, two a decade (not the truth's 2 s and
    # 20 s), their gains fitted so that the held step replays as well as the sine
    taus = np.asarray(cant['creep.time_constants'])
    assert cant['creep.enabled'] and len(taus) == 8
    assert np.all(taus[1:] / taus[:-1] <= 10 ** 0.65)
    assert result.simulator.fit_percent['step'] > 99
    # the weight test is replayed too, through the identified sp
    assert result.simulator.fit_percent['weight'] > 99
    CantileverPlant(cant)      # a valid plant
    assert 90 < result.model_fit['sine'] < 99.9
    # free-tip experiments: the written model has no object between the tips
    assert not result.contact_seen and cant['object.preset'] == 'none'


def test_identify_keeps_the_object_when_the_force_sensor_saw_a_contact():
    res, u, load = simulate_experiment({}, seed=2)
    force = res.force + 5e-3 * (np.abs(u) > 0.9 * np.max(np.abs(u)))  # touches at the peaks
    rec = Recording.from_arrays(u, 1e4, deflection=res.deflection, force=force,
                                tip_load=load)
    result = identify_recording(rec, fit_simulator_blocks=False)
    assert result.contact_seen
    assert any('the cantilever was not free' in note for note in result.notes)
    assert result.params_sections()['cantilever']['object.preset'] != 'none'


def test_estimate_gating_and_json_form():
    e = Estimate('a', 2.0, 1.0, 's^2').gated(0.25)
    assert e.value is None and 'relative uncertainty 50 %' in e.reason
    ok = Estimate('a', 2.0, 0.1, 's^2').gated(0.25)
    assert ok.as_dict()['value'] == 2.0 and ok.as_dict()['ci95'][0] < 2.0
    assert nrmse_fit(np.arange(5.0), np.arange(5.0)) == 100.0
