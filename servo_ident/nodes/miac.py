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
The ``miac`` node: model identification adaptive control of the piston position (issue 5).

    ros2 run servo_ident miac --ros-args --params-file config/miac.yaml

The paper's Fig. 1 loop: every control cycle (one ``/servo/joint_states`` sample; in
lockstep the plant waits for this node's command) the running controller takes one step of
the velocity-form executor :class:`~servo_ident.control.pid.IncrementalPid` and the command
goes out; then the newest identified model goes through
:class:`~servo_ident.control.supervision.Supervisor` (health, model checks, the tuning rule,
the closed-loop pole guard, the rate limit) and the controller it returns runs from the next
cycle. The redesign thus stays off the sample-to-command latency; the gains are one cycle
behind the model. The cost of the cycle (PID + retune + guard) is measured every cycle.

Subscribes:

- ``/servo/joint_states``  sensor_msgs/JointState (reliable, depth 50): the measured
  position (joint ``y_joint``); its stamp is the sample instant and the node's time base
- ``/servo/ident/theta``   std_msgs/Float64MultiArray ``[a1..a_na, b1..b_nb]`` (reliable)
- ``/servo/ident/error``   std_msgs/Float64: a-priori prediction error (its trend is part of
  the estimator health)
- ``/diagnostics``         diagnostic_msgs/DiagnosticArray: the identifier's status
  (``identifier_status``) gives excitation, trace(P) and the whiteness verdict

Publishes:

- ``/servo/command``       std_msgs/Float64, valve command -1..1 (reliable, depth 50)
- ``/servo/reference``     std_msgs/Float64, position reference [m] (the open-loop
  excitation in ``open_loop`` mode)
- ``/servo/miac/gains``    std_msgs/Float64MultiArray ``[kp, ki, kd]`` of the running
  controller (parallel gains of its ``Q``; the full ``Q``, ``R~`` are on /diagnostics)
- ``/servo/miac/state``    std_msgs/Float64MultiArray, one record per cycle, labelled in
  ``layout.dim[0].label`` (:data:`STATE_LABELS`): sample time, reference, position, error,
  command, dither, gains, predicted closed-loop pole radius, source, saturation, cost
- ``/diagnostics``         every ``diagnostics_period`` of sample time (and once a wall
  second while no samples come): gains, the last decision and rejection with their reasons,
  counts per reason, cost median/max [us], dropped inputs

