"""Units of the mismatch diagnosis: metrics, localization, candidate signatures, JSON."""
import math

import numpy as np
import pytest

from piezo_force_control.diagnose import (CANDIDATES, VOCABULARY, DiagnosisContext, Replay,
                                          diagnose, require_diagnosable, residual_tests)
from piezo_force_control.diagnose.localize import (mismatch_bands, mismatch_windows,
                                                   regimes)
from piezo_force_control.diagnose.metrics import noise_std, split_masks
from piezo_force_control.diagnose.suite import (CaseSpec, _noise_free, generate_case,
                                                simulate)
from piezo_force_control.errors import InputError
from piezo_force_control.metrics import nrmse_fit
from piezo_force_control.physics import CantileverPlant
from piezo_force_control.recording import Recording

FS = 10_000.0


def free_model(**changes):
    params = CantileverPlant({'object.preset': 'none'}).params
    params.update(changes)
    return params


def steps(seconds=3.0, seed=0, lo=-40.0, hi=50.0, hold=(0.2, 0.6)):
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    u = np.zeros(n)
    i = int(0.1 * FS)
    while i < n:
        h = int(rng.uniform(*hold) * FS)
        u[i:i + h] = rng.uniform(lo, hi)
        i += h
    return u


def recording_of(truth, u, noise=2e-8, seed=1):
    truth = dict(truth)
    truth['deflection_sensor.noise_std'] = noise
    truth['deflection_sensor.resolution'] = 0.0
    out = simulate(truth, u, seed=seed)
    return Recording.from_arrays(u, FS, force=out['force'], deflection=out['deflection'])


def context(truth, model, u, **kw):
    rec = recording_of(truth, u, **kw)
    return DiagnosisContext(rec, Replay(model, rec))


# ---------------------------------------------------------------- metrics
def test_nrmse_fit_matches_matlab_definition():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert nrmse_fit(y, y) == 100.0
    assert nrmse_fit(y, np.full(4, y.mean())) == pytest.approx(0.0)
    yhat = y + np.array([0.1, -0.1, 0.1, -0.1])
    assert nrmse_fit(y, yhat) == pytest.approx(100 * (1 - 0.2 / math.sqrt(5.0)))


def test_noise_std_is_unbiased_on_white_noise_and_robust_to_a_burst():
    rng = np.random.default_rng(0)
    r = 3e-3 * rng.standard_normal(200_000)
    assert noise_std(r, FS) == pytest.approx(3e-3, rel=0.03)
    r[50_000:50_500] += 0.5 * np.sin(np.arange(500))       # a large local mismatch
    assert noise_std(r, FS) == pytest.approx(3e-3, rel=0.05)


def test_residual_tests_pass_white_and_fail_coloured_or_input_driven():
    rng = np.random.default_rng(1)
    u = rng.standard_normal(50_000)
    white = rng.standard_normal(50_000)
    t = residual_tests(white, u)
    assert t['whiteness']['passed'] and t['input_correlation']['passed']
    coloured = np.convolve(white, np.ones(8) / 8, mode='same')
    assert not residual_tests(coloured, u)['whiteness']['passed']
    driven = white + 0.3 * np.roll(u, 3)
    t = residual_tests(driven, u)
    assert not t['input_correlation']['passed']
    assert t['input_correlation']['lag_of_max'] == 3


def test_split_is_interleaved_and_complementary():
    est, val = split_masks(1600, 16)
    assert np.all(est ^ val)
    assert est[:100].all() and val[100:200].all() and est.sum() == 800


# ---------------------------------------------------------------- localization
def test_windows_locate_a_burst_and_stay_empty_on_noise():
    u = steps(3.0)
    model = free_model()
    clean = context(model, model, u)
    assert mismatch_windows(clean) == []
    assert mismatch_bands(clean) == []
    # the same recording with a mismatch only between 1.20 and 1.35 s
    rec = clean.recording
    y = rec.outputs['deflection'].copy()
    t = rec.t
    burst = (t >= 1.20) & (t < 1.35)
    y[burst] += 2e-7 * np.sin(2 * np.pi * 300 * t[burst])
    rec2 = Recording(t=t, voltage=rec.voltage, deflection=y)
    ctx = DiagnosisContext(rec2, Replay(model, rec2))
    windows = mismatch_windows(ctx)
    assert windows and windows[0]['share'] > 0.8
    assert 1.17 <= windows[0]['t_start'] <= 1.21 and 1.34 <= windows[0]['t_end'] <= 1.38
    bands = mismatch_bands(ctx)
    assert bands and bands[0]['f_lo'] <= 300.0 <= bands[0]['f_hi']


