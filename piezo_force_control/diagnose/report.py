"""The diagnosis report: PNG plots, a one-minute Markdown summary, the augmented model.

:func:`write_report` fills a directory (written as ``DIR.partial`` and renamed, so a
reader never sees half a report) with

- ``summary.md``: verdict, held-out fit before/after, findings with their evidence, where
  the mismatch is (time windows, frequency bands, regimes), residual tests, the parameter
  changes;
- ``overlay.png``: recording, model and augmented model overlaid, whole run and a zoom
  on the main mismatch window;
- ``residual.png``: the residual before and after, the located windows shaded;
- ``spectrum.png``: the residual spectrum before and after against the noise floor, the
  bands shaded, and the input-residual coherence;
- ``regimes.png``: where the residual energy sits by operating regime;
- ``details.json``: every candidate of every iteration with its scores.

:func:`augmented_params_file` writes the model's params file with the accepted blocks.
"""
from __future__ import annotations

import datetime
import json
import os
import shutil
from typing import Any

import numpy as np
from scipy import signal as sps

from ..errors import InputError
from ..params import dump_params_file, load_params_sections
from .engine import Diagnosis
from .localize import concentrated

UNITS = {'force': ('mN', 1e3), 'deflection': ('um', 1e6)}


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.4g}'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    return str(value)


# ---------------------------------------------------------------- params file
def augmented_params_file(diagnosis: Diagnosis, model_path: str, out_path: str,
                          source: str = '') -> dict[str, Any]:
    """Write the model's params file with the accepted blocks' parameters.

    Every section of ``model_path`` is kept; the ``cantilever`` section (or a new one)
    gets the changes. Returns the changes written.
    """
    if os.path.abspath(out_path) == os.path.abspath(model_path):
        raise InputError(f'{out_path}: --out must not overwrite the model file')
    sections = load_params_sections(model_path)
    key = next((k for k in sections if k == 'cantilever' or k.rsplit('/', 1)[-1] ==
                'cantilever'), None)
    if key is None:
        key = 'cantilever'
        sections[key] = {}
    changes = {k: v for k, v in diagnosis.changes.items()}
    sections[key] = dict(sections[key])
    sections[key].update(changes)
    verdict = ', '.join(diagnosis.verdict)
    when = datetime.datetime.now().isoformat(timespec='seconds')
    lines = [f'Augmented by piezo-force diagnose ({when}) from {source or "a recording"}',
             f'and {model_path}. Verdict: {verdict}.']
    for f in diagnosis.findings:
        if f.accepted and f.effect not in ('none', 'unexplained'):
            params = ', '.join(f'{k} = {_fmt(v)}' for k, v in f.parameters.items())
            lines.append(f'  {f.effect} (confidence {f.confidence:.2f}): {params}')
    dump_params_file(out_path, sections, header='\n'.join(lines))
    return changes


