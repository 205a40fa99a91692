"""Robustness of a controller over the gain uncertainty and the object stiffness.

The sweep (:func:`robustness_sweep`) closes the loop, sampled at the controller's rate
(or continuous for a continuous controller), on the linear voltage → force model of
Eq. 6 for every combination of

- the piezo gain alpha in [alpha_o - alpha_e, alpha_o + alpha_e] (Eq. 10), and
- the object: the rigid limit of the nominal model (Eq. 18, se = 0) and objects from
  the flexible to the rigid preset (stiffness, damping and mass log-interpolated),

and reports stability, margins and the step figures (5 % settling, overshoot, static
error) of each case, the worst cases, and the two presets at the nominal gain (the
paper's Fig. 15 comparison: their settling times should agree within 20 %).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import control as ct
import numpy as np

from .discretize import check_continuous_loop, check_sampled_loop
from .nominal import OBJECT_PRESETS, ObjectParams, interpolate_object, object_model

__all__ = ['robustness_sweep', 'loop_case']


def loop_case(K: ct.StateSpace, alpha: float, sp: float, a: float, b: float,
              obj: ObjectParams | None, duration: float = 0.2) -> dict[str, Any]:
    """Stability, margins and step figures for one plant (alpha, object)."""
    H = object_model(alpha, sp, a, b, obj)
    if K.isdtime(strict=True):
        check = check_sampled_loop(H, K, duration)
    else:
        check = check_continuous_loop(H, K, duration)
    out = check.as_dict()
    out.update(alpha=alpha, object=None if obj is None else {
        'stiffness': obj.stiffness, 'damping': obj.damping, 'mass': obj.mass})
    return out


def robustness_sweep(K: ct.StateSpace, params: Mapping[str, Any], gain_points: int = 3,
                     stiffness_points: int = 5, duration: float = 0.2,
                     specs: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Sweep alpha_o ± alpha_e × objects (flexible → rigid, plus the nominal model).

    Parameters
    ----------
    K : StateSpace
        Controller (discrete: the sampled loop is checked at its rate).
    params : mapping
        Resolved controller parameters (``model.*``, ``specs.*``).
    gain_points, stiffness_points : int
        Grid sizes (>= 1, >= 2).
    specs : mapping, optional
        ``settling_time_s``, ``overshoot``, ``static_error`` limits for the pass counts
        (default: specs.response_time, 1 %, specs.static_error).

    Returns
    -------
    dict
        ``cases`` (list), ``worst`` (worst value of each figure and the case it came
        from), ``presets`` (flexible/rigid at alpha_o, settling ratio), ``all_stable``,
        ``spec_pass`` (fraction of cases meeting all specs).
    """
    ao, ae = params['model.alpha_o'], params['model.alpha_e']
    sp, a, b = params['model.sp'], params['model.a'], params['model.b']
    limits = dict(settling_time_s=params.get('specs.response_time', 0.01), overshoot=0.01,
                  static_error=params.get('specs.static_error', 1e-3))
    if specs:
        limits.update(specs)
    alphas = [ao] if gain_points <= 1 else list(np.linspace(ao - ae, ao + ae, gain_points))
    objects: list[ObjectParams | None] = [None]
    objects += [interpolate_object(f) for f in np.linspace(0.0, 1.0, max(2, stiffness_points))]
    cases = [loop_case(K, alpha, sp, a, b, obj, duration) for alpha in alphas
             for obj in objects]
    worst: dict[str, Any] = {}
    for key, sign in (('settling_time_s', 1), ('overshoot', 1), ('static_error', 1)):
        values = [c['step'].get(key, math.inf) for c in cases]
        i = int(np.argmax(values))
        worst[key] = {'value': values[i], 'alpha': cases[i]['alpha'],
                      'object': cases[i]['object']}
    for key in ('gain_margin_db', 'phase_margin_deg', 'modulus_margin'):
        values = [c[key] for c in cases]
        i = int(np.argmin(values))
        worst[key] = {'value': values[i], 'alpha': cases[i]['alpha'],
                      'object': cases[i]['object']}

    def passes(c: dict[str, Any]) -> bool:
        s = c['step']
        return bool(c['stable'] and all(s.get(k, math.inf) <= v for k, v in limits.items()))

    presets = {name: loop_case(K, ao, sp, a, b, obj, duration)
               for name, obj in OBJECT_PRESETS.items()}
    ts = [presets[n]['step']['settling_time_s'] for n in ('flexible', 'rigid')]
    ratio = max(ts) / min(ts) if min(ts) > 0 and all(map(math.isfinite, ts)) else math.inf
    return {'cases': cases, 'worst': worst, 'all_stable': all(c['stable'] for c in cases),
            'spec_limits': limits, 'spec_pass': sum(map(passes, cases)) / len(cases),
            'presets': {'flexible': presets['flexible'], 'rigid': presets['rigid'],
                        'settling_ratio': ratio},
            'grid': {'alpha': alphas, 'objects': len(objects)}}