def test_uniform_mismatch_is_reported_as_the_whole_recording():
    u = 40 * np.sin(2 * np.pi * 2.0 * np.arange(int(2 * FS)) / FS)
    model = free_model()
    truth = dict(model, **{'dynamics.dp': 1.04 * model['dynamics.dp']})
    windows = mismatch_windows(context(truth, model, u))
    assert len(windows) == 1 and windows[0]['share'] == 1.0
    assert windows[0]['t_end'] == pytest.approx(2.0, abs=1e-3)


def test_regimes_show_a_mismatch_that_lives_in_contact():
    """Steps that push an object and let go: an object stiffer than modelled shows in
    contact only."""
    u = steps(4.0, lo=-30.0, hi=50.0)
    model = CantileverPlant({'object.preset': 'flexible'}).params
    truth = dict(model, **{'object.preset': 'custom', 'object.stiffness': 6000.0,
                           'object.damping': 0.2, 'object.mass': 1e-6})
    truth['force_sensor.noise_std'] = 1e-5
    rows = regimes(context(truth, model, u))
    contact = {r['bin']: r for r in rows if r['regime'] == 'contact'}
    assert contact['in contact']['energy_share'] > 0.6
    assert contact['in contact']['ratio'] > 1.3 > 2 * contact['free']['ratio']
    since = {r['bin']: r for r in rows if r['regime'] == 'time since step'}
    assert since['< 2 ms']['ratio'] > 10          # the impacts at each step (17 here)


# ---------------------------------------------------------------- signatures
def test_delay_signature_finds_the_lag():
    u = steps(3.0)
    model = free_model()
    truth = dict(model, **{'delay.enabled': True, 'delay.time': 3e-4})
    ev = CANDIDATES['delay']().evidence(context(truth, model, u))
    assert ev.hint['lag'] == 3 and ev.score > 0.9
    assert 'lags the model by 0.3 ms' in ev.text


def test_sensor_drift_signature_finds_the_rate_and_not_a_filter():
    u = steps(3.0)
    model = free_model()
    truth = dict(model, **{'sensor_dynamics.enabled': True,
                           'deflection_sensor.bandwidth': 1e9,
                           'deflection_sensor.offset_drift': 2e-7})
    ev = CANDIDATES['sensor_dynamics']().evidence(context(truth, model, u))
    stat = ev.statistics['deflection']
    assert stat['variant'] == 'drift'
    assert stat['offset_drift'] == pytest.approx(2e-7, rel=0.05)


def test_second_mode_signature_finds_the_frequency():
    t = np.arange(int(3 * FS)) / FS
    k = math.log(3000 / 2.0) / 3.0
    u = 10 * np.sin(2 * np.pi * 2.0 * (np.exp(k * t) - 1) / k)
    model = free_model()
    truth = dict(model, **{'second_mode.enabled': True, 'second_mode.frequency': 2500.0,
                           'second_mode.damping': 0.02, 'second_mode.weight': 0.02})
    ev = CANDIDATES['second_mode']().evidence(context(truth, model, u))
    assert ev.hint['f2'] == pytest.approx(2500.0, rel=0.03)
    assert ev.hint['w'] == pytest.approx(0.02, rel=0.2)


