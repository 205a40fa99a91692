"""``piezo-force synthesize``: design the force controller from a params file and report.

Prints gamma (paper: 1.04), the full and reduced orders (paper: 5 and 3), poles and
zeros, the reduced K in the form of Eq. 24 beside the paper's K, the closed-loop step
figures on the nominal plant (the sampled loop that runs) and the robustness worst
cases over alpha_o ± alpha_e and the flexible → rigid objects. ``--json FILE`` writes
all of it (``gamma``, ``order_full``, ``order_reduced``, ``step.settling_time_s``,
``step.overshoot``, ``step.static_error``, ``robustness.worst``, ...).
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from ..errors import InputError
from ..params import load_params_file, parse_yaml
from ..files import check_outputs, write_json

HELP = 'design the H-infinity force controller from a params file and print its figures'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--params', metavar='FILE',
                        help='params file with a "controller:" section (default: the '
                             'built-in defaults, i.e. the paper\'s values)')
    parser.add_argument('--node', default='controller',
                        help='node section to read (default: controller)')
    parser.add_argument('--set', metavar='NAME=VALUE', action='append', default=[],
                        help='override one parameter (YAML value), e.g. --set '
                             'loop_rate=5000; repeatable')
    parser.add_argument('--design', choices=('hinf', 'paper', 'pi'),
                        help='override the "design" parameter')
    parser.add_argument('--no-robustness', action='store_true',
                        help='skip the sweep over gain uncertainty and object stiffness')
    parser.add_argument('--json', metavar='FILE', help='write the figures as JSON')


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        name, sep, text = item.partition('=')
        if not sep or not name.strip():
            raise InputError(f'--set {item!r}: expected NAME=VALUE')
        out[name.strip()] = parse_yaml(text, f'--set {item!r}: VALUE')
    return out


def _poly_text(roots: np.ndarray) -> str:
    """Factors ``(s + a)`` and ``(s² + b s + c)`` of monic polynomials with these roots."""
    parts = []
    roots = sorted(np.atleast_1d(roots), key=lambda r: (abs(r), r.imag))
    done = set()
    for i, r in enumerate(roots):
        if i in done:
            continue
        if abs(r.imag) > 1e-9 * max(1.0, abs(r)):
            for j in range(i + 1, len(roots)):
                if j not in done and abs(roots[j] - np.conj(r)) <= 1e-6 * abs(r):
                    done.add(j)
                    break
            parts.append(f'(s² + {-2 * r.real:.4g} s + {abs(r) ** 2:.4g})')
        else:
            parts.append(f'(s + {-r.real:.4g})' if r.real <= 0 else f'(s - {r.real:.4g})')
        done.add(i)
    return ''.join(parts) or '1'


def eq24_form(K) -> str:
    """``k (zeros)/(poles)`` with k the leading coefficient, the form of Eq. 24."""
    import control as ct
    tf = ct.tf(K)
    num = np.trim_zeros(np.asarray(tf.num[0][0], float), 'f')
    den = np.trim_zeros(np.asarray(tf.den[0][0], float), 'f')
    gain = num[0] / den[0]
    zeros = np.roots(num) if num.size > 1 else np.array([])
    poles = np.roots(den) if den.size > 1 else np.array([])
    # drop zeros beyond 1e12 rad/s (numerical leftovers of a tiny feedthrough)
    far = np.abs(zeros) > 1e12
    for z in zeros[far]:
        gain *= -z.real
    zeros = zeros[~far]
    den_text = _poly_text(poles)
    if den_text.count('(') > 1:
        den_text = f'({den_text})'
    return f'{gain:.4g} {_poly_text(zeros)} / {den_text}'


def _fmt_roots(values) -> str:
    items = []
    for v in sorted(np.atleast_1d(values), key=lambda c: (abs(c), c.imag)):
        items.append(f'{v.real:.4g}{v.imag:+.4g}j' if abs(v.imag) > 0 else f'{v.real:.4g}')
    return ', '.join(items) if items else '-'


def _pct(x: float) -> str:
    return f'{100 * x:.3f} %' if math.isfinite(x) else 'inf'


def _ms(x: float) -> str:
    return f'{1e3 * x:.2f} ms' if math.isfinite(x) else 'not settled'


def run(args: argparse.Namespace) -> int:
    from ..control.designer import design_within_time_limit
    from ..control.paper import PAPER_GAMMA, PAPER_ORDER_FULL, PAPER_ORDER_REDUCED, \
        paper_controller
    from ..control.robustness import robustness_sweep

    check_outputs({'--params': args.params}, {'--json': args.json})
    where = args.params or 'defaults'
    given = load_params_file(args.params, args.node) if args.params else {}
    given.update(_overrides(args.set))
    if args.design:
        given['design'] = args.design
    # the whole design in a worker process, killed at synthesis.time_limit: a design
    # stuck in SLICOT (e.g. a discretization at loop_rate=10) is refused, not waited for
    design, loop_rate_warnings = design_within_time_limit(given, where=where, full=True)
    for message in loop_rate_warnings:
        print(f'warning: {message}', file=sys.stderr)

    summary = design.summary()
    out = print
    out(f'controller design "{design.kind}" from {where}')
    if design.weights is not None:
        w = design.weights
        out(f'  weights ({w.source}): 1/W1 = {w.w1_inv.gain:.4g} ({w.w1_inv.zero_time:.4g} s'
            f' + 1)/({w.w1_inv.pole_time:.4g} s + 1), 1/(W1 W2) = {w.w1w2_inv.gain:.4g} '
            f'({w.w1w2_inv.zero_time:.4g} s + 1)/({w.w1w2_inv.pole_time:.4g} s + 1), '
            f'effort {w.effort:g} N/V')
        out('  paper (Eq. 23):  1/W1 = 0.001 (3 s + 1)/(0.003 s + 1), '
            '1/(W1 W2) = 0.01 (0.1 s + 1)/(0.001 s + 1)')
    if design.kind == 'hinf':
        out(f'gamma: {design.gamma:.4f} (optimal {design.gamma_optimal:.4f}, reduced '
            f'controller {design.gamma_reduced:.4f}; paper {PAPER_GAMMA})')
    else:
        out(f'gamma of this controller on the generalized plant: {design.gamma:.4f}')
    out(f'order: full {design.order_full} (paper {PAPER_ORDER_FULL}), reduced '
        f'{design.order_reduced} (paper {PAPER_ORDER_REDUCED}), implemented '
        f'{design.order_implemented} at {design.loop_rate:g} Hz')
    if len(design.hankel_singular_values):
        out('  Hankel singular values: ' +
            ', '.join(f'{v:.3g}' for v in design.hankel_singular_values))
    if len(design.residualized_poles):
        out(f'  residualized fast poles: {_fmt_roots(design.residualized_poles)} rad/s')
    out(f'poles full:     {_fmt_roots(design.K_full.poles())}')
    out(f'zeros full:     {_fmt_roots(design.K_full.zeros())}')
    out(f'poles reduced:  {_fmt_roots(design.K_reduced.poles())}')
    out(f'zeros reduced:  {_fmt_roots(design.K_reduced.zeros())}')
    paper_text = ('K = 2e-07 (s + 2.7e+15)(s² + 344 s + 2.5e+07) / '
                  '((s + 0.3)(s² + 2.1e+05 s + 1.2e+10))')
    ours = eq24_form(design.K_reduced)
    out(f'reduced K (Eq. 24 form): K = {ours}')
    out(f'paper K (Eq. 24):        {paper_text}')
    out(f'                           = {eq24_form(paper_controller())}')
    out(f'  K(0): {summary["dc_gain_reduced"]:.4g} V/N (paper 3.75e+06 V/N)')
    for name, label in (('sampled', f'sampled at {design.loop_rate:g} Hz'),
                        ('reduced', 'continuous, reduced K')):
        c = design.checks[name]
        s = c['step']
        out(f'step on the nominal plant ({label}): settling (5 %) '
            f'{_ms(s["settling_time_s"])}, overshoot {_pct(s["overshoot"])}, static error '
            f'{_pct(s["static_error"])}; margins {c["gain_margin_db"]:.1f} dB / '
            f'{c["phase_margin_deg"]:.1f} deg')
    payload = {**summary, 'params_file': args.params, 'eq24_form': ours,
               'paper': {'gamma': PAPER_GAMMA, 'order_full': PAPER_ORDER_FULL,
                         'order_reduced': PAPER_ORDER_REDUCED, 'K': paper_text,
                         'dc_gain': 3.75e6}}
    if not args.no_robustness:
        sweep = robustness_sweep(design.K_discrete, design.params, 3, 5)
        worst = sweep['worst']
        out(f'robustness (alpha_o ± alpha_e x flexible..rigid objects, {len(sweep["cases"])} '
            f'cases): all stable {sweep["all_stable"]}, specs met in '
            f'{100 * sweep["spec_pass"]:.0f} %')
        out(f'  worst: settling {_ms(worst["settling_time_s"]["value"])}, overshoot '
            f'{_pct(worst["overshoot"]["value"])}, static error '
            f'{_pct(worst["static_error"]["value"])}, gain margin '
            f'{worst["gain_margin_db"]["value"]:.1f} dB, phase margin '
            f'{worst["phase_margin_deg"]["value"]:.1f} deg')
        for name in ('flexible', 'rigid'):
            s = sweep['presets'][name]['step']
            out(f'  {name:8s} object: settling {_ms(s["settling_time_s"])}, overshoot '
                f'{_pct(s["overshoot"])}, static error {_pct(s["static_error"])}')
        out(f'  settling ratio flexible/rigid: {sweep["presets"]["settling_ratio"]:.3f}')
        payload['robustness'] = sweep
    out(f'time: {design.timings.get("total_s", math.nan):.2f} s '
        f'(synthesis {design.timings.get("synthesis_s", 0.0):.3f} s)')
    if args.json:
        write_json(args.json, payload)
    return 0
