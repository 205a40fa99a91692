"""The microgripper in-process: force cantilever, finger, H-infinity loop, grasp sequence.

This is the reference the ROS graph (``cantilever`` + ``finger`` + ``controller`` nodes in
lockstep) reproduces sample for sample: the same objects, called in the same order::

    at t_k:  F_k, delta_k, q_k   measured by the force cantilever (q_k: the finger's tip)
             supervisor.accept(t_k, F_k)                    (the sensor supervision)
             cmd_k          = sequencer.step(F_k)          (force set-point, finger reference)
             u_k            = controller.step(F_k, r_k)    (or its safe voltage: cmd.hold,
                                                            a time-out, a trip)
             psi_f,k        = finger.step(q_k, p_(k-1), F_k, r_(k-1))
    then:    force cantilever holds u_k and psi_f,k over [t_k, t_k + T)

One mechanical system (``paired_finger``)
    The two tips squeeze the object between them, so the force cantilever's plant
    integrates them together: its modes, the object and the finger's tip, in one exact
    zero-order hold (:mod:`piezo_force_control.physics.paired_finger`). The finger
    (:class:`Finger`) is a second :class:`~piezo_force_control.physics.CantileverPlant`
    used for its own piezo only (delay, amplifier, hysteresis, creep, noise seed; its
    ``actuate`` gives the static deflection psi_f) and its position sensor (``sense``,
    on the tip the force cantilever simulated), under the position loop of
    :mod:`piezo_force_control.control.position_loop`. Integrated together, every object
    is as stable as its physics: two plants exchanging the finger's position and the
    force once per sample would couple explicitly through the object's stiffness, which
    at 10 kHz diverges on lightly damped objects and rings on the rigid one.

The finger's reference lags one sample
    The finger acts at t_k on the position reference and force set-point of t_(k-1): in
    the graph the cantilever's sample k then waits for two answers computed in parallel
    (the controller's u_k, the finger's psi_f,k: each one hop from the sample), not for a
    chain of three. The references are slow (an approach ramp, a set-point's sign), so a
    sample (100 us) of lag changes nothing measurable; the in-process gripper lags them
    the same way, so the two stay identical.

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
from ..params import ParamSpec, non_negative, positive
from ..physics import NODE_SPECS as CANTILEVER_NODE_SPECS
from ..physics import CantileverPlant, PlantConfig, SimResult
from ..control.grasp import PHASE_CODES, GraspSequencer, grasp_figures
from ..control.supervisor import SAFE, SENSOR_TIMEOUT, SensorSupervisor, drive

__all__ = ['Finger', 'FINGER_NODE_SPECS', 'finger_parameter_specs',
           'GripperResult', 'run_gripper', 'PHASE_NAMES']

#: the finger node's own parameters (allowed in the same params-file section)
FINGER_NODE_SPECS = (
    ParamSpec('clock_mode', 'lockstep', '', 'lockstep (answer every force sample, sim '
              'time) | wall (a timer at sample_rate on the latest values)'),
    ParamSpec('lockstep_timeout', 1.0, 's', 'wall time to wait for the position '
              'reference of a sample before stepping with the last one', (positive,)),
    ParamSpec('lockstep_inputs', ['force', 'position'], '',
              'what each step waits for: force and the tip position (always), '
              'position_reference and force_reference (one per force sample, from the '
              'grasp sequence; the finger acts on the previous sample\'s)'),
    ParamSpec('reference', 0.0, 'm', 'finger position reference until '
              f'{contract.FINGER_REFERENCE} publishes one'),
    ParamSpec('start_subscribers', 1, '', f'matched {contract.FINGER_ACTUATION} subscribers '
              'awaited (at most 10 s) before the first answer goes out (2 with a recorder)',
              (non_negative,)),
    ParamSpec('start_diagnostics_subscribers', 0, '', f'matched {contract.DIAGNOSTICS} '
              'readers awaited (within the same 10 s) before the first answer goes out '
              '(bringup\'s probe and a recorder: the final status reaches them)',
              (non_negative,)),
    ParamSpec('duration', 0.0, 's', 'simulated time after which the node stops (0: never)',
              (non_negative,)),
)

#: plant blocks the finger does not have: its object is the cantilever's, its tip is
#: simulated there (paired_finger)
_NOT_THE_FINGERS = ('object.', 'paired_finger.')


def finger_parameter_specs() -> list[ParamSpec]:
    """The finger's physics (the plant's blocks but the object and the pairing) and loop."""
    plant = [s for s in CantileverPlant.parameter_specs()
             if not s.name.startswith(_NOT_THE_FINGERS)]
    return plant + position_loop_parameter_specs()


class Finger:
    """The position-controlled finger's piezo, sensor and loop (module docstring).

    Parameters
    ----------
    params : mapping
        Flat ``finger:`` parameters (plant blocks, ``position_loop.*``); the node's own
        names (:data:`FINGER_NODE_SPECS`) are ignored.
    seed : int, optional
        Noise seed (overrides ``seed``).
    where : str
        Prefix of error messages (the params file).
    """

    def __init__(self, params: Mapping[str, Any] | None = None, seed: int | None = None,
                 where: str = ''):
        plant_params, loop_params = self._split(params, where)
        self.plant = CantileverPlant(plant_params, seed=seed, where=where)
        self._check_tip(self.plant.params, where)
        self.loop = PositionLoop(self.plant.sample_period, loop_params, where)
        self.where = where
        self._sample = self.plant.measure()
        self.steps = 0
        self._squeezed = 0                 # samples since the force loop began squeezing

    @classmethod
    def check(cls, params: Mapping[str, Any] | None = None, where: str = '') -> float:
        """Refuse ``params`` as the constructor would (one InputError line), without
        building the plant's kernels: bringup checks the finger's files before it starts
        the nodes, and the first numba call of a process costs 0.3 s. Returns the sample
        period, s."""
        plant_params, loop_params = cls._split(params, where)
        config = PlantConfig(plant_params, where)
        cls._check_tip(config.params, where)
        PositionLoop(config.sample_period, loop_params, where)
        return config.sample_period

    @staticmethod
    def _split(params: Mapping[str, Any] | None, where: str
               ) -> tuple[dict[str, Any], dict[str, Any]]:
        """(piezo plant parameters without an object, position loop parameters); the node's
        own names are dropped, an object or contact block is refused."""
        params = dict(params or {})
        node_names = {s.name for s in FINGER_NODE_SPECS} | {s.name for s in
                                                             CANTILEVER_NODE_SPECS}
        prefix = f'{where}: ' if where else ''
        for name in params:
            if name.startswith(_NOT_THE_FINGERS) or name.startswith('contact.'):
                raise InputError(f'{prefix}{name}: the finger has no such block: the object '
                                 f'is the cantilever\'s object.*, and the finger\'s tip is '
                                 f'simulated with it (the cantilever\'s paired_finger.*)')
        own = {k: v for k, v in params.items() if k not in node_names}
        loop_params = {k: v for k, v in own.items() if k.startswith(LOOP_PREFIX)}
        plant_params = {k: v for k, v in own.items() if not k.startswith(LOOP_PREFIX)}
        return {**plant_params, 'object.preset': 'none'}, loop_params

    @staticmethod
    def _check_tip(plant_params: Mapping[str, Any], where: str) -> None:
        """The tip is one simulated mode sensed at t_k: no second mode, no latency."""
        prefix = f'{where}: ' if where else ''
        for name, off in (('second_mode.enabled', False), ('acquisition.latency', 0.0)):
            if plant_params[name] != off:
                raise InputError(f'{prefix}{name}: the finger\'s tip is simulated by the '
                                 f'force cantilever (one mode, sensed at t_k); must be {off}')

    @classmethod
    def warm_up(cls, params: Mapping[str, Any] | None = None) -> None:
        """Step a scratch finger of ``params`` once: loads the numba kernels of its
        plant (see :meth:`CantileverPlant.warm_up`)."""
        cls(params).step(0.0, 0.0, 0.0, 0.0)        # (tip, reference, force, set-point)

    @classmethod
    def parameter_specs(cls) -> list[ParamSpec]:
        return finger_parameter_specs()

    @property
    def params(self) -> dict[str, Any]:
        """Parameters in effect (plant minus its object block, loop)."""
        out = {k: v for k, v in self.plant.params.items()
               if not k.startswith(_NOT_THE_FINGERS)}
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
        """The tip position q_k the last step sensed (m, toward the object, true)."""
        return self._sample.deflection_true

    @property
    def measured_position(self) -> float:
        """The finger's position sensor at t_k (m): what the position loop acts on."""
        return self._sample.deflection

    @property
    def sample(self):
        """The finger plant's :class:`~piezo_force_control.physics.PlantSample` at t_k."""
        return self._sample

    def step(self, tip: float, reference: float, force: float,
             force_reference: float = 0.0) -> float:
        """Sense the tip at t_k and hold the loop's voltage over [t_k, t_k + T).

        Parameters
        ----------
        tip : float
            The tip position q_k, m (simulated by the force cantilever).
        reference : float
            Position reference, m (in the gripper: p_(k-1), module docstring).
        force : float
            The force cantilever's measured force F_k, N (the load feedforward).
        force_reference : float
            The force set-point, N; ``> 0``: the force loop squeezes the object.

        Notes
        -----
        Squeezing (``force_reference > 0``), the load feedforward of the position loop
        (engaged bumplessly: :meth:`PositionLoop.engage_load_feedforward`) compensates the
        reaction ``force``: the force cantilever, regulated, acts as a
        force source and the finger, its load compensated and its integrator removing
        the rest (the feedforward's gain is off by up to ~18 % with the hysteresis), as
        the fixed jaw of the paper's experiment (without the feedforward the force
        overshoots 4-6 %). Without squeezing there is no load feedforward: the force
        cantilever then holds a voltage and is a spring, and feeding its force forward
        would close a positive loop through the object (measured: a runaway within ~15
        ms on the rigid object).

        Returns
        -------
        float
            The finger piezo's static deflection psi_f held over the period, m: the
            force cantilever's ``paired_finger`` input.
        """
        if not math.isfinite(force):
            force = 0.0
        if math.isfinite(tip):
            self._sample = self.plant.sense(tip)
        squeezing = force_reference > 0.0
        self._squeezed = self._squeezed + 1 if squeezing else 0
        if self._squeezed == 1:
            self.loop.engage_load_feedforward(force)
        voltage = self.loop.step(self._sample.deflection, reference,
                                 force if squeezing else 0.0,
                                 self.loop.integral_gain_squeezing(self._squeezed))
        self.steps += 1
        return self.plant.actuate(voltage)

    def reconfigure(self, changes: Mapping[str, Any], where: str = '') -> None:
        """Apply changed parameters keeping the state (plant); a loop change starts the
        new loop from the running one's integrator. InputError: nothing changed."""
        merged = self.params
        merged.update(changes)
        new = Finger(merged, seed=self.plant.seed, where=where or self.where)
        plant_changes = {k: v for k, v in changes.items() if not k.startswith(LOOP_PREFIX)}
        if plant_changes:
            self.plant.reconfigure(plant_changes, where)
        if any(k.startswith(LOOP_PREFIX) for k in changes):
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
                stop_when_finished: bool = False, matcher=None,
                supervisor: SensorSupervisor | None = None,
                sensor: Callable[[int, float], float | None] | None = None
                ) -> GripperResult:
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
    supervisor : SensorSupervisor, optional
        The sensor supervision, as the controller node runs it in lockstep (stamps t_k
        in ns); default: the node's defaults (``sensor_timeout`` 0.5 ms), for a
        controller with ``hold()``. A trip (the controller's safety envelope or the
        supervisor's) aborts the grasp under way
        (:meth:`GraspSequencer.controller_tripped`), as in the node.
    sensor : callable, optional
        ``sensor(k, F_k)``: the force the controller is given at sample k (N; a sensor
        fault between the cantilever and the controller: NaN, a stuck value), or None:
        no sample (a silent sensor: the node answers the tick on /clock with the safe
        voltage once ``sensor_timeout`` has passed, else the plant holds the last
        voltage; the sequencer is not stepped).
    """
    n = int(steps)
    if cantilever.sample_period != finger.sample_period:
        raise InputError(f'finger sample_rate {1 / finger.sample_period:g} Hz differs from '
                         f'the cantilever\'s {1 / cantilever.sample_period:g} Hz')
    if not cantilever.paired:
        raise InputError('cantilever: paired_finger.enabled: the gripper needs the '
                         'finger\'s tip simulated with the cantilever (PairedFinger.from_finger)')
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
    sup = supervisor
    if sup is None and ctrl_hold is not None:
        sup = SensorSupervisor(SENSOR_TIMEOUT, 'lockstep', ctrl=controller)
    T = cantilever.sample_period
    t0 = run.t0
    tripped = None                      # the trip last told to the sequencer
    advance = run.step
    finger_step = finger.step
    loop = finger.loop
    seq_step = sequencer.step if sequencer is not None else None
    compression = np.empty(n) if matcher is not None else None   # q_k + delta_k, m
    # the finger acts on the previous sample's references (at t_0: its initial reference)
    p_last, r_last = (float(pr[0]) if n else 0.0), 0.0
    v_last = 0.0
    phase_last = PHASE_CODES['idle']
    done = n
    for k in range(n):
        if on_step is not None:
            on_step(k)
        F = run.force(k)
        dc = run.deflection(k)
        q = run.finger_tip(k)
        y = F if sensor is None else sensor(k, F)
        if compression is not None:
            compression[k] = q + dc
        if sup is None:
            if seq_step is not None:
                cmd = seq_step(y)
                if matcher is not None:
                    matcher.observe(sequencer, k, y, compression.__getitem__, controller)
                r, p = cmd.force_reference, cmd.finger_reference
                v = ctrl_hold() if cmd.hold else ctrl_step(y, r)
                ph[k] = cmd.phase
            else:
                r, p = fr[k], pr[k]
                v = ctrl_step(y, r)
        else:
            t_ns = int(round((t0 + k * T) * 1e9))
            if y is None or not sup.accept(t_ns, y, t_ns):
                # no sample (or refused): the node's /clock answer, else the plant holds
                sup.observe_clock(t_ns)
                if sup.silent(t_ns):
                    sup.enter_timeout(False)
                    v = ctrl_hold()
                else:
                    v = v_last
                r, p = (r_last, p_last) if seq_step is not None else (fr[k], pr[k])
                ph[k] = phase_last
            else:
                hold = False
                if seq_step is not None:
                    cmd = seq_step(y)
                    if matcher is not None:
                        # (a lowered set-point applies from the next sample)
                        matcher.observe(sequencer, k, y, compression.__getitem__, controller)
                    r, p, hold = cmd.force_reference, cmd.finger_reference, cmd.hold
                    ph[k] = cmd.phase
                else:
                    r, p = fr[k], pr[k]
                d = sup.decide(t_ns, y)
                v = drive(controller, d, y, r, hold)
                sup.applied(v, y, SAFE if hold else d)
            trip = getattr(controller, 'trip', None)
            if trip is None:
                trip = sup.trip
            if trip is not tripped:
                tripped = trip
                if sequencer is not None:
                    sequencer.controller_tripped(trip['reason'] if trip is not None else '')
        v_last, phase_last = v, ph[k]
        u[k], r_out[k], p_out[k], q_out[k] = v, r, p, q
        psi_f = finger_step(q, p_last, F, r_last if seq_step is not None else 0.0)
        qm_out[k] = finger.measured_position
        uf_out[k] = loop.voltage
        advance(k, v, psi_f)
        p_last, r_last = p, r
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
