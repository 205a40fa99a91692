"""The microgripper in-process: force cantilever, finger, H-infinity loop, grasp sequence.

This is the reference the ROS graph (``cantilever`` + ``finger`` + ``controller`` nodes in
lockstep) reproduces sample for sample: the same objects, called in the same order::

    at t_k:  F_k, delta_k   measured by the force cantilever
             cmd_k          = sequencer.step(F_k)          (force set-point, finger reference)
             u_k            = controller.step(F_k, r_k)    (or its safe voltage: cmd.hold)
             q_k            = finger tip position
    then:    force cantilever holds u_k and q_k over [t_k, t_k + T)
             finger           steps with its reference p_k and the object's reaction

The finger (:class:`Finger`) is a second :class:`~piezo_force_control.physics.CantileverPlant`
(its own piezo: hysteresis, creep, noise seed) under the position loop of
:mod:`piezo_force_control.control.position_loop`. The object sits between the tips: its
compression ``c = delta + q - gap`` is computed by the force cantilever's plant from the
finger tip position ``q`` it receives (held over the sample).

The reaction on the finger (why it is not simply ``-F_k`` held over the sample)
    The two cantilevers exchange their values once per sample. Applying the last
    measured force to the finger as a constant load is an explicit (Jacobi) coupling of
    two masses through the object's stiffness, and a sample (100 us) is longer than the
    contact modes (2.9 kHz flexible, 14 kHz rigid): that exchange diverges within ~30 ms
    on both presets (spectral radius 1.15 flexible, 2.04 rigid, measured). So the finger's
    plant carries the object's stiffness and damping (``contact.*``) as its own contact
    block, and over each sample it pushes against the object as against a surface held
    where the force cantilever's tip is (the force cantilever, symmetrically, sees the
    finger tip held where it was at t_k): in contact the surface is placed so that the
    compression at t_k is ``F_k / stiffness`` (anchored to the measured force, which the
    force cantilever computed) and moved on by half a sample of the tips' last travel
    (they move together on a stiff object; without it a receding finger lost the
    object in its own view while the force cantilever still measured 0.5 mN, and the
    pair chattered); before contact at ``gap - delta_k`` (so the first touch is already
    implicit). That is the interface-stiffness coupling of co-simulation: stable from
    0.5 to 25x the object's stiffness (spectral radius 0.944 flexible, 0.992 rigid with
    the true values). Against the same physics at 100 kHz (a finger pressing the object
    on the force cantilever at rest, 0.2 s): final force within 0.1 % on both presets;
    the flexible transient matches, on the rigid object the pair's common motion after
    the touch rings at ~25 Hz for ~50 ms at 10 kHz where it is smooth at 100 kHz (in
    the grasp: force overshoot ~0.75 % instead of 0.6 %). The tip load is then ``-F`` as
    the physics says, computed implicitly. Fast impacts on the rigid object (> 1 mm/s)
    are under-resolved at 10 kHz either way (the contact mode is above the Nyquist rate).

No rclpy here: the ``finger`` node runs :class:`Finger`, the in-process gripper
:func:`run_gripper`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .. import contract
from ..control.position_loop import PREFIX as LOOP_PREFIX
from ..control.position_loop import PositionLoop, position_loop_parameter_specs
from ..errors import InputError
from ..params import ParamSpec, non_negative, positive, resolve_params
from ..physics import NODE_SPECS as CANTILEVER_NODE_SPECS
from ..physics import OBJECT_PRESETS, CantileverPlant, SimResult
from ..control.grasp import PHASE_CODES, GraspSequencer, grasp_figures

__all__ = ['Finger', 'FINGER_NODE_SPECS', 'CONTACT_SPECS', 'finger_parameter_specs',
           'contact_from_cantilever', 'GripperResult', 'run_gripper', 'PHASE_NAMES']

#: virtual gap of the finger plant's contact block, m (keeps it out of contact at reset)
_OFFSET = 1e-3

#: the finger node's own parameters (allowed in the same params-file section)
FINGER_NODE_SPECS = (
    ParamSpec('clock_mode', 'lockstep', '', 'lockstep (answer every force sample, sim '
              'time) | wall (a timer at sample_rate on the latest values)'),
    ParamSpec('lockstep_timeout', 1.0, 's', 'wall time to wait for the position '
              'reference of a sample before stepping with the last one', (positive,)),
    ParamSpec('lockstep_inputs', ['force', 'deflection'], '',
              'what each step waits for: force and deflection (always), '
              'position_reference and force_reference (one per force sample, from the '
              'grasp sequence)'),
    ParamSpec('reference', 0.0, 'm', 'finger position reference until '
              f'{contract.FINGER_REFERENCE} publishes one'),
    ParamSpec('start_subscribers', 1, '', f'matched {contract.FINGER_POSITION} subscribers '
              'awaited (at most 10 s) before the first position goes out (2 with a recorder)',
              (non_negative,)),
    ParamSpec('duration', 0.0, 's', 'simulated time after which the node stops (0: never)',
              (non_negative,)),
)

CONTACT_SPECS = (
    ParamSpec('contact.stiffness', 0.0, 'N/m', 'stiffness of the object between the tips '
              '(0: none); the coupling is stable from 0.5 to 25x the true value',
              (non_negative,)),
    ParamSpec('contact.damping', 0.0, 'N s/m', 'damping of the object', (non_negative,)),
    ParamSpec('contact.gap', 0.0, 'm', 'the force cantilever\'s object.gap (the first '
              'touch is predicted from it)', (non_negative,)),
    ParamSpec('contact.force_threshold', 1e-5, 'N', 'measured force above which the '
              'reaction is anchored to it (5 x the sensor noise)', (positive,)),
)


def finger_parameter_specs() -> list[ParamSpec]:
    """The finger's physics (the plant's blocks minus ``object.*``), contact and loop."""
    plant = [s for s in CantileverPlant.parameter_specs() if not s.name.startswith('object.')]
    return plant + list(CONTACT_SPECS) + position_loop_parameter_specs()


def contact_from_cantilever(cantilever_params: Mapping[str, Any]) -> dict[str, float]:
    """The ``contact.*`` finger parameters matching the force cantilever's object."""
    params = dict(cantilever_params)
    preset = params.get('object.preset', 'flexible')
    gap = float(params.get('object.gap', 0.0))
    if preset == 'none':
        return {'contact.stiffness': 0.0, 'contact.damping': 0.0, 'contact.gap': gap}
    if preset in OBJECT_PRESETS:
        ke, ce, _ = OBJECT_PRESETS[preset]
    else:
        ke = float(params.get('object.stiffness', 4e3))
        ce = float(params.get('object.damping', 0.2))
    return {'contact.stiffness': float(ke), 'contact.damping': float(ce),
            'contact.gap': gap}


