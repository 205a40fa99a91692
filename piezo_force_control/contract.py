"""The contracts between the package's parts, written once: topics, their types and QoS,
and the environment the launcher hands its nodes.

Every node, the recorder, bringup, ``identify``, ``import`` and ``diagnose`` take the
topic names from here (the package source spells them nowhere else; a test checks it).
Names are relative, so a namespace or a remap moves them; ``/clock`` and
``/diagnostics`` are absolute, as ROS defines them. Types are the ROS 2 message type
names (``package/msg/Name``), so this module imports no rclpy; the node side builds its
QoS profiles from :data:`DATA_QOS_DEPTH` and :data:`PHASE_QOS_DEPTH`
(:mod:`piezo_force_control.nodes._wire`). See docs/ARCHITECTURE.md for who publishes
and who listens.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ['Topic', 'VOLTAGE', 'FORCE', 'DEFLECTION', 'FORCE_REFERENCE', 'FINGER_REFERENCE',
           'FINGER_POSITION', 'FINGER_ACTUATION', 'TIP_LOAD', 'GRASP_PHASE', 'GRASP_RESULT', 'CLOCK', 'DIAGNOSTICS', 'TOPICS',
           'DATA_TOPICS', 'RECORDED_TOPICS', 'absolute', 'DATA_QOS_DEPTH', 'OUTPUT_QOS_DEPTH',
           'PHASE_QOS_DEPTH', 'PARENT_PID_ENV', 'EXECUTOR_ENV', 'FASTDDS_PROFILE_ENV',
           'NO_FORK_ENV', 'GRASP_SERVICE',
           'RELEASE_SERVICE', 'ENABLE_SERVICE', 'VOLTAGE_DRIVERS', 'FINGER_DRIVERS', 'loop_node_name',
           'driver_node_names']


@dataclass(frozen=True)
class Topic:
    """One topic of the contract: its name, ROS message type and what it carries (SI)."""

    name: str
    type: str
    meaning: str

    def __str__(self) -> str:
        return self.name


VOLTAGE = Topic('cantilever/voltage', 'std_msgs/msg/Float64',
                'voltage applied to the force cantilever, V')
FORCE = Topic('cantilever/force', 'geometry_msgs/msg/WrenchStamped',
              'measured manipulation force Fm on wrench.force.x, N; header.stamp = sample time')
DEFLECTION = Topic('cantilever/deflection', 'std_msgs/msg/Float64',
                   'measured tip deflection, m')
FORCE_REFERENCE = Topic('force/reference', 'std_msgs/msg/Float64', 'force set-point Fmc, N')
FINGER_REFERENCE = Topic('finger/position_reference', 'std_msgs/msg/Float64',
                         'finger tip set-point, m')
FINGER_POSITION = Topic('finger/position', 'std_msgs/msg/Float64',
                        'finger tip position, m (simulated with the force cantilever\'s '
                        'mechanics: the cantilever node publishes it)')
FINGER_ACTUATION = Topic('finger/actuation', 'std_msgs/msg/Float64',
                         "the finger piezo's static deflection psi_f held over the sample, "
                         'm (the finger node; input of the paired mechanics)')
TIP_LOAD = Topic('cantilever/tip_load', 'std_msgs/msg/Float64',
                 'a load hung at the tip (the weight test), N; simulation and identification')
GRASP_PHASE = Topic('grasp/phase', 'std_msgs/msg/String',
                    "the grasp sequence's phase, or 'aborted: <reason>' (transient local)")
GRASP_RESULT = Topic('grasp/result', 'std_msgs/msg/String',
                     'each grasp\'s outcome as JSON: reached (with its step figures), released '
                     'or aborted (with the reason) (transient local)')
CLOCK = Topic('/clock', 'rosgraph_msgs/msg/Clock', 'sim time, when simulating')
DIAGNOSTICS = Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                    "every node's counters and state")

#: every topic of the contract
TOPICS = (VOLTAGE, FORCE, DEFLECTION, FORCE_REFERENCE, FINGER_REFERENCE, FINGER_POSITION,
          FINGER_ACTUATION, TIP_LOAD, GRASP_PHASE, GRASP_RESULT, CLOCK, DIAGNOSTICS)
#: the sampled signals of a recording (what identify, import and diagnose read)
DATA_TOPICS = (VOLTAGE, FORCE, DEFLECTION, FORCE_REFERENCE, FINGER_REFERENCE,
               FINGER_POSITION, TIP_LOAD)
#: what bringup's recorder records (the lockstep data, the phase, the clock, diagnostics)
RECORDED_TOPICS = (VOLTAGE, FORCE, DEFLECTION, FORCE_REFERENCE, FINGER_REFERENCE,
                   FINGER_POSITION, FINGER_ACTUATION, GRASP_PHASE, GRASP_RESULT, CLOCK, DIAGNOSTICS)


def absolute(topic: Topic | str, namespace: str = '') -> str:
    """The topic's absolute name under ``namespace`` (as ``ros2 bag record`` stores it)."""
    name = str(topic)
    if name.startswith('/'):
        return name
    ns = namespace.strip('/')
    return f'/{ns}/{name}' if ns else f'/{name}'


#: QoS of the lockstep data topics: reliable, keep last this many, volatile (every node)
DATA_QOS_DEPTH = 100
#: writer history of every lockstep output (the cantilever's force, deflection, finger
#: tip and /clock, the finger's actuation, the controller's voltage and references): a
#: recorder or monitor lagging by up to this many samples (1 s at 10 kHz) loses nothing,
#: and, keep last, a slow reader never blocks the loop
OUTPUT_QOS_DEPTH = 10000
#: QoS of ``grasp/phase``: reliable, transient local, keep last this many
PHASE_QOS_DEPTH = 10

#: the controller's services (private names, std_srvs): start a commanded grasp
#: (Trigger), release it (Trigger), hand the voltage over (SetBool)
GRASP_SERVICE = '~/grasp'
RELEASE_SERVICE = '~/release'
ENABLE_SERVICE = '~/enable'

#: the nodes that may drive the piezo (``cantilever/voltage``): the controller, and the
#: identifier after the controller handed the topic over (``~/enable`` false)
VOLTAGE_DRIVERS = ('controller', 'identifier')
#: the node whose finger/actuation drives the paired finger's tip (the cantilever's default)
FINGER_DRIVERS = ('finger',)


def loop_node_name(node_name: str) -> str:
    """The name of the helper node a controller ``node_name`` runs its force loop on
    (its own executor thread; the voltage publisher lives there)."""
    return f'_{node_name}_loop'


def driver_node_names(node_name: str) -> tuple[str, str]:
    """The node names a driver ``node_name`` publishes voltages from: itself and its
    loop helper."""
    return node_name, loop_node_name(node_name)

#: set by the launcher for its nodes: a node stops when that process is gone, so a killed
#: launcher leaves no orphan
PARENT_PID_ENV = 'PIEZO_FORCE_PARENT_PID'
#: ``events`` (default) or ``single``: the executor a node runs on
EXECUTOR_ENV = 'PIEZO_FORCE_EXECUTOR'
#: Fast DDS reads its XML profile (the deeper shared-memory buffers bringup writes) here
FASTDDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: ``1``: bringup and the demo exec their nodes as ``ros2 run`` does, never fork them
NO_FORK_ENV = 'PIEZO_FORCE_NO_FORK'
