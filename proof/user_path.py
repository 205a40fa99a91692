"""The user's path on reference devices: identify -> diagnose, and the confusion table.

Each case: a device drawn within +-30 % of the paper's values (seeded), a concealed effect
(or none), a calibration variant and a test recording. The calibration bag (the paper's
experiments) goes through ``piezo-force identify``; where the case says the user's model
lacks a block (no sine: no hysteresis; a short hold: no creep) it is switched off in the
identified params; the object the user believes in is written in; then
``piezo-force diagnose`` runs on the test bag. Recorded: verdict, first named effect,
held-out fit before/after, timings.

Command line::

    python -m proof.user_path --out DIR [--quick] [--seed N] [--only NAME,...]

writes ``DIR/results.json`` and ``DIR/confusion.md`` with progress lines on stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from . import outside
from .acquisition import Amplifier, Channel
from .mechanics import MicroObject
from .recordings import MULTISINE_TONES, calibration_program, record, test_program, \
    write_bag
from .reference_device import WEIGHT_FORCE, ReferenceDevice, SecondModeSpec, \
    ThermalSpec, draw_device

EFFECTS = ('hysteresis', 'creep', 'object_dynamics', 'second_mode', 'delay', 'amplifier',
           'thermal_drift', 'sensor_dynamics', 'contact_nonlinearity')
#: effects outside the vocabulary (:mod:`proof.outside`): the right verdict is unexplained
OUTSIDE = tuple(outside.OUTSIDE)
CAL_VARIANTS = ('topic', 'force', 'flag', 'no_sine', 'short_hold')
ROOT = Path(__file__).resolve().parents[1]
CLI = ROOT / '.venv' / 'bin' / 'piezo-force'

#: the test recording each effect is shown on, and its calibration variant if forced
EFFECT_TEST = {
    'hysteresis': ('slow_sine', 'no_sine'),
    'creep': ('long_hold', 'short_hold'),
    'object_dynamics': ('object_multisine', None),
    'second_mode': ('multisine', None),
    'delay': ('multisine', None),
    'amplifier': ('multisine', None),
    'thermal_drift': ('long_hold', None),
    # pressed, so that force and deflection are both measured: on a free tip the
    # deflection alone cannot tell a lag after the plant from one before it (a nearly
    # linear plant commutes with both; see proof/BASELINE.md, phase 6)
    'sensor_dynamics': ('object_multisine', None),
    'contact_nonlinearity': ('object_staircase', None),
    'none': ('multisine', None),
    **{kind: ('multisine', None) for kind in OUTSIDE},
}


@dataclass
class Case:
    """One proof case."""

    name: str
    seed: int
    effect: str                    #: concealed effect, one of OUTSIDE, or 'none'
    calibration: str               #: one of CAL_VARIANTS
    test: str                      #: test recording kind (recordings.test_program)
    time_base: str = 'sim'         #: 'sim' or 'wall' (ros2 bag record) for the test bag
    test_duration: float | None = None


@dataclass
class Outcome:
    case: dict
    identify_ok: bool = False
    diagnose_ok: bool = False
    verdict: str | None = None
    first: str | None = None
    named: list = field(default_factory=list)
    findings: list = field(default_factory=list)
    fit_before: dict | None = None
    fit_after: dict | None = None
    identified: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    model_edits: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    error: str | None = None
    residual: dict | None = None


def _log(msg: str) -> None:
    print(f'[proof] {msg}', file=sys.stderr, flush=True)


# --- devices ---------------------------------------------------------------------------
def user_object(seed: int) -> MicroObject:
    """The object the user believes is in front of the tip (drawn, seeded)."""
    rng = np.random.default_rng(1000 + seed)
    return MicroObject(ke=float(rng.uniform(2500, 8000)), ce=float(rng.uniform(0.1, 0.3)),
                       me=float(rng.uniform(0.5e-6, 2e-6)), gap=0.0)


def hertz_object(user: MicroObject, alpha_o: float, sp: float, volts: float = 30.0
                 ) -> MicroObject:
    """A Hertz object whose secant stiffness at the ``volts`` operating point equals the
    user's linear ``ke`` (what a static press measures)."""
    c_op = alpha_o * volts / (1.0 + sp * user.ke)
    return MicroObject(ke=1.5 * user.ke, ce=user.ce, me=user.me, gap=user.gap, hertz=True,
                       c_ref=c_op)


