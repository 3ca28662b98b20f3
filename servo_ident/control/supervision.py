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
Supervision of the retune: what separates a service from a textbook formula (docs/tuning.md).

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
   the characteristic polynomial (:mod:`servo_ident.control.closed_loop`; compiled: the
   largest root modulus without the roots, a few us); a pole outside ``radius`` rejects it.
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

One decision flow, two implementations of the numbers behind it (tuning.md, cost). The
reference (``Supervisor(..., compiled=False)``): :class:`ArxModel`, the rules,
:func:`~servo_ident.control.pole_placement.reference_pole_placement` and ``dgeev`` on the
companion matrix. The default, for ``na, nb <= 3``, ``d <= 4`` with numba: one call of
:func:`servo_ident.control.cycle_kernels.cycle` per cycle computes the model's check values,
the exact pole-placement design, its closed-loop radius (Schur-Cohn-Jury bisection), the
rate-limit fraction and the rate-limited controller with its radius; other rules design in
Python and are guarded by the compiled radius. What the kernels leave out (an unusable
``theta``, a rule's refusal, an ill-conditioned Sylvester matrix, a long controller) takes
the reference path, so every reason keeps its words. test_supervision_fast.py holds the two
to identical decisions, gains and radii to 1e-9.
"""

from dataclasses import dataclass, field, replace
import math
from types import MappingProxyType
from typing import Mapping, Optional, Tuple

import numpy as np

from servo_ident.compiled import HAVE_NUMBA
from servo_ident.control import cycle_kernels as ck
from servo_ident.control.closed_loop import spectral_radius
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pid_forms import delta_list
from servo_ident.control.pole_placement import (kernel_design, kernel_setup,
                                                reference_pole_placement, RULE as PP_RULE)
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


_new_decision = object.__new__


def _padded(a: Tuple[float, ...], n: int) -> np.ndarray:
    out = np.zeros(n)
    out[:len(a)] = a
    return out


def filter_fraction(config: SupervisorConfig, T0: float) -> float:
    """Return the gain filter's step per cycle, ``1 - exp(-T0 / tau)`` (1: no filter)."""
    tau = config.filter_tau
    return 1.0 - math.exp(-T0 / tau) if tau > 0.0 else 1.0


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


class _ModelCycle:
    """This cycle's model on the reference path: :class:`ArxModel`, the rules, numpy."""

    __slots__ = ('model',)

    def __init__(self, model: ArxModel) -> None:
        self.model = model

    @property
    def b_at_one(self) -> float:
        return self.model.b_at_one

    @property
    def b_scale(self) -> float:
        return sum(map(abs, self.model.b.tolist()))  # a few coefficients: no numpy overhead

    @property
    def integrating_measure(self) -> float:
        return self.model.integrating_measure

    def common_factor_distance(self) -> float:
        return self.model.common_factor_distance()

    def radius(self, design: Design) -> float:
        return spectral_radius(self.model, design)

    def design(self, rule: str, targets: Mapping, current: Design) -> Design:
        rule_fn = reference_pole_placement if rule == PP_RULE else RULES[rule]
        return rule_fn(self.model, **targets)   # rule, targets checked in config

    def rate_limit(self, current: Design, candidate: Design, max_rel_change: float,
                   max_fraction: float = 1.0):
        """
        Return ``(alpha, limited, limited_radius)`` (no limited controller for alpha 1).

        ``alpha`` is the smaller of the rate limit's fraction and ``max_fraction`` (the
        gain filter's step).
        """
        alpha = min(step_fraction(current, candidate, max_rel_change), max_fraction)
        if alpha < 1.0:
            limited = blend(current, candidate, alpha)
            return alpha, limited, self.radius(limited)
        return alpha, None, math.nan


class _Compiled:
    """
    The supervisor's state for :mod:`~servo_ident.control.cycle_kernels`.

    The scratch and result arrays, the packed configuration of the exact pole-placement
    design (None when the rule or its targets are not the kernel's), and the packed
    coefficients ``[nq, nr, q.., r~..]`` of the last few controllers, by identity.
    """

    __slots__ = ('w', 'out', 'no_cfg', 'config', 'setup_', 'packs', 'candidate', 'limited')

    def __init__(self) -> None:
        self.w = ck.scratch()
        self.out = np.zeros(ck.OUT_SIZE)
        self.no_cfg = np.zeros(ck.C_SIZE)
        self.candidate = None                # the designs whose coefficients are in out
        self.limited = None
        self.config = None
        self.setup_ = None
        self.packs = {}

    def setup(self, structure: ArxStructure, T0: float, config: SupervisorConfig) -> None:
        """Pack ``config`` for the design kernel when it is the kernel's rule (cached)."""
        if config is self.config:
            return
        self.config = config
        self.setup_ = None
        if config.rule == PP_RULE:
            try:
                self.setup_ = kernel_setup(structure.na, structure.nb, structure.d, T0,
                                           config.targets, config.max_rel_change,
                                           filter_fraction(config, T0))
            except ValueError:               # raised by the rule, in its place
                pass

    def entry(self, design: Design) -> Optional[list]:
        """
        Return ``[design, packed, hint]`` of ``design``, None if too long for the kernels.

        ``packed`` is ``[nq, nr, q.., r~..]``, ``hint`` its last radius (0: none yet).
        """
        entry = self.packs.get(id(design))
        if entry is not None and entry[0] is design:
            return entry
        nq, nr = len(design.q), len(design.r)
        if nq > ck.MAX_COEFFS or nr > ck.MAX_COEFFS:
            return None
        return self.remember(design, np.array((nq, nr) + design.q + design.r), 0.0)

    def remember(self, design: Design, packed: np.ndarray, hint: float) -> list:
        """Keep the packed coefficients of ``design`` and its radius."""
        if len(self.packs) >= 8:
            self.packs.clear()
        entry = self.packs[id(design)] = [design, packed, hint]
        return entry


_WARM = []


def _warm_up() -> None:
    """Compile (or load) the kernels once per process, before the first control cycle."""
    if _WARM:
        return
    _WARM.append(True)                       # before: the supervisor below warms nothing
    sup = Supervisor(ArxStructure(3, 3, 0), 1e-3, Design.from_gains(1.0, 0.0, 0.0, 1e-3),
                     SupervisorConfig(trust_cycles=2, max_rel_change=0.05))
    theta = [-2.8, 2.6, -0.8, 1e-4, 4e-4, 1e-4]
    for scale in (1.0, 1.0, 1.01):          # safe gains' radius, design, rate-limited step
        sup.step([v * scale for v in theta], Health(excitation=1.0, trace_p=1.0))
    RULES[PP_RULE](ArxModel(theta, 3, 3, 0, 1e-3))   # the rule alone (its own kernels)


class _CompiledCycle:
    """This cycle's model on the compiled path (same interface as :class:`_ModelCycle`)."""

    __slots__ = ('fast', 'structure', 'T0', 'theta', '_model', 'candidate', 'limited',
                 'designed_from', 'b_at_one', 'b_scale', 'integrating_measure', '_distance')

    def __init__(self, fast: _Compiled, structure: ArxStructure, T0: float,
                 theta: np.ndarray, designed_from: Optional[Design]) -> None:
        self.fast = fast
        self.structure = structure
        self.T0 = T0
        self.theta = theta
        self._model = None
        self.candidate = None
        self.limited = None
        self.designed_from = designed_from
        self.b_at_one, self.b_scale, self._distance, _, self.integrating_measure = \
            fast.w[ck.W_B1:ck.W_MEASURE + 1].tolist()

    @property
    def model(self) -> ArxModel:
        """Return the ArxModel of ``theta`` (built only for a path the kernels leave out)."""
        if self._model is None:
            self._model = ArxModel.from_structure(self.structure, self.T0, self.theta)
        return self._model

    def common_factor_distance(self) -> float:
        return self._distance

    def radius(self, design: Design) -> float:
        out = self.fast.out
        if design is self.candidate:
            return float(out[ck.O_RADIUS])
        if design is self.limited:
            return float(out[ck.O_LIMITED_RADIUS])
        entry = self.fast.entry(design)
        if entry is None:
            return spectral_radius(self.model, design)
        s = self.structure
        entry[2] = radius = ck.radius(self.fast.w, s.na, s.nb, s.d, entry[1], entry[2])
        return radius

    def design(self, rule: str, targets: Mapping, current: Design) -> Design:
        fast = self.fast
        if current is not self.designed_from:   # not the kernel's rule, or it refused
            rule_fn = reference_pole_placement if rule == PP_RULE else RULES[rule]
            return rule_fn(self.model, **targets)
        candidate = kernel_design(fast.setup_, float(self.T0), fast.out)
        self.candidate = fast.candidate = candidate
        return candidate

    def rate_limit(self, current: Design, candidate: Design, max_rel_change: float,
                   max_fraction: float = 1.0):
        """Return ``(alpha, limited, limited_radius)`` as the reference (the kernel's)."""
        if candidate is not self.candidate:
            alpha = min(step_fraction(current, candidate, max_rel_change), max_fraction)
            if alpha < 1.0:
                limited = blend(current, candidate, alpha)
                return alpha, limited, self.radius(limited)
            return alpha, None, math.nan
        out = self.fast.out
        alpha = float(out[ck.O_ALPHA])
        if not alpha < 1.0:
            return alpha, None, math.nan
        nq, nr = int(out[ck.O_LIMITED]), int(out[ck.O_LIMITED + 1])
        coeffs = out[ck.O_LIMITED + 2:ck.O_LIMITED + 2 + nq + nr].tolist()
        limited = Design.unchecked(candidate.rule, tuple(coeffs[:nq]), tuple(coeffs[nq:]),
                                   candidate.T0, candidate.targets, (),
                                   f'{alpha:.3g} of the step from the running gains')
        self.limited = self.fast.limited = limited
        return alpha, limited, float(out[ck.O_LIMITED_RADIUS])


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
    compiled : bool
        Run the cycle on the compiled kernels where they apply (default); False: the
        reference implementation throughout (the tests' oracle).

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
                 config: SupervisorConfig = SupervisorConfig(), *,
                 compiled: bool = True) -> None:
        if not isinstance(structure, ArxStructure):
            raise ValueError(f'structure must be an ArxStructure, got {structure!r}')
        self.structure = structure
        self.T0 = check_float('T0', T0, low=0.0)
        self._source = 'safe'
        self.safe = safe
        self.config = config
        s = structure
        self._fast = (_Compiled() if compiled and HAVE_NUMBA and s.na <= ck.MAX_NA
                      and s.nb <= ck.MAX_NB and s.d <= ck.MAX_D else None)
        if self._fast is not None:
            _warm_up()
        self.reset()

    @property
    def compiled(self) -> bool:
        """Return True when the cycle runs on :mod:`~servo_ident.control.cycle_kernels`."""
        return self._fast is not None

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
        self._filter_fraction = filter_fraction(config, self.T0)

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

    def _cycle(self, theta):
        """Return ``(cycle, '')`` for a usable ``theta``, else ``(None, reason)``."""
        fast = self._fast
        if fast is not None and theta is not None:
            try:                             # a copy: writable, contiguous (one signature)
                th = np.array(theta, dtype=np.float64)
            except (TypeError, ValueError):
                th = None
            s = self.structure
            if th is not None and th.ndim == 1 and th.size == s.na + s.nb:
                fast.setup(s, self.T0, self.config)
                setup = fast.setup_
                # the design speculatively, with the model, once it may be needed: one call
                current = self._current
                running, packed = ck.RUNNING_GIVEN, fast.no_cfg
                if setup is None or not (self._trusted
                                         or self._streak + 1 >= self.config.trust_cycles):
                    design = False
                elif current is fast.candidate:
                    running, design = ck.RUNNING_CANDIDATE, True
                elif current is fast.limited:
                    running, design = ck.RUNNING_LIMITED, True
                else:
                    entry = fast.entry(current)
                    design = entry is not None
                    if design:
                        packed = entry[1]
                fast.candidate = fast.limited = None     # out is overwritten now
                status = ck.cycle(th, s.na, s.nb, s.d, self.T0, fast.w,
                                  setup.cfg if design else fast.no_cfg, packed, fast.out,
                                  design, running)
                if status != ck.CYCLE_UNUSABLE:
                    return _CompiledCycle(fast, s, self.T0, th, self._current
                                          if status == ck.CYCLE_DESIGNED else None), ''
        model, reason = self._model(theta)
        return (None, reason) if model is None else (_ModelCycle(model), '')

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

    def _model_reason(self, m, integrating: bool) -> str:
        c = self.config
        b1 = m.b_at_one
        scale = m.b_scale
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
        # Decision's fields set at once (its frozen __init__ sets them one by one: ~1 us)
        d = _new_decision(Decision)
        d.__dict__.update(design=design, source=source, accepted=accepted, reason=reason,
                          candidate=candidate, radius=radius, step_fraction=fraction,
                          trusted=self._trusted, integrating=integrating)
        self.last_decision = d
        return d

    def _hold(self, reason: str, model=None, candidate=None, integrating=None) -> Decision:
        """Keep the running controller; fall back to the safe one if predicted unstable."""
        current = self._current
        source = 'safe' if self._source == 'safe' else 'held'
        if model is None:
            return self._decide(current, source, False, reason, candidate=candidate,
                                integrating=integrating)
        radius = model.radius(current)
        if source == 'held' and not radius <= self.config.radius:
            safe_radius = model.radius(self.safe)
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
        model, reason = self._cycle(theta)
        if model is None:
            self._streak = 0
            return self._hold(f'rejected: {reason}')
        reason = self._health_reason(health)
        if reason:
            self._streak = 0
            return self._hold(f'rejected: {reason}')
        integrating = model.integrating_measure <= c.integrating_tol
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
                                    radius=model.radius(self.safe),
                                    integrating=integrating)
            self._trusted = True
            if self._sign is None:
                self._sign = int(math.copysign(1, model.b_at_one))
        try:
            candidate = model.design(c.rule, c.targets, self._current)
        except DesignRejected as exc:
            return self._hold(f'rejected: {exc}', model, integrating=integrating)
        cand_radius = model.radius(candidate)
        if not cand_radius <= c.radius:
            return self._hold(f'rejected: {c.rule} candidate predicted closed-loop pole '
                              f'radius {cand_radius:.4f} > {c.radius:g}', model, candidate,
                              integrating)
        # the rate limit, or the gain filter's first-order step towards the candidate when
        # that is the smaller: the same blend, guarded the same way
        alpha, limited, limited_radius = model.rate_limit(self._current, candidate,
                                                          c.max_rel_change,
                                                          self._filter_fraction)
        how = 'filtered' if alpha == self._filter_fraction < 1.0 else 'rate-limited'
        applied, radius, reason = candidate, cand_radius, 'accepted'
        if alpha < 1.0:
            if limited_radius <= c.radius:
                applied, radius = limited, limited_radius
                reason = f'accepted: {how} to {100 * alpha:.3g} % of the step'
            else:
                reason = (f'accepted: full step, the {how} one ({100 * alpha:.3g} %) is '
                          f'predicted outside the radius ({limited_radius:.4f})')
                alpha = 1.0
        return self._decide(applied, 'adapted', True, reason, candidate=candidate,
                            radius=radius, fraction=alpha, integrating=integrating)
