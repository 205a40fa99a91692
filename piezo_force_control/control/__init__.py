"""H-infinity force control of the piezoelectric cantilever (Section IV of the paper).

No rclpy here: the ``controller`` node and the in-process simulation both use this package.

Pipeline (:func:`design_controller`)::

    params ──► nominal G(s) (Eq. 18) ──► weights W1, W2 (Eq. 23, or from the specs)
           ──► generalized plant P (Fig. 13/14, Eq. 21-22) + effort weight
           ──► Glover–Doyle synthesis (SB10AD, in a time-limited child process)
           ──► balanced truncation to order 3 (Eq. 24) ──► fast modes residualized
           ──► pole-zero matching at the loop rate ──► sampled-loop checks
           ──► ControllerDesign

and the ONE runtime controller, :class:`ForceController` (``voltage = ctrl.step(y, r)``),
which runs any discrete state-space controller: the H-infinity design, the paper's K
(:mod:`.paper`) or a PI (:mod:`.pi`).

Submodules are imported lazily: ``import piezo_force_control.control`` stays cheap (the
synthesis worker process imports only numpy and slycot).
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    'ControllerDesign': 'design',
    'design_controller': 'design',
    'ForceController': 'runtime',
    'controller_parameter_specs': 'parameters',
    'resolve_controller_params': 'parameters',
    'nominal_model': 'nominal',
    'object_model': 'nominal',
    'OBJECT_PRESETS': 'nominal',
    'Weights': 'weights',
    'LeadLag': 'weights',
    'generalized_plant': 'generalized_plant',
    'hinf_synthesis': 'synthesis',
    'HinfResult': 'synthesis',
    'reduce_controller': 'reduction',
    'discretize_controller': 'discretize',
    'LoopRateWarning': 'discretize',
    'paper_controller': 'paper',
    'pi_controller': 'pi',
    'robustness_sweep': 'robustness',
    'step_figures': 'metrics',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value
