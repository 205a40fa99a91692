"""PNG figures of the paper's experiments (matplotlib, no display needed)."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def hysteresis_loop(exp, path: str, paper_alpha_o: float, paper_alpha_e: float) -> str:
    """Fig. 10: the (U, delta) loop with the quadrilateral's nominal line."""
    res, fig_ = exp.result, exp.figures
    fig, ax = plt.subplots(figsize=(6, 4.5))
    keep = res.t >= 0.75 / fig_['frequency_hz']
    ax.plot(res.voltage[keep], res.deflection[keep] * 1e6, lw=0.8, label='simulated loop')
    u = np.linspace(res.voltage.min(), res.voltage.max(), 3)
    ax.plot(u, fig_['alpha_o_m_per_v'] * u * 1e6, 'k--', lw=1,
            label=f'alpha_o = {fig_["alpha_o_m_per_v"] * 1e9:.0f} nm/V '
                  f'(paper {paper_alpha_o * 1e9:.0f})')
    ax.set_title(f'Fig. 10: {fig_["frequency_hz"]:g} Hz sine; alpha_e = '
                 f'{fig_["alpha_e_m_per_v"] * 1e9:.1f} nm/V (paper {paper_alpha_e * 1e9:.0f})')
    ax.set_xlabel('voltage U [V]')
    ax.set_ylabel('deflection [um]')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper left', fontsize=8)
    return _save(fig, path)


def time_series(exp, path: str, title: str, quantity: str = 'deflection',
                model: np.ndarray | None = None, model_label: str = '') -> str:
    res = exp.result
    values = getattr(res, quantity)
    scale, unit = (1e6, 'um') if quantity == 'deflection' else (1e3, 'mN')
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(res.t, values * scale, lw=0.8, label=f'simulated {quantity}')
    if model is not None:
        ax.plot(res.t, model * scale, 'k--', lw=1, label=model_label)
    ax.set_xlabel('time [s]')
    ax.set_ylabel(f'{quantity} [{unit}]')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def harmonic(data: dict, path: str) -> str:
    """Fig. 6: normalized voltage->force magnitude per object beside D(s)."""
    f = data['frequency_hz']
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for key, style in (('flexible', 'o-'), ('rigid', 's-')):
        if key in data:
            mag = data[key]
            ax.semilogx(f, 20 * np.log10(mag / mag[0]), style, ms=3, label=f'{key} object')
    ax.semilogx(data['D_frequency_hz'], 20 * np.log10(data['D']), 'k--', label='D(s) (scaled)')
    ax.set_xlabel('frequency [Hz]')
    ax.set_ylabel('|Fm/U| normalized [dB]')
    ax.set_title('Fig. 6: harmonic characteristics of the voltage-force transfer')
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=8)
    return _save(fig, path)


def force_steps(runs: dict, path: str, title: str = 'Fig. 15: 8 mN force step',
                delay: float = 0.0) -> str:
    """Closed-loop force steps, one curve per ``{label: ClosedLoopResult}``, with the
    reference."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    first = None
    for label, res in runs.items():
        first = first or res
        ax.plot((res.t - delay) * 1e3, res.sim.force * 1e3, lw=1.1, label=label)
    if first is not None:
        ax.plot((first.t - delay) * 1e3, first.reference * 1e3, 'k:', lw=1, label='reference')
    ax.set_xlabel('time [ms]')
    ax.set_ylabel('manipulation force Fm [mN]')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def closed_loop_magnitude(frequencies, curves: dict, path: str,
                          title: str = 'Fig. 16: |Fm/Fmc| of the force loop') -> str:
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, mag in curves.items():
        ax.semilogx(frequencies, 20 * np.log10(mag), 'o-', ms=3, label=label)
    ax.axhline(-3.0, color='grey', lw=0.8, ls='--')
    ax.set_xlabel('frequency [Hz]')
    ax.set_ylabel('|Fm/Fmc| [dB]')
    ax.set_title(title)
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=8)
    return _save(fig, path)