def devices(case: Case):
    """(calibration device spec, test device spec, user's object or None, truth dict)."""
    base = draw_device(case.seed)
    rng = np.random.default_rng(7919 * case.seed + EFFECTS.index(case.effect)
                                if case.effect in EFFECTS else 7919 * case.seed + 99)
    truth: dict = {'effect': case.effect, 'alpha_o': base.alpha_o, 'alpha_e': base.alpha_e,
                   'sp': base.sp, 'a': base.a, 'b': base.b,
                   'creep_gamma': base.creep_gamma, 'creep_t0_s': base.creep_t0}
    cal, test = base, base.with_(seed=base.seed + 100)
    obj = user_object(case.seed) if case.test.startswith('object') else None
    if obj is not None:
        test = test.with_(obj=obj)
    e = case.effect
    if e == 'second_mode':
        f2 = float(rng.choice([t for t in MULTISINE_TONES if 2500 < t < 4500]))
        m2 = SecondModeSpec(frequency=f2, damping=float(rng.uniform(0.008, 0.015)),
                            weight=float(rng.uniform(0.02, 0.04)))
        cal, test = cal.with_(second_mode=m2), test.with_(second_mode=m2)
        truth.update(asdict(m2))
    elif e == 'delay':
        d = float(rng.uniform(0.3e-3, 0.6e-3))
        test = test.with_(input_delay=d)
        truth['delay_s'] = d
    elif e == 'amplifier':
        amp = Amplifier(bandwidth=float(rng.uniform(800, 1500)),
                        slew_rate=float(rng.uniform(2e4, 4e4)))
        test = test.with_(amplifier=amp)
        truth.update({'bandwidth_hz': amp.bandwidth, 'slew_v_per_s': amp.slew_rate})
    elif e == 'thermal_drift':
        th = ThermalSpec(amplitude=float(rng.uniform(0.03, 0.05)),
                         time_constant=float(rng.uniform(8.0, 15.0)))
        test = test.with_(thermal=th)
        truth.update({'thermal_amplitude': th.amplitude, 'thermal_tau_s': th.time_constant})
    elif e == 'sensor_dynamics':
        bw = float(rng.uniform(600, 1200))
        test = test.with_(deflection_channel=Channel(noise_std=4e-9, resolution=1e-9,
                                                     sensor_bandwidth=bw))
        truth['sensor_bandwidth_hz'] = bw
    elif e == 'object_dynamics':
        true_obj = MicroObject(ke=obj.ke * float(rng.uniform(0.4, 0.6)),
                               ce=obj.ce * float(rng.uniform(1.5, 2.5)),
                               me=obj.me * float(rng.uniform(2.0, 4.0)), gap=obj.gap)
        test = test.with_(obj=true_obj)
        truth['object'] = asdict(true_obj)
    elif e == 'contact_nonlinearity':
        true_obj = hertz_object(obj, base.alpha_o, base.sp)
        test = test.with_(obj=true_obj)
        truth['object'] = asdict(true_obj)
    elif e in OUTSIDE:
        truth.update({'share_of_rms': float(rng.uniform(0.04, 0.06)),
                      'band_hz': list(outside.OUTSIDE[e])})
    if obj is not None:
        truth['user_object'] = asdict(obj)
    return cal, test, obj, truth


