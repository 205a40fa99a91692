"""The controller's declared parameters (node section ``controller:`` of controller.yaml).

One :class:`~piezo_force_control.params.ParamSpec` list, so that the ``controller`` node
declares exactly what :func:`~piezo_force_control.control.design.design_controller` reads,
with defaults, SI units and descriptions. Defaults are the paper's values (model, Eq. 23).
"""
from __future__ import annotations

from typing import Any, Mapping

from ..errors import InputError
from ..params import ParamSpec, finite, non_negative, one_of, positive, resolve_params

__all__ = ['controller_parameter_specs', 'resolve_controller_params', 'DESIGN_KINDS']

#: controllers the runtime can run: the H-infinity design, the paper's K (Eq. 24), a PI.
DESIGN_KINDS = ('hinf', 'paper', 'pi')

#: lowest loop rate, as a fraction of the plant resonance (model.a): below it the
#: pole-zero matching maps the controller's poles onto z = 0 and SLICOT's td04ad in the
#: discretization does not return (loop_rate 20 Hz, a 732 Hz resonance: measured; 25 Hz
#: still returned "unstable" in 0.3 s)
MIN_LOOP_RATE_PER_RESONANCE = 0.1
#: highest loop rate, Hz: the sampled-loop checks simulate 0.2 s, 2e5 steps at 1 MHz (2.4 s
#: here; 1e7 Hz took 16 s, 1e12 Hz fails in the linear algebra)
MAX_LOOP_RATE = 1e6


def _int_at_least(low: int):
    def check(value: Any) -> str | None:
        return None if value >= low else f'must be >= {low}'
    return check


def _at_least(low: float):
    def check(value: Any) -> str | None:
        if finite(value):
            return 'must be finite'
        return None if value >= low else f'must be >= {low:g}'
    return check


def _below(high: float):
    def check(value: Any) -> str | None:
        if finite(value):
            return 'must be finite'
        return None if value < high else f'must be < {high:g}'
    return check


def controller_parameter_specs() -> list[ParamSpec]:
    """All parameters of the controller (names flat and dotted, as ROS 2 declares them)."""
    P = ParamSpec
    return [
        P('design', 'hinf', '', 'controller to run: hinf (synthesized from the weights), '
          'paper (the reduced K of Eq. 24) or pi (PI tuned on the nominal model)',
          (one_of(*DESIGN_KINDS),)),
        # --- nominal model (Eq. 18): G(s) = alpha_o/sp / (a s^2 + b s + 1) --------------
        P('model.alpha_o', 502e-9, 'm/V', 'nominal piezo gain (middle slope of the '
          'hysteresis quadrilateral, Eq. 10)', (positive,)),
        P('model.alpha_e', 64e-9, 'm/V', 'gain uncertainty radius (Eq. 10); the design '
          'must hold for alpha_o +- alpha_e', (non_negative,)),
        P('model.sp', 1.931e-3, 'm/N', 'elastic constant of the cantilever', (positive,)),
        P('model.a', 4.722e-8, 's^2', 'inertial coefficient of D(s) = 1/(a s^2 + b s + 1)',
          (positive,)),
        P('model.b', 1.304e-5, 's', 'viscous coefficient of D(s)', (positive,)),
        # --- the object the design is matched to (Eq. 15); stiffness 0: Eq. 17, se = 0 --
        P('model.object.stiffness', 0.0, 'N/m', 'ke of the object the H-infinity problem '
          'is posed with (Eq. 15); 0: the paper\'s Eq. 17 (se = 0, the object only a gain '
          'uncertainty)', (non_negative,)),
        P('model.object.damping', 0.0, 'N s/m', 'ce of that object', (non_negative,)),
        P('model.object.mass', 0.0, 'kg', 'me of that object', (non_negative,)),
        P('model.object.stiffness_uncertainty', 0.3, '1', 'relative error of the stiffness '
          'estimate the matched design must tolerate (its loop-gain margin covers ke '
          '(1 +- this) on top of alpha_o +- alpha_e)', (non_negative, _below(1.0))),
        # --- weights (Eq. 23) ----------------------------------------------------------
        P('weights.source', 'specs', '', 'specs: derive W1, W2 from specs.* (robust over '
          'alpha_o +- alpha_e); explicit: use weights.w1_inv.* and weights.w1w2_inv.* '
          '(the paper\'s Eq. 23 by default)', (one_of('specs', 'explicit'),)),
        P('weights.w1_inv.gain', 1e-3, '1', '1/W1 = gain (zero_time s + 1)/(pole_time s + 1): '
          'bound on |S| (Eq. 22); gain = static error', (positive,)),
        P('weights.w1_inv.zero_time', 3.0, 's', '1/W1 zero time constant', (non_negative,)),
        P('weights.w1_inv.pole_time', 3e-3, 's', '1/W1 pole time constant (the wanted '
          'closed-loop time constant)', (non_negative,)),
        P('weights.w1w2_inv.gain', 1e-2, 'N/V', '1/(W1 W2) = gain (zero_time s + 1)/'
          '(pole_time s + 1): bound on |S G| (disturbance rejection, Eq. 22)', (positive,)),
        P('weights.w1w2_inv.zero_time', 0.1, 's', '1/(W1 W2) zero time constant',
          (non_negative,)),
        P('weights.w1w2_inv.pole_time', 1e-3, 's', '1/(W1 W2) pole time constant '
          '(1/(2 pi pole_time) = rejection cut-off, 160 Hz)', (non_negative,)),
        P('weights.effort', 1e-4, 'N/V', 'control-effort weight rho (z = rho U): makes D12 '
          'full rank and bounds |K S| < gamma/rho; larger = slower controller roll-off',
          (positive,)),
        # --- specifications (the paper's, Section IV-B) -------------------------------
        P('specs.response_time', 0.01, 's', '5 % settling time wanted for a step',
          (positive,)),
        P('specs.static_error', 1e-3, '1', 'static error wanted (fraction of the reference)',
          (positive, _below(1.0))),
        P('specs.rejection_cutoff', 160.0, 'Hz', 'disturbance rejection: cut-off frequency '
          'of the low-pass bound 1/(W1 W2)', (positive,)),
        P('specs.rejection_dc_gain', 1e-2, 'N/V', 'disturbance rejection: bound on |S G| at '
          'low frequency', (positive,)),
        P('specs.rejection_hf_gain', 1.0, 'N/V', 'disturbance rejection: bound on |S G| above '
          'the cut-off', (positive,)),
        P('specs.design_margin', 1.1, '1', 'margin for gamma > 1 (the spec-derived weights '
          'aim this much tighter)', (_at_least(1.0),)),
        # --- synthesis, reduction, discretization ------------------------------------
        P('synthesis.time_limit', 10.0, 's', 'wall-clock limit of one synthesis (run in a '
          'child process that is killed on time-out)', (positive,)),
        P('synthesis.gamma_backoff', 0.02, '1', 'synthesize at gamma_opt (1 + backoff): '
          'the gamma-optimal controller has a pole near infinity (|s| ~ 1e10)',
          (non_negative,)),
        P('reduction.order', 3, '', 'order of the reduced controller (balanced truncation, '
          'Eq. 24)', (_int_at_least(1),)),
        P('reduction.method', 'truncate', '', 'balanced truncation (truncate) or balanced '
          'residualization (matchdc, keeps the DC gain)', (one_of('truncate', 'matchdc'),)),
        P('reduction.fast_pole_factor', 10.0, '1', 'controller modes faster than this many '
          'times the Nyquist frequency are residualized before discretizing',
          (_at_least(1.0),)),
        P('loop_rate', 10000.0, 'Hz', 'control loop / sensor rate', (positive,)),
        P('discretization.method', 'matched', '', 'matched (pole-zero matching), tustin '
          '(prewarped at the plant resonance) or zoh', (one_of('matched', 'tustin', 'zoh'),)),
        # --- runtime ------------------------------------------------------------------
        P('voltage_min', -100.0, 'V', 'lowest voltage sent to the amplifier', (finite,)),
        P('voltage_max', 100.0, 'V', 'highest voltage sent to the amplifier', (finite,)),
        P('reference_min', 0.0, 'N', 'lowest force reference accepted (an object cannot '
          'pull)', (finite,)),
        P('max_force', 0.02, 'N', 'highest force reference accepted (fragile objects); '
          'references above are clamped', (positive,)),
        P('safe_voltage', 0.0, 'V', 'voltage applied while the force sensor is invalid',
          (finite,)),
        P('antiwindup.enabled', True, '', 'observer-form anti-windup on the voltage limits'),
        P('antiwindup.bandwidth', 100.0, 'Hz', 'speed of the anti-windup state correction '
          'while saturated (poles of A - L C)', (positive,)),
        # --- PI (design = pi) ---------------------------------------------------------
        P('pi.gain_margin', 6.0, 'dB', 'PI tuning rule: gain margin kept at the resonance',
          (positive,)),
        P('pi.zero_ratio', 2.0, '1', 'PI tuning rule: PI zero frequency ki/kp as a '
          'multiple of the plant resonance', (positive,)),
    ]