``tuning`` selects where the gains come from: ``adaptive`` (the supervisor, every cycle),
``model`` (the rule applied once to ``model_theta``, then frozen: the fixed-PID baseline of
the demo) or ``manual`` (``kp``, ``ki``, ``kd``). Gains, rule, targets and the supervision
thresholds can be changed at run time; manual gains that the identified model predicts
unstable are refused with the predicted pole radius as the reason.
"""

import array
import math
import re
import time
from typing import Any, Dict, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from servo_ident import recording
from servo_ident.control.closed_loop import spectral_radius
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pid import IncrementalPid
from servo_ident.control.pole_placement import STRUCTURES
from servo_ident.control.supervision import Health, Supervisor, SupervisorConfig
from servo_ident.control.tuning import design, RULES
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.nodes import common
from servo_ident.reference import DITHERS, ReferenceGenerator, SHAPES
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray, Header, MultiArrayDimension

MODES = ('closed_loop', 'open_loop')
TUNINGS = ('adaptive', 'model', 'manual')
INTEGRATING = ('any', 'expected', 'refused')

#: Layout of ``/servo/miac/state``.
STATE_LABELS = ('time', 'reference', 'position', 'error', 'command', 'dither', 'kp', 'ki',
                'kd', 'radius', 'source', 'saturated', 'cost_us')
#: ``/servo/miac/state``: reliable with a deep writer history, so a recorder in another process
#: that falls behind for a moment still gets every cycle.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)
#: ``source`` codes in ``/servo/miac/state``.
SOURCES = {'safe': 0.0, 'adapted': 1.0, 'held': 2.0, 'model': 3.0, 'manual': 4.0}


def _positive(v: float) -> Optional[str]:
    return None if v > 0.0 else f'must be > 0, got {v}'


def _frequencies(v: Any) -> Optional[str]:
    if isinstance(v, (str, bytes)) or not all(
            isinstance(x, float) and math.isfinite(x) and x > 0.0 for x in v) or not len(v):
        return f'must be a non-empty list of positive frequencies in Hz, got {list(v)!r}'
    return None


def _numbers(v: Any) -> Optional[str]:
    if v is None:
        return None
    if isinstance(v, (str, bytes)) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v):
        return f'must be a list of finite numbers (empty = none), got {v!r}'
    return None


Spec = common.ParamSpec
SPECS = (
    # -- loop ---------------------------------------------------------------------------
    Spec('mode', 'closed_loop', 'closed_loop: the controller tracks the position reference; '
         'open_loop: the excitation (open_loop_offset/amplitude, same shape) plus the dither '
         'goes straight to the valve, for identification experiments.', choices=MODES),
    Spec('tuning', 'adaptive', 'Where the gains come from: adaptive = the rule applied to '
         'the identified model every cycle, through the supervisor; model = the rule '
         'applied once to model_theta, then frozen (the fixed-PID baseline); manual = kp, '
         'ki, kd.', choices=TUNINGS),
    Spec('rule', 'pole_placement', 'Tuning rule (tuning.md).', choices=tuple(RULES)),
    common.ArraySpec('model_theta', [], 'tuning = model: the model [a1..a_na, b1..b_nb] the rule '
                     'is applied to once; empty = none.', check=_numbers),
    Spec('na', 3, 'Number of a coefficients of the identified model.', 1, 20,
         read_only=True),
    Spec('nb', 3, 'Number of b coefficients of the identified model.', 1, 20,
         read_only=True),
    Spec('delay', 0, 'Extra input delay d of the identified model [samples].', 0, 100,
         read_only=True),
    Spec('sample_time', 0.001, 'Sample time T0 of the model and the loop [s].', 1e-4, 0.1,
         read_only=True),
    Spec('u_min', -1.0, 'Lower command limit (valve, normalised).', -1.0, 0.0),
    Spec('u_max', 1.0, 'Upper command limit (valve, normalised).', 0.0, 1.0),
    Spec('y_joint', 'piston', 'Joint of the controlled position in /servo/joint_states '
         "('' = the first entry)."),
    # -- reference and dither -----------------------------------------------------------
    Spec('reference_shape', 'sine', "Reference shape (sine = the paper's excitation).",
         choices=SHAPES),
    Spec('reference_offset', 0.1, 'Reference offset [m] (mid-stroke).', -10.0, 10.0),
    Spec('reference_amplitude', 0.03, 'Reference amplitude [m] (step: its height).',
         -10.0, 10.0),
    Spec('reference_frequency', 0.5, 'Sine / square frequency [Hz].', 1e-4, 500.0),
    Spec('reference_frequencies', [0.2, 0.5, 1.0], 'Multisine lines [Hz].',
         check=_frequencies),
    Spec('reference_start', 0.0, 'Step instant [s] after the first sample.', 0.0, 1e6),
    Spec('open_loop_offset', 0.0, 'open_loop: excitation offset (normalised command).',
         -1.0, 1.0),
    Spec('open_loop_amplitude', 0.1, 'open_loop: excitation amplitude (normalised).',
         -1.0, 1.0),
    Spec('dither', 'prbs', 'Dither added to the command for persistent excitation: prbs '
         '(+-amplitude, bit time dither_clock), noise (uniform) or none.', choices=DITHERS),
    Spec('dither_amplitude', 0.02, 'Dither amplitude (normalised command).', 0.0, 1.0),
    Spec('dither_clock', 0.005, 'Dither bit / hold time [s]: a few samples puts its power '
         'in the band of the loop and the resonance.', 1e-4, 10.0),
    Spec('seed', 0, 'Seed of the dither (and of random multisine phases).', 0, 2 ** 31 - 1),
    # -- rule targets -------------------------------------------------------------------
    Spec('omega', 2.0 * math.pi * 5.0, 'pole_placement: natural frequency of the dominant '
         'closed-loop pair [rad/s].', 0.1, 1e4),
    Spec('zeta', 0.9, 'pole_placement: damping of the dominant pair.', 0.05, 5.0),
    Spec('resonance_zeta', 0.3, 'pole_placement: damping given to fast, lightly damped '
         'open-loop pairs (the hydraulic resonance); 0 = move them to the origin.', 0.0, 1.0),
    Spec('structure', 'minimal', 'pole_placement: minimal = the controller of minimal '
         'degree that places every pole; pid = PID with gamma, extra poles free.',
         choices=STRUCTURES),
    Spec('dahlin_time_constant', 0.05, 'dahlin: closed-loop time constant B [s].',
         1e-4, 100.0),
    Spec('simc_tau_c', 0.0, 'simc: closed-loop time constant tau_c [s]; 0 = chosen from '
         'simc_gain_margin.', 0.0, 100.0),
    Spec('simc_gain_margin', 3.0, 'simc: gain margin kept by the automatic tau_c (> 1).',
         1.0, 100.0, check=lambda v: None if v > 1.0 else f'must be > 1, got {v}'),
    # -- gains --------------------------------------------------------------------------
    Spec('kp', 5.0, 'tuning = manual: proportional gain [1/m].', -1e6, 1e6),
    Spec('ki', 0.0, 'tuning = manual: integral gain [1/(m s)].', -1e8, 1e8),
    Spec('kd', 0.0, 'tuning = manual: derivative gain [s/m].', -1e4, 1e4),
    Spec('safe_kp', 10.0, 'Safe gains, run until a model is trusted (and the fall-back): '
         'proportional [1/m].', -1e6, 1e6),
    Spec('safe_ki', 0.0, 'Safe integral gain [1/(m s)].', -1e8, 1e8),
    Spec('safe_kd', 0.0, 'Safe derivative gain [s/m].', -1e4, 1e4),
    # -- supervision --------------------------------------------------------------------
    Spec('radius', 0.999, 'Largest accepted predicted closed-loop pole modulus, in (0, 1).',
         0.0, 1.0, check=lambda v: None if 0.0 < v < 1.0 else f'must be in (0, 1), got {v}'),
    Spec('trust_cycles', 100, 'Consecutive healthy cycles before the first adapted gains.',
         1, 10_000_000),
    Spec('max_rel_change', 0.05, 'Largest relative change of the gains per cycle; 0 = no '
         'rate limit.', 0.0, 100.0),
    Spec('excitation_min', 0.0, "Identifier's excitation (smallest eigenvalue) must be above "
         'this to retune.', 0.0, 1e12),
    Spec('trace_max', 0.0, "Identifier's trace(P) must be at most this to retune; 0 = no "
         'bound.', 0.0, 1e15),
    Spec('error_trend_max', 3.0, 'Recent over long-run prediction-error power must be at '
         'most this to retune.', 0.0, 1e6, check=_positive),
    Spec('error_fast', 50, 'Memory of the recent prediction-error power [samples].',
         1, 1_000_000),
    Spec('error_slow', 2000, 'Memory of the long-run prediction-error power [samples].',
         2, 10_000_000),
    Spec('require_white', False, "Retune only while the identifier's residuals are white."),
    Spec('use_health', True, "Read the estimator health from the identifier's "
         '/diagnostics; false = excitation and trace(P) are not checked.'),
    Spec('identifier_status', 'identifier: estimator', 'Name of the identifier status in '
         '/diagnostics.'),
    Spec('gain_sign', 1, 'Expected sign of the process gain B(1) (+1: a positive command '
         'extends the cylinder); 0 = the sign of the first trusted model.', -1, 1),
    Spec('zero_gain_tol', 1e-3, 'Relative |B(1)| below which the model has no gain.',
         0.0, 1.0),
    Spec('common_factor_tol', 1e-2, 'Pole-zero distance in the z-plane below which the '
         'model has a common factor.', 0.0, 1.0),
    Spec('integrating', 'expected', 'expected: refuse models that are not integrating '
         '(the position of a cylinder is); refused: refuse integrating ones; any: no '
         'check.', choices=INTEGRATING),
    Spec('integrating_tol', 0.01, 'Tolerance of the integrating test |A(1)/A~(1)|.',
         0.0, 1.0),
    Spec('theta_timeout', 0.1, 'Sample time without a new theta after which the model is '
         'stale: the last good gains are held.', 1e-3, 3600.0),
    Spec('overrun_skip', True, 'Wall-clock time only (use_sim_time false): skip the redesign '
         'of a cycle whose joint state was queued (it came less than half its stamp '
         'spacing after the previous one); its command still goes out, with the running '
         'gains. A backlog after a stall then drains at the cost of the PID alone.'),
    Spec('health_timeout', 2.0, "Sample time without the identifier's status after which "
         'the health is stale: the last good gains are held.', 1e-3, 3600.0),
    # -- outputs ------------------------------------------------------------------------
    Spec('publish_state', True, 'Publish /servo/miac/state every cycle.'),
    Spec('diagnostics_period', 0.5, 'Sample time between /diagnostics messages [s].',
         0.001, 3600.0),
    Spec('cost_window', 1000, 'Cycles in the cost statistics on /diagnostics.',
         1, 1_000_000),
    recording.record_spec('command, reference, gains, state and /diagnostics'),
)

#: Parameters of the reference generator.
REFERENCE = frozenset(('mode', 'reference_shape', 'reference_offset', 'reference_amplitude',
                       'reference_frequency', 'reference_frequencies', 'reference_start',
                       'open_loop_offset', 'open_loop_amplitude', 'dither',
                       'dither_amplitude', 'dither_clock', 'seed'))
#: Parameters of the supervisor (rule, targets, thresholds).
SUPERVISION = frozenset(('rule', 'omega', 'zeta', 'resonance_zeta', 'structure',
                         'dahlin_time_constant', 'simc_tau_c', 'simc_gain_margin', 'radius',
                         'trust_cycles', 'max_rel_change', 'excitation_min', 'trace_max',
                         'error_trend_max', 'require_white', 'gain_sign', 'zero_gain_tol',
                         'common_factor_tol', 'integrating', 'integrating_tol'))
#: Parameters that select or define the running gains.
GAINS = frozenset(('tuning', 'model_theta', 'kp', 'ki', 'kd', 'safe_kp', 'safe_ki',
                   'safe_kd', 'u_min', 'u_max'))
_NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?')


# ------------------------------------------------------------------------ configuration
def structure_of(cfg: Mapping[str, Any]) -> ArxStructure:
    """Return the ARX structure of the identified model."""
    return ArxStructure(na=cfg['na'], nb=cfg['nb'], d=cfg['delay'])


def rule_targets(cfg: Mapping[str, Any]) -> Dict[str, Any]:
    """Return the targets of the configured rule from the parameters."""
    rule = cfg['rule']
    if rule == 'pole_placement':
        return {'omega': cfg['omega'], 'zeta': cfg['zeta'],
                'resonance_zeta': cfg['resonance_zeta'] or None,
                'structure': cfg['structure']}
    if rule == 'dahlin':
        return {'time_constant': cfg['dahlin_time_constant']}
    if rule == 'simc':
        return {'tau_c': cfg['simc_tau_c'] or None, 'gain_margin': cfg['simc_gain_margin']}
    return {}


def supervisor_config(cfg: Mapping[str, Any]) -> SupervisorConfig:
    """Return the SupervisorConfig of the parameters (ValueError with the reason)."""
    return SupervisorConfig(
        rule=cfg['rule'], targets=rule_targets(cfg), radius=cfg['radius'],
        excitation_min=cfg['excitation_min'],
        trace_max=cfg['trace_max'] if cfg['trace_max'] > 0.0 else math.inf,
        error_trend_max=cfg['error_trend_max'], require_white=cfg['require_white'],
        trust_cycles=cfg['trust_cycles'],
        max_rel_change=cfg['max_rel_change'] if cfg['max_rel_change'] > 0.0 else math.inf,
        gain_sign=cfg['gain_sign'] or None, zero_gain_tol=cfg['zero_gain_tol'],
        common_factor_tol=cfg['common_factor_tol'],
        integrating={'any': None, 'expected': True, 'refused': False}[cfg['integrating']],
        integrating_tol=cfg['integrating_tol'])


def reference_generator(cfg: Mapping[str, Any]) -> ReferenceGenerator:
    """Return the reference and dither generator of the parameters."""
    closed = cfg['mode'] == 'closed_loop'
    return ReferenceGenerator(
        cfg['reference_shape'],
        offset=cfg['reference_offset'] if closed else cfg['open_loop_offset'],
        amplitude=cfg['reference_amplitude'] if closed else cfg['open_loop_amplitude'],
        frequency=cfg['reference_frequency'], frequencies=cfg['reference_frequencies'],
        start_time=cfg['reference_start'], dither=cfg['dither'],
        dither_amplitude=cfg['dither_amplitude'], dither_clock=cfg['dither_clock'],
        seed=cfg['seed'])


def safe_design(cfg: Mapping[str, Any]) -> Design:
    """Return the safe controller of the parameters."""
    return Design.from_gains(cfg['safe_kp'], cfg['safe_ki'], cfg['safe_kd'],
                             cfg['sample_time'], rule='safe')


def manual_design(cfg: Mapping[str, Any]) -> Design:
    """Return the manual controller of the parameters."""
    return Design.from_gains(cfg['kp'], cfg['ki'], cfg['kd'], cfg['sample_time'],
                             rule='manual')


def model_design(cfg: Mapping[str, Any]) -> Design:
    """
    Return the rule's design for ``model_theta``, guarded; ValueError says why not.

    The fixed-PID baseline: the same rule and targets as the adaptive loop, applied once.
    """
    theta = list(cfg['model_theta'] or [])
    s = structure_of(cfg)
    if len(theta) != s.n_params:
        raise ValueError(f'tuning = model needs model_theta with na + nb = {s.n_params} '
                         f'numbers ({",".join(s.labels)}), got {len(theta)}')
    model = ArxModel(theta, s.na, s.nb, s.d, cfg['sample_time'])
    try:
        d = design(cfg['rule'], model, **rule_targets(cfg))
    except DesignRejected as exc:
        raise ValueError(f'model_theta: {exc}') from None
    radius = spectral_radius(model, d)
    if not radius <= cfg['radius']:
        raise ValueError(f'model_theta: the {cfg["rule"]} design is predicted outside the '
                         f'radius ({radius:.4f} > {cfg["radius"]:g})')
    return Design(d.rule, d.q, d.r, d.T0, d.targets, d.poles, 'designed once from '
                  'model_theta, frozen')


def config_problem(cfg: Mapping[str, Any]) -> Optional[str]:
    """Return why a complete configuration cannot run, or None when it can."""
    if not cfg['u_min'] < cfg['u_max']:
        return f'u_min ({cfg["u_min"]}) must be < u_max ({cfg["u_max"]})'
    if cfg['error_slow'] <= cfg['error_fast']:
        return (f'error_slow ({cfg["error_slow"]}) must be longer than error_fast '
                f'({cfg["error_fast"]})')
    try:
        structure_of(cfg)
        supervisor_config(cfg)
        reference_generator(cfg)
        safe_design(cfg)
        manual_design(cfg)
        if cfg['tuning'] == 'model':
            model_design(cfg)
    except ValueError as exc:
        return str(exc)
    return None


def reason_category(reason: str) -> str:
    """Return ``reason`` with its numbers replaced by ``#`` (for counting by kind)."""
    return _NUMBER.sub('#', reason.split(';')[0])