class Finger:
    """The position-controlled finger with the object's reaction (module docstring).

    Parameters
    ----------
    params : mapping
        Flat ``finger:`` parameters (plant blocks, ``contact.*``, ``position_loop.*``);
        the node's own names (:data:`FINGER_NODE_SPECS`) are ignored.
    seed : int, optional
        Noise seed (overrides ``seed``).
    where : str
        Prefix of error messages (the params file).
    """

    def __init__(self, params: Mapping[str, Any] | None = None, seed: int | None = None,
                 where: str = ''):
        params = dict(params or {})
        node_names = {s.name for s in FINGER_NODE_SPECS} | {s.name for s in
                                                             CANTILEVER_NODE_SPECS}
        prefix = f'{where}: ' if where else ''
        for name in params:
            if name.startswith('object.'):
                raise InputError(f'{prefix}{name}: the finger has no object block; set '
                                 f'contact.* (the object between the tips)')
        own = {k: v for k, v in params.items() if k not in node_names}
        contact_names = {s.name for s in CONTACT_SPECS}
        self.contact = resolve_params(CONTACT_SPECS, {k: v for k, v in own.items()
                                                      if k in contact_names}, where)
        loop_params = {k: v for k, v in own.items() if k.startswith(LOOP_PREFIX)}
        plant_params = {k: v for k, v in own.items()
                        if k not in contact_names and not k.startswith(LOOP_PREFIX)}
        plant_params.update(self._object_block())
        self.plant = CantileverPlant(plant_params, seed=seed, where=where)
        self.loop = PositionLoop(self.plant.sample_period, loop_params, where)
        self.where = where
        self._sample = self.plant.measure()
        self._previous = self._sample.deflection_true      # q_(k-1), m
        self.steps = 0
        self._squeezed = 0                 # samples since the force loop began squeezing

    def _object_block(self) -> dict[str, Any]:
        k = self.contact['contact.stiffness']
        if k <= 0:
            return {'object.preset': 'none'}
        return {'object.preset': 'custom', 'object.stiffness': k,
                'object.damping': self.contact['contact.damping'], 'object.mass': 0.0,
                'object.gap': _OFFSET}

    @classmethod
    def parameter_specs(cls) -> list[ParamSpec]:
        return finger_parameter_specs()

    @property
    def params(self) -> dict[str, Any]:
        """Parameters in effect (plant minus its internal object block, contact, loop)."""
        out = {k: v for k, v in self.plant.params.items() if not k.startswith('object.')}
        out.update(self.contact)
        out.update(self.loop.params)
        return out

    @property
    def sample_period(self) -> float:
        return self.plant.sample_period

    @property
    def time(self) -> float:
        return self.plant.time

    @property
    def position(self) -> float:
        """Tip position q_k (m, toward the object): the simulator's true value, which the
        force cantilever's object touches."""
        return self._sample.deflection_true

    @property
    def measured_position(self) -> float:
        """The finger's position sensor at t_k (m): what the position loop acts on."""
        return self._sample.deflection

    @property
    def sample(self):
        """The finger plant's :class:`~piezo_force_control.physics.PlantSample` at t_k."""
        return self._sample

    def surface(self, force: float, cantilever_deflection: float) -> float:
        """The finger plant's contact input for this sample (see the module docstring)."""
        k = self.contact['contact.stiffness']
        if k <= 0:
            return 0.0
        q = self._sample.deflection_true
        if force > self.contact['contact.force_threshold']:
            # the surface moves on with the pair of tips: at mid-sample it is half a
            # sample's travel further (the tip's last velocity)
            return _OFFSET + force / k - q - 0.5 * (q - self._previous)
        return _OFFSET + cantilever_deflection - self.contact['contact.gap']

    def step(self, reference: float, force: float, cantilever_deflection: float,
             force_reference: float = 0.0) -> float:
        """Hold the loop's voltage over [t_k, t_k + T) with the object's reaction.

        Parameters
        ----------
        reference : float
            Position reference p_k, m.
        force, cantilever_deflection : float
            The force cantilever's measured force F_k (N) and deflection delta_k (m).
        force_reference : float
            The force set-point r_k (N); ``> 0``: the force loop squeezes the object.

        Notes
        -----
        Squeezing (``force_reference > 0``), the load feedforward of the position loop
        compensates the reaction ``force``: the force cantilever, regulated, acts as a
        force source and the finger, its load compensated and its integrator removing
        the rest (the feedforward's gain is off by up to ~18 % with the hysteresis), as
        the fixed jaw of the paper's experiment (measured: force overshoot 0.02 %
        flexible, 0.6 % rigid with the exact 100 kHz coupling; without the feedforward 4-6
        %, with the integrator frozen 0.4-1.5 % and a slow drift). Without squeezing there
        is no load feedforward: the force cantilever then holds a voltage and is a
        spring, and feeding its force forward would close a positive loop through the
        object (measured: a runaway within ~15 ms on the rigid object).

        Returns
        -------
        float
            The tip position q_(k+1), m.
        """
        if not (math.isfinite(force) and math.isfinite(cantilever_deflection)):
            force, cantilever_deflection = 0.0, -1.0      # no valid sample: no contact
        surface = self.surface(force, cantilever_deflection)
        self._previous = self._sample.deflection_true
        squeezing = force_reference > 0.0
        self._squeezed = self._squeezed + 1 if squeezing else 0
        voltage = self.loop.step(self._sample.deflection, reference,
                                 force if squeezing else 0.0,
                                 self.loop.integral_gain_squeezing(self._squeezed))
        self._sample = self.plant.step(voltage, surface, 0.0)
        self.steps += 1
        return self._sample.deflection_true

    def reconfigure(self, changes: Mapping[str, Any], where: str = '') -> None:
        """Apply changed parameters keeping the state (plant, contact); a loop change
        starts the new loop from the running one's integrator. InputError: nothing changed."""
        merged = self.params
        merged.update(changes)
        new = Finger(merged, seed=self.plant.seed, where=where or self.where)
        loop_changed = any(k.startswith(LOOP_PREFIX) for k in changes)
        contact_names = {s.name for s in CONTACT_SPECS}
        plant_changes = {k: v for k, v in changes.items()
                         if not k.startswith(LOOP_PREFIX) and k not in contact_names}
        if any(k in contact_names for k in changes):
            plant_changes.update(new._object_block())
        if plant_changes:
            self.plant.reconfigure(plant_changes, where)
        self.contact = new.contact
        if loop_changed:
            integral, voltage = self.loop.integral, self.loop.voltage
            self.loop = new.loop
            self.loop.integral = integral
            self.loop.voltage = voltage