# ---------------------------------------------------------------- plots
def _decimate_for_plot(t: np.ndarray, *ys: np.ndarray, points: int = 6000):
    step = max(1, t.size // points)
    if step == 1:
        return (t,) + ys
    n = (t.size // step) * step
    out_t = t[:n].reshape(-1, step)[:, 0]
    outs = []
    for y in ys:
        blocks = y[:n].reshape(-1, step)
        # min/max envelope keeps spikes visible
        lo, hi = blocks.min(axis=1), blocks.max(axis=1)
        env = np.empty(2 * lo.size)
        env[0::2], env[1::2] = lo, hi
        outs.append(env)
    tt = np.repeat(out_t, 2)
    return (tt,) + tuple(outs)


def _plots(d: Diagnosis, directory: str) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    base, final = d.baseline, d.final
    t = base.t
    sig = d.signals
    files = []
    before = {k: base.prediction.outputs[k] + base.baseline.offsets[k] for k in sig}
    after = {k: final.prediction.outputs[k] + final.baseline.offsets[k] for k in sig}
    windows = d.windows
    span = t[-1] - t[0]
    if windows and windows[0]['t_end'] - windows[0]['t_start'] < 0.05 * span:
        w = windows[0]
        pad = 0.25 * (w['t_end'] - w['t_start']) + 5 * base.T
        z0, z1 = w['t_start'] - pad, w['t_end'] + pad
    else:
        # a short look (2 % of the run, at least 20 ms) where the residual is largest
        e = np.zeros(base.n)
        for k in sig:
            e += (base.residual[k] / base.scales[k]) ** 2
        w = max(int(0.02 * base.n), int(0.02 * base.fs), 10)
        smooth = np.convolve(e, np.ones(w) / w, mode='same')
        c = t[int(np.argmax(smooth))]
        half = 0.5 * w * base.T
        z0, z1 = max(t[0], c - half), min(t[-1], c + half)
    label = ', '.join(d.verdict)

    # overlay: whole run and zoom
    fig, axes = plt.subplots(len(sig), 2, figsize=(13, 3.4 * len(sig)), squeeze=False)
    for i, k in enumerate(sig):
        unit, scale = UNITS[k]
        y = base.y[k] * scale
        for j, (lo, hi) in enumerate(((t[0], t[-1]), (z0, z1))):
            ax = axes[i, j]
            m = (t >= lo) & (t <= hi)
            tt, yy, bb, aa = _decimate_for_plot(t[m], y[m], before[k][m] * scale,
                                                after[k][m] * scale)
            ax.plot(tt, yy, color='0.55', lw=1.0, label='recording')
            ax.plot(tt, bb, color='tab:red', lw=0.9, label='model')
            ax.plot(tt, aa, color='tab:blue', lw=0.9, ls='--', label=f'augmented ({label})')
            ax.set_ylabel(f'{k} ({unit})')
            ax.set_xlabel('time (s)')
            ax.grid(alpha=0.3)
            if j == 1:
                ax.set_title(f'zoom {lo:.4g}-{hi:.4g} s', fontsize=9)
            else:
                ax.set_title(f'{k}: held-out fit {d.fit_before[k]:.2f} % -> '
                             f'{d.fit_after[k]:.2f} %', fontsize=10)
        axes[i, 0].legend(fontsize=8, loc='best')
    fig.tight_layout()
    path = os.path.join(directory, 'overlay.png')
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append('overlay.png')

    # residual with windows
    fig, axes = plt.subplots(len(sig), 1, figsize=(13, 3.0 * len(sig)), squeeze=False)
    for i, k in enumerate(sig):
        unit, scale = UNITS[k]
        ax = axes[i, 0]
        rb = base.residual[k] * scale
        ra = final.residual[k] * scale
        tt, rbb, raa = _decimate_for_plot(t, rb, ra)
        ax.plot(tt, rbb, color='tab:red', lw=0.7, label='residual, model')
        ax.plot(tt, raa, color='tab:blue', lw=0.7, alpha=0.8, label='residual, augmented')
        for n, w in enumerate(windows):
            ax.axvspan(w['t_start'], w['t_end'], color='orange', alpha=0.25,
                       label='mismatch windows' if n == 0 else None)
        sigma = base.noise[k] * scale
        ax.axhline(3 * sigma, color='0.3', lw=0.6, ls=':')
        ax.axhline(-3 * sigma, color='0.3', lw=0.6, ls=':', label='+-3 sigma sensor noise')
        ax.set_ylabel(f'{k} residual ({unit})')
        ax.set_xlabel('time (s)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    fig.savefig(os.path.join(directory, 'residual.png'), dpi=110)
    plt.close(fig)
    files.append('residual.png')

    # spectra
    fig, axes = plt.subplots(2, len(sig), figsize=(6.5 * len(sig), 6.5), squeeze=False)
    for i, k in enumerate(sig):
        unit, scale = UNITS[k]
        f, pb = sps.welch(base.residual[k] * scale, fs=base.fs, nperseg=base.nperseg)
        _, pa = sps.welch(final.residual[k] * scale, fs=base.fs, nperseg=base.nperseg)
        level = 2 * (base.noise[k] * scale) ** 2 / base.fs
        ax = axes[0, i]
        ax.loglog(f[1:], pb[1:], color='tab:red', lw=0.9, label='residual, model')
        ax.loglog(f[1:], pa[1:], color='tab:blue', lw=0.9, label='residual, augmented')
        ax.axhline(level, color='0.3', ls=':', lw=0.8, label='sensor noise floor')
        for n, b in enumerate(d.bands):
            ax.axvspan(max(b['f_lo'], f[1]), b['f_hi'], color='orange', alpha=0.25,
                       label='mismatch bands' if n == 0 else None)
        ax.set_title(f'{k} residual spectrum', fontsize=10)
        ax.set_ylabel(f'PSD ({unit}^2/Hz)')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=8)
        ax = axes[1, i]
        _, cb = sps.coherence(base.u, base.residual[k], fs=base.fs, nperseg=base.nperseg)
        _, ca = sps.coherence(final.u, final.residual[k], fs=base.fs, nperseg=base.nperseg)
        ax.semilogx(f[1:], cb[1:], color='tab:red', lw=0.9, label='model')
        ax.semilogx(f[1:], ca[1:], color='tab:blue', lw=0.9, label='augmented')
        ax.set_ylim(0, 1.02)
        ax.set_xlabel('frequency (Hz)')
        ax.set_ylabel('coherence voltage-residual')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(directory, 'spectrum.png'), dpi=110)
    plt.close(fig)
    files.append('spectrum.png')

    # regimes
    rows = d.regimes
    if rows:
        fig, ax = plt.subplots(figsize=(11, 0.32 * len(rows) + 1.2))
        labels = [f'{r["regime"]}: {r["bin"]}' for r in rows]
        y = np.arange(len(rows))
        ax.barh(y - 0.2, [r['time_share'] for r in rows], height=0.4, color='0.7',
                label='share of the time')
        ax.barh(y + 0.2, [r['energy_share'] for r in rows], height=0.4, color='tab:red',
                label='share of the mismatch energy')
        ax.set_yticks(y)
        ax.set_yticklabels(labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3, axis='x')
        ax.legend(fontsize=8, loc='lower right')
        ax.set_title('where the mismatch sits (model before augmentation)', fontsize=10)
        fig.tight_layout()
        fig.savefig(os.path.join(directory, 'regimes.png'), dpi=110)
        plt.close(fig)
        files.append('regimes.png')
    return files


# ---------------------------------------------------------------- markdown
def summary_markdown(d: Diagnosis, model_path: str = '', files: list[str] | None = None,
                     augmented_path: str = '') -> str:
    rec = d.recording
    lines = []
    verdict = ', '.join(d.verdict)
    lines.append(f'# Mismatch diagnosis: {verdict}')
    lines.append('')
    lines.append(f'Recording `{rec.source or "(arrays)"}`: {rec.duration:.4g} s at '
                 f'{rec.sample_rate:.6g} Hz, compared on {", ".join(d.signals)}; model '
                 f'`{model_path or "(given)"}`. Held-out part: every other of '
                 f'{d.baseline.blocks} blocks.')
    lines.append('')
    fits = ', '.join(f'**{k}** {d.fit_before[k]:.2f} % -> {d.fit_after[k]:.2f} %'
                     for k in d.signals)
    lines.append(f'Held-out NRMSE fit (as MATLAB `compare`): {fits}.')
    lines.append('')
    lines.append(f'**In one sentence**: {d.sentence}.')
    lines.append('')
    if d.verdict == ['none']:
        lines.append('**No missing effect found**: no block of the library the model lacks '
                     'removes enough of the held-out residual to be worth adding, and what '
                     'remains is the sensor noise or below the practical floor.')
    elif d.verdict == ['unexplained']:
        lines.append('**Unexplained**: a material structured residual remains that no '
                     'block of the library explains (see where it is below); the model '
                     'lacks something outside this vocabulary, or another input or a '
                     'disturbance drives the output.')
    else:
        for f in d.findings:
            if f.accepted and f.effect not in ('none', 'unexplained') and not f.refinement:
                params = ', '.join(f'`{k}` = {_fmt(v)}' for k, v in f.parameters.items())
                lines.append(f'- **{f.effect}** (confidence {f.confidence:.2f}, held-out fit '
                             f'{f.fit_gain:+.2f} points): {params}')
    if d.refinements:
        lines.append('')
        lines.append('Refinements (re-fits of blocks the model already has, kept in the '
                     'augmented model, not missing physics):')
        lines.append('')
        for f in d.refinements:
            params = ', '.join(f'`{k}` = {_fmt(v)}' for k, v in f.parameters.items())
            lines.append(f'- {f.effect} (held-out fit {f.fit_gain:+.2f} points): {params}')
    lines.append('')
    lines.append('## Findings (most likely first)')
    lines.append('')
    lines.append('| effect | confidence | held-out fit gain (points) | evidence |')
    lines.append('|---|---|---|---|')
    for f in d.findings:
        ev = f.evidence.replace('|', '/')
        mark = ((' (re-fitted)' if f.refinement else ' (added)')
                if f.accepted and f.effect not in ('none', 'unexplained') else '')
        lines.append(f'| {f.effect}{mark} | {f.confidence:.2f} | {f.fit_gain:+.3f} | {ev} |')
    lines.append('')
    lines.append('## Where the mismatch is')
    lines.append('')
    if d.windows:
        lines.append('Time windows (share of the residual energy above the sensor noise):')
        lines.append('')
        for w in d.windows:
            lines.append(f'- {w["t_start"]:.4g}-{w["t_end"]:.4g} s: {100 * w["share"]:.0f} %')
    else:
        lines.append('Time: nowhere; the residual is at the sensor noise level.')
    lines.append('')
    if d.bands:
        lines.append('Frequency bands (share of the excess residual power; coherence with '
                     'the voltage: near 1 linear and input-driven, near 0 nonlinear or '
                     'time-varying):')
        lines.append('')
        for b in d.bands:
            lines.append(f'- {b["f_lo"]:.4g}-{b["f_hi"]:.4g} Hz (peak {b["f_peak"]:.4g} Hz): '
                         f'{100 * b["share"]:.0f} %, coherence {b["coherence"]:.2f}')
        lines.append('')
    hot = concentrated(d.regimes)
    if hot:
        lines.append('Operating regimes where it concentrates:')
        lines.append('')
        for r in hot[:5]:
            lines.append(f'- {r["regime"]} {r["bin"]}: {100 * r["energy_share"]:.0f} % of '
                         f'the mismatch in {100 * r["time_share"]:.0f} % of the time')
        lines.append('')
    lines.append('## Residual tests on the held-out part (as MATLAB `resid`)')
    lines.append('')
    lines.append('| signal | whiteness max abs acf (before -> after) | input correlation max '
                 'abs ccf (before -> after) | 99 % bound |')
    lines.append('|---|---|---|---|')
    for k in d.signals:
        b, a = d.tests_before[k], d.tests_after[k]

        def cell(x, y, key):
            ok = lambda t: 'pass' if t[key]['passed'] else 'fail'
            return (f'{x[key]["max_abs"]:.3g} ({ok(x)}) -> {y[key]["max_abs"]:.3g} '
                    f'({ok(y)})')
        lines.append(f'| {k} | {cell(b, a, "whiteness")} | {cell(b, a, "input_correlation")}'
                     f' | {b["bound"]:.3g} |')
    lines.append('')
    if d.changes:
        lines.append('## Parameter changes' + (f' (written to `{augmented_path}`)'
                                               if augmented_path else ''))
        lines.append('')
        model = d.replay.model
        for k, v in d.changes.items():
            lines.append(f'- `{k}`: {_fmt(model.get(k))} -> {_fmt(v)}')
        lines.append('')
    if d.notes:
        lines.append('## Notes')
        lines.append('')
        for n in d.notes:
            lines.append(f'- {n}')
        lines.append('')
    if files:
        lines.append('## Plots')
        lines.append('')
        for f in files:
            lines.append(f'![{f}]({f})')
        lines.append('')
    lines.append(f'_{d.simulations} simulations, {d.seconds:.1f} s._')
    return '\n'.join(lines) + '\n'


def details(d: Diagnosis) -> dict:
    """Every candidate of every iteration with its scores (for the curious)."""
    out = {'verdict': d.verdict, 'summary': d.sentence,
           'residual': d.residual.to_json() if d.residual is not None else None,
           'refinements': [f.effect for f in d.refinements],
           'signals': d.signals, 'noise_std': d.baseline.noise,
           'bands': d.bands, 'bands_after': d.bands_after, 'windows_after': d.windows_after,
           'regimes': d.regimes, 'tests_before': d.tests_before, 'tests_after': d.tests_after,
           'changes': d.changes, 'notes': d.notes, 'seconds': d.seconds,
           'simulations': d.simulations, 'iterations': []}
    for results in d.iterations:
        rows = []
        for r in results:
            rows.append({'effect': r.effect, 'skipped': r.skipped,
                         'evidence': r.evidence.text if r.evidence else '',
                         'evidence_score': r.evidence.score if r.evidence else None,
                         'score': r.score, 'confidence': r.confidence,
                         'parameters': r.fit.parameters if r.fit else {},
                         'variant': r.fit.variant if r.fit else '',
                         'seconds': r.seconds, 'simulations': r.simulations})
        out['iterations'].append(rows)
    return out


def write_report(d: Diagnosis, directory: str, model_path: str = '',
                 augmented_path: str = '') -> list[str]:
    """Write the report directory atomically (see module docstring); returns its files."""
    from ..files import jsonable
    directory = os.path.abspath(directory)
    if os.path.exists(directory) and (not os.path.isdir(directory) or os.listdir(directory)):
        raise InputError(f'{directory}: already exists (choose another --report or remove it)')
    work = directory + '.partial'
    if os.path.exists(work):
        shutil.rmtree(work)
    os.makedirs(work)
    try:
        files = _plots(d, work)
        with open(os.path.join(work, 'summary.md'), 'w', encoding='utf-8') as stream:
            stream.write(summary_markdown(d, model_path, files, augmented_path))
        with open(os.path.join(work, 'details.json'), 'w', encoding='utf-8') as stream:
            json.dump(jsonable(details(d)), stream, indent=1)
            stream.write('\n')
        with open(os.path.join(work, 'diagnosis.json'), 'w', encoding='utf-8') as stream:
            json.dump(jsonable(d.to_json()), stream, indent=2)
            stream.write('\n')
        if os.path.isdir(directory):
            os.rmdir(directory)
        os.replace(work, directory)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return ['summary.md', 'details.json', 'diagnosis.json'] + files
