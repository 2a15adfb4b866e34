"""Topic names, message types, frames and QoS of the ffsm-nmpc graph: the one place they are defined.

Pure data (importable without rclpy); ``qos(spec)`` builds the rclpy profile lazily.
See docs/ARCHITECTURE.md for what each topic carries.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    'WORLD_FRAME', 'BASE_FRAME', 'QosSpec', 'QOS_STATE', 'QOS_LATEST', 'QOS_LOG', 'QOS_START', 'TOPICS', 'TopicInfo',
    'qos', 'joint_names',
    'TOPIC_CLOCK', 'TOPIC_JOINT_STATES', 'TOPIC_BASE_ODOM', 'TOPIC_EE_POSE', 'TOPIC_SIM_MARKERS',
    'TOPIC_TORQUE_CMD', 'TOPIC_LEADER_POSE', 'TOPIC_LEADER_PREVIEW', 'TOPIC_LEADER_TRUTH',
    'TOPIC_OBSTACLES', 'TOPIC_OBSTACLE_MARKERS', 'TOPIC_PREDICTED_PATH', 'TOPIC_STEP_INFO',
    'TOPIC_DIAGNOSTICS', 'TOPIC_START', 'TOPIC_START_AT', 'GROUND_TRUTH_FIELDS', 'OBSTACLE_FIELDS',
]

WORLD_FRAME = 'world'
BASE_FRAME = 'base_link'


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data: ``reliability`` in {reliable, best_effort}, ``durability`` in
    {volatile, transient_local}, history keep_last ``depth``."""
    reliability: str = 'reliable'
    durability: str = 'volatile'
    depth: int = 10


QOS_STATE = QosSpec('reliable', 'volatile', 10)     # states, commands, poses: every message matters
QOS_LATEST = QosSpec('reliable', 'volatile', 1)     # previews, markers, clock: only the newest matters
QOS_LOG = QosSpec('reliable', 'volatile', 100)      # per-step records and ground truth: keep a backlog
QOS_START = QosSpec('reliable', 'transient_local', 1)   # the run's start signal: latched

TOPIC_CLOCK = '/clock'
TOPIC_JOINT_STATES = '/ffsm/joint_states'
TOPIC_BASE_ODOM = '/ffsm/base_odom'
TOPIC_EE_POSE = '/ffsm/ee_pose'
TOPIC_SIM_MARKERS = '/ffsm/markers'
TOPIC_TORQUE_CMD = '/ffsm/torque_cmd'
TOPIC_LEADER_POSE = '/leader/pose'
TOPIC_LEADER_PREVIEW = '/leader/preview'
TOPIC_LEADER_TRUTH = '/leader/ground_truth'
TOPIC_OBSTACLES = '/obstacles/states'
TOPIC_OBSTACLE_MARKERS = '/obstacles/markers'
TOPIC_PREDICTED_PATH = '/nmpc/predicted_path'
TOPIC_STEP_INFO = '/nmpc/step_info'
TOPIC_DIAGNOSTICS = '/diagnostics'
TOPIC_START = '/ffsm/start'
TOPIC_PARAMETER_EVENTS = '/parameter_events'   # rclpy's own; recorded: run-time parameter changes
TOPIC_START_AT = '/ffsm/start_at'

GROUND_TRUTH_FIELDS = ('t_s', 'x_m', 'y_m', 'vx_mps', 'vy_mps', 'link_up', 'published')
OBSTACLE_FIELDS = ('x', 'y', 'z', 'vx', 'vy', 'vz', 'radius', 'id')


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str          # ROS 2 type name, e.g. 'sensor_msgs/msg/JointState'
    qos: QosSpec
    publisher: str     # node that publishes it
    description: str   # content, units, frame


TOPICS: tuple[TopicInfo, ...] = (
    TopicInfo(TOPIC_CLOCK, 'rosgraph_msgs/msg/Clock', QOS_LATEST, 'ffsm_sim', 'simulation time (lockstep only)'),
    TopicInfo(TOPIC_JOINT_STATES, 'sensor_msgs/msg/JointState', QOS_STATE, 'ffsm_sim',
              'joint position [rad], velocity [rad/s], applied effort [N m]'),
    TopicInfo(TOPIC_BASE_ODOM, 'nav_msgs/msg/Odometry', QOS_STATE, 'ffsm_sim',
              'base pose in world [m, quaternion], twist in base_link [m/s, rad/s]'),
    TopicInfo(TOPIC_EE_POSE, 'geometry_msgs/msg/PoseStamped', QOS_STATE, 'ffsm_sim', 'end-effector pose in world [m]'),
    TopicInfo(TOPIC_SIM_MARKERS, 'visualization_msgs/msg/MarkerArray', QOS_LATEST, 'ffsm_sim', 'base and link shapes'),
    TopicInfo(TOPIC_TORQUE_CMD, 'sensor_msgs/msg/JointState', QOS_STATE, 'ffsm_nmpc',
              'joint torque command in effort [N m]; stamp = stamp of the state it answers'),
    TopicInfo(TOPIC_LEADER_POSE, 'geometry_msgs/msg/PoseStamped', QOS_STATE, 'virtual_leader',
              'current reference position in world [m]'),
    TopicInfo(TOPIC_LEADER_PREVIEW, 'nav_msgs/msg/Path', QOS_LATEST, 'virtual_leader',
              'future reference positions in world [m], each stamped with its time'),
    TopicInfo(TOPIC_LEADER_TRUTH, 'std_msgs/msg/Float64MultiArray', QOS_LOG, 'virtual_leader',
              'evaluation only: ' + ','.join(GROUND_TRUTH_FIELDS)),
    TopicInfo(TOPIC_OBSTACLES, 'sensor_msgs/msg/PointCloud2', QOS_STATE, 'obstacle_node',
              'one point per obstacle: ' + ' '.join(OBSTACLE_FIELDS) + ' [m, m/s] in world'),
    TopicInfo(TOPIC_OBSTACLE_MARKERS, 'visualization_msgs/msg/MarkerArray', QOS_LATEST, 'obstacle_node',
              'one sphere per obstacle'),
    TopicInfo(TOPIC_PREDICTED_PATH, 'nav_msgs/msg/Path', QOS_LATEST, 'ffsm_nmpc', 'predicted EE path in world [m]'),
    TopicInfo(TOPIC_STEP_INFO, 'std_msgs/msg/Float64MultiArray', QOS_LOG, 'ffsm_nmpc',
              'per-step solver record, labelled fields'),
    TopicInfo(TOPIC_START, 'std_msgs/msg/Empty', QOS_START, 'ffsm run',
              'lockstep start signal: the simulator holds tick 0 until it arrives (latched)'),
    TopicInfo(TOPIC_START_AT, 'std_msgs/msg/Header', QOS_START, 'ffsm run',
              'realtime common start: header.stamp = the wall instant every node starts at (latched)'),
    TopicInfo(TOPIC_DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', QOS_STATE, 'every node',
              'status and rejection counters, 1 Hz'),
)


def joint_names(n: int) -> list[str]:
    """``['joint1', ..., 'jointN']``."""
    return [f'joint{i + 1}' for i in range(n)]


def qos(spec: QosSpec):
    """The rclpy ``QoSProfile`` for ``spec`` (imports rclpy lazily)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == 'transient_local'
                    else DurabilityPolicy.VOLATILE))
