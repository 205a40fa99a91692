"""Controller benchmarks (issue 3): synthesis time beside a bare hinfsyn, step time,
in-process closed loop speed, and the loop rates at which the step specs still hold.

``run() -> dict``; ``python -m bench.bench_control`` prints the JSON.

- synthesis: medians of ``design_controller`` (synthesis in the time-limited worker +
  reduction + discretization + checks) beside ``control.hinfsyn`` called bare in this
  process on the same generalized plant, and SB10AD's own time inside the worker;
- step: ``ForceController.step`` in µs (numba kernel and pure Python);
- closed loop: the lead's CantileverPlant (hysteresis and creep on, flexible object)
  with the controller, per sample in Python, at 10 kHz: real-time factor;
- loop rates from 1 kHz up: 8 mN step on the nominal model and on both presets (linear
  Eq. 6, sampled loop): 5 % settling <= 10 ms, overshoot <= 1 %, static error <= 0.1 %;
  plus the robustness sweep (alpha_o ± alpha_e x flexible..rigid) pass rate.

Timings depend on the machine's load (2 shared cores here): read them as medians.
"""
from __future__ import annotations

import json
import statistics
import time
import warnings

import numpy as np


try:
    from ._timing import median_time
except ImportError:  # run as a script
    from _timing import median_time  # type: ignore

SPEC = {'settling_time_s': 0.010, 'overshoot': 0.01, 'static_error': 1e-3}
RATES = (1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 7500.0, 10000.0, 20000.0, 50000.0)


def _quiet(fn, *args, **kwargs):
    from piezo_force_control.control.discretize import LoopRateWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', LoopRateWarning)
        out = fn(*args, **kwargs)
    return out, [str(w.message) for w in caught]


def bench_synthesis(repeat: int = 5) -> dict:
    import control as ct
    from piezo_force_control.control.design import design_controller
    from piezo_force_control.control.synthesis import hinf_synthesis
    from piezo_force_control.control.timelimit import run_with_time_limit, shutdown_workers

    shutdown_workers()
    start = time.perf_counter()
    run_with_time_limit('sleep', (0.0,), 30.0, 'bench')
    worker_start = time.perf_counter() - start
    calls = [run_with_time_limit('sleep', (0.0,), 30.0, 'bench').overhead
             for _ in range(20)]
    design, _ = _quiet(design_controller, {})
    P = design.plant
    breakdown = {k: [] for k in ('synthesis_s', 'synthesis_compute_s', 'reduction_s',
                                 'discretization_s', 'total_s')}
    for _ in range(repeat):
        d, _ = _quiet(design_controller, {})
        for key in breakdown:
            breakdown[key].append(d.timings[key])
    mats = tuple(np.ascontiguousarray(np.asarray(m, float)) for m in (P.A, P.B, P.C, P.D))
    bare_worker = [run_with_time_limit('sb10ad_bare', (*mats, 1, 1), 30.0, 'bench')
                   .compute_time for _ in range(repeat)]
    return {
        'design_controller_total': {'median_s': statistics.median(breakdown['total_s']),
                                    'runs': repeat},
        'breakdown_median_s': {k: statistics.median(v) for k, v in breakdown.items()},
        'hinf_synthesis_worker': median_time(lambda: hinf_synthesis(P, time_limit=30.0),
                                             repeat),
        'bare_hinfsyn_in_process': median_time(lambda: ct.hinfsyn(P, 1, 1), repeat),
        'bare_sb10ad_one_blas_thread_median_s': statistics.median(bare_worker),
        'worker_first_start_s': worker_start,
        'worker_call_overhead_median_s': statistics.median(calls),
        'note': 'design = synthesis (gamma bisection + backed-off central controller, in '
                'the worker, 1 BLAS thread) + reduction + discretization + checks; the '
                'bare hinfsyn runs in this process with its default BLAS threads; '
                'bare_sb10ad_one_blas_thread is the same SB10AD call timed inside the '
                'worker (1 BLAS thread)',
    }


def bench_step(n: int = 200_000, batches: int = 5) -> dict:
    from piezo_force_control.control.design import design_controller
    design, _ = _quiet(design_controller, {})
    out = {}
    for backend in ('numba', 'python'):
        ctrl = design.controller(backend=backend)
        ctrl.step(0.0, 0.008)
        step = ctrl.step
        times = []
        for _ in range(batches):
            start = time.perf_counter()
            for _ in range(n):
                step(0.0079, 0.008)
            times.append((time.perf_counter() - start) / n)
        out[f'{backend}_us'] = 1e6 * statistics.median(times)
    out['order'] = design.order_implemented
    return out


