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
Supervision of the retune: what separates a service from a textbook formula (tuning.md).

Every control cycle :meth:`Supervisor.step` takes the newest ``theta`` and the estimator's
:class:`Health` and returns a :class:`Decision`: the controller to run and one line saying
why (``accepted``, ``rejected: ...``, ``safe gains: ...``) for ``/diagnostics``. In order:

1. ``theta`` missing or not finite: hold.
2. Estimator health (excitation, ``trace(P)``, prediction-error trend, whiteness): hold
   when any is out of bounds; each unhealthy cycle restarts the trust count.
3. Model checks: zero steady-state gain ``B(1) ~ 0``, a sign flip of ``B(1)`` against the
   trusted model (or the configured sign), ``A`` and ``B`` nearly sharing a root, and,
   if configured, an integrating (``A(1) ~ 0``) or non-integrating model where the other is
   expected.
4. Trust: the configured safe gains run until ``trust_cycles`` consecutive cycles passed
   1-3.
5. Design with the configured rule (a rule's refusal is a rejection with its reason).
6. Guard: the closed-loop poles of the candidate with the identified model, predicted from
   the characteristic polynomial (:mod:`servo_ident.control.closed_loop`, tens of us); a
   pole outside ``radius`` rejects it.
7. Rate limit: the step from the running controller to the candidate is shortened to the
   fraction ``alpha`` that keeps the relative change of the gains within
   ``max_rel_change`` per cycle (module :func:`step_fraction`), and the shortened controller
   is guarded again; if it is predicted outside ``radius`` (a path between two stable
   controllers may cross instability) the full step is taken when the candidate passed 6,
   and the reason says so.
8. Filter (``filter_tau`` > 0): the running controller follows the candidates through a
   first-order low-pass on its coefficients, ``c_k = c_{k-1} + a (candidate_k - c_{k-1})``
   with ``a = 1 - exp(-T0 / filter_tau)``: a constant candidate is reached as
   ``1 - exp(-k T0 / filter_tau)``. It shares 7's blend and its guard: the step fraction is
   the smaller of ``a`` and the rate limit's ``alpha``, and a filtered controller predicted
   outside ``radius`` is replaced by the full step to the guarded candidate.

A rejected cycle keeps the last good controller; if the checked model of that cycle predicts
the held controller outside the radius, the supervisor falls back to the safe gains when
those are predicted inside it.
"""

from dataclasses import dataclass, field, replace
import math
from types import MappingProxyType
from typing import Mapping, Optional, Tuple

import numpy as np

from servo_ident.control.closed_loop import spectral_radius
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pid_forms import delta_list
from servo_ident.control.tuning import check_targets, DEFAULT_RULE, RULES
from servo_ident.estimation.base import check_float
from servo_ident.estimation.regressor import ArxStructure


@dataclass(frozen=True)
class Health:
    """
    The estimator's health in one cycle, as the supervisor reads it.

    Attributes
    ----------
    excitation : float
        Excitation measure (e.g. the smallest eigenvalue of the forgetting-weighted
        regressor information, :class:`servo_ident.estimation.health.Excitation`).
    trace_p : float
        ``trace(P)`` of the estimator.
    error_trend : float
        Growth of the prediction error: recent over long-run error power (1 = steady).
    white : bool or None
        Residual whiteness verdict; None when not evaluated this cycle.

    """

    excitation: float
    trace_p: float
    error_trend: float = 1.0
    white: Optional[bool] = None


@dataclass(frozen=True)
class SupervisorConfig:
    """
    Thresholds and policy of :class:`Supervisor` (validated; ValueError with the reason).

    Attributes
    ----------
    rule : str
        Tuning rule (:data:`servo_ident.control.tuning.RULES`).
    targets : mapping
        Targets of the rule (checked against its signature).
    radius : float
        Largest accepted predicted closed-loop pole modulus, in (0, 1). The default 0.999
        rejects anything unstable or slower than a time constant of 1000 samples.
    excitation_min : float
        Excitation must be above this (default 0: only a dead regressor is refused).
    trace_max : float
        ``trace(P)`` must be at most this (default inf; set it from ``p0`` and the
        estimator's own trace bound).
    error_trend_max : float
        The error trend must be at most this.
    require_white : bool
        Refuse a cycle whose whiteness verdict is False (None always passes).
    trust_cycles : int
        Consecutive healthy cycles before the first adapted gains (>= 1).
    max_rel_change : float
        Largest relative change of the gains per cycle (> 0; inf: no rate limit).
    gain_sign : int or None
        Expected sign of ``B(1)`` (+1 for the cylinder: a positive command extends it);
        None: the sign of the first trusted model.
    zero_gain_tol : float
        ``|B(1)| <= zero_gain_tol * sum |b_i|`` is a zero steady-state gain.
    common_factor_tol : float
        A pole and a zero closer than this in the z-plane are a common factor.
    integrating : bool or None
        True: refuse models that are not integrating; False: refuse integrating ones;
        None: no check (the flag is still reported).
    integrating_tol : float
        Tolerance of :meth:`ArxModel.is_integrating`.
    filter_tau : float
        Time constant [s] of the first-order filter on the controller coefficients
        (module docstring, 8); 0: no filter.

    """

    rule: str = DEFAULT_RULE
    targets: Mapping = field(default_factory=dict)
    radius: float = 0.999
    excitation_min: float = 0.0
    trace_max: float = math.inf
    error_trend_max: float = 3.0
    require_white: bool = False
    trust_cycles: int = 100
    max_rel_change: float = 0.05
    gain_sign: Optional[int] = None
    zero_gain_tol: float = 1e-3
    common_factor_tol: float = 1e-2
    integrating: Optional[bool] = None
    integrating_tol: float = 1e-2
    filter_tau: float = 0.0

    def __post_init__(self):
        check_targets(self.rule, dict(self.targets))
        object.__setattr__(self, 'targets', MappingProxyType(dict(self.targets)))
        check_float('radius', self.radius, low=0.0, high=1.0, high_open=True)
        check_float('excitation_min', self.excitation_min, low=0.0, low_open=False)
        if not (isinstance(self.trace_max, (int, float)) and self.trace_max > 0.0):
            raise ValueError(f'trace_max must be > 0 (inf: no bound), got {self.trace_max!r}')
        check_float('error_trend_max', self.error_trend_max, low=0.0)
        if isinstance(self.trust_cycles, bool) or not isinstance(self.trust_cycles, int) \
                or self.trust_cycles < 1:
            raise ValueError(f'trust_cycles must be an integer >= 1, got {self.trust_cycles!r}')
        if not (isinstance(self.max_rel_change, (int, float)) and self.max_rel_change > 0.0):
            raise ValueError(f'max_rel_change must be > 0 (inf: no limit), got '
                             f'{self.max_rel_change!r}')
        if self.gain_sign not in (None, 1, -1):
            raise ValueError(f'gain_sign must be +1, -1 or None, got {self.gain_sign!r}')
        check_float('zero_gain_tol', self.zero_gain_tol, low=0.0, low_open=False)
        check_float('common_factor_tol', self.common_factor_tol, low=0.0, low_open=False)
        if self.integrating not in (None, True, False):
            raise ValueError(f'integrating must be True, False or None, got '
                             f'{self.integrating!r}')
        check_float('integrating_tol', self.integrating_tol, low=0.0, low_open=False)
        check_float('filter_tau', self.filter_tau, low=0.0, low_open=False)


@dataclass(frozen=True)
class Decision:
    """
    What the supervisor decided this cycle.

    Attributes
    ----------
    design : Design
        The controller to run from now on.
    source : str
        ``'safe'`` (configured safe gains), ``'adapted'`` (accepted this cycle) or
        ``'held'`` (the last good adapted gains kept).
    accepted : bool
        True when this cycle's candidate (possibly rate-limited) was applied.
    reason : str
        One line for ``/diagnostics``.
    candidate : Design or None
        This cycle's design, if the rule produced one.
    radius : float
        Predicted closed-loop pole radius of ``design`` with this cycle's model (nan when
        there was no usable model).
    step_fraction : float
        Fraction of the step towards the candidate that was taken (1: all, 0: none).
    trusted : bool
        True once a model has been trusted.
    integrating : bool or None
        Whether this cycle's model is integrating (None without a model).

    """

    design: Design
    source: str
    accepted: bool
    reason: str
    candidate: Optional[Design] = None
    radius: float = math.nan
    step_fraction: float = 0.0
    trusted: bool = False
    integrating: Optional[bool] = None


def _padded(a: Tuple[float, ...], n: int) -> np.ndarray:
    out = np.zeros(n)
    out[:len(a)] = a
    return out


def step_fraction(current: Design, candidate: Design, max_rel_change: float) -> float:
    """
    Return the largest ``alpha`` in (0, 1] keeping the step within ``max_rel_change``.

    The gains are the backward-difference coefficients of ``Q``
    (:attr:`Design.delta`: ``[ki T0, kp, kd/T0, ..]``, all in units of output per error) and
    the coefficients of the monic ``R~``; the relative change of each vector is measured in
    its Euclidean norm. A zero controller may change freely.
    """
    if math.isinf(max_rel_change):
        return 1.0
    nq = max(len(current.q), len(candidate.q))
    nr = max(len(current.r), len(candidate.r))
    pad = [0.0] * nr
    pairs = ((delta_list(current.q, nq), delta_list(candidate.q, nq)),
             ((list(current.r) + pad)[:nr], (list(candidate.r) + pad)[:nr]))
    alpha = 1.0
    for old, new in pairs:
        base = math.hypot(*old)
        change = math.dist(old, new)
        if base > 0.0 and change > max_rel_change * base:
            alpha = min(alpha, max_rel_change * base / change)
    return alpha


def blend(current: Design, candidate: Design, alpha: float) -> Design:
    """Return the controller ``current + alpha (candidate - current)`` (coefficient-wise)."""
    nq = max(len(current.q), len(candidate.q))
    nr = max(len(current.r), len(candidate.r))
    q0, q1 = _padded(current.q, nq), _padded(candidate.q, nq)
    r0, r1 = _padded(current.r, nr), _padded(candidate.r, nr)
    q = q0 + alpha * (q1 - q0)
    r = r0 + alpha * (r1 - r0)
    r[0] = 1.0
    return Design(candidate.rule, tuple(q.tolist()), tuple(r.tolist()), candidate.T0,
                  candidate.targets, (), f'{alpha:.3g} of the step from the running gains')


class Supervisor:
    """
    Decide every cycle which controller runs (module docstring).

    Parameters
    ----------
    structure : ArxStructure
        ``na``, ``nb``, ``d`` of the identified model (the layout of ``theta``).
    T0 : float
        Sample time [s].
    safe : Design
        Configured safe controller, run until a model is trusted (e.g.
        ``Design.from_gains(kp, 0, 0, T0, rule='safe')``).
    config : SupervisorConfig
        Thresholds and policy.

    Examples
    --------
    >>> from servo_ident.estimation.regressor import ArxStructure
    >>> sup = Supervisor(ArxStructure(1, 1, 0), 0.01, Design.from_gains(1.0, 0, 0, 0.01),
    ...                  SupervisorConfig(trust_cycles=1, max_rel_change=float('inf')))
    >>> d = sup.step([-0.9, 0.1], Health(excitation=1.0, trace_p=1.0))
    >>> d.source, d.reason
    ('adapted', 'accepted')

    """

    def __init__(self, structure: ArxStructure, T0: float, safe: Design,
                 config: SupervisorConfig = SupervisorConfig()) -> None:
        if not isinstance(structure, ArxStructure):
            raise ValueError(f'structure must be an ArxStructure, got {structure!r}')
        self.structure = structure
        self.T0 = check_float('T0', T0, low=0.0)
        self._source = 'safe'
        self.safe = safe
        self.config = config
        self.reset()

    @property
    def safe(self) -> Design:
        """Return the configured safe controller."""
        return self._safe

    @safe.setter
    def safe(self, design: Design) -> None:
        """Replace the safe controller; it runs at once if the safe one is running."""
        if not isinstance(design, Design):
            raise ValueError(f'safe must be a Design, got {design!r}')
        if design.T0 != self.T0:
            raise ValueError(f'safe gains designed for T0 = {design.T0}, supervisor runs at '
                             f'T0 = {self.T0}')
        self._safe = design
        if self._source == 'safe':
            self._current = design

    @property
    def config(self) -> SupervisorConfig:
        """Return the thresholds and policy."""
        return self._config

    @config.setter
    def config(self, config: SupervisorConfig) -> None:
        """Replace the thresholds and policy (from the next cycle on)."""
        if not isinstance(config, SupervisorConfig):
            raise ValueError(f'config must be a SupervisorConfig, got {config!r}')
        self._config = config
        tau = config.filter_tau
        self._filter_fraction = 1.0 - math.exp(-self.T0 / tau) if tau > 0.0 else 1.0

    def reset(self) -> None:
        """Back to the safe gains and an untrusted model."""
        self._current = self.safe
        self._source = 'safe'
        self._trusted = False
        self._streak = 0
        self._sign = self.config.gain_sign
        self.last_decision: Optional[Decision] = None

    @property
    def design(self) -> Design:
        """Return the controller running now."""
        return self._current

    @property
    def trusted(self) -> bool:
        """Return True once a model has been trusted."""
        return self._trusted

    def configure(self, **changes) -> None:
        """Change configuration fields (validated; ValueError leaves the config unchanged)."""
        self.config = replace(self.config, **changes)
        if 'gain_sign' in changes and changes['gain_sign'] is not None:
            self._sign = changes['gain_sign']

    def set_rule(self, rule: str, **targets) -> None:
        """Select the tuning rule and its targets from the next cycle on."""
        self.configure(rule=rule, targets=targets)

    # -------------------------------------------------------------------------- checks

    def _model(self, theta):
        if theta is None:
            return None, 'no model yet'
        try:
            return ArxModel.from_structure(self.structure, self.T0, theta), ''
        except ValueError as exc:
            return None, f'unusable theta: {exc}'

    def _health_reason(self, h: Health) -> str:
        c = self.config
        if not isinstance(h, Health):
            return 'estimator unhealthy: no health record'
        if not h.excitation > c.excitation_min:
            return (f'estimator unhealthy: excitation {h.excitation:.3g} <= '
                    f'{c.excitation_min:.3g}')
        if not h.trace_p <= c.trace_max:
            return f'estimator unhealthy: trace(P) {h.trace_p:.3g} > {c.trace_max:.3g}'
        if not h.error_trend <= c.error_trend_max:
            return (f'estimator unhealthy: prediction error growing (trend '
                    f'{h.error_trend:.3g} > {c.error_trend_max:.3g})')
        if c.require_white and h.white is False:
            return 'estimator unhealthy: residuals not white'
        return ''

    def _model_reason(self, m: ArxModel, integrating: bool) -> str:
        c = self.config
        b1 = m.b_at_one
        scale = sum(map(abs, m.b.tolist()))  # a few coefficients: no numpy call overhead
        if not abs(b1) > c.zero_gain_tol * scale or scale == 0.0:
            return f'zero steady-state gain: B(1) = {b1:.3g}'
        if self._sign is not None and math.copysign(1, b1) != self._sign:
            return (f'sign flip: B(1) = {b1:.3g}, the trusted model has '
                    f'{"positive" if self._sign > 0 else "negative"} gain')
        dist = m.common_factor_distance()
        if dist < c.common_factor_tol:
            return (f'common factor: a pole and a zero of the model are {dist:.3g} apart '
                    f'(< {c.common_factor_tol:.3g})')
        if c.integrating is True and not integrating:
            return (f'not integrating (|A(1)/A~(1)| = {m.integrating_measure:.3g} > '
                    f'{c.integrating_tol:.3g}), an integrating model is expected')
        if c.integrating is False and integrating:
            return (f'integrating model (|A(1)/A~(1)| = {m.integrating_measure:.3g}), a '
                    'non-integrating one is expected')
        return ''

    # ---------------------------------------------------------------------- decisions

    def _decide(self, design: Design, source: str, accepted: bool, reason: str, *,
                candidate=None, radius=math.nan, fraction=0.0, integrating=None) -> Decision:
        self._current = design
        self._source = source
        d = Decision(design, source, accepted, reason, candidate, radius, fraction,
                     self._trusted, integrating)
        self.last_decision = d
        return d

    def _hold(self, reason: str, model: Optional[ArxModel] = None, candidate=None,
              integrating=None) -> Decision:
        """Keep the running controller; fall back to the safe one if predicted unstable."""
        current = self._current
        source = 'safe' if self._source == 'safe' else 'held'
        if model is None:
            return self._decide(current, source, False, reason, candidate=candidate,
                                integrating=integrating)
        radius = spectral_radius(model, current)
        if source == 'held' and not radius <= self.config.radius:
            safe_radius = spectral_radius(model, self.safe)
            if safe_radius <= self.config.radius:
                reason += (f'; held gains predicted outside the radius ({radius:.4f}), '
                           'falling back to the safe gains')
                return self._decide(self.safe, 'safe', False, reason, candidate=candidate,
                                    radius=safe_radius, integrating=integrating)
            reason += (f'; held gains predicted outside the radius ({radius:.4f}) and the '
                       f'safe gains too ({safe_radius:.4f}): holding')
        return self._decide(current, source, False, reason, candidate=candidate,
                            radius=radius, integrating=integrating)

    def step(self, theta, health: Health) -> Decision:
        """
        Return this cycle's decision for the identified ``theta`` and the estimator health.

        ``theta`` is ``[a1..a_na, b1..b_nb]`` of :attr:`structure`, or None when no
        estimate exists yet.
        """
        c = self.config
        model, reason = self._model(theta)
        if model is None:
            self._streak = 0
            return self._hold(f'rejected: {reason}')
        reason = self._health_reason(health)
        if reason:
            self._streak = 0
            return self._hold(f'rejected: {reason}')
        integrating = model.is_integrating(c.integrating_tol)
        reason = self._model_reason(model, integrating)
        if reason:
            self._streak = 0
            return self._hold(f'rejected: {reason}', integrating=integrating)
        self._streak += 1
        if not self._trusted:
            if self._streak < c.trust_cycles:
                return self._decide(self.safe, 'safe', False,
                                    f'safe gains: model not trusted yet ({self._streak}/'
                                    f'{c.trust_cycles} healthy cycles)',
                                    radius=spectral_radius(model, self.safe),
                                    integrating=integrating)
            self._trusted = True
            if self._sign is None:
                self._sign = int(math.copysign(1, model.b_at_one))
        try:
            candidate = RULES[c.rule](model, **c.targets)   # rule, targets checked in config
        except DesignRejected as exc:
            return self._hold(f'rejected: {exc}', model, integrating=integrating)
        cand_radius = spectral_radius(model, candidate)
        if not cand_radius <= c.radius:
            return self._hold(f'rejected: {c.rule} candidate predicted closed-loop pole '
                              f'radius {cand_radius:.4f} > {c.radius:g}', model, candidate,
                              integrating)
        alpha = step_fraction(self._current, candidate, c.max_rel_change)
        how = 'rate-limited'
        if self._filter_fraction < alpha:
            alpha, how = self._filter_fraction, 'filtered'
        applied, radius, reason = candidate, cand_radius, 'accepted'
        if alpha < 1.0:
            limited = blend(self._current, candidate, alpha)
            limited_radius = spectral_radius(model, limited)
            if limited_radius <= c.radius:
                applied, radius = limited, limited_radius
                reason = f'accepted: {how} to {100 * alpha:.3g} % of the step'
            else:
                reason = (f'accepted: full step, the {how} one ({100 * alpha:.3g} %) is '
                          f'predicted outside the radius ({limited_radius:.4f})')
                alpha = 1.0
        return self._decide(applied, 'adapted', True, reason, candidate=candidate,
                            radius=radius, fraction=alpha, integrating=integrating)