def test_thermal_signature_grows_with_time_and_creep_follows_steps():
    u = steps(6.0, hold=(0.5, 1.5))
    model = free_model()
    thermal = dict(model, **{'thermal_drift.enabled': True, 'thermal_drift.amplitude': 0.05,
                             'thermal_drift.time_constant': 5.0})
    ctx = context(thermal, model, u)
    ev_t = CANDIDATES['thermal_drift']().evidence(ctx)
    ev_c = CANDIDATES['creep']().evidence(ctx)
    assert ev_t.score > 0.95 > ev_c.score
    assert abs(ev_t.statistics['gain_error_end']) > 1.3 * abs(ev_t.statistics['gain_error_start'])
    creep_model = dict(model, **{'creep.enabled': False})
    creep = dict(model)
    ctx = context(creep, creep_model, u)
    ev_c = CANDIDATES['creep']().evidence(ctx)
    ev_t = CANDIDATES['thermal_drift']().evidence(ctx)
    assert ev_c.score > 0.9 > ev_t.score


def test_self_heating_is_told_from_a_warm_up_and_from_creep():
    """A gain heated by the drive (30 V held, then 10 V: it heats, then cools) with the
    model's static gain 3 % off: the thermal candidate names the drive, re-fits dp with
    it and finds the time constant and amplitude; a creep re-fit, its gains kept >= 0,
    explains less."""
    n30, n10 = int(12 * FS), int(8 * FS)
    u = np.concatenate([np.zeros(int(0.5 * FS)), np.full(n30, 30.0), np.full(n10, 10.0)])
    model = free_model(**{'hysteresis.enabled': False})
    truth = dict(model, **{'thermal_drift.enabled': True, 'thermal_drift.drive': 'voltage',
                           'thermal_drift.reference_voltage': 30.0,
                           'thermal_drift.amplitude': 0.04,
                           'thermal_drift.time_constant': 6.0,
                           'dynamics.dp': 0.97 * model['dynamics.dp']})
    ctx = context(truth, model, u)
    cand = CANDIDATES['thermal_drift']()
    ev = cand.evidence(ctx)
    assert ev.statistics['drive'] == 'voltage' and ev.score > 0.95
    assert ev.statistics['static_gain_change'] == pytest.approx(-0.03, abs=0.005)
    fit = cand.fit(ctx, ev)
    assert fit.parameters['thermal_drift.drive'] == 'voltage'
    assert fit.parameters['thermal_drift.time_constant'] == pytest.approx(6.0, rel=0.1)
    assert fit.parameters['thermal_drift.amplitude'] == pytest.approx(0.04, rel=0.1)
    assert fit.parameters['dynamics.dp'] == pytest.approx(truth['dynamics.dp'], rel=0.005)
    # a constant gain error alone is not a drift: no block
    off = dict(model, **{'dynamics.dp': 0.95 * model['dynamics.dp']})
    ctx_gain = context(off, model, u)
    ev_g = cand.evidence(ctx_gain)
    assert cand.fit(ctx_gain, ev_g) is None and 'not a drift' in cand.why_not
    creep = CANDIDATES['creep']()
    ev_c = creep.evidence(ctx)
    assert ev_c.score < ev.score
    if ev_c.hint.get('refit'):
        gains = np.array(model['creep.gains'])[ev_c.hint['terms']] + ev_c.hint['dk']
        assert np.all(gains >= -1e-15)


def test_a_creep_re_fit_keeps_every_gain_non_negative():
    """Terms two a decade, as identify writes them, are close to collinear: the re-fit
    of their gains is bounded below by zero (a re-fit free in sign alternated them)."""
    taus = list(np.geomspace(0.01, 100.0, 8))
    model = free_model(**{'creep.gains': [1e-9] * 8, 'creep.time_constants': taus,
                          'hysteresis.enabled': False})
    truth = dict(model, **{'thermal_drift.enabled': True, 'thermal_drift.amplitude': 0.04,
                           'thermal_drift.time_constant': 4.0})
    u = steps(8.0, seed=3, lo=0.0, hi=50.0, hold=(1.0, 3.0))
    ctx = context(truth, model, u)
    cand = CANDIDATES['creep']()
    ev = cand.evidence(ctx)
    assert ev.hint['refit']
    gains0 = np.array(model['creep.gains'])
    assert np.all(gains0[ev.hint['terms']] + ev.hint['dk'] >= -1e-15)
    fit = cand.fit(ctx, ev)
    assert min(fit.changes['creep.gains']) >= 0.0


