"""The gripper graph for a real ROS 2 install: ``ros2 launch piezo_force_control gripper.launch.py``.

Starts the same nodes as ``piezo-force bringup`` (cantilever, finger, controller, the
recorder when ``bag`` is given, the orchestrator on request) with the same merged params files, ``-p`` values,
namespace and ``/clock`` remap: both take them from
:class:`piezo_force_control.bringup.setup.GripperSetup`, so the two cannot drift apart
(test/test_launch_file.py checks it). Arguments::

    namespace:=/gripper1   every node and relative topic in that namespace ('' none)
    object:=flexible       micro-object preset (none, flexible, rigid, custom)
    grasp:=true            run the grasp sequence of config/gripper.yaml
    duration:=0.0          s of sim time (0: the grasp sequence's upper bound)
    bag:=''                recorder output directory (must not exist; '' no recorder)
    orchestrator:=false    commanded grasps, driven by the example pick-and-place
                           orchestrator node (bringup --orchestrator)
    managed:=false         cantilever, finger and controller as lifecycle nodes, started
                           unconfigured (bringup --managed); with orchestrator:=true it
                           configures and activates them, else your own tool does
                           (``ros2 lifecycle set /controller configure``, then activate;
                           controller and finger before the cantilever)

What bringup does beyond this file: it waits until every connection is matched before
the controller starts, watches the nodes, and stops them in order. Under ``ros2 launch``
the lockstep start gates of the nodes (``start_subscribers``, the cantilever's wait for
the first voltage) order the start instead; Ctrl-C stops them.
"""
import tempfile

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'piezo_force_control'
ARGUMENTS = {
    'namespace': ('', 'namespace of the whole gripper (e.g. /gripper1)'),
    'object': ('', 'micro-object preset; empty: config/cantilever.yaml\'s'),
    'grasp': ('true', 'run the grasp sequence (config/gripper.yaml)'),
    'duration': ('0.0', 's of sim time; 0: the grasp sequence\'s upper bound'),
    'bag': ('', 'recorder output directory (must not exist); empty: no recorder'),
    'orchestrator': ('false', 'commanded grasps driven by the example orchestrator'),
    'managed': ('false', 'lifecycle nodes, started unconfigured'),
}


def _true(text: str) -> bool:
    return text.strip().lower() in ('1', 'true', 'yes', 'on')


def gripper_setup(values):
    """The :class:`GripperSetup` for the launch arguments ``values`` (strings)."""
    from piezo_force_control.bringup.setup import GripperSetup
    duration = float(values['duration'])
    return GripperSetup.default(
        object_preset=values['object'] or None,
        grasp=_true(values['grasp']), namespace=values['namespace'],
        bag=values['bag'] or None, duration=duration if duration > 0 else None,
        orchestrator={} if _true(values['orchestrator']) else None,
        managed=_true(values['managed']))


def node_actions(setup, folder):
    """One ``launch_ros`` Node per node of ``setup``, as bringup starts them."""
    setup.write_params_files(folder)
    remappings = [('/clock', setup.clock_topic())] if setup.ns else []
    actions = []
    for node in setup.launched_nodes():
        params_file = setup.merged_files.get(node)
        parameters = ([params_file] if params_file else []) + [setup.node_overrides(node)]
        actions.append(Node(package=PACKAGE, executable=node, name=node,
                            namespace=setup.ns, parameters=parameters,
                            remappings=remappings, output='screen'))
    return actions


def _launch_nodes(context, *args, **kwargs):
    values = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    return node_actions(gripper_setup(values), tempfile.mkdtemp(prefix='pfc_launch_'))


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_launch_nodes)])
