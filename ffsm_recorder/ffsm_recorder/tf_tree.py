"""The FFSM's TF tree and URDF, for tools (Foxglove, RViz, tf2): pure, no rclpy.

Frames (REP-103 / REP-105; z out of the plane)::

    world -> base_link -> link1 -> link2 -> ... -> link<n> -> ee

- ``world -> base_link``: the base CoM ``(x0, y0)`` and attitude ``psi0`` (``/ffsm/base_odom``).
- ``base_link -> link1``: joint 1 at ``model.mount`` in the base frame, rotated by ``theta_1``;
  ``link<i>`` has its origin at joint i and its x axis along the link.
- ``link<i> -> link<i+1>``: ``(L_i, 0)`` with ``L_i = a_i + b_i``, rotated by ``theta_{i+1}``.
- ``link<n> -> ee``: ``(L_n, 0)``, no rotation: the end effector at the tip of the last link.

Composing the chain gives exactly ``ffsm_model.model.joint_positions`` (a test checks it). The
recorder writes one ``tf2_msgs/msg/TFMessage`` with the whole chain to ``/tf`` for every simulator
state (JointState + Odometry of the same stamp, :class:`TfFromStates`), stamped with the state's
time. tf2_msgs has no PyPI wheel, so the message is serialized with the rosbags typestore (ROS 2
Jazzy definitions), which also gives the bag its full schema text. :func:`urdf` describes the same
chain as a URDF (revolute joints about z, a floating base), with the link names of the tree.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np

from ffsm_model.model import FfsmModel

__all__ = ['TF_TOPIC', 'DESCRIPTION_TOPIC', 'TF_TYPE', 'WORLD_FRAME', 'BASE_FRAME', 'EE_FRAME', 'frame_names', 'transforms',
           'compose', 'tf_message_cdr', 'TfFromStates', 'urdf', 'typestore']

TF_TOPIC = '/tf'
DESCRIPTION_TOPIC = '/robot_description'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
WORLD_FRAME, BASE_FRAME, EE_FRAME = 'world', 'base_link', 'ee'
JOINT_STATES_TYPE = 'sensor_msgs/msg/JointState'
ODOM_TYPE = 'nav_msgs/msg/Odometry'

Transform = tuple[str, str, tuple[float, float, float], tuple[float, float, float, float]]


def frame_names(n: int) -> list[str]:
    """``['world', 'base_link', 'link1', ..., 'link<n>', 'ee']``."""
    return [WORLD_FRAME, BASE_FRAME] + [f'link{i + 1}' for i in range(n)] + [EE_FRAME]


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def transforms(model: FfsmModel, base: Sequence[float], theta: Sequence[float]) -> list[Transform]:
    """The chain for base pose ``(x0, y0, psi0)`` [m, m, rad] and joint angles ``theta`` [rad]:
    ``[(parent, child, (x, y, z) [m], (qx, qy, qz, qw)), ...]`` from world to ee."""
    theta = [float(t) for t in theta]
    if len(theta) != model.n:
        raise ValueError(f'theta has {len(theta)} values, the model has {model.n} joints')
    names = frame_names(model.n)
    x0, y0, psi0 = (float(v) for v in base)
    out: list[Transform] = [(names[0], names[1], (x0, y0, 0.0), _yaw_quat(psi0))]
    mount = (float(model.mount[0]), float(model.mount[1]), 0.0)
    out.append((names[1], names[2], mount, _yaw_quat(theta[0])))
    for i, link in enumerate(model.links):
        step = (float(link.a + link.b), 0.0, 0.0)
        rot = _yaw_quat(theta[i + 1]) if i + 1 < model.n else (0.0, 0.0, 0.0, 1.0)
        out.append((names[i + 2], names[i + 3], step, rot))
    return out


def compose(chain: Iterable[Transform]) -> dict[str, tuple[float, float, float]]:
    """Planar composition of a chain from its root: frame -> (x, y, yaw) in the root frame."""
    pose: dict[str, tuple[float, float, float]] = {}
    for parent, child, (tx, ty, _), (_, _, qz, qw) in chain:
        px, py, pyaw = pose.get(parent, (0.0, 0.0, 0.0))
        c, s = math.cos(pyaw), math.sin(pyaw)
        pose[child] = (px + c * tx - s * ty, py + s * tx + c * ty, pyaw + 2.0 * math.atan2(qz, qw))
    return pose


_TYPESTORE: Any = None


def typestore() -> Any:
    """The rosbags ROS 2 Jazzy typestore (cached)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def tf_message_cdr(stamp_ns: int, chain: Sequence[Transform]) -> bytes:
    """One ``tf2_msgs/msg/TFMessage`` holding ``chain``, all stamped ``stamp_ns``, as CDR bytes."""
    ts = typestore()
    Time = ts.types['builtin_interfaces/msg/Time']
    Header = ts.types['std_msgs/msg/Header']
    Vector3 = ts.types['geometry_msgs/msg/Vector3']
    Quaternion = ts.types['geometry_msgs/msg/Quaternion']
    Tf = ts.types['geometry_msgs/msg/Transform']
    TfStamped = ts.types['geometry_msgs/msg/TransformStamped']
    TFMessage = ts.types[TF_TYPE]
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = Time(sec=sec, nanosec=nsec)
    items = [TfStamped(header=Header(stamp=stamp, frame_id=parent), child_frame_id=child,
                       transform=Tf(translation=Vector3(x=t[0], y=t[1], z=t[2]),
                                    rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
             for parent, child, t, q in chain]
    return bytes(ts.serialize_cdr(TFMessage(transforms=items), TF_TYPE))


class TfFromStates:
    """Pairs the simulator's JointState and Odometry (CDR, as recorded) by header stamp and returns
    the ``/tf`` message of each complete pair (one per tick). Malformed or NaN input is counted in
    ``rejected`` and yields nothing; an Odometry without a JointState of its stamp (or the reverse)
    waits, at most ``keep`` stamps."""

    def __init__(self, model: FfsmModel, keep: int = 50) -> None:
        self.model = model
        self.keep = int(keep)
        self._js: dict[int, list[float]] = {}
        self._odom: dict[int, tuple[float, float, float]] = {}
        self.rejected = 0
        self.published = 0

    @staticmethod
    def _stamp(header: Any) -> int:
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

    def joint_states(self, data: bytes) -> bytes | None:
        try:
            msg = typestore().deserialize_cdr(data, JOINT_STATES_TYPE)
            pos = [float(v) for v in msg.position]
            stamp = self._stamp(msg.header)
        except Exception:  # noqa: BLE001 - any decoding error: counted, skipped
            self.rejected += 1
            return None
        if len(pos) != self.model.n or not np.all(np.isfinite(pos)):
            self.rejected += 1
            return None
        self._js[stamp] = pos
        return self._match(stamp)

    def odometry(self, data: bytes) -> bytes | None:
        try:
            msg = typestore().deserialize_cdr(data, ODOM_TYPE)
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            base = (float(p.x), float(p.y), 2.0 * math.atan2(float(o.z), float(o.w)))
            stamp = self._stamp(msg.header)
        except Exception:  # noqa: BLE001
            self.rejected += 1
            return None
        if not np.all(np.isfinite(base)):
            self.rejected += 1
            return None
        self._odom[stamp] = base
        return self._match(stamp)

    def _match(self, stamp: int) -> bytes | None:
        if stamp in self._js and stamp in self._odom:
            theta, base = self._js.pop(stamp), self._odom.pop(stamp)
            for pending in (self._js, self._odom):        # older unmatched stamps will not match now
                for k in [k for k in pending if k < stamp]:
                    del pending[k]
            self.published += 1
            return tf_message_cdr(stamp, transforms(self.model, base, theta))
        for pending in (self._js, self._odom):
            while len(pending) > self.keep:
                del pending[min(pending)]
        return None


def urdf(model: FfsmModel, name: str = 'ffsm') -> str:
    """A URDF of the FFSM: ``base_link`` (a box of ``base_size``, mass m0, inertia I0 about z), one
    revolute joint about z per link (``joint1..n``, continuous: the model has no joint stops), the
    links as thin boxes with their mass and CoM inertia, and a fixed ``ee`` frame at the tip. The base
    floats: ``world -> base_link`` comes from TF (``/ffsm/base_odom``), not from the URDF."""
    def f(x: float) -> str:
        return repr(float(x))

    w, h = (float(v) for v in model.base_size)
    thick = 0.05
    lines = ['<?xml version="1.0"?>',
             '<!-- generated by ffsm_recorder.tf_tree.urdf from the model; frames as in /tf; planar: only izz matters -->',
             f'<robot name="{name}">',
             '  <material name="base"><color rgba="0.55 0.6 0.7 1"/></material>',
             '  <material name="link"><color rgba="0.95 0.6 0.1 1"/></material>',
             '  <link name="base_link">',
             f'    <visual><geometry><box size="{f(w)} {f(h)} {f(thick)}"/></geometry>'
             '<material name="base"/></visual>',
             f'    <inertial><mass value="{f(model.m0)}"/>'
             f'<inertia ixx="{f(model.I0)}" ixy="0" ixz="0" iyy="{f(model.I0)}" iyz="0" izz="{f(model.I0)}"/>'
             '</inertial>',
             '  </link>']
    parent, origin = 'base_link', (float(model.mount[0]), float(model.mount[1]))
    for i, link in enumerate(model.links):
        child = f'link{i + 1}'
        length = float(link.a + link.b)
        lines += [f'  <joint name="joint{i + 1}" type="continuous">',
                  f'    <parent link="{parent}"/><child link="{child}"/>',
                  f'    <origin xyz="{f(origin[0])} {f(origin[1])} 0" rpy="0 0 0"/><axis xyz="0 0 1"/>',
                  '  </joint>',
                  f'  <link name="{child}">',
                  f'    <visual><origin xyz="{f(length / 2)} 0 0" rpy="0 0 0"/>'
                  f'<geometry><box size="{f(length)} {f(thick)} {f(thick)}"/></geometry>'
                  '<material name="link"/></visual>',
                  f'    <inertial><origin xyz="{f(link.a)} 0 0" rpy="0 0 0"/><mass value="{f(link.m)}"/>'
                  f'<inertia ixx="{f(link.I)}" ixy="0" ixz="0" iyy="{f(link.I)}" iyz="0" izz="{f(link.I)}"/>'
                  '</inertial>',
                  '  </link>']
        parent, origin = child, (length, 0.0)
    lines += ['  <joint name="ee_joint" type="fixed">',
              f'    <parent link="{parent}"/><child link="ee"/>',
              f'    <origin xyz="{f(origin[0])} 0 0" rpy="0 0 0"/>',
              '  </joint>',
              '  <link name="ee"/>',
              '</robot>', '']
    return '\n'.join(lines)
