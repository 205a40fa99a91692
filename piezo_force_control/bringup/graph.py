"""Run the gripper graph once: cantilever, finger, controller, recorder.

``ros2 launch`` is not installable here, so this module is the launch file, in Python,
on :class:`~piezo_force_control.bringup.launch.Launcher`, for one
:class:`~piezo_force_control.bringup.setup.GripperSetup`. :func:`run_graph` starts the
nodes as separate processes (or, ``composed=True``, the same node classes in one
process) in one ``ROS_DOMAIN_ID``, with logs in a folder, in these steps:

1. :func:`_prepare`: every node's params files checked, then the domain, the log
   folder, the Fast DDS profile, the merged params files;
2. :func:`_start_nodes`: every node at once (``fork_nodes``: forked from this process,
   :meth:`~piezo_force_control.bringup.launch.Launcher.forking`); each first message
   waits for its readers (the cantilever's first sample for a driver's voltage publisher
   and its listeners, the controller's and the finger's answers for their publishers'
   matches), so the start-ups overlap and no order is needed. :func:`_start_composed`
   instead starts the one process. Then the graph probe
   (:class:`~piezo_force_control.bringup.composed.GraphProbe`, a node of this process,
   made after the forks: a DDS participant's threads would forbid them); the lockstep
   starts only once the probe hears every node's ``/diagnostics``, and ``grasp/phase``
   is transient local, so it misses nothing;
3. :func:`_wait_for_connections`: every connection (publisher and subscriber counts per
   topic); then the orchestrator if the setup has one (it configures and activates
   managed nodes itself), else, managed nodes, :func:`_activate_managed` (the probe
   configures and activates them through their ``change_state`` services);
4. :func:`_watch`: the run, until the grasp sequence (``grasp/phase``) or the
   cantilever's ``duration`` ends it;
5. :func:`_stop_in_order`: the controller first (the lockstep stalls, no step without a
   voltage, and the recorder catches up), then cantilever and finger, the recorder last
   (it drains and finalizes the bag): SIGINT, then SIGTERM/SIGKILL to the PIDs it
   started, and removes the shared-memory files they leaked;
6. :func:`_collect`: the result, with the lockstep counters read from the nodes' final
   ``/diagnostics`` statuses (:func:`lockstep_counters`): a late, missing or mismatched
   sample makes the run fail ("lockstep exchange broken"), and so does a node whose
   final status never came.

A node that exits during the run stops the others the same way; the error is one line
(:class:`GraphError`), the bag is finalized.

No rclpy at import time: the graph probe is imported when a graph runs.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from .. import contract
from ..errors import InputError
from .launch import DomainLease, LaunchError, Launcher, pid_alive
from .setup import MANAGED_ORDER, GripperSetup

__all__ = ['GraphError', 'GraphResult', 'run_graph', 'lockstep_counters', 'envelope_error',
           'LOCKSTEP_COUNTERS', 'BROKEN_LOCKSTEP']

#: s, after the controller stopped (the lockstep stalls), for the recorder to take what
#: the cantilever and finger already sent
RECORDER_CATCH_UP = 0.3
#: s (wall), the longest wait for every connection
CONNECT_TIMEOUT = 90.0
#: ``counter: (node, status, key)``: what :func:`lockstep_counters` reads from the
#: nodes' final ``/diagnostics`` (status ``<node>: <status>``, a key of its values)
LOCKSTEP_COUNTERS = {
    'cantilever_steps': ('cantilever', 'plant', 'steps'),
    'voltages_late': ('cantilever', 'plant', 'voltage_late'),
    'voltages_missing': ('cantilever', 'plant', 'voltage_missing'),
    'finger_answers_missing': ('cantilever', 'plant', 'finger_missing'),
    'finger_steps': ('finger', 'finger', 'steps'),
    'finger_run_wall_s': ('finger', 'finger', 'run_wall_s'),
    'finger_stamp_mismatch': ('finger', 'finger', 'stamp_mismatch'),
    'finger_force_foreign': ('finger', 'finger', 'force_foreign'),
    'finger_force_foreign_stamps': ('finger', 'finger', 'force_foreign_stamps'),
    'finger_position_references_missing': ('finger', 'finger', 'position_reference_missing'),
    'finger_force_references_missing': ('finger', 'finger', 'force_reference_missing'),
    'controller_samples': ('controller', 'force loop', 'samples'),
    'voltages_published': ('controller', 'force loop', 'voltages_published'),
}
#: the counters of which any non-zero one means the lockstep exchange broke
BROKEN_LOCKSTEP = ('voltages_late', 'voltages_missing', 'finger_answers_missing',
                   'finger_stamp_mismatch')
#: s, longest wait after the stop for the checked nodes' final statuses
FINAL_STATUS_WAIT = 3.0
#: the nodes whose final status the lockstep check needs
_CHECKED_NODES = ('cantilever', 'finger')


class GraphError(RuntimeError):
    """The graph failed (a node exited, a connection never came): one line."""


@dataclass
class GraphResult:
    """How a graph run went."""

    ok: bool
    error: str
    mode: str                       #: 'processes' or 'composed'
    domain_id: int
    namespace: str
    sim_duration_s: float
    steps: int | None               #: the finger's steps (else the cantilever's)
    wall_s: float                   #: the run: the finger's first force sample to its last step
    startup_s: float                #: from the first process to the run's start
    phase: str
    reason: str
    bag: str | None
    log_dir: str
    returncodes: dict[str, int | None]
    connections: dict[str, tuple[int, int]]
    #: :data:`LOCKSTEP_COUNTERS` from the nodes' final /diagnostics (those heard)
    counters: dict[str, Any] = field(default_factory=dict)
    #: Fast DDS shared-memory files the started processes owned, and those removed after
    shm_files: list[str] = field(default_factory=list)
    shm_removed: list[str] = field(default_factory=list)
    pids: dict[str, int] = field(default_factory=dict)
    #: the processes started by forking bringup's (``fork_nodes``), not exec'd
    forked: list[str] = field(default_factory=list)
    #: the exit code a signal to bringup asks for (130 Ctrl-C, 143 SIGTERM), else 0
    signal_exit: int = 0

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.steps and self.wall_s > 0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__} | {
            'steps_per_s': self.steps_per_s}


@dataclass
class _GraphRun:
    """The state of one :func:`run_graph`, handed from step to step."""

    setup: GripperSetup
    composed: bool
    domain_id: int
    lease: DomainLease | None
    log_dir: str
    duration: float                  #: s of sim time
    timeout: float                   #: wall s for the run itself
    child_env: dict[str, str]
    launcher: Launcher
    probe: Any = None                #: the GraphProbe
    processes: dict[str, Any] = field(default_factory=dict)
    connections: dict[str, tuple[int, int]] = field(default_factory=dict)
    error: str = ''
    phase: str = ''
    reason: str = ''
    t_first: float = field(default_factory=time.monotonic)
    t_run: float | None = None       #: monotonic s when every connection was matched
    t_end: float | None = None
    #: the main process ended the run by exiting by itself (the cantilever's duration)
    main_exited: bool = False
    #: 130 (Ctrl-C) or 143 (SIGTERM) when a signal ended the run, else 0
    signal_exit: int = 0

    @property
    def main(self):
        """The process whose end is the run's end: the orchestrator if started, else the
        composed one or the cantilever."""
        if 'orchestrator' in self.processes:
            return self.processes['orchestrator']
        return self.processes['composed' if self.composed else 'cantilever']


def run_graph(setup: GripperSetup, *, composed: bool = False, domain_id: int | None = None,
              log_dir: str | None = None, timeout: float | None = None,
              progress: Callable[[str], None] | None = None,
              fault: Callable[[Launcher, dict], None] | None = None,
              on_stop: Callable[[Launcher, dict], None] | None = None,
              env: Mapping[str, str] | None = None,
              own_process_profile: bool = False, fork_nodes: bool = False) -> GraphResult:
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
    own_process_profile : bool
        The probe takes the nodes' Fast DDS profile (announced every 0.25 s, so that the
        nodes discover it at once) if it is this process's first participant: Fast DDS
        then keeps that profile for every later participant of the process, so only a
        command that owns its process asks for it (``piezo-force bringup``, the demo).
    fork_nodes : bool
        Start the node processes by forking this one (:meth:`Launcher.forking`: each
        starts with this process's imports), where it has one thread; else, and for
        the composed process and the orchestrator, as ``ros2 run`` does.

    The example orchestrator (:mod:`~piezo_force_control.nodes.orchestrator`,
    ``setup.orchestrator``) is started once the graph runs; the run ends when it exits.
    Returns
    -------
    GraphResult
        ``ok`` False with ``error`` (one line) if a node failed, a connection never
        came or the lockstep exchange broke; the processes are stopped either way.
    """
    say = progress or (lambda message: None)
    run = _prepare(setup, composed, domain_id, log_dir, timeout, env)
    try:
        with (run.launcher.forking() if fork_nodes else contextlib.nullcontext()):
            (_start_composed if composed else _start_nodes)(run, say)
        from .composed import GraphProbe
        from ..fastdds import process_profile
        with (process_profile(run.child_env[contract.FASTDDS_PROFILE_ENV])
              if own_process_profile else contextlib.nullcontext()):
            run.probe = GraphProbe(run.domain_id, setup.ns,
                                   own_pids=lambda: run.launcher.pids)
        _wait_for_connections(run, say)
        if setup.orchestrator is not None:
            say('starting orchestrator' + (' (it configures and activates '
                                           f'{", ".join(MANAGED_ORDER)})'
                                           if setup.managed else ''))
            run.processes['orchestrator'] = run.launcher.start(
                'orchestrator', env=run.child_env, **setup.start_kwargs('orchestrator'))
        elif setup.managed:
            _activate_managed(run, say)
        if fault is not None:
            fault(run.launcher, run.processes)
        _watch(run, say)
    except (GraphError, LaunchError, InputError) as exc:
        run.error = str(exc).splitlines()[0]
    except KeyboardInterrupt as exc:      # Ctrl-C, or SIGTERM (files.Terminated)
        from ..files import Terminated
        terminated = isinstance(exc, Terminated)
        run.error = 'terminated (SIGTERM)' if terminated else 'interrupted (SIGINT)'
        run.signal_exit = 143 if terminated else 130
    finally:
        if run.t_end is None:
            run.t_end = time.monotonic()
        if on_stop is not None and run.t_run is not None:
            try:
                on_stop(run.launcher, run.processes)
            except Exception:  # noqa: BLE001 - a monitor must not keep nodes running
                pass
        _stop_in_order(run.launcher, run.processes)
        statuses = _last_words(run)
        report = run.launcher.stop()
        if run.lease is not None:
            run.lease.release()
    return _collect(run, statuses, report)


