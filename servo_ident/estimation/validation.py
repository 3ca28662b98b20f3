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
Validation of identified ARX models: residual tests, prediction, simulation, order choice.

The model is the ARX model of ``docs/estimators.md`` section 1,

    y_t + a1 y_{t-1} + ... + a_na y_{t-na} = b1 u_{t-d-1} + ... + b_nb u_{t-d-nb} + e_t,

with ``theta = [a1..a_na, b1..b_nb]`` and regressor
``z_t = [-y_{t-1} .. -y_{t-na}, u_{t-d-1} .. u_{t-d-nb}]``.

Index convention used throughout: ``u`` and ``y`` are whole records and ``start``/``stop``
select the *target* samples ``t`` in ``[start, stop)``. The lags of the first targets are taken
from the record before ``start`` (measured values), so ``start`` must be at least
``structure.first_update = max(na, nb + d)``. Validating on the second half of a record
therefore uses the end of the first half only as initial conditions, as the prediction-error
literature does.

Residual tests follow Ljung, *System Identification* (2nd ed., 1999), section 16.6: the
normalised correlations of white residuals are asymptotically N(0, 1/N), so 99 % of them lie
within ``+-2.58/sqrt(N)``. The paper's Figs. 7-8 show ``R(tau)`` of the prediction error
against these bounds for n = 2 and n = 3.
"""

from dataclasses import dataclass
import math
from typing import Any, Iterable, Optional

import numpy as np

from servo_ident.estimation.regressor import ArxStructure, regression_matrix

Z99 = 2.58
"""Two-sided 99 % quantile of the standard normal distribution (rounded as in the paper)."""

DEFAULT_MAX_LAG = 25
"""Default number of lags of the correlation tests."""

DEFAULT_THRESHOLD = 0.05
"""Default largest fraction of lags allowed outside the bounds for a 'white' verdict."""


@dataclass(frozen=True)
class CorrelationTest:
    """
    Normalised correlation of residuals with 99 % bounds and its verdict.

    Attributes
    ----------
    lags : numpy.ndarray
        The lags tau (int).
    r : numpy.ndarray
        The normalised correlation at each lag (``r[lags == 0] == 1`` for an
        autocorrelation).
    bound : float
        ``z / sqrt(N)`` with N the number of residuals (``z = 2.58`` for 99 %).
    tested : numpy.ndarray
        Mask of the lags that enter the verdict (lag 0 of an autocorrelation does not).
    fraction_outside : float
        Fraction of the tested lags with ``|r| > bound``.
    threshold : float
        Largest fraction outside for which the test passes.
    passed : bool
        ``fraction_outside <= threshold`` (residuals white / uncorrelated with the input).

    """

    lags: np.ndarray
    r: np.ndarray
    bound: float
    tested: np.ndarray
    fraction_outside: float
    threshold: float
    passed: bool

    def as_dict(self, with_values: bool = False) -> dict:
        """Return a JSON-serialisable summary (optionally with the correlation values)."""
        out = {
            'bound': self.bound,
            'max_lag': int(np.max(np.abs(self.lags))),
            'fraction_outside': self.fraction_outside,
            'n_outside': int(np.sum(np.abs(self.r[self.tested]) > self.bound)),
            'n_tested': int(np.sum(self.tested)),
            'threshold': self.threshold,
            'passed': self.passed,
        }
        if with_values:
            out['lags'] = [int(v) for v in self.lags]
            out['r'] = [float(v) for v in self.r]
        return out


def _check_lag_args(n: int, max_lag: int, threshold: float, z: float) -> None:
    """Raise ValueError for unusable correlation-test arguments."""
    if isinstance(max_lag, bool) or not isinstance(max_lag, (int, np.integer)) or max_lag < 1:
        raise ValueError(f'max_lag must be an integer >= 1, got {max_lag!r}')
    if n <= max_lag:
        raise ValueError(f'need more residuals than lags: {n} residuals for max_lag {max_lag}')
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f'threshold must be in [0, 1), got {threshold!r}')
    if not z > 0.0:
        raise ValueError(f'z must be > 0, got {z!r}')


def _as_signal(x: Any, name: str) -> np.ndarray:
    """Return x as a finite 1-D float array or raise ValueError."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f'{name} must be one-dimensional, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} contains non-finite values')
    return a


