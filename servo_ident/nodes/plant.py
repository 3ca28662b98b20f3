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
The ``plant`` node: the simulated electro-hydraulic test stand (issue 3).

    ros2 run servo_ident plant --ros-args --params-file config/plant.yaml

Subscribes ``/servo/command`` (std_msgs/Float64, normalised valve command -1..1 = +-10 V,
reliable, depth 50). Publishes, stamped with the sample instant ``t_k``:

- ``/servo/joint_states``    sensor_msgs/JointState ``[piston]``: position [m], velocity
  (backward difference) [m/s], effort = measured load force [N]; reliable, depth 50
- ``/servo/applied_command`` sensor_msgs/JointState ``[valve]``: position = the command the
  D/A held over ``[t_k, t_k + T_s)``, same stamp as that sample's joint state
- ``/servo/pressure_a``, ``/servo/pressure_b``  sensor_msgs/FluidPressure [Pa] of the
  chambers (sensor-data QoS; ``publish_pressures``)
- ``/clock``                 rosgraph_msgs/Clock, lockstep mode only
- ``/diagnostics``           diagnostic_msgs/DiagnosticArray: watchdog, counters, state

Time modes (design.md "Time"):

- ``realtime``: a steady wall-clock timer at the sample time; each sample holds the latest
  command (zero-order hold). A sample for which no new command arrived during the previous
  period counts as late. Stamps are the start time plus ``k T_s``; a callback that comes
  late integrates every sample that is due.
- ``lockstep``: the plant publishes sample ``k`` (``/clock`` = ``t_k`` first), waits for
  the first command that arrives after that, applies it over ``[t_k, t_k+1)`` and publishes
  sample ``k + 1`` at once; if none arrives within ``lockstep_timeout`` wall seconds it holds
  the previous command (counted), and the late answer to that sample, when it comes, is
  counted as stale and not applied to a later sample (the controller answers every sample
  in order, so the plant counts the answers it is owed). Stamps start at 0. Every other
  node runs with ``use_sim_time``. Lockstep starts once a joint-state subscriber and a
  command publisher are present (or after ``lockstep_wait``).

Watchdog: when no valid command has come for ``command_timeout`` seconds of plant time
(samples times ``T_s``; in lockstep the wall time spent waiting out ``lockstep_timeout`` counts
too, so a dead controller is noticed within ``command_timeout + lockstep_timeout`` of wall
time, not after ``command_timeout / T_s`` timeouts), the valve is centred, the log says so
once and the diagnostics stay at WARN until commands return. Non-finite commands are
dropped and counted.