def _prepare(setup: GripperSetup, composed: bool, domain_id: int | None,
             log_dir: str | None, timeout: float | None,
             env: Mapping[str, str] | None) -> _GraphRun:
    """Step 1: every params file checked (:meth:`GripperSetup.check_params_files`, before
    anything is written or started), the domain (leased unless given), the log folder
    with the Fast DDS profile and the merged params files, the launcher with the nodes'
    environment."""
    from ..fastdds import write_fastdds_profile
    from .forked import call_in_child
    refused = call_in_child(setup.check_params_files)   # (the controller's imports rclpy)
    if refused:
        raise InputError(refused)
    lease = None
    if domain_id is None:
        lease = DomainLease()
        domain_id = lease.id
    log_dir = os.path.abspath(log_dir or tempfile.mkdtemp(prefix='pfc-bringup-'))
    os.makedirs(log_dir, exist_ok=True)
    duration = setup.sim_duration()
    if timeout is None:
        timeout = duration / setup.sample_period() / 200.0 + 60.0
    profile = write_fastdds_profile(os.path.join(log_dir, 'fastdds_profile.xml'))
    setup.write_params_files(os.path.join(log_dir, 'params'))
    child_env = {contract.FASTDDS_PROFILE_ENV: profile}
    child_env.update(env or {})
    base = dict(os.environ)
    base.pop('ROS_DOMAIN_ID', None)
    return _GraphRun(setup=setup, composed=composed, domain_id=int(domain_id), lease=lease,
                     log_dir=log_dir, duration=duration, timeout=timeout,
                     child_env=child_env,
                     launcher=Launcher(domain_id=domain_id, log_dir=log_dir, env=base))