# --- the CLI -----------------------------------------------------------------------------
def run_cli(args: list[str], log: Path, timeout: float = 900.0) -> int:
    """Run ``piezo-force ARGS`` as a user does; stdout and stderr into ``log``."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1')
    with open(log, 'w') as fh:
        proc = subprocess.run([str(CLI), *args], stdout=fh, stderr=subprocess.STDOUT,
                              env=env, timeout=timeout)
    return proc.returncode


def calibration_bag(case: Case, cal_spec, work: Path, cache: dict) -> tuple[Path, dict]:
    """The calibration bag and identify's params file (cached per device and variant)."""
    key = (case.seed, case.calibration, repr(cal_spec.second_mode))
    if key in cache:
        return cache[key]
    tag = f's{case.seed}_{case.calibration}' + ('_m2' if cal_spec.second_mode else '')
    d = work / f'cal_{tag}'
    d.mkdir(parents=True, exist_ok=True)
    v = case.calibration
    prog = calibration_program(sine=(v != 'no_sine'), hold=(0.5 if v == 'short_hold' else 10.0))
    t0 = time.perf_counter()
    sig = record(ReferenceDevice(cal_spec), prog)
    bag = d / 'bag'
    write_bag(bag, sig, force=(v == 'force'), tip_load=(v in ('topic', 'no_sine',
                                                             'short_hold')))
    t1 = time.perf_counter()
    args = ['identify', str(bag), '--out', str(d / 'params.yaml'), '--json',
            str(d / 'identify.json')]
    if v == 'flag':
        args += ['--weight-force', str(WEIGHT_FORCE)]
    rc = run_cli(args, d / 'identify.log')
    t2 = time.perf_counter()
    info = {'rc': rc, 'dir': str(d), 'record_s': t1 - t0, 'identify_s': t2 - t1}
    if rc == 0:
        j = json.loads((d / 'identify.json').read_text())
        info['summary'] = {k: (j[k]['value'] if isinstance(j.get(k), dict) else None)
                           for k in ('alpha_o', 'alpha_e', 'sp', 'a', 'b')}
        sim = j.get('simulator') or {}
        info['simulator_fit'] = sim.get('fit_percent')
        info['simulator_ok'] = sim.get('ok')
        info['simulator_params'] = sim.get('params')
        info['nominal_fit'] = j.get('model_fit_percent')
        info['segments'] = [(s['kind'], s['start_s'], s['stop_s'])
                            for s in j.get('segments', [])]
    cache[key] = (d / 'params.yaml', info)
    return cache[key]


def user_model(params: Path, out: Path, case: Case, obj: MicroObject | None) -> dict:
    """The user's model for the test: identify's params, with the blocks the calibration
    did not give switched off and the believed object written in."""
    doc = yaml.safe_load(params.read_text())
    p = doc['cantilever']['ros__parameters']
    edits = {}
    if case.calibration == 'no_sine':
        p['hysteresis']['enabled'] = False
        edits['hysteresis.enabled'] = False
    if case.calibration == 'short_hold':
        p['creep']['enabled'] = False
        edits['creep.enabled'] = False
    if obj is None:
        p['object'].update({'preset': 'none'})
        edits['object.preset'] = 'none'
    else:
        p['object'].update({'preset': 'custom', 'stiffness': float(obj.ke),
                            'damping': float(obj.ce), 'mass': float(obj.me),
                            'gap': float(obj.gap)})
        edits['object'] = asdict(obj)
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return edits


def _first(j: dict) -> tuple[str | None, list]:
    """(first effect the verdict names or None, every named effect): the verdict lists
    the blocks kept, in order; ``findings`` also holds the candidates tried."""
    verdict = j.get('verdict')
    if isinstance(verdict, str):
        named = [] if verdict in ('', 'none') else [verdict]
    else:
        named = [v if isinstance(v, str) else (v.get('effect') if isinstance(v, dict)
                                               else str(v)) for v in (verdict or [])]
        named = [n for n in named if n and n != 'none']
    return (named[0] if named else None), named


def run_case(case: Case, work: Path, cache: dict) -> Outcome:
    """Run one case through identify and diagnose."""
    out = Outcome(case=asdict(case))
    t_start = time.perf_counter()
    try:
        cal_spec, test_spec, obj, truth = devices(case)
        out.truth = truth
        params, info = calibration_bag(case, cal_spec, work, cache)
        out.identified = info
        out.seconds['identify'] = info['identify_s']
        out.seconds['record_calibration'] = info['record_s']
        if info['rc'] != 0:
            out.error = f'identify exited {info["rc"]} (see {info["dir"]}/identify.log)'
            return out
        out.identify_ok = True
        d = work / case.name
        d.mkdir(parents=True, exist_ok=True)
        out.model_edits = user_model(params, d / 'model.yaml', case, obj)
        t0 = time.perf_counter()
        prog = test_program(case.test, case.test_duration, seed=case.seed)
        sig = record(ReferenceDevice(test_spec), prog)
        if case.effect in OUTSIDE:
            sig = outside.apply(case.effect, sig, truth['share_of_rms'], case.seed,
                                test_spec.a, test_spec.b)
        write_bag(d / 'bag', sig, force=True, time_base=case.time_base, seed=case.seed)
        t1 = time.perf_counter()
        out.seconds['record_test'] = t1 - t0
        rc = run_cli(['diagnose', str(d / 'bag'), '--model', str(d / 'model.yaml'),
                      '--out', str(d / 'augmented.yaml'), '--json',
                      str(d / 'diagnose.json')], d / 'diagnose.log')
        out.seconds['diagnose'] = time.perf_counter() - t1
        if rc != 0:
            out.error = f'diagnose exited {rc} (see {d}/diagnose.log)'
            return out
        j = json.loads((d / 'diagnose.json').read_text())
        out.diagnose_ok = True
        out.verdict = json.dumps(j.get('verdict'))
        out.findings = [{k: f.get(k) for k in ('effect', 'confidence', 'fit_gain')}
                        for f in j.get('findings') or []]
        out.first, out.named = _first(j)
        out.residual = j.get('residual')
        out.fit_before, out.fit_after = j.get('fit_before'), j.get('fit_after')
    except Exception as exc:          # a case that crashes is a result, not the end
        out.error = f'{type(exc).__name__}: {exc}'
    finally:
        out.seconds['total'] = time.perf_counter() - t_start
    return out


