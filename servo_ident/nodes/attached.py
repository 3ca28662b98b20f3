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

r"""
The composed 1 kHz layout: the plant's compiled loop with the MIAC (and identifier) attached.

    ros2 run servo_ident compose plant identifier miac --ros-args \\
        --params-file config/realtime.yaml

A thin adapter over :class:`servo_ident.loop.attached.AttachedLoop` (docs/design.md, "The
real-time loop"): the plant node (``loop: compiled``) builds it when the nodes of the
process are composed (:meth:`Plant.compose <servo_ident.nodes.plant.Plant.compose>`). The
loop thread samples, runs the MIAC core's PID law and writes the command at absolute
deadlines; a ROS timer every ``drain_period`` (the executor's thread, never the loop's)
takes its records, feeds the identifier core and the MIAC's redesign, hands new gains to
the loop, and publishes:

- the plant: ``/servo/joint_states`` and ``/servo/applied_command`` for every
  ``publish_decimation``-th sample (1: every sample, the identifier can run in another
  process), ``/servo/loop/records`` (Float64MultiArray, one message per drain with every
  record: rows of :data:`RECORD_FIELDS`, ``layout.dim[1].label``), and ``/diagnostics``
  every ``diagnostics_period`` wall seconds: the Python loop's counters (``sample``,
  ``late_commands``, ``skipped_samples``, ...) from the loop's, the health level from
  :class:`~servo_ident.loop.scheduler.HealthMonitor` with the ``health_*`` thresholds, the
  command latency p50 / p99 / max [us], the scheduler (SCHED_FIFO or why not);
- the identifier: its topics for every update (:meth:`Identifier.publish_steps`);
- the MIAC: its topics for every ``publish_decimation``-th sample and its /diagnostics
  (:meth:`Miac.publish_records`).

Without the identifier in the process the MIAC takes the estimates from
``/servo/ident/model`` as usual (the identifier elsewhere needs ``publish_decimation`` 1).
Plant parameter changes at run time go to the loop between two samples
(:meth:`RealtimeRunner.set_plant_params`); the transducer noise and the sampling are
compiled in and refused. The chamber pressures are not published (the loop reads position
and force). At shutdown the loop stops after its cycle in progress and the plant logs one
line ``loop summary: {json}`` (:meth:`AttachedLoop.summary`, plus the process CPU time).
"""

import array
import json
import time
from typing import Any, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.clock import Clock, ClockType

from servo_ident import recording
from servo_ident.loop import scheduler as sch
from servo_ident.loop.attached import AttachedLoop
from servo_ident.nodes import common
from servo_ident.nodes.plant_config import HEALTH, PLANT_FIELDS, plant_params, thresholds
from servo_ident.plant import initial_state
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension

#: Columns of ``/servo/loop/records`` (``time`` = k T_s [s]; ``wake_us`` and ``compute_us``:
#: the wake-up lateness and the cycle's computing time; ``flags``: realtime.FLAG_*).
RECORD_FIELDS = ('k', 'time', 'wake_us', 'compute_us', 'position', 'velocity', 'force',
                 'command', 'applied', 'reference', 'error', 'dither', 'gains_id', 'flags')
_COPIED = ('position', 'velocity', 'force', 'command', 'applied', 'reference', 'error',
           'dither', 'gains_id', 'flags')


