"""The simulator node ``ffsm_sim`` (console script ``ffsm_sim_node``): a thin adapter around
``ffsm_sim.plant.Plant``.

Topics (names and QoS from ``ffsm_interfaces.topics``, encodings in docs/ARCHITECTURE.md):

- subscribes ``/ffsm/torque_cmd`` (``sensor_msgs/JointState``: names ``joint1..N`` + effort [N m];
  ``header.stamp`` = stamp of the state the command answers). JointState rather than the ros2_control
  ``std_msgs/Float64MultiArray``: it carries a header (the stamp is the lockstep handshake and the
  latency measurement) and joint names (a command cannot be silently applied to the wrong joints);
  Float64MultiArray has neither.
- publishes ``/ffsm/joint_states`` (position, velocity, the effort actually applied over the last
  period), ``/ffsm/base_odom`` (pose in world, twist in base_link), ``/ffsm/ee_pose`` (EE position,
  tip-link heading), ``/ffsm/markers``, ``/clock`` (lockstep), ``/diagnostics``.

Modes (docs/sim.md has the user's view):

- ``lockstep`` (the state machine: ``ffsm_sim.lockstep.Lockstep``): tick k has time
  ``t_k = k * T`` (integer ns). Publish ``/clock = t_k``; wait for the inputs in
  ``lockstep_wait_for`` stamped t_k (inputs stamped for a later tick are kept: the leader and the
  obstacle node publish tick k+1 ahead, on ``/clock`` t_k); publish the state stamped t_k; on the
  command stamped t_k integrate one period (zero-order hold), k += 1. If nothing happens for
  ``lockstep_resend_s`` (wall) tick k is re-published (clock, and the state if it was already out).
- ``realtime`` (the policy and the timing statistics: ``ffsm_sim.realtime.Realtime``): a wall-clock
  timer at T; each tick publishes the state stamped with the node clock. The period after a state
  is integrated with the newest accepted command: as soon as the command answering that state
  arrives (``integrated_early``; the state of the next tick is then ready at its start), else at the
  tick with the command held (counted ``missed_periods``); only a held command whose stamp is older
  than ``command_timeout_s`` is replaced by zero torque (counted as ``zero_torque_timeouts``; before
  the first command the torque is zero too, counted ``ticks_before_first_command``). With ``realtime_start_topic`` the first tick waits for the common start
  instant (``ffsm_interfaces.startgate``).

Command checks (``ffsm_sim.params.check_torque_command`` and the stamp checks here): rejected
(counted ``rejected_<reason>``): non_finite, wrong_length, unknown_joint, missing_joint,
stale_stamp, future_stamp; clamped (counted ``clamped_beyond_limits``): efforts beyond ``tau_max``.
A rejected command is dropped and changes nothing (issue 15): in lockstep it does not answer the
tick (the tick waits for a valid command; ``lockstep_resend_s`` re-publishes the state meanwhile),
in realtime the previous command keeps holding until its timeout. Stamps are judged against this
node's own time (the tick it is at, the last state it published), never against other messages.

Publisher identity (``ffsm_interfaces.admission``): every input (``/ffsm/torque_cmd``,
``/leader/ground_truth``, ``/obstacles/states``, the start topic) is accepted only from its entitled
node (``input_publishers``); others are dropped before any check and counted
``rejected_<input>_foreign_publisher`` / ``..._unknown_publisher`` (``allow_foreign_publishers``
turns this off).
"""
from __future__ import annotations

import math
import struct
import sys
import time
from typing import Any

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Empty, Float64MultiArray
from visualization_msgs.msg import MarkerArray

from ffsm_interfaces.deferred import DeferredReport
from ffsm_interfaces import startgate
from ffsm_interfaces import topics as tp
from ffsm_interfaces.cdr import (clock_cdr, decode_labelled_row, header_stamp_ns, joint_state_cdr, odometry_cdr,
                            pose_stamped_cdr)
