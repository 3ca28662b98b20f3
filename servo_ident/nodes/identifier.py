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
The ``identifier`` node: on-line ARX identification of the servo drive (issue 4).

    ros2 run servo_ident identifier --ros-args --params-file config/identifier.yaml

Subscribes (sensor_msgs/JointState, reliable, depth 50; joint and field are parameters):

- ``/servo/applied_command``  the input u (joint ``u_joint``, field ``u_field``)
- ``/servo/joint_states``     the output y (joint ``y_joint``, field ``y_field``)

u and y are paired by ``header.stamp`` (:class:`~servo_ident.estimation.pairing.StampPairer`);
a gap in the sample sequence restarts the regressor history. Publishes (reliable, depth 10):

- ``/servo/ident/theta``       std_msgs/Float64MultiArray ``[a1..a_na, b1..b_nb]`` every
  update; ``layout.dim[0].label`` names the elements (``'a1,a2,a3,b1,b2,b3'``)
- ``/servo/ident/lambda``      std_msgs/Float64, forgetting factor of the update
- ``/servo/ident/error``       std_msgs/Float64, a-priori prediction error
- ``/servo/ident/best_order``  std_msgs/Int32, best order of the order bank (only with
  ``orders`` set), at the diagnostics rate
- ``/diagnostics``             diagnostic_msgs/DiagnosticArray every ``diagnostics_period``
  seconds of sample time (and once a wall second while no samples come)

