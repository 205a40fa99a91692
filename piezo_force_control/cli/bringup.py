"""``piezo-force bringup``: start the gripper graph, run it, stop it cleanly.

Starts cantilever, finger, controller and recorder as separate processes (``--composed``:
the same node classes in one process) with their params files, in a ROS domain and an
optional namespace (``--managed``: as lifecycle nodes, configured and activated once
connected), waits until every connection is matched, runs the grasp sequence of
``config/gripper.yaml`` (or ``--duration`` seconds of sim time with the controller's
constant set-point) in lockstep sim time, and stops every process it started (SIGINT,
then the PIDs; no shared-memory file left behind). A node that fails during the run
stops the others; the error is one line, the exit code 1, the bag finalized; Ctrl-C and
SIGTERM stop it the same way and exit 130 and 143.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

from ..errors import InputError
from ..files import check_outputs, write_json
from ._common import finite_float

HELP = 'start the gripper graph (cantilever, finger, controller, recorder), run, stop'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='push every node and relative topic into NS (and /clock to '
                             'NS/clock)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--composed', action='store_true',
                        help='all nodes in one process (EventsExecutor) instead of four')
    parser.add_argument('--duration', type=finite_float, default=None, metavar='S',
                        help='run S seconds of sim time without the grasp sequence '
                             '(default: the grasp sequence, until it finishes)')
    from ..physics import PRESET_NAMES
    parser.add_argument('--object', choices=PRESET_NAMES,
                        default=None, help='the object between the tips (default: the '
                                           'params file\'s)')
    parser.add_argument('--gap', type=finite_float, default=None, metavar='M',
                        help='object gap, m (default: config/gripper.yaml, 10 um)')
    parser.add_argument('--bag', default=None, metavar='DIR',
                        help='record into this bag directory (must not exist; default: '
                             'bringup_<time>/ in the working directory)')
    parser.add_argument('--no-record', action='store_true', help='no recorder')
    for node in ('cantilever', 'finger', 'controller'):
        parser.add_argument(f'--{node}-params', action='append', default=[],
                            metavar='FILE', help=f'extra params file for the {node} '
                                                 f'(after the package\'s; repeatable)')
    parser.add_argument('--log-dir', default=None, metavar='DIR',
                        help='node logs (default: a temporary folder, printed)')
    parser.add_argument('--orchestrator', action='store_true',
                        help='commanded grasps (grasp.commanded) driven by the example '
                             'pick-and-place orchestrator node; the run ends with it')
    parser.add_argument('--managed', action='store_true',
                        help='cantilever, finger and controller as lifecycle nodes, '
                             'started unconfigured, then configured and activated through '
                             'lifecycle_msgs services (by the orchestrator with '
                             '--orchestrator, else by bringup)')
    parser.add_argument('--json', metavar='FILE', help='write the run\'s figures here')


def run(args: argparse.Namespace) -> int:
    from ..bringup.graph import run_graph
    from ..bringup.setup import GripperSetup
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f'--duration: must be > 0 s, got {args.duration:g}')
    if args.gap is not None and not (math.isfinite(args.gap) and args.gap >= 0):
        raise InputError(f'--gap: must be >= 0 m, got {args.gap:g}')
    bag = None
    if not args.no_record:
        bag = args.bag or time.strftime('bringup_%Y_%m_%d-%H_%M_%S')
        if os.path.exists(bag):
            raise InputError(f'--bag: {bag}: already exists (choose another)')
    domain = args.domain_id
    if domain is None:
        env = os.environ.get('ROS_DOMAIN_ID', '0') or '0'
        if not env.isdigit():
            raise InputError(f'ROS_DOMAIN_ID: expected an integer, got {env!r}')
        domain = int(env)
    if not 0 <= domain <= 232:
        raise InputError(f'--domain-id: must be within 0..232, got {domain}')
    inputs = {}
    for node in ('cantilever', 'finger', 'controller'):
        for path in getattr(args, f'{node}_params'):
            if not os.path.isfile(path):
                raise InputError(f'--{node}-params: {path}: params file not found')
            inputs[f'--{node}-params {path}'] = path
    check_outputs(inputs, {'--bag': bag, '--json': args.json, '--log-dir': args.log_dir},
                  directories=('--bag', '--log-dir'))
    setup = GripperSetup.default(
        object_preset=args.object, gap=args.gap, grasp=args.duration is None,
        extra_files={n: getattr(args, f'{n}_params') for n in
                     ('cantilever', 'finger', 'controller')},
        namespace=args.namespace, bag=bag, duration=args.duration,
        orchestrator={} if args.orchestrator else None, managed=args.managed)

    def say(message: str) -> None:
        print(f'[bringup] {message}', file=sys.stderr, flush=True)

    result = run_graph(setup, composed=args.composed, domain_id=domain,
                       log_dir=args.log_dir, progress=say, own_process_profile=True,
                       fork_nodes=True)
    summary = result.as_dict()
    if args.json:
        write_json(args.json, summary)
    if not result.ok:
        print(f'piezo-force bringup: error: {result.error}', file=sys.stderr, flush=True)
        say(f'logs in {result.log_dir}' + (f'; bag {bag} finalized' if bag else ''))
        return result.signal_exit or 1
    if setup.grasp and result.phase != 'done' and not (
            args.orchestrator and result.returncodes.get('orchestrator') == 0):
        print(f'piezo-force bringup: error: grasp {result.phase or "did not finish"}'
              + (f': {result.reason}' if result.reason else ''), file=sys.stderr, flush=True)
        return 1
    rate = result.steps_per_s
    say(f'done: {result.steps} steps in {result.wall_s:.2f} s ({rate:.0f} steps/s, '
        f'{rate * setup.sample_period():.2f}x real time)'
        + (f', grasp {result.phase}' + (f': {result.reason}' if result.reason else '')
           if setup.grasp else '')
        + (f'; bag {bag}' if bag else '') + f'; logs {result.log_dir}')
    return 0