def resolve_controller_params(given: Mapping[str, Any], where: str = '',
                              allow_unknown: bool = False) -> dict[str, Any]:
    """Defaults overlaid with ``given``, each value checked, plus the cross-field checks.

    Raises
    ------
    InputError
        One line naming the field, e.g. ``ctrl.yaml: voltage_max: must be > voltage_min``.
    """
    params = resolve_params(controller_parameter_specs(), given, where, allow_unknown)
    prefix = f'{where}: ' if where else ''

    def fail(name: str, reason: str) -> None:
        raise InputError(f'{prefix}{name}: {reason}, got {params[name]!r}')

    if params['model.alpha_e'] >= params['model.alpha_o']:
        fail('model.alpha_e', f'must be < model.alpha_o ({params["model.alpha_o"]:g})')
    if params['voltage_max'] <= params['voltage_min']:
        fail('voltage_max', f'must be > voltage_min ({params["voltage_min"]:g})')
    if params['max_force'] <= params['reference_min']:
        fail('max_force', f'must be > reference_min ({params["reference_min"]:g})')
    if not params['voltage_min'] <= params['safe_voltage'] <= params['voltage_max']:
        fail('safe_voltage', 'must lie within [voltage_min, voltage_max]')
    from .nominal import resonance_frequency
    lowest = MIN_LOOP_RATE_PER_RESONANCE * resonance_frequency(params['model.a'])
    if params['loop_rate'] < lowest:
        fail('loop_rate', f'must be >= {lowest:.0f} Hz ({MIN_LOOP_RATE_PER_RESONANCE:g} x '
                          f'the plant resonance of model.a: below it the design cannot be '
                          f'discretized)')
    if params['loop_rate'] > MAX_LOOP_RATE:
        fail('loop_rate', f'must be <= {MAX_LOOP_RATE:g} Hz (the sampled-loop checks)')
    for weight in ('w1_inv', 'w1w2_inv'):
        zero, pole = f'weights.{weight}.zero_time', f'weights.{weight}.pole_time'
        if (params[zero] > 0) != (params[pole] > 0):
            bad, other = (zero, pole) if params[pole] > 0 else (pole, zero)
            fail(bad, f'must be > 0 when {other.rsplit(".", 1)[1]} is (else the weight is '
                      f'not biproper and W1 or W2 is improper)')
    return params