def test_hysteresis_signature_is_the_direction_of_motion():
    u = 45 * np.sin(2 * np.pi * 0.5 * np.arange(int(4 * FS)) / FS)
    model = free_model(**{'hysteresis.enabled': False})
    truth = free_model()
    ev = CANDIDATES['hysteresis']().evidence(context(truth, model, u))
    assert ev.score > 0.5
    assert ev.statistics['deflection']['rising'] * ev.statistics['deflection']['falling'] < 0
    clean = CANDIDATES['hysteresis']().evidence(context(truth, truth, u))
    assert clean.score < 0.02


def test_amplifier_saturation_signature_finds_the_limits():
    u = 50 * np.sin(2 * np.pi * 1.0 * np.arange(int(3 * FS)) / FS)
    model = free_model()
    truth = dict(model, **{'amplifier.voltage_max': 40.0, 'amplifier.voltage_min': -42.0})
    ctx = context(truth, model, u)
    ev = CANDIDATES['amplifier']().evidence(ctx)
    lim = ev.hint['sat']['limits']
    assert lim['amplifier.voltage_max'] == pytest.approx(40.0, abs=2.5)
    assert lim['amplifier.voltage_min'] == pytest.approx(-42.0, abs=2.5)
    fit = CANDIDATES['amplifier']().fit(ctx, ev)
    assert fit.parameters['amplifier.voltage_max'] == pytest.approx(40.0, abs=0.3)
    assert fit.parameters['amplifier.voltage_min'] == pytest.approx(-42.0, abs=0.3)


def test_a_saturation_the_recording_contradicts_is_not_proposed():
    """A staircase whose high levels the model overshoots (a gain error growing with the
    level, not a clip): the recording still rises from 40 to 50 V, so no voltage limit
    is fitted there, and the reason is given (with one level beyond a limit, a clip and
    a gain error look alike: the staircase has several)."""
    levels = (10.0, 30.0, 50.0, 20.0, 44.0, 15.0, 47.0, 25.0, 41.0, 35.0)
    u = np.concatenate([np.zeros(int(0.1 * FS))] + [np.full(int(0.4 * FS), v)
                                                     for v in levels])
    model = free_model(**{'hysteresis.enabled': False, 'creep.enabled': False})
    truth = dict(model, **{'dynamics.dp': 0.9 * model['dynamics.dp']})
    ctx = context(truth, model, u)
    cand = CANDIDATES['amplifier']()
    ev = cand.evidence(ctx)
    fit = cand.fit(ctx, ev)
    assert fit is None or 'saturation' not in fit.variant, fit.variant
    assert 'still follows the voltage' in cand.why_not
    # a real clip at 40 V on the same staircase is still found
    clipped = dict(model, **{'amplifier.voltage_max': 40.0})
    ctx = context(clipped, model, u)
    cand = CANDIDATES['amplifier']()
    fit = cand.fit(ctx, cand.evidence(ctx))
    assert 'saturation' in fit.variant
    assert fit.parameters['amplifier.voltage_max'] == pytest.approx(40.0, abs=0.5)


def test_contact_candidates_are_not_applicable_without_an_object():
    u = steps(1.0)
    ctx = context(free_model(), free_model(), u)
    for name in ('object_dynamics', 'contact_nonlinearity'):
        assert 'no object' in CANDIDATES[name]().applicable(ctx)
    assert set(CANDIDATES) | {'none'} == set(VOCABULARY)


