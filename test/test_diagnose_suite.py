"""The proof: recordings with a concealed effect (2-5 % of the output's RMS, under sensor
noise, hysteresis and creep), with two, and clean ones (``diagnose.suite``, seeded).

Default run: the reduced suite (one case per effect, one pair, three clean). The full
suite (9 effects x 8 cases, 16 pairs, 24 clean) is marked slow; bench/bench_diagnose.py
runs it and writes the confusion table."""
import numpy as np
import pytest

from admissible import outside_ranges
from piezo_force_control.diagnose import diagnose
from piezo_force_control.diagnose.suite import (EFFECTS, generate_case, reduced_specs,
                                                suite_specs)

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy

REDUCED = reduced_specs(0)


def held_out_improved(d):
    gains = [d.fit_after[k] - d.fit_before[k] for k in d.signals]
    return float(np.mean(gains)) > 0.0 and min(gains) > -0.05


def test_reduced_suite_covers_every_effect():
    covered = {e for s in REDUCED for e in s.effects}
    assert covered == set(EFFECTS)
    assert any(len(s.effects) == 2 for s in REDUCED)
    assert sum(1 for s in REDUCED if not s.effects) >= 3


@pytest.mark.parametrize('spec', REDUCED, ids=[f'{s.label}-{s.excitation}-{s.mode}'
                                               for s in REDUCED])
def test_reduced_suite_case(spec):
    case = generate_case(spec)
    for effect, size in case.sizes.items():
        assert 0.018 <= size <= 0.055, (effect, size)          # small: 2-5 % of the RMS
    d = diagnose(case.recording, case.model, workers=2)
    # every fitted value within the range its candidate declares (a real device's)
    assert outside_ranges(d.to_json()['findings']) == [], case.describe()
    if not spec.effects:
        assert d.verdict == ['none'], case.describe()
        assert d.fit_after == d.fit_before
        assert d.findings[0].effect == 'none' and d.findings[0].confidence > 0.9
        return
    assert d.verdict[0] in spec.effects, (case.describe(), d.verdict)
    assert d.findings[0].effect == d.verdict[0]
    assert set(d.verdict) <= set(spec.effects), (case.describe(), d.verdict)
    if len(spec.effects) == 2:
        assert set(d.verdict) == set(spec.effects), (case.describe(), d.verdict)
    assert held_out_improved(d), (d.fit_before, d.fit_after)
    # the augmented model's residual is white again on the held-out part
    k = d.signals[0]
    assert d.tests_after[k]['whiteness']['max_abs'] < 0.5 * d.tests_before[k]['whiteness'][
        'max_abs']


@pytest.mark.slow
@pytest.mark.timeout(1800)          # 112 diagnoses: 3-10 min, more on a loaded machine
def test_full_suite_meets_the_rates():
    """>= 90 % named first, held-out fit improved in each, >= 95 % none on clean, and
    no finding with a fitted value outside its declared range."""
    named = improved = effect_cases = clean_ok = clean = 0
    for spec in suite_specs(0):
        case = generate_case(spec)
        d = diagnose(case.recording, case.model, workers=2)
        assert outside_ranges(d.to_json()['findings']) == [], case.describe()
        if spec.effects:
            effect_cases += 1
            named += d.verdict[0] in spec.effects
            improved += held_out_improved(d)
        else:
            clean += 1
            clean_ok += d.verdict == ['none']
    assert named / effect_cases >= 0.90
    assert improved == effect_cases
    assert clean_ok / clean >= 0.95
