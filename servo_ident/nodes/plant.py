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
The ``plant`` node: the simulated electro-hydraulic test stand over ROS 2.

    ros2 run servo_ident plant --ros-args --params-file config/plant.yaml

A thin adapter (docs/design.md): :class:`~servo_ident.loop.rig.SimulatedRig` does each
sample's I/O, :mod:`servo_ident.loop.scheduler` decides when samples run, what each applies,
the watchdog and the health level (its docstring: time modes, stamps, thresholds), and
:mod:`servo_ident.nodes.plant_config` holds the parameters (``config/plant.yaml``).

In: ``/servo/command`` (std_msgs/Float64, -1..1 = +-10 V; non-finite dropped and counted).
Out, stamped ``t_k``: ``/servo/joint_states`` (JointState ``[piston]``: position [m],
velocity [m/s], effort = load force [N]), ``/servo/applied_command`` (JointState ``[valve]``:
the D/A output over ``[t_k, t_k + T_s)``), ``/servo/pressure_a``/``_b`` (FluidPressure [Pa],
sensor-data QoS), ``/clock`` (lockstep) and ``/diagnostics`` (OK / WARN: watchdog or
``health_warn_fraction`` / ERROR: ``health_error_fraction``; counters such as ``sample``,
``late_commands``, ``skipped_samples``). Realtime diagnostics come every
``diagnostics_period`` and at least once a wall second; lockstep ones on sample time only.
Lockstep starts once a joint-state subscriber and a command publisher are present (or after
``lockstep_wait``).