@dataclass
class GripperResult:
    """An in-process gripper run: one entry per sample t_k (SI)."""

    sim: SimResult                   #: the force cantilever's samples
    voltage_command: np.ndarray      #: V, u_k (force controller)
    force_reference: np.ndarray      #: N
    finger_reference: np.ndarray     #: m, p_k
    finger_position: np.ndarray      #: m, q_k (true tip)
    finger_measured: np.ndarray      #: m, the finger's sensor
    finger_voltage: np.ndarray       #: V
    phase: np.ndarray                #: int8 codes of :data:`~.grasp.PHASES`
    sequencer: dict[str, Any] = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.sim.t

    @property
    def force(self) -> np.ndarray:
        return self.sim.force

    def figures(self, setpoint: float | None = None) -> dict[str, Any]:
        """Fig. 15 figures of the grasp's force step (:func:`~.grasp.grasp_figures`) over
        regulate + hold, or ``{}`` without a step."""
        seq = self.sequencer
        k0 = seq.get('step_sample')
        if k0 is None:
            return {}
        after = [e['sample'] for e in seq['events']
                 if e['sample'] > k0 and e['phase'] not in ('regulate', 'hold')]
        k1 = min(after) if after else self.t.size
        figures = grasp_figures(self.t, self.force, k0, k1, setpoint or seq['setpoint_n'])
        figures['peak_force_grasp_n'] = float(np.max(self.force))
        return figures


