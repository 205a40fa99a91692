"""One gripper's configuration, the same for the graph and for the in-process run.

:class:`GripperSetup`
    The params files of each node (package defaults, then ``config/gripper.yaml``, then
    the user's), per-node overrides, the namespace and the recording. It gives the
    graph's ROS arguments (:func:`~piezo_force_control.bringup.graph.run_graph`) and the
    flat parameters of the in-process gripper, so that both run exactly the same
    configuration.
:func:`run_in_process`
    The in-process gripper for a setup: the reference a graph run reproduces bit for bit.
:func:`config_path`
    A ``config/`` file of the package (source tree or installed share).

No rclpy here.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from .. import contract
from ..errors import InputError
from ..control.supervisor import SUPERVISOR_NAMES
from ..params import load_params_sections
from ..physics import (NODE_SPECS as CANTILEVER_NODE_SPECS, CantileverPlant, PairedFinger,
                       PlantConfig)
from ..sim.gripper import FINGER_NODE_SPECS, Finger

__all__ = ['GripperSetup', 'run_in_process', 'config_path', 'NODE_ORDER',
           'LOCKSTEP_TIMEOUT', 'MANAGED_ORDER', 'node_parameter_specs']

#: s of sim time of a commanded run without a duration: until it is stopped
COMMANDED_DURATION = 3600.0
#: the nodes of one gripper, in the order their processes are listed
NODE_ORDER = ('recorder', 'controller', 'finger', 'cantilever')
#: the lifecycle nodes of a managed gripper, in the order they are configured and
#: activated: the cantilever last, so its first step finds the others acting
MANAGED_ORDER = ('controller', 'finger', 'cantilever')
#: s (wall), lockstep_timeout of cantilever and finger in the graph: longer than a node
#: takes to stop (the controller first, see graph._stop_in_order), so that stopping is
#: never mistaken for a missing answer; a crashed node is seen by the bringup long before
LOCKSTEP_TIMEOUT = 10.0
#: the controller node's own parameters that are not controller-design parameters
_CONTROLLER_NODE_NAMES = ('clock_mode', 'sensor_timeout', 'diagnostics_rate', 'enabled',
                          'reference', 'reference_file', 'start_subscribers',
                          'start_force_subscribers', 'start_grace', *sorted(SUPERVISOR_NAMES))


def config_path(name: str) -> str:
    """``config/<name>`` of the package: the source tree, else the installed share."""
    here = os.path.dirname(os.path.abspath(__file__))
    source = os.path.normpath(os.path.join(here, '..', '..', 'config', name))
    if os.path.exists(source):
        return source
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('piezo_force_control'), 'config', name)


#: parameters every ROS node has (not declared by the package's nodes)
_ROS_OWN_PARAMETERS = frozenset({'use_sim_time'})


def node_parameter_specs(node: str) -> list:
    """Every parameter ``node`` (cantilever, finger, controller) declares, its own and
    its core's: the list the node checks its parameters against when it starts, and
    :meth:`GripperSetup.check_params_files` before any node starts. The controller's
    imports rclpy (its node module): call it where that is harmless
    (:func:`~piezo_force_control.bringup.forked.call_in_child`)."""
    if node == 'cantilever':
        return list(CANTILEVER_NODE_SPECS) + list(CantileverPlant.parameter_specs())
    if node == 'finger':
        from ..sim.gripper import finger_parameter_specs
        return list(FINGER_NODE_SPECS) + list(finger_parameter_specs())
    if node == 'controller':
        from ..control.grasp import grasp_parameter_specs
        from ..control.parameters import controller_parameter_specs
        from ..nodes.controller import NODE_SPECS
        return list(NODE_SPECS) + list(controller_parameter_specs()) + list(
            grasp_parameter_specs())
    raise InputError(f'unknown node {node!r} (cantilever, finger, controller)')


def _sections_of(path: str, node: str) -> list[dict[str, Any]]:
    """The sections of params file ``path`` that apply to ``node`` (``/**``, its name)."""
    sections = load_params_sections(path)
    return [sections[key] for key in ('**', *[k for k in sections if k != '**'])
            if key in sections and (key == '**' or key == node or
                                    key.rsplit('/', 1)[-1] == node)]


def _merged(files: Sequence[str], node: str) -> dict[str, Any]:
    """The flat parameters of ``node`` from ``files`` in order (later ones win); files
    without a section for it are skipped, but one of them must have it."""
    out: dict[str, Any] = {}
    found = False
    for path in files:
        for section in _sections_of(path, node):
            out.update(section)
            found = True
    if files and not found:
        raise InputError(f'{files[0]}: no section for node "{node}"')
    return out


@dataclass
class GripperSetup:
    """The parameters of one gripper graph (see the module docstring).

    Parameters
    ----------
    files : dict
        ``{node: [params files]}`` for cantilever, finger and controller, in order.
    overrides : dict
        ``{node: {name: value}}``, applied after the files (``-p``).
    namespace : str
        '' or e.g. ``/gripper1``: every node and relative topic moves there, and /clock
        becomes ``<namespace>/clock`` (each gripper its own sim time).
    bag : str or None
        Recorder output directory (must not exist); None: no recorder.
    duration : float or None
        s of sim time; None: the grasp script's upper bound (it ends earlier when the
        sequence finishes).
    orchestrator : dict or None
        The example orchestrator's parameters (it is started once the graph runs, and
        the run ends with it); None: no orchestrator.
    managed : bool
        Cantilever, finger and controller are lifecycle nodes (``managed:=true``),
        started unconfigured and configured and activated in :data:`MANAGED_ORDER`.
    """

    files: dict[str, list[str]]
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    namespace: str = ''
    bag: str | None = None
    duration: float | None = None
    orchestrator: dict[str, Any] | None = None
    managed: bool = False
    #: ``{node: merged params file}`` once :meth:`write_params_files` wrote them
    merged_files: dict[str, str] = field(default_factory=dict, repr=False)

    @classmethod
    def default(cls, *, object_preset: str | None = None, gap: float | None = None,
                grasp: bool = True, extra_files: Mapping[str, Sequence[str]] | None = None,
                overrides: Mapping[str, Mapping[str, Any]] | None = None,
                namespace: str = '', bag: str | None = None,
                duration: float | None = None,
                orchestrator: Mapping[str, Any] | None = None,
                managed: bool = False) -> 'GripperSetup':
        """The package's params files, then ``gripper.yaml`` (the object's gap, the
        lockstep inputs: the same gripper with or without the grasp; ``grasp`` False
        switches its sequence off, ``grasp.enabled`` false), then ``extra_files`` and
        ``overrides``; ``object_preset``/``gap`` set the object. ``orchestrator`` (its
        parameters) makes the grasps commanded (``grasp.commanded``); ``managed`` makes
        the gripper's nodes lifecycle nodes, which the orchestrator, if any, configures
        and activates."""
        files = {node: [config_path(f'{node}.yaml'), config_path('gripper.yaml')]
                 for node in ('cantilever', 'finger', 'controller')}
        for node, paths in (extra_files or {}).items():
            if node not in files:
                raise InputError(f'unknown node {node!r} (cantilever, finger, controller)')
            files[node] += [os.fspath(p) for p in paths]
        over = {node: dict(values) for node, values in (overrides or {}).items()}
        if not grasp:
            over.setdefault('controller', {}).setdefault('grasp.enabled', False)
        if object_preset is not None:
            over.setdefault('cantilever', {})['object.preset'] = object_preset
        if gap is not None:
            over.setdefault('cantilever', {})['object.gap'] = float(gap)
        script = None
        if orchestrator is not None:
            over.setdefault('controller', {})['grasp.commanded'] = True
            script = ({'managed_nodes': list(MANAGED_ORDER)} if managed else {})
            script.update(orchestrator)
        setup = cls(files=files, overrides=over, namespace=namespace, bag=bag,
                    duration=duration, orchestrator=script, managed=bool(managed))
        setup.validate()
        return setup

    # --- flat parameters (the in-process gripper) --------------------------------------
    def params(self, node: str) -> dict[str, Any]:
        """Flat parameters of ``node`` after files and overrides (node-only names too)."""
        out = _merged(self.files.get(node, []), node) if node in self.files else {}
        out.update(self.overrides.get(node, {}))
        if node == 'cantilever':     # the finger's tip is simulated with the cantilever
            out.update(PairedFinger.from_finger(self.params('finger')))
            out.update(self.overrides.get('cantilever', {}))
        return out

    def cantilever_plant_params(self) -> dict[str, Any]:
        node_only = {s.name for s in CANTILEVER_NODE_SPECS}
        return {k: v for k, v in self.params('cantilever').items() if k not in node_only}

    def finger_params(self) -> dict[str, Any]:
        node_only = {s.name for s in FINGER_NODE_SPECS}
        return {k: v for k, v in self.params('finger').items() if k not in node_only}

    def controller_design_params(self) -> dict[str, Any]:
        return {k: v for k, v in self.params('controller').items()
                if k not in _CONTROLLER_NODE_NAMES and not k.startswith('grasp.')}

    def grasp_params(self) -> dict[str, Any]:
        return {k: v for k, v in self.params('controller').items() if k.startswith('grasp.')}

    @property
    def grasp(self) -> bool:
        params = self.grasp_params()
        return bool(params.get('grasp.enabled', False) or params.get('grasp.commanded', False))

    @property
    def matching(self) -> bool:
        """The controller matches itself to the object (it then also listens to the
        deflection and the finger's position)."""
        return self.grasp and bool(self.grasp_params().get('grasp.match.enabled', False))

    @property
    def commanded(self) -> bool:
        """Grasps on request (``grasp.commanded``): the run ends when stopped, not at done."""
        return bool(self.grasp_params().get('grasp.commanded', False))

    def sample_period(self) -> float:
        return 1.0 / float(self.params('cantilever').get('sample_rate', 10000.0))

    def sim_duration(self) -> float:
        """s of sim time the cantilever runs (``duration`` or the grasp bound)."""
        if self.duration is not None:
            return float(self.duration)
        if self.commanded:
            return COMMANDED_DURATION
        if not self.grasp:
            raise InputError('no duration and no grasp sequence: give a duration')
        from ..control.grasp import GraspSequencer
        return GraspSequencer(self.grasp_params(), self.sample_period()).upper_bound_duration()

    def validate(self) -> None:
        """Check the parameters as the nodes will (one InputError line), without building
        kernels (the parameter blocks only: this runs before any node starts)."""
        # the finger first: the cantilever's paired_finger.* derive from its dynamics.*,
        # and a bad one must be named in the finger's file, not as a derived value
        finger_period = Finger.check(self.finger_params(), where=self.files['finger'][-1])
        where = self.files['cantilever'][-1]
        period = PlantConfig(self.cantilever_plant_params(), where).sample_period
        if abs(finger_period - period) > 1e-15:
            raise InputError(f'{self.files["finger"][-1]}: sample_rate: '
                             f'{1 / finger_period:g} Hz must equal the cantilever\'s '
                             f'{1 / period:g} Hz')
        if self.grasp:
            from ..control.grasp import GraspSequencer
            GraspSequencer(self.grasp_params(), period,
                           where=self.files['controller'][-1])
        if self.duration is not None and not (self.duration > 0 and math.isfinite(
                self.duration)):
            raise InputError(f'duration: must be > 0, got {self.duration!r}')
        ns = self.namespace
        if ns and not re.fullmatch(r'/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*/?', ns):
            raise InputError(f'namespace: {ns!r} is not a valid ROS namespace')

    def check_params_files(self, specs_of: Callable[[str], list] = node_parameter_specs
                           ) -> None:
        """The one up-front check of every node's params files, before any process
        starts (:func:`~piezo_force_control.bringup.graph.run_graph`): each name a
        parameter the node declares (:func:`node_parameter_specs`), each value valid
        for it (the node's own checks, :meth:`~piezo_force_control.params.ParamSpec.
        coerce`), named in the file that set it; no ``clock_mode: wall`` (the graph runs
        in lockstep sim time); the controller's ``loop_rate`` equal to the cantilever's
        ``sample_rate`` (it answers every force sample). Raises InputError (one line)."""
        origin: dict[str, dict[str, str]] = {}
        for node, files in self.files.items():
            specs = {spec.name: spec for spec in specs_of(node)}
            seen = origin.setdefault(node, {})
            for path in files:
                for section in _sections_of(path, node):
                    for name in section:
                        if name not in specs and name not in _ROS_OWN_PARAMETERS:
                            raise InputError(f'{path}: {name}: unknown parameter')
                        seen[name] = path
            values = _merged(files, node)
            for name, value in values.items():
                if name in specs:
                    specs[name].coerce(value, where=seen[name])
            for name, value in self.overrides.get(node, {}).items():
                if name not in specs:
                    raise InputError(f'{node} override: {name}: unknown parameter')
                specs[name].coerce(value, where=f'{node} override')
            if values.get('clock_mode') == 'wall':
                raise InputError(f'{seen["clock_mode"]}: clock_mode: wall: bringup runs the '
                                 f'graph in lockstep sim time (remove it; for wall time start '
                                 f'the nodes with ros2 run)')
        rate = float(self.params('cantilever').get('sample_rate', 10000.0))
        loop = float(self.params('controller').get('loop_rate', rate))
        if loop != rate:
            where = {node: origin.get(node, {}).get(name, f'the {node} default')
                     for node, name in (('controller', 'loop_rate'),
                                        ('cantilever', 'sample_rate'))}
            raise InputError(f'{where["controller"]}: loop_rate: {loop:g} Hz must equal '
                             f'sample_rate {rate:g} Hz of {where["cantilever"]} (the '
                             f'controller answers every force sample)')

    # --- the graph's ROS arguments -------------------------------------------------------
    @property
    def ns(self) -> str:
        ns = self.namespace.strip('/')
        return f'/{ns}' if ns else ''

    def warm_up_kernels(self) -> None:
        """Load the cantilever's and the finger's compiled kernels in this process (the
        first numba use of a process: ~0.6 s of CPU): before bringup forks its nodes,
        once, instead of in each node at once on two cores."""
        CantileverPlant.warm_up(self.cantilever_plant_params())
        Finger.warm_up(self.finger_params())

    def clock_topic(self) -> str:
        clock = contract.CLOCK.name
        return f'{self.ns}{clock}' if self.ns else clock

    def remappings(self) -> dict[str, str] | None:
        """``/clock`` to the namespace's clock (each gripper its own sim time), or None."""
        return {contract.CLOCK.name: self.clock_topic()} if self.ns else None

    def node_overrides(self, node: str) -> dict[str, Any]:
        """The ``-p`` values bringup gives ``node`` in the graph."""
        rec = self.bag is not None
        over: dict[str, Any] = {}
        if node == 'cantilever':
            # the first sample waits for its listeners: force (controller, finger,
            # recorder), deflection (recorder, the controller's object matching), the
            # finger's tip (finger, recorder, matching), /clock (recorder, controller):
            # the nodes may start in any order
            over = PairedFinger.from_finger(self.params('finger'))
            over.update({'clock_mode': 'lockstep', 'lockstep_inputs': ['voltage', 'finger'],
                         'start_timeout': 120.0, 'duration': self.sim_duration(),
                         'lockstep_timeout': LOCKSTEP_TIMEOUT,
                         'start_subscribers': 2 + rec,
                         'start_deflection_subscribers': rec + self.matching,
                         'start_finger_subscribers': 1 + rec + self.matching,
                         # the recorder, and the controller's /clock watch (subscribed
                         # from its start until samples flow)
                         'start_clock_subscribers': int(rec) + 1,
                         'start_diagnostics_subscribers': 1 + rec})
        elif node == 'finger':
            over = {'clock_mode': 'lockstep', 'start_subscribers': 1 + rec,
                    'start_diagnostics_subscribers': 1 + rec,   # the probe, the recorder
                    'lockstep_timeout': LOCKSTEP_TIMEOUT}
            over['lockstep_inputs'] = (['force', 'position', 'position_reference',
                                        'force_reference'] if self.grasp
                                       else ['force', 'position'])
        elif node == 'controller':
            # (no start grace: the cantilever's first sample awaits every listener)
            over = {'clock_mode': 'lockstep', 'start_subscribers': 1 + rec,
                    'start_force_subscribers': 2 + rec, 'start_grace': 0.0}
        elif node == 'orchestrator':
            over = dict(self.orchestrator or {})
        if self.managed and node in MANAGED_ORDER:
            over['managed'] = True          # a node's own, not the in-process gripper's
        elif node == 'recorder':
            over = {'output': os.path.abspath(self.bag),
                    'topics': [t.name for t in contract.RECORDED_TOPICS],
                    'use_sim_time': True}
        over.update(self.overrides.get(node, {}) if node != 'recorder' else
                    self.overrides.get('recorder', {}))
        return over

    def write_params_files(self, folder: str) -> dict[str, str]:
        """One params file per node in ``folder`` (``<node>.yaml``): its files merged in
        order, under ``/**``. (A section ``cantilever:`` of a package file matches only a
        node without namespace; the merged file applies in any namespace and holds
        exactly what :meth:`params` gives the in-process gripper.)"""
        from ..params import dump_params_file
        os.makedirs(folder, exist_ok=True)
        paths = {}
        for node, files in self.files.items():
            path = os.path.join(folder, f'{node}.yaml')
            dump_params_file(path, {'/**': _merged(files, node)},
                             header=f'{node}: merged from ' + ', '.join(files))
            paths[node] = path
        self.merged_files = paths
        return paths

    def _params_file(self, node: str) -> str | None:
        return self.merged_files.get(node)

    def ros_args(self, node: str) -> list[str]:
        """``--ros-args`` of ``node``: params file, ``-p`` overrides, namespace, remaps."""
        from .launch import ros_arguments
        return ros_arguments(namespace=self.ns or None, params_file=self._params_file(node),
                             parameters=self.node_overrides(node),
                             remappings=self.remappings())

    def expected_connections(self) -> dict[str, tuple[int, int]]:
        """``topic: (publishers, subscribers)`` the running graph must show (at least)."""
        rec = 1 if self.bag is not None else 0
        grasp = self.grasp
        mat = 1 if self.matching else 0       # the controller's matcher listens too
        want = {contract.FORCE.name: (1, 2 + rec),
                contract.DEFLECTION.name: (1, rec + mat),
                contract.VOLTAGE.name: (1, 1 + rec),
                contract.FINGER_POSITION.name: (1, 1 + rec + mat),
                contract.FINGER_ACTUATION.name: (1, 1 + rec),
                # (the controller listens to /clock only while no force sample comes: it
                # unsubscribes 1 000 samples into the run, before a probe on a loaded
                # machine may have seen it; the cantilever's start waits for the rest)
                self.clock_topic(): (1, rec),
                # every node but the recorder publishes its status there; the probe (and
                # the recorder) must be discovered before the run, not at the stop
                contract.DIAGNOSTICS.name: (len(self.nodes()) - rec, 1 + rec)}
        if grasp:
            want[contract.FINGER_REFERENCE.name] = (1, 1 + rec)
            want[contract.FORCE_REFERENCE.name] = (1, 1 + rec)
        return want

    def start_kwargs(self, node: str) -> dict[str, Any]:
        """The keywords of :meth:`~piezo_force_control.bringup.launch.Launcher.start` for
        ``node``: namespace, merged params file, ``-p`` overrides, remaps."""
        return {'namespace': self.ns or None, 'params_file': self._params_file(node),
                'parameters': self.node_overrides(node), 'remappings': self.remappings()}

    def nodes(self) -> list[str]:
        return [n for n in NODE_ORDER if n != 'recorder' or self.bag is not None]

    def launched_nodes(self) -> list[str]:
        """Every node the graph starts: :meth:`nodes`, then the orchestrator if any."""
        return self.nodes() + (['orchestrator'] if self.orchestrator is not None else [])


def run_in_process(setup: GripperSetup, controller=None, steps: int | None = None,
                   stop_when_finished: bool = False, commands: Sequence | None = None,
                   script: Callable[[int, Any], None] | None = None):
    """The in-process gripper (:func:`~piezo_force_control.sim.gripper.run_gripper`) for
    ``setup``: the reference a graph run reproduces (with the same object matcher as the
    controller node, and, for a commanded graph run, its logged ``commands`` (sample,
    name, value) applied at their samples). ``script(k, sequencer)``, called before each
    sample instead, commands the grasps as an orchestrator would (in-process). Returns
    (result, sequencer or None)."""
    from ..sim.gripper import run_gripper
    from ..control.grasp import GraspSequencer
    plant = CantileverPlant(setup.cantilever_plant_params())
    finger = Finger(setup.finger_params())
    if controller is None:
        from ..control.designer import design_in_process
        controller = design_in_process(setup.controller_design_params()).controller()
    controller.arm_trip()                # the safety envelope, as the controller node's
    sequencer = (GraspSequencer(setup.grasp_params(), plant.sample_period)
                 if setup.grasp else None)
    n = steps if steps is not None else int(round(setup.sim_duration() /
                                                  plant.sample_period))
    fr = float(setup.params('controller').get('reference', 0.0))
    pr = float(setup.params('finger').get('reference', 0.0))
    matcher = None
    if sequencer is not None:
        from ..control.object_matching import matcher_from_params
        matcher = matcher_from_params(sequencer.params, setup.controller_design_params())
    on_step = sequencer.replay(commands) if commands and sequencer is not None else None
    if script is not None and sequencer is not None:
        on_step = lambda k: script(k, sequencer)      # noqa: E731
    # the controller node's supervision, from the same parameters (sensor_timeout and
    # supervisor.*), so that a graph run with its own values is still this run's twin
    from ..control.supervisor import PREFIX, SENSOR_TIMEOUT, SensorSupervisor
    node = setup.params('controller')
    supervisor = SensorSupervisor(
        float(node.get('sensor_timeout', SENSOR_TIMEOUT)), 'lockstep',
        params={k: v for k, v in node.items() if k.startswith(PREFIX)}, ctrl=controller,
        where='controller')
    result = run_gripper(plant, finger, controller, n, sequencer=sequencer,
                         force_reference=fr, finger_reference=pr,
                         stop_when_finished=stop_when_finished, matcher=matcher,
                         on_step=on_step, supervisor=supervisor)
    return result, sequencer


def grasp_on_object(stiffness: float, damping: float, mass: float, *, bank=None,
                    alpha_scale: float = 1.0, setpoint: float = 8e-3,
                    overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One in-process 8 mN grasp (no analysis phase) on an object ``(ke N/m, ce N s/m,
    me kg)``: with ``bank`` (an :class:`~piezo_force_control.control.object_matching.
    ObjectMatchedBank`) the controller is matched to the object at the squeeze, else the
    fixed design runs throughout; ``alpha_scale`` scales the plant's piezo gain (the
    robustness over alpha_o +- alpha_e). Returns the step figures, the phase and the
    matcher's decision (None without a bank)."""
    from ..control.designer import design_in_process
    from ..control.grasp import GraspSequencer
    from ..control.object_matching import ObjectMatcher
    from ..sim.gripper import run_gripper
    controller_over = {'grasp.analysis.frequencies': [0.0], 'grasp.force_setpoint': setpoint,
                       **dict(overrides or {})}
    setup = GripperSetup.default(object_preset='custom', overrides={
        'cantilever': {'object.stiffness': float(stiffness), 'object.damping': float(damping),
                       'object.mass': float(mass)}, 'controller': controller_over})
    params = setup.cantilever_plant_params()
    params['dynamics.dp'] *= alpha_scale
    plant = CantileverPlant(params)
    sequencer = GraspSequencer(setup.grasp_params(), plant.sample_period)
    fixed = bank.fixed if bank is not None else design_in_process(
        setup.controller_design_params())
    matcher = ObjectMatcher(bank) if bank is not None else None
    result = run_gripper(plant, Finger(setup.finger_params()), fixed.controller(),
                         int(round(setup.sim_duration() / plant.sample_period)),
                         sequencer=sequencer, matcher=matcher)
    decisions = result.sequencer.get('object_match') or [None]
    return {'figures': result.figures(), 'phase': result.sequencer['phase'],
            'reason': result.sequencer.get('reason', ''), 'decision': decisions[0]}
