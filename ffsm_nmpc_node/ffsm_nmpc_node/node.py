"""The controller node ``ffsm_nmpc`` (console script ``ffsm_nmpc_node``): a thin adapter around
``ffsm_nmpc_node.mpc.NmpcController`` (+ ``ReferenceTracker``, ``ObstacleTracker``).

Topics (names and QoS from ``ffsm_interfaces.topics``, encodings in docs/ARCHITECTURE.md):

- subscribes ``/ffsm/joint_states`` (theta, theta_dot), ``/ffsm/base_odom`` (x0, y0, psi0 and the
  base twist), ``/leader/pose``, ``/leader/preview``, ``/obstacles/states``. Never
  ``/leader/ground_truth`` (evaluation only).
- publishes ``/ffsm/torque_cmd`` (JointState: names ``joint1..N`` + effort [N m], ``header.stamp`` =
  stamp of the state it answers: the simulator's lockstep handshake), ``/nmpc/predicted_path``
  (EE over the horizon, world), ``/nmpc/step_info`` (one labelled row per step, labels
  ``mpc.step_info_labels``), ``/diagnostics`` (1 Hz wall clock, and at once when the level changes).

Event-driven in both modes: each new joint state (deduplicated by stamp) is one control step. The
callbacks only check and store; the step runs in the spin loop of :func:`main`, after draining the
callbacks that are already pending (``spin_once(timeout_sec=0)``), so the leader and obstacle
messages of the same lockstep tick are in before the step. The state is paired with the base
odometry of the same stamp (``odom_stamp_tolerance_s``); until a valid odometry has arrived the node
waits (no command; counted as ``waiting_for_odom``). The state stamp is "now" for the CF detection.

The policy is in pure modules, tested without DDS: the checks of one message in
``ffsm_nmpc_node.inputs``, what an admitted message changes (ordering, odometry pairing, the
lockstep tick inputs, the startup hold) in ``ffsm_nmpc_node.pairing``. This file subscribes,
converts, asks them and calls the controller.

Bad input (docs/controller_node.md): every message is checked (NaN/Inf, lengths, joint names
reordered by name or rejected when missing/unknown, huge values, stamps in the future / out of
order / stale, frame ids, empty or overlong paths) and rejected with a counter
``rejected_<topic>_<reason>``; an exception in a step is caught and counted (zero torque is sent).
The torque command is checked once more here: finite (else zero, ``torque_non_finite``) and within
``tau_max`` (else clamped, ``torque_clamped_node``).

Admission (issue 15, ``ffsm_interfaces.admission``): every input, rclpy's own ``/clock`` subscription
included, is accepted only from its entitled node (``input_publishers``; others are dropped before
any check, ``rejected_<topic>_foreign_publisher`` / ``_unknown_publisher``; parameter
``allow_foreign_publishers``). Stamps are judged against this node's own clock, also before the first
``/clock`` (sim time 0 then): beyond ``future_tolerance_s`` ahead is ``future_stamp``. A rejected
message changes nothing else: the lockstep input watermarks move only on admitted messages, and in
sim time a joint state stamped after the node's clock is not stepped on until the clock reaches it
(a state that is due supersedes it), so no message can move the controller's time ahead.

Pairing by stamp (lockstep, issue 16): the leader and the obstacle node publish the inputs of tick
k+1 ahead, on ``/clock`` t_k. A checked input stamped after this node's clock is held and applied just
before the step on the first state stamped at or after it, so the step on state t_k sees exactly the
inputs stamped <= t_k (counted ``deferred_dropped`` if more than 64 are held).

A repeated joint state (the simulator's lockstep resend) re-publishes the command already computed
for that stamp. If the ROS clock jumps back (a restarted simulator in lockstep), the node forgets its
plan, references and obstacles and starts over (``time_resets``).
"""
from __future__ import annotations

import math
import struct
import sys
import time
from collections import deque
from functools import partial
from typing import Any

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray

