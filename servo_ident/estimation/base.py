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
The common step API of the recursive ARX estimators (docs/estimators.md section 6).

:class:`Estimator` owns everything that is the same for all methods: the ARX history
(section 1), the a-priori error, rejection of non-finite samples, freeze, reset, the trace
bound of section 2, the counters and the JSON state. A subclass supplies one method,
``_adapt(z, y)``, the update of its section, plus its forgetting state.

The per-sample path works on preallocated arrays. ``theta`` and ``P`` are views into one
state buffer ``[theta; P]`` (an (n + 1) x n matrix), so one matrix-vector product gives both
``z' theta`` and ``g = P z``, and one outer product updates both. The candidate update goes
into a scratch buffer of the same layout, is checked for finiteness with a single reduction
and committed with a single copy, so a rejected update leaves the state bit-identical. The
rank-one covariance update ``P - c g g'`` is formed as ``(g_i g_j) c``, which is exactly
symmetric in IEEE arithmetic, so ``P`` stays exactly symmetric without an explicit
symmetrisation step. ``z' theta`` is always evaluated the same way (:meth:`_output`), so
``predict`` and the reported errors agree to the last bit.
"""

import math
import numbers
from typing import Dict, NamedTuple, Optional, Tuple

import numpy as np

from servo_ident.estimation.regressor import ArxHistory, ArxStructure
from servo_ident.options import Option

STATE_VERSION = 1
COMMON_OPTIONS = (
    Option('p0', 1e6, 0.0, None, 'parameter^2', 'initial covariance P0 = p0 I (or one value '
           'per parameter)', kind='real_or_vector'),
    Option('trace_max', None, 0.0, None, 'parameter^2', 'bound on trace(P): P is scaled '
           'down when it exceeds it (None: off; not for ngrad / window)'),
)
"""Options every estimator takes (``theta0``, the initial estimate, is a plain vector)."""
REGISTRY: Dict[str, type] = {}
"""Estimator classes by method name, filled as the method modules are imported."""
_sum = np.add.reduce


class Update(NamedTuple):
    """Result of one accepted update (``docs/estimators.md`` section 6)."""

    k: int
    """Index of the target sample in the accepted sample sequence."""
    theta: np.ndarray
    """Copy of the new estimate ``[a1..a_na, b1..b_nb]``."""
    lam: float
    """Forgetting factor computed at this sample (1.0 for methods without one)."""
    error: float
    """A-priori prediction error ``e_t = y_t - z_t' theta_{t-1}``."""


def check_float(name: str, value, *, low: Optional[float] = None,
                high: Optional[float] = None, low_open: bool = True,
                high_open: bool = False) -> float:
    """
    Return ``value`` as a finite float inside the given interval, else raise ValueError.

    The message names the interval, e.g. ``lam must be in (0, 1], got 1.5``.
    """
    lo_br = '(' if low_open else '['
    hi_br = ')' if high_open else ']'
    interval = (f'{lo_br}{"-inf" if low is None else f"{low:g}"}, '
                f'{"inf" if high is None else f"{high:g}"}{hi_br}')
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f'{name} must be a real number in {interval}, got {value!r}')
    v = float(value)
    ok = math.isfinite(v)
    if ok and low is not None:
        ok = v > low if low_open else v >= low
    if ok and high is not None:
        ok = v < high if high_open else v <= high
    if not ok:
        raise ValueError(f'{name} must be in {interval}, got {value!r}')
    return v