Services: ``~/reset`` (std_srvs/Trigger: back to theta0/P0) and ``~/enable``
(std_srvs/SetBool: false freezes adaptation, the node keeps predicting; it sets ``enabled``).
"""

import array
import math
import os
import time
from typing import Any, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from servo_ident import recording
from servo_ident.estimation.adf import ADF_FORMULAS, ADF_ORDERS
from servo_ident.estimation.base import Estimator
from servo_ident.estimation.health import Excitation, ResidualWindow
from servo_ident.estimation.methods import make_estimator, METHODS
from servo_ident.estimation.order_bank import OrderBank
from servo_ident.estimation.pairing import StampPairer
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.nodes import common
from servo_ident.state_file import load_state, save_state, set_aside, StateFileError
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray, Int32, MultiArrayDimension
from std_srvs.srv import SetBool, Trigger

FIELDS = ('position', 'velocity', 'effort')
STATE_KIND = 'identifier'


def _positive(v: float) -> Optional[str]:
    return None if v > 0.0 else f'must be > 0, got {v}'


def _numbers(v: Any) -> Optional[str]:
    if v is None:
        return None
    if isinstance(v, (str, bytes)) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v):
        return f'must be a list of finite numbers (empty = zeros), got {v!r}'
    return None


def _orders(v: Any) -> Optional[str]:
    if v is None:
        return None
    if isinstance(v, (str, bytes)) or not all(
            isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 20 for x in v):
        return f'must be a list of integers in [1, 20] (empty = off), got {v!r}'
    if len(set(v)) != len(v):
        return f'must not repeat an order, got {list(v)}'
    return None


def _gamma(v: float) -> Optional[str]:
    return None if 0.0 < v < 2.0 else f'must be in (0, 2), got {v}'


Spec = common.ParamSpec
SPECS = (
    Spec('order', 3, 'ARX order n: na = nb = n unless na / nb are set.', 1, 20),
    Spec('na', 0, 'Number of a coefficients (output lags); 0 = use order.', 0, 20),
    Spec('nb', 0, 'Number of b coefficients (input lags); 0 = use order.', 0, 20),
    Spec('delay', 0, 'Extra input delay d in samples, on top of the one of b1 z^-1.', 0, 100),
    Spec('method', 'awrls', 'Recursive estimator (estimators.md): rls = constant '
         "forgetting, wrls = the paper's time-varying factor, awrls = adaptive directional "
         "forgetting (the paper's AWRLS), kalman = random-walk Kalman filter, ngrad = "
         'normalised gradient, window = fixed-window least squares.', choices=METHODS),
    Spec('lambda', 1.0, 'rls: constant forgetting factor lambda in (0, 1].', 0.0, 1.0,
         check=_positive),
    Spec('lambda0', 0.99, 'wrls: lambda_t = lambda0 lambda_{t-1} + (1 - lambda0).', 0.0, 1.0,
         check=_positive),
    Spec('lambda_init', 0.95, 'wrls: starting factor lambda_0.', 0.0, 1.0, check=_positive),
    Spec('rho', 0.99, 'awrls: constant rho of kappa = (1 + rho) ln(1 + xi), near 1.', 0.0,
         10.0, check=_positive),
    Spec('adf_order', 'delayed', 'awrls: order of the forgetting update; delayed = the '
         "paper's eq. (6), current = Kulhavy's original.", choices=ADF_ORDERS),
    Spec('adf_formula', 'book', "awrls: factor formula; book = Bobal et al.'s listing, "
         "kulhavy = Kulhavy's thesis form.", choices=ADF_FORMULAS),
    Spec('q', 1e-6, 'kalman: random-walk variance of each parameter per sample.', 0.0, 1e3),
    Spec('r2', 1.0, 'kalman: measurement noise variance.', 0.0, 1e12, check=_positive),
    Spec('gamma', 0.5, 'ngrad: step size in (0, 2).', 0.0, 2.0, check=_gamma),
    Spec('window_length', 200, 'window: number of samples of the least-squares window '
         '(>= na + nb).', 1, 1_000_000),
    Spec('p0', 1e6, 'Initial covariance P0 = p0 I (> 0; 1e3 to 1e9 typical).', 0.0, 1e15,
         check=_positive),
    common.ArraySpec('theta0', [], 'Initial estimate [a1..a_na, b1..b_nb] (na + nb numbers); '
                     'empty = zeros.', check=_numbers),
    Spec('trace_max', 0.0, 'Bound on trace(P): P is scaled down when it grows beyond it '
         '(anti wind-up); 0 = off. Not for ngrad / window.', 0.0, 1e15),
    Spec('enabled', True, 'Adapt the estimate; false freezes theta and P while the node '
         'keeps predicting and publishing (also via the ~/enable service).'),
    Spec('whiteness_window', 500, 'Sliding window of a-priori errors for the whiteness '
         "verdict and the order bank's AIC, in samples (> 4 whiteness_lags).", 2, 100_000),
    Spec('whiteness_lags', 25, 'Lags of the residual autocorrelation test (99 % bounds).',
         1, 1000),
    Spec('whiteness_threshold', 0.05, 'Largest fraction of lags outside the 99 % bounds '
         'for a white verdict.', 0.0, 0.99),
    Spec('excitation_memory', 1000, 'Memory in samples of the weighted regressor '
         'information matrix behind the excitation measure.', 2, 10_000_000),
    Spec('excitation_threshold', 0.0, 'Smallest eigenvalue of that matrix below which the '
         "diagnostics warn of poor excitation (in the units of z z'); 0 = no verdict.",
         0.0, 1e12),
    Spec('state_file', '', 'JSON file of the estimator state: restored at start-up when it '
         'matches the structure and method, saved atomically every state_save_period and '
         'at shutdown; empty = off.', read_only=True),
    Spec('state_save_period', 10.0, 'Wall seconds between periodic state saves; 0 = only '
         'at shutdown.', 0.0, 86400.0),
    common.ArraySpec('orders', [], 'Order bank: one estimator per order n (ARX(n, n, delay), same '
                     'method) on the same stream, best order by AIC and whiteness on '
                     '/diagnostics and ~best_order; empty = off.', check=_orders),
    Spec('sample_time', 0.001, 'Sample period of the stamps in seconds, for gap detection '
         'and reordering; 0 = off (pairs used in completion order).', 0.0, 10.0),
    Spec('buffer', 50, 'Reorder window in sample periods: how late a sample may arrive and '
         'still be used; also bounds the pairing buffers.', 1, 10_000),
    Spec('u_joint', 'valve', 'Joint name of u in the applied-command JointState; empty = '
         'the first entry.'),
    Spec('u_field', 'position', 'JointState field holding u.', choices=FIELDS),
    Spec('y_joint', 'piston', 'Joint name of y in the joint-state JointState; empty = the '
         'first entry.'),
    Spec('y_field', 'position', 'JointState field holding y.', choices=FIELDS),
    Spec('diagnostics_period', 0.5, 'Seconds of sample time between /diagnostics messages.',
         0.001, 3600.0),
    recording.record_spec('theta, lambda, error and /diagnostics'),
)

#: Changes that alter the model or its signals: the estimator starts again from theta0, P0.
REINIT = frozenset(('order', 'na', 'nb', 'delay', 'method', 'p0', 'theta0', 'window_length',
                    'u_joint', 'u_field', 'y_joint', 'y_field'))
#: Changes of the forgetting / noise settings: applied at the next sample, state kept.
RETUNE = frozenset(('lambda', 'lambda0', 'lambda_init', 'rho', 'adf_order', 'adf_formula',
                    'q', 'r2', 'gamma', 'trace_max'))
#: Changes of the health monitors (and the bank's windows).
MONITORS = frozenset(('whiteness_window', 'whiteness_lags', 'whiteness_threshold',
                      'excitation_memory', 'orders'))
PAIRING = frozenset(('sample_time', 'buffer'))

#: Estimator option name -> parameter name, for refusal reasons that name the parameter.
_OPTION_PARAM = {'lam': 'lambda', 'lam0': 'lambda0', 'lam_init': 'lambda_init',
                 'window': 'window_length'}


# ------------------------------------------------------------------------ configuration
def structure_of(cfg: Mapping[str, Any]) -> ArxStructure:
    """Return the ARX structure of a configuration (na / nb of 0 mean ``order``)."""
    return ArxStructure(na=cfg['na'] or cfg['order'], nb=cfg['nb'] or cfg['order'],
                        d=cfg['delay'])


def estimator_options(cfg: Mapping[str, Any]) -> dict:
    """Return the make_estimator keyword options of a configuration (without theta0)."""
    method = cfg['method']
    opts = {'p0': float(cfg['p0']),
            'trace_max': float(cfg['trace_max']) if cfg['trace_max'] > 0.0 else None}
    if method == 'rls':
        opts['lam'] = cfg['lambda']
    elif method == 'wrls':
        opts.update(lam0=cfg['lambda0'], lam_init=cfg['lambda_init'])
    elif method == 'awrls':
        opts.update(rho=cfg['rho'], adf_order=cfg['adf_order'],
                    adf_formula=cfg['adf_formula'])
    elif method == 'kalman':
        opts.update(q=cfg['q'], r2=cfg['r2'])
    elif method == 'ngrad':
        opts['gamma'] = cfg['gamma']
    elif method == 'window':
        opts['window'] = cfg['window_length']
    return opts


def build_estimator(cfg: Mapping[str, Any]) -> Estimator:
    """Return a fresh estimator for a configuration; ValueError names the parameter."""
    s = structure_of(cfg)
    theta0 = list(cfg['theta0'] or [])
    if theta0 and len(theta0) != s.n_params:
        raise ValueError(f'theta0 has {len(theta0)} elements but na + nb = {s.n_params} '
                         f'({",".join(s.labels)}); give {s.n_params} numbers or none')
    try:
        return make_estimator(cfg['method'], s, theta0=[float(v) for v in theta0] or None,
                              **estimator_options(cfg))
    except ValueError as exc:
        raise ValueError(_param_reason(str(exc))) from None


def build_bank(cfg: Mapping[str, Any]) -> Optional[OrderBank]:
    """Return the order bank of a configuration, or None when ``orders`` is empty."""
    orders = list(cfg['orders'] or [])
    if not orders:
        return None
    try:
        return OrderBank(orders, cfg['method'], d=cfg['delay'], window=cfg['whiteness_window'],
                         max_lag=cfg['whiteness_lags'], threshold=cfg['whiteness_threshold'],
                         **estimator_options(cfg))
    except ValueError as exc:
        raise ValueError('orders: ' + _param_reason(str(exc))) from None


def config_problem(cfg: Mapping[str, Any]) -> Optional[str]:
    """Return why a complete configuration cannot run, or None when it can."""
    if cfg['whiteness_window'] <= 4 * cfg['whiteness_lags']:
        return (f'whiteness_window ({cfg["whiteness_window"]}) must be > 4 whiteness_lags '
                f'({4 * cfg["whiteness_lags"]}) for the whiteness test')
    try:
        build_estimator(cfg)
        build_bank(cfg)
    except ValueError as exc:
        return str(exc)
    return None


def _param_reason(reason: str) -> str:
    head, _, rest = reason.partition(' ')
    return f'{_OPTION_PARAM.get(head, head)} {rest}' if rest else reason


# ------------------------------------------------------------------------ the node
class Identifier(Node):
    """On-line ARX identification over ROS 2 (module docstring: topics and services)."""

    executable = 'identifier'

    def __init__(self, **kwargs) -> None:
        super().__init__('identifier', **kwargs)
        self._ready = False
        self._closed = False
        cfg = common.configure(self, SPECS, self._cross_check, config_problem)
        self._cfg = cfg
        self.n_nonfinite = 0
        self._n_received = 0
        self.n_malformed = 0
        self.n_reinit = 0
        self._restart_next = False
        self._u_sel = [cfg['u_joint'], cfg['u_field'], 0]
        self._y_sel = [cfg['y_joint'], cfg['y_field'], 0]
        self._last_stamp: Optional[int] = None
        self._next_diag: Optional[int] = None
        self._diag_period_ns = int(round(cfg['diagnostics_period'] * 1e9))
        self._pairs_at_diag = 0
        self._wall_diag = time.monotonic()
        self._last_save_error = ''

        self._est = build_estimator(cfg)
        self._bank = build_bank(cfg)
        self._make_monitors()
        self._make_pairer()
        self._theta_msg = Float64MultiArray()
        self._label_theta()
        self._lambda_msg = Float64()
        self._error_msg = Float64()

        self._state_file = os.path.expanduser(cfg['state_file'])
        if self._state_file:
            self._restore()
        self._apply_enabled()  # after the restore: `enabled` wins over the saved flag

        qos = common.SAMPLE_QOS
        self._recorder = recording.open_for(self, cfg['record'])

        def tap(publisher):
            return recording.tap(self._recorder, self, publisher)

        self._pub_theta = tap(self.create_publisher(Float64MultiArray, '/servo/ident/theta',
                                                    common.MONITOR_QOS))
        self._pub_lambda = tap(self.create_publisher(Float64, '/servo/ident/lambda',
                                                     common.MONITOR_QOS))
        self._pub_error = tap(self.create_publisher(Float64, '/servo/ident/error',
                                                    common.MONITOR_QOS))
        self._pub_best = self.create_publisher(Int32, '/servo/ident/best_order',
                                               common.MONITOR_QOS)
        self._pub_diag = tap(self.create_publisher(DiagnosticArray, '/diagnostics',
                                                   common.DIAGNOSTICS_QOS))
        self.create_subscription(JointState, '/servo/applied_command', self._on_u, qos)
        self.create_subscription(JointState, '/servo/joint_states', self._on_y, qos)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_wall_tick, clock=self._steady)
        self._save_timer = None
        self._make_save_timer()
        self.add_post_set_parameters_callback(self._post_set)
        self._ready = True
        self.get_logger().info(f'identifying {self._describe()}')

    # -- read-only views (tests, benchmarks, an embedding application) ------------------

    @property
    def estimator(self) -> Estimator:
        """Return the running estimator."""
        return self._est

    @property
    def bank(self) -> Optional[OrderBank]:
        """Return the order bank, or None when ``orders`` is empty."""
        return self._bank

    @property
    def pairer(self) -> StampPairer:
        """Return the stamp pairer, whose counters /diagnostics reports."""
        return self._pairer

    @property
    def n_received(self) -> int:
        """Return how many u and y messages have arrived."""
        return self._n_received

    # -- parameters ----------------------------------------------------------------------

    def _cross_check(self, proposed: Mapping[str, Any]) -> Optional[str]:
        if not self._ready:
            return None  # during declaration; the whole set is checked after it
        return config_problem({**self._cfg, **proposed})

    def _post_set(self, params) -> None:
        changed = {p.name for p in params if p.name in self._cfg}
        for p in params:
            if p.name in self._cfg:
                self._cfg[p.name] = p.value
        if not changed:
            return
        cfg = self._cfg
        if changed & REINIT:
            self._u_sel[:] = [cfg['u_joint'], cfg['u_field'], 0]
            self._y_sel[:] = [cfg['y_joint'], cfg['y_field'], 0]
            self._est = build_estimator(cfg)
            self._label_theta()
            self.n_reinit += 1
            self.get_logger().info(f're-initialised the estimator ({", ".join(sorted(changed))} '
                                   f'changed): {self._describe()}')
        elif changed & RETUNE:
            self._est = self._retuned(self._est, build_estimator(cfg))
            self.get_logger().info(f'retuned ({", ".join(sorted(changed & RETUNE))}), '
                                   f'estimate kept: {self._describe()}')
        if changed & (REINIT | MONITORS | {'method', 'delay'}):
            self._bank = build_bank(cfg)
            self._make_monitors()
        elif changed & RETUNE and self._bank is not None:
            old = self._bank
            self._bank = build_bank(cfg)
            self._bank.load_state(old.state_dict())
            self._bank.windows = old.windows
        if changed & PAIRING:
            self._make_pairer()
            self._restart_history()
            self.get_logger().info(f'pairing restarted: sample_time {cfg["sample_time"]} s, '
                                   f'buffer {cfg["buffer"]} samples')
        self._diag_period_ns = int(round(cfg['diagnostics_period'] * 1e9))
        if 'state_save_period' in changed:
            self._make_save_timer()
        self._apply_enabled()
        if 'enabled' in changed:
            self.get_logger().info('adaptation enabled' if cfg['enabled'] else
                                   'adaptation frozen: theta and P kept, still predicting')

    @staticmethod
    def _retuned(old: Estimator, new: Estimator) -> Estimator:
        """
        Return ``new`` carrying ``old``'s theta, P, forgetting state, history and counters.

        The estimators have no option setters (EST_API.md), so a new factor is applied by
        rebuilding with the new options and loading the old state, which keeps the new
        options (Estimator.load_state).
        """
        new.load_state(old.state_dict())
        return new

    def _apply_enabled(self) -> None:
        frozen = not self._cfg['enabled']
        if frozen:
            self._est.freeze()
        else:
            self._est.unfreeze()
        if self._bank is not None:
            self._bank.freeze(frozen)

    def _make_monitors(self) -> None:
        cfg = self._cfg
        self._excitation = Excitation(self._est.n_params, cfg['excitation_memory'])
        self._residuals = ResidualWindow(cfg['whiteness_window'])

    def _make_pairer(self) -> None:
        self._warned_gaps = False
        self._pairer = StampPairer(self._on_pair,
                                   sample_time_ns=int(round(self._cfg['sample_time'] * 1e9)),
                                   window=self._cfg['buffer'])

    def _make_save_timer(self) -> None:
        if self._save_timer is not None:
            self.destroy_timer(self._save_timer)
            self._save_timer = None
        period = self._cfg['state_save_period']
        if self._state_file and period > 0.0:
            self._save_timer = self.create_timer(period, self.save, clock=self._steady)

    def _label_theta(self) -> None:
        s = self._est.structure
        self._theta_msg.layout.dim = [MultiArrayDimension(
            label=','.join(s.labels), size=s.n_params, stride=s.n_params)]

    def _describe(self) -> str:
        est = self._est
        s = est.structure
        return (f'{est.method} ARX(na={s.na}, nb={s.nb}, d={s.d}), '
                f'{"frozen" if est.frozen else "adapting"}')

    # -- samples -------------------------------------------------------------------------

    def _value(self, msg: JointState, sel: list) -> Optional[float]:
        joint, field, idx = sel
        if joint:
            names = msg.name
            if idx >= len(names) or names[idx] != joint:
                try:
                    idx = names.index(joint)
                except ValueError:
                    return None
                sel[2] = idx
        values = getattr(msg, field)
        if idx >= len(values):
            return None
        return values[idx]

    def _on_u(self, msg: JointState) -> None:
        self._n_received += 1
        v = self._value(msg, self._u_sel)
        if v is None:
            self.n_malformed += 1
            return
        self._pairer.add_u(common.stamp_to_ns(msg.header.stamp), v)

    def _on_y(self, msg: JointState) -> None:
        self._n_received += 1
        v = self._value(msg, self._y_sel)
        if v is None:
            self.n_malformed += 1
            return
        self._pairer.add_y(common.stamp_to_ns(msg.header.stamp), v)

    def _restart_history(self) -> None:
        self._est.restart_history()
        if self._bank is not None:
            self._bank.restart_history()

    def _on_pair(self, stamp: int, u: float, y: float, gap: bool) -> None:
        """Run one stamp-ordered pair through the estimator and publish the update."""
        self._last_stamp = stamp
        if not (math.isfinite(u) and math.isfinite(y)):
            # dropped: theta, P untouched; the missing sample is a gap in the sequence
            self.n_nonfinite += 1
            self._restart_next = True
            return
        if gap or self._restart_next:
            self._restart_next = False
            self._restart_history()
        est = self._est
        z = est.regressor()
        upd = est.update(u, y)
        if self._bank is not None:
            self._bank.update(u, y)
        if upd is not None:
            if z is not None:
                self._excitation.update(z, u)
            self._residuals.push(upd.error)
            msg = self._theta_msg
            msg.data = array.array('d', est.theta.tobytes())
            self._pub_theta.publish(msg)
            self._lambda_msg.data = upd.lam
            self._pub_lambda.publish(self._lambda_msg)
            self._error_msg.data = upd.error
            self._pub_error.publish(self._error_msg)
        next_diag = self._next_diag
        period = self._diag_period_ns
        if next_diag is None or stamp >= next_diag or stamp < next_diag - period:
            self._next_diag = stamp + period  # (the last test: the clock went back)
            if next_diag is not None:
                self._publish_diagnostics()

    # -- diagnostics ---------------------------------------------------------------------

    def _on_wall_tick(self) -> None:
        if time.monotonic() - self._wall_diag >= 1.0:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self._wall_diag = time.monotonic()
        arr = DiagnosticArray()
        if self._last_stamp is not None:
            arr.header.stamp = common.ns_to_stamp(self._last_stamp)
        else:
            arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self._estimator_status()]
        if self._bank is not None:
            status, best = self._bank_status()
            arr.status.append(status)
            if best is not None:
                self._pub_best.publish(Int32(data=best))
        self._pub_diag.publish(arr)

    def _estimator_status(self) -> DiagnosticStatus:
        est, cfg, pairer = self._est, self._cfg, self._pairer
        s = est.structure
        test = self._residuals.whiteness(cfg['whiteness_lags'], cfg['whiteness_threshold'])
        min_eig = self._excitation.min_eig()
        warnings = []
        new_pairs = pairer.n_pairs - self._pairs_at_diag
        self._pairs_at_diag = pairer.n_pairs
        if new_pairs == 0:
            warnings.append('no samples')
        if pairer.n_pairs >= 100 and pairer.n_gaps > pairer.n_pairs // 2:
            warnings.append('most pairs follow a gap: does sample_time match the stamps?')
            if not self._warned_gaps:
                self._warned_gaps = True
                self.get_logger().warning(
                    f'{pairer.n_gaps} of {pairer.n_pairs} pairs follow a gap in the stamps: '
                    f'does sample_time ({cfg["sample_time"]} s) match the sample period?')
        if test is not None and not test.passed:
            warnings.append('residual not white')
        threshold = cfg['excitation_threshold']
        excited = 'n/a'
        if threshold > 0.0 and self._excitation.count:
            excited = str(min_eig >= threshold)
            if min_eig < threshold:
                warnings.append('poor excitation')
        if est.frozen:
            warnings.append('frozen')
        fields = {
            'method': est.method, 'order': s.na, 'na': s.na, 'nb': s.nb, 'delay': s.d,
            'labels': ','.join(s.labels),
            'theta': ','.join(f'{v:.6g}' for v in est.theta),
            'lambda': float(est.lam), 'trace_P': est.trace, 'n_bound': est.n_bound,
            'k': est.k, 'n_updates': est.n_updates, 'frozen': est.frozen,
            'excitation_min_eig': min_eig,
            'excitation_condition': self._excitation.condition(),
            'input_variance': self._excitation.input_variance(), 'excited': excited,
            'whiteness': 'pending' if test is None else ('white' if test.passed
                                                         else 'not white'),
            'whiteness_fraction_outside': (math.nan if test is None
                                           else test.fraction_outside),
            'whiteness_samples': self._residuals.count,
            'error_rms': math.sqrt(self._residuals.mse()) if self._residuals.count
            else math.nan,
            'rejected_nonfinite': self.n_nonfinite,
            'rejected_estimator': est.n_rejected, 'malformed': self.n_malformed,
            'received': self._n_received,
            'reinitialised': self.n_reinit,
        }
        for name, value in pairer.counters().items():
            fields[name] = value
        level = DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK
        message = ', '.join(warnings) if warnings else 'identifying'
        return common.diagnostic_status('identifier: estimator', 'servo', level[0], message,
                                        fields)

    def _bank_status(self):
        bank = self._bank
        scores = bank.evaluate()
        fields = {'orders': ','.join(str(n) for n in bank.orders),
                  'best_order': bank.best if bank.best is not None else 'pending'}
        for sc in scores:
            fields[f'n{sc.order}_aic'] = sc.aic
            fields[f'n{sc.order}_error_rms'] = math.sqrt(sc.mse)  # nan while empty
            fields[f'n{sc.order}_fraction_outside'] = sc.fraction_outside
            fields[f'n{sc.order}_white'] = sc.white if sc.ready else 'pending'
        message = (f'best order {bank.best}' if bank.best is not None
                   else 'windows filling')
        return (common.diagnostic_status('identifier: order bank', 'servo',
                                         DiagnosticStatus.OK[0], message, fields), bank.best)

    # -- services ------------------------------------------------------------------------

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self._est.reset()
        if self._bank is not None:
            self._bank.reset()
        self._excitation.reset()
        self._residuals.reset()
        self.get_logger().info(f'reset to theta0 and P0: {self._describe()}')
        response.success = True
        response.message = 'estimator reset to theta0 and P0'
        return response

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response):
        result = self.set_parameters([Parameter('enabled', value=bool(request.data))])[0]
        response.success = result.successful
        response.message = (('adaptation enabled' if request.data else
                             'adaptation frozen (still predicting)')
                            if result.successful else result.reason)
        return response

    # -- state file ----------------------------------------------------------------------

    def _restore(self) -> None:
        path = self._state_file
        log = self.get_logger()
        try:
            state = load_state(path, STATE_KIND)
            if state is None:
                log.info(f'no state file at {path} yet: starting from theta0')
                return
            if not isinstance(state.get('estimator'), dict):
                raise StateFileError(f'{path} holds no estimator state')
            self._est.load_state(state['estimator'])
        except ValueError as exc:  # StateFileError is a ValueError
            aside = set_aside(path)
            log.warning(f'state file ignored, starting from theta0: {common.one_line(exc)}'
                        + (f' (moved to {aside})' if aside else ''))
            return
        self._restart_history()  # the saved history is not followed by our next sample
        bank_state = state.get('bank')
        if self._bank is not None and isinstance(bank_state, dict):
            try:
                self._bank.load_state(bank_state)
                self._bank.restart_history()
            except ValueError as exc:
                log.info(f'order bank state not restored: {common.one_line(exc)}')
        log.info(f'restored the estimate from {path} '
                 f'({self._est.n_updates} updates): {self._describe()}')

    def save(self) -> bool:
        """Save the estimator state to ``state_file`` atomically; return True on success."""
        if not self._state_file:
            return False
        state = {'estimator': self._est.state_dict(),
                 'bank': self._bank.state_dict() if self._bank is not None else None,
                 'last_stamp_ns': self._last_stamp}
        try:
            save_state(self._state_file, state, STATE_KIND)
        except (OSError, ValueError) as exc:
            reason = common.one_line(exc)
            if reason != self._last_save_error:  # say it once, not every period
                self.get_logger().error(f'cannot save the state to {self._state_file}: '
                                        f'{reason}')
            self._last_save_error = reason
            return False
        self._last_save_error = ''
        return True

    def close(self) -> None:
        """Save the state one last time and close the bag (common.run, test harness)."""
        if self._closed:
            return
        self._closed = True
        if self._state_file and self.save() and self.context.ok():
            self.get_logger().info(f'state saved to {self._state_file}')
        if self._recorder is not None:
            self._recorder.close()


def main(args=None) -> int:
    """Run the identifier node (``ros2 run servo_ident identifier [--executor single]``)."""
    return common.main_with_executor_option(
        Identifier, 'On-line ARX identification of the servo drive (ROS 2 node).', args)


if __name__ == '__main__':
    raise SystemExit(main())
