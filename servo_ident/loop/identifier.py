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
The identifier's ROS-free core: stamped u and y samples in, stamped model estimates out.

:class:`IdentifierCore` is everything the ``identifier`` node used to do between its
subscriptions and its publishers (docs/design.md, topic contract and model-and-health
contract):

- pairing of u and y **by stamp** (:class:`~servo_ident.estimation.pairing.StampPairer`);
  a gap in the sample sequence restarts the regressor history; a pair holding a non-finite
  value is counted and dropped without touching the estimator, and the next pair restarts
  the history (the missing sample is a gap);
- the recursive estimator of docs/estimators.md and, with ``orders`` set, the order bank;
- one :class:`~servo_ident.loop.estimate.ModelEstimate` per accepted update, stamped with
  the sample instant of the pair it used, carrying the numeric health;
- the health and diagnostics content, computed on **sample time**: every
  ``diagnostics_period`` of stamps a :class:`Report` is built (the excitation and whiteness
  measures are refreshed then, and carried by the estimates until the next report);
- reset, enable / freeze, run-time reconfiguration with a reason on refusal, and the
  state-file save / restore policy.

Health of an estimate (docs/design.md, model-and-health contract):

- ``lam``, ``trace_p``: the estimator's forgetting factor and trace(P) after the update;
- ``excitation``: smallest eigenvalue of the forgetting-weighted regressor information
  (:class:`~servo_ident.estimation.health.Excitation`), NaN before the first report;
- ``white_fraction``: ``1 - fraction_outside`` of the residual autocorrelation test over the
  whiteness window, NaN until that window has filled;
- ``error_trend``: ``F_t / S_t`` of two exponentially weighted means of the a-priori error
  power ``p_t = e_t^2``, ``M_t = M_{t-1} + max(1/m, 1/t) (p_t - M_{t-1})`` with memory
  ``m = error_fast`` for ``F`` and ``m = error_slow`` for ``S`` (a plain mean while
  ``t < m``); 1 = steady, NaN before the first error, 1 when both are zero.

Nothing here reads a clock: the caller passes stamps, and any wall-time behaviour (periodic
saves, a diagnostics fallback while no samples come) belongs to the caller.
"""

from dataclasses import dataclass, field
import math
import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from servo_ident.estimation.adf import ADF_FORMULAS, ADF_ORDERS
from servo_ident.estimation.base import Estimator
from servo_ident.estimation.health import Excitation, ResidualWindow
from servo_ident.estimation.methods import (estimator_options as schema_options,
                                            make_estimator, METHODS)
from servo_ident.estimation.order_bank import OrderBank
from servo_ident.estimation.pairing import StampPairer
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.loop.estimate import ModelEstimate
from servo_ident.options import number_list_problem
from servo_ident.state_file import load_state, save_state, set_aside, StateFileError

STATE_KIND = 'identifier'

#: Every configuration key with its default (config/identifier.yaml holds the same values).
#: The estimator options of every method, from their one declaration (docs/estimators.md);
#: a parameter per option, named by ``Option.param_name``.
ESTIMATOR_OPTIONS = schema_options()


def option_default(opt) -> Any:
    """Return an estimator option's parameter default (``trace_max``: 0.0 = off, not None)."""
    return 0.0 if opt.default is None else opt.default


def option_problem(opt, value: Any) -> Optional[str]:
    """Return why ``value`` is refused for an estimator option's parameter, or None."""
    if opt.default is None and value == 0.0:
        return None                     # trace_max 0 = off
    reason = opt.check(value)
    return _param_reason(reason) if reason else None


DEFAULTS: Dict[str, Any] = {
    'order': 3, 'na': 0, 'nb': 0, 'delay': 0, 'method': 'awrls',
    **{opt.param_name: option_default(opt) for opt in ESTIMATOR_OPTIONS},
    'theta0': [], 'enabled': True,
    'whiteness_window': 500, 'whiteness_lags': 25, 'whiteness_threshold': 0.05,
    'excitation_memory': 1000, 'excitation_threshold': 0.0, 'error_fast': 50,
    'error_slow': 2000, 'orders': [], 'sample_time': 0.001, 'buffer': 50,
    'diagnostics_period': 0.5, 'state_file': '', 'state_save_period': 10.0,
    'u_joint': 'valve', 'u_field': 'position', 'y_joint': 'piston', 'y_field': 'position',
}
CHOICES = {'method': METHODS, 'adf_order': ADF_ORDERS, 'adf_formula': ADF_FORMULAS}

