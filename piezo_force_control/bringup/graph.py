"""Bring the gripper graph up and down: cantilever, finger, controller, recorder.

``ros2 launch`` is not installable here, so this module is the launch file, in Python,
on :class:`~piezo_force_control.bringup.launch.Launcher`:

:class:`GripperSetup`
    One gripper's parameters: the params files of each node (package defaults, then
    ``config/gripper.yaml``, then the user's), per-node overrides, the namespace and the
    recording. The same object gives the graph's ROS arguments and, for
    :func:`run_in_process`, the flat parameters of the in-process gripper, so that both
    run exactly the same configuration.
:func:`run_graph`
    Starts the nodes as separate processes (or, ``composed=True``, the same node classes
    in one process) in one ``ROS_DOMAIN_ID``, with logs in a folder, and runs them:

    1. recorder, finger and cantilever start first: the cantilever (it owns /clock)
       waits in lockstep for a voltage; the bringup waits (bounded) until the finger's
       and the recorder's subscriptions to the cantilever are in the graph, and a
       moment more for the cantilever's writers to match them;
    2. the controller starts; it advertises ``cantilever/voltage``, on which the
       cantilever's lockstep waits, only once the cantilever's force publisher is
       matched and ``start_force_subscribers`` force subscribers (controller, finger,
       recorder) are in the graph, and the controller and finger send their first
       answers only once their publishers are matched (``start_subscribers``): nothing
       is published before its readers are there (the cantilever's own first sample
       relies on the order and on the settle time: it has no such wait of its own);
    3. the bringup checks every connection (publisher and subscriber counts per topic)
       and watches the run: the grasp sequence (``grasp/phase``) or the cantilever's
       ``duration``;
    4. it stops the nodes in order, the controller first (the lockstep stalls, no step
       without a voltage, and the recorder catches up), then cantilever and finger, the
       recorder last (it drains and finalizes the bag): SIGINT, then SIGTERM/SIGKILL to
       the PIDs it started, and removes the shared-memory files they leaked.

    A node that exits during the run stops the others the same way; the error is one
    line (:class:`GraphError`), the bag is finalized.

No rclpy at import time: the graph probe (:mod:`piezo_force_control.bringup.composed`)
is imported when a graph runs.
"""
from __future__ import annotations

import json
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from ..errors import InputError
from ..params import load_params_sections
from ..physics import NODE_SPECS as CANTILEVER_NODE_SPECS
from ..sim.gripper import FINGER_NODE_SPECS, contact_from_cantilever
from .launch import DomainLease, LaunchError, Launcher, pid_alive

__all__ = ['GripperSetup', 'GraphError', 'GraphResult', 'run_graph', 'run_in_process',
           'config_path', 'RECORDED_TOPICS', 'NODE_ORDER']

#: what the recorder records by default: the contract topics, /clock, the grasp phase
RECORDED_TOPICS = ['cantilever/voltage', 'cantilever/force', 'cantilever/deflection',
                   'force/reference', 'finger/position_reference', 'finger/position',
                   'grasp/phase', '/clock', '/diagnostics']
NODE_ORDER = ('recorder', 'controller', 'finger', 'cantilever')
#: s, after the controller stopped (the lockstep stalls), for the recorder to take what
#: the cantilever and finger already sent
RECORDER_CATCH_UP = 0.3
#: s (wall), lockstep_timeout of cantilever and finger in the graph: longer than a node
#: takes to stop (the controller first, see _stop_in_order), so that stopping is never
#: mistaken for a missing answer; a crashed node is seen by the bringup long before
LOCKSTEP_TIMEOUT = 10.0
#: s, after the graph shows the cantilever's readers (finger, recorder), before the
#: controller is started: the cantilever's own writers match them in that time (the
#: controller then needs seconds to come up: its voltage starts the lockstep)
DISCOVERY_SETTLE = 0.5
#: the controller node's own parameters that are not controller-design parameters
_CONTROLLER_NODE_NAMES = ('clock_mode', 'sensor_timeout', 'diagnostics_rate', 'enabled',
                          'reference', 'reference_file', 'start_subscribers',
                          'start_force_subscribers')


class GraphError(RuntimeError):
    """The graph failed (a node exited, a connection never came): one line."""