from ffsm_interfaces.convert import (InvalidMessage, diagnostic_array, labelled_row, labelled_values, ns_to_stamp,
                                     odometry_values, stamp_to_ns, yaw_to_quaternion)
from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides
from ffsm_interfaces.admission import PUBLISHER_REASONS, PUBLISHER_SPECS
from ffsm_interfaces.spin import freeze_heap, input_key, install_gate, spin
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_sim.lockstep import Lockstep
from ffsm_sim.markers import MARKER_IDS, MARKER_NS, markers_cdr, markers_delete_all, markers_msg  # noqa: F401 (re-exported)
from ffsm_sim.params import REJECT_REASONS, SIM_SPECS, SimConfig, check_torque_command, sim_config
from ffsm_sim.plant import Plant
from ffsm_sim.realtime import Realtime

__all__ = ['SimNode', 'main', 'markers_msg', 'markers_delete_all', 'MARKER_NS', 'MARKER_IDS']

NODE_NAME = 'ffsm_sim'
#: realtime: the command latencies [ms] and tick intervals the diagnostics' percentiles are taken over
#: (the newest this many: 100 s at 100 Hz, so a 60 s benchmark run is covered whole)
REALTIME_WINDOW = 10000
_WARN_COUNTERS = frozenset(['rejected_' + r for r in REJECT_REASONS] + ['clamped_beyond_limits',
                                                                        'zero_torque_timeouts'])