#: Changes that alter the model or its signals: the estimator starts again from theta0, P0.
REINIT = frozenset(('order', 'na', 'nb', 'delay', 'method', 'p0', 'theta0', 'window_length',
                    'u_joint', 'u_field', 'y_joint', 'y_field'))
#: Changes of the forgetting / noise settings: applied at the next sample, state kept.
RETUNE = frozenset(opt.param_name for opt in ESTIMATOR_OPTIONS) - REINIT
#: Changes of the health monitors (and the bank's windows): they start empty again.
MONITORS = frozenset(('whiteness_window', 'whiteness_lags', 'whiteness_threshold',
                      'excitation_memory', 'orders', 'error_fast', 'error_slow'))
PAIRING = frozenset(('sample_time', 'buffer'))

#: Estimator option name -> parameter name, for refusal reasons that name the parameter.
_OPTION_PARAM = {opt.name: opt.param_name for opt in ESTIMATOR_OPTIONS
                 if opt.name != opt.param_name}

Log = Callable[[str, str], None]
"""``log(level, text)`` with level ``'info'``, ``'warning'`` or ``'error'``."""


# ------------------------------------------------------------------------ configuration
def _positive(v: float) -> Optional[str]:
    return None if v > 0.0 else f'must be > 0, got {v}'


def _numbers(v: Any) -> Optional[str]:
    return number_list_problem(v, 'zeros')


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


#: Value checks beyond type and range (the node's parameter descriptors hold the ranges).
VALUE_CHECKS = {'lambda': _positive, 'lambda0': _positive, 'lambda_init': _positive,
                'rho': _positive, 'r2': _positive, 'p0': _positive, 'gamma': _gamma,
                'theta0': _numbers, 'orders': _orders}


def structure_of(cfg: Mapping[str, Any]) -> ArxStructure:
    """Return the ARX structure of a configuration (na / nb of 0 mean ``order``)."""
    return ArxStructure(na=cfg['na'] or cfg['order'], nb=cfg['nb'] or cfg['order'],
                        d=cfg['delay'])


def estimator_options(cfg: Mapping[str, Any]) -> dict:
    """Return the make_estimator keyword options of a configuration (without theta0)."""
    opts = {}
    for opt in schema_options(cfg['method']):
        value = cfg[opt.param_name]
        if opt.name == 'trace_max':
            value = float(value) if value > 0.0 else None
        opts[opt.name] = value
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
    unknown = sorted(set(cfg) - set(DEFAULTS))
    if unknown:
        return f'unknown identifier setting {unknown[0]!r}'
    for name, choices in CHOICES.items():
        if cfg[name] not in choices:
            return f'{name} must be one of {", ".join(choices)}, got {cfg[name]!r}'
    for name, check in VALUE_CHECKS.items():
        reason = check(cfg[name])
        if reason:
            return f'{name}: {reason}'
    for opt in ESTIMATOR_OPTIONS:
        reason = option_problem(opt, cfg[opt.param_name])
        if reason:
            return reason
    if cfg['whiteness_window'] <= 4 * cfg['whiteness_lags']:
        return (f'whiteness_window ({cfg["whiteness_window"]}) must be > 4 whiteness_lags '
                f'({4 * cfg["whiteness_lags"]}) for the whiteness test')
    if not 1 <= cfg['error_fast'] < cfg['error_slow']:
        return (f'error_slow ({cfg["error_slow"]}) must be longer than error_fast '
                f'({cfg["error_fast"]}) >= 1')
    if cfg['sample_time'] < 0.0 or cfg['buffer'] < 1 or cfg['diagnostics_period'] <= 0.0:
        return 'sample_time must be >= 0, buffer >= 1 and diagnostics_period > 0'
    try:
        build_estimator(cfg)
        build_bank(cfg)
        Excitation(structure_of(cfg).n_params, cfg['excitation_memory'])
    except ValueError as exc:
        return str(exc)
    return None


def _param_reason(reason: str) -> str:
    head, _, rest = reason.partition(' ')
    return f'{_OPTION_PARAM.get(head, head)} {rest}' if rest else reason


