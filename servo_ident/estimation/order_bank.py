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
A bank of recursive estimators, one per ARX order, run on the same sample stream.

This automates the paper's n = 2 versus n = 3 check on-line (``docs/estimators.md``): every order
``n`` gets its own ARX(n, n, d) estimator of the same method; each keeps the a-priori errors
of its last ``window`` updates (:class:`~servo_ident.estimation.health.ResidualWindow`).
On :meth:`OrderBank.evaluate` each order is scored by

- AIC over the window, ``N ln(V) + 2 p`` with ``V`` the mean squared a-priori error
  (validation.aic; with recursive a-priori errors ``V`` is already a predictive loss,
  Rissanen's predictive least squares, so the penalty only breaks near-ties);
- the whiteness verdict of the window (99 % bounds, fraction of lags outside <= threshold).

The best order is the one with the smallest AIC among the orders whose residuals pass the
whiteness test; when none passes, the smallest AIC among all of them. Orders whose window is
not full yet do not compete.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence

from servo_ident.estimation.health import ResidualWindow
from servo_ident.estimation.methods import make_estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.validation import DEFAULT_MAX_LAG, DEFAULT_THRESHOLD


@dataclass(frozen=True)
class OrderScore:
    """
    Score of one order of the bank at an evaluation.

    Attributes
    ----------
    order : int
        ARX order n (na = nb = n).
    n_params : int
        2 n.
    ready : bool
        The residual window is full (the order competes).
    mse : float
        Mean squared a-priori error over the window (nan when empty).
    aic : float
        AIC over the window (nan while too few residuals).
    fraction_outside : float
        Fraction of autocorrelation lags outside the 99 % bounds (nan when not computed).
    white : bool
        Whiteness verdict (False when not computed).

    """

    order: int
    n_params: int
    ready: bool
    mse: float
    aic: float
    fraction_outside: float
    white: bool


class OrderBank:
    """
    One estimator per ARX order on the same stream, scored by AIC and residual whiteness.

    Parameters
    ----------
    orders : sequence of int
        Distinct orders n >= 1 (e.g. ``[1, 2, 3, 4]``).
    method : str
        Estimation method for every order (``METHODS``).
    d : int
        Extra input delay shared by every order.
    window : int
        Sliding window of a-priori errors per order, in updates (> 4 ``max_lag``).
    max_lag, threshold
        Whiteness test settings (validation.autocorrelation).
    **options
        Estimator options shared by every order (``p0``, ``trace_max`` and the method's own);
        ``theta0`` is not accepted because its length depends on the order.

    """

    def __init__(self, orders: Sequence[int], method: str = 'awrls', *, d: int = 0,
                 window: int = 500, max_lag: int = DEFAULT_MAX_LAG,
                 threshold: float = DEFAULT_THRESHOLD, **options) -> None:
        orders = list(orders)
        if not orders:
            raise ValueError('orders must name at least one order')
        if len(set(orders)) != len(orders):
            raise ValueError(f'orders must be distinct, got {orders}')
        if 'theta0' in options:
            raise ValueError('theta0 does not apply to an order bank (its length depends on '
                             'the order)')
        if isinstance(window, bool) or not isinstance(window, int) or window <= 4 * max_lag:
            raise ValueError(f'window must be an integer > 4 max_lag = {4 * max_lag}, '
                             f'got {window!r}')
        self.orders = tuple(orders)
        self.method = method
        self.max_lag = max_lag
        self.threshold = threshold
        self.estimators = [make_estimator(method, ArxStructure(na=n, nb=n, d=d), **options)
                           for n in orders]
        self.windows = [ResidualWindow(window) for _ in orders]
        self.best: Optional[int] = None

    def update(self, u: float, y: float) -> None:
        """Feed one sample pair to every order (finite values only)."""
        for est, win in zip(self.estimators, self.windows):
            upd = est.update(u, y)
            if upd is not None:
                win.push(upd.error)

    def restart_history(self) -> None:
        """Clear every regressor history (a gap in the stream)."""
        for est in self.estimators:
            est.restart_history()

    def reset(self) -> None:
        """Reset every estimator and residual window."""
        for est, win in zip(self.estimators, self.windows):
            est.reset()
            win.reset()
        self.best = None

    def freeze(self, frozen: bool = True) -> None:
        """Freeze (or unfreeze) adaptation of every order."""
        for est in self.estimators:
            if frozen:
                est.freeze()
            else:
                est.unfreeze()

    def evaluate(self) -> List[OrderScore]:
        """Score every order now, update :attr:`best` and return the scores."""
        scores = []
        for n, est, win in zip(self.orders, self.estimators, self.windows):
            test = win.whiteness(self.max_lag, self.threshold) if win.full else None
            scores.append(OrderScore(
                order=n, n_params=est.n_params, ready=win.full and test is not None,
                mse=win.mse(), aic=win.aic(est.n_params),
                fraction_outside=test.fraction_outside if test is not None else math.nan,
                white=bool(test is not None and test.passed)))
        self.best = best_order(scores)
        return scores

    def state_dict(self) -> dict:
        """Return the estimators' states (JSON-serialisable); windows are not kept."""
        return {'orders': list(self.orders),
                'estimators': [est.state_dict() for est in self.estimators]}

    def load_state(self, state: dict) -> None:
        """
        Restore a :meth:`state_dict` of a bank with the same orders and method.

        Raises ValueError (nothing changed) when the orders differ or a state does not fit.
        """
        if not isinstance(state, dict) or list(state.get('orders', ())) != list(self.orders):
            got = state.get('orders') if isinstance(state, dict) else state
            raise ValueError(f'order bank state is for orders {got!r}, this bank runs '
                             f'{list(self.orders)}')
        states = state.get('estimators')
        if not isinstance(states, list) or len(states) != len(self.estimators):
            raise ValueError('order bank state must hold one estimator state per order')
        # validate all before changing any: load into fresh copies first
        probes = [make_estimator(est.method, est.structure, **est.options())
                  for est in self.estimators]
        for probe, sub in zip(probes, states):
            probe.load_state(sub)
        for est, sub in zip(self.estimators, states):
            est.load_state(sub)


def best_order(scores: Sequence[OrderScore]) -> Optional[int]:
    """
    Return the best order of ``scores`` (module rule), or None when no order is ready.

    Smallest AIC among the ready orders with white residuals; if none is white, smallest AIC
    among the ready orders.
    """
    ready = [s for s in scores if s.ready and not math.isnan(s.aic)]
    if not ready:
        return None
    white = [s for s in ready if s.white]
    return min(white or ready, key=lambda s: s.aic).order