def _verdict(lags: np.ndarray, r: np.ndarray, tested: np.ndarray, n: int, threshold: float,
             z: float) -> CorrelationTest:
    """Assemble a CorrelationTest from correlation values."""
    bound = z / math.sqrt(n)
    outside = np.abs(r[tested]) > bound
    fraction = float(np.mean(outside)) if outside.size else 0.0
    return CorrelationTest(lags=lags, r=r, bound=bound, tested=tested,
                           fraction_outside=fraction, threshold=float(threshold),
                           passed=bool(fraction <= threshold))


def autocorrelation(e: Any, max_lag: int = DEFAULT_MAX_LAG,
                    threshold: float = DEFAULT_THRESHOLD, z: float = Z99) -> CorrelationTest:
    r"""
    Return the normalised autocorrelation R(tau) of residuals and the whiteness verdict.

    .. math:: R(\tau) = \frac{\sum_{t=\tau}^{N-1} e_t e_{t-\tau}}{\sum_{t=0}^{N-1} e_t^2},
              \qquad \tau = 0, \dots, \mathrm{max\_lag}

    (the biased estimate, no mean removed: a residual offset is a model defect and shows as
    correlation). For white residuals R(tau), tau >= 1, is asymptotically N(0, 1/N), so the
    99 % bounds are ``+-z/sqrt(N)`` with ``z = 2.58``. The residuals count as white when the
    fraction of lags 1..max_lag outside the bounds is at most ``threshold`` (with the default
    0.05 and 25 lags: at most one lag outside; white noise passes with probability 0.97).

    Parameters
    ----------
    e : array_like
        Residuals (one-step prediction errors), finite.
    max_lag : int
        Largest lag, ``1 <= max_lag < N``.
    threshold : float
        Largest fraction of tested lags allowed outside the bounds, in [0, 1).
    z : float
        Normal quantile of the bounds (2.58 for 99 %).

    """
    e = _as_signal(e, 'residuals')
    n = e.size
    _check_lag_args(n, max_lag, threshold, z)
    energy = float(np.dot(e, e))
    if energy == 0.0:
        raise ValueError('residuals are all zero: the autocorrelation is undefined')
    lags = np.arange(max_lag + 1)
    r = np.array([np.dot(e[tau:], e[:n - tau]) for tau in lags]) / energy
    return _verdict(lags, r, lags >= 1, n, threshold, z)


def cross_correlation(u: Any, e: Any, max_lag: int = DEFAULT_MAX_LAG,
                      threshold: float = DEFAULT_THRESHOLD, z: float = Z99) -> CorrelationTest:
    r"""
    Return the normalised input-residual cross-correlation and its independence verdict.

    .. math:: R_{eu}(\tau) = \frac{\sum_t e_t u_{t-\tau}}
              {\sqrt{\sum_t u_t^2 \sum_t e_t^2}}, \qquad |\tau| \le \mathrm{max\_lag}

    with ``u`` and ``e`` aligned (``e[i]`` is the residual at the sample of ``u[i]``) and the
    sum over the samples where both exist. ``tau > 0`` relates the residual to past inputs
    (unmodelled dynamics); ``tau < 0`` to future inputs (feedback). If the residuals are white
    and independent of the input, each value is asymptotically N(0, 1/N) (Ljung eq. 16.67
    with a white residual), hence the bounds ``+-z/sqrt(N)``. The test passes when the
    fraction of lags outside is at most ``threshold``.
    """
    u = _as_signal(u, 'input')
    e = _as_signal(e, 'residuals')
    if u.size != e.size:
        raise ValueError(f'input and residuals differ in length: {u.size} != {e.size}')
    n = e.size
    _check_lag_args(n, max_lag, threshold, z)
    scale = math.sqrt(float(np.dot(u, u)) * float(np.dot(e, e)))
    if scale == 0.0:
        raise ValueError('input or residuals are all zero: the cross-correlation is undefined')
    lags = np.arange(-max_lag, max_lag + 1)
    r = np.array([np.dot(e[tau:], u[:n - tau]) if tau >= 0 else np.dot(e[:n + tau], u[-tau:])
                  for tau in lags]) / scale
    return _verdict(lags, r, np.ones(lags.size, dtype=bool), n, threshold, z)


def _target_range(n: int, structure: ArxStructure, start: Optional[int],
                  stop: Optional[int]) -> tuple[int, int]:
    """Return the checked target range [start, stop) for records of length n."""
    first = structure.first_update
    lo = first if start is None else int(start)
    hi = n if stop is None else int(stop)
    if lo < first:
        raise ValueError(f'start {lo} is before the first sample with all lags '
                         f'(max(na, nb + d) = {first})')
    if hi > n:
        raise ValueError(f'stop {hi} is beyond the record ({n} samples)')
    if hi <= lo:
        raise ValueError(f'no target samples in [{lo}, {hi}) for {structure.labels} '
                         f'({n} samples, first update at sample {first})')
    return lo, hi