# ------------------------------------------------------------------------ records
class ErrorTrend:
    """Fast over slow exponentially weighted mean of the a-priori error power (docstring)."""

    def __init__(self, fast: int, slow: int) -> None:
        self.fast, self.slow = int(fast), int(slow)
        self.reset()

    def reset(self) -> None:
        """Forget every error."""
        self.count = 0
        self.fast_power = 0.0
        self.slow_power = 0.0

    def push(self, error: float) -> None:
        """Add one a-priori error ``e_t`` (finite)."""
        self.count += 1
        p = error * error
        first = 1.0 / self.count
        self.fast_power += max(1.0 / self.fast, first) * (p - self.fast_power)
        self.slow_power += max(1.0 / self.slow, first) * (p - self.slow_power)

    @property
    def value(self) -> float:
        """Return ``F / S`` (NaN before the first error, 1 when both are zero)."""
        if self.count == 0:
            return math.nan
        if self.slow_power > 0.0:
            return self.fast_power / self.slow_power
        return 1.0 if self.fast_power == 0.0 else math.inf


@dataclass(frozen=True)
class Step:
    """One accepted update: the stamped estimate and its a-priori prediction error."""

    estimate: ModelEstimate
    error: float


@dataclass(frozen=True)
class Status:
    """One diagnostics status: ``level`` 0 = OK, 1 = WARN, a message and named fields."""

    name: str
    level: int
    message: str
    fields: Dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Report:
    """The diagnostics content at one instant (sample time unless the caller asked)."""

    stamp_ns: Optional[int]
    """Stamp of the last pair seen, or None before the first."""
    statuses: Tuple[Status, ...]
    best_order: Optional[int]
    """Best order of the bank (None without a bank or while its windows fill)."""