class SimNode(Node):
    """The plant as a ROS node. Raises ``ConfigError`` (naming the parameter) from the constructor."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = declare_and_get(self, SIM_SPECS)
        self.cfg: SimConfig = sim_config(values)
        cfg = self.cfg
        self.model = cfg.model
        self.joint_names = tp.joint_names(cfg.n)
        q0 = fm.configuration_at_rest(self.model, cfg.initial_theta, cfg.initial_psi0)
        qd0 = np.concatenate([fm.base_velocity(self.model, q0, cfg.initial_theta_dot), cfg.initial_theta_dot])
        self.plant = Plant(self.model, cfg.dt_substep, cfg.substeps, q0, qd0, kernel=cfg.plant_kernel)
        if self.plant.kernel == 'numba':               # compile / load the JIT before the first tick
            from ffsm_sim import plant_kernel
            plant_kernel.warm_up(self.model)
        self.applied = np.zeros(cfg.n)                 # torque applied over the last period [N m]
        self._pace_origin: float | None = None         # lockstep_max_speed: wall time of t = 0
        self.counters: dict[str, int] = {'commands_accepted': 0, 'clamped_beyond_limits': 0,
                                         'zero_torque_timeouts': 0, 'lockstep_resends': 0}
        for r in REJECT_REASONS:
            self.counters['rejected_' + r] = 0
        self._level = DiagnosticStatus.OK
        self._states_published = 0
        self.start_instant_ns: int | None = None          # realtime, common start: the instant S
        self.start_lag_ms: float | None = None            # first tick - S [ms]
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        self.pub_js = self.create_publisher(JointState, tp.TOPIC_JOINT_STATES, tp.qos(tp.QOS_STATE))
        self.pub_odom = self.create_publisher(Odometry, tp.TOPIC_BASE_ODOM, tp.qos(tp.QOS_STATE))
        self.pub_ee = self.create_publisher(PoseStamped, tp.TOPIC_EE_POSE, tp.qos(tp.QOS_STATE))
        self.pub_markers = self.create_publisher(MarkerArray, tp.TOPIC_SIM_MARKERS, tp.qos(tp.QOS_LATEST))
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, tp.qos(tp.QOS_STATE))
        self.create_subscription(JointState, tp.TOPIC_TORQUE_CMD, self._on_command, tp.qos(tp.QOS_STATE))
        # /diagnostics (~1.1 ms to build) waits for the quiet part of the period (ffsm_interfaces.deferred):
        # realtime, once the tick's command is handled (at the latest two periods on); lockstep, once
        # the state is out and the controller computes (at the latest 0.1 s on)
        self._diag = DeferredReport(2.0 * cfg.control_period_s if cfg.mode == 'realtime' else 0.1)
        self.create_timer(cfg.diagnostics_period_s, self._diagnostics_due, clock=self._steady)

        if cfg.mode == 'lockstep':
            self.pub_clock = self.create_publisher(ClockMsg, tp.TOPIC_CLOCK, tp.qos(tp.QOS_LATEST))
            stop = cfg.lockstep_stop_at_s
            # hold tick 0 until the run is opened (./ffsm run: once the recorder is subscribed)
            self.lockstep = Lockstep(cfg.period_ns, cfg.lockstep_wait_for, cfg.lockstep_resend_s,
                                     round(stop * 1e9) if stop > 0 else 0, started=not cfg.lockstep_start_topic)
            self.counters.update({'lockstep_inputs_ahead': 0, 'lockstep_inputs_awaited': 0})
            # raw: only the tick's time is read from these (ffsm_interfaces.cdr), the Python messages
            # (a PointCloud2 with its PointField objects) are never built
            if 'leader' in cfg.lockstep_wait_for:
                self.create_subscription(Float64MultiArray, tp.TOPIC_LEADER_TRUTH, self._on_leader_truth,
                                         tp.qos(tp.QOS_LOG), raw=True)
            if 'obstacles' in cfg.lockstep_wait_for:
                self.create_subscription(PointCloud2, tp.TOPIC_OBSTACLES, self._on_obstacles,
                                         tp.qos(tp.QOS_STATE), raw=True)
            self.create_timer(min(0.05, cfg.lockstep_resend_s / 4), self._resend_check, clock=self._steady)
            if cfg.lockstep_start_topic:
                self._start_sub = self.create_subscription(Empty, cfg.lockstep_start_topic, self._on_start,
                                                           tp.qos(tp.QOS_START))
            else:
                self._start_tick()
        else:
            self.realtime = Realtime(cfg.n, cfg.control_period_s, cfg.command_timeout_s, REALTIME_WINDOW)
            self.counters.update({'missed_periods': 0, 'late_ticks': 0, 'commands_late': 0,
                                  'integrated_early': 0, 'ticks_before_first_command': 0})
            timer = self.create_timer(cfg.control_period_s, self._realtime_tick, clock=self._steady)
            if cfg.realtime_start_topic:
                # the common start (ffsm_interfaces.startgate): the first state at the instant S
                startgate.install(self, cfg.realtime_start_topic, [timer], self._on_realtime_start,
                                  lambda why: self.get_logger().warn(why))
        # publisher identity of every input (dropped before the callbacks, counted here)
        self._gate = install_gate(self, declare_and_get(self, PUBLISHER_SPECS), self._on_refused)
        reject_unknown_overrides(self)
        for sub in self.subscriptions:
            if self._gate.guards(sub.topic_name):
                for r in PUBLISHER_REASONS:
                    self.counters[f'rejected_{input_key(sub.topic_name)}_{r}'] = 0
        self._warn = _WARN_COUNTERS | {k for k in self.counters if k.endswith(PUBLISHER_REASONS)}
        self._reported: dict[str, int] = dict(self.counters)
        self.get_logger().info(
            f'{cfg.mode} mode, n={cfg.n}, T={cfg.control_period_s} s x {cfg.substeps} RK4 substeps, '
            f'tau_max={cfg.tau_max.tolist()} N m'
            + (f', waiting for {list(cfg.lockstep_wait_for)}' if cfg.mode == 'lockstep' else ''))

    # ------------------------------------------------------------------------------- common
    @property
    def k(self) -> int:
        return self.lockstep.k

    @property
    def t_k_ns(self) -> int:
        return self.lockstep.t_k_ns

    def _publish_state(self, stamp_ns: int) -> None:
        # serialized directly (ffsm_interfaces.cdr: the bytes of joint_state_msg / odometry_msg /
        # pose_stamped_msg, without building the Python messages)
        q, qd = self.plant.state
        n = self.cfg.n
        self.pub_js.publish(joint_state_cdr(stamp_ns, self.joint_names, q[3:], qd[3:], self.applied))
        (x, y), quat, (bx, by), w = odometry_values(q[:3], qd[:3])
        self.pub_odom.publish(odometry_cdr(stamp_ns, tp.WORLD_FRAME, tp.BASE_FRAME, (x, y, 0.0), quat,
                                           (bx, by, 0.0), (0.0, 0.0, w)))
        ee = fm.end_effector_position(self.model, q)
        self.pub_ee.publish(pose_stamped_cdr(stamp_ns, tp.WORLD_FRAME, float(ee[0]), float(ee[1]),
                                             yaw_to_quaternion(float(q[2] + np.sum(q[3:3 + n])))))
        every = self.cfg.markers_every
        if every and self._states_published % every == 0:
            self.pub_markers.publish(markers_cdr(self.model, q, stamp_ns))    # serialized: ~0.14 ms, not ~1 ms
        self._states_published += 1

    def clear_markers(self) -> None:
        """Delete this node's markers (DELETEALL) in every viewer: at shutdown the arm is gone."""
        if not self.cfg.markers_every or not self._states_published:
            return
        try:
            self.pub_markers.publish(markers_delete_all(self.get_clock().now().nanoseconds))
        except Exception:  # noqa: BLE001 - the context may already be shut down (SIGINT)
            pass

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1
        if self._level == DiagnosticStatus.OK and key in self._warn:
            self._publish_diagnostics()                  # report at once on the change of level

    def _on_refused(self, topic: str, reason: str) -> None:
        self._count(f'rejected_{input_key(topic)}_{reason}')

    def _check(self, msg: JointState):
        return check_torque_command(msg.name, msg.effort, self.joint_names, self.cfg.tau_max)

    # ----------------------------------------------------------------------------- lockstep
    def _start_tick(self, publish_state: bool = True) -> None:
        self.counters[self.lockstep.start_tick(time.monotonic())] += 1
        self.pub_clock.publish(clock_cdr(self.t_k_ns))
        if publish_state:
            self._maybe_publish_state()

    def _maybe_publish_state(self) -> None:
        if self.lockstep.take_state(time.monotonic()):
            self._publish_state(self.t_k_ns)
            if self._diag.quiet():                       # the controller computes now
                self._publish_diagnostics()

    def _on_leader_truth(self, msg: Float64MultiArray | bytes) -> None:
        try:
            if isinstance(msg, (bytes, bytearray, memoryview)):
                try:
                    row = labelled_values(*decode_labelled_row(bytes(msg)))
                except (ValueError, struct.error, UnicodeDecodeError):
                    row = labelled_row(deserialize_message(bytes(msg), Float64MultiArray))   # not plain CDR
            else:
                row = labelled_row(msg)
            t_s = row['t_s']
        except (InvalidMessage, KeyError):
            return
        except Exception:  # noqa: BLE001 - bytes rclpy cannot decode either: dropped, counted
            self._count('rejected_leader_ground_truth_malformed')
            return
        if math.isfinite(t_s) and self.lockstep.got_input('leader', int(round(t_s * 1e9))):
            self._maybe_publish_state()

    def _on_obstacles(self, msg: PointCloud2 | bytes) -> None:
        try:
            if isinstance(msg, (bytes, bytearray, memoryview)):
                try:
                    stamp = header_stamp_ns(bytes(msg))
                except (ValueError, struct.error):
                    stamp = stamp_to_ns(deserialize_message(bytes(msg), PointCloud2).header.stamp)
            else:
                stamp = stamp_to_ns(msg.header.stamp)
        except Exception:  # noqa: BLE001 - bytes rclpy cannot decode either: dropped, counted
            self._count('rejected_obstacles_malformed')
            return
        if self.lockstep.got_input('obstacles', stamp):
            self._maybe_publish_state()

    def _on_start(self, _msg: Empty) -> None:
        if self.lockstep.start():
            self.get_logger().info(f'start signal on {self.cfg.lockstep_start_topic}: running')
            self._start_tick()

    def _resend_check(self) -> None:
        if self._diag.overdue(time.monotonic()):
            self._publish_diagnostics()
        if not self.lockstep.resend_due(time.monotonic()):
            return
        self._count('lockstep_resends')
        self.pub_clock.publish(clock_cdr(self.t_k_ns))
        if self.lockstep.state_out:
            self._publish_state(self.t_k_ns)

    def _on_command(self, msg: JointState) -> None:
        if self.cfg.mode == 'lockstep':
            self._on_command_lockstep(msg)
        else:
            self._on_command_realtime(msg)

    def _on_command_lockstep(self, msg: JointState) -> None:
        chk = self._check(msg)
        if not chk.accepted:
            # dropped: it does not answer the tick (the tick waits for a valid command)
            self._count('rejected_' + chk.reason)
            return
        late = self.lockstep.command_verdict(stamp_to_ns(msg.header.stamp))
        if late is not None:
            self._count('rejected_' + late)
            return
        self._count('commands_accepted')
        if chk.clamped:
            self._count('clamped_beyond_limits')
        was_stopped = self.lockstep.stopped
        if self.lockstep.at_stop():                      # the run is over: hold the last state
            if not was_stopped:
                self.get_logger().info(f'reached lockstep_stop_at_s = {self.cfg.lockstep_stop_at_s} s '
                                       f'at tick {self.k}: holding')
            return
        self._advance(chk.tau)

    def _advance(self, tau: np.ndarray) -> None:
        # Pipelined: /clock of tick k+1 goes out *before* the plant integrates period k, so the
        # leader and the obstacle node compute t_{k+1} (a function of time only) on the other core
        # while the plant integrates. Nothing else changes: their answers are served by this
        # (single-threaded) node only after this callback, and the state of tick k+1 is published
        # only after the integration. The controller cannot see t_{k+1} inputs early either: it has
        # already answered tick k.
        tau = np.array(tau, dtype=float)
        self._pace()
        self.counters[self.lockstep.advance(time.monotonic())] += 1
        self.pub_clock.publish(clock_cdr(self.t_k_ns))
        self.plant.step(tau)
        self.applied = tau
        self._maybe_publish_state()

    def _pace(self) -> None:
        """``lockstep_max_speed``: hold tick k+1 until the wall clock has caught up with
        t_{k+1} / speed, counted from the wall instant of the first tick answered."""
        speed = self.cfg.lockstep_max_speed
        if speed <= 0:
            return
        now = time.monotonic()
        t_next = (self.lockstep.k + 1) * self.cfg.control_period_s
        if self._pace_origin is None:
            self._pace_origin = now - self.lockstep.k * self.cfg.control_period_s / speed
        wait = self._pace_origin + t_next / speed - now
        if wait > 0:
            time.sleep(wait)

    # ----------------------------------------------------------------------------- realtime
    def _on_command_realtime(self, msg: JointState) -> None:
        chk = self._check(msg)
        if not chk.accepted:
            self._count('rejected_' + chk.reason)
            return
        v = self.realtime.command(stamp_to_ns(msg.header.stamp), chk.tau, self.get_clock().now().nanoseconds)
        if v.late:
            self._count('commands_late')
        if v.reason is not None:
            self._count('rejected_' + v.reason)
            return
        self._count('commands_accepted')
        if chk.clamped:
            self._count('clamped_beyond_limits')
        if v.integrate:
            self.plant.step(chk.tau)
            self.applied = np.array(chk.tau, dtype=float)
            self._count('integrated_early')
            if self._diag.quiet():                       # the rest of the period is idle
                self._publish_diagnostics()

    def _on_realtime_start(self, start_ns: int) -> None:
        self.start_instant_ns = start_ns
        self.start_lag_ms = (self.get_clock().now().nanoseconds - start_ns) * 1e-6
        self.get_logger().info(f'common start at {start_ns} ns (first tick {self.start_lag_ms:.3f} ms after it)')
        self._realtime_tick()

    def _realtime_tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        plan = self.realtime.tick(now_ns, time.monotonic())
        for key in plan.events:
            self._count(key)
        if plan.tau is not None:
            self.plant.step(plan.tau)
            self.applied = np.array(plan.tau, dtype=float)
        self._publish_state(now_ns)
        if self._diag.overdue(time.monotonic()):          # the controller has not answered for two periods
            self._publish_diagnostics()

    # -------------------------------------------------------------------------- diagnostics
    def _diagnostics_due(self) -> None:
        """The diagnostics period came: publish now, unless a tick is in its critical part (realtime:
        the command of the newest state is awaited; lockstep: the run is going)."""
        if self.cfg.mode == 'realtime':
            busy = self.realtime.awaiting_command
        else:
            busy = self.lockstep.started and not self.lockstep.stopped
        if self._diag.request(time.monotonic(), busy):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        q, qd = self.plant.state
        p = fm.momentum(self.model, q, qd)
        com = fm.system_com(self.model, q)
        bad = any(self.counters.get(k, 0) != self._reported.get(k, 0) for k in self._warn)
        finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(qd)))
        level = DiagnosticStatus.ERROR if not finite else (DiagnosticStatus.WARN if bad else DiagnosticStatus.OK)
        self._reported = dict(self.counters)
        self._level = level
        message = ('state not finite' if not finite else
                   'commands rejected, clamped or timed out since the last report' if bad else 'ok')
        t_s = (self.t_k_ns if self.cfg.mode == 'lockstep' else self.get_clock().now().nanoseconds) * 1e-9
        vals = {'mode': self.cfg.mode, 'sim_time_s': f'{t_s:.9f}',
                'tick': str(self.k if self.cfg.mode == 'lockstep' else self._states_published),
                'momentum_px': f'{p[0]:.3e}', 'momentum_py': f'{p[1]:.3e}', 'momentum_L': f'{p[2]:.3e}',
                'com_x_m': f'{com[0]:.3e}', 'com_y_m': f'{com[1]:.3e}'}
        vals.update({k: str(v) for k, v in self.counters.items()})
        if self.start_instant_ns is not None:
            vals['start_instant_ns'] = str(self.start_instant_ns)
            vals['start_lag_ms'] = f'{self.start_lag_ms:.3f}'
        if self.cfg.mode == 'realtime':
            vals.update(self.realtime.latency_ms.values('cmd_latency'))
            vals.update(self.realtime.tick_ms.values('tick'))
        # lockstep: stamped with the simulated time, as every other node's /diagnostics of the run
        # (they run on sim time); the simulator itself owns that clock, its node clock is wall time
        stamp = ns_to_stamp(self.t_k_ns) if self.cfg.mode == 'lockstep' else self.get_clock().now().to_msg()
        self.pub_diag.publish(diagnostic_array(stamp, self.get_name(), 'ffsm_sim', message, vals, level))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ffsm_sim_node``: 0 on a clean stop, 2 on an invalid parameter."""
    from rclpy.signals import SignalHandlerOptions

    from ffsm_interfaces import stopsignal
    stopsignal.install()        # SIGINT / SIGTERM: a flag the spin loop checks (clean stop at any moment)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        try:
            node = SimNode()
        except ConfigError as exc:
            get_logger(NODE_NAME).error(f'invalid parameter {exc}')
            return 2
        try:
            freeze_heap()
            spin(node)
        finally:
            node.clear_markers()
            node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()
    return 0

if __name__ == '__main__':
    sys.exit(main())