def _record(u: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return u, y as finite float arrays of equal length."""
    u = _as_signal(u, 'u')
    y = _as_signal(y, 'y')
    if u.size != y.size:
        raise ValueError(f'u and y differ in length: {u.size} != {y.size}')
    return u, y


def _theta(theta: Any, structure: ArxStructure) -> np.ndarray:
    """Return theta as a float array of the structure's length."""
    t = np.asarray(theta, dtype=float).reshape(-1)
    if t.size != structure.n_params:
        raise ValueError(f'theta has {t.size} elements, the structure needs '
                         f'{structure.n_params} ({", ".join(structure.labels)})')
    return t


def _rows(u: Any, y: Any, structure: ArxStructure, start: Optional[int],
          stop: Optional[int]) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the stacked regressors Z and targets Y for the targets t in [start, stop).

    Row ``i`` of Z is ``z_t'`` for ``t = start + i`` (built by ``regression_matrix``).
    """
    u, y = _record(u, y)
    lo, hi = _target_range(y.size, structure, start, stop)
    z, target = regression_matrix(structure, u[:hi], y[:hi])
    skip = lo - structure.first_update
    return z[skip:], target[skip:]


def arx_least_squares(u: Any, y: Any, structure: ArxStructure, start: Optional[int] = None,
                      stop: Optional[int] = None) -> np.ndarray:
    """
    Return the batch least-squares ARX estimate on the targets t in [start, stop).

    Minimises ``sum_t (y_t - z_t' theta)^2`` (no prior, no forgetting) with an orthogonal
    (SVD-based) solve. With lambda = 1 and a large P0, RLS converges to this estimate
    (``docs/estimators.md`` section 2).

    Raises
    ------
    ValueError
        When there are not more targets than parameters, or when the regressors are linearly
        dependent (the input is not persistently exciting for this order).

    """
    z, target = _rows(u, y, structure, start, stop)
    if z.shape[0] <= structure.n_params:
        raise ValueError(f'too few samples for the order: {z.shape[0]} target samples for '
                         f'{structure.n_params} parameters (need more targets than parameters)')
    theta, _, rank, _ = np.linalg.lstsq(z, target, rcond=None)
    if rank < structure.n_params:
        raise ValueError(f'the regressors are linearly dependent (rank {rank} < '
                         f'{structure.n_params}): the data do not excite an ARX model of '
                         f'this order')
    return theta


def one_step_prediction(u: Any, y: Any, theta: Any, structure: ArxStructure,
                        start: Optional[int] = None, stop: Optional[int] = None) -> np.ndarray:
    """
    Return the one-step predictions ``y_hat_t = z_t' theta`` for t in [start, stop).

    The regressor uses measured past outputs (the predictor of the ARX model).
    """
    z, _ = _rows(u, y, structure, start, stop)
    return z @ _theta(theta, structure)


def simulate(u: Any, y: Any, theta: Any, structure: ArxStructure, start: Optional[int] = None,
             stop: Optional[int] = None) -> np.ndarray:
    """
    Return the free-run (simulated) output of the model for t in [start, stop).

    The model is driven by the measured input only: ``y_s,t = z_s,t' theta`` where the output
    lags of ``z_s`` are earlier *simulated* values; the ``na`` outputs before ``start`` are
    the measured ones (initial conditions). Computed as the difference equation
    ``A(q) y_s = q^-d B(q) u`` with ``scipy.signal.lfilter`` and the initial state from
    ``lfiltic``. An unstable model gives a diverging (possibly inf) simulation.
    """
    u, y = _record(u, y)
    lo, hi = _target_range(y.size, structure, start, stop)
    th = _theta(theta, structure)
    na, nb, d = structure.na, structure.nb, structure.d
    # scipy.signal costs about 1 s to import: load it only when a simulation is asked for.
    from scipy.signal import lfilter, lfiltic
    a = np.concatenate(([1.0], th[:na]))
    b = np.concatenate((np.zeros(d + 1), th[na:]))
    past_y = y[lo - na:lo][::-1]
    past_u = u[max(lo - d - nb, 0):lo][::-1]
    with np.errstate(over='ignore', invalid='ignore'):
        zi = lfiltic(b, a, past_y, past_u)
        ys, _ = lfilter(b, a, u[lo:hi], zi=zi)
    return ys


def rms(x: Any) -> float:
    """Return the root mean square ``sqrt(mean(x^2))`` of a signal."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError('rms of an empty signal')
    with np.errstate(over='ignore', invalid='ignore'):
        return float(np.sqrt(np.mean(a * a)))


def fit_percent(y: Any, y_model: Any) -> float:
    """
    Return the normalised fit ``100 (1 - ||y - y_model|| / ||y - mean(y)||)`` in percent.

    100 % is a perfect fit, 0 % is no better than the mean of y; it is negative for worse
    models (MATLAB's ``compare`` measure, NRMSE form).
    """
    y = np.asarray(y, dtype=float)
    ym = np.asarray(y_model, dtype=float)
    if y.shape != ym.shape or y.size == 0:
        raise ValueError(f'fit_percent needs two non-empty signals of equal shape, got '
                         f'{y.shape} and {ym.shape}')
    spread = float(np.linalg.norm(y - np.mean(y)))
    if spread == 0.0:
        raise ValueError('fit_percent of a constant signal is undefined')
    with np.errstate(over='ignore', invalid='ignore'):
        return float(100.0 * (1.0 - np.linalg.norm(y - ym) / spread))


def _loss(residuals: Any, n_params: int) -> tuple[float, int]:
    """Return V (mean squared residual) and N, checking N > p."""
    e = np.asarray(residuals, dtype=float).reshape(-1)
    n = e.size
    if n_params < 1:
        raise ValueError(f'n_params must be >= 1, got {n_params}')
    if n <= n_params:
        raise ValueError(f'need more residuals than parameters: N = {n}, p = {n_params}')
    return float(np.mean(e * e)), n


def aic(residuals: Any, n_params: int) -> float:
    """
    Return Akaike's information criterion ``AIC = N ln(V) + 2 p``.

    ``V = (1/N) sum e_t^2`` is the mean squared one-step residual on the estimation data,
    ``N`` the number of residuals and ``p`` the number of parameters (Ljung eq. 16.33, up to
    the constant ``N (1 + ln 2 pi)``). Smaller is better.
    """
    v, n = _loss(residuals, n_params)
    if v == 0.0:
        return -math.inf
    return n * math.log(v) + 2.0 * n_params


def fpe(residuals: Any, n_params: int) -> float:
    """
    Return Akaike's final prediction error ``FPE = V (1 + p/N) / (1 - p/N)``.

    With ``V`` the mean squared one-step residual on the estimation data, ``N`` the number of
    residuals and ``p`` the number of parameters (Ljung eq. 16.32): an estimate of the
    one-step mean squared error on fresh data. Smaller is better.
    """
    v, n = _loss(residuals, n_params)
    ratio = n_params / n
    return v * (1.0 + ratio) / (1.0 - ratio)


@dataclass(frozen=True)
class ModelValidation:
    """
    Validation of one ARX model on the target samples [start, stop) of a record.

    Attributes
    ----------
    start, stop : int
        The validated target samples.
    y : numpy.ndarray
        Measured outputs on [start, stop).
    one_step : numpy.ndarray
        One-step predictions.
    simulation : numpy.ndarray
        Free-run simulated outputs.
    residuals : numpy.ndarray
        ``y - one_step``.
    rms_one_step, rms_simulation : float
        RMS of the one-step and of the simulation error.
    fit_one_step, fit_simulation : float
        FIT % of the one-step prediction and of the simulation.
    whiteness : CorrelationTest
        Autocorrelation test of the residuals.
    independence : CorrelationTest
        Input-residual cross-correlation test.

    """

    start: int
    stop: int
    y: np.ndarray
    one_step: np.ndarray
    simulation: np.ndarray
    residuals: np.ndarray
    rms_one_step: float
    rms_simulation: float
    fit_one_step: float
    fit_simulation: float
    whiteness: CorrelationTest
    independence: CorrelationTest

    def as_dict(self) -> dict:
        """Return a JSON-serialisable summary (no sample arrays)."""
        return {
            'samples': [self.start, self.stop],
            'n': self.stop - self.start,
            'rms_one_step': self.rms_one_step,
            'rms_simulation': _json_float(self.rms_simulation),
            'fit_one_step_percent': self.fit_one_step,
            'fit_simulation_percent': _json_float(self.fit_simulation),
            'whiteness': self.whiteness.as_dict(),
            'input_residual_correlation': self.independence.as_dict(),
        }


def _json_float(x: float) -> Optional[float]:
    """Return x, or None when it is not finite (JSON has no inf/NaN)."""
    return float(x) if math.isfinite(x) else None


def validate_model(u: Any, y: Any, theta: Any, structure: ArxStructure,
                   start: Optional[int] = None, stop: Optional[int] = None,
                   max_lag: int = DEFAULT_MAX_LAG,
                   threshold: float = DEFAULT_THRESHOLD) -> ModelValidation:
    """
    Validate an ARX model on the targets [start, stop) of a record.

    One-step prediction and free-run simulation (with the measured samples before ``start``
    as initial conditions), their RMS errors and FIT %, the whiteness test of the one-step
    residuals and their cross-correlation test with the input.
    """
    u, y = _record(u, y)
    lo, hi = _target_range(y.size, structure, start, stop)
    pred = one_step_prediction(u, y, theta, structure, lo, hi)
    sim = simulate(u, y, theta, structure, lo, hi)
    measured = y[lo:hi].copy()
    res = measured - pred
    return ModelValidation(
        start=lo, stop=hi, y=measured, one_step=pred, simulation=sim, residuals=res,
        rms_one_step=rms(res), rms_simulation=rms(measured - sim),
        fit_one_step=fit_percent(measured, pred), fit_simulation=fit_percent(measured, sim),
        whiteness=autocorrelation(res, max_lag, threshold),
        independence=cross_correlation(u[lo:hi], res, max_lag, threshold))


@dataclass(frozen=True)
class OrderRecord:
    """
    One row of an order comparison (batch LS fit of ARX(n, n, d)).

    Attributes
    ----------
    structure : ArxStructure
        The fitted structure.
    theta : numpy.ndarray
        Least-squares estimate on the estimation samples.
    rms_estimation : float
        One-step RMS on the estimation samples.
    aic, fpe : float
        Information criteria from the estimation residuals (see :func:`aic`, :func:`fpe`).
    validation : ModelValidation
        Validation on the validation samples.

    """

    structure: ArxStructure
    theta: np.ndarray
    rms_estimation: float
    aic: float
    fpe: float
    validation: ModelValidation

    @property
    def order(self) -> int:
        """Return the order n (= na)."""
        return self.structure.na

    def as_dict(self) -> dict:
        """Return a JSON-serialisable summary of the row."""
        s = self.structure
        return {
            'n': s.na, 'na': s.na, 'nb': s.nb, 'd': s.d, 'n_params': s.n_params,
            'theta': dict(zip(s.labels, (float(v) for v in self.theta))),
            'rms_estimation': self.rms_estimation,
            'aic': self.aic,
            'fpe': self.fpe,
            'validation': self.validation.as_dict(),
        }


def compare_orders(u: Any, y: Any, split: int, orders: Iterable[int] = (1, 2, 3, 4),
                   d: int = 0, start: Optional[int] = None, stop: Optional[int] = None,
                   max_lag: int = DEFAULT_MAX_LAG,
                   threshold: float = DEFAULT_THRESHOLD) -> list[OrderRecord]:
    """
    Fit ARX(n, n, d) by batch least squares for each order and validate it.

    Estimation uses the targets ``[max(start, first_update), split)`` and validation the
    targets ``[split, stop)`` of the same record (the samples before ``split`` serve as
    initial conditions). ``start`` defaults to 0 and ``stop`` to the record length. This is
    the paper's n = 2 vs n = 3 comparison (Figs. 7-8) as a table: one-step RMS on both parts,
    simulation RMS, FIT %, AIC, FPE and the residual tests per order.
    """
    u, y = _record(u, y)
    lo = 0 if start is None else int(start)
    hi = y.size if stop is None else int(stop)
    if not 0 <= lo < int(split) < hi <= y.size:
        raise ValueError(f'need 0 <= start < split < stop <= {y.size}, got start {lo}, '
                         f'split {split}, stop {hi}')
    orders = list(orders)
    if not orders:
        raise ValueError('no orders to compare')
    rows = []
    for n in orders:
        structure = ArxStructure(na=n, nb=n, d=d)
        first = lo + structure.first_update
        theta = arx_least_squares(u, y, structure, first, split)
        res = y[first:split] - one_step_prediction(u, y, theta, structure, first, split)
        rows.append(OrderRecord(
            structure=structure, theta=theta, rms_estimation=rms(res),
            aic=aic(res, structure.n_params), fpe=fpe(res, structure.n_params),
            validation=validate_model(u, y, theta, structure, split, hi, max_lag, threshold)))
    return rows