def check_choice(name: str, value, choices: Tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise ValueError."""
    if value not in choices:
        raise ValueError(f'{name} must be one of {", ".join(map(repr, choices))}, got {value!r}')
    return value


def check_vector(name: str, value, n: int, *, low: Optional[float] = None,
                 low_open: bool = True) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (n,), optionally bounded below."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be {n} real numbers, got {value!r}') from None
    if arr.shape != (n,):
        raise ValueError(f'{name} must have length {n} (n_params), got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr.tolist()}')
    if low is not None and not np.all(arr > low if low_open else arr >= low):
        raise ValueError(f'{name} must be all {">" if low_open else ">="} {low:g}, '
                         f'got {arr.tolist()}')
    return arr


def _validated_common(name: str, value, n: int):
    """Return a common option checked against ``COMMON_OPTIONS`` (a vector: length ``n``)."""
    opt = next(o for o in COMMON_OPTIONS if o.name == name)
    value = opt.validate(value)
    if isinstance(value, list):
        if len(value) != n:
            raise ValueError(f'{name} must have length {n} (n_params), got {len(value)}')
        return np.array(value)
    return value


def _plain(value):
    """Return ``value`` with numpy arrays and scalars turned into plain lists / floats."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class Estimator:
    """
    Recursive estimator of ARX parameters with a filterpy-like step API.

    Subclasses: ``RLS``, ``WRLS``, ``AWRLS``, ``KalmanRW``, ``NormalisedGradient``,
    ``WindowLS``. Build them with :func:`servo_ident.estimation.make_estimator`.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay (section 1).
    p0 : float or array_like, shape (n_params,)
        Initial covariance ``P0 = p0 I`` (or ``diag(p0)``), > 0.
    theta0 : array_like, shape (n_params,), optional
        Initial estimate (zeros by default).
    trace_max : float, optional
        Bound on ``trace(P)`` (section 2, numerics): after an update with a larger trace,
        ``P`` is scaled by ``trace_max / trace(P)`` and :attr:`n_bound` counts it.

    Attributes
    ----------
    theta : ndarray, shape (n_params,)
        Current estimate (modify in place only).
    P : ndarray, shape (n_params, n_params)
        Current covariance (``C`` of section 4 for AWRLS).

    Notes
    -----
    :meth:`update` feeds one sample pair and returns an :class:`Update` (or None while the
    history fills or when the sample is rejected). Two kinds of rejection, both counted in
    :attr:`n_rejected`, both leaving ``theta``, ``P`` and the forgetting state untouched:

    - a non-finite ``u`` or ``y``: history and sample index are untouched too (the sample is
      not part of the sequence);
    - a finite pair whose update would make ``theta`` or ``P`` non-finite (overflow): the
      pair still enters the history and gets its index, so the offending values leave the
      regressor again after ``first_update`` samples.

    :attr:`n_updates` counts the updates that adapted the estimate (not the frozen ones).

    """

    method = ''
    """Method name as in ``METHODS``."""
    OPTIONS: Tuple[Option, ...] = ()
    """Method options, declared once per method module (``servo_ident.options``)."""
    _option_names: Tuple[str, ...] = ()
    _bounded = True     # trace_max applies (the method adapts a covariance)

    def __init_subclass__(cls, **kwargs):
        """Register a method class and derive its option names from ``OPTIONS``."""
        super().__init_subclass__(**kwargs)
        cls._option_names = tuple(opt.name for opt in cls.OPTIONS)
        if cls.method and cls.__module__.startswith('servo_ident.estimation.'):
            REGISTRY.setdefault(cls.method, cls)

    def __init__(self, structure: ArxStructure, *, p0=1e6, theta0=None, trace_max=None):
        if not isinstance(structure, ArxStructure):
            raise ValueError(f'structure must be an ArxStructure, got {type(structure).__name__}')
        n = structure.n_params
        self.structure = structure
        self._n = n
        self._p0 = _validated_common('p0', p0, n)
        self._theta0 = (np.zeros(n) if theta0 is None else check_vector('theta0', theta0, n))
        if trace_max is not None:
            if not self._bounded:
                raise ValueError(f'trace_max does not apply to method {self.method!r} '
                                 '(it adapts no covariance)')
            trace_max = _validated_common('trace_max', trace_max, n)
        self._trace_max = trace_max
        self._first_update = structure.first_update
        self._hist = ArxHistory(structure)
        # State buffer [theta, P] and a scratch buffer of the same layout for candidates.
        self._S = np.zeros(n + n * n)
        self._theta = self._S[:n]
        self._P = self._S[n:].reshape(n, n)
        self._W = np.zeros(n + n * n)
        self._W_theta = self._W[:n]
        self._W_P = self._W[n:].reshape(n, n)
        self._W_diag = self._W[n:][::n + 1]
        # The same buffers as (n + 1, n) matrices [theta; P]: one product gives
        # h = [z' theta; P z], and one outer product of [a; g] with g updates theta and P.
        self._S_rows = self._S.reshape(n + 1, n)
        self._W_rows = self._W.reshape(n + 1, n)
        self._h = np.zeros(n + 1)
        self._h_col = self._h[:, None]
        self._g = self._h[1:]
        self._g_col = self._g[:, None]
        self._g_row = self._g[None, :]
        self._frozen = False
        self.reset()

    # ------------------------------------------------------------------ public state
    @property
    def theta(self) -> np.ndarray:
        """Return the current estimate (a view of the state; modify in place only)."""
        return self._theta

    @property
    def P(self) -> np.ndarray:
        """Return the current covariance (a view of the state; modify in place only)."""
        return self._P

    @property
    def trace(self) -> float:
        """Return the trace of P."""
        return float(self.P.trace())

    @property
    def n_params(self) -> int:
        """Return the number of parameters."""
        return self._n

    @property
    def k(self) -> int:
        """Return the index the next accepted sample will get."""
        return self._k

    @property
    def n_updates(self) -> int:
        """Return the number of updates that adapted the estimate."""
        return self._n_updates

    @property
    def n_rejected(self) -> int:
        """Return the number of rejected samples."""
        return self._n_rejected

    @property
    def n_bound(self) -> int:
        """Return the number of trace(P) bound activations."""
        return self._n_bound

    @property
    def frozen(self) -> bool:
        """Return True while adaptation is frozen."""
        return self._frozen

    @property
    def trace_max(self) -> Optional[float]:
        """Return the trace(P) bound, or None."""
        return self._trace_max

    @property
    def lam(self) -> float:
        """Return the current forgetting factor (the one a frozen update reports)."""
        return self._current_lam()

    def options(self) -> dict:
        """Return the constructor arguments that rebuild this estimator, as plain values."""
        opts = {'p0': _plain(self._p0), 'theta0': self._theta0.tolist(),
                'trace_max': self._trace_max}
        for name in self._option_names:
            opts[name] = _plain(getattr(self, '_' + name))
        return opts

    def __repr__(self) -> str:
        s = self.structure
        return (f'{type(self).__name__}(na={s.na}, nb={s.nb}, d={s.d}, '
                f'n_updates={self._n_updates}, frozen={self._frozen})')

    # ------------------------------------------------------------------ control
    def freeze(self) -> None:
        """Stop adapting; updates keep predicting and reporting the a-priori error."""
        self._frozen = True

    def unfreeze(self) -> None:
        """Resume adapting."""
        self._frozen = False

    def reset(self) -> None:
        """
        Return to ``theta0``, ``P0`` and the initial forgetting state.

        Clears the history and zeroes the counters; :attr:`frozen` is left as it is.
        """
        self._theta[:] = self._theta0
        self._P[:] = 0.0
        np.fill_diagonal(self._P, self._p0)
        self._init_method_state()
        self._hist.clear()
        self._k = 0
        self._n_updates = 0
        self._n_rejected = 0
        self._n_bound = 0

    def restart_history(self) -> None:
        """Clear the regressor history only (a gap in the sample stream); k continues."""
        self._hist.clear()

    # ------------------------------------------------------------------ stepping
    def regressor(self) -> Optional[np.ndarray]:
        """Return ``z`` for the next target from the history, or None if not yet full."""
        return self._hist.regressor()

    def predict(self, z=None) -> Optional[float]:
        """Return ``z' theta``; ``z`` defaults to :meth:`regressor` (None if not full)."""
        if z is None:
            if not self._hist.full:
                return None
            z = self._hist.z
        return self._output(np.asarray(z, dtype=float))

    def update(self, u, y) -> Optional[Update]:
        """
        Feed the sample pair ``(u_t, y_t)``; return an :class:`Update` or None.

        None while the history fills (``t < first_update``) or when the sample is rejected.
        """
        r = self._advance(u, y)
        if r is None:
            return None
        return Update(r[0], self._theta.copy(), r[1], r[2])

    def step(self, z, y) -> Optional[Tuple[float, float]]:
        """
        Update with an explicit regressor ``z`` (no history); return ``(lam, error)``.

        Returns None when the pair is rejected (non-finite, or an update that would be
        non-finite), which is counted in :attr:`n_rejected`.
        """
        zz = np.array(z, dtype=float)
        if zz.shape != (self._n,):
            raise ValueError(f'z must have shape ({self._n},), got {zz.shape}')
        y = float(y)
        if not (math.isfinite(y) and np.all(np.isfinite(zz))):
            self._n_rejected += 1
            return None
        return self._step(zz, y)

    def _advance(self, u, y):
        """Run one sample through history and update; return ``(k, lam, e)`` or None."""
        u = float(u)
        y = float(y)
        if not (math.isfinite(u) and math.isfinite(y)):
            self._n_rejected += 1
            return None
        hist = self._hist
        if hist.count < self._first_update:
            hist.push(u, y)
            self._k += 1
            return None
        r = self._step(hist.z, y)
        # A finite pair stays part of the sequence even when its update is rejected, so a
        # huge-but-finite sample leaves the history again instead of blocking every update.
        hist.push(u, y)
        k = self._k
        self._k = k + 1
        if r is None:
            return None
        return k, r[0], r[1]

    def _step(self, z, y):
        """Adapt (or, frozen, only predict) with a finite pair; bookkeeping of section 6."""
        if self._frozen:
            e = y - self._output(z)
            if not math.isfinite(e):
                self._n_rejected += 1
                return None
            return self._current_lam(), e
        r = self._adapt(z, y)
        if r is None:
            self._n_rejected += 1
            return None
        self._n_updates += 1
        if self._trace_max is not None:
            tr = float(self._P.trace())
            if tr > self._trace_max:
                self._P *= self._trace_max / tr
                self._n_bound += 1
        return r

    def _output(self, z) -> float:
        """Return ``z' theta``, evaluated as everywhere else: row 0 of ``[theta; P] z``."""
        h = self._h
        np.dot(self._S_rows, z, out=h)
        return h.item(0)

    def _project(self, z, y: float) -> Tuple[float, float]:
        """Set ``g = P z``; return ``xi = z' g`` and the a-priori error ``y - z' theta``."""
        h = self._h
        np.dot(self._S_rows, z, out=h)
        return float(np.dot(z, self._g)), y - h.item(0)

    def _commit(self, s: float, c: Optional[float], lam: float = 1.0,
                q=None) -> bool:
        """
        Form ``theta + s g`` and ``(P - c g g') / lam + Q``, check, and commit.

        ``g`` must already hold ``P z`` (see :meth:`_project`). ``c = None`` or ``0`` keeps
        ``P``. Returns False (state untouched) when the candidate is not finite.

        With ``a = -s / c`` both parts are one rank-one update of ``[theta; P]``:
        ``[theta; P] - c [a; g] g'``, whose ``P`` block ``(g_i g_j) c`` is exactly symmetric.
        """
        if c:
            a = -s / c
            if not math.isfinite(a):      # only if s / c overflows: treat as non-finite
                return False
            self._h[0] = a
            W_rows = self._W_rows
            np.multiply(self._h_col, self._g_row, out=W_rows)
            np.multiply(W_rows, c, out=W_rows)
            np.subtract(self._S_rows, W_rows, out=W_rows)
            if lam != 1.0:
                np.divide(self._W_P, lam, out=self._W_P)
        else:                             # P is kept (AWRLS without a directional update)
            W_theta = self._W_theta
            np.multiply(self._g, s, out=W_theta)
            np.add(W_theta, self._theta, out=W_theta)
            np.copyto(self._W_P, self._P)
        if q is not None:
            np.add(self._W_diag, q, out=self._W_diag)
        if not math.isfinite(_sum(self._W)):
            return False
        np.copyto(self._S, self._W)
        return True

    # ------------------------------------------------------------------ subclass hooks
    def _adapt(self, z, y):   # pragma: no cover - abstract
        """Update theta/P with the pair (z, y); return ``(lam, e)`` or None to reject."""
        raise NotImplementedError

    def _init_method_state(self) -> None:
        """Set the initial method state, e.g. the forgetting state (called by reset)."""

    def _current_lam(self) -> float:
        """Return the forgetting factor a frozen update reports."""
        return 1.0

    def _method_state(self) -> dict:
        """Return the method's own state (forgetting state, buffers) as plain values."""
        return {}

    def _parse_method_state(self, state: dict):
        """Validate a method state; return an object for :meth:`_load_method_state`."""
        if state != {}:
            raise ValueError(f'unexpected method state for {self.method!r}: {state!r}')
        return None

    def _load_method_state(self, parsed) -> None:
        """Apply a state returned by :meth:`_parse_method_state`."""

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        """Return the full state as plain lists/floats/ints/str (``json.dumps``-able)."""
        return {
            'version': STATE_VERSION,
            'method': self.method,
            'structure': self.structure.as_dict(),
            'options': self.options(),
            'theta': self._theta.tolist(),
            'P': self.P.tolist(),
            'method_state': self._method_state(),
            'history': self._hist.state_dict(),
            'counters': {'k': self._k, 'n_updates': self._n_updates,
                         'n_rejected': self._n_rejected, 'n_bound': self._n_bound},
            'frozen': self._frozen,
        }

    def load_state(self, state: dict) -> None:
        """
        Restore a :meth:`state_dict`; the options stay this estimator's own.

        Raises ValueError (with the reason, state untouched) on a method or structure
        mismatch or a malformed dict. Use :meth:`from_state` to rebuild with saved options.
        """
        if not isinstance(state, dict):
            raise ValueError(f'state must be a dict, got {type(state).__name__}')
        try:
            if state['version'] != STATE_VERSION:
                raise ValueError(f'unsupported state version {state["version"]!r}')
            if state['method'] != self.method:
                raise ValueError(f'state is for method {state["method"]!r}, '
                                 f'this estimator is {self.method!r}')
            if state['structure'] != self.structure.as_dict():
                raise ValueError(f'state structure {state["structure"]!r} does not match '
                                 f'{self.structure.as_dict()!r}')
            n = self._n
            theta = np.array(state['theta'], dtype=float)
            P = np.array(state['P'], dtype=float)
            if theta.shape != (n,) or not np.all(np.isfinite(theta)):
                raise ValueError(f'theta must be {n} finite numbers')
            if P.shape != (n, n) or not np.all(np.isfinite(P)):
                raise ValueError(f'P must be a finite {n}x{n} matrix')
            method_state = self._parse_method_state(state['method_state'])
            history = self._hist.parse_state(state['history'])
            c = state['counters']
            counters = [c[name] for name in ('k', 'n_updates', 'n_rejected', 'n_bound')]
            if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                       for v in counters):
                raise ValueError(f'counters must be non-negative ints, got {c!r}')
            frozen = state['frozen']
            if not isinstance(frozen, bool):
                raise ValueError(f'frozen must be a bool, got {frozen!r}')
        except (KeyError, TypeError) as exc:
            raise ValueError(f'malformed estimator state: {exc!r}') from None
        self._theta[:] = theta
        self._P[:] = P
        self._load_method_state(method_state)
        self._hist.load_parsed(history)
        self._k, self._n_updates, self._n_rejected, self._n_bound = counters
        self._frozen = frozen

    @classmethod
    def from_state(cls, state: dict) -> 'Estimator':
        """Build the estimator a :meth:`state_dict` describes and load it."""
        try:
            method = state['method']
            structure = ArxStructure(**state['structure'])
            options = dict(state['options'])
        except (KeyError, TypeError) as exc:
            raise ValueError(f'malformed estimator state: {exc!r}') from None
        est = build_estimator(method, structure, **options)
        if cls is not Estimator and not isinstance(est, cls):
            raise ValueError(f'state is for method {method!r}, not a {cls.__name__}')
        est.load_state(state)
        return est


def build_estimator(method: str, structure: ArxStructure, **options) -> Estimator:
    """
    Return a new estimator of the registered ``method`` (see ``make_estimator``).

    Raises ValueError for an unknown method or an option the method does not declare.
    """
    if method not in REGISTRY:
        raise ValueError(f'unknown method {method!r} (choose from {", ".join(REGISTRY)})')
    cls = REGISTRY[method]
    common = {opt.name for opt in COMMON_OPTIONS} | {'theta0'}
    unknown = sorted(set(options) - set(cls._option_names) - common)
    if unknown:
        valid = ', '.join(cls._option_names) or 'none'
        raise ValueError(f'option {unknown[0]!r} does not apply to method {method!r} '
                         f'(its options: {valid})')
    return cls(structure, **options)