class AttachedLayout:
    """The plant node's compiled loop with the MIAC and the identifier (module docstring)."""

    def __init__(self, plant, miac, identifier=None) -> None:
        cfg = plant._cfg
        params = plant_params(cfg)
        self._plant, self._miac, self._identifier = plant, miac, identifier
        self.loop = AttachedLoop(
            params, miac.core, identifier.core if identifier is not None else None,
            seed=cfg['seed'], x0=initial_state(params, cfg['initial_position']),
            thresholds=thresholds(cfg),
            drain_period_ns=int(round(cfg['drain_period'] * 1e9)),
            overrun_skip=miac._cfg['overrun_skip'],
            redesign_every=miac._cfg['redesign_decimation'],
            priority=cfg['rt_priority'] or None)
        miac.attach_loop(with_identifier=identifier is not None)
        if identifier is not None:
            identifier.attach_loop()
        self._pub_records = recording.tap(plant._recorder, plant, plant.create_publisher(
            Float64MultiArray, '/servo/loop/records', common.SAMPLE_QOS))
        self._records_msg = Float64MultiArray()
        self._period_s = params.sample_time
        self._cpu_start = None
        self._started = False
        self._closed = False
        self._next_diag = time.monotonic()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = plant.create_timer(cfg['drain_period'], self._on_drain, clock=steady)

    def describe(self) -> str:
        """Return one line on the layout (the plant logs it once it holds the layout)."""
        cfg = self._plant._cfg
        return (f'compiled loop at {1.0 / self._period_s:g} Hz with the MIAC'
                + (' and the identifier' if self._identifier is not None else '')
                + f', drained every {cfg["drain_period"] * 1e3:g} ms')

    # -- parameters -------------------------------------------------------------------------

    def plant_problem(self, proposed: Mapping[str, Any]) -> Optional[str]:
        """Return why the loop cannot take these plant parameter changes, or None."""
        fields = self._fields(proposed)
        return self.loop.runner.plant_params_problem(**fields) if fields else None

    def reconfigure(self, changes: Mapping[str, Any]) -> None:
        """Apply accepted changes: plant fields to the loop, health thresholds to the level."""
        fields = self._fields(changes)
        if fields:
            old = self.loop.runner.params
            new = self.loop.runner.set_plant_params(**fields)
            text = ', '.join(f'{k} {getattr(old, k)} -> {getattr(new, k)}'
                             for k in sorted(fields))
            self._plant.get_logger().info(
                f'plant changed at sample {self.loop.runner.counters["next_k"]}: {text} '
                '(state kept)')
        if set(changes) & set(HEALTH):
            self.loop.health.set_thresholds(thresholds(self._plant._cfg))

    def _fields(self, changes: Mapping[str, Any]) -> dict:
        """Return the plant fields among ``changes`` that differ from the loop's stand."""
        params = self.loop.runner.params
        fields = {}
        for name, value in changes.items():
            if name == 'supply_tau':
                value = value or None
            if name in PLANT_FIELDS and getattr(params, name) != value:
                fields[name] = value
        return fields

    # -- the drain --------------------------------------------------------------------------

    def _on_drain(self) -> None:
        if self._closed:
            return
        if not self._started:
            self._started = True
            self._cpu_start = time.process_time()
            self.loop.start(self._plant.get_clock().now().nanoseconds)
            return
        drained = self.loop.drain()
        rows = drained.records
        if rows.size:
            stamps = drained.stamps()
            self._publish_plant(rows, stamps)
            if self._identifier is not None:
                self._identifier.publish_steps(drained.steps)
            self._miac.publish_records(rows, stamps, self.loop.designs.__getitem__)
        if time.monotonic() >= self._next_diag:
            self._next_diag = time.monotonic() + self._plant._cfg['diagnostics_period']
            self.publish_diagnostics()

    def _publish_plant(self, rows, stamps) -> None:
        plant = self._plant
        n = plant._cfg['publish_decimation']
        joint, applied = plant._joint_msg, plant._applied_msg
        for i in (range(rows.size) if n == 1 else
                  [i for i, k in enumerate(rows['k'].tolist()) if k % n == 0]):
            stamp = common.ns_to_stamp(int(stamps[i]))
            joint.header.stamp = stamp
            joint.position[0] = float(rows['position'][i])
            joint.velocity[0] = float(rows['velocity'][i])
            joint.effort[0] = float(rows['force'][i])
            plant._pub_joint.publish(joint)
            applied.header.stamp = stamp
            applied.position[0] = float(rows['applied'][i])
            plant._pub_applied.publish(applied)
        table = [rows['k'].astype(float), rows['k'] * self._period_s,
                 rows['wake_ns'] * 1e-3, rows['compute_ns'] * 1e-3]
        table += [rows[name].astype(float) for name in _COPIED]
        m = len(RECORD_FIELDS)
        msg = self._records_msg
        msg.layout.dim = [MultiArrayDimension(label='records', size=rows.size,
                                              stride=rows.size * m),
                          MultiArrayDimension(label=','.join(RECORD_FIELDS), size=m,
                                              stride=m)]
        msg.data = array.array('d', np.column_stack(table).tobytes())
        self._pub_records.publish(msg)

    # -- diagnostics ------------------------------------------------------------------------

    def publish_diagnostics(self) -> None:
        """Publish the plant's /diagnostics from the loop's counters and health."""
        plant, loop = self._plant, self.loop
        summary = loop.summary()
        level, message = loop.health.level()
        if not self._started:
            message = 'starting'
        elif not loop.running:
            level, message = sch.ERROR, 'the loop thread has stopped'
        elif level == sch.OK:
            message = f'running (compiled loop, {summary["scheduler"]})'
        p = loop.runner.params
        last = loop.last_record
        fields = {
            'mode': plant._cfg['mode'], 'loop': 'compiled',
            'time': summary['sample'] * self._period_s,
            'sample': summary['sample'], 'health': sch.LEVEL_NAMES[level],
            'watchdog_active': False, 'watchdog_trips': 0, 'commands': summary['cycles'],
            'late_commands': summary['late_commands'],
            'skipped_samples': summary['skipped_samples'], 'lockstep_timeouts': 0,
            'stale_commands': 0, 'late_fraction': loop.health.late_fraction,
            'skipped_fraction': loop.health.skipped_fraction,
            'latency_p50_us': summary['latency_p50_us'],
            'latency_p99_us': summary['latency_p99_us'],
            'latency_max_us': summary['latency_max_us'],
            'records_overflow': summary['overflow'], 'gains_id': summary['gains_id'],
            'gains_taken_k': summary['gains_taken_k'], 'scheduler': summary['scheduler'],
            'nonfinite_dropped': 0, 'saturated': 0,
            'applied_command': float(last['applied']) if last is not None else 0.0,
            'position': float(last['position']) if last is not None else 0.0,
            'velocity': float(last['velocity']) if last is not None else 0.0,
            'supply_pressure': p.supply_pressure, 'mass': p.mass, 'load_force': p.load_force,
        }
        status = common.diagnostic_status('plant: test stand', 'servo_ident_plant', level,
                                          message, fields)
        stamp = plant.get_clock().now().to_msg()
        plant._pub_diag.publish(DiagnosticArray(header=Header(stamp=stamp), status=[status]))

    def summary(self) -> dict:
        """Return the run's figures (:meth:`AttachedLoop.summary`) and the process CPU time."""
        out = self.loop.summary()
        if self._cpu_start is not None:
            out['process_cpu_s'] = time.process_time() - self._cpu_start
            out['cpu_us_per_sample'] = (out['process_cpu_s'] * 1e6 / out['sample']
                                        if out['sample'] else float('nan'))
        return out

    def close(self) -> None:
        """Stop the loop (after its cycle in progress) and log the run's figures once."""
        if self._closed:
            return
        self._closed = True
        self.loop.stop()
        # stdout, not the logger: the context may be gone already (Ctrl-C)
        print('loop summary: ' + json.dumps(self.summary()), flush=True)