# ---------------------------------------------------------------- JSON and recording
def test_json_has_exactly_the_contract_schema():
    case = generate_case(CaseSpec(7, ('delay',), 'steps', 'free', seed=3))
    d = diagnose(case.recording, case.model, workers=1)
    js = d.to_json()
    assert list(js) == ['fit_before', 'fit_after', 'mismatch_windows', 'findings', 'verdict',
                        'refinements', 'residual', 'burn_in', 'summary']
    assert set(js['fit_before']) == set(js['fit_after']) == {'deflection'}
    assert js['fit_after']['deflection'] > js['fit_before']['deflection']
    assert js['verdict'] == ['delay']
    for w in js['mismatch_windows']:
        assert list(w) == ['t_start', 't_end', 'share']
        assert 0 <= w['t_start'] < w['t_end'] and 0 < w['share'] <= 1
    names = [f['effect'] for f in js['findings']]
    assert names[0] == 'delay' and 'none' in names
    assert set(names) == set(VOCABULARY)
    for f in js['findings']:
        assert list(f) == ['effect', 'evidence', 'confidence', 'parameters', 'fit_gain',
                           'fit_gain_se', 'refinement', 'ranges']
        assert 0.0 <= f['confidence'] <= 1.0 and isinstance(f['evidence'], str)
    first = js['findings'][0]
    assert first['parameters']['delay.time'] == pytest.approx(
        case.truth['delay.time'], abs=0.6 / FS)
    assert first['confidence'] > 0.5 and first['fit_gain'] > 0.5


def test_recording_rejects_bad_arrays():
    with pytest.raises(InputError, match='only 10 samples'):
        require_diagnosable(Recording.from_arrays(np.zeros(10), FS, deflection=np.zeros(10)))
    with pytest.raises(InputError, match='no measured output'):
        require_diagnosable(Recording.from_arrays(np.zeros(500), FS))
    with pytest.raises(InputError, match='non-finite'):
        y = np.zeros(500)
        y[3] = np.nan
        require_diagnosable(Recording.from_arrays(np.zeros(500), FS, deflection=y))
    t = np.cumsum(np.r_[0, np.full(499, 1e-4)])
    t[300:] += 5e-4
    with pytest.raises(InputError, match='not uniform'):
        Recording(t=t, voltage=np.zeros(500), deflection=np.zeros(500))


def test_unknown_candidate_is_an_input_error():
    u = steps(1.0)
    rec = recording_of(free_model(), u)
    with pytest.raises(InputError, match="unknown effect 'gravity'"):
        diagnose(rec, free_model(), candidates=['gravity'])


def test_diagnosis_runs_on_one_blas_thread_and_restores_the_pool(monkeypatch):
    from threadpoolctl import ThreadpoolController, threadpool_limits
    import piezo_force_control.diagnose.engine as engine
    controller = ThreadpoolController()
    if not controller.select(user_api='blas').lib_controllers:
        pytest.skip('no BLAS mapped into this process')

    def blas_threads():
        return [i['num_threads'] for i in ThreadpoolController().select(user_api='blas').info()]

    seen = []
    monkeypatch.setattr(engine, '_diagnose', lambda *a, **k: seen.append(blas_threads()))
    with threadpool_limits(limits=2, user_api='blas'):
        diagnose(recording_of(free_model(), steps(0.2)), free_model())
        after = blas_threads()
    assert seen and all(n == 1 for n in seen[0])
    assert all(n == 2 for n in after)


def test_creep_of_a_four_term_model_is_re_fitted_as_a_refinement():
    """identify writes four creep terms (the kernel's maximum): the creep candidate still
    applies, re-fits the model's own gains at their time constants (dp kept) and is
    reported as a refinement, not as missing physics (issue 13)."""
    taus = [0.01, 0.2, 2.0, 20.0]          # the last is slower than 2 x the 4 s recording
    model = free_model(**{'creep.gains': [2e-9, 1e-8, 1e-8, 1e-8],
                          'creep.time_constants': taus})
    truth = dict(model, **{'creep.gains': [2e-9, 1.8e-8, 2.5e-8, 1e-8]})
    u = steps(4.0, seed=5, hold=(0.4, 1.2))
    ctx = context(truth, model, u)
    cand = CANDIDATES['creep']()
    assert cand.applicable(ctx) is None
    ev = cand.evidence(ctx)
    assert ev.hint['refit'] and ev.score > 0.9
    fit = cand.fit(ctx, ev)
    assert fit.changes['creep.time_constants'] == taus
    assert 'dynamics.dp' not in fit.changes
    assert fit.changes['creep.gains'][1] == pytest.approx(1.8e-8, rel=0.15)
    assert fit.changes['creep.gains'][2] == pytest.approx(2.5e-8, rel=0.15)
    # the 20 s term is slower than the 4 s recording: not re-fitted
    assert fit.changes['creep.gains'][3] == 1e-8
    d = diagnose(recording_of(truth, u), model, workers=1, candidates=['creep', 'delay'])
    j = d.to_json()
    assert j['verdict'] == ['none']
    assert [r['effect'] for r in j['refinements']] == ['creep']
    assert j['refinements'][0]['fit_gain'] >= 0.4
    assert j['fit_after']['deflection'] > j['fit_before']['deflection'] + 0.4


