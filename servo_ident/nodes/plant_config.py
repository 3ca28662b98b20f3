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
The plant node's parameters: declarations, ranges, words, and the start-up cross-check.

Every ``PlantParams`` field (docs/plant.md) is a parameter with the range and description of
:func:`servo_ident.plant.describe`; the node's own parameters (time mode, watchdog, health
thresholds of :mod:`servo_ident.loop.scheduler`) come first. ``config/plant.yaml`` documents
the defaults.
"""

from typing import Any, Mapping, Optional

from servo_ident import recording
from servo_ident.loop import scheduler as sch
from servo_ident.nodes import common
from servo_ident.plant import describe, PlantParams, TestStand

MODES = ('realtime', 'lockstep')
#: What runs the samples: the node's Python timer, or the compiled loop with the MIAC attached.
LOOPS = ('python', 'compiled')
#: PlantParams fields that may change while the stand runs (state kept).
RUNTIME = frozenset(('mass', 'load_force', 'supply_pressure', 'supply_tau', 'bulk_modulus',
                     'leakage', 'friction_coulomb', 'friction_static', 'stribeck_velocity',
                     'viscous_friction', 'position_noise', 'force_noise', 'pressure_noise'))
HEALTH = ('health_window', 'health_warn_fraction', 'health_error_fraction')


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
    Spec('loop', 'python', 'What runs the samples in realtime mode: python = a ROS timer '
         'per sample, commands from /servo/command; compiled = one compiled loop thread at '
         "absolute deadlines running the MIAC's PID law itself (compose plant [identifier] "
         'miac, config/realtime.yaml; the 1 kHz layout, docs/design.md "The real-time '
         'loop").', choices=LOOPS, read_only=True),
    Spec('drain_period', 0.01, 'loop = compiled: wall seconds between two drains of the '
         "loop's records (identifier, redesign, topics; the new gains reach the loop at the "
         'next cycle after a drain).', 0.001, 1.0, read_only=True),
    Spec('publish_decimation', 1, 'loop = compiled: publish /servo/joint_states and '
         '/servo/applied_command for every n-th sample (1 = every sample); '
         '/servo/loop/records carries every record in one message per drain either way.',
         1, 1_000_000),
    Spec('rt_priority', 80, 'loop = compiled: SCHED_FIFO priority asked for the loop thread '
         '(needs CAP_SYS_NICE or an rtprio limit; refused: the default policy, reported in '
         '/diagnostics scheduler); 0 = do not ask.', 0, 99, read_only=True),
    Spec('seed', 0, 'Seed of the measurement noise: the same seed and commands give the '
         'same run.', 0, 2 ** 31 - 1, read_only=True),
    Spec('initial_position', 0.1, 'Initial piston position [m], at rest with the valve '
         'centred (at most the stroke).', 0.0, 5.0, read_only=True),
    Spec('command_timeout', 0.1, 'Watchdog: with no valid command for this long (plant '
         'time, s; in lockstep plus the wall time waited out in lockstep timeouts) the valve '
         'is centred.', 0.001, 60.0),
    Spec('lockstep_timeout', 0.1, 'Lockstep: wall seconds to wait for the command of a '
         'sample before holding the previous one (counted).', 1e-4, 60.0),
    Spec('lockstep_wait', 10.0, 'Lockstep: wall seconds to wait at start-up for '
         'lockstep_subscribers joint-state subscribers and a command publisher before starting '
         'anyway.', 0.0, 3600.0),
    Spec('lockstep_subscribers', 1, 'Lockstep: joint-state subscribers to wait for before '
         'the first sample (2 = the identifier and the MIAC: a sample sent before a reader '
         'is matched is lost to it, and the run would start a sample late).', 1, 100,
         read_only=True),
    Spec('publish_pressures', True, 'Publish the chamber pressures (FluidPressure).'),
    Spec('diagnostics_period', 0.5, 'Plant seconds between /diagnostics messages (realtime: '
         'and at least one per wall second).', 0.001, 3600.0),
    Spec('health_window', 1000, 'Health: the sliding window, in samples, over which the '
         'fractions of late (lockstep: timed-out) and of skipped samples are taken.',
         1, 10_000_000),
    Spec('health_warn_fraction', 0.01, 'Health: /diagnostics is WARN once late or skipped '
         'samples reach this fraction of the window.', 1e-6, 1.0),
    Spec('health_error_fraction', 0.1, 'Health: /diagnostics is ERROR once late or skipped '
         'samples reach this fraction of the window (>= health_warn_fraction).', 1e-6, 1.0),
    common.spec_from_option(recording.record_option(
        'joint_states, applied_command, the pressures and /diagnostics'), read_only=True),
)
PLANT_SPECS = _plant_specs()
SPECS = NODE_SPECS + PLANT_SPECS
PLANT_FIELDS = frozenset(s.name for s in PLANT_SPECS)


def plant_params(cfg: Mapping[str, Any]) -> PlantParams:
    """Return the PlantParams of a parameter configuration (``supply_tau`` 0 = None)."""
    fields = {name: cfg[name] for name in PLANT_FIELDS}
    fields['supply_tau'] = fields['supply_tau'] or None
    return PlantParams(**fields)


def thresholds(cfg: Mapping[str, Any]) -> sch.HealthThresholds:
    """Return the health thresholds of a parameter configuration."""
    return sch.HealthThresholds(cfg['health_window'], cfg['health_warn_fraction'],
                                cfg['health_error_fraction'])


def config_problem(cfg: Mapping[str, Any]) -> Optional[str]:
    """Return why a complete configuration cannot run, or None when it can."""
    try:
        params = plant_params(cfg)
        thresholds(cfg)
    except ValueError as exc:
        return str(exc)
    if cfg['loop'] == 'compiled' and cfg['mode'] != 'realtime':
        return f"loop compiled runs in real time: mode must be realtime, got {cfg['mode']!r}"
    if cfg['initial_position'] > params.stroke:
        return (f'initial_position ({cfg["initial_position"]:g} m) must be within the stroke '
                f'({params.stroke:g} m)')
    return None


def change_plant(stand: TestStand, changes: Mapping[str, Any]) -> str:
    """Apply the PlantParams fields among ``changes`` to ``stand``; return what changed."""
    fields = {k: v for k, v in changes.items() if k in PLANT_FIELDS}
    if not fields:
        return ''
    if 'supply_tau' in fields:
        fields['supply_tau'] = fields['supply_tau'] or None
    old = stand.params
    new = stand.set_params(**fields)
    return ', '.join(f'{k} {getattr(old, k)} -> {getattr(new, k)}' for k in sorted(fields))
