"""The design pipeline: params → :class:`ControllerDesign` (everything the CLI and node need).

``design_controller(params)`` runs, for ``design = hinf``::

    nominal G (Eq. 18) → weights (Eq. 23 or specs) → generalized plant (Fig. 14)
    → H-infinity synthesis (time-limited worker) → balanced truncation (order 3)
    → fast modes residualized → discretized at loop_rate (pole-zero matching) → checks

and for ``design = paper`` / ``pi`` the same discretization and checks on the paper's K
(Eq. 24) or the PI of :mod:`.pi`. Checks: closed loop on the nominal plant stable for the
full, reduced and sampled controller; the sampled loop's margins and 8 mN-step figures.
Any failure raises SynthesisError (a node keeps its running controller); warnings
(loop rate too low, low margins) are returned in ``design.warnings`` and emitted as
:class:`~.discretize.LoopRateWarning`.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping

import control as ct
import numpy as np

from ..errors import InputError, SynthesisError
from .discretize import check_continuous_loop, discretize_design
from .generalized_plant import generalized_plant
from .nominal import nominal_from_params, resonance_frequency
from .parameters import resolve_controller_params
from .reduction import reduce_controller
from .runtime import ForceController, runtime_options
from .synthesis import HinfResult, closed_loop_norm, hinf_synthesis
from .weights import Weights

__all__ = ['ControllerDesign', 'design_controller']


@dataclass
class ControllerDesign:
    """A designed controller and its figures.

    Attributes
    ----------
    kind : str
        ``hinf``, ``paper`` or ``pi``.
    params : dict
        Resolved flat parameters it was designed from.
    nominal : TransferFunction
        G(s).
    weights : Weights or None
    plant : StateSpace or None
        Generalized plant P (hinf).
    synthesis : HinfResult or None
    K_full, K_reduced, K_continuous : StateSpace
        Full-order, balanced-truncated, and fast-modes-residualized continuous controller
        (the same object where a step does not apply).
    K_discrete : StateSpace
        What runs, dt = 1/loop_rate.
    gamma_optimal, gamma, gamma_reduced : float
        SB10AD's optimum, achieved by K_full, achieved by K_reduced (on P; nan without P).
    checks : dict
        ``full``, ``reduced``, ``sampled``: :class:`~.discretize.SampledLoopCheck` dicts on
        the nominal plant (``sampled`` is the implemented loop).
    warnings : list of str
    timings : dict
        Seconds per stage.
    """

    kind: str
    params: dict[str, Any]
    nominal: ct.TransferFunction
    weights: Weights | None
    plant: ct.StateSpace | None
    synthesis: HinfResult | None
    K_full: ct.StateSpace
    K_reduced: ct.StateSpace
    K_continuous: ct.StateSpace
    K_discrete: ct.StateSpace
    gamma_optimal: float
    gamma: float
    gamma_reduced: float
    hankel_singular_values: np.ndarray
    residualized_poles: np.ndarray
    discretization_method: str
    checks: dict[str, dict[str, Any]]
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def loop_rate(self) -> float:
        """Hz."""
        return 1.0 / float(self.K_discrete.dt)

    @property
    def order_full(self) -> int:
        return self.K_full.nstates

    @property
    def order_reduced(self) -> int:
        return self.K_reduced.nstates

    @property
    def order_implemented(self) -> int:
        return self.K_discrete.nstates

    @property
    def step(self) -> dict[str, Any]:
        """Step figures of the implemented (sampled) loop on the nominal plant."""
        return self.checks['sampled']['step']

    def controller(self, **overrides: Any) -> ForceController:
        """A :class:`ForceController` running ``K_discrete`` with the params' limits."""
        options = runtime_options(self.params, self.kind)
        options.update(overrides)
        return ForceController.from_statespace(self.K_discrete, **options)

    def summary(self) -> dict[str, Any]:
        """Plain numbers for JSON: gamma, orders, poles/zeros, checks, timings."""
        def roots(values) -> list[list[float]]:
            return [[float(np.real(v)), float(np.imag(v))]
                    for v in sorted(np.atleast_1d(values), key=lambda c: (abs(c), c.imag))]
        Kd = self.K_discrete
        return {
            'design': self.kind,
            'gamma': self.gamma, 'gamma_optimal': self.gamma_optimal,
            'gamma_reduced': self.gamma_reduced,
            'order_full': self.order_full, 'order_reduced': self.order_reduced,
            'order_implemented': self.order_implemented,
            'loop_rate_hz': self.loop_rate,
            'discretization_method': self.discretization_method,
            'weights': self.weights.as_dict() if self.weights else None,
            'hankel_singular_values': list(map(float, self.hankel_singular_values)),
            'residualized_poles': roots(self.residualized_poles),
            'poles_full': roots(self.K_full.poles()), 'zeros_full': roots(self.K_full.zeros()),
            'poles_reduced': roots(self.K_reduced.poles()),
            'zeros_reduced': roots(self.K_reduced.zeros()),
            'dc_gain_reduced': float(np.real(ct.dcgain(self.K_reduced))),
            'step': self.step, 'checks': self.checks,
            'controller_discrete': {'dt': float(Kd.dt), 'A': np.asarray(Kd.A).tolist(),
                                    'B': np.asarray(Kd.B).reshape(-1).tolist(),
                                    'C': np.asarray(Kd.C).reshape(-1).tolist(),
                                    'D': float(np.asarray(Kd.D).reshape(-1)[0])},
            'warnings': list(self.warnings), 'timings_s': dict(self.timings),
        }