``loop: compiled`` (realtime, config/realtime.yaml): no timer per sample and no
``/servo/command``: composed with the MIAC (:meth:`Plant.compose`), the plant runs the
compiled loop with the MIAC's PID law in it (:mod:`servo_ident.nodes.attached`), publishes
the same topics from its records (plus ``/servo/loop/records``; not the pressures) and the
same /diagnostics fields. At exit a realtime plant prints ``loop summary: {json}``
(:meth:`Plant.summary`: samples, late, skipped, command latency p50/p99/max, CPU).
"""

import json
import math
import time
from typing import Any, Dict, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState

from servo_ident import recording
from servo_ident.loop import scheduler as sch
from servo_ident.loop.latency import LatencyHistogram
from servo_ident.loop.rig import RigSample, SimulatedRig
from servo_ident.nodes import common
from servo_ident.nodes.plant_config import (change_plant, config_problem, HEALTH,
                                            plant_params, SPECS, thresholds)
from servo_ident.plant import initial_state, TestStand
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64

CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE)


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


class Plant(Node):
    """The simulated test stand over ROS 2 (module docstring: topics, modes, health)."""

    executable = 'plant'

    def __init__(self, **kwargs) -> None:
        super().__init__('plant', **kwargs)
        self._ready = False
        cfg = common.configure(self, SPECS, self._cross_check, config_problem)
        self._cfg: Dict[str, Any] = cfg
        params = plant_params(cfg)
        started = time.monotonic()
        self._rig = SimulatedRig.build(params, seed=cfg['seed'],
                                       x0=initial_state(params, cfg['initial_position']))
        TestStand(params).step(0.0)  # compile or load the physics kernel now, not at t_0
        self.jit_seconds = time.monotonic() - started
        self._lockstep = cfg['mode'] == 'lockstep'
        self.n_nonfinite = 0         # non-finite commands dropped
        self.n_saturated = 0         # commands outside -1..1 (the D/A saturates them)
        self._started = False
        self._next_diag_k = 0
        self._diag_wall = time.monotonic()
        self._closed = False
        self.latency = LatencyHistogram()   # realtime: sample deadline -> its command
        self._awaiting_ns: Optional[int] = None  # deadline of the sample last published
        self._cpu_start: Optional[float] = None

        qos = common.SAMPLE_QOS
        self._recorder = recording.open_for(self, cfg['record'])

        def tap(publisher):
            return recording.tap(self._recorder, self, publisher)

        self._pub_joint = tap(self.create_publisher(JointState, '/servo/joint_states', qos))
        self._pub_applied = tap(self.create_publisher(JointState, '/servo/applied_command',
                                                      qos))
        self._pub_pa, self._pub_pb = (tap(self.create_publisher(
            FluidPressure, f'/servo/pressure_{c}', common.SENSOR_QOS)) for c in 'ab')
        self._pub_diag = tap(self.create_publisher(DiagnosticArray, '/diagnostics',
                                                   common.DIAGNOSTICS_QOS))
        self._pub_clock = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self._lockstep else None)
        self._compiled = cfg['loop'] == 'compiled'
        self._attached = None   # the compiled loop with the MIAC (compose)
        self._sub_command = None if self._compiled else self.create_subscription(
            Float64, '/servo/command', self._on_command, qos)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._joint_msg = JointState(name=['piston'], position=[0.0], velocity=[0.0],
                                     effort=[0.0])
        self._applied_msg = JointState(name=['valve'], position=[0.0])
        ts_ns, timeout_ns = _ns(params.sample_time), _ns(cfg['command_timeout'])
        if self._lockstep:
            self._sched = sch.LockstepScheduler(ts_ns, timeout_ns, _ns(cfg['lockstep_timeout']),
                                                thresholds(cfg))
            self._wait_until = time.monotonic() + cfg['lockstep_wait']
            self._timeout_timer = self.create_timer(cfg['lockstep_timeout'], self._on_timeout,
                                                    clock=self._steady)
            self._start_timer = self.create_timer(0.01, self._on_start_check,
                                                  clock=self._steady)
            self._publish_diagnostics()  # 'waiting for peers'; from now on, on sample time
        else:
            self._sched = sch.RealtimeScheduler(ts_ns, self._now(), timeout_ns,
                                                thresholds(cfg))
        if not self._lockstep and not self._compiled:
            self.create_timer(params.sample_time, self._on_tick, clock=self._steady)
            self.create_timer(1.0, self._on_wall_second, clock=self._steady)
        self.add_post_set_parameters_callback(self._post_set)
        self._ready = True
        self.get_logger().info(
            f'{cfg["mode"]} stand at {1.0 / params.sample_time:g} Hz, {params.substeps} RK4 '
            f'substeps, mass {params.mass:g} kg, load {params.load_force:g} N, supply '
            f'{params.supply_pressure / 1e5:g} bar; physics ready in {self.jit_seconds:.2f} s'
            + ('; compiled loop: waiting for the MIAC (compose)' if self._compiled else ''))

    def compose(self, nodes) -> None:
        """
        Attach the MIAC (and the identifier) of ``nodes`` to the compiled loop (``loop``).

        Called by :func:`servo_ident.nodes.common.run_nodes` once every node of the process
        is built; nothing to do with ``loop`` python. ValueError (one line, exit 2) when the
        compiled loop has no MIAC to run or the nodes' settings do not fit together.
        """
        if not self._compiled or self._attached is not None:
            return
        by_name = {getattr(n, 'executable', ''): n for n in nodes}
        if 'miac' not in by_name:
            raise ValueError("loop compiled runs the MIAC's PID law inside the plant's loop: "
                             'start them together, compose plant identifier miac --ros-args '
                             '--params-file config/realtime.yaml')
        from servo_ident.nodes.attached import AttachedLayout
        self._attached = AttachedLayout(self, by_name['miac'], by_name.get('identifier'))
        # logged once held: a Ctrl-C from here on finds the layout in close()
        self.get_logger().info(self._attached.describe())

    attached = property(lambda self: self._attached,
                        doc='The compiled loop and what runs beside it (None: python loop).')

    # -- views for tests and benchmarks -------------------------------------------------

    @property
    def stand(self) -> TestStand:
        """Return the simulated stand, with its state, parameters and time."""
        return self._rig.stand

    scheduler = property(lambda self: self._sched, doc='The scheduler core.')
    last = property(lambda self: self._rig.last, doc='The last completed sample.')
    last_command_sample = property(lambda self: self._sched.last_command_k,
                                   doc='The sample the latest valid command was for.')
    stamp_origin_ns = property(lambda self: self._sched.stamp_origin_ns,
                               doc='The stamp of sample 0 [ns] (lockstep: 0).')
    n_commands = property(lambda self: self._sched.n_commands, doc='Valid commands.')
    n_late = property(lambda self: self._sched.n_late, doc='Realtime: late commands.')
    n_skipped = property(lambda self: self._sched.n_skipped, doc='Realtime: skipped.')
    n_resync = n_skipped  # the benches' name
    n_timeouts = property(lambda self: self._sched.n_timeouts, doc='Lockstep: timeouts.')
    n_stale = property(lambda self: self._sched.n_stale, doc='Lockstep: stale answers.')
    n_watchdog = property(lambda self: self._sched.n_watchdog, doc='Watchdog trips.')
    watchdog_active = property(lambda self: self._sched.watchdog_active,
                               doc='Whether the watchdog holds the valve centred.')

    # -- parameters ---------------------------------------------------------------------

    def _cross_check(self, proposed: Mapping[str, Any]) -> Optional[str]:
        if not self._ready:
            return None  # during declaration; the whole set is checked after it
        problem = config_problem({**self._cfg, **proposed})
        if problem is None and self._attached is not None:
            problem = self._attached.plant_problem(proposed)
        return problem

    def _post_set(self, params) -> None:
        changes = {p.name: p.value for p in params if p.name in self._cfg}
        self._cfg.update(changes)
        if self._attached is not None:
            self._attached.reconfigure(changes)
            return
        text = change_plant(self.stand, changes)
        if text:
            self.get_logger().info(f'plant changed at t = {self.stand.t:.4f} s: {text} '
                                   f'(state kept)')
        if 'command_timeout' in changes:
            self._sched.command_timeout_ns = _ns(changes['command_timeout'])
        if any(name in changes for name in HEALTH):
            self._sched.health.set_thresholds(thresholds(self._cfg))
        if 'lockstep_timeout' in changes and self._lockstep:
            self._sched.timeout_ns = _ns(changes['lockstep_timeout'])
            self._timeout_timer.cancel()
            self.destroy_timer(self._timeout_timer)
            self._timeout_timer = self.create_timer(changes['lockstep_timeout'],
                                                    self._on_timeout, clock=self._steady)

    # -- commands and samples -------------------------------------------------------------

    def _now(self) -> int:
        return self._steady.now().nanoseconds

    def _on_command(self, msg: Float64) -> None:
        u = msg.data
        if not math.isfinite(u):
            self.n_nonfinite += 1
            return
        if abs(u) > 1.0:
            self.n_saturated += 1
        now = self._now()
        if self._awaiting_ns is not None:   # the first command since the sample went out
            self.latency.add(now - self._awaiting_ns)
            self._awaiting_ns = None
        tick = self._sched.command(u, now)
        if tick is not None:  # lockstep: the command for the awaited sample
            self._apply(tick)
            self._publish_sample()

    def _on_tick(self) -> None:
        if not self._started:  # sample 0 is the first wake-up, not the construction
            self._started = True
            self._sched.start_at(self._now(), self.get_clock().now().nanoseconds)
            self._cpu_start = time.process_time()
        for tick in self._sched.due(self._now()):
            self._publish_readings(self._rig.read(), common.ns_to_stamp(tick.stamp_ns))
            self._awaiting_ns = self._sched.deadline_ns(tick.k)
            # the readings go out before the integration: they are the sample instant's,
            # and the controller's time to answer starts now
            self._apply(tick)

    def _apply(self, tick: sch.Tick) -> None:
        """Hold the tick's command over its sample; publish what the D/A applied."""
        t = tick.k * self.stand.params.sample_time  # on the sample grid (skips included)
        if tick.released:
            self.get_logger().info(f'commands again at t = {t:.4f} s: watchdog released')
        if tick.tripped:
            self.get_logger().warning(
                f'no command for {tick.silence_ns * 1e-9:.3f} s (command_timeout '
                f'{self._cfg["command_timeout"]:g} s) at t = {t:.4f} s: valve centred')
        self._applied_msg.header.stamp = common.ns_to_stamp(tick.stamp_ns)
        self._applied_msg.position[0] = self._rig.write(tick.command)
        self._pub_applied.publish(self._applied_msg)
        if tick.k >= self._next_diag_k or tick.tripped:
            period = self._cfg['diagnostics_period'] / self.stand.params.sample_time
            self._next_diag_k = tick.k + max(int(round(period)), 1)
            self._publish_diagnostics()

    def _publish_sample(self) -> None:
        """Lockstep: publish /clock and the current sample's readings, then wait."""
        stamp = common.ns_to_stamp(self._sched.stamp_ns(self._sched.k))
        self._pub_clock.publish(ClockMsg(clock=stamp))
        sample = self._rig.read()
        self._sched.published(self._now())
        self._publish_readings(sample, stamp)
        self._timeout_timer.reset()

    def _on_start_check(self) -> None:
        peers = (self._pub_joint.get_subscription_count() >= self._cfg['lockstep_subscribers']
                 and self._sub_command.get_publisher_count() > 0)
        if peers or time.monotonic() >= self._wait_until:
            self._start_timer.cancel()
            self._started = True
            self.get_logger().info('lockstep started' + ('' if peers else
                                   ' without peers (lockstep_wait passed)'))
            self._publish_sample()

    def _on_timeout(self) -> None:
        tick = self._sched.check_timeout(self._now())
        if tick is not None:
            self._apply(tick)
            self._publish_sample()

    # -- outputs ------------------------------------------------------------------------

    def _publish_readings(self, sample: RigSample, stamp) -> None:
        msg = self._joint_msg
        msg.header.stamp = stamp
        msg.position[0] = sample.position
        msg.velocity[0] = sample.velocity
        msg.effort[0] = sample.force
        self._pub_joint.publish(msg)
        if self._cfg['publish_pressures']:
            var = self.stand.params.pressure_noise ** 2
            self._pub_pa.publish(FluidPressure(header=msg.header, variance=var,
                                               fluid_pressure=sample.pressure_a))
            self._pub_pb.publish(FluidPressure(header=msg.header, variance=var,
                                               fluid_pressure=sample.pressure_b))

    def _on_wall_second(self) -> None:
        if time.monotonic() - self._diag_wall >= 0.999:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self._diag_wall = time.monotonic()
        s, p, x, last = self._sched, self.stand.params, self.stand.state, self.last
        level, message = s.health.level(count_late=not s.watchdog_active)
        if s.watchdog_active:
            level = max(level, sch.WARN)
            message = '; '.join(m for m in (f'watchdog: no command for '
                                            f'{self._cfg["command_timeout"]:g} s, valve '
                                            f'centred', message) if m)
        elif not self._started:
            message = 'lockstep: waiting for peers' if self._lockstep else 'starting'
        elif level == sch.OK:
            message = f'running ({self._cfg["mode"]})'
        fields = {
            'mode': self._cfg['mode'], 'time': self.stand.t, **s.counters(),
            'health': sch.LEVEL_NAMES[level],
            'nonfinite_dropped': self.n_nonfinite, 'saturated': self.n_saturated,
            'applied_command': last.applied_command if last else 0.0,
            'position': float(x[4]), 'velocity': float(x[5]),
            'pressure_a': float(x[2]), 'pressure_b': float(x[3]),
            'supply_pressure': last.true_supply if last else p.supply_pressure,
            'mass': p.mass, 'load_force': p.load_force,
        }
        if not self._lockstep:
            fields.update(self.latency.figures())
        status = common.diagnostic_status('plant: test stand', 'servo_ident_plant', level,
                                          message, fields)
        self._pub_diag.publish(DiagnosticArray(header=self._joint_msg.header, status=[status]))

    def summary(self) -> Optional[Dict[str, Any]]:
        """Return the realtime run's figures (README "Real time"), None before it started."""
        if self._attached is not None:
            return self._attached.summary()
        if self._lockstep or self._cpu_start is None:
            return None
        s = self._sched
        out = {'loop': 'python', 'rate_hz': 1.0 / self.stand.params.sample_time,
               'sample': s.k, 'commands': s.n_commands, 'late_commands': s.n_late,
               'skipped_samples': s.n_skipped,
               'late_fraction': s.n_late / s.k if s.k else 0.0, **self.latency.figures(),
               'process_cpu_s': time.process_time() - self._cpu_start}
        out['cpu_us_per_sample'] = out['process_cpu_s'] * 1e6 / s.k if s.k else math.nan
        return out

    def close(self) -> None:
        """Stop the compiled loop, close the bag (called by common.run, the test harness)."""
        if self._attached is not None:
            self._attached.close()   # it prints the loop summary
        elif self._cpu_start is not None and not self._closed:
            # stdout, not the logger: the context may be gone already (Ctrl-C)
            print('loop summary: ' + json.dumps(self.summary()), flush=True)
        self._closed = True
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()


def main(args=None) -> int:
    """Run the plant node (``ros2 run servo_ident plant``)."""
    return common.run(Plant, args)


if __name__ == '__main__':
    raise SystemExit(main())