def bench_closed_loop(seconds: float = 2.0) -> dict:
    from piezo_force_control.control.design import design_controller
    from piezo_force_control.control.linear_loop import LinearPlant
    from piezo_force_control.control.nominal import OBJECT_PRESETS, object_model
    design, _ = _quiet(design_controller, {})
    out = {'loop_rate_hz': design.loop_rate, 'simulated_s': seconds}
    n = int(seconds * design.loop_rate)
    try:
        from piezo_force_control.physics import CantileverPlant
        plant = CantileverPlant.from_params({'object.preset': 'flexible',
                                             'sample_rate': design.loop_rate}, seed=0)
        ctrl = design.controller()
        run = plant.start_run(n)
        start = time.perf_counter()
        for k in range(n):
            run.step(k, ctrl.step(run.force(k), 0.008))
        wall = time.perf_counter() - start
        res = run.finish()
        out['cantilever_plant'] = {'wall_s': wall, 'real_time_factor': seconds / wall,
                                   'final_force_N': float(res.force[-1])}
    except Exception as exc:  # the plant library is the lead's; report, do not fail
        out['cantilever_plant'] = {'error': f'{type(exc).__name__}: {exc}'}
    H = object_model(502e-9, 1.931e-3, 4.722e-8, 1.304e-5, OBJECT_PRESETS['flexible'])
    lin = LinearPlant(H, 1.0 / design.loop_rate)
    ctrl = design.controller()
    start = time.perf_counter()
    for _ in range(n):
        lin.step(ctrl.step(lin.measure(), 0.008))
    wall = time.perf_counter() - start
    out['linear_plant'] = {'wall_s': wall, 'real_time_factor': seconds / wall}
    return out


def bench_loop_rates(rates=RATES) -> dict:
    from piezo_force_control.control.design import design_controller
    from piezo_force_control.control.discretize import check_sampled_loop
    from piezo_force_control.control.nominal import OBJECT_PRESETS, object_model
    from piezo_force_control.control.robustness import robustness_sweep
    from piezo_force_control.errors import SynthesisError
    rows = []
    for rate in rates:
        row = {'loop_rate_hz': rate}
        try:
            design, warns = _quiet(design_controller, {'loop_rate': rate})
        except SynthesisError as exc:
            row.update(refused=str(exc), specs_hold=False)
            rows.append(row)
            continue
        row['warnings'] = warns
        ok = True
        for name, obj in (('nominal', None), ('flexible', OBJECT_PRESETS['flexible']),
                          ('rigid', OBJECT_PRESETS['rigid'])):
            H = object_model(502e-9, 1.931e-3, 4.722e-8, 1.304e-5, obj)
            check = check_sampled_loop(H, design.K_discrete)
            step = check.step
            good = check.stable and all(step[k] <= v for k, v in SPEC.items())
            ok &= good
            row[name] = {'settling_time_s': step['settling_time_s'],
                         'overshoot': step['overshoot'],
                         'static_error': step['static_error'],
                         'gain_margin_db': check.gain_margin_db, 'specs_hold': good}
        row['specs_hold'] = ok
        sweep = robustness_sweep(design.K_discrete, design.params, 3, 3)
        row['sweep'] = {'all_stable': sweep['all_stable'], 'spec_pass': sweep['spec_pass'],
                        'worst_overshoot': sweep['worst']['overshoot']['value'],
                        'worst_settling_time_s': sweep['worst']['settling_time_s']['value']}
        rows.append(row)
    holding = [r['loop_rate_hz'] for r in rows if r['specs_hold']]
    lowest = None
    for r in sorted(rows, key=lambda r: -r['loop_rate_hz']):
        if not r['specs_hold']:
            break
        lowest = r['loop_rate_hz']
    return {'rates': rows, 'specs': SPEC, 'rates_where_specs_hold': holding,
            'lowest_rate_with_specs_from_above_hz': lowest}


def run() -> dict:
    """All controller benchmarks as one dict (JSON-able)."""
    return {'synthesis': bench_synthesis(), 'step': bench_step(),
            'closed_loop': bench_closed_loop(), 'loop_rates': bench_loop_rates()}


if __name__ == '__main__':
    print(json.dumps(run(), indent=2, default=float))