# --- the suites ----------------------------------------------------------------------------
def full_cases(seed: int = 0, seeds_per_effect: int = 2) -> list[Case]:
    """Every effect on ``seeds_per_effect`` devices, clean devices over the calibration
    variants and test recordings, and a ``ros2 bag record`` twin."""
    cases = []
    rot = ('topic', 'flag', 'force')
    for i in range(seeds_per_effect):
        s = seed + i
        for e in EFFECTS:
            test, forced = EFFECT_TEST[e]
            cal = forced or rot[(i + EFFECTS.index(e)) % 3]
            dur = 30.0 if e == 'thermal_drift' else None
            cases.append(Case(f'{e}_s{s}', s, e, cal, test, test_duration=dur))
    clean = [('topic', 'multisine'), ('force', 'slow_sine'), ('flag', 'long_hold'),
             ('topic', 'object_multisine'), ('flag', 'multisine'),
             ('force', 'object_staircase')]
    for j, (cal, test) in enumerate(clean):
        s = seed + (j % seeds_per_effect)
        cases.append(Case(f'none_{test}_{cal}_s{s}', s, 'none', cal, test))
    cases.append(Case(f'object_dynamics_s{seed}_wall', seed, 'object_dynamics',
                      rot[EFFECTS.index('object_dynamics') % 3], 'object_multisine',
                      time_base='wall'))
    for i in range(seeds_per_effect):
        s = seed + i
        for j, kind in enumerate(OUTSIDE):
            cases.append(Case(f'{kind}_s{s}', s, kind, rot[(i + j) % 3], 'multisine'))
    return cases


def quick_cases(seed: int = 0) -> list[Case]:
    """A small subset: two clean devices and three effects on one device."""
    return [Case(f'none_multisine_topic_s{seed}', seed, 'none', 'topic', 'multisine'),
            Case(f'delay_s{seed}', seed, 'delay', 'topic', 'multisine'),
            Case(f'second_mode_s{seed}', seed, 'second_mode', 'topic', 'multisine'),
            Case(f'hysteresis_s{seed}', seed, 'hysteresis', 'no_sine', 'slow_sine'),
            Case(f'none_object_multisine_topic_s{seed}', seed, 'none', 'topic',
                 'object_multisine')]


def confusion(outcomes: list[Outcome]) -> dict:
    """Confusion counts (true effect -> named first or 'none'), and the rates."""
    cols = list(EFFECTS) + ['none', 'unexplained', 'error']
    table: dict = {}
    for o in outcomes:
        true = o.case['effect']
        named = 'error' if not o.diagnose_ok else (o.first or 'none')
        if named not in cols:
            cols.append(named)
        table.setdefault(true, {})
        table[true][named] = table[true].get(named, 0) + 1
    eff = [o for o in outcomes if o.case['effect'] in EFFECTS]
    clean = [o for o in outcomes if o.case['effect'] == 'none']
    out_ = [o for o in outcomes if o.case['effect'] in OUTSIDE]
    hit = sum(1 for o in eff if o.diagnose_ok and o.first == o.case['effect'])
    ok_none = sum(1 for o in clean if o.diagnose_ok and not o.first)
    ok_unexplained = sum(1 for o in out_ if o.diagnose_ok and o.first == 'unexplained')
    return {'columns': cols, 'table': table,
            'effect_rate': [hit, len(eff)], 'clean_none_rate': [ok_none, len(clean)],
            'unexplained_rate': [ok_unexplained, len(out_)]}