class _Ewma:
    """Exponentially weighted mean of a power, memory ``n`` samples."""

    __slots__ = ('alpha', 'value', 'count')

    def __init__(self, n: int) -> None:
        self.alpha = 1.0 / n
        self.value = 0.0
        self.count = 0

    def push(self, x: float) -> None:
        self.count += 1
        a = max(self.alpha, 1.0 / self.count)  # a plain mean until n samples are in
        self.value += a * (x - self.value)


# ------------------------------------------------------------------------ the node
class Miac(Node):
    """Model identification adaptive position control (module docstring: topics)."""

    executable = 'miac'

    def __init__(self, **kwargs) -> None:
        super().__init__('miac', **kwargs)
        self._ready = False
        cfg = common.configure(self, SPECS, self._cross_check, config_problem)
        self._cfg: Dict[str, Any] = cfg
        self._structure = structure_of(cfg)
        self._T0 = cfg['sample_time']

        # counters (read by tests, reported on /diagnostics)
        self.n_cycles = 0
        self.n_joint_nonfinite = 0
        self.n_joint_malformed = 0
        self.n_theta = 0
        self.n_theta_nonfinite = 0
        self.n_theta_malformed = 0
        self.n_error_nonfinite = 0
        self.n_health = 0             # identifier status messages read
        self.n_accepted = 0
        self.n_rejected = 0
        self.n_saturated = 0
        self.n_retune_skipped = 0     # redesigns skipped on an overrun (overrun_skip)
        self.n_outside_radius = 0     # cycles whose running gains this cycle's model puts
        #                               outside the radius (safe or held gains on a poor model)
        self.n_unstable_applied = 0   # gains applied although predicted unstable (must stay 0)
        self.max_radius_applied = 0.0  # largest predicted radius of gains when applied
        self.rejections: Dict[str, int] = {}
        self.last_reason = 'starting'
        self.last_rejection = ''
        self.last_rejection_time = math.nan

        self._y_sel = [cfg['y_joint'], 0]
        self._last_arrival: Optional[tuple] = None  # (monotonic ns, stamp ns), last joint
        self._t_first: Optional[int] = None
        self._t_now = 0.0
        self._theta: Optional[np.ndarray] = None
        self._theta_time = -math.inf
        self._health: Optional[Health] = None
        self._health_fields: Dict[str, float] = {}
        self._health_time = -math.inf
        self._white: Optional[bool] = None
        self._err_fast = _Ewma(cfg['error_fast'])
        self._err_slow = _Ewma(cfg['error_slow'])
        self._costs = np.zeros(cfg['cost_window'])
        self._cost_max = 0.0
        self._radius = math.nan
        self._monitored: Optional[np.ndarray] = None
        self._source = 'safe'
        self._dither_value = 0.0
        self._next_diag: Optional[float] = None
        self._wall_diag = time.monotonic()
        self._cycles_at_diag = 0

        self._reference = reference_generator(cfg)
        self._supervisor = Supervisor(self._structure, self._T0, safe_design(cfg),
                                      supervisor_config(cfg))
        self._pid = IncrementalPid.from_design(self._supervisor.design, u_min=cfg['u_min'],
                                               u_max=cfg['u_max'])
        self._design = self._supervisor.design
        self._select_tuning(initial=True)

        self._command_msg = Float64()
        self._reference_msg = Float64()
        self._gains_msg = Float64MultiArray()
        self._gains_msg.layout.dim = [MultiArrayDimension(label='kp,ki,kd', size=3,
                                                          stride=3)]
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [MultiArrayDimension(
            label=','.join(STATE_LABELS), size=len(STATE_LABELS), stride=len(STATE_LABELS))]
        self._state = array.array('d', [0.0] * len(STATE_LABELS))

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
        self.create_subscription(JointState, '/servo/joint_states', self._on_joint, qos)
        self.create_subscription(Float64MultiArray, '/servo/ident/theta', self._on_theta,
                                 common.MONITOR_QOS)
        self.create_subscription(Float64, '/servo/ident/error', self._on_error,
                                 common.MONITOR_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 common.DIAGNOSTICS_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_wall_tick, clock=self._steady)
        self.add_post_set_parameters_callback(self._post_set)
        self._ready = True
        self.get_logger().info(f'{cfg["mode"]}, {self._describe()}')

    # -- views for tests, the demo and the benchmark ------------------------------------

    @property
    def design(self) -> Design:
        """Return the controller running now."""
        return self._design

    @property
    def supervisor(self) -> Supervisor:
        """Return the adaptive loop's Supervisor."""
        return self._supervisor

    @property
    def model(self) -> Optional[ArxModel]:
        """Return the newest identified model, or None."""
        if self._theta is None:
            return None
        return ArxModel.from_structure(self._structure, self._T0, self._theta)

    def cost_stats(self) -> Dict[str, float]:
        """Return the median and max per-cycle cost [us] of the window, and the max ever."""
        n = min(self.n_cycles, self._costs.size)
        if n == 0:
            return {'cost_median_us': math.nan, 'cost_max_us': math.nan,
                    'cost_max_ever_us': math.nan}
        window = self._costs[:n]
        return {'cost_median_us': float(np.median(window)),
                'cost_max_us': float(window.max()), 'cost_max_ever_us': self._cost_max}

    def _describe(self) -> str:
        cfg = self._cfg
        if cfg['tuning'] == 'adaptive':
            targets = ', '.join(f'{k} {v:.4g}' if isinstance(v, float) else f'{k} {v}'
                                for k, v in rule_targets(cfg).items())
            return (f'adaptive {cfg["rule"]} ({targets or "no targets"}) on ARX(na={cfg["na"]}, '
                    f'nb={cfg["nb"]}, d={cfg["delay"]})')
        kp, ki, kd = self._design.gains
        return f'{cfg["tuning"]} gains kp {kp:.4g}, ki {ki:.4g}, kd {kd:.4g}'

    # -- parameters ---------------------------------------------------------------------

    def _cross_check(self, proposed: Mapping[str, Any]) -> Optional[str]:
        if not self._ready:
            return None  # during declaration; the whole set is checked after it
        cfg = {**self._cfg, **proposed}
        problem = config_problem(cfg)
        if problem:
            return problem
        if cfg['tuning'] == 'manual' and set(proposed) & {'tuning', 'kp', 'ki', 'kd'}:
            model = self.model
            if model is not None:
                radius = spectral_radius(model, manual_design(cfg))
                if not radius <= cfg['radius']:
                    return (f'kp, ki, kd = {cfg["kp"]:g}, {cfg["ki"]:g}, {cfg["kd"]:g}: the '
                            f'identified model predicts closed-loop pole radius '
                            f'{radius:.4f} > radius {cfg["radius"]:g}')
        return None

    def _post_set(self, params) -> None:
        changed = {p.name for p in params if p.name in self._cfg}
        for p in params:
            if p.name in self._cfg:
                self._cfg[p.name] = p.value
        if not changed:
            return
        cfg = self._cfg
        log = self.get_logger()
        if changed & REFERENCE:
            self._reference = reference_generator(cfg)
            if 'mode' in changed:
                self._pid.reset(self._pid.u)  # bumpless from the present command
            log.info(f'reference: {cfg["mode"]}, {cfg["reference_shape"]}, dither '
                     f'{cfg["dither"]} {cfg["dither_amplitude"]:g}')
        if changed & SUPERVISION:
            self._supervisor.config = supervisor_config(cfg)
            if 'gain_sign' in changed and cfg['gain_sign']:
                self._supervisor.configure(gain_sign=cfg['gain_sign'])
        if changed & {'u_min', 'u_max'}:
            self._pid.u_min, self._pid.u_max = cfg['u_min'], cfg['u_max']
        if changed & {'safe_kp', 'safe_ki', 'safe_kd'}:
            self._supervisor.safe = safe_design(cfg)
            if self._supervisor.design.rule == 'safe':
                self._supervisor.reset()
        if changed & {'error_fast', 'error_slow'}:
            self._err_fast = _Ewma(cfg['error_fast'])
            self._err_slow = _Ewma(cfg['error_slow'])
        if 'cost_window' in changed:
            self._costs = np.zeros(cfg['cost_window'])
        if 'y_joint' in changed:
            self._y_sel[:] = [cfg['y_joint'], 0]
        if changed & (GAINS | SUPERVISION):
            self._select_tuning(initial=False, changed=changed)
        log.info(f'parameters {", ".join(sorted(changed))} changed: {self._describe()}')

    def _select_tuning(self, initial: bool, changed=frozenset()) -> None:
        """Set the running controller after a change of the tuning source or the gains."""
        cfg = self._cfg
        tuning = cfg['tuning']
        if tuning == 'adaptive':
            if initial or 'tuning' in changed:
                self._supervisor.reset()
                self._apply(self._supervisor.design, 'safe')
            return
        if tuning == 'model':
            if initial or changed & ({'tuning', 'model_theta'} | SUPERVISION):
                self._apply(model_design(cfg), 'model')
            return
        if initial or changed & {'tuning', 'kp', 'ki', 'kd'}:
            self._apply(manual_design(cfg), 'manual')

    def _apply(self, d: Design, source: str) -> None:
        if d is not self._design:
            self._pid.set_design(d)
            self._design = d
            self._monitored = None
        self._source = source

    # -- inputs -------------------------------------------------------------------------

    def _position(self, msg: JointState) -> Optional[float]:
        joint, idx = self._y_sel
        names = msg.name
        if joint:
            if idx >= len(names) or names[idx] != joint:
                try:
                    idx = list(names).index(joint)
                except ValueError:
                    return None
                self._y_sel[1] = idx
        if idx >= len(msg.position):
            return None
        return msg.position[idx]

    def _on_theta(self, msg: Float64MultiArray) -> None:
        s = self._structure
        data = msg.data
        if len(data) != s.n_params:
            self.n_theta_malformed += 1
            self._note_rejection(f'rejected: malformed theta ({len(data)} elements, '
                                 f'na + nb = {s.n_params})')
            return
        dims = msg.layout.dim
        if dims and dims[0].label and dims[0].label != ','.join(s.labels):
            self.n_theta_malformed += 1
            self._note_rejection(f'rejected: theta layout {dims[0].label!r} does not match '
                                 f'{",".join(s.labels)!r}')
            return
        theta = np.array(data, dtype=float)
        if not np.all(np.isfinite(theta)):
            self.n_theta_nonfinite += 1
            self._note_rejection('rejected: non-finite theta dropped')
            return
        self.n_theta += 1
        self._theta = theta
        self._theta_time = self._t_now

    def _on_error(self, msg: Float64) -> None:
        e = msg.data
        if not math.isfinite(e):
            self.n_error_nonfinite += 1
            return
        p = e * e
        self._err_fast.push(p)
        self._err_slow.push(p)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        name = self._cfg['identifier_status']
        for status in msg.status:
            if status.name != name:
                continue
            fields = {kv.key: kv.value for kv in status.values}
            self._health_fields = {
                'excitation': _number(fields.get('excitation_min_eig')),
                'trace_p': _number(fields.get('trace_P')),
            }
            verdict = fields.get('whiteness')
            self._white = (True if verdict == 'white' else False if verdict == 'not white'
                           else None)
            self._health_time = self._t_now
            self.n_health += 1

    def _health_now(self) -> Health:
        slow = self._err_slow.value
        trend = self._err_fast.value / slow if slow > 0.0 else 1.0
        if not self._cfg['use_health']:
            return Health(excitation=math.inf, trace_p=0.0, error_trend=trend)
        f = self._health_fields
        return Health(excitation=f.get('excitation', math.nan),
                      trace_p=f.get('trace_p', math.nan), error_trend=trend, white=self._white)

    # -- the control cycle --------------------------------------------------------------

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
        if self._t_first is None:
            self._t_first = stamp
        t = (stamp - self._t_first) * 1e-9
        self._t_now = t
        cfg = self._cfg
        r = self._reference.reference(t)
        w = self._reference.dither(t)

        # the command first, with the gains designed last cycle, then the redesign for the
        # next one: the retune stays off the sample-to-command latency (Astrom & Wittenmark,
        # Computer-Controlled Systems, on the computational delay: compute the output as
        # soon as possible after the sample, update the controller after it is out)
        start = time.perf_counter_ns()
        if cfg['mode'] == 'closed_loop':
            u = self._pid.step(r, y)
        else:
            u = r
        low, high = cfg['u_min'], cfg['u_max']
        command = u + w
        command = low if command < low else high if command > high else command
        saturated = command <= low or command >= high
        self._command_msg.data = command
        cost = time.perf_counter_ns() - start
        self._pub_command.publish(self._command_msg)
        kp, ki, kd = self._design.gains   # the gains this command used
        radius, source = self._radius, self._source

        start = time.perf_counter_ns()
        if self._overrun(arrival, stamp) and cfg['overrun_skip']:
            self.n_retune_skipped += 1
        elif cfg['tuning'] == 'adaptive':
            self._retune(t)
        else:
            self._monitor(t)
        cost = (cost + time.perf_counter_ns() - start) * 1e-3

        k = self.n_cycles
        self._costs[k % self._costs.size] = cost
        if cost > self._cost_max:
            self._cost_max = cost
        self.n_cycles = k + 1
        if saturated:
            self.n_saturated += 1
        self._reference_msg.data = r
        self._pub_reference.publish(self._reference_msg)
        self._gains_msg.data = array.array('d', (kp, ki, kd))
        self._pub_gains.publish(self._gains_msg)
        if cfg['publish_state']:
            st = self._state
            st[0], st[1], st[2], st[3], st[4], st[5] = t, r, y, r - y, command, w
            st[6], st[7], st[8], st[9] = kp, ki, kd, radius
            st[10], st[11], st[12] = SOURCES[source], float(saturated), cost
            self._state_msg.data = st
            self._pub_state.publish(self._state_msg)

        next_diag = self._next_diag
        if next_diag is None or t >= next_diag or t < next_diag - cfg['diagnostics_period']:
            self._next_diag = t + cfg['diagnostics_period']
            if next_diag is not None:
                self._publish_diagnostics(msg.header.stamp)

    def _overrun(self, arrival: int, stamp: int) -> bool:
        """
        Return True when this joint state was queued behind the previous cycles.

        A sample handled less than half its stamp spacing after the previous one was
        produced before that one's cycle ended: a backlog is draining and newer samples are
        due. Only arrival spacings are compared, so neither a clock offset to the plant nor
        a source slower than real time counts. With simulated time (lockstep) the plant
        waits for every command and answers fast: never an overrun.
        """
        last = self._last_arrival
        self._last_arrival = (arrival, stamp)
        if last is None or self.get_clock().ros_time_is_active:
            return False
        return 2 * (arrival - last[0]) < stamp - last[1]

    def _retune(self, t: float) -> None:
        """Run the supervisor on the newest model (or hold when it or the health is stale)."""
        cfg = self._cfg
        sup = self._supervisor
        if self._theta is not None and t - self._theta_time > cfg['theta_timeout']:
            self._hold(f'rejected: no theta for {t - self._theta_time:.3g} s (identifier '
                       f'silent, theta_timeout {cfg["theta_timeout"]:g} s)', t)
            return
        if (cfg['use_health'] and self._theta is not None
                and t - self._health_time > cfg['health_timeout']):
            if math.isinf(self._health_time):
                reason = (f'rejected: no identifier health yet (status '
                          f'{cfg["identifier_status"]!r} not seen on /diagnostics)')
            else:
                reason = (f'rejected: no identifier health for {t - self._health_time:.3g} s '
                          f'(health_timeout {cfg["health_timeout"]:g} s)')
            self._hold(reason, t)
            return
        decision = sup.step(self._theta, self._health_now())
        radius = decision.radius
        self._radius = radius
        if radius > cfg['radius']:
            self.n_outside_radius += 1
        if decision.accepted:
            if radius >= 1.0:
                self.n_unstable_applied += 1
            if radius > self.max_radius_applied:
                self.max_radius_applied = radius
        self.last_reason = decision.reason
        if decision.accepted:
            self.n_accepted += 1
        elif decision.reason.startswith('rejected'):
            self._count_rejection(decision.reason, t)
        self._apply(decision.design, decision.source)

    def _monitor(self, t: float) -> None:
        """Frozen gains: predict their closed-loop pole radius with the newest model (report)."""
        theta = self._theta
        if theta is None or t - self._theta_time > self._cfg['theta_timeout']:
            self._radius = math.nan
        elif theta is not self._monitored:
            self._monitored = theta
            self._radius = spectral_radius(
                ArxModel.from_structure(self._structure, self._T0, theta), self._design)

    def _hold(self, reason: str, t: float) -> None:
        self.last_reason = reason
        self._count_rejection(reason, t)
        self._source = 'safe' if self._design is self._supervisor.safe else 'held'

    def _count_rejection(self, reason: str, t: float) -> None:
        self.n_rejected += 1
        self._note_rejection(reason, t)

    def _note_rejection(self, reason: str, t: Optional[float] = None) -> None:
        self.last_rejection = reason
        self.last_rejection_time = self._t_now if t is None else t
        key = reason_category(reason)
        self.rejections[key] = self.rejections.get(key, 0) + 1

    # -- diagnostics --------------------------------------------------------------------

    def _on_wall_tick(self) -> None:
        if time.monotonic() - self._wall_diag >= 1.0:
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Publish the controller status now (it also goes out every diagnostics_period)."""
        stamp = (common.ns_to_stamp(self._t_first + int(round(self._t_now * 1e9)))
                 if self._t_first is not None else self.get_clock().now().to_msg())
        self._publish_diagnostics(stamp)

    def _publish_diagnostics(self, stamp) -> None:
        self._wall_diag = time.monotonic()
        new_cycles = self.n_cycles - self._cycles_at_diag
        self._cycles_at_diag = self.n_cycles
        d = self._design
        kp, ki, kd = d.gains
        warnings = []
        if new_cycles == 0:
            warnings.append('no samples')
        if self._cfg['tuning'] == 'adaptive' and self._source in ('held', 'safe') \
                and self.n_cycles:
            warnings.append(f'{self._source} gains: {self.last_reason}')
        if self.n_unstable_applied:
            warnings.append(f'running gains predicted unstable in {self.n_unstable_applied} '
                            'cycles')
        fields = {
            'mode': self._cfg['mode'], 'tuning': self._cfg['tuning'],
            'rule': self._cfg['rule'], 'source': self._source, 'kp': kp, 'ki': ki, 'kd': kd,
            'q': ','.join(f'{v:.6g}' for v in d.q), 'r': ','.join(f'{v:.6g}' for v in d.r),
            'predicted_radius': self._radius, 'trusted': self._supervisor.trusted,
            'last_decision': self.last_reason, 'last_rejection': self.last_rejection,
            'last_rejection_time': self.last_rejection_time,
            'accepted_cycles': self.n_accepted, 'rejected_cycles': self.n_rejected,
            'cycles': self.n_cycles, 'time': self._t_now,
            'saturated_cycles': self.n_saturated,
            'retunes_skipped_overrun': self.n_retune_skipped,
            'theta_received': self.n_theta, 'theta_nonfinite': self.n_theta_nonfinite,
            'theta_malformed': self.n_theta_malformed,
            'joint_nonfinite': self.n_joint_nonfinite,
            'joint_malformed': self.n_joint_malformed,
            'outside_radius_cycles': self.n_outside_radius,
            'unstable_applied_cycles': self.n_unstable_applied,
            'max_radius_applied': self.max_radius_applied,
        }
        fields.update(self.cost_stats())
        for key, count in sorted(self.rejections.items(), key=lambda kv: -kv[1])[:8]:
            fields[f'rejections: {key}'] = count
        level = DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK
        message = '; '.join(warnings) if warnings else f'{self._source} gains'
        status = common.diagnostic_status('miac: controller', 'servo', level[0], message,
                                          fields)
        self._pub_diag.publish(DiagnosticArray(header=Header(stamp=stamp), status=[status]))

    def close(self) -> None:
        """Close the bag of ``record`` (called by common.run and the test harness)."""
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()


def _number(text: Optional[str]) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def main(args=None) -> int:
    """Run the MIAC node (``ros2 run servo_ident miac [--executor single]``)."""
    return common.main_with_executor_option(
        Miac, 'Model identification adaptive position control of the servo drive (ROS 2 '
        'node).', args)


if __name__ == '__main__':
    raise SystemExit(main())