Load mass, load force, supply pressure (and the friction, leakage, bulk modulus and noise
parameters) can change at run time: the physical state carries over, no jump.
"""

import math
import time
from typing import Any, Dict, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState

from servo_ident import recording
from servo_ident.nodes import common
from servo_ident.plant import describe, initial_state, Measurement, PlantParams, TestStand
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64

MODES = ('realtime', 'lockstep')
#: PlantParams fields that may change while the stand runs (state kept).
RUNTIME = frozenset(('mass', 'load_force', 'supply_pressure', 'supply_tau', 'bulk_modulus',
                     'leakage', 'friction_coulomb', 'friction_static', 'stribeck_velocity',
                     'viscous_friction', 'position_noise', 'force_noise', 'pressure_noise'))
#: A realtime callback integrates at most this many overdue samples; beyond, it resyncs.
MAX_CATCH_UP = 100
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE)


def _supply_tau(v: float) -> Optional[str]:
    return None if v == 0.0 or v >= 1e-3 else f'must be 0 (constant supply) or >= 0.001 s, got {v}'


def _plant_specs():
    """Return one ParamSpec per PlantParams field (range and words from ``describe``)."""
    specs = []
    for name, row in describe().items():
        default, low, check = row['default'], row['low'], None
        unit = f' [{row["unit"]}]' if row['unit'] else ''
        text = row['doc'].rstrip('.') + unit + '.'
        if name == 'supply_tau':
            default, low, check = 0.0, 0.0, _supply_tau
            text = ('Time constant of the first-order regulated supply [s]; 0 = constant '
                    'supply pressure.')
        text += ' Changeable at run time (state kept).' if name in RUNTIME else ''
        specs.append(common.ParamSpec(name, default, text, low, row['high'], check=check,
                                      read_only=name not in RUNTIME))
    return tuple(specs)


Spec = common.ParamSpec
NODE_SPECS = (
    Spec('mode', 'realtime', 'Time mode: realtime = wall-clock timer at the sample time; '
         'lockstep = advance when the command for the current sample arrives (or '
         'lockstep_timeout passes), publish /clock.', choices=MODES, read_only=True),
    Spec('seed', 0, 'Seed of the measurement noise: the same seed and commands give the '
         'same run.', 0, 2 ** 31 - 1, read_only=True),
    Spec('initial_position', 0.1, 'Initial piston position [m], at rest with the valve '
         'centred (at most the stroke).', 0.0, 5.0, read_only=True),
    Spec('command_timeout', 0.1, 'Watchdog: with no valid command for this long (plant '
         'time, s; in lockstep plus the wall time waited out in lockstep timeouts) the valve '
         'is centred.', 0.001, 60.0),
    Spec('lockstep_timeout', 0.1, 'Lockstep: wall seconds to wait for the command of a '
         'sample before holding the previous one (counted).', 1e-4, 60.0),
    Spec('lockstep_wait', 10.0, 'Lockstep: wall seconds to wait at start-up for a '
         'joint-state subscriber and a command publisher before starting anyway.',
         0.0, 3600.0),
    Spec('publish_pressures', True, 'Publish the chamber pressures (FluidPressure).'),
    Spec('diagnostics_period', 0.5, 'Plant seconds between /diagnostics messages (and at '
         'least one per wall second).', 0.001, 3600.0),
    recording.record_spec('joint_states, applied_command, the pressures and /diagnostics'),
)
PLANT_SPECS = _plant_specs()
SPECS = NODE_SPECS + PLANT_SPECS
PLANT_FIELDS = frozenset(s.name for s in PLANT_SPECS)


def plant_params(cfg: Mapping[str, Any]) -> PlantParams:
    """Return the PlantParams of a parameter configuration (``supply_tau`` 0 = None)."""
    fields = {name: cfg[name] for name in PLANT_FIELDS}
    fields['supply_tau'] = fields['supply_tau'] or None
    return PlantParams(**fields)


def config_problem(cfg: Mapping[str, Any]) -> Optional[str]:
    """Return why a complete configuration cannot run, or None when it can."""
    try:
        params = plant_params(cfg)
    except ValueError as exc:
        return str(exc)
    if cfg['initial_position'] > params.stroke:
        return (f'initial_position ({cfg["initial_position"]:g} m) must be within the stroke '
                f'({params.stroke:g} m)')
    return None


class Plant(Node):
    """The simulated test stand over ROS 2 (module docstring: topics, modes, watchdog)."""

    executable = 'plant'

    def __init__(self, **kwargs) -> None:
        super().__init__('plant', **kwargs)
        self._ready = False
        cfg = common.configure(self, SPECS, self._cross_check, config_problem)
        self._cfg: Dict[str, Any] = cfg
        params = plant_params(cfg)
        started = time.monotonic()
        self._stand = TestStand(params, seed=cfg['seed'],
                                x0=initial_state(params, cfg['initial_position']))
        TestStand(params).step(0.0)  # compile or load the physics kernel now, not at t_0
        self.jit_seconds = time.monotonic() - started
        self._ts_ns = int(round(params.sample_time * 1e9))
        self._lockstep = cfg['mode'] == 'lockstep'

        # counters (read by tests, reported on /diagnostics)
        self.n_commands = 0          # valid commands received
        self.n_nonfinite = 0         # non-finite commands dropped
        self.n_saturated = 0         # commands outside -1..1 (the D/A saturates them)
        self.n_late = 0              # realtime: samples without a fresh command
        self.n_timeouts = 0          # lockstep: samples advanced after lockstep_timeout
        self.n_stale = 0             # lockstep: late answers to samples already timed out
        self._owed = 0               # lockstep: published samples not answered yet
        self.n_watchdog = 0          # watchdog trips
        self.n_resync = 0            # realtime: overdue samples skipped (machine too slow)
        self._command = 0.0
        self._last_command_k = 0
        self._timeout_silence = 0.0  # lockstep: wall s waited out in timeouts since a command
        self._fresh = False
        self.watchdog_active = False
        self.last: Optional[Measurement] = None
        self._awaiting = False
        self._started = False
        self._published_at = 0.0
        self._next_diag_k = 0
        self._diag_wall = time.monotonic()

        qos = common.SAMPLE_QOS
        self._recorder = recording.open_for(self, cfg['record'])

        def tap(publisher):
            return recording.tap(self._recorder, self, publisher)

        self._pub_joint = tap(self.create_publisher(JointState, '/servo/joint_states', qos))
        self._pub_applied = tap(self.create_publisher(JointState, '/servo/applied_command',
                                                      qos))
        self._pub_pa = tap(self.create_publisher(FluidPressure, '/servo/pressure_a',
                                                 common.SENSOR_QOS))
        self._pub_pb = tap(self.create_publisher(FluidPressure, '/servo/pressure_b',
                                                 common.SENSOR_QOS))
        self._pub_diag = tap(self.create_publisher(DiagnosticArray, '/diagnostics',
                                                   common.DIAGNOSTICS_QOS))
        self._pub_clock = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self._lockstep else None)
        self._sub_command = self.create_subscription(Float64, '/servo/command',
                                                     self._on_command, qos)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._joint_msg = JointState(name=['piston'], position=[0.0], velocity=[0.0],
                                     effort=[0.0])
        self._applied_msg = JointState(name=['valve'], position=[0.0])
        if self._lockstep:
            self._t0_ns = 0
            self._wait_until = time.monotonic() + cfg['lockstep_wait']
            self._timeout_timer = self.create_timer(cfg['lockstep_timeout'], self._on_timeout,
                                                    clock=self._steady)
            self._start_timer = self.create_timer(0.01, self._on_start_check,
                                                  clock=self._steady)
        else:
            self._t0_ns = self.get_clock().now().nanoseconds
            self._t0_wall = time.monotonic()
            self.create_timer(params.sample_time, self._on_tick, clock=self._steady)
        self.create_timer(1.0, self._on_wall_second, clock=self._steady)
        self.add_post_set_parameters_callback(self._post_set)
        self._ready = True
        self.get_logger().info(
            f'{cfg["mode"]} stand at {1.0 / params.sample_time:g} Hz, {params.substeps} RK4 '
            f'substeps, mass {params.mass:g} kg, load {params.load_force:g} N, supply '
            f'{params.supply_pressure / 1e5:g} bar; physics ready in {self.jit_seconds:.2f} s')

    # -- views for tests and benchmarks -------------------------------------------------

    @property
    def stand(self) -> TestStand:
        """Return the simulated stand, with its state, parameters and time."""
        return self._stand

    @property
    def last_command_sample(self) -> int:
        """Return the index of the sample the latest valid command arrived for."""
        return self._last_command_k

    # -- parameters ---------------------------------------------------------------------

    def _cross_check(self, proposed: Mapping[str, Any]) -> Optional[str]:
        if not self._ready:
            return None  # during declaration; the whole set is checked after it
        return config_problem({**self._cfg, **proposed})

    def _post_set(self, params) -> None:
        changes = {p.name: p.value for p in params if p.name in self._cfg}
        old = self._stand.params
        self._cfg.update(changes)
        plant_changes = {k: v for k, v in changes.items() if k in PLANT_FIELDS}
        if plant_changes:
            if 'supply_tau' in plant_changes:
                plant_changes['supply_tau'] = plant_changes['supply_tau'] or None
            new = self._stand.set_params(**plant_changes)
            text = ', '.join(f'{k} {getattr(old, k)} -> {getattr(new, k)}'
                             for k in sorted(plant_changes))
            self.get_logger().info(f'plant changed at t = {self._stand.t:.4f} s: {text} '
                                   f'(state kept)')
        if 'lockstep_timeout' in changes and self._lockstep:
            self._timeout_timer.cancel()
            self.destroy_timer(self._timeout_timer)
            self._timeout_timer = self.create_timer(changes['lockstep_timeout'],
                                                    self._on_timeout, clock=self._steady)

    # -- commands -----------------------------------------------------------------------

    def _on_command(self, msg: Float64) -> None:
        u = msg.data
        if not math.isfinite(u):
            self.n_nonfinite += 1
            return
        self.n_commands += 1
        if abs(u) > 1.0:
            self.n_saturated += 1
        self._command = u
        self._fresh = True
        self._last_command_k = self._stand.k
        self._timeout_silence = 0.0
        if self.watchdog_active:
            self.watchdog_active = False
            self.get_logger().info(f'commands again at t = {self._stand.t:.4f} s: watchdog '
                                   f'released')
        if self._lockstep:
            if self._owed > 1:
                # the late answer to a sample that timed out: applying it to the current
                # sample would shift every later command by one sample; it only updates the
                # value held on the next timeout
                self._owed -= 1
                self.n_stale += 1
                return
            self._owed = 0
            if self._awaiting:
                self._advance()

    def _held_command(self) -> float:
        """Return the command for the current sample, centring the valve on a timeout."""
        silent = ((self._stand.k - self._last_command_k) * self._stand.params.sample_time
                  + self._timeout_silence)
        if silent >= self._cfg['command_timeout'] - 1e-12:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.n_watchdog += 1
                self.get_logger().warning(
                    f'no command for {silent:.3f} s (command_timeout '
                    f'{self._cfg["command_timeout"]:g} s) at t = {self._stand.t:.4f} s: '
                    f'valve centred')
                self._publish_diagnostics()
            return 0.0
        return self._command

    # -- realtime -----------------------------------------------------------------------

    def _on_tick(self) -> None:
        due = int((time.monotonic() - self._t0_wall) / self._stand.params.sample_time) + 1
        backlog = due - self._stand.k
        if backlog > MAX_CATCH_UP:
            skipped = backlog - MAX_CATCH_UP
            self.n_resync += skipped
            self._t0_wall += skipped * self._stand.params.sample_time
            self.get_logger().warning(f'{skipped} samples behind real time: resynchronised',
                                      throttle_duration_sec=5.0)
            backlog = MAX_CATCH_UP
        for _ in range(backlog):
            if self.n_commands and not self._fresh and not self.watchdog_active:
                self.n_late += 1
            self._fresh = False
            self._step(self._held_command())

    def _step(self, command: float) -> None:
        """Run one sample: publish its readings, integrate, publish the applied command."""
        meas = self._stand.measure()
        stamp = common.ns_to_stamp(self._t0_ns + meas.k * self._ts_ns)
        # the readings go out before the integration: they are the sample instant's, and
        # the controller's time to answer starts now
        self._publish_readings(meas, stamp)
        meas = self._stand.step(command)
        self._applied_msg.header.stamp = stamp
        self._applied_msg.position[0] = meas.applied_command
        self._pub_applied.publish(self._applied_msg)
        self.last = meas
        self._maybe_diagnostics()

    # -- lockstep -----------------------------------------------------------------------

    def _publish_sample(self) -> None:
        """Publish /clock and the readings of the current sample, then wait for its command."""
        meas = self._stand.measure()
        stamp = common.ns_to_stamp(self._t0_ns + meas.k * self._ts_ns)
        self._pub_clock.publish(ClockMsg(clock=stamp))
        self._awaiting = True
        self._owed += 1
        self._fresh = False
        self._published_at = time.monotonic()
        self._publish_readings(meas, stamp)
        self._timeout_timer.reset()

    def _advance(self) -> None:
        """Apply the command for the current sample, then publish the next sample."""
        self._awaiting = False
        meas = self._stand.step(self._held_command())
        if self.watchdog_active:
            self._owed = 0  # the controller counts as absent: nothing it sent is owed
        self._applied_msg.header.stamp = common.ns_to_stamp(self._t0_ns + meas.k * self._ts_ns)
        self._applied_msg.position[0] = meas.applied_command
        self._pub_applied.publish(self._applied_msg)
        self.last = meas
        self._maybe_diagnostics()
        self._publish_sample()

    def _on_start_check(self) -> None:
        peers = (self._pub_joint.get_subscription_count() > 0
                 and self._sub_command.get_publisher_count() > 0)
        if peers or time.monotonic() >= self._wait_until:
            self._start_timer.cancel()
            self._started = True
            self.get_logger().info('lockstep started' + ('' if peers else
                                   ' without peers (lockstep_wait passed)'))
            self._publish_sample()

    def _on_timeout(self) -> None:
        if self._awaiting and (time.monotonic() - self._published_at
                               >= self._cfg['lockstep_timeout'] * 0.999):
            self.n_timeouts += 1
            self._timeout_silence += time.monotonic() - self._published_at
            self._advance()

    # -- outputs ------------------------------------------------------------------------

    def _publish_readings(self, meas: Measurement, stamp) -> None:
        msg = self._joint_msg
        msg.header.stamp = stamp
        msg.position[0] = meas.position
        msg.velocity[0] = meas.velocity
        msg.effort[0] = meas.force
        self._pub_joint.publish(msg)
        if self._cfg['publish_pressures']:
            var = self._stand.params.pressure_noise ** 2
            self._pub_pa.publish(FluidPressure(header=msg.header, fluid_pressure=meas.pressure_a,
                                               variance=var))
            self._pub_pb.publish(FluidPressure(header=msg.header, fluid_pressure=meas.pressure_b,
                                               variance=var))

    def _maybe_diagnostics(self) -> None:
        if self._stand.k >= self._next_diag_k:
            period = self._cfg['diagnostics_period'] / self._stand.params.sample_time
            self._next_diag_k = self._stand.k + max(int(round(period)), 1)
            self._publish_diagnostics()

    def _on_wall_second(self) -> None:
        if time.monotonic() - self._diag_wall >= 0.999:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self._diag_wall = time.monotonic()
        stand, p = self._stand, self._stand.params
        if self.watchdog_active:
            level = DiagnosticStatus.WARN[0]
            message = (f'watchdog: no command for {self._cfg["command_timeout"]:g} s, valve '
                       f'centred')
        elif self._lockstep and not self._started:
            level, message = DiagnosticStatus.OK[0], 'lockstep: waiting for peers'
        else:
            level, message = DiagnosticStatus.OK[0], f'running ({self._cfg["mode"]})'
        x = stand.state
        fields = {
            'mode': self._cfg['mode'], 'sample': stand.k, 'time': stand.t,
            'watchdog_active': self.watchdog_active, 'watchdog_trips': self.n_watchdog,
            'commands': self.n_commands, 'nonfinite_dropped': self.n_nonfinite,
            'saturated': self.n_saturated, 'late_commands': self.n_late,
            'lockstep_timeouts': self.n_timeouts, 'stale_commands': self.n_stale,
            'resynced_samples': self.n_resync,
            'applied_command': self.last.applied_command if self.last else 0.0,
            'position': float(x[4]), 'velocity': float(x[5]),
            'pressure_a': float(x[2]), 'pressure_b': float(x[3]),
            'supply_pressure': self.last.true_supply if self.last else p.supply_pressure,
            'mass': p.mass, 'load_force': p.load_force,
        }
        status = common.diagnostic_status('plant: test stand', 'servo_ident_plant', level,
                                          message, fields)
        self._pub_diag.publish(DiagnosticArray(header=self._joint_msg.header, status=[status]))

    def close(self) -> None:
        """Close the bag of ``record`` (called by common.run and the test harness)."""
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()


def main(args=None) -> int:
    """Run the plant node (``ros2 run servo_ident plant``)."""
    return common.run(Plant, args)


if __name__ == '__main__':
    raise SystemExit(main())