def _start_composed(run: _GraphRun, say: Callable[[str], None]) -> None:
    """Step 2, composed: every node in one process, from a JSON spec in the log folder."""
    setup = run.setup
    spec = {'nodes': [{'kind': n, 'args': setup.ros_args(n)} for n in setup.nodes()],
            # commanded: 'done' is one grasp's end, the next may come (the run ends when
            # bringup stops it)
            'phase_topic': (contract.absolute(contract.GRASP_PHASE, setup.ns)
                            if setup.grasp and not setup.commanded else None)}
    spec_path = os.path.join(run.log_dir, 'composed.json')
    with open(spec_path, 'w', encoding='utf-8') as stream:
        json.dump(spec, stream, indent=1)
    say(f'starting {", ".join(setup.nodes())} in one process (composed)')
    from ..nodes.controller import SCHEME_ENV
    composed_env = dict(run.child_env)
    # the controller's fast path on the process's one executor: no thread hand-over
    # per sample (measured 7.5k vs 5.9k steps/s); its parameter services (and a
    # re-design) run on their own helper node and thread, so the lockstep goes on
    if SCHEME_ENV not in os.environ:
        composed_env[SCHEME_ENV] = 'one-executor'
    run.processes['composed'] = run.launcher.start_command(
        [sys.executable, '-m', 'piezo_force_control.bringup.composed', spec_path],
        name='composed', env=composed_env)