def test_pruning_that_costs_a_significant_fit_keeps_the_forward_selections_best_step():
    """Pruning may cost less than ``min_gain`` per elimination, but not a practically
    significant held-out fit in all (MIN_FIT_GAIN points) against any step the forward
    selection passed through: then that step's blocks stay (the best one, not
    necessarily the last)."""
    from types import SimpleNamespace
    from piezo_force_control.diagnose.engine import _Search

    def ctx(**fit):
        return SimpleNamespace(signals=list(fit), baseline=SimpleNamespace(fit_val=fit))

    search = object.__new__(_Search)
    search.say = lambda *a: None
    od, creep = SimpleNamespace(effect='object_dynamics'), SimpleNamespace(effect='creep')
    first = ctx(force=90.0, deflection=85.0)          # object_dynamics alone: the best
    last = ctx(force=83.3, deflection=83.6)           # with the creep re-fit after it
    search.path = [([od], {'object_dynamics': {'object.stiffness': 1.0}}, first),
                   ([od, creep], {'object_dynamics': {'object.stiffness': 1.0},
                                  'creep': {}}, last)]
    # pruned to one block at a much worse fit: the best step comes back
    search.accepted, search.accepted_changes = [creep], {'creep': {}}
    search.dropped_effects = ['object_dynamics']
    pruned = ctx(force=88.4, deflection=51.6)
    assert search.kept_if_not_worse(pruned) is first
    assert [r.effect for r in search.accepted] == ['object_dynamics']
    assert search.dropped_effects == []
    # a prune that costs under 0.4 points against the best step stands
    search.accepted, search.accepted_changes = [od], {'object_dynamics': {}}
    close = ctx(force=89.8, deflection=84.9)
    assert search.kept_if_not_worse(close) is close
    assert [r.effect for r in search.accepted] == ['object_dynamics']
    # no forward step at all: nothing to compare
    search.path = []
    assert search.kept_if_not_worse(pruned) is pruned


def test_elimination_drops_a_block_worth_less_than_a_practical_fit_gain():
    """A block each forward step paid for can be worth less beside the later ones: when
    taking it out costs more than ``min_gain`` of the held-out residual but under
    MIN_FIT_GAIN points of fit, it is not a change worth making and is dropped (the
    independent suite's clean none_object_multisine_topic_s1: object_dynamics +0.20
    points beside a creep re-fit)."""
    from types import SimpleNamespace
    from piezo_force_control.diagnose.engine import MIN_FIT_GAIN, _Search

    # held-out (residual energy, mean fit %) of each set of blocks left in the model
    table = {('creep.x', 'object.x'): (1.00, 97.25), ('creep.x',): (1.08, 97.05),
             ('object.x',): (1.30, 96.60), (): (1.40, 96.50)}

    def ctx_of(keys):
        sse, fit = table[tuple(sorted(keys))]
        return SimpleNamespace(signals=['force'],
                               baseline=SimpleNamespace(sse_val=sse, fit_val={'force': fit}),
                               evaluate=lambda outputs: SimpleNamespace(
                                   sse_val=table[outputs][0],
                                   fit_val={'force': table[outputs][1]}))

    search = object.__new__(_Search)
    search.min_gain = 0.05
    search.replay = SimpleNamespace(run=lambda merged: SimpleNamespace(
        outputs=tuple(sorted(merged))))
    od, creep = SimpleNamespace(effect='object_dynamics'), SimpleNamespace(effect='creep')
    search.accepted = [od, creep]
    search.accepted_changes = {'object_dynamics': {'object.x': 1}, 'creep': {'creep.x': 1}}
    search.dropped_effects = []
    search.context = lambda changes: ctx_of([k for c in changes.values() for k in c])
    # without object_dynamics: 7 % more residual energy (>= min_gain), 0.20 points
    assert 97.25 - 97.05 < MIN_FIT_GAIN and (1.08 - 1.00) / 1.08 >= search.min_gain
    after = search.eliminate(ctx_of(['creep.x', 'object.x']))
    assert search.dropped_effects == ['object_dynamics']
    assert [r.effect for r in search.accepted] == ['creep']
    assert after.baseline.fit_val['force'] == 97.05
    # a block worth both (0.65 points, 23 % of the residual) stays
    search.accepted = [od, creep]
    search.accepted_changes = {'object_dynamics': {'object.x': 1}, 'creep': {'creep.x': 1}}
    search.dropped_effects = []
    table[('creep.x',)] = (1.30, 96.60)
    search.eliminate(ctx_of(['creep.x', 'object.x']))
    assert search.dropped_effects == [] and len(search.accepted) == 2


