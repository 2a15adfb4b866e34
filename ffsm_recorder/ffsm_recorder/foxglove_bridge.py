"""Live view: serve the graph's topics over the Foxglove WebSocket protocol (``foxglove-sdk``).

    ffsm_foxglove_bridge [--host 127.0.0.1] [--port 8765] [--ros-args ...]
    ./ffsm run paper --out runs/p --foxglove [PORT]       # the same bridge, one more process of the graph

Open Foxglove, "Open connection" -> ``ws://127.0.0.1:8765``, and import the layout
``ffsm_graph/foxglove/ffsm_layout.json`` (installed to ``share/ffsm_graph/foxglove/``).

A ROS node of its own (not part of any node of the graph): it discovers the topics every
``discovery_period_s`` like the recorder, subscribes with ``raw=True`` (reliable when every publisher
is, else best effort) and forwards the CDR bytes unchanged on one Foxglove channel per topic
(``message_encoding: cdr``, schema ``ros2msg`` with the full definition text from the rosbags typestore,
the same text the bag carries), stamped with the receive time. It adds:

- ``/tf`` (``tf2_msgs/msg/TFMessage``): the chain world -> base_link -> link_i -> ee of every simulator
  state (``ffsm_recorder.tf_tree``, as the recorder writes it), with the model of its ``model_*`` / ``link_*``
  parameters;
- ``/robot_description`` (``std_msgs/msg/String``): the URDF of that model, sent again each time a
  client subscribes to it (a latched topic, as robot_state_publisher's).

Only this module imports foxglove; the CDR bytes are not decoded except for the two TF inputs.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any, Sequence

from ffsm_model.model_params import MODEL_SPECS, model_from_params
from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_recorder.tf_tree import DESCRIPTION_TOPIC
from ffsm_interfaces.entry import split_ros_args
from ffsm_model.errors import ConfigError

__all__ = ['BRIDGE_SPECS', 'NODE_NAME', 'Bridge', 'main']

NODE_NAME = 'ffsm_foxglove_bridge'

BRIDGE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('host', 'str', '127.0.0.1', 'address the WebSocket server binds to (0.0.0.0: every interface)'),
    ParamSpec('port', 'int', 8765, 'WebSocket port (0: any free port, printed at start)', min=0, max=65535),
    ParamSpec('exclude', 'str_list', ['/parameter_events', '/rosout'], 'topics not forwarded [names]'),
    ParamSpec('discovery_period_s', 'float', 0.25, 'period of the topic discovery [s]', min=0.0, exclusive_min=True),
    ParamSpec('tf', 'bool', True, 'serve /tf computed from /ffsm/joint_states + /ffsm/base_odom [on/off]'),
) + MODEL_SPECS


class Bridge:
    """The Foxglove side (no rclpy): channels by topic, /tf, /robot_description."""

    def __init__(self, values: dict[str, Any]) -> None:
        import foxglove
        import foxglove.websocket

        from ffsm_recorder.tf_tree import TF_TOPIC, TF_TYPE, TfFromStates, typestore, urdf
        self._fox = foxglove
        self.ctx = foxglove.Context()
        self.model = model_from_params(values)
        self._ts = typestore()
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        bridge = self

        class _Listener(foxglove.websocket.ServerListener):   # the protocol's no-op defaults for the rest
            def on_subscribe(self, client: Any, channel: Any) -> None:
                if channel.topic == DESCRIPTION_TOPIC:     # latched: every new subscriber gets the URDF
                    threading.Timer(0.05, bridge._send_description).start()

        self.server = foxglove.start_server(name='ffsm-nmpc', host=values['host'], port=int(values['port']),
                                            context=self.ctx, server_listener=_Listener())
        self.forwarded: dict[str, int] = {}
        self._tf = TfFromStates(self.model) if values['tf'] else None
        self._tf_topic, self._tf_type = TF_TOPIC, TF_TYPE
        if self._tf is not None:
            self.channel(TF_TOPIC, TF_TYPE)
        desc = self.channel(DESCRIPTION_TOPIC, 'std_msgs/msg/String')
        msg = self._ts.types['std_msgs/msg/String'](data=urdf(self.model))
        self._description = bytes(self._ts.serialize_cdr(msg, 'std_msgs/msg/String'))
        self._desc_channel = desc

    def _send_description(self) -> None:
        self._desc_channel.log(self._description, log_time=time.time_ns())

    @property
    def port(self) -> int:
        return int(self.server.port)

    def channel(self, topic: str, msgtype: str) -> Any:
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                msgdef, _ = self._ts.generate_msgdef(msgtype, ros_version=2)
                schema = self._fox.Schema(name=msgtype, encoding='ros2msg', data=msgdef.encode())
                ch = self._fox.Channel(topic, schema=schema, message_encoding='cdr', context=self.ctx)
                self._channels[topic] = ch
            return ch

    def knows(self, msgtype: str) -> bool:
        return msgtype in self._ts.fielddefs

    def forward(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        self._channels[topic].log(data, log_time=now)
        self.forwarded[topic] = self.forwarded.get(topic, 0) + 1
        if self._tf is None:
            return
        from ffsm_interfaces import topics as T
        out = None
        if topic == T.TOPIC_JOINT_STATES:
            out = self._tf.joint_states(data)
        elif topic == T.TOPIC_BASE_ODOM:
            out = self._tf.odometry(data)
        if out is not None:
            self._channels[self._tf_topic].log(out, log_time=now)
            self.forwarded[self._tf_topic] = self.forwarded.get(self._tf_topic, 0) + 1

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001 - already stopped
            pass


def _ros_values(node: Any, cli: dict[str, Any]) -> dict[str, Any]:
    import dataclasses

    from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides
    specs = [dataclasses.replace(sp, default=cli.get(sp.name, sp.default)) for sp in BRIDGE_SPECS]
    values = declare_and_get(node, specs)
    reject_unknown_overrides(node)
    return values


def run(ros_args: Sequence[str], cli: dict[str, Any]) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from ffsm_recorder.recorder import _message_class

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    rclpy.init(args=[NODE_NAME, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME, start_parameter_services=False)
    try:
        values = _ros_values(node, cli)
        bridge = Bridge(values)
    except (ConfigError, OSError, RuntimeError) as exc:
        print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    log = node.get_logger()
    print(f'{NODE_NAME}: serving ws://{values["host"]}:{bridge.port} (Foxglove WebSocket protocol)',
          file=sys.stderr, flush=True)
    exclude = set(values['exclude']) | {bridge._tf_topic, DESCRIPTION_TOPIC}
    subs: dict[str, Any] = {}

    def discover() -> None:
        for topic, types in node.get_topic_names_and_types():
            if topic in subs or topic in exclude or len(types) != 1 or not bridge.knows(types[0]):
                continue
            pubs = node.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            try:
                msg_class = _message_class(types[0])
            except (ImportError, AttributeError, ValueError):
                exclude.add(topic)
                continue
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
            bridge.channel(topic, types[0])
            subs[topic] = node.create_subscription(msg_class, topic, lambda data, t=topic: bridge.forward(t, data),
                                                   qos, raw=True)
            log.info(f'serving {topic} [{types[0]}]')

    node.create_timer(values['discovery_period_s'], discover)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    finally:
        bridge.close()
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    total = sum(bridge.forwarded.values())
    print(f'{NODE_NAME}: stopped; forwarded {total} message(s) on {len(bridge.forwarded)} topic(s)', file=sys.stderr)
    return 0


def main(args: Sequence[str] | None = None) -> int:
    argv, ros_args = split_ros_args(list(sys.argv[1:] if args is None else args))
    ap = argparse.ArgumentParser(prog='ffsm_foxglove_bridge', description=__doc__.split('\n')[0])
    ap.add_argument('--host', default=None, help='bind address (default 127.0.0.1)')
    ap.add_argument('--port', type=int, default=None, help='WebSocket port (default 8765; 0 = any free port)')
    ns = ap.parse_args(argv)
    cli = {k: v for k, v in vars(ns).items() if v is not None}
    try:
        validate_params(BRIDGE_SPECS, cli, allow_unknown=False)
    except ConfigError as exc:
        print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
        return 2
    return run(ros_args, cli)


if __name__ == '__main__':
    sys.exit(main())