def _start_nodes(run: _GraphRun, say: Callable[[str], None]) -> None:
    """Step 2, processes: every node at once (their start-ups overlap: the controller's
    imports and design no longer wait for the others'). Nothing is published before its
    readers are there, whatever order the nodes come up in: the cantilever's first sample
    waits for a driver's voltage publisher and for its force, deflection and /clock
    listeners (``start_subscribers``, ``start_deflection_subscribers``,
    ``start_clock_subscribers``); the controller advertises the voltage only once the
    force publisher is matched, and it and the finger answer only once their publishers
    are matched."""
    setup, launcher = run.setup, run.launcher
    nodes = list(setup.nodes())
    if launcher.will_fork:     # numba set up once, here, not in each node at once
        setup.warm_up_kernels()
    say(f'starting {", ".join(nodes)} (domain {run.domain_id}'
        f'{", namespace " + setup.ns if setup.ns else ""})')
    for node in nodes:
        run.processes[node] = launcher.start(node, env=run.child_env,
                                             **setup.start_kwargs(node))


#: s between two looks for another gripper on this one's names during the run
ALONE_CHECK_INTERVAL = 0.5
#: s, spent discovering the rest of another gripper's nodes once one is seen (to name all)
OTHER_GRIPPER_SETTLE = 0.5
#: the topics whose publishers tell one gripper's nodes from another's on the same names
_GRIPPER_TOPICS = (contract.FORCE, contract.VOLTAGE, contract.FINGER_ACTUATION)