def test_a_play_operator_model_gets_its_weights_re_fitted():
    """A model with Prandtl-Ishlinskii hysteresis: the candidate re-fits the play
    operators' weights (linear in them, one simulation each), as a refinement of the
    model's own block; the loop's nested minor loops come back."""
    t = np.arange(int(4 * FS)) / FS
    u = 60 * np.sin(2 * np.pi * 0.5 * t) * (1 - 0.15 * t)     # shrinking: minor loops
    weights = [0.016, 0.039, 0.070, 0.056, 0.034, 0.030, 0.002, 0.050]
    truth = free_model(**{'hysteresis.law': 'prandtl_ishlinskii',
                          'hysteresis.play_weights': weights, 'creep.enabled': False})
    model = dict(truth, **{'hysteresis.play_weights': [0.5 * w for w in weights]})
    ctx = context(truth, model, u)
    cand = CANDIDATES['hysteresis']()
    ev = cand.evidence(ctx)
    assert cand.gate(ctx) is not None and ev.score >= cand.gate(ctx)
    fit = cand.fit(ctx, ev)
    assert fit.variant == 're-fitted' and fit.n_params == len(weights)
    assert set(fit.changes) == {'hysteresis.enabled', 'hysteresis.play_weights'}
    assert np.allclose(fit.changes['hysteresis.play_weights'], weights, rtol=0.05, atol=2e-3)
    assert fit.evaluation.fit_val['deflection'] > ctx.baseline.fit_val['deflection'] + 5


def test_a_creep_the_model_lacks_is_added_spread_over_the_decades():
    """A creep that rises about as much in each decade of time (a piezo's near
    logarithmic creep): added to a model without creep as terms two a decade with gains
    >= 0 (and dp re-fitted), which follow it better than one or two free terms."""
    taus = [0.03, 0.3, 3.0, 30.0]
    truth = free_model(**{'creep.gains': [8e-9] * 4, 'creep.time_constants': taus,
                          'hysteresis.enabled': False})
    model = dict(truth, **{'creep.enabled': False})
    u = steps(12.0, seed=4, lo=0.0, hi=50.0, hold=(1.0, 4.0))
    ctx = context(truth, model, u)
    cand = CANDIDATES['creep']()
    ev = cand.evidence(ctx)
    assert ev.hint['spread'], ev.text
    assert 'two a decade' in ev.text
    fit = cand.fit(ctx, ev)
    assert fit.variant.endswith('terms two a decade')
    gains, fitted_taus = fit.changes['creep.gains'], fit.changes['creep.time_constants']
    assert len(gains) == len(fitted_taus) >= 6 and min(gains) >= 0.0
    assert np.allclose(np.diff(np.log10(fitted_taus)), 0.5, atol=0.1)
    assert 'dynamics.dp' in fit.changes
    assert fit.evaluation.fit_val['deflection'] > 99.0