# ------------------------------------------------------------------------ the core
class IdentifierCore:
    """
    On-line ARX identification of stamped u / y samples (module docstring).

    Parameters
    ----------
    config : mapping
        Settings by name (:data:`DEFAULTS` fills the missing ones); ValueError with the
        reason when they cannot run together.
    log : callable, optional
        ``log(level, text)`` for the events a person should see (re-initialised, restored,
        a sample_time that does not match the stamps, a failed save).

    Attributes
    ----------
    n_nonfinite : int
        Pairs dropped for a non-finite u or y.
    n_reinit : int
        Structure changes that re-initialised the estimator.

    """

    def __init__(self, config: Mapping[str, Any], log: Optional[Log] = None) -> None:
        cfg = {**DEFAULTS, **config}
        problem = config_problem(cfg)
        if problem:
            raise ValueError(problem)
        self._cfg = cfg
        self._log = log or (lambda level, text: None)
        self.n_nonfinite = 0
        self.n_reinit = 0
        self._restart_next = False
        self._last_stamp: Optional[int] = None
        self._next_report: Optional[int] = None
        self._pairs_at_report = 0
        self._last_save_error = ''
        self._steps: List[Step] = []
        self._reports: List[Report] = []
        self._est = build_estimator(cfg)
        self._bank = build_bank(cfg)
        self._make_monitors()
        self._make_pairer()
        self._apply_enabled()

    # -- read-only views -----------------------------------------------------------------

    @property
    def config(self) -> Dict[str, Any]:
        """Return a copy of the settings in force."""
        return dict(self._cfg)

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
        """Return the StampPairer; its counters are part of every report."""
        return self._pairer

    @property
    def structure(self) -> ArxStructure:
        """Return the ARX structure of the running estimator."""
        return self._est.structure

    def describe(self) -> str:
        """Return one line naming the method, the structure and whether it adapts."""
        est = self._est
        s = est.structure
        return (f'{est.method} ARX(na={s.na}, nb={s.nb}, d={s.d}), '
                f'{"frozen" if est.frozen else "adapting"}')

    # -- samples -------------------------------------------------------------------------

    def offer_u(self, stamp_ns: int, u: float) -> Sequence[Step]:
        """Add one input sample; return the updates it completed (stamp order)."""
        self._pairer.add_u(stamp_ns, u)
        return self._take_steps()

    def offer_y(self, stamp_ns: int, y: float) -> Sequence[Step]:
        """Add one output sample; return the updates it completed (stamp order)."""
        self._pairer.add_y(stamp_ns, y)
        return self._take_steps()

    def _take_steps(self) -> Sequence[Step]:
        steps = self._steps
        if not steps:
            return ()
        self._steps = []
        return steps

    @property
    def has_reports(self) -> bool:
        """Return True when reports fell due since the last :meth:`pop_reports`."""
        return bool(self._reports)

    def pop_reports(self) -> List[Report]:
        """Return the reports that fell due on sample time since the last call."""
        reports, self._reports = self._reports, []
        return reports

    def _on_pair(self, stamp: int, u: float, y: float, gap: bool) -> None:
        """Run one stamp-ordered pair through the estimator (the pairer's sink)."""
        self._last_stamp = stamp
        upd = None
        if not (math.isfinite(u) and math.isfinite(y)):
            # dropped: theta, P untouched; the missing sample is a gap in the sequence
            self.n_nonfinite += 1
            self._restart_next = True
        else:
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
                self._trend.push(upd.error)
        due = self._report_due(stamp)
        if due:
            self._reports.append(self.report())
        if upd is not None:
            self._steps.append(Step(self._estimate(stamp, upd.lam), upd.error))

    def _report_due(self, stamp: int) -> bool:
        nxt, period = self._next_report, self._period_ns
        if nxt is None or stamp >= nxt or stamp < nxt - period:
            self._next_report = stamp + period  # (the last test: the clock went back)
            return nxt is not None
        return False

    def _estimate(self, stamp: int, lam: float) -> ModelEstimate:
        est = self._est
        s = est.structure
        return ModelEstimate(stamp_ns=stamp, na=s.na, nb=s.nb, delay=s.d,
                             theta=est.theta.copy(), lam=float(lam), trace_p=est.trace,
                             excitation=self._excitation_value,
                             white_fraction=self._white_fraction,
                             error_trend=self._trend.value)

    def _restart_history(self) -> None:
        self._est.restart_history()
        if self._bank is not None:
            self._bank.restart_history()

    # -- reports -------------------------------------------------------------------------

    def report(self) -> Report:
        """Refresh the excitation and whiteness measures and return the diagnostics now."""
        statuses = [self._estimator_status()]
        best = None
        if self._bank is not None:
            status, best = self._bank_status()
            statuses.append(status)
        return Report(self._last_stamp, tuple(statuses), best)

    def _estimator_status(self) -> Status:
        est, cfg, pairer = self._est, self._cfg, self._pairer
        s = est.structure
        residuals = self._residuals
        test = (residuals.whiteness(cfg['whiteness_lags'], cfg['whiteness_threshold'])
                if residuals.full else None)
        self._white_fraction = math.nan if test is None else 1.0 - test.fraction_outside
        min_eig = self._excitation.min_eig()
        self._excitation_value = min_eig if self._excitation.count else math.nan
        warnings = []
        if pairer.n_pairs == self._pairs_at_report:
            warnings.append('no samples')
        self._pairs_at_report = pairer.n_pairs
        if pairer.n_pairs >= 100 and pairer.n_gaps > pairer.n_pairs // 2:
            warnings.append('most pairs follow a gap: does sample_time match the stamps?')
            if not self._warned_gaps:
                self._warned_gaps = True
                self._log('warning', f'{pairer.n_gaps} of {pairer.n_pairs} pairs follow a gap '
                          f'in the stamps: does sample_time ({cfg["sample_time"]} s) match '
                          'the sample period?')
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
            'whiteness_fraction_outside': math.nan if test is None else test.fraction_outside,
            'whiteness_samples': residuals.count,
            'error_rms': math.sqrt(residuals.mse()) if residuals.count else math.nan,
            'error_trend': self._trend.value,
            'rejected_nonfinite': self.n_nonfinite, 'rejected_estimator': est.n_rejected,
            'reinitialised': self.n_reinit,
        }
        fields.update(pairer.counters())
        message = ', '.join(warnings) if warnings else 'identifying'
        return Status('identifier: estimator', 1 if warnings else 0, message, fields)

    def _bank_status(self) -> Tuple[Status, Optional[int]]:
        bank = self._bank
        scores = bank.evaluate()
        fields = {'orders': ','.join(str(n) for n in bank.orders),
                  'best_order': bank.best if bank.best is not None else 'pending'}
        for sc in scores:
            fields[f'n{sc.order}_aic'] = sc.aic
            fields[f'n{sc.order}_error_rms'] = math.sqrt(sc.mse)  # nan while empty
            fields[f'n{sc.order}_fraction_outside'] = sc.fraction_outside
            fields[f'n{sc.order}_white'] = sc.white if sc.ready else 'pending'
        message = f'best order {bank.best}' if bank.best is not None else 'windows filling'
        return Status('identifier: order bank', 0, message, fields), bank.best

    # -- control -------------------------------------------------------------------------

    def reset(self) -> None:
        """Return the estimator (and the bank) to theta0 / P0 and empty every monitor."""
        self._est.reset()
        if self._bank is not None:
            self._bank.reset()
        self._make_monitors()
        self._log('info', f'reset to theta0 and P0: {self.describe()}')

    def enable(self, on: bool) -> None:
        """Adapt (True) or freeze theta and P while still predicting (False)."""
        self.reconfigure({'enabled': bool(on)})

    def check(self, changes: Mapping[str, Any]) -> Optional[str]:
        """Return why ``changes`` cannot be applied, or None (nothing is changed)."""
        return config_problem({**self._cfg, **changes})

    def reconfigure(self, changes: Mapping[str, Any]) -> Optional[str]:
        """
        Apply run-time setting changes at once, or return why not (nothing changed then).

        A structure / signal change (:data:`REINIT`) re-initialises the estimator from
        theta0 / P0 and says so; a forgetting change (:data:`RETUNE`) keeps theta, P and the
        forgetting state; a monitor change empties the monitors; a pairing change restarts
        the pairing and the regressor history.
        """
        reason = self.check(changes)
        if reason:
            return reason
        changed = {k for k, v in changes.items() if self._cfg[k] != v}
        self._cfg.update(changes)
        if not changed:
            return None
        cfg = self._cfg
        if changed & REINIT:
            self._est = build_estimator(cfg)
            self.n_reinit += 1
            self._log('info', f're-initialised the estimator ({", ".join(sorted(changed))} '
                      f'changed): {self.describe()}')
        elif changed & RETUNE:
            new = build_estimator(cfg)
            new.load_state(self._est.state_dict())  # keeps the new options (load_state)
            self._est = new
            self._log('info', f'retuned ({", ".join(sorted(changed & RETUNE))}), estimate '
                      f'kept: {self.describe()}')
        if changed & (REINIT | MONITORS):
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
            self._log('info', f'pairing restarted: sample_time {cfg["sample_time"]} s, '
                      f'buffer {cfg["buffer"]} samples')
        self._period_ns = int(round(cfg['diagnostics_period'] * 1e9))
        self._apply_enabled()
        if 'enabled' in changed:
            self._log('info', 'adaptation enabled' if cfg['enabled'] else
                      'adaptation frozen: theta and P kept, still predicting')
        return None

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
        self._trend = ErrorTrend(cfg['error_fast'], cfg['error_slow'])
        self._excitation_value = math.nan
        self._white_fraction = math.nan

    def _make_pairer(self) -> None:
        self._warned_gaps = False
        self._period_ns = int(round(self._cfg['diagnostics_period'] * 1e9))
        self._pairer = StampPairer(self._on_pair,
                                   sample_time_ns=int(round(self._cfg['sample_time'] * 1e9)),
                                   window=self._cfg['buffer'])

    # -- state file ----------------------------------------------------------------------

    @property
    def state_path(self) -> str:
        """Return the state file path (user expanded), '' when off."""
        return os.path.expanduser(self._cfg['state_file'])

    def restore(self) -> bool:
        """
        Load the state file when it matches the structure and method; return True if loaded.

        A corrupt or mismatched file is moved aside (``.rejected``) and the estimator starts
        from theta0; the restored history is restarted (the saved history is not followed by
        our next sample); the configured ``enabled`` wins over the saved frozen flag.
        """
        path = self.state_path
        if not path:
            return False
        try:
            state = load_state(path, STATE_KIND)
            if state is None:
                self._log('info', f'no state file at {path} yet: starting from theta0')
                return False
            if not isinstance(state.get('estimator'), dict):
                raise StateFileError(f'{path} holds no estimator state')
            self._est.load_state(state['estimator'])
        except ValueError as exc:  # StateFileError is a ValueError
            aside = set_aside(path)
            self._log('warning', f'state file ignored, starting from theta0: {_one_line(exc)}'
                      + (f' (moved to {aside})' if aside else ''))
            return False
        self._restart_history()
        bank_state = state.get('bank')
        if self._bank is not None and isinstance(bank_state, dict):
            try:
                self._bank.load_state(bank_state)
                self._bank.restart_history()
            except ValueError as exc:
                self._log('info', f'order bank state not restored: {_one_line(exc)}')
        self._apply_enabled()
        self._log('info', f'restored the estimate from {path} '
                  f'({self._est.n_updates} updates): {self.describe()}')
        return True

    def save(self) -> bool:
        """Save the state to the state file atomically; return True on success."""
        path = self.state_path
        if not path:
            return False
        state = {'estimator': self._est.state_dict(),
                 'bank': self._bank.state_dict() if self._bank is not None else None,
                 'last_stamp_ns': self._last_stamp}
        try:
            save_state(path, state, STATE_KIND)
        except (OSError, ValueError) as exc:
            reason = _one_line(exc)
            if reason != self._last_save_error:  # say it once, not every period
                self._log('error', f'cannot save the state to {path}: {reason}')
            self._last_save_error = reason
            return False
        self._last_save_error = ''
        return True


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__