def _started_at(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot), None if unknown."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii', errors='replace') as stat:
            return int(stat.read().rsplit(')', 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def other_gripper(node, namespace: str, own_pids) -> tuple[str, bool]:
    """Another gripper's nodes on this gripper's names (same domain and namespace), seen
    through ``node``'s graph: the publishers of :data:`_GRIPPER_TOPICS` whose node has one
    of the gripper's names but whose process (its PID, read from the GID,
    :func:`~piezo_force_control.fastdds.gid_pid`) is none of ``own_pids``, or, the PID
    unknown, a second publisher of one node name.

    Returns
    -------
    reason : str
        '' if none, else one line naming them (node, PID, GID).
    first : bool
        Whether the other gripper's processes started before every one of ``own_pids``
        (it was there first: this one must give way).
    """
    from ..fastdds import gid_pid
    from ..nodes._attributed import gid_text
    from ..nodes._drivers import publishers_of
    ns = namespace.rstrip('/')
    ours = {f'{ns}/{name}' for name in ('cantilever', 'finger',
                                        *contract.driver_node_names('controller'))}
    own = set(own_pids)
    found: dict[bytes, tuple[str, int | None]] = {}
    for topic in _GRIPPER_TOPICS:
        publishers = [(gid, fqn) for gid, fqn in
                      publishers_of(node, contract.absolute(topic, namespace)) if fqn in ours]
        for gid, fqn in publishers:
            pid = gid_pid(gid)
            if pid in own or (pid is None and sum(f == fqn for _, f in publishers) < 2):
                continue
            found[gid] = (fqn, pid)
    if not found:
        return '', False
    starts = [_started_at(p) for p in own]
    theirs = [_started_at(pid) for _, pid in found.values() if pid is not None]
    first = bool(theirs) and None not in theirs and None not in starts and starts and \
        max(theirs) <= min(starts)
    names = ', '.join(f'{fqn} (pid {pid if pid is not None else "unknown"}, gid '
                      f'{gid_text(gid)})' for gid, (fqn, pid) in sorted(
                          found.items(), key=lambda item: item[1][0]))
    return (f'another gripper on the same names (namespace "{ns or "/"}"): {names}: one '
            f'gripper per namespace and domain (stop it, or give this one another '
            f'--namespace or --domain-id)'), first


def _check_alone(run: _GraphRun) -> bool:
    """Step 3's guard: raise :class:`GraphError` if another gripper runs on this one's
    names and was there first (or cannot be told apart); True while none is seen."""
    reason, first = other_gripper(run.probe.node, run.setup.ns, run.launcher.pids)
    if reason and (first or not run.launcher.pids):
        settle = time.monotonic() + OTHER_GRIPPER_SETTLE
        while time.monotonic() < settle:     # the rest of its nodes discovered: named too
            run.probe.spin(0.05)
        raise GraphError(other_gripper(run.probe.node, run.setup.ns,
                                       run.launcher.pids)[0] or reason)
    return True


def _wait_for_connections(run: _GraphRun, say: Callable[[str], None]) -> None:
    """Step 3: every expected connection in the graph (bounded); the run starts now.
    Meanwhile, another gripper on the same names that was there first ends it
    (:func:`other_gripper`: this one gives way, naming the other's nodes, PIDs and GIDs);
    one that came later is refused by its own bringup, and ignored and named by this
    one's cantilever and finger (one instance of each driver)."""
    wanted = run.setup.expected_connections()
    ok, run.connections = run.probe.wait_for(
        wanted, CONNECT_TIMEOUT,
        alive=lambda: _check_alone(run) and not run.launcher.exited())
    _check_alone(run)
    finished_early = run.main.poll() == 0      # a short composed run may end meanwhile
    if not finished_early:
        _raise_if_exited(run.launcher)
    if not ok and not finished_early:
        missing = {t: (c, wanted[t]) for t, c in run.connections.items()
                   if c[0] < wanted[t][0] or c[1] < wanted[t][1]}
        raise GraphError(f'connections not matched within {CONNECT_TIMEOUT:.0f} s '
                         f'(seen, wanted): {missing}')
    run.t_run = time.monotonic()
    say(f'all connections matched after {run.t_run - run.t_first:.1f} s; running '
        f'{run.duration:.3f} s of sim time')


def _activate_managed(run: _GraphRun, say: Callable[[str], None]) -> None:
    """Step 3, managed nodes without an orchestrator: configure and activate each of
    :data:`MANAGED_ORDER` through its ``change_state`` service (the cantilever last: its
    lockstep starts with the others acting); a refusal is a :class:`GraphError`."""
    for node in MANAGED_ORDER:
        for transition in ('configure', 'activate'):
            ok, why = run.probe.change_state(node, transition)
            if not ok:
                raise GraphError(f'{node}: {transition} refused: {why}')
    say(f'configured and activated {", ".join(MANAGED_ORDER)}')


def _watch(run: _GraphRun, say: Callable[[str], None]) -> None:
    """Step 4: spin the probe until the main process ends or the grasp sequence
    finishes; any other node exiting, the wall timeout, or another gripper on this one's
    names that came first (:func:`_check_alone`), is a :class:`GraphError`."""
    probe, launcher, main = run.probe, run.launcher, run.main
    deadline = run.t_run + run.timeout
    last_phase = ''
    next_check = time.monotonic() + ALONE_CHECK_INTERVAL
    while True:
        probe.spin(0.02)
        if time.monotonic() >= next_check:      # another gripper came first: give way
            next_check = time.monotonic() + ALONE_CHECK_INTERVAL
            _check_alone(run)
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
            run.main_exited = True
            break
        if probe.phase.finished and not run.setup.commanded:
            break                       # (commanded: the next grasp may come)
        if time.monotonic() > deadline:
            raise GraphError(f'run not finished after {run.timeout:.0f} s wall time')
    run.t_end = time.monotonic()
    run.phase, run.reason = probe.phase.phase, probe.phase.reason


def _stop_in_order(launcher: Launcher, processes: dict) -> None:
    """Controller first: the lockstep stalls (the cantilever waits for its voltage, well
    within its lockstep_timeout), so the recorder catches up with what the cantilever
    and finger have published (a writer's history is lost with its process); then
    cantilever and finger together; the recorder last (it drains and finalizes the bag)."""
    controller = processes.get('controller')
    if controller is not None and controller.poll() is None:
        try:
            launcher.stop_process(controller, timeout=10.0)
        except LaunchError:
            pass
        if processes.get('recorder') is not None:
            time.sleep(RECORDER_CATCH_UP)
    for group in (('cantilever', 'composed', 'finger'), ('recorder',)):
        running = [processes[name] for name in group
                   if processes.get(name) is not None and processes[name].poll() is None]
        if running:
            try:                       # cantilever and finger together: ~1 s less
                launcher.stop_processes(running, timeout=10.0)
            except LaunchError:
                pass


def _last_words(run: _GraphRun) -> dict[str, dict[str, dict[str, str]]]:
    """After the stop: the probe takes what is still queued (the nodes' final statuses,
    a last phase), then closes. Returns the latest ``/diagnostics`` statuses."""
    probe = run.probe
    if probe is None:
        return {}
    try:
        # every checked node's final status, or what came within the bound (a loaded
        # machine delivered them late: a composed run's came after two quiet rounds)
        probe.drain(FINAL_STATUS_WAIT, until=lambda: not lockstep_counters(
            probe.diagnostics.statuses, run.setup.ns)[1])
        run.phase = run.phase or probe.phase.phase
        run.reason = run.reason or probe.phase.reason
        return probe.diagnostics.statuses
    except Exception:  # noqa: BLE001 - the probe must not keep nodes running
        return probe.diagnostics.statuses
    finally:
        probe.close()


def lockstep_counters(statuses: Mapping[str, Mapping[str, Mapping[str, str]]],
                      namespace: str = '') -> tuple[dict[str, Any], list[str]]:
    """:data:`LOCKSTEP_COUNTERS` from the latest ``/diagnostics`` statuses of the
    gripper in ``namespace`` (``statuses[hardware_id][status name][key]``, text values
    as :class:`~piezo_force_control.bringup.composed.DiagnosticsWatcher` keeps them).

    Returns
    -------
    counters : dict
        The counters whose status was heard (int, or float for ``*_s``).
    unheard : list of str
        The nodes of ``_CHECKED_NODES`` without a status: their exchange is unchecked.
    """
    ns = namespace.rstrip('/')
    counters: dict[str, Any] = {}
    heard = set()
    for counter, (node, status, key) in LOCKSTEP_COUNTERS.items():
        values = statuses.get(f'{ns}/{node}', {}).get(f'{node}: {status}')
        if values is None or key not in values:
            continue
        heard.add(node)
        text = values[key]
        counters[counter] = float(text) if counter.endswith('_s') else int(text)
    return counters, [n for n in _CHECKED_NODES if n not in heard]


def envelope_error(statuses: Mapping[str, Mapping[str, Mapping[str, str]]],
                   namespace: str = '') -> str:
    """'' if the force stayed within the safety envelope, else the reason (one line):
    the controller's trip and the cantilever's guard, from their final
    ``/diagnostics`` statuses (as :func:`lockstep_counters` reads them)."""
    ns = namespace.rstrip('/')
    loop = statuses.get(f'{ns}/controller', {}).get('controller: force loop', {})
    plant = statuses.get(f'{ns}/cantilever', {}).get('cantilever: plant', {})
    reasons = []
    if loop.get('tripped') == 'True':
        reasons.append(f'controller tripped at sample {loop.get("trip_sample")} (t = '
                       f'{int(loop.get("trip_stamp_ns", -1)) * 1e-9:.4f} s): '
                       f'{loop.get("trip_reason")}')
    if int(plant.get('guard_steps', '0') or 0):
        reasons.append(f'cantilever guard: {plant["guard_steps"]} steps at 0 V, the first '
                       f'{plant.get("guard_first", "")}')
    return ('force left the safety envelope: ' + '; '.join(reasons)) if reasons else ''


def driver_error(statuses: Mapping[str, Mapping[str, Mapping[str, str]]],
                 namespace: str = '') -> str:
    """'' if only the drivers published on the cantilever's command topics (the piezo's
    voltage, the paired finger's actuation) and only the cantilever, each sample once, on
    the finger's force, else the one-line reason naming the other publishers (node, GID,
    PID) whose messages the cantilever or the finger ignored, and the first force sample
    the finger refused for its stamp (their final ``/diagnostics`` statuses, as
    :func:`lockstep_counters` reads them)."""
    ns = namespace.rstrip('/')
    plant = statuses.get(f'{ns}/cantilever', {}).get('cantilever: plant', {})
    finger = statuses.get(f'{ns}/finger', {}).get('finger: finger', {})
    reasons = []
    ignored = int(finger.get('force_foreign', '0') or 0)
    if ignored:
        reasons.append(f'{contract.absolute(contract.FORCE, namespace)}: {ignored} force '
                       f'samples from another publisher ignored by the finger '
                       f'({finger.get("force_foreign_publishers", "")}): only the '
                       f'cantilever may publish them: stop it')
    refused = int(finger.get('force_foreign_stamps', '0') or 0)
    if refused:
        reasons.append(f'{contract.absolute(contract.FORCE, namespace)}: {refused} force '
                       f'samples refused by the finger for their stamp (the first: '
                       f'{finger.get("force_foreign_stamp_first", "")})')
    for prefix, topic, items, default, drives in (
            ('voltage', contract.VOLTAGE, 'voltages', 'the controller', 'the piezo'),
            ('finger', contract.FINGER_ACTUATION, 'actuations', 'the finger', 'the finger')):
        ignored = int(plant.get(f'{prefix}_foreign', '0') or 0)
        if ignored:
            reasons.append(
                f'{contract.absolute(topic, namespace)}: {ignored} {items} from another '
                f'publisher ignored ({plant.get(f"{prefix}_foreign_publishers", "")}); '
                + (plant.get(f'{prefix}_rule') or
                   f'only {plant.get(f"{prefix}_drivers", default)} may drive {drives}')
                + ': stop it')
    return '; '.join(reasons)


def _collect(run: _GraphRun, statuses, report) -> GraphResult:
    """Step 6: the result: counters from the final statuses, the phase (the probe's,
    else the controller's final status), the first error (a node's, a broken lockstep
    exchange, an unheard final status, a process left behind), the run's steps and
    wall time (the finger's own clock, from its first force sample to its last step)."""
    setup, launcher = run.setup, run.launcher
    counters, unheard = lockstep_counters(statuses, setup.ns)
    phase, reason = run.phase, run.reason
    loop = statuses.get(f'{setup.ns}/controller', {}).get('controller: force loop', {})
    if not phase and loop.get('grasp_phase', 'off') != 'off':
        phase, reason = loop['grasp_phase'], loop.get('grasp_reason', '')
    error = run.error
    if not error:
        error = _cut_short(run, counters)
    if not error:
        failed = [r for r in report.results if not r.ok]
        broken = {k: counters[k] for k in BROKEN_LOCKSTEP if counters.get(k)}
        envelope = envelope_error(statuses, setup.ns)
        intruder = driver_error(statuses, setup.ns)
        if failed:
            error = '; '.join(_one_line(r) for r in failed)
        elif envelope:
            error = envelope
        elif intruder:
            error = intruder
        elif broken:
            error = (f'lockstep exchange broken: {broken} (see the logs in '
                     f'{run.log_dir})')
        elif unheard:
            error = (f'no final {contract.DIAGNOSTICS.name} from {", ".join(unheard)}: '
                     f'the lockstep exchange is unchecked (see the logs in {run.log_dir})')
    left = [p.pid for p in launcher.processes if pid_alive(p.pid)]
    if left and not error:
        error = f'processes left behind: {left}'
    steps = counters.get('cantilever_steps')
    wall = (run.t_end - run.t_run) if run.t_run else 0.0
    finger_wall = counters.get('finger_run_wall_s', 0.0)
    if finger_wall > 0 and counters.get('finger_steps'):
        steps, wall = counters['finger_steps'], finger_wall
    return GraphResult(
        ok=not error, error=error, mode='composed' if run.composed else 'processes',
        domain_id=run.domain_id, namespace=setup.ns, sim_duration_s=run.duration,
        steps=steps, wall_s=wall, startup_s=(run.t_run - run.t_first) if run.t_run else 0.0,
        phase=phase, reason=reason, bag=setup.bag, log_dir=run.log_dir,
        returncodes=report.returncodes, connections=run.connections, counters=counters,
        shm_files=sorted(set().union(*(p.shm_files for p in launcher.processes))),
        shm_removed=list(report.shm_removed),
        pids={p.name: p.pid for p in launcher.processes},
        forked=[p.name for p in launcher.processes if p.forked],
        signal_exit=run.signal_exit)


def _cut_short(run: _GraphRun, counters: Mapping[str, Any]) -> str:
    """'' unless the cantilever (or the composed process) ended the run by exiting
    before its ``duration`` (a signal, a kill from outside): then the one line that says
    so, with the steps it took of those wanted. (Commanded grasps without a duration run
    until they are stopped: there, stopping the cantilever is the run's end.)"""
    if not run.main_exited or run.main.name not in ('cantilever', 'composed') or (
            run.setup.commanded and run.setup.duration is None):
        return ''
    steps = counters.get('cantilever_steps')
    wanted = max(1, int(round(run.duration / run.setup.sample_period())))
    if steps is None or steps >= wanted:
        return ''
    main = run.main
    return (f'run cut short: {main.name} (pid {main.pid}) ended after {steps} of '
            f'{wanted} steps ({steps * run.setup.sample_period():.4f} of '
            f'{run.duration:g} s of sim time), exit code {main.returncode}, not at its '
            f'duration')


def _one_line(result) -> str:
    return result.describe().replace('\n', ' ')


def _raise_if_exited(launcher: Launcher) -> None:
    exited = launcher.exited()
    if exited:
        raise GraphError('; '.join(_one_line(r) for r in exited))