def test_hysteresis_added_to_a_play_operator_model_that_has_it_off_is_bouc_wen():
    """identify writes ``law: prandtl_ishlinskii``; with the block switched off (the
    paper's nominal model) the added loop is a Bouc-Wen one, its law set with it (the law
    left as it was replayed the model's own play weights instead: a 150 V actuator's
    hysteresis, +12.9 points, came out +6.6 and lost to creep)."""
    u = 45 * np.sin(2 * np.pi * 0.5 * np.arange(int(4 * FS)) / FS)
    truth = free_model(**{'creep.enabled': False})
    model = dict(truth, **{'hysteresis.enabled': False,
                           'hysteresis.law': 'prandtl_ishlinskii',
                           'hysteresis.play_weights': [0.0] * 8})
    ctx = context(truth, model, u)
    cand = CANDIDATES['hysteresis']()
    fit = cand.fit(ctx, cand.evidence(ctx))
    assert fit.variant == 'added'
    assert fit.changes['hysteresis.law'] == 'bouc_wen' and fit.changes['hysteresis.enabled']
    assert 'hysteresis.law' not in fit.parameters
    assert fit.evaluation.fit_val['deflection'] > 99.0


def test_a_sensor_change_that_worsens_its_own_output_is_left_out():
    """The deflection sensor's filter is real, the force one the signature proposes is
    not (the independent suite's sensor_dynamics_s0: a 3.6 kHz force filter beside the
    true 661 Hz deflection one took the held-out force fit 98.3 -> 97.4 %): the fit
    keeps each output's change only where it does not worsen that output's held-out
    fit, the force sensor stays as it was."""
    u = steps(3.0, lo=-30.0, hi=50.0)
    model = CantileverPlant({'object.preset': 'flexible'}).params
    truth = dict(model, **{'sensor_dynamics.enabled': True,
                           'deflection_sensor.bandwidth': 700.0})
    truth['force_sensor.noise_std'] = 1e-6
    rec = recording_of(truth, u)
    ctx = DiagnosisContext(rec, Replay(model, rec))
    cand = CANDIDATES['sensor_dynamics']()
    ev = cand.evidence(ctx)
    assert ev.statistics['deflection']['variant'] == 'filter'
    force = ev.hint['options']['force']
    # a force filter the recording does not have, as a noisy signature can propose it
    force['results']['filter'] = (force['results']['none'][0], 1, 150.0, 0.0)
    force['best'] = 'filter'
    fit = cand.fit(ctx, ev)
    assert 'force_sensor.bandwidth' not in fit.parameters
    assert fit.parameters['deflection_sensor.bandwidth'] == pytest.approx(700.0, rel=0.1)
    assert fit.evaluation.fit_val['force'] >= ctx.baseline.fit_val['force'] - 1e-9
    assert fit.evaluation.fit_val['deflection'] > ctx.baseline.fit_val['deflection'] + 1


def test_an_amplifier_that_lags_and_limits_its_rate_is_fitted_with_both():
    """A fast multisine (no steps: the slew signature at edges cannot show) through an
    amplifier of 1 kHz bandwidth limited to 20 kV/s on its peaks: the bandwidth and the
    slew rate are fitted together and the pair is kept over the bandwidth alone."""
    rng = np.random.default_rng(2)
    t = np.arange(int(1.0 * FS)) / FS
    u = 20.0 + sum(6.0 * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
                   for f in (37.0, 210.0, 530.0, 1130.0))
    model = free_model(**{'hysteresis.enabled': False, 'creep.enabled': False})
    truth = dict(model, **{'amplifier.enabled': True, 'amplifier.bandwidth': 1000.0,
                           'amplifier.slew_rate': 2.0e4})
    assert np.max(np.abs(np.diff(u))) * FS > 2.0e4          # the limit is reached
    ctx = context(truth, model, u)
    cand = CANDIDATES['amplifier']()
    fit = cand.fit(ctx, cand.evidence(ctx))
    assert fit.variant == 'bandwidth and slew rate', fit.variant
    assert fit.parameters['amplifier.bandwidth'] == pytest.approx(1000.0, rel=0.1)
    assert fit.parameters['amplifier.slew_rate'] == pytest.approx(2.0e4, rel=0.1)
    # measured: held-out fit 12.7 -> 98.2 % (933 Hz, 20.2 kV/s)
    assert fit.evaluation.fit_val['deflection'] > 97.0 > 20.0 > ctx.baseline.fit_val[
        'deflection']
