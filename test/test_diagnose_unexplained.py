"""The three kinds of verdict (a missing block by name, ``none``, ``unexplained``) and
physically admissible fits only (each candidate's declared ranges)."""
import json

import numpy as np
import pytest
from scipy import signal as sps

from admissible import outside_ranges
from piezo_force_control.cli import main
from piezo_force_control.diagnose import CANDIDATES, diagnose
from piezo_force_control.diagnose.candidates.delay import Delay
from piezo_force_control.diagnose.suite import CaseSpec, generate_case, simulate
from piezo_force_control.diagnose.unexplained import FLOOR_POINTS
from piezo_force_control.params import dump_params_file
from piezo_force_control.physics import SimResult
from piezo_force_control.recording import Recording
from piezo_force_control.sim.recording import write_simulation_bag

from test_diagnose_units import FS, free_model, steps


def recorded(y_change=None, seconds=4.0, seed=1):
    """A free cantilever's step recording (2e-8 m sensor noise) with ``y_change(y, t)``
    added to the measured deflection, and the exact model."""
    u = steps(seconds)
    truth = free_model(**{'deflection_sensor.noise_std': 2e-8,
                          'deflection_sensor.resolution': 0.0})
    out = simulate(truth, u, seed=seed)
    y = out['deflection']
    if y_change is not None:
        y = y + y_change(y, np.arange(u.size) / FS)
    return Recording.from_arrays(u, FS, force=out['force'], deflection=y), free_model()


def write_bag(rec, model, directory):
    """``rec`` as a bag and ``model`` as a params file in ``directory``."""
    n = len(rec)
    f, y = rec.outputs['force'], rec.outputs['deflection']
    sim = SimResult(t=rec.t, force=f, deflection=y, force_true=f, deflection_true=y,
                    in_contact=np.zeros(n, bool), voltage=rec.voltage, psi=np.zeros(n))
    write_simulation_bag(str(directory / 'bag'), sim, rec.voltage)
    dump_params_file(directory / 'model.yaml', {'cantilever': model})
    return str(directory / 'bag'), str(directory / 'model.yaml')


def vibration(share, f_lo=30.0, f_hi=60.0, seed=5):
    """A floor vibration: band-limited noise, ``share`` of the output's RMS, that the
    voltage does not drive (no candidate has it)."""
    def change(y, t):
        b, a = sps.butter(2, [f_lo / (FS / 2), f_hi / (FS / 2)], 'band')
        d = sps.lfilter(b, a, np.random.default_rng(seed).standard_normal(y.size))
        return d * share * np.std(y) / np.std(d)
    return change


def test_clean_recording_is_none_and_its_residual_the_sensor_noise():
    rec, model = recorded()
    d = diagnose(rec, model, workers=1)
    assert d.verdict == ['none']
    assert d.residual.kind == 'noise' and not d.residual.material
    assert 'the held-out residual is the sensor noise' in d.sentence
    js = d.to_json()
    assert js['residual']['kind'] == 'noise' and js['summary'] == d.sentence


def test_a_disturbance_outside_the_vocabulary_is_unexplained_with_its_share():
    """5 % of the output's RMS from a 30-60 Hz vibration the voltage does not drive:
    no candidate explains it, the verdict is `unexplained` (not `none`, not a name),
    the rest is located in frequency and said to be driven by another input or a
    disturbance, with its share of the output (RMS)."""
    rec, model = recorded(vibration(0.05))
    d = diagnose(rec, model, workers=1)
    assert d.verdict == ['unexplained'], [(f.effect, f.evidence) for f in d.findings[:3]]
    r = d.residual
    assert r.material and r.ideal_fit_gain > FLOOR_POINTS
    assert r.structured_share_of_output == pytest.approx(0.05, rel=0.2)
    assert r.input_driven_share < 0.2
    assert r.uncorrelated_share_of_output == pytest.approx(0.05, rel=0.25)
    assert 20 <= r.bands[0]['f_peak'] <= 70 and r.bands[0]['share'] > 0.8
    assert 'another input or a disturbance drives' in d.sentence
    assert d.findings[0].effect == 'unexplained' and d.findings[0].accepted
    js = d.to_json()
    assert js['verdict'] == ['unexplained'] and js['residual']['material']
    assert js['residual']['uncorrelated_share_of_output'] == pytest.approx(
        r.uncorrelated_share_of_output, abs=1e-4)


def test_a_structured_rest_below_the_practical_floor_stays_none():
    """A sensor nonlinearity worth under half a point of held-out fit: structured (far
    above the noise), but below the stated floor: `none`, and it says so."""
    def cubic(y, t):
        m = np.max(np.abs(y))
        return 0.04 * m * (y / m) ** 3
    rec, model = recorded(cubic)
    d = diagnose(rec, model, workers=1)
    assert d.verdict == ['none']
    assert d.residual.kind == 'below_floor'
    assert d.residual.excess_sigmas > 10 and d.residual.ideal_fit_gain < FLOOR_POINTS
    assert f'below the practical floor of {FLOOR_POINTS:g} points' in d.sentence


def test_the_command_line_says_the_verdict_in_one_sentence(tmp_path, capsys):
    bag, model = write_bag(*recorded(vibration(0.05), seconds=3.0), tmp_path)
    js = tmp_path / 'd.json'
    assert main(['diagnose', bag, '--model', model, '--json',
                 str(js), '--report', str(tmp_path / 'rep'), '--quiet', '--workers',
                 '1']) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith('verdict: unexplained (') and 'another input or a disturbance' \
        in first
    d = json.loads(js.read_text())
    assert d['verdict'] == ['unexplained'] and 'another input' in d['summary']
    summary = (tmp_path / 'rep' / 'summary.md').read_text()
    assert f'**In one sentence**: {d["summary"]}.' in summary