def config_path(name: str) -> str:
    """``config/<name>`` of the package: the source tree, else the installed share."""
    here = os.path.dirname(os.path.abspath(__file__))
    source = os.path.normpath(os.path.join(here, '..', '..', 'config', name))
    if os.path.exists(source):
        return source
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('piezo_force_control'), 'config', name)


def _merged(files: Sequence[str], node: str) -> dict[str, Any]:
    """The flat parameters of ``node`` from ``files`` in order (later ones win); files
    without a section for it are skipped, but one of them must have it."""
    out: dict[str, Any] = {}
    found = False
    for path in files:
        sections = load_params_sections(path)
        for key in ('**', *[k for k in sections if k != '**']):
            if key in sections and (key == '**' or key == node or
                                    key.rsplit('/', 1)[-1] == node):
                out.update(sections[key])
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
    """

    files: dict[str, list[str]]
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    namespace: str = ''
    bag: str | None = None
    duration: float | None = None
    #: ``{node: merged params file}`` once :meth:`write_params_files` wrote them
    merged_files: dict[str, str] = field(default_factory=dict, repr=False)

    @classmethod
    def default(cls, *, object_preset: str | None = None, gap: float | None = None,
                grasp: bool = True, extra_files: Mapping[str, Sequence[str]] | None = None,
                overrides: Mapping[str, Mapping[str, Any]] | None = None,
                namespace: str = '', bag: str | None = None,
                duration: float | None = None) -> 'GripperSetup':
        """The package's params files (+ ``gripper.yaml`` with ``grasp``), then
        ``extra_files`` and ``overrides``; ``object_preset``/``gap`` set the object."""
        files = {'cantilever': [config_path('cantilever.yaml')],
                 'finger': [config_path('finger.yaml')],
                 'controller': [config_path('controller.yaml')]}
        if grasp:
            for node in files:
                files[node].append(config_path('gripper.yaml'))
        for node, paths in (extra_files or {}).items():
            if node not in files:
                raise InputError(f'unknown node {node!r} (cantilever, finger, controller)')
            files[node] += [os.fspath(p) for p in paths]
        over = {node: dict(values) for node, values in (overrides or {}).items()}
        if object_preset is not None:
            over.setdefault('cantilever', {})['object.preset'] = object_preset
        if gap is not None:
            over.setdefault('cantilever', {})['object.gap'] = float(gap)
        setup = cls(files=files, overrides=over, namespace=namespace, bag=bag,
                    duration=duration)
        setup.validate()
        return setup

    # --- flat parameters (the in-process gripper) --------------------------------------
    def params(self, node: str) -> dict[str, Any]:
        """Flat parameters of ``node`` after files and overrides (node-only names too)."""
        out = _merged(self.files.get(node, []), node) if node in self.files else {}
        out.update(self.overrides.get(node, {}))
        if node == 'finger':
            out.update(contact_from_cantilever(self.params('cantilever')))
            out.update(self.overrides.get('finger', {}))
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
        return bool(self.grasp_params().get('grasp.enabled', False))

    def sample_period(self) -> float:
        return 1.0 / float(self.params('cantilever').get('sample_rate', 10000.0))

    def sim_duration(self) -> float:
        """s of sim time the cantilever runs (``duration`` or the grasp bound)."""
        if self.duration is not None:
            return float(self.duration)
        if not self.grasp:
            raise InputError('no duration and no grasp sequence: give a duration')
        from ..control.grasp import GraspSequencer
        return GraspSequencer(self.grasp_params(), self.sample_period()).upper_bound_duration()

    def validate(self) -> None:
        """Check the parameters as the nodes will (one InputError line)."""
        from ..physics import CantileverPlant
        from ..sim.gripper import Finger
        where = self.files['cantilever'][-1]
        plant = CantileverPlant(self.cantilever_plant_params(), where=where)
        finger = Finger(self.finger_params(), where=self.files['finger'][-1])
        if abs(finger.sample_period - plant.sample_period) > 1e-15:
            raise InputError(f'{self.files["finger"][-1]}: sample_rate: '
                             f'{1 / finger.sample_period:g} Hz must equal the cantilever\'s '
                             f'{1 / plant.sample_period:g} Hz')
        if self.grasp:
            from ..control.grasp import GraspSequencer
            GraspSequencer(self.grasp_params(), plant.sample_period,
                           where=self.files['controller'][-1])
        if self.duration is not None and not (self.duration > 0 and math.isfinite(
                self.duration)):
            raise InputError(f'duration: must be > 0, got {self.duration!r}')
        ns = self.namespace
        if ns and not re.fullmatch(r'/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*/?', ns):
            raise InputError(f'namespace: {ns!r} is not a valid ROS namespace')

    # --- the graph's ROS arguments -------------------------------------------------------
    @property
    def ns(self) -> str:
        ns = self.namespace.strip('/')
        return f'/{ns}' if ns else ''

    def clock_topic(self) -> str:
        return f'{self.ns}/clock' if self.ns else '/clock'

    def node_overrides(self, node: str) -> dict[str, Any]:
        """The ``-p`` values bringup gives ``node`` in the graph."""
        rec = self.bag is not None
        over: dict[str, Any] = {}
        if node == 'cantilever':
            over = {'clock_mode': 'lockstep', 'lockstep_inputs': ['voltage', 'finger'],
                    'start_timeout': 120.0, 'duration': self.sim_duration(),
                    'lockstep_timeout': LOCKSTEP_TIMEOUT}
        elif node == 'finger':
            over = dict(contact_from_cantilever(self.params('cantilever')))
            over.update({'clock_mode': 'lockstep', 'start_subscribers': 1 + rec,
                         'lockstep_timeout': LOCKSTEP_TIMEOUT})
            over['lockstep_inputs'] = (['force', 'deflection', 'position_reference',
                                        'force_reference'] if self.grasp
                                       else ['force', 'deflection'])
        elif node == 'controller':
            over = {'clock_mode': 'lockstep', 'start_subscribers': 1 + rec,
                    'start_force_subscribers': 2 + rec}
        elif node == 'recorder':
            over = {'output': os.path.abspath(self.bag), 'topics': list(RECORDED_TOPICS),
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
        remaps = {'/clock': self.clock_topic()} if self.ns else None
        return ros_arguments(namespace=self.ns or None, params_file=self._params_file(node),
                             parameters=self.node_overrides(node), remappings=remaps)

    def expected_connections(self) -> dict[str, tuple[int, int]]:
        """``topic: (publishers, subscribers)`` the running graph must show (at least)."""
        rec = 1 if self.bag is not None else 0
        grasp = self.grasp
        want = {'cantilever/force': (1, 2 + rec), 'cantilever/deflection': (1, 1 + rec),
                'cantilever/voltage': (1, 1 + rec), 'finger/position': (1, 1 + rec),
                self.clock_topic(): (1, 1 + rec)}
        if grasp:
            want['finger/position_reference'] = (1, 1 + rec)
            want['force/reference'] = (1, 1 + rec)
        return want

    def nodes(self) -> list[str]:
        return [n for n in NODE_ORDER if n != 'recorder' or self.bag is not None]


@dataclass
class GraphResult:
    """How a graph run went."""

    ok: bool
    error: str
    mode: str                       #: 'processes' or 'composed'
    domain_id: int
    namespace: str
    sim_duration_s: float
    steps: int | None               #: cantilever steps (from its log)
    wall_s: float                   #: the run: the finger's first force sample to its last step
    startup_s: float                #: from the first process to the run's start
    phase: str
    reason: str
    bag: str | None
    log_dir: str
    returncodes: dict[str, int | None]
    connections: dict[str, tuple[int, int]]
    counters: dict[str, Any] = field(default_factory=dict)
    #: Fast DDS shared-memory files the started processes owned, and those removed after
    shm_files: list[str] = field(default_factory=list)
    shm_removed: list[str] = field(default_factory=list)
    pids: dict[str, int] = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.steps and self.wall_s > 0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__} | {
            'steps_per_s': self.steps_per_s}


_CANTILEVER_DONE = re.compile(r'stopped after (\d+) steps, sim time ([0-9.]+) s; voltages: '
                              r'(\d+) received, (\d+) refused \(NaN/inf\), (\d+) late, '
                              r'(\d+) missing')
_FINGER_DONE = re.compile(r'finger.*stopped after (\d+) steps, sim time [0-9.]+ s, '
                          r'([0-9.]+) s wall.*stamp mismatches (\d+), '
                          r'references missing (\d+)')


def _counters(text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    m = _CANTILEVER_DONE.search(text)
    if m:
        out.update(cantilever_steps=int(m.group(1)), voltages_late=int(m.group(5)),
                   voltages_missing=int(m.group(6)))
    m2 = re.search(r'(\d+) late, (\d+) missing', text)
    if m2 and 'voltages_late' not in out:
        out.update(voltages_late=int(m2.group(1)), voltages_missing=int(m2.group(2)))
    m = _FINGER_DONE.search(text)
    if m:
        out.update(finger_steps=int(m.group(1)), finger_run_wall_s=float(m.group(2)),
                   finger_stamp_mismatch=int(m.group(3)),
                   finger_references_missing=int(m.group(4)))
    fm = re.findall(r'no finger for t = ', text)
    out['finger_missing_warnings'] = len(fm)
    return out


def _one_line(result) -> str:
    line = result.describe()
    return line.replace('\n', ' ')


def run_graph(setup: GripperSetup, *, composed: bool = False, domain_id: int | None = None,
              log_dir: str | None = None, timeout: float | None = None,
              progress: Callable[[str], None] | None = None,
              fault: Callable[[Launcher, dict], None] | None = None,
              on_stop: Callable[[Launcher, dict], None] | None = None,
              env: Mapping[str, str] | None = None) -> GraphResult:
    """Run the gripper graph once (see the module docstring); never leaves a process.

    Parameters
    ----------
    composed : bool
        All nodes in one process (:mod:`~piezo_force_control.bringup.composed`).
    domain_id : int, optional
        ``ROS_DOMAIN_ID``; default: a free one (:class:`DomainLease`).
    log_dir : str, optional
        Node logs and ROS_LOG_DIR (default: a temporary folder).
    timeout : float, optional
        Wall s for the run itself (default: sim duration / 200 steps/s + 60 s).
    fault : callable, optional
        ``fault(launcher, processes)`` called once the run is going (tests inject
        crashes with it, benchmarks start their counters).
    on_stop : callable, optional
        ``on_stop(launcher, processes)`` called when the run ends, before any node is
        stopped (benchmarks read their counters).

    Returns
    -------
    GraphResult
        ``ok`` False with ``error`` (one line) if a node failed or a connection never
        came; the processes are stopped either way.
    """
    from ..fastdds import write_fastdds_profile
    say = progress or (lambda message: None)
    lease = None
    if domain_id is None:
        lease = DomainLease()
        domain_id = lease.id
    log_dir = os.path.abspath(log_dir or tempfile.mkdtemp(prefix='pfc-bringup-'))
    os.makedirs(log_dir, exist_ok=True)
    duration = setup.sim_duration()
    period = setup.sample_period()
    timeout = timeout if timeout is not None else duration / period / 200.0 + 60.0
    profile = write_fastdds_profile(os.path.join(log_dir, 'fastdds_profile.xml'))
    setup.write_params_files(os.path.join(log_dir, 'params'))
    child_env = {'FASTRTPS_DEFAULT_PROFILES_FILE': profile}
    child_env.update(env or {})
    base = dict(os.environ)
    base.pop('ROS_DOMAIN_ID', None)
    launcher = Launcher(domain_id=domain_id, log_dir=log_dir, env=base)
    processes: dict[str, Any] = {}
    probe = None
    error = ''
    phase = reason = ''
    connections: dict[str, tuple[int, int]] = {}
    t_first = time.monotonic()
    t_run = t_end = None
    try:
        from .composed import GraphProbe
        probe = GraphProbe(domain_id, setup.ns)
        if composed:
            spec = {'nodes': [{'kind': n, 'args': setup.ros_args(n)} for n in setup.nodes()],
                    'phase_topic': probe.topic('grasp/phase') if setup.grasp else None}
            spec_path = os.path.join(log_dir, 'composed.json')
            with open(spec_path, 'w', encoding='utf-8') as stream:
                json.dump(spec, stream, indent=1)
            say(f'starting {", ".join(setup.nodes())} in one process (composed)')
            composed_env = dict(child_env)
            # the controller's fast path on the process's one executor: no thread
            # hand-over per sample (measured 7.5k vs 5.9k steps/s); a re-design then
            # pauses the whole lockstep graph for its 0.3-1 s (sim time does not move)
            if 'PIEZO_FORCE_CONTROLLER_SCHEME' not in os.environ:
                composed_env['PIEZO_FORCE_CONTROLLER_SCHEME'] = 'one-executor'
            processes['composed'] = launcher.start_command(
                [sys.executable, '-m', 'piezo_force_control.bringup.composed', spec_path],
                name='composed', env=composed_env)
        else:
            rec = 1 if setup.bag is not None else 0
            first = [n for n in setup.nodes() if n != 'controller']
            say(f'starting {", ".join(first)} (domain {domain_id}'
                f'{", namespace " + setup.ns if setup.ns else ""})')
            for node in first:
                processes[node] = launcher.start(node, env=child_env,
                                                 **_start_kwargs(setup, node))
            # the cantilever waits for the controller's voltage: let it first discover
            # the finger and the recorder (their readers are matched by its writers)
            early = {'cantilever/force': (1, 1 + rec), 'cantilever/deflection': (1, 1 + rec),
                     setup.clock_topic(): (1, rec), 'finger/position': (1, 1 + rec)}
            ok, seen = probe.wait_for(early, 60.0, alive=lambda: not launcher.exited())
            _raise_if_exited(launcher)
            if not ok:
                raise GraphError(f'nodes not in the graph within 60 s: {seen}')
            time.sleep(DISCOVERY_SETTLE)
            say('starting controller (the cantilever\'s lockstep starts with its voltage)')
            processes['controller'] = launcher.start('controller', env=child_env,
                                                     **_start_kwargs(setup, 'controller'))
        wanted = setup.expected_connections()
        main = processes['composed'] if composed else processes['cantilever']
        ok, connections = probe.wait_for(wanted, 90.0, alive=lambda: not launcher.exited())
        finished_early = main.poll() == 0      # a short composed run may end meanwhile
        if not finished_early:
            _raise_if_exited(launcher)
        if not ok and not finished_early:
            missing = {t: (c, wanted[t]) for t, c in connections.items()
                       if c[0] < wanted[t][0] or c[1] < wanted[t][1]}
            raise GraphError(f'connections not matched within 90 s (seen, wanted): {missing}')
        t_run = time.monotonic()
        say(f'all connections matched after {t_run - t_first:.1f} s; running '
            f'{duration:.3f} s of sim time')
        if fault is not None:
            fault(launcher, processes)
        deadline = t_run + timeout
        last_phase = ''
        while True:
            probe.spin(0.02)
            if probe.phase.phase != last_phase:
                last_phase = probe.phase.phase
                say(f'grasp: {last_phase}' + (f' ({probe.phase.reason})'
                                             if probe.phase.reason else ''))
            code = main.poll()
            crashed = [r for r in launcher.exited() if r.name != main.name or
                       (r.returncode not in (0, None))]
            if crashed:
                raise GraphError('; '.join(_one_line(r) for r in crashed))
            if code is not None:
                launcher.wait_for_exit(main, 0)
                break
            if probe.phase.finished:
                break
            if time.monotonic() > deadline:
                raise GraphError(f'run not finished after {timeout:.0f} s wall time')
        t_end = time.monotonic()
        phase, reason = probe.phase.phase, probe.phase.reason
    except (GraphError, LaunchError, InputError) as exc:
        error = str(exc).splitlines()[0]
    except KeyboardInterrupt:
        error = 'interrupted'
    finally:
        if t_end is None:
            t_end = time.monotonic()
        if on_stop is not None and t_run is not None:
            try:
                on_stop(launcher, processes)
            except Exception:  # noqa: BLE001 - a monitor must not keep nodes running
                pass
        _stop_in_order(launcher, processes)
        if probe is not None:
            try:
                probe.spin(0.05)                   # a phase message still queued
                phase = phase or probe.phase.phase
                reason = reason or probe.phase.reason
            except Exception:  # noqa: BLE001
                pass
            probe.close()
        report = launcher.stop()
        if lease is not None:
            lease.release()
    texts = ''.join(p.output() for p in launcher.processes)
    counters = _counters(texts)
    if not phase:          # a short composed run can end before the probe hears it
        m = re.search(r'grasp finished: (\w+)(?:: (.*))?', texts)
        if m:
            phase, reason = m.group(1), (m.group(2) or '').strip()
    if not error:
        failed = [r for r in report.results if not r.ok]
        if failed:
            error = '; '.join(_one_line(r) for r in failed)
        elif counters.get('voltages_late') or counters.get('voltages_missing') or \
                counters.get('finger_stamp_mismatch') or counters.get('finger_missing_warnings'):
            error = (f'lockstep exchange broken: {counters} (see the logs in {log_dir})')
    left = [p.pid for p in launcher.processes if pid_alive(p.pid)]
    if left and not error:
        error = f'processes left behind: {left}'
    steps = counters.get('cantilever_steps')
    wall = (t_end - t_run) if t_run else 0.0
    # the run's own clock: the finger's, from its first force sample to its last step
    # (its shutdown line; the probe may not even see a short composed run)
    finger_wall = counters.get('finger_run_wall_s', 0.0)
    finger_steps = counters.get('finger_steps')
    if finger_wall > 0 and finger_steps:
        steps, wall = finger_steps, finger_wall
    return GraphResult(ok=not error, error=error, mode='composed' if composed else 'processes',
                       domain_id=int(domain_id), namespace=setup.ns, sim_duration_s=duration,
                       steps=steps, wall_s=wall,
                       startup_s=(t_run - t_first) if t_run else 0.0, phase=phase,
                       reason=reason, bag=setup.bag, log_dir=log_dir,
                       returncodes=report.returncodes, connections=connections,
                       counters=counters,
                       shm_files=sorted(set().union(*(p.shm_files for p in launcher.processes))),
                       shm_removed=list(report.shm_removed),
                       pids={p.name: p.pid for p in launcher.processes})


def _start_kwargs(setup: GripperSetup, node: str) -> dict[str, Any]:
    return {'namespace': setup.ns or None, 'params_file': setup._params_file(node),
            'parameters': setup.node_overrides(node),
            'remappings': {'/clock': setup.clock_topic()} if setup.ns else None}


def _raise_if_exited(launcher: Launcher) -> None:
    exited = launcher.exited()
    if exited:
        raise GraphError('; '.join(_one_line(r) for r in exited))


def _stop_in_order(launcher: Launcher, processes: dict) -> None:
    """Controller first: the lockstep stalls (the cantilever waits for its voltage, well
    within its lockstep_timeout), so the recorder catches up with what the cantilever
    and finger have published (a writer's history is lost with its process); then
    cantilever and finger; the recorder last (it drains and finalizes the bag)."""
    controller = processes.get('controller')
    if controller is not None and controller.poll() is None:
        try:
            launcher.stop_process(controller, timeout=10.0)
        except LaunchError:
            pass
        if processes.get('recorder') is not None:
            time.sleep(RECORDER_CATCH_UP)
    for group in (('cantilever', 'composed'), ('finger',), ('recorder',)):
        for name in group:
            process = processes.get(name)
            if process is not None and process.poll() is None:
                try:
                    launcher.stop_process(process, timeout=10.0)
                except LaunchError:
                    pass


def run_in_process(setup: GripperSetup, controller=None, steps: int | None = None,
                   stop_when_finished: bool = False):
    """The in-process gripper (:func:`~piezo_force_control.sim.gripper.run_gripper`) for
    ``setup``: the reference a graph run reproduces. Returns (result, sequencer or None)."""
    from ..physics import CantileverPlant
    from ..sim.gripper import Finger, run_gripper
    from ..control.grasp import GraspSequencer
    plant = CantileverPlant(setup.cantilever_plant_params())
    finger = Finger(setup.finger_params())
    if controller is None:
        from ..control.designer import design_in_process
        controller = design_in_process(setup.controller_design_params()).controller()
    sequencer = (GraspSequencer(setup.grasp_params(), plant.sample_period)
                 if setup.grasp else None)
    n = steps if steps is not None else int(round(setup.sim_duration() /
                                                  plant.sample_period))
    fr = float(setup.params('controller').get('reference', 0.0))
    pr = float(setup.params('finger').get('reference', 0.0))
    result = run_gripper(plant, finger, controller, n, sequencer=sequencer,
                         force_reference=fr, finger_reference=pr,
                         stop_when_finished=stop_when_finished)
    return result, sequencer