from ffsm_interfaces import topics as tp
from ffsm_interfaces.cdr import decode_path_cdr, joint_state_cdr, labelled_row_cdr, path_cdr  # noqa: F401 (decode_path_cdr: re-exported)
from ffsm_interfaces.deferred import DeferredReport
from ffsm_interfaces.convert import (InvalidMessage, cloud_to_obstacles, diagnostic_array, joint_state_arrays,
                                     odometry_to_base, stamp_to_ns)
from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides
from ffsm_interfaces.admission import PUBLISHER_REASONS, PUBLISHER_SPECS
from ffsm_interfaces.spin import TakeLoop, freeze_heap, input_key, install_gate
from ffsm_interfaces.step_info import step_info_labels
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node.inputs import (checked_command, clock_went_back, is_due, joint_state_reason,
                                    leader_pose_reason, obstacles_reason, odometry_reason, preview_reason)
from ffsm_nmpc_node.mpc import NmpcController, step_info_row, warm_up_steps
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.pairing import OdomBuffer, StartupHold, StateSlot, TickInputs
from ffsm_nmpc_node.params import NODE_PARAMS, REJECT_REASONS, NodeConfig, node_config
from ffsm_nmpc_node.reference import ReferenceTracker, end_effector_state

__all__ = ['NmpcNode', 'main', 'NODE_NAME', 'decode_path_cdr']

NODE_NAME = 'ffsm_nmpc'
DIAG_MAX_DEFER_S = 0.1       # [s] the longest /diagnostics waits for a quiet point (a stalled graph)
PREVIEW_QOS = tp.QosSpec(tp.QOS_LATEST.reliability, tp.QOS_LATEST.durability, 100)
_ERROR_COUNTERS = ('step_exceptions', 'torque_non_finite')