def _fit_str(fit) -> str:
    if not isinstance(fit, dict):
        return '-'
    parts = []
    for k, v in fit.items():
        if isinstance(v, (int, float)) and v is not None:
            parts.append(f'{k} {v:.1f}')
    return ', '.join(parts) or '-'


def markdown(outcomes: list[Outcome], conf: dict) -> str:
    short = {'hysteresis': 'hyst', 'creep': 'creep', 'object_dynamics': 'object',
             'second_mode': 'mode2', 'delay': 'delay', 'amplifier': 'amp',
             'thermal_drift': 'thermal', 'sensor_dynamics': 'sensor',
             'contact_nonlinearity': 'contact_nl', 'none': 'none', 'error': 'error',
             'unexplained': 'unexpl.'}
    cols = conf['columns']
    lines = ['| true \\ named | ' + ' | '.join(short.get(c, c) for c in cols) + ' | rate |',
             '|---|' + '---|' * (len(cols) + 1)]
    for true in list(EFFECTS) + ['none'] + list(OUTSIDE):
        row = conf['table'].get(true)
        if not row:
            continue
        n = sum(row.values())
        good = row.get('unexplained' if true in OUTSIDE else true, 0)
        lines.append(f'| {true} | ' + ' | '.join(str(row.get(c, '.')) for c in cols)
                     + f' | {good}/{n} |')
    e, c = conf['effect_rate'], conf['clean_none_rate']
    x = conf.get('unexplained_rate', [0, 0])
    lines += ['', f'Effect named first: {e[0]}/{e[1]}; `none` on clean devices: '
                  f'{c[0]}/{c[1]}; `unexplained` on effects outside the vocabulary: '
                  f'{x[0]}/{x[1]}.', '',
              '| case | calibration | test | first named | all named | fit before | '
              'fit after | identify s | diagnose s | error |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for o in outcomes:
        cs = o.case
        lines.append(f"| {cs['name']} | {cs['calibration']} | {cs['test']}"
                     f"{' (wall)' if cs['time_base'] == 'wall' else ''} | {o.first or 'none'}"
                     f" | {', '.join(map(str, o.named)) or '-'} | {_fit_str(o.fit_before)} | "
                     f"{_fit_str(o.fit_after)} | {o.seconds.get('identify', 0):.0f} | "
                     f"{o.seconds.get('diagnose', 0):.0f} | {o.error or ''} |")
    return '\n'.join(lines) + '\n'


def run_suite(cases: list[Case], out: Path) -> dict:
    """Run the cases, write ``results.json`` and ``confusion.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    work = out / 'work'
    cache: dict = {}
    outcomes = []
    t0 = time.perf_counter()
    for i, case in enumerate(cases, 1):
        _log(f'{i}/{len(cases)} {case.name}: calibration {case.calibration}, '
             f'test {case.test} ({case.time_base})')
        o = run_case(case, work, cache)
        outcomes.append(o)
        # partial results after every case: a long run that is stopped still reports
        (out / 'results.partial.json').write_text(
            json.dumps([asdict(x) for x in outcomes], indent=1, default=str))
        _log(f'    -> first {o.first or "none"} (named {o.named}), '
             f'fit {_fit_str(o.fit_before)} -> {_fit_str(o.fit_after)}, '
             f'{o.seconds.get("total", 0):.0f} s' + (f', ERROR {o.error}' if o.error else ''))
    conf = confusion(outcomes)
    result = {'confusion': conf, 'cases': [asdict(o) for o in outcomes],
              'seconds': time.perf_counter() - t0}
    (out / 'results.json').write_text(json.dumps(result, indent=1, default=str))
    (out / 'confusion.md').write_text(markdown(outcomes, conf))
    _log(f'effect named first {conf["effect_rate"]}, clean none {conf["clean_none_rate"]}, '
         f'unexplained {conf["unexplained_rate"]}, '
         f'{result["seconds"]:.0f} s -> {out}')
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m proof.user_path', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', required=True, type=Path, help='output directory')
    ap.add_argument('--quick', action='store_true', help='the quick subset (~5 cases)')
    ap.add_argument('--seed', type=int, default=0, help='first device seed')
    ap.add_argument('--only', default='', help='comma-separated case names')
    a = ap.parse_args(argv)
    cases = quick_cases(a.seed) if a.quick else full_cases(a.seed)
    if a.only:
        want = set(a.only.split(','))
        cases = [c for c in cases if c.name in want]
    run_suite(cases, a.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
