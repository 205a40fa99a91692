"""``piezo-force diagnose`` on the measured recordings shipped in ``data/real/``.

None of these was made by this project and none has a force sensor: all are voltage ->
displacement. Each goes through the project's own chain, as a user's lab data would:
``piezo-force import`` (DAQ table -> bag), ``piezo-force identify`` (-> a cantilever params
file), then ``piezo-force diagnose`` against that model (a held-out part of the recording
scores the fit before and after). Two corrections to the identified files, stated in the
results: ``object.preset`` is set to ``none`` (free-tip recordings; ``identify`` fits with
no object but writes the default ``flexible``), and for the fine-steering mirror, whose
multisine has no slow sine for ``alpha_o``, ``dynamics.dp`` is set to the least-squares
gain of the identified D(s) on the identification recording.

Each recording is diagnosed against the identified simulator model and, for the two slow
sine recordings, also against the paper's nominal model (Eq. 18: alpha_o U through D(s),
no hysteresis, creep or delay) and the identified model with only its hysteresis block
switched off, whose missing physics the diagnosis should name. No ``--skip`` is passed:
the recordings go through diagnose as a user has them (it finds a burn-in itself).

``python bench/real_data_diagnose.py OUT_DIR`` reproduces the README's real-data table.

``run_real(out_dir)`` returns one entry per recording and model (verdict, findings,
held-out fit before/after, notes) and leaves the reports (plots + summary.md) under
``out_dir``.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from piezo_force_control.cli import main  # noqa: E402
from piezo_force_control.params import dump_params_file, load_params_sections  # noqa: E402

#: the recordings shipped in data/real/ (PIEZO_REAL_DATA: another copy, same layout)
REAL = os.path.abspath(os.environ.get('PIEZO_REAL_DATA')
                       or os.path.join(ROOT, 'data', 'real'))


def _cli(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def _fix_model(path: str, out: str, dp_from: tuple[str, str] | None = None,
               nominal: bool = False, no_hysteresis: bool = False) -> dict:
    """Copy an identified params file with ``object.preset: none`` (and ``dp`` fitted).

    ``nominal``: the paper's nominal model instead (Eq. 18: alpha_o U through D(s), no
    hysteresis, creep or delay), with the identified alpha_o. ``no_hysteresis``: the
    identified model with only its hysteresis block switched off.
    """
    sections = load_params_sections(path)
    cant = dict(sections['cantilever'])
    changes = {'object.preset': 'none'}
    if no_hysteresis:
        changes['hysteresis.enabled'] = False
    if nominal:
        changes.update({'hysteresis.enabled': False, 'creep.enabled': False,
                        'delay.enabled': False,
                        'dynamics.dp': float(sections['controller']['model.alpha_o'])})
    cant.update(changes)
    if dp_from is not None:
        from piezo_force_control.recording import load_recording
        from piezo_force_control.diagnose.replay import Replay
        rec = load_recording(dp_from[0], signals=('voltage', 'force', 'deflection'))
        replay = Replay(cant, rec)
        p = replay.run().outputs['deflection']
        y = rec.outputs['deflection']
        pc, yc = p - p.mean(), y - y.mean()
        scale = float(np.dot(pc, yc) / np.dot(pc, pc))
        cant['dynamics.dp'] = float(cant.get('dynamics.dp', 5.9438611e-07)) * scale
        changes['dynamics.dp'] = cant['dynamics.dp']
    sections['cantilever'] = cant
    dump_params_file(out, sections, header=f'identified by piezo-force identify, then: '
                                           f'{json.dumps(changes)}')
    return changes


DATASETS = [
    {'name': 'piezo-actuator-150V-1Hz',
     'what': 'piezo actuator, 150 V 1 Hz sine, 5 kHz (identified and diagnosed on the same '
             'recording, taken whole: diagnose finds the burn-in, the rest then the '
             'voltage passing its extremes, from the recording)',
     'import': [('act', 'piezo-actuator-150V-1Hz/hysteresis_v_150_1hz.csv',
                 ['--time', '2', '--deflection', '3', '--deflection-unit', 'um',
                  '--voltage', '4'])],
     'identify': 'act', 'diagnose': [('act', None)], 'nominal': True,
     'no_hysteresis': True},
    {'name': 'piezo-micromanipulator',
     'what': 'flexure micromanipulator, capacitive sensor, 200 Hz; identified on '
             'Model_Vi_Do (1 Hz sine), diagnosed on Test_Vi_Do_Di (the compensation run)',
     'import': [('mm_model', 'piezo-micromanipulator/Model_Vi_Do.dat',
                 ['--rate', '200', '--voltage', '1', '--deflection', '5',
                  '--deflection-unit', 'um']),
                ('mm_test', 'piezo-micromanipulator/Test_Vi_Do_Di.dat',
                 ['--rate', '200', '--voltage', '1', '--deflection', '5',
                  '--deflection-unit', 'um'])],
     'identify': 'mm_model', 'diagnose': [('mm_test', None), ('mm_model', None)],
     'nominal': True, 'no_hysteresis': True},
    {'name': 'fsm-piezo-mirror',
     'what': 'fine-steering mirror, actuator 1 -> point 1, 6.4 kHz multisines; identified '
             'on the 300 mV training realisation 0, diagnosed on the 300 mV and 100 mV test '
             'realisation 0 (the other two actuators are driven too: their share of the '
             'output is input-uncorrelated to this model); point 1 moves opposite to '
             'actuator 1, so the displacement is imported with --scale deflection=-1 '
             '(dp > 0)',
     'import': [(name, f'fsm-piezo-mirror/u_{lvl}.npy',
                 ['--deflection-npy', os.path.join(REAL, 'fsm-piezo-mirror', f'y_{lvl}.npy'),
                  '--rate', '6400', '--channel', '0', '--realisation', '0',
                  '--scale', 'deflection=-1'])
                for name, lvl in (('fsm_train', '300mV_train'), ('fsm_test300', '300mV_test'),
                                  ('fsm_test100', '100mV_test'))],
     'identify': 'fsm_train', 'dp_fit': True,
     'diagnose': [('fsm_test300', None), ('fsm_test100', None)]},
]


def run_real(out_dir: str | None = None, only: list[str] | None = None) -> dict:
    """Import, identify and diagnose every real recording (see module docstring)."""
    if not os.path.isdir(REAL):
        return {'skipped': f'no real data at {REAL}'}
    out_dir = out_dir or tempfile.mkdtemp(prefix='diagnose_real_')
    os.makedirs(out_dir, exist_ok=True)
    work = tempfile.mkdtemp(prefix='diagnose_real_work_')
    results = {'reports': out_dir}
    for ds in DATASETS:
        if only and ds['name'] not in only:
            continue
        entry = {'what': ds['what'], 'runs': []}
        results[ds['name']] = entry
        for name, table, flags in ds['import']:
            code, _, err = _cli(['import', os.path.join(REAL, table), '--out',
                                 os.path.join(work, name), *flags])
            if code:
                entry['error'] = err.strip()
                break
        if 'error' in entry:
            continue
        ident = os.path.join(work, ds['name'] + '_identified.yaml')
        ident_json = os.path.join(work, ds['name'] + '_identified.json')
        code, _, err = _cli(['identify', os.path.join(work, ds['identify']), '--out', ident,
                             '--json', ident_json])
        if code:
            entry['error'] = err.strip()
            continue
        model = os.path.join(out_dir, ds['name'] + '_model.yaml')
        bag_ident = os.path.join(work, ds['identify'])
        entry['model_corrections'] = _fix_model(
            ident, model, (bag_ident, 'deflection') if ds.get('dp_fit') else None)
        runs = [(name, skip, model, '') for name, skip in ds['diagnose']]
        if ds.get('nominal'):
            nominal = os.path.join(out_dir, ds['name'] + '_nominal_model.yaml')
            entry['nominal_model'] = _fix_model(ident, nominal, nominal=True)
            runs += [(name, skip, nominal, '_nominal') for name, skip in ds['diagnose']]
        if ds.get('no_hysteresis'):
            nohyst = os.path.join(out_dir, ds['name'] + '_nohyst_model.yaml')
            entry['nohyst_model'] = _fix_model(ident, nohyst, no_hysteresis=True)
            runs += [(name, skip, nohyst, '_nohyst') for name, skip in ds['diagnose']]
        labels = {'': 'identified', '_nominal': 'nominal (Eq. 18)',
                  '_nohyst': 'identified, hysteresis off'}
        for name, skip, model, suffix in runs:
            report = os.path.join(out_dir, name + suffix)
            js = os.path.join(work, name + suffix + '.json')
            aug = os.path.join(out_dir, name + suffix + '_augmented.yaml')
            # no --skip unless a dataset asks for one: diagnose finds the burn-in itself
            skip_args = [] if skip is None else ['--skip', str(skip)]
            code, out, err = _cli(['diagnose', os.path.join(work, name), '--model', model,
                                   *skip_args, '--report', report, '--json', js,
                                   '--out', aug, '--quiet'])
            run = {'recording': name, 'model': labels[suffix],
                   'skip_s': skip, 'returncode': code}
            if code:
                run['error'] = err.strip()
            else:
                d = json.load(open(js))
                details = json.load(open(os.path.join(report, 'details.json')))
                run.update({'verdict': d['verdict'], 'summary': d.get('summary'),
                            'burn_in': d.get('burn_in'), 'residual': d.get('residual'),
                            'fit_before': d['fit_before'],
                            'fit_after': d['fit_after'],
                            'improved': all(d['fit_after'][k] >= d['fit_before'][k]
                                            for k in d['fit_before']),
                            'findings': [{k: f[k] for k in ('effect', 'confidence',
                                                            'fit_gain', 'parameters',
                                                            'evidence')}
                                         for f in d['findings'][:3]],
                            'mismatch_windows': d['mismatch_windows'][:3],
                            'bands': details['bands'][:3], 'notes': details['notes'],
                            'seconds': details['seconds'], 'report': report})
            entry['runs'].append(run)
    return results


if __name__ == '__main__':
    target = sys.argv[1] if len(sys.argv) > 1 else None
    print(json.dumps(run_real(target, sys.argv[2:] or None), indent=1, default=str))
