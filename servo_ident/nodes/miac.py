# Copyright 2026 servo_ident developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The ``miac`` node: a thin ROS adapter over :class:`servo_ident.loop.miac.MiacCore`.

    ros2 run servo_ident miac --ros-args --params-file config/miac.yaml

Every ``/servo/joint_states`` sample is one control cycle of the core (the command first,
then the redesign for the next cycle; docs/tuning.md). The identified model and its health
come stamped on ``/servo/ident/model`` (:mod:`servo_ident.loop.estimate`, docs/design.md).
In lockstep (``sync``; auto = ``use_sim_time``) a sample is held until the estimate of the
sample ``MODEL_LAG`` before it has come, so the run does not depend on message timing; only
an identifier gone for ``model_wait_timeout`` wall seconds releases it without.

Subscribes ``/servo/joint_states`` (sensor_msgs/JointState, reliable, depth 50: the position
of joint ``y_joint``, its stamp the sample instant and the node's time base) and
``/servo/ident/model`` (the estimates; names ``a1.., b1.., delay, lambda, trace_p,
excitation, white_fraction, error_trend``). Publishes ``/servo/command`` (Float64, valve
-1..1, reliable, depth 50), ``/servo/reference`` (Float64 [m]; the excitation in
``open_loop``), ``/servo/miac/gains`` (``[kp, ki, kd]`` of the running controller),
``/servo/miac/state`` (one record per cycle labelled in ``layout.dim[0].label``,
:data:`STATE_LABELS`) and ``/diagnostics`` every ``diagnostics_period`` of sample time (once
a wall second while no samples come): gains, Q and R~, decisions and rejections with their
reasons, counts, cost median/max [us], dropped inputs.

The health comes from the estimate only (/diagnostics text is for people): the parameters
``identifier_status``, ``health_timeout``, ``error_fast`` and ``error_slow`` are gone;
``white_min`` turns ``white_fraction`` into the whiteness verdict.
"""

import array
import collections
import math
import time
from typing import Any, Dict, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from servo_ident import recording
from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.supervision import Supervisor
from servo_ident.loop.estimate import from_fields
from servo_ident.loop.miac import (config_problem, MiacCore, REFERENCE, reference_generator,
                                   SOURCES, STATE_LABELS)
from servo_ident.nodes import common
from servo_ident.nodes.miac_params import SPECS
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray, Header, MultiArrayDimension

__all__ = ['Miac', 'SPECS', 'STATE_LABELS', 'reference_generator', 'main']

#: ``/servo/miac/state``: reliable with a deep writer history, so a recorder in another process
#: that falls behind for a moment still gets every cycle.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)


#: Node-only parameters (the core ignores them).
NODE_ONLY = frozenset(('y_joint', 'overrun_skip', 'publish_state', 'diagnostics_period',
                       'model_wait_timeout', 'record', 'publish_decimation',
                       'redesign_decimation'))
#: Settings compiled into the plant's loop when it runs this core's law: fixed while it runs.
COMPILED_IN = REFERENCE | {'u_min', 'u_max'}


class Miac(Node):
    """Model identification adaptive position control (module docstring: topics)."""

    executable = 'miac'

    def __init__(self, **kwargs) -> None:
        super().__init__('miac', **kwargs)
        self._core: Optional[MiacCore] = None
        self.add_on_set_parameters_callback(common.on_set_validator(SPECS, self._cross_check))
        common.declare(self, SPECS)
        cfg = common.values(self, SPECS)
        if cfg['sync'] == 'auto':
            cfg['sync'] = 'lockstep' if self.get_parameter('use_sim_time').value else 'realtime'
        problem = config_problem(cfg)
        if problem:
            raise ValueError(problem)
        self._cfg: Dict[str, Any] = cfg
        self._core = MiacCore(cfg)
        self.n_joint_nonfinite = 0
        self.n_joint_malformed = 0
        self._held: collections.deque = collections.deque()   # (stamp, y, monotonic s)
        self._absent = False   # lockstep: a wait timed out, no estimate since: do not wait
        self.n_wait_timeouts = 0
        self._last_arrival: Optional[tuple] = None  # (monotonic ns, stamp ns), last joint
        self._last_stamp = None
        self._next_diag: Optional[int] = None
        self._wall_diag = time.monotonic()
        self._cycles_at_diag = 0

        self._command_msg = Float64()
        self._reference_msg = Float64()
        self._gains_msg = Float64MultiArray()
        self._gains_msg.layout.dim = [MultiArrayDimension(label='kp,ki,kd', size=3,
                                                          stride=3)]
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [MultiArrayDimension(
            label=','.join(STATE_LABELS), size=len(STATE_LABELS), stride=len(STATE_LABELS))]

        qos = common.SAMPLE_QOS
        self._recorder = recording.open_for(self, cfg['record'])

        def tap(publisher):
            return recording.tap(self._recorder, self, publisher)

        self._pub_command = tap(self.create_publisher(Float64, '/servo/command', qos))
        self._pub_reference = tap(self.create_publisher(Float64, '/servo/reference',
                                                        common.MONITOR_QOS))
        self._pub_gains = tap(self.create_publisher(Float64MultiArray, '/servo/miac/gains',
                                                    common.MONITOR_QOS))
        self._pub_state = tap(self.create_publisher(Float64MultiArray, '/servo/miac/state',
                                                    STATE_QOS))
        self._pub_diag = tap(self.create_publisher(DiagnosticArray, '/diagnostics',
                                                   common.DIAGNOSTICS_QOS))
        self._sub_joint = self.create_subscription(JointState, '/servo/joint_states',
                                                   self._on_joint, qos)
        self._sub_model = self.create_subscription(JointState, '/servo/ident/model',
                                                   self._on_model, qos)
        self._attached = False   # the plant's compiled loop runs this core's law
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._on_wall_tick, clock=steady)
        self.add_post_set_parameters_callback(self._post_set)
        self.get_logger().info(f'{cfg["mode"]}, {self._core.describe()}')

    # -- views for tests, the demo and the benchmark (the state is the core's) ------------

    @property
    def core(self) -> MiacCore:
        """Return the control core."""
        return self._core

    @property
    def design(self) -> Design:
        """Return the controller running now."""
        return self._core.design

    @property
    def supervisor(self) -> Supervisor:
        """Return the adaptive loop's Supervisor."""
        return self._core.supervisor

    @property
    def model(self) -> Optional[ArxModel]:
        """Return the newest identified model, or None."""
        return self._core.model

    @property
    def n_cycles(self) -> int:
        """Return the number of control cycles run."""
        return self._core.n_cycles

    @property
    def counters(self) -> Dict[str, Any]:
        """Return the core's counts and reasons and the node's dropped inputs."""
        return {**self._core.counters(), 'joint_nonfinite': self.n_joint_nonfinite,
                'joint_malformed': self.n_joint_malformed,
                'samples_waiting_for_model': len(self._held),
                'model_wait_timeouts': self.n_wait_timeouts}

    # -- parameters -------------------------------------------------------------------------

    def _cross_check(self, proposed: Mapping[str, Any]) -> Optional[str]:
        if self._core is None:
            return None  # during declaration; the whole set is checked after it
        fixed = sorted(k for k in set(proposed) & COMPILED_IN
                       if self._attached and proposed[k] != self._cfg[k])
        if fixed:
            return (f'{", ".join(fixed)} cannot change while the compiled loop runs (compiled '
                    'into it at start-up)')
        return self._core.check({k: v for k, v in proposed.items()
                                 if k in self._cfg and k not in NODE_ONLY})

    def _post_set(self, params) -> None:
        changes = {p.name: p.value for p in params if p.name in self._cfg}
        if not changes or self._core is None:
            return
        self._cfg.update(changes)
        reason = self._core.reconfigure({k: v for k, v in changes.items()
                                         if k not in NODE_ONLY})
        if reason:  # checked in the on-set callback; only a race could get here
            self.get_logger().error(f'parameters not applied: {reason}')
        self.get_logger().info(f'parameters {", ".join(sorted(changes))} changed: '
                               f'{self._core.describe()}')

    # -- inputs -----------------------------------------------------------------------------

    def _position(self, msg: JointState) -> Optional[float]:
        joint = self._cfg['y_joint']
        idx = list(msg.name).index(joint) if joint in msg.name else -1 if joint else 0
        return msg.position[idx] if 0 <= idx < len(msg.position) else None

    def _on_model(self, msg: JointState) -> None:
        est, reason = from_fields(common.stamp_to_ns(msg.header.stamp), msg.name,
                                  msg.position)
        if est is None:
            self._core.refuse_model(reason if 'non-finite' in reason
                                    else f'malformed model: {reason}')
        else:
            note = self._core.offer_model(est)
            if note:
                self.get_logger().info(note)
            self._absent = False
        self._release(force=False)

    def _on_joint(self, msg: JointState) -> None:
        arrival = time.monotonic_ns()
        y = self._position(msg)
        if y is None:
            self.n_joint_malformed += 1
            return
        if not math.isfinite(y):
            self.n_joint_nonfinite += 1
            return
        stamp = common.stamp_to_ns(msg.header.stamp)
        if self._held or (not self._absent and self._core.waiting_for_model(stamp)):
            self._held.append((stamp, y, time.monotonic()))
            return
        self._cycle(stamp, y, arrival)

    def _release(self, force: bool) -> None:
        """Run the held samples whose estimate came (all of the first one when forced)."""
        core = self._core
        while self._held:
            stamp, y, _ = self._held[0]
            if core.waiting_for_model(stamp) and not (force or self._absent):
                return
            force = False
            self._held.popleft()
            self._cycle(stamp, y, time.monotonic_ns())

    # -- the control cycle --------------------------------------------------------------------

    def _cycle(self, stamp: int, y: float, arrival: int) -> None:
        cfg = self._cfg
        skip = cfg['overrun_skip'] and self._overrun(arrival, stamp)
        rec = self._core.step(stamp, y, redesign=not skip)
        self._command_msg.data = rec.command
        self._pub_command.publish(self._command_msg)
        self._reference_msg.data = rec.r
        self._pub_reference.publish(self._reference_msg)
        self._gains_msg.data = array.array('d', (rec.kp, rec.ki, rec.kd))
        self._pub_gains.publish(self._gains_msg)
        if cfg['publish_state']:
            self._state_msg.data = array.array('d', rec.state_row())
            self._pub_state.publish(self._state_msg)
        self._last_stamp = stamp
        period = int(round(cfg['diagnostics_period'] * 1e9))
        next_diag = self._next_diag
        if next_diag is None or stamp >= next_diag or stamp < next_diag - period:
            self._next_diag = stamp + period   # (the last test: the clock went back)
            if next_diag is not None:
                self._publish_diagnostics(common.ns_to_stamp(stamp))

    def _overrun(self, arrival: int, stamp: int) -> bool:
        """
        Return True when this joint state was queued behind the previous cycles (realtime).

        A sample handled less than half its stamp spacing after the previous one was
        produced before that one's cycle ended: a backlog is draining. Only arrival spacings
        are compared, so neither a clock offset to the plant nor a slow source counts. In
        lockstep the plant waits for every command: never an overrun.
        """
        last = self._last_arrival
        self._last_arrival = (arrival, stamp)
        if last is None or self._core.lockstep:
            return False
        return 2 * (arrival - last[0]) < stamp - last[1]

    # -- attached to the plant's compiled loop (servo_ident.nodes.attached) ---------------

    def attach_loop(self, with_identifier: bool) -> None:
        """
        Stop taking samples from topics: the plant's compiled loop runs this core's law.

        The joint states then come as records (:meth:`publish_records`); the estimates too
        when the identifier is in the loop's process (``with_identifier``), else still from
        ``/servo/ident/model``. The settings of :data:`COMPILED_IN` become fixed.
        """
        self._attached = True
        self.destroy_subscription(self._sub_joint)
        if with_identifier:
            self.destroy_subscription(self._sub_model)

    def publish_records(self, records, stamps, gains_of) -> None:
        """
        Publish the MIAC's topics for the records of one drain (the core has run them).

        /servo/command, /servo/reference, /servo/miac/gains and /servo/miac/state for every
        ``publish_decimation``-th sample (by ``k``); ``gains_of(gains_id)`` returns the
        :class:`~servo_ident.loop.attached.GainsSet` that computed a record.
        /diagnostics every ``diagnostics_period`` of sample time, as :meth:`_cycle`.
        """
        if records.size == 0:
            return
        cfg = self._cfg
        n = cfg['publish_decimation']
        period_ns = int(round(cfg['sample_time'] * 1e9))
        for i in np.flatnonzero(records['k'] % n == 0).tolist():
            rec = records[i]
            self._command_msg.data = float(rec['command'])
            self._pub_command.publish(self._command_msg)
            self._reference_msg.data = float(rec['reference'])
            self._pub_reference.publish(self._reference_msg)
            gains = gains_of(int(rec['gains_id']))
            kp, ki, kd = gains.design.gains
            self._gains_msg.data = array.array('d', (kp, ki, kd))
            self._pub_gains.publish(self._gains_msg)
            if cfg['publish_state']:
                command = float(rec['command'])
                row = (int(rec['k']) * period_ns * 1e-9, float(rec['reference']),
                       float(rec['position']), float(rec['error']), command,
                       float(rec['dither']), kp, ki, kd, gains.radius,
                       SOURCES[gains.source], float(command <= cfg['u_min']
                                                    or command >= cfg['u_max']),
                       rec['compute_ns'] * 1e-3)
                self._state_msg.data = array.array('d', row)
                self._pub_state.publish(self._state_msg)
        stamp = int(stamps[-1])
        self._last_stamp = stamp
        period = int(round(cfg['diagnostics_period'] * 1e9))
        next_diag = self._next_diag
        if next_diag is None or stamp >= next_diag or stamp < next_diag - period:
            self._next_diag = stamp + period
            if next_diag is not None:
                self._publish_diagnostics(common.ns_to_stamp(stamp))

    # -- diagnostics --------------------------------------------------------------------------

    def _on_wall_tick(self) -> None:
        if self._held and time.monotonic() - self._held[0][2] > self._cfg['model_wait_timeout']:
            # the identifier is gone: run without it, and wait again once it is back
            self.n_wait_timeouts += 1
            self._absent = True
            self.get_logger().warning('no estimate for the held sample within '
                                      'model_wait_timeout: running without it')
            self._release(force=True)
        if self._core.n_cycles == self._cycles_at_diag \
                and time.monotonic() - self._wall_diag >= 1.0:   # only while no samples come
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Publish the controller status now (it also goes out every diagnostics_period)."""
        stamp = (common.ns_to_stamp(self._last_stamp) if self._last_stamp is not None
                 else self.get_clock().now().to_msg())
        self._publish_diagnostics(stamp)

    def _publish_diagnostics(self, stamp) -> None:
        self._wall_diag = time.monotonic()
        core = self._core
        new_cycles = core.n_cycles - self._cycles_at_diag
        self._cycles_at_diag = core.n_cycles
        d = core.design
        kp, ki, kd = d.gains
        warnings = []
        if new_cycles == 0:
            warnings.append('no samples')
        if self._held:
            warnings.append(f'{len(self._held)} sample(s) waiting for the estimate')
        if self._cfg['tuning'] == 'adaptive' and core.source in ('held', 'safe') \
                and core.n_cycles:
            warnings.append(f'{core.source} gains: {core.last_reason}')
        if core.n_unstable_applied:
            warnings.append(f'running gains predicted unstable in {core.n_unstable_applied} '
                            'cycles')
        fields = {
            'mode': self._cfg['mode'], 'tuning': self._cfg['tuning'],
            'rule': self._cfg['rule'], 'sync': self._cfg['sync'], 'source': core.source,
            'kp': kp, 'ki': ki, 'kd': kd,
            'q': ','.join(f'{v:.6g}' for v in d.q), 'r': ','.join(f'{v:.6g}' for v in d.r),
            'predicted_radius': core.radius, 'trusted': core.supervisor.trusted,
        }
        fields.update(self.counters)
        fields.update(core.cost_stats())
        for key, count in sorted(core.rejections.items(), key=lambda kv: -kv[1])[:8]:
            fields[f'rejections: {key}'] = count
        level = DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK
        message = '; '.join(warnings) if warnings else f'{core.source} gains'
        status = common.diagnostic_status('miac: controller', 'servo', level[0], message,
                                          fields)
        self._pub_diag.publish(DiagnosticArray(header=Header(stamp=stamp), status=[status]))

    def close(self) -> None:
        """Close the bag of ``record`` (called by common.run and the test harness)."""
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()


def main(args=None) -> int:
    """Run the MIAC node (``ros2 run servo_ident miac [--executor single]``)."""
    return common.main_with_executor_option(
        Miac, 'Model identification adaptive position control of the servo drive (ROS 2 '
        'node).', args)


if __name__ == '__main__':
    raise SystemExit(main())
