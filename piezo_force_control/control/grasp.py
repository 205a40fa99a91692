"""The grasp sequence: a small, deterministic state machine over the force samples (no rclpy).

One call of :meth:`GraspSequencer.step` per force sample y_k (N) returns what the
gripper applies over [t_k, t_k + T): the force set-point, the finger's position
reference and whether the force controller holds its safe voltage instead of
regulating. Time is counted in samples (durations are rounded to whole sample periods
once), so the in-process gripper and the ROS graph take every transition at the same
sample whatever the machine load.

Phases::

    idle ──► approach ──► settle ──► regulate ──► hold ──► [analysis] ──► release ──► open ──► done
               │ no contact within approach_travel            │ contact lost
               └──────────────────────────► aborted ◄──────────┘ ◄── force > max_force (any phase)

- ``idle``: ``start_delay``; the force controller holds its safe voltage, finger open.
- ``approach``: the finger reference moves from ``open_position`` toward the object at
  ``approach_speed``; contact = ``contact_samples`` consecutive samples above
  ``contact_threshold``. No contact ``settle_time`` after the reference has travelled
  ``approach_travel``: abort (finger opens).
- ``settle``: the finger stops where contact was detected and comes to rest. With
  ``touch_force`` it first presses on after the contact until the force has reached that
  value (the object matcher measures a soft object on that press, before the squeeze).
- ``regulate``: the H-infinity loop takes over (bumpless from the held voltage) with a
  step of the set-point to ``force_setpoint`` (Fig. 15); ``regulate_time`` long.
- ``hold``: the set-point is held for ``hold_time``; ``analysis``: a multisine around the
  set-point (Fig. 16), ``analysis.run_in + analysis.duration`` long, if frequencies are set.
- ``release``: the set-point ramps down over ``release_time`` to half the contact
  threshold and stays there until the force is below ``contact_threshold`` (at most 2
  more ``release_time``): the finger's load feedforward then fades with the force
  instead of dropping (switching the loaded force cantilever to its safe voltage, or
  the finger's feedforward off, at several mN makes the tips ring at 732 Hz and hit the
  rigid object again: 20-60 mN measured).
- ``open``: the finger returns to ``open_position`` at ``open_speed`` while the force
  loop keeps 0 N; ``open_settle``; then ``done``, where the force controller goes to its
  safe voltage. (The finger stops a little past the object's surface, so 0 N may need a
  retracted force cantilever, -2 V on the rigid object: its safe voltage before the
  finger has left would push the object into the finger.)
- ``aborted``: a measured force above ``max_force`` at any moment, no contact, contact
  lost for ``lost_time`` while holding, or the force controller tripped (its safety
  envelope or the sensor supervisor, :meth:`GraspSequencer.controller_tripped`; no grasp
  starts until the trip is cleared): the force controller goes to its safe voltage at
  once and the finger reference jumps to ``open_position`` (the finger's notch keeps the
  jump from ringing); :attr:`GraspSequencer.reason` says why. Final, like ``done``.

Commanded grasps (``grasp.commanded``, for a larger graph: the controller's ``~/grasp``
and ``~/release`` services): the sequencer waits in ``idle`` for
:meth:`GraspSequencer.command` ``('grasp')``, holds until ``('release')``, and a new
``'grasp'`` from ``done`` or ``aborted`` approaches again (any number of grasps). A
``('setpoint', N)`` while regulating or holding ramps the set-point over
``force_ramp_time``. A command is applied between two samples (before the next
:meth:`~GraspSequencer.step`) and logged with that sample in
:attr:`GraspSequencer.commands`, so a run can be replayed sample for sample
(:meth:`GraspSequencer.replay`). Each grasp's outcome (``reached`` at the end of the step
window with its Fig. 15 figures, then ``released`` or ``aborted``) is appended to
:attr:`GraspSequencer.results`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .metrics import step_figures
from .. import contract
from ..errors import InputError
from ..params import ParamSpec, finite, non_negative, positive, resolve_params

__all__ = ['PHASES', 'PHASE_CODES', 'COMMANDS', 'GraspCommand', 'GraspSequencer',
           'grasp_parameter_specs', 'grasp_figures', 'multisine_magnitude', 'PREFIX']

PREFIX = 'grasp.'
PHASES = ('idle', 'approach', 'settle', 'regulate', 'hold', 'analysis', 'release', 'open',
          'done', 'aborted')
PHASE_CODES = {name: i for i, name in enumerate(PHASES)}
#: phases in which the force controller regulates (else: safe voltage)
REGULATING = frozenset({'regulate', 'hold', 'analysis', 'release', 'open'})
FINISHED = frozenset({'done', 'aborted'})
#: commands of a commanded grasp (:meth:`GraspSequencer.command`)
COMMANDS = ('grasp', 'release', 'setpoint', 'max_force', 'abort')
#: phases from which a commanded grasp may start
STARTABLE = frozenset({'idle', 'done', 'aborted'})
#: phases in which a commanded grasp holds the object (release and set-point changes)
HOLDING = frozenset({'regulate', 'hold'})


def _count(value: Any) -> str | None:
    return None if isinstance(value, int) and value >= 1 else 'must be an integer >= 1'


def _fraction(value: Any) -> str | None:
    return None if 0.0 < value <= 1.0 else f'must be within (0, 1], got {value}'


def _above_one(value: Any) -> str | None:
    return None if value > 1.0 else f'must be > 1, got {value}'


def grasp_parameter_specs() -> list[ParamSpec]:
    """The grasp script's parameters (``grasp.*``, in the controller's params file)."""
    p = PREFIX
    return [
        ParamSpec(p + 'enabled', False, '', 'run the grasp sequence (the controller node '
                  f'then publishes {contract.FINGER_REFERENCE} and {contract.FORCE_REFERENCE})'),
        ParamSpec(p + 'commanded', False, '', 'grasps on request (the controller\'s ~/grasp '
                  'and ~/release services): wait in idle, hold until released, any number '
                  'of grasps; implies enabled'),
        ParamSpec(p + 'force_ramp_time', 1e-2, 's', 'commanded: a set-point change while '
                  'holding ramps over this long', (positive,)),
        ParamSpec(p + 'force_setpoint', 8e-3, 'N', 'force to squeeze the object with '
                  '(Fig. 15: 8 mN)', (positive,)),
        ParamSpec(p + 'max_force', 15e-3, 'N', 'a measured force above this at any moment '
                  'aborts to the safe state', (positive,)),
        ParamSpec(p + 'contact_threshold', 5e-5, 'N', 'measured force above which the '
                  'object is touched (25 x the sensor noise)', (positive,)),
        ParamSpec(p + 'contact_samples', 3, '', 'consecutive samples above the threshold '
                  'that make a contact', (_count,)),
        ParamSpec(p + 'touch_force', 0.0, 'N', 'after the contact the finger keeps '
                  'approaching until the force has reached this, at most half the '
                  'set-point (contact_samples in a row), then settles: a press the object '
                  'matcher measures a soft object on before the squeeze (0: stop at the '
                  'contact)', (non_negative,)),
        ParamSpec(p + 'open_position', 0.0, 'm', 'finger reference when open', (finite,)),
        ParamSpec(p + 'approach_speed', 2.5e-4, 'm/s', 'finger reference speed toward the '
                  'object', (positive,)),
        ParamSpec(p + 'approach_travel', 3e-5, 'm', 'largest approach from open_position; '
                  'no contact by then aborts', (positive,)),
        ParamSpec(p + 'start_delay', 5e-3, 's', 'idle time before the approach',
                  (non_negative,)),
        ParamSpec(p + 'settle_time', 2e-2, 's', 'after contact, before the force step',
                  (non_negative,)),
        ParamSpec(p + 'regulate_time', 6e-2, 's', 'force step response window (Fig. 15)',
                  (positive,)),
        ParamSpec(p + 'hold_time', 4e-2, 's', 'set-point held after the step window',
                  (non_negative,)),
        ParamSpec(p + 'lost_time', 2e-3, 's', 'force below half the contact threshold this '
                  'long while holding: contact lost, abort', (positive,)),
        ParamSpec(p + 'analysis.frequencies', [0.0], 'Hz', 'multisine frequencies around '
                  'the set-point after the hold (Fig. 16); [0.0] or empty: no analysis',
                  (non_negative,)),
        ParamSpec(p + 'analysis.amplitude', 4e-4, 'N', 'amplitude of each sine',
                  (non_negative,)),
        ParamSpec(p + 'analysis.duration', 0.4, 's', 'analysed window: a whole number of '
                  'periods of every frequency', (positive,)),
        ParamSpec(p + 'analysis.run_in', 0.1, 's', 'multisine before the analysed window '
                  '(periodic steady state)', (non_negative,)),
        ParamSpec(p + 'release_time', 1e-2, 's', 'set-point ramp from force_setpoint to 0',
                  (non_negative,)),
        ParamSpec(p + 'open_speed', 2e-3, 'm/s', 'finger reference speed back to '
                  'open_position', (positive,)),
        ParamSpec(p + 'open_settle', 1e-2, 's', 'after the finger is open, before done: '
                  'the finger comes to rest (the position loop settles in ~10 ms; a grasp '
                  'started 2 ms after a 5 mm/s opening touched a ringing finger and '
                  'overshot by 0.6 %)', (non_negative,)),
        # --- the controller matched to the object (control/object_matching.py) ---------
        ParamSpec(p + 'match.enabled', False, '', 'estimate the object at the squeeze and '
                  'hand over to the H-infinity design matched to it (false: the fixed '
                  'design, the paper\'s Eq. 17, throughout)'),
        ParamSpec(p + 'match.probe_fraction', 0.25, '1', 'share of the set-point the fixed '
                  'design squeezes to before the object is estimated', (_fraction,)),
        ParamSpec(p + 'match.lag', 5, '', 'samples between the probe and the decision (the '
                  'age of the compression data it uses)', (_count,)),
        ParamSpec(p + 'match.margin', 0.9, '1', 'a set-point the amplifier cannot reach on '
                  'the measured object (at the piezo gain\'s low edge alpha_o - alpha_e) is '
                  'lowered to use this share of the voltage swing (the rest for the '
                  'transient)', (_fraction,)),
        ParamSpec(p + 'match.stiffness_min', 100.0, 'N/m', 'softest object of the design '
                  'bank', (positive,)),
        ParamSpec(p + 'match.rigid_above', 3.0e4, 'N/m', 'stiffer objects keep the fixed '
                  'design (their compliance is < 2.5 % of the cantilever\'s)', (positive,)),
        ParamSpec(p + 'match.grid_ratio', 2.0, '1', 'stiffness ratio between neighbouring '
                  'designs of the bank', (_above_one,)),
        ParamSpec(p + 'match.touch_spread', 4.0, '1', 'with touch_force: decide on the '
                  'touch press (before the squeeze) when the estimate\'s 2-sigma stiffness '
                  'interval spans at most this ratio (a soft object); else at the squeeze '
                  '(0: always at the squeeze)', (non_negative,)),
    ]


def resolve_grasp_params(given: Mapping[str, Any], where: str = '') -> dict[str, Any]:
    """Checked ``grasp.*`` parameters (others in ``given`` are ignored)."""
    mine = {k: v for k, v in given.items() if k.startswith(PREFIX)}
    p = resolve_params(grasp_parameter_specs(), mine, where)
    prefix = f'{where}: ' if where else ''
    freqs = [f for f in p[PREFIX + 'analysis.frequencies'] if f > 0]
    peak = p[PREFIX + 'force_setpoint'] + len(freqs) * p[PREFIX + 'analysis.amplitude']
    if p[PREFIX + 'force_setpoint'] >= p[PREFIX + 'max_force']:
        raise InputError(f'{prefix}{PREFIX}force_setpoint: must be < {PREFIX}max_force '
                         f'({p[PREFIX + "max_force"]!r}), got {p[PREFIX + "force_setpoint"]!r}')
    if p[PREFIX + 'contact_threshold'] >= p[PREFIX + 'force_setpoint']:
        raise InputError(f'{prefix}{PREFIX}contact_threshold: must be < force_setpoint, got '
                         f'{p[PREFIX + "contact_threshold"]!r}')
    touch = p[PREFIX + 'touch_force']
    if touch and not touch > p[PREFIX + 'contact_threshold']:
        raise InputError(f'{prefix}{PREFIX}touch_force: must be 0 or > contact_threshold '
                         f'({p[PREFIX + "contact_threshold"]!r}), got {touch!r}')
    if freqs and peak >= p[PREFIX + 'max_force']:
        raise InputError(f'{prefix}{PREFIX}analysis.amplitude: the multisine can reach '
                         f'{peak:.4g} N >= max_force {p[PREFIX + "max_force"]:.4g} N')
    if freqs and len(freqs) * p[PREFIX + 'analysis.amplitude'] >= \
            p[PREFIX + 'force_setpoint'] - p[PREFIX + 'contact_threshold']:
        raise InputError(f'{prefix}{PREFIX}analysis.amplitude: the multisine can pull the '
                         f'set-point below the contact threshold')
    duration = p[PREFIX + 'analysis.duration']
    for f in freqs:
        periods = f * duration
        if abs(periods - round(periods)) > 1e-6 * max(1.0, periods):
            raise InputError(f'{prefix}{PREFIX}analysis.frequencies: {f:g} Hz is not a whole '
                             f'number of periods in analysis.duration {duration:g} s')
    return p


@dataclass(frozen=True)
class GraspCommand:
    """What the gripper applies over one sample period."""

    force_reference: float      #: N, force set-point (meaningless while ``hold``)
    finger_reference: float     #: m
    hold: bool                  #: True: the force controller applies its safe voltage
    phase: int                  #: code in :data:`PHASES`


class GraspSequencer:
    """The grasp state machine (see the module docstring).

    Parameters
    ----------
    params : mapping
        ``grasp.*`` parameters (others ignored).
    sample_period : float
        s, of the force samples (one :meth:`step` per sample).
    where : str
        Prefix of error messages.
    """

    def __init__(self, params: Mapping[str, Any], sample_period: float, where: str = ''):
        self.params = resolve_grasp_params(params, where)
        if not (sample_period > 0 and math.isfinite(sample_period)):
            raise InputError(f'{where + ": " if where else ""}sample period must be > 0')
        T = self.T = float(sample_period)
        p = {k[len(PREFIX):]: v for k, v in self.params.items()}
        self.p = p

        def n(seconds: float) -> int:
            return int(round(seconds / T))

        self.commanded = bool(p['commanded'])
        self.setpoint = p['force_setpoint']
        self.max_force = p['max_force']
        self.n_ramp = max(1, n(p['force_ramp_time']))
        self.threshold = p['contact_threshold']
        self.touch_force = p['touch_force']
        self.open_position = p['open_position']
        self.approach_step = p['approach_speed'] * T        # m per sample
        self.open_step = p['open_speed'] * T
        self.travel_limit = p['open_position'] + p['approach_travel']
        self.n_start = n(p['start_delay'])
        self.n_settle = n(p['settle_time'])
        self.n_regulate = max(1, n(p['regulate_time']))
        self.n_hold = n(p['hold_time'])
        self.n_lost = max(1, n(p['lost_time']))
        self.n_release = n(p['release_time'])
        self.n_open_settle = n(p['open_settle'])
        self.frequencies = np.array([f for f in p['analysis.frequencies'] if f > 0])
        self.amplitude = p['analysis.amplitude']
        self.n_run_in = n(p['analysis.run_in'])
        self.n_analysis = n(p['analysis.duration']) if self.frequencies.size else 0
        m = self.frequencies.size
        # Schroeder phases: a low crest factor for the same amplitudes
        self.phases = -np.pi * np.arange(m) * (np.arange(m) + 1) / max(m, 1)
        self._analysis_reference = self.multisine(np.arange(self.n_run_in + self.n_analysis)
                                                  * T) if self.n_analysis else np.empty(0)
        self.reset()

    def multisine(self, tau: np.ndarray) -> np.ndarray:
        """The analysis set-point at ``tau`` s into the analysis phase, N: the force
        set-point plus the Schroeder-phased sines (computed once for the whole phase:
        ~20 us a sample when evaluated per sample)."""
        tau = np.asarray(tau, float)
        return self.setpoint + self.amplitude * np.sum(
            np.sin(2 * np.pi * self.frequencies * tau[..., None] + self.phases), axis=-1)

    # --- state ------------------------------------------------------------------------
    def reset(self) -> None:
        self.k = 0                        # samples seen
        self.phase = 'idle'
        self._entered = 0                 # sample at which the phase began
        self.reason = ''
        self.events: list[tuple[int, str]] = [(0, 'idle')]
        self.finger_reference = self.open_position
        self.force_reference = 0.0
        #: accepted commands: (sample before whose step it was applied, name, value)
        self.commands: list[tuple[int, str, float | None]] = []
        #: each grasp's outcomes (dicts: reached, then released or aborted)
        self.results: list[dict[str, Any]] = []
        self.grasps = 1 if not self.commanded else 0    # grasps started
        #: why the force controller is tripped ('' if it is not): no grasp starts
        self.tripped = ''
        self._new_grasp()

    @property
    def press_force(self) -> float:
        """N, the force the touch press goes to: ``touch_force``, at most half the
        set-point (0: no press, when that is not above the contact threshold)."""
        press = min(self.touch_force, 0.5 * self.setpoint)
        return press if press > self.threshold else 0.0

    def _new_grasp(self) -> None:
        """The per-grasp state, at the start of each (commanded) grasp.

        Each grasp starts at the set-point asked: the last ``setpoint`` command's, else
        ``force_setpoint`` (what the parameters read back), not one the previous grasp
        ended on (lowered by the object matcher, which says so in ``setpoint_lowered``:
        (asked, kept) N and ``setpoint_note``, or a release during a set-point ramp)."""
        asked = [value for _, name, value in self.commands if name == 'setpoint']
        self.setpoint = asked[-1] if asked else self.p['force_setpoint']
        #: None, or (asked, kept) N: this grasp's set-point lowered (see setpoint_note)
        self.setpoint_lowered: tuple[float, float] | None = None
        #: why this grasp's set-point was lowered ('' when it was not)
        self.setpoint_note = ''
        self._above = 0
        self._pressed = 0                 # consecutive samples at the touch force
        self._below = 0
        self.contact_sample: int | None = None
        self.contact_position: float | None = None
        self.step_sample: int | None = None
        self.peak_force = 0.0
        self._open_count = 0
        self._at_limit = 0
        self._window: list[float] = []    # N, the force samples of the step window
        self._ramp: tuple[float, float, int] | None = None   # (from, to, start sample)
        self._reached: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.phase in FINISHED

    @property
    def phase_code(self) -> int:
        return PHASE_CODES[self.phase]

    def upper_bound_duration(self) -> float:
        """s, the longest the script can take (no abort): for a fixed-length run."""
        T, p = self.T, self.p
        approach = p['approach_travel'] / p['approach_speed']
        open_ = (p['approach_travel'] + 1e-5) / p['open_speed']
        n = (self.n_start + approach / T + self.n_settle + self.n_regulate + self.n_hold
             + (self.n_run_in + self.n_analysis if self.n_analysis else 0) + self.n_release
             + open_ / T + self.n_open_settle + 2 * p['contact_samples'] + 10)
        return float(math.ceil(n) * T)

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self._entered = self.k
        self.events.append((self.k, phase))

    def abort(self, reason: str) -> None:
        """Go to the safe state (safe voltage, finger opens) with ``reason``."""
        if self.phase == 'aborted':
            return
        self.reason = reason
        self.force_reference = 0.0
        self.finger_reference = self.open_position
        self._enter('aborted')
        self._result('aborted', reason=reason)

    def controller_tripped(self, reason: str) -> None:
        """The force controller tripped (``reason``: why) or its trip was cleared ('').

        Tripped, a grasp under way (a scripted one also in ``idle``) goes to ``aborted``
        with ``controller tripped: <reason>`` and no grasp is started until the trip is
        cleared (the controller node: ``~/enable`` true)."""
        self.tripped = reason
        if reason and self.phase not in FINISHED and (self.phase != 'idle'
                                                      or not self.commanded):
            self.abort(f'controller tripped: {reason}')

    # --- commands (commanded grasps) -----------------------------------------------
    def command(self, name: str, value: float | None = None) -> str:
        """Apply ``name`` (one of :data:`COMMANDS`) before the next sample's step.

        Returns '' if accepted (logged in :attr:`commands`), else the reason it is
        refused (nothing changes). ``'grasp'``: from idle, done or aborted, approach;
        ``'release'``: while regulating or holding; ``'setpoint'`` (N): ramped while
        holding, else the next grasp's; ``'max_force'`` (N): the abort limit;
        ``'abort'``: the safe state now (value unused; the reason is 'commanded').
        """
        refusal = self._refusal(name, value)
        if refusal:
            return refusal
        k = self.k
        if name == 'grasp':
            self.grasps += 1
            self._new_grasp()
            self.reason = ''
            self.finger_reference = self.open_position
            self._enter('approach')
        elif name == 'release':
            if self._ramp is not None:        # release from where the ramp is
                self.setpoint = self.force_reference
                self._ramp = None
            self._enter('release')
        elif name == 'setpoint':
            if self.phase in HOLDING:
                self._ramp = (self.force_reference, float(value), k)
            self.setpoint = float(value)
        elif name == 'max_force':
            self.max_force = float(value)
        else:
            self.abort('commanded abort')
        self.commands.append((k, name, None if value is None else float(value)))
        return ''

    def _refusal(self, name: str, value: float | None) -> str:
        """Why ``command(name, value)`` is refused now ('' if it is not)."""
        phase = self.phase
        if name not in COMMANDS:
            return f'unknown command {name!r} (one of {", ".join(COMMANDS)})'
        if name in ('grasp', 'release') and not self.commanded:
            return 'grasps are scripted (grasp.commanded is false)'
        if name == 'grasp' and phase not in STARTABLE:
            return f'a grasp is under way (phase {phase}): release it first'
        if name == 'grasp' and self.tripped:
            return (f'the controller is tripped ({self.tripped}): clear the trip with '
                    f'~/enable true first')
        if name == 'release' and phase not in HOLDING:
            return f'nothing held to release (phase {phase})'
        if name in ('setpoint', 'max_force'):
            if value is None or not math.isfinite(value) or value <= 0:
                return f'{name}: must be a finite force > 0 N, got {value!r}'
            setpoint = value if name == 'setpoint' else self.setpoint
            limit = value if name == 'max_force' else self.max_force
            if setpoint >= limit:
                return (f'force_setpoint {setpoint:.6g} N must be < max_force '
                        f'{limit:.6g} N')
            if setpoint <= self.threshold:
                return (f'force_setpoint {setpoint:.6g} N must be > contact_threshold '
                        f'{self.threshold:.6g} N')
        return ''

    def replay(self, commands) -> Callable[[int], None]:
        """An ``on_step(k)`` for :func:`~piezo_force_control.sim.gripper.run_gripper`
        that applies ``commands`` ((sample, name, value), as :attr:`commands` logs them)
        at their samples: the in-process twin of a commanded graph run."""
        pending: dict[int, list] = {}
        for k, name, value in commands:
            pending.setdefault(int(k), []).append((name, value))

        def on_step(k: int) -> None:
            for name, value in pending.get(k, ()):
                refusal = self.command(name, value)
                if refusal:
                    raise InputError(f'replay: sample {k}: {name}: {refusal}')
        return on_step

    def _result(self, outcome: str, **extra: Any) -> None:
        """Append this grasp's ``outcome`` (reached, released, aborted) to :attr:`results`:
        ``setpoint_n`` the set-point held, ``setpoint_requested_n`` the one asked and
        ``setpoint_note`` why they differ ('' when they do not), ``max_force_n``, the
        peak, the contact and step samples, and the step figures once reached."""
        lowered = self.setpoint_lowered
        out: dict[str, Any] = {'grasp': self.grasps, 'outcome': outcome,
                               'sample': self.k, 't_s': self.k * self.T,
                               'setpoint_n': self.setpoint,
                               'setpoint_requested_n': (lowered[0] if lowered is not None
                                                        else self.setpoint),
                               'setpoint_note': self.setpoint_note,
                               'max_force_n': self.max_force,
                               'peak_force_n': self.peak_force,
                               'contact_sample': self.contact_sample,
                               'step_sample': self.step_sample}
        if self._reached is not None:
            out.update({key: self._reached[key] for key in
                        ('response_time_s', 'overshoot', 'static_error', 'step_peak_force_n',
                         'step_setpoint_n')})
        out.update(extra)
        self.results.append(out)

    # --- one sample -------------------------------------------------------------------
    def skip(self) -> None:
        """A sample the script does not step (the controller node inactive: safe voltage,
        finger open): counted only, so that :attr:`k` stays the plant's sample index in
        the results and the command log."""
        self.k += 1

    def step(self, force: float) -> GraspCommand:
        """The command for the sample period that starts with the force sample ``force``
        (N, measured): first the transitions this sample causes, then the outputs of the
        phase it leaves the sequencer in."""
        k = self.k
        if force > self.peak_force:
            self.peak_force = force
        if self.phase == 'regulate':
            self._window.append(force)
        if self.phase != 'aborted' and force > self.max_force:
            self.abort(f'force {force:.6g} N > max_force {self.max_force:.6g} N at '
                       f't = {k * self.T:.4f} s in phase {self.phase}')
        self._transitions(k, force)
        self._outputs(k)
        self.k = k + 1
        return GraspCommand(self.force_reference, self.finger_reference,
                            self.phase not in REGULATING, PHASE_CODES[self.phase])

    def _transitions(self, k: int, force: float) -> None:
        phase = self.phase
        age = k - self._entered
        if phase == 'idle' and age >= self.n_start and not self.commanded:
            self._enter('approach')
        elif phase == 'approach':
            self._above = self._above + 1 if force > self.threshold else 0
            in_contact = self._above >= self.p['contact_samples']
            if in_contact and self.contact_sample is None:
                self.contact_sample = k
            # the press to touch_force (0: none): on, until the force has reached it, or
            # the reference its travel limit for settle_time (a very soft object)
            press = self.press_force
            self._pressed = self._pressed + 1 if force >= press else 0
            pressed = press <= 0.0 or self._pressed >= self.p['contact_samples']
            at_limit = self.finger_reference + self.approach_step > self.travel_limit
            if in_contact and at_limit:
                self._at_limit += 1
            if in_contact and (pressed or self._at_limit > self.n_settle):
                self.contact_position = self.finger_reference
                self._enter('settle')
            elif at_limit and self._above == 0:
                # the reference is at the end of its travel: the finger (lagging at high
                # speeds) gets settle_time to arrive before the approach gives up
                self._at_limit += 1
                if self._at_limit > self.n_settle:
                    self.abort(f'no contact within approach_travel '
                               f'{self.p["approach_travel"]:.4g} m (force {force:.4g} N)')
        elif phase == 'settle' and age >= self.n_settle:
            self.step_sample = k
            self._enter('regulate')
        elif phase == 'regulate' and age >= self.n_regulate:
            self._enter('hold')
            self._step_result()
        elif phase in ('hold', 'analysis'):
            self._below = self._below + 1 if force < 0.5 * self.threshold else 0
            if self._below >= self.n_lost:
                self.abort(f'contact lost at t = {k * self.T:.4f} s (force {force:.4g} N '
                           f'for {self.p["lost_time"]:g} s)')
            elif phase == 'hold' and age >= self.n_hold and not self.commanded:
                self._enter('analysis' if self.n_analysis else 'release')
            elif phase == 'analysis' and age >= self.n_run_in + self.n_analysis:
                self._enter('release')
        elif phase == 'release' and age >= self.n_release and (
                force < self.threshold or age >= 3 * self.n_release + 1):
            self._enter('open')
        elif phase == 'open' and self.finger_reference <= self.open_position:
            self._open_count += 1
            if self._open_count > self.n_open_settle:
                self._enter('done')       # the force controller goes to its safe voltage
                self._result('released')

    def _step_result(self) -> None:
        """The step window is over: its Fig. 15 figures, the grasp's 'reached' result."""
        window = np.asarray(self._window, float)
        figures = grasp_figures(np.arange(window.size) * self.T, window, 0, window.size,
                                self.setpoint) if window.size > 1 else {}
        self._reached = {'response_time_s': figures.get('response_time_s', math.nan),
                         'overshoot': figures.get('overshoot', math.nan),
                         'static_error': figures.get('static_error', math.nan),
                         'step_peak_force_n': figures.get('peak_force_n', math.nan),
                         'step_setpoint_n': self.setpoint}
        self._result('reached')

    def _outputs(self, k: int) -> None:
        phase = self.phase
        age = k - self._entered
        if phase == 'approach':
            self.finger_reference = min(self.travel_limit,
                                        self.finger_reference + self.approach_step)
        elif phase in ('regulate', 'hold'):
            ramp = self._ramp
            if ramp is None:
                self.force_reference = self.setpoint
            else:                                # a commanded set-point change
                start, target, k0 = ramp
                frac = (k - k0 + 1) / self.n_ramp
                if frac >= 1.0:
                    self._ramp = None
                    self.force_reference = target
                else:
                    self.force_reference = start + (target - start) * frac
        elif phase == 'analysis':             # (it ends at age n_run_in + n_analysis)
            self.force_reference = float(self._analysis_reference[age])
        elif phase == 'release':
            # down to a floor below the contact threshold, kept > 0 (squeezing for the
            # finger) until the force has followed
            self.force_reference = max(0.5 * self.threshold, self.setpoint * (
                1.0 - (age + 1) / (self.n_release + 1)))
        elif phase == 'open':
            self.force_reference = 0.0
            self.finger_reference = max(self.open_position,
                                        self.finger_reference - self.open_step)
        elif phase in FINISHED:
            self.force_reference = 0.0

    def summary(self) -> dict[str, Any]:
        """Phase, reason, events (sample, phase), contact and step samples, peak force."""
        return {'phase': self.phase, 'reason': self.reason, 'samples': self.k,
                'events': [{'sample': k, 't_s': k * self.T, 'phase': p}
                           for k, p in self.events],
                'contact_sample': self.contact_sample,
                'contact_finger_reference_m': self.contact_position,
                'step_sample': self.step_sample, 'peak_force_n': self.peak_force}