@pytest.mark.parametrize('option', ['--skip', '--preroll'])
@pytest.mark.parametrize('value', ['nan', 'inf', '-inf'])
def test_skip_and_preroll_refuse_non_finite_values(option, value, tmp_path, capsys):
    bag, model = write_bag(*recorded(seconds=0.5), tmp_path)
    with pytest.raises(SystemExit) as exit_:          # argparse: usage, then one error line
        main(['diagnose', bag, '--model', model, f'{option}={value}', '--quiet'])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith('piezo-force diagnose: error: argument ' + option), err
    assert 'finite' in err[-1], err


# ---------------------------------------------------------------- admissible fits
def test_every_candidate_declares_its_ranges():
    case = generate_case(CaseSpec(7, ('delay',), 'steps', 'free', seed=3))
    d = diagnose(case.recording, case.model, workers=1)
    for name, cls in CANDIDATES.items():
        ranges = cls().ranges(d.baseline)
        assert ranges, name
        assert all(lo < hi for lo, hi in ranges.values()), name
    assert outside_ranges(d.to_json()['findings']) == []


def test_a_fit_outside_its_declared_range_is_rejected_with_the_reason(monkeypatch):
    """The same delay case, with the delay's declared range narrowed below the true
    delay: the fit is rejected (not named, no parameters reported) and its finding says
    why; on the old code the range did not exist and `delay` was named."""
    case = generate_case(CaseSpec(7, ('delay',), 'steps', 'free', seed=3))
    true_delay = case.truth['delay.time']
    monkeypatch.setattr(Delay, 'ranges', lambda self, ctx: {
        'delay.time': (0.0, 0.25 * true_delay)})
    d = diagnose(case.recording, case.model, workers=1)
    assert 'delay' not in d.verdict
    (f,) = [f for f in d.findings if f.effect == 'delay']
    assert 'fit rejected: delay.time' in f.evidence and 'outside what a real device' \
        in f.evidence
    assert f.parameters == {}
    assert outside_ranges(d.to_json()['findings']) == []


def test_a_creep_fit_is_rejected_when_its_total_exceeds_the_static_gain():
    from piezo_force_control.diagnose.candidate import CandidateFit
    from piezo_force_control.diagnose.candidates.creep import MAX_CREEP_SHARE, Creep
    case = generate_case(CaseSpec(7, ('delay',), 'steps', 'free', seed=3))
    d = diagnose(case.recording, case.model, workers=1, candidates=['delay'])
    ctx = d.baseline
    dp = float(ctx.replay.params_with({})['dynamics.dp'])

    def fit(gains):
        return CandidateFit('creep', {}, {'creep.gains': gains,
                                          'creep.time_constants': [0.1] * len(gains)},
                            2, ctx.baseline, {})
    assert Creep().inadmissible(ctx, fit([0.1 * dp, 0.2 * dp])) is None
    assert 'creep.gains = -' in Creep().inadmissible(ctx, fit([-0.05 * dp, 0.2 * dp]))
    assert 'total' in Creep().inadmissible(ctx, fit([0.3 * dp, (MAX_CREEP_SHARE) * dp]))


# ---------------------------------------------------------------- burn-in, loop or lag
def test_the_burn_in_is_found_from_a_rest_then_a_jump_into_a_sine():
    """At rest 3 s, then a 1 Hz sine started mid-swing (as the 150 V actuator's run):
    the burn-in runs until the voltage has passed its maximum and minimum; a held step
    (a creep test) and a recording that starts moving have none."""
    from piezo_force_control.diagnose.replay import find_burn_in
    fs = 1000.0
    t = np.arange(int(10 * fs)) / fs
    u = np.where(t < 3.0, 0.0, 150.0 * np.sin(2 * np.pi * (t - 3.0) + 2.0))
    seconds, why = find_burn_in(u, fs)
    # from 3 s at phase 2 rad: the minimum at 3.0 + (3pi/2 - 2)/(2 pi) = 3.43 s, then the
    # maximum at 3.93 s (within 2 % of the range: a little earlier)
    assert 3.8 < seconds < 3.95 and 'at rest for 3 s' in why
    step = np.where(t < 0.5, 0.0, np.where(t < 6.0, 30.0, 10.0))
    assert find_burn_in(step, fs) == (0.0, '')
    assert find_burn_in(40.0 * np.sin(2 * np.pi * 0.5 * t), fs) == (0.0, '')


@pytest.mark.parametrize('effect, loop', [('creep', False), ('delay', False),
                                          ('hysteresis', True)])
def test_turning_points_tell_a_loop_from_a_lag(effect, loop):
    """At the voltage's turning points a lag leaves a residual linear in the time from
    the turning point, a rate-independent loop one with a corner (tau |tau|)."""
    from piezo_force_control.diagnose import DiagnosisContext, Replay
    from piezo_force_control.diagnose.candidates.hysteresis import turning_point_statistic
    case = generate_case(CaseSpec(3, (effect,), 'sine', 'free', seed=1))
    ctx = DiagnosisContext(case.recording, Replay(case.model, case.recording))
    stat = turning_point_statistic(ctx, ctx.primary)
    assert stat['turning_points'] >= 4
    assert stat['rate_independent'] is loop, stat
    if not loop:
        assert stat['lag_share'] > 10 * stat['loop_share']