class NmpcNode(Node):
    """The controller as a ROS node. Raises ``ConfigError`` (naming the parameter) from the constructor."""

    def __init__(self, node_name: str = NODE_NAME, diagnostics_timer: bool = True, **kwargs: Any) -> None:
        """``diagnostics_timer``: publish ``/diagnostics`` from an rclpy timer (the node embedded in
        an executor); False when the spin loop calls :meth:`diagnostics_tick` itself (:func:`main`)."""
        super().__init__(node_name, **kwargs)
        self._param_values = declare_and_get(self, NODE_PARAMS, on_change=self._on_param_change)
        self.cfg: NodeConfig = node_config(self._param_values)
        self._pending_cfg: NodeConfig | None = None
        cfg = self.cfg
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.n = cfg.n
        self.joint_names = tp.joint_names(cfg.n)
        self.labels = step_info_labels(cfg.n)
        self.ctrl = NmpcController(cfg.model, cfg.nmpc)
        warm_up_steps(cfg.model, cfg.nmpc)           # first-call costs now, not in the first step
        self._horizon_offsets = cfg.nmpc.h * np.arange(1, cfg.nmpc.Np + 1)
        self._new_run()
        self.counters: dict[str, int] = {
            'steps': 0, 'duplicate_states': 0, 'states_superseded': 0, 'states_without_odom': 0,
            'waiting_for_odom': 0, 'time_resets': 0, 'step_exceptions': 0, 'torque_non_finite': 0,
            'torque_clamped_node': 0, 'brake_steps': 0, 'callback_exceptions': 0,
            'lockstep_input_waits': 0, 'lockstep_inputs_missing': 0, 'startup_holds': 0,
            'parameter_changes': 0, 'deferred_dropped': 0}
        self._startup = StartupHold()
        for topic, reasons in REJECT_REASONS.items():
            for r in reasons:
                self.counters[f'rejected_{topic}_{r}'] = 0
        self._reported = dict(self.counters)
        self._level = DiagnosticStatus.OK
        self._timing = {'step_ms': deque(maxlen=1000), 'solve_ms': deque(maxlen=1000),
                        'ctrl_ms': deque(maxlen=1000), 'drain_ms': deque(maxlen=1000)}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_exc_log = -math.inf
        self._path_count = 0
        # the step_info row and the command are published serialized (ffsm_interfaces.cdr: the bytes of
        # make_labelled_row / joint_state_msg, without the Python messages)
        self._info_label = ','.join(self.labels)
        self._next_diag = time.monotonic() + cfg.diagnostics_period_s
        # /diagnostics (~0.4 ms) goes out right after a step's command, not at a random phase of the
        # period (ffsm_interfaces.deferred); at the latest 0.1 s after it is due (no states coming)
        self._diag = DeferredReport(DIAG_MAX_DEFER_S)
        self.last_step_mono = -math.inf      # monotonic end of the last step [s]

        self.pub_cmd = self.create_publisher(JointState, tp.TOPIC_TORQUE_CMD, tp.qos(tp.QOS_STATE))
        self.pub_path = self.create_publisher(Path, tp.TOPIC_PREDICTED_PATH, tp.qos(tp.QOS_LATEST))
        self.pub_info = self.create_publisher(Float64MultiArray, tp.TOPIC_STEP_INFO, tp.qos(tp.QOS_LOG))
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, tp.qos(tp.QOS_STATE))
        # inputs of a tick first, the trigger last: within one wait set the executor serves
        # subscriptions in creation order
        self._input_subs = {}
        self._input_subs['leader_pose'] = self.create_subscription(
            PoseStamped, tp.TOPIC_LEADER_POSE, self._on_leader_pose, tp.qos(tp.QOS_STATE))
        # raw: decoded by decode_path_cdr (the Python message of a 20-pose Path costs ~1.2 ms)
        # depth 100 here (the leader keeps 1): a burst of other publishers' previews, refused after the
        # take, cannot evict the leader's newest one from the queue before it is taken (issue 15)
        self._input_subs['leader_preview'] = self.create_subscription(
            Path, tp.TOPIC_LEADER_PREVIEW, self._on_leader_preview, tp.qos(PREVIEW_QOS), raw=True)
        self._input_subs['obstacles'] = self.create_subscription(
            PointCloud2, tp.TOPIC_OBSTACLES, self._on_obstacles, tp.qos(tp.QOS_STATE))
        self._started_mono = time.monotonic()
        self.create_subscription(Odometry, tp.TOPIC_BASE_ODOM, self._on_odom, tp.qos(tp.QOS_STATE))
        self.create_subscription(JointState, tp.TOPIC_JOINT_STATES, self._on_joint_state, tp.qos(tp.QOS_STATE))
        # publisher identity of every input, /clock included (dropped before the callbacks; the
        # node's own loop, main's TakeLoop, always checks)
        self._gate = install_gate(self, declare_and_get(self, PUBLISHER_SPECS), self._on_refused,
                                  unchecked_loop='')
        reject_unknown_overrides(self)
        for sub in self.subscriptions:
            if self._gate.guards(sub.topic_name):
                for r in PUBLISHER_REASONS:
                    self.counters[f'rejected_{input_key(sub.topic_name)}_{r}'] = 0
        self._reported = dict(self.counters)
        if diagnostics_timer:
            self.create_timer(cfg.diagnostics_period_s, self._publish_diagnostics, clock=self._steady)
        c = cfg.nmpc
        self.get_logger().info(
            f'{"lockstep (sim time)" if self.use_sim_time else "realtime"}: n={cfg.n}, h={c.h} s, '
            f'Np={c.Np}, Nc={c.Nc}, tau_max={cfg.tau_max.tolist()} N m, predictor={c.predictor}, '
            f'max_obstacles={c.max_obstacles}, base velocity from {cfg.base_velocity_source}')

    # ------------------------------------------------------------------------- live parameters
    def _on_param_change(self, changes: dict[str, Any]) -> None:
        """``set_parameters`` of live parameters (already validated one by one): the whole
        configuration is re-validated (cross-checks such as d_uf < d_sr < d_if raise ConfigError,
        which refuses the change) and applied before the next step."""
        values = {**self._param_values, **changes}
        new = node_config(values)
        self._param_values = values
        self._pending_cfg = new

    def _apply_pending_config(self) -> None:
        new, self._pending_cfg = self._pending_cfg, None
        changed = self.ctrl.reconfigure(new.nmpc)
        self.ref.reconfigure(new.nmpc)
        self.obst.config = new.nmpc
        self.cfg = new
        self.counters['parameter_changes'] += 1
        self.get_logger().info(f'parameters applied at the next step: '
                               f'{", ".join(changed) if changed else "(adapter settings)"}')

    # ------------------------------------------------------------------------------ run state
    def _new_run(self) -> None:
        """Fresh references, obstacles, odometry and plan (start, or the clock went back)."""
        c = self.cfg.nmpc
        self.ctrl.reset()
        old = getattr(self, 'ref', None)
        if old is not None:
            old.close()
        # an outage's predictor fit runs ahead on a worker thread (reference.py, "Fit ahead")
        self.ref = ReferenceTracker(c, background=True)
        self.obst = ObstacleTracker(c)
        self._odom = OdomBuffer()
        self._slot = StateSlot()                     # the state waiting for its step, the newest answered
        self._last_cmd: bytes | None = None          # serialized JointState
        self._obst_stamp_ns: int | None = None
        # lockstep: the tick inputs stamped after the clock (held until their step) and the watermarks
        self._ticks = TickInputs(on_drop=partial(self._count, 'deferred_dropped'))
        self._last_info = None

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    _clock_ever = False          # latched: a /clock has arrived (sim time)

    def _clock_started(self) -> bool:
        # latched: after a positive reading, 0 is the /clock of a restarted simulator, not "unset"
        if not self._clock_ever:
            self._clock_ever = not self.use_sim_time or self._now_ns() > 0
        return self._clock_ever

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _reject(self, topic: str, reason: str) -> None:
        self._count(f'rejected_{topic}_{reason}')
        if self._level == DiagnosticStatus.OK:
            self._publish_diagnostics()            # report at once on the change of level

    def _on_refused(self, topic: str, reason: str) -> None:
        self._reject(input_key(topic), reason)

    def _seen(self, stamp_ns: int) -> None:
        """A ROS clock that went back by more than the tolerance, or to 0 (a restarted simulator),
        is a new run (``ffsm_nmpc_node.inputs.clock_went_back``)."""
        now = self._now_ns()
        last = self._slot.answered_ns
        if clock_went_back(now, last, self.cfg.future_tolerance_s, self.use_sim_time,
                           self.use_sim_time and last is not None and self._clock_started()):
            self.counters['time_resets'] += 1
            self.get_logger().warn(f'ROS clock went back ({now * 1e-9:.3f} s < last state '
                                   f'{last * 1e-9:.3f} s): new run, plan and references reset')
            self._new_run()

    # ------------------------------------------------------------------------------ callbacks
    def _on_joint_state(self, msg: JointState) -> None:
        topic = 'joint_states'
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._seen(stamp_ns)
        repeat = self._slot.repeat(stamp_ns)
        if repeat is not None:
            # lockstep resend: of a tick already answered, answer again (idempotent at the sim)
            self.counters['duplicate_states'] += 1
            if repeat == 'answered' and self._last_cmd is not None:
                self.pub_cmd.publish(self._last_cmd)
            return
        if not msg.name:
            return self._reject(topic, 'missing_joint')      # states must name their joints
        try:
            pos, vel, _ = joint_state_arrays(msg, self.joint_names)
        except InvalidMessage as exc:
            return self._reject(topic, exc.reason)
        now = self._now_ns()
        bad = joint_state_reason(stamp_ns, now, pos, vel, self.cfg)
        if bad:
            return self._reject(topic, bad)
        order = self._slot.offer(stamp_ns, pos, vel, now, self.use_sim_time)
        if order == 'stale_stamp':
            return self._reject(topic, order)
        if order == 'superseded':
            self.counters['states_superseded'] += 1

    def _on_odom(self, msg: Odometry) -> None:
        topic = 'base_odom'
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._seen(stamp_ns)
        o = msg.pose.pose.orientation
        quat = np.array([o.x, o.y, o.z, o.w], float)
        try:
            pose, twist = odometry_to_base(msg)
        except InvalidMessage as exc:
            return self._reject(topic, exc.reason)
        bad = (odometry_reason(stamp_ns, self._now_ns(), msg.header.frame_id, msg.child_frame_id, quat, pose,
                               twist, self.cfg)
               or self._odom.add(stamp_ns, pose, twist))
        if bad:
            self._reject(topic, bad)

    def _on_leader_pose(self, msg: PoseStamped) -> None:
        topic = 'leader_pose'
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._seen(stamp_ns)
        xy = np.array([msg.pose.position.x, msg.pose.position.y], float)
        now = self._now_ns()
        bad = leader_pose_reason(stamp_ns, now, msg.header.frame_id, xy, self.cfg)
        if bad:
            return self._reject(topic, bad)
        if not self._ticks.hold(topic, stamp_ns, now, self.use_sim_time,
                                partial(self._apply_pose, stamp_ns, xy)):
            self._apply_pose(stamp_ns, xy)

    def _apply_pose(self, stamp_ns: int, xy: np.ndarray) -> None:
        topic = 'leader_pose'
        t = stamp_ns * 1e-9
        if t == self.ref.newest_stamp:
            return                                            # lockstep resend of the same pose
        if not self.ref.on_pose(t, xy):
            return self._reject(topic, 'out_of_order')
        self._ticks.received(topic, stamp_ns)

    def _on_leader_preview(self, msg: Path | bytes) -> None:
        """The preview, serialized (the subscription is raw) or as a message."""
        topic = 'leader_preview'
        decoded = None
        if isinstance(msg, (bytes, bytearray, memoryview)):
            try:
                decoded = decode_path_cdr(bytes(msg), self.cfg.max_preview_poses)
            except (ValueError, struct.error, UnicodeDecodeError):
                msg = deserialize_message(bytes(msg), Path)    # not plain CDR: rclpy decodes it
        if decoded is not None:
            stamp_ns, header_frame, m, frames, times, xys = decoded
        else:
            stamp_ns, header_frame, m = stamp_to_ns(msg.header.stamp), msg.header.frame_id, len(msg.poses)
            frames, times, xys = None, None, None
            if 0 < m <= self.cfg.max_preview_poses:
                frames = {ps.header.frame_id for ps in msg.poses}
                times = np.array([ps.header.stamp.sec + ps.header.stamp.nanosec * 1e-9 for ps in msg.poses])
                xys = np.array([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses], float)
        self._seen(stamp_ns)
        now = self._now_ns()
        bad = preview_reason(stamp_ns, now, header_frame, m, frames, xys, self.cfg)
        if bad:
            return self._reject(topic, bad)
        if not self._ticks.hold(topic, stamp_ns, now, self.use_sim_time,
                                partial(self._apply_preview, stamp_ns, times, xys)):
            self._apply_preview(stamp_ns, times, xys)

    def _apply_preview(self, stamp_ns: int, times: np.ndarray, xys: np.ndarray) -> None:
        topic = 'leader_preview'
        if not self.ref.on_preview(times, xys):
            return self._reject(topic, 'out_of_order')        # pose stamps not increasing
        self._ticks.received(topic, stamp_ns)

    def _on_obstacles(self, msg: PointCloud2) -> None:
        topic = 'obstacles'
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._seen(stamp_ns)
        try:
            states, _ids = cloud_to_obstacles(msg)
        except InvalidMessage as exc:
            return self._reject(topic, exc.reason)
        now = self._now_ns()
        bad = obstacles_reason(stamp_ns, now, msg.header.frame_id, states, self.cfg)
        if bad:
            return self._reject(topic, bad)
        if not self._ticks.hold(topic, stamp_ns, now, self.use_sim_time,
                                partial(self._apply_obstacles, stamp_ns, states)):
            self._apply_obstacles(stamp_ns, states)

    def _apply_obstacles(self, stamp_ns: int, states: np.ndarray) -> None:
        topic = 'obstacles'
        if self._obst_stamp_ns is not None and stamp_ns <= self._obst_stamp_ns:
            if stamp_ns < self._obst_stamp_ns:
                self._reject(topic, 'out_of_order')
            return
        if self.obst.update(stamp_ns * 1e-9, states):
            self._obst_stamp_ns = stamp_ns
            self._ticks.received(topic, stamp_ns)
        else:
            self._reject(topic, 'non_finite')

    # ------------------------------------------------------------------------------ the step
    def _tick_inputs_matched(self) -> bool:
        return all(self._entitled_matched(s) for s in self._input_subs.values())

    def _entitled_matched(self, sub) -> bool:
        """The subscription has a matched publisher, and (publisher checks on) the graph names the
        entitled node among its publishers: its first messages will not be refused as unknown."""
        if sub.get_publisher_count() == 0:
            return False
        topic = sub.topic_name
        if not self._gate.guards(topic):
            return True
        want = self._gate.entitled[topic]
        return any(i.node_name == want for i in self.get_publishers_info_by_topic(topic))

    def _await_tick_inputs(self, loop: TakeLoop, stamp_ns: int) -> None:
        """Lockstep: wait for the inputs of tick ``stamp_ns`` that are expected and not in yet
        (``TickInputs.missing``), at most ``lockstep_input_wait_s`` wall, so the step never depends
        on how fast DDS delivered them (the simulator released the state only after the leader's
        and the obstacle node's answers for this tick). A source with gaps (lower rate, dropout) is
        not waited for after a gap: a dropout costs one bounded wait at its start."""
        missing = self._ticks.missing(stamp_ns)
        if missing:
            self.counters['lockstep_input_waits'] += 1
            deadline = time.monotonic() + self.cfg.lockstep_input_wait_s
            while not self._ticks.arrived(missing, stamp_ns) and self._slot.pending is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.counters['lockstep_inputs_missing'] += 1
                    break
                if loop.wait(min(left, 0.005)):
                    loop.take_pending(self.cfg.drain_max)
        if self._slot.pending is not None and self._slot.pending[0] == stamp_ns:
            self._ticks.note_step(stamp_ns)

    def service(self, loop: TakeLoop | None = None) -> bool:
        """Run the step for the pending joint state if its odometry is in. Returns True if stepped.
        ``loop`` (the node's ``TakeLoop``) serves the messages already received first (at most
        ``drain_max``), and in lockstep waits for the tick's inputs (:meth:`_await_tick_inputs`)."""
        if self._slot.pending is None:
            return False
        if not is_due(self._slot.pending[0], self._now_ns(), self.use_sim_time):
            return False                             # sim time: wait for the clock to reach it
        if self._startup.hold(self.use_sim_time, self.counters['steps'], self._tick_inputs_matched,
                              time.monotonic() - self._started_mono, self.cfg.lockstep_startup_wait_s):
            self.counters['startup_holds'] = self._startup.holds
            return False
        t0 = time.perf_counter()
        if loop is not None:
            loop.take_pending(self.cfg.drain_max)
            if self.use_sim_time and self.cfg.lockstep_input_wait_s > 0 and self._slot.pending is not None:
                self._await_tick_inputs(loop, self._slot.pending[0])
        slot = self._slot                            # (a clock reset while draining makes a new one)
        if slot.pending is None:
            return False
        drain_ms = 1e3 * (time.perf_counter() - t0)
        stamp_ns, pos, vel = slot.pending
        for apply in self._ticks.release(stamp_ns):
            apply()
        odom, note = self._odom.pair(stamp_ns, self.cfg.odom_stamp_tolerance_s)
        if odom is None:
            if note is not None:
                self.counters[note] += 1
            if note == 'states_without_odom':        # its odometry will never come
                slot.pending = None
            return False
        slot.pending = None
        self._timing['drain_ms'].append(drain_ms)
        t1 = time.perf_counter()
        try:
            self._step(stamp_ns, pos, vel, odom)
        except Exception as exc:                     # never crash: zero torque, counted, logged
            self.counters['step_exceptions'] += 1
            now = time.monotonic()
            if now - self._last_exc_log > 5.0:
                self._last_exc_log = now
                self.get_logger().error(f'control step failed ({type(exc).__name__}: {exc}); zero torque sent')
            self._publish_command(stamp_ns, np.zeros(self.n))
        self._timing['step_ms'].append(1e3 * (time.perf_counter() - t1))
        self.last_step_mono = time.monotonic()
        return True

    def _step(self, stamp_ns: int, theta: np.ndarray, theta_dot: np.ndarray, odom) -> None:
        if self._pending_cfg is not None:
            self._apply_pending_config()
        cfg = self.cfg
        t = stamp_ns * 1e-9
        _, pose, twist = odom
        q = np.concatenate([pose, theta])
        if cfg.base_velocity_source == 'odometry':
            qd = np.concatenate([twist, theta_dot])
        else:
            qd = np.concatenate([fm.base_velocity_single(cfg.model, q, theta_dot), theta_dot])
        times = t + self._horizon_offsets
        R, lam, info = self.ref.horizon(t, times, ee=end_effector_state(cfg.model, q, qd))
        mode = 'brake' if info.degraded else 'track'
        if info.degraded:
            self.counters['brake_steps'] += 1
        res = self.ctrl.step(t, q, qd, R, self.obst.current(t), mode=mode)
        tau = self._publish_command(stamp_ns, res.tau)
        res.tau = tau
        self._last_info = info
        self.counters['steps'] += 1
        self._timing['solve_ms'].append(1e3 * res.solve_time_s)
        self._timing['ctrl_ms'].append(1e3 * res.step_time_s)
        self.pub_info.publish(labelled_row_cdr(self._info_label,
                                               step_info_row(t, res, lam, info.predictor, info.cond_number)))
        if cfg.publish_predicted_path:
            # every predicted_path_every-th step (a 20-pose Path costs ~0.3-0.6 ms to publish)
            self._path_count += 1
            if self._path_count >= cfg.predicted_path_every and np.all(np.isfinite(res.predicted_ee)):
                self._path_count = 0
                self.pub_path.publish(self._path_msg(stamp_ns, res.predicted_ee))

    def _path_msg(self, stamp_ns: int, xy: np.ndarray) -> bytes:
        """The predicted EE path (serialized ``nav_msgs/Path``), stamped ``t + (i+1) h``."""
        h_ns = int(round(self.cfg.nmpc.h * 1e9))
        stamps = [stamp_ns + (i + 1) * h_ns for i in range(len(xy))]
        return path_cdr(stamp_ns, self.cfg.frame_id, stamps, xy)

    def _publish_command(self, stamp_ns: int, tau) -> np.ndarray:
        """Check (``inputs.checked_command``: finite, within tau_max), publish and remember the
        command for ``stamp_ns``."""
        tau, note = checked_command(tau, self.cfg.tau_max)
        if note is not None:
            self.counters[note] += 1
        msg = joint_state_cdr(stamp_ns, self.joint_names, effort=tau)
        self.pub_cmd.publish(msg)
        self._last_cmd = msg
        self._slot.answered_ns = stamp_ns
        return tau

    # ------------------------------------------------------------------------------ diagnostics
    def diagnostics_tick(self, now: float, quiet: bool = False) -> float:
        """``/diagnostics`` at its period (monotonic ``now`` [s]): published at once while no states
        come, else at the next quiet point (``quiet``: a step's command just went out) or
        ``DIAG_MAX_DEFER_S`` after it was due. Returns the seconds to the next report or deadline
        (for the spin loop's wait timeout)."""
        if now >= self._next_diag:
            period = self.cfg.diagnostics_period_s
            self._next_diag = max(self._next_diag + period, now + 0.5 * period)
            if self._diag.request(now, busy=now - self.last_step_mono < DIAG_MAX_DEFER_S):
                self._publish_diagnostics()
        if self._diag.quiet() if quiet else self._diag.overdue(now):
            self._publish_diagnostics()
        return max(0.0, min(self._next_diag - now, self._diag.time_to_overdue(now)))

    def _publish_diagnostics(self) -> None:
        bad = any(self.counters.get(k, 0) != self._reported.get(k, 0) for k in self.counters
                  if k.startswith('rejected_') or k in ('states_without_odom', 'torque_clamped_node'))
        err = any(self.counters[k] != self._reported.get(k, 0) for k in _ERROR_COUNTERS)
        level = DiagnosticStatus.ERROR if err else (DiagnosticStatus.WARN if bad else DiagnosticStatus.OK)
        self._reported = dict(self.counters)
        self._level = level
        message = ('control step failed since the last report' if err else
                   'inputs rejected since the last report' if bad else 'ok')
        vals: dict[str, str] = {'mode': 'lockstep' if self.use_sim_time else 'realtime',
                                'last_state_s': ('' if self._slot.answered_ns is None
                                                 else f'{self._slot.answered_ns * 1e-9:.9f}'),
                                'waiting_for': ('odometry' if not self._odom.ever else '')}
        vals.update({k: str(v) for k, v in self.counters.items()})
        vals.update({f'controller_{k}': str(v) for k, v in self.ctrl.counters.items()})
        info = self._last_info
        vals['cf'] = str(bool(info.cf)) if info is not None else ''
        vals['cf_events'] = str(self.ref.cf_events)
        for key, dq in self._timing.items():
            if dq:
                a = np.fromiter(dq, float)
                vals[f'{key}_mean'] = f'{a.mean():.3f}'
                vals[f'{key}_max'] = f'{a.max():.3f}'
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(), 'ffsm_nmpc',
                                               message, vals, level))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ffsm_nmpc_node``: 0 on a clean stop, 2 on an invalid parameter.

    The spin loop is a ``ffsm_interfaces.spin.TakeLoop``: wait for a message (or the next
    diagnostics / housekeeping instant), take what is pending, then :meth:`NmpcNode.service`."""
    from rclpy.signals import SignalHandlerOptions

    from ffsm_interfaces import stopsignal
    stopsignal.install()        # SIGINT / SIGTERM: a flag the loop checks (clean stop at any moment)
    # the predictor's fit-ahead thread must hand the GIL back within a fraction of a period when
    # the control loop wakes (the default 5 ms switch interval is half of one)
    sys.setswitchinterval(0.0005)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    loop = None
    try:
        try:
            node = NmpcNode(diagnostics_timer=False)
        except ConfigError as exc:
            get_logger(NODE_NAME).error(f'invalid parameter {exc}')
            return 2
        loop = TakeLoop(node)
        # the objects of the start-up (imports, node, controller) move to the permanent generation:
        # the garbage collector no longer walks them in the control loop's collections
        freeze_heap()
        last_log = -math.inf
        while rclpy.ok() and not stopsignal.requested():
            try:
                now = time.monotonic()
                idle = now - node.last_step_mono >= DIAG_MAX_DEFER_S
                if idle:                     # no states coming: housekeeping at its own period
                    loop.housekeeping(now)
                timeout = min(0.05, node.diagnostics_tick(now),
                              loop.time_to_housekeeping(now) if idle else DIAG_MAX_DEFER_S)
                if loop.wait(timeout):       # (a state waiting for its odometry waits here too)
                    loop.take_pending(node.cfg.drain_max)
                if node.service(loop):
                    # the command is out: the quiet part of the period, for the periodic work
                    # (services, timers, 0.25 ms; the report, 0.4 ms) that would delay a state
                    now = time.monotonic()
                    loop.housekeeping(now)
                    node.diagnostics_tick(now, quiet=True)
            except (ValueError, TypeError, OverflowError) as exc:
                # a callback failed, e.g. rclpy's TimeSource on a /clock with a negative time: the
                # message is dropped, counted, and the node keeps running
                node.counters['callback_exceptions'] += 1
                if time.monotonic() - last_log > 5.0:
                    last_log = time.monotonic()
                    node.get_logger().error(f'message dropped, callback failed ({type(exc).__name__}: {exc})')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if loop is not None:
            loop.shutdown()
        if node is not None:
            node.ref.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