def _continuous_controller(kind: str, params: Mapping[str, Any], G: ct.LTI
                           ) -> ct.StateSpace:
    if kind == 'paper':
        from .paper import paper_controller
        return paper_controller()
    from .pi import pi_controller
    return pi_controller(G, params['pi.gain_margin'], params['pi.zero_ratio'])


def design_controller(params: Mapping[str, Any], where: str = '',
                      allow_unknown: bool = False, emit_warnings: bool = True
                      ) -> ControllerDesign:
    """Design the controller described by flat controller parameters.

    Parameters
    ----------
    params : mapping
        Flat dotted names (see :func:`~.parameters.controller_parameter_specs`); missing
        names take their defaults.
    where : str
        Prefix of error messages (the params file).
    allow_unknown : bool
        Ignore names that are not controller parameters (a node's own ones).

    Raises
    ------
    InputError
        Bad parameter (one line naming the field).
    SynthesisError
        Synthesis failed or timed out, or a resulting loop is unstable.
    """
    t0 = time.perf_counter()
    p = resolve_controller_params(params, where, allow_unknown)
    kind = p['design']
    G = nominal_from_params(p)
    weights = Weights.from_params(p, where)
    P = generalized_plant(G, weights)
    if kind == 'hinf' and p['reduction.order'] > P.nstates:
        raise InputError(f'{where + ": " if where else ""}reduction.order: must be <= '
                         f'{P.nstates} (the full order of the H-infinity controller), got '
                         f'{p["reduction.order"]}')
    timings: dict[str, float] = {}
    notes: list[str] = []
    synthesis = None
    if kind == 'hinf':
        synthesis = hinf_synthesis(P, gamma_backoff=p['synthesis.gamma_backoff'],
                                   time_limit=p['synthesis.time_limit'])
        timings.update(synthesis_s=synthesis.wall_time,
                       synthesis_compute_s=synthesis.compute_time,
                       synthesis_overhead_s=synthesis.overhead)
        notes += synthesis.notes
        K_full = synthesis.controller
        gamma_opt, gamma = synthesis.gamma_optimal, synthesis.gamma
        t1 = time.perf_counter()
        reduction = reduce_controller(P, K_full, p['reduction.order'], p['reduction.method'])
        K_red, gamma_red = reduction.controller, reduction.gamma
        hsv = reduction.hankel_singular_values
        timings['reduction_s'] = time.perf_counter() - t1
    else:
        K_full = K_red = _continuous_controller(kind, p, G)
        gamma_opt = math.nan
        gamma_red = gamma = closed_loop_norm(P, K_full)[0]
        hsv = np.array([])
    t2 = time.perf_counter()
    checks = {'full': check_continuous_loop(G, K_full).as_dict(),
              'reduced': check_continuous_loop(G, K_red).as_dict()}
    for name in ('full', 'reduced'):
        if not checks[name]['stable'] and kind == 'hinf':
            raise SynthesisError(f'the {name}-order controller does not stabilize the '
                                 f'nominal loop')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        disc = discretize_design(K_red, G, p['loop_rate'], p['discretization.method'],
                                 p['reduction.fast_pole_factor'],
                                 resonance_frequency(p['model.a']), emit_warnings=False)
    timings['discretization_s'] = time.perf_counter() - t2
    messages = notes + disc.warnings
    if emit_warnings:
        from .discretize import LoopRateWarning
        for message in disc.warnings:
            warnings.warn(message, LoopRateWarning, stacklevel=2)
    if not disc.check.stable:
        raise SynthesisError(f'{where + ": " if where else ""}loop_rate {p["loop_rate"]:g} '
                             f'Hz: the sampled loop with the {kind} controller is unstable '
                             f'on the nominal plant (spectral radius '
                             f'{disc.check.spectral_radius:.4f}); raise loop_rate')
    checks['sampled'] = disc.check.as_dict()
    timings['total_s'] = time.perf_counter() - t0
    return ControllerDesign(kind=kind, params=p, nominal=G, weights=weights, plant=P,
                            synthesis=synthesis, K_full=K_full, K_reduced=K_red,
                            K_continuous=disc.continuous, K_discrete=disc.controller,
                            gamma_optimal=gamma_opt, gamma=gamma, gamma_reduced=gamma_red,
                            hankel_singular_values=hsv,
                            residualized_poles=disc.residualized_poles,
                            discretization_method=disc.method, checks=checks,
                            warnings=messages, timings=timings)