# --- figures ----------------------------------------------------------------------------

def _smooth(y: np.ndarray, width: int) -> np.ndarray:
    """Centered moving mean over ``width`` samples (edges: shorter windows)."""
    if width <= 1:
        return y.copy()
    kernel = np.ones(width)
    num = np.convolve(y, kernel, mode='same')
    den = np.convolve(np.ones_like(y), kernel, mode='same')
    return num / den


def grasp_figures(t: np.ndarray, force: np.ndarray, step_index: int, end_index: int,
                  setpoint: float, smooth_s: float = 1e-3) -> dict[str, Any]:
    """Fig. 15 figures of the force step from sample ``step_index`` to ``end_index``.

    ``force`` is the measured force (N); the figures are taken on its centered moving
    mean over ``smooth_s`` (1 ms = 10 samples at 10 kHz: the sensor noise, 2 uN rms, would
    otherwise count as overshoot). Response time: 5 % settling toward the final value
    (mean of the last 5 % of the window), from the step; overshoot and static error as
    in :func:`~piezo_force_control.control.metrics.step_figures`; peak force: the largest
    measured (raw) force in the window.
    """
    t = np.asarray(t, float)
    force = np.asarray(force, float)
    window = slice(int(step_index), int(end_index))
    tt = t[window] - t[int(step_index)]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    y = _smooth(force[window], max(1, int(round(smooth_s / dt))))
    figures = step_figures(tt, y, setpoint)
    figures['response_time_s'] = figures.pop('settling_time_s')
    figures['peak_force_n'] = float(np.max(force[window])) if tt.size else math.nan
    figures['preload_n'] = float(force[int(step_index)]) if tt.size else math.nan
    figures['setpoint_n'] = float(setpoint)
    return figures


def multisine_magnitude(t: np.ndarray, output: np.ndarray, reference: np.ndarray,
                        frequencies: Sequence[float]) -> np.ndarray:
    """|Y/R| at each frequency of a multisine: both signals fitted (least squares) with a
    sine and cosine per frequency plus an offset, over the given (whole-period) window."""
    t = np.asarray(t, float)
    w = 2 * np.pi * np.asarray(frequencies, float)
    basis = np.column_stack([np.sin(np.outer(t, w)), np.cos(np.outer(t, w)),
                             np.ones_like(t)])
    cy, *_ = np.linalg.lstsq(basis, np.asarray(output, float), rcond=None)
    cr, *_ = np.linalg.lstsq(basis, np.asarray(reference, float), rcond=None)
    m = w.size
    ay = np.hypot(cy[:m], cy[m:2 * m])
    ar = np.hypot(cr[:m], cr[m:2 * m])
    return ay / ar