def run_gripper(cantilever: CantileverPlant, finger: Finger, controller,
                steps: int, sequencer: GraspSequencer | None = None,
                force_reference=None, finger_reference=None,
                on_step: Callable[[int], None] | None = None,
                stop_when_finished: bool = False, matcher=None) -> GripperResult:
    """Run the gripper for ``steps`` samples from the current states.

    Parameters
    ----------
    cantilever : CantileverPlant
        The force cantilever with its object.
    finger : Finger
    controller : ForceController
        ``step(force, reference)``, ``hold()`` (safe voltage).
    steps : int
    sequencer : GraspSequencer, optional
        The grasp script (it also gives the finger its force set-point, for the load
        feedforward); else ``force_reference`` (N, the controller's) and
        ``finger_reference`` (m) per sample (arrays or scalars; default 0), and the
        finger has no force set-point (as the ``finger`` node without ``force/reference``).
    stop_when_finished : bool
        End at the sample after the sequencer reached done/aborted.
    matcher : ObjectMatcher, optional
        Matches the force controller to the object at the squeeze
        (:mod:`piezo_force_control.control.object_matching`; with ``sequencer``): fed the
        measured force and compression (the finger's tip position, as the finger node
        publishes it, plus the measured deflection) of every sample.
    """
    n = int(steps)
    if cantilever.sample_period != finger.sample_period:
        raise InputError(f'finger sample_rate {1 / finger.sample_period:g} Hz differs from '
                         f'the cantilever\'s {1 / cantilever.sample_period:g} Hz')
    fr = np.broadcast_to(np.asarray(0.0 if force_reference is None else force_reference,
                                    float), (n,))
    pr = np.broadcast_to(np.asarray(0.0 if finger_reference is None else finger_reference,
                                    float), (n,))
    u = np.empty(n)
    r_out = np.empty(n)
    p_out = np.empty(n)
    q_out = np.empty(n)
    qm_out = np.empty(n)
    uf_out = np.empty(n)
    ph = np.zeros(n, dtype=np.int8)
    run = cantilever.start_run(n)
    ctrl_step, ctrl_hold = controller.step, getattr(controller, "hold", None)
    advance = run.step
    finger_step = finger.step
    loop = finger.loop
    seq_step = sequencer.step if sequencer is not None else None
    compression = np.empty(n) if matcher is not None else None   # q_k + delta_k, m
    done = n
    for k in range(n):
        if on_step is not None:
            on_step(k)
        F = run.force(k)
        dc = run.deflection(k)
        if seq_step is not None:
            cmd = seq_step(F)
            if matcher is not None:
                # (a lowered set-point applies from the next sample)
                compression[k] = finger.position + dc
                matcher.observe(sequencer, k, F, compression.__getitem__, controller)
            r, p = cmd.force_reference, cmd.finger_reference
            v = ctrl_hold() if cmd.hold else ctrl_step(F, r)
            ph[k] = cmd.phase
        else:
            r, p = fr[k], pr[k]
            v = ctrl_step(F, r)
        q = finger.position
        u[k], r_out[k], p_out[k], q_out[k] = v, r, p, q
        qm_out[k] = finger.measured_position
        advance(k, v, q)
        finger_step(p, F, dc, r if seq_step is not None else 0.0)
        uf_out[k] = loop.voltage
        if stop_when_finished and sequencer is not None and sequencer.finished:
            done = k + 1
            break
    sim = run.finish(done)
    summary = sequencer.summary() if sequencer is not None else {}
    if sequencer is not None:
        summary['setpoint_n'] = sequencer.setpoint
    if matcher is not None:
        summary['object_match'] = [d.as_dict() for d in matcher.decisions]
    return GripperResult(sim=sim, voltage_command=u[:done], force_reference=r_out[:done],
                         finger_reference=p_out[:done], finger_position=q_out[:done],
                         finger_measured=qm_out[:done], finger_voltage=uf_out[:done],
                         phase=ph[:done], sequencer=summary)


PHASE_NAMES = {code: name for name, code in PHASE_CODES.items()}
