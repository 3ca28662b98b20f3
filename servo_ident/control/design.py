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
The design record every tuning rule returns, and the rejection a rule raises.

A design is the controller ``R(z^-1) u = Q(z^-1) e`` with ``R = (1 - z^-1) R~(z^-1)``,
``R~ = 1 + r1 z^-1 + ..`` monic and ``Q = q0 + q1 z^-1 + ..`` (docs/tuning.md, pole placement:
``R = (1 - z^-1)(1 + gamma z^-1)``, ``Q = q0 + q1 z^-1 + q2 z^-2``). A PID is the case
``R~ = 1``; the pole-placement PID adds ``gamma``; the exact pole-placement controller of a
higher-order model has longer ``Q`` and ``R~``. :class:`servo_ident.control.pid.IncrementalPid`
executes every one of them exactly.

The parallel gains ``kp, ki, kd`` are read from ``Q`` alone through the backward-difference
expansion ``Q = ki T0 + kp delta + (kd/T0) delta^2 + ..`` (:mod:`servo_ident.control.pid_forms`;
for three coefficients this is the mapping of docs/tuning.md). ``R~`` is a filter ``1/R~`` in
series with that PID; its steady-state gain ``1/R~(1)`` scales the effective integral gain.
"""

from dataclasses import dataclass, field
import math
from types import MappingProxyType
from typing import Mapping, Tuple

import numpy as np

from servo_ident.control.pid_forms import delta_from_q, ideal_from_parallel, q_from_parallel


class DesignRejected(Exception):
    """
    A tuning rule refuses the model; ``reason`` says why in one line.

    Raised for properties of the identified model (integrating where the rule needs a stable
    plant, near common factors, no phase crossover, ...). Invalid targets raise ValueError.
    """

    def __init__(self, rule: str, reason: str) -> None:
        super().__init__(f'{rule}: {reason}')
        self.rule = rule
        self.reason = reason


_new_design = object.__new__


def _frozen_mapping(value) -> Mapping:
    return MappingProxyType(dict(value or {}))


@dataclass(frozen=True)
class Design:
    """
    A controller ``(1 - z^-1) R~ u = Q e`` produced by a rule (or configured by hand).

    Parameters
    ----------
    rule : str
        The rule that made it (``'pole_placement'``, ``'safe'``, ...).
    q : tuple of float
        ``(q0, q1, ..)``.
    r : tuple of float
        ``R~`` coefficients ``(1, r1, ..)``, monic; ``(1.0,)`` for a plain PID.
    T0 : float
        Sample time in seconds.
    targets : mapping
        The design targets the rule used (read-only).
    poles : tuple of complex
        Closed-loop poles the rule intends with the identified model (may be empty: the
        rule promises no pole locations).
    note : str
        Anything worth reporting (e.g. pole-placement poles left free).

    """

    rule: str
    q: Tuple[float, ...]
    r: Tuple[float, ...] = (1.0,)
    T0: float = 1e-3
    targets: Mapping = field(default_factory=dict)
    poles: Tuple[complex, ...] = ()
    note: str = ''

    def __post_init__(self):
        q = tuple(float(v) for v in self.q)
        r = tuple(float(v) for v in self.r)
        if not q:
            raise ValueError('q needs at least one coefficient')
        if not r or r[0] != 1.0:
            raise ValueError(f'r must be monic (r[0] == 1), got {r!r}')
        if not all(math.isfinite(v) for v in q + r):
            raise ValueError(f'controller coefficients must be finite, got q={q}, r={r}')
        if not (isinstance(self.T0, (int, float)) and self.T0 > 0.0):
            raise ValueError(f'T0 must be > 0, got {self.T0!r}')
        object.__setattr__(self, 'q', q)
        object.__setattr__(self, 'r', r)
        object.__setattr__(self, 'T0', float(self.T0))
        object.__setattr__(self, 'targets', _frozen_mapping(self.targets))
        object.__setattr__(self, 'poles', tuple(complex(p) for p in self.poles))

    @classmethod
    def unchecked(cls, rule: str, q: Tuple[float, ...], r: Tuple[float, ...], T0: float,
                  targets: Mapping, poles: Tuple[complex, ...], note: str = '') -> 'Design':
        """
        Return the design of fields a rule has already put in canonical form (no validation).

        The per-cycle constructor: ``q`` and ``r`` are tuples of finite Python floats with
        ``r[0] == 1.0``, ``T0`` is a float > 0, ``poles`` a tuple of Python complex; the
        caller guarantees it (the regular constructor checks and converts every field).
        A ``MappingProxyType`` of targets is kept as it is (the caller keeps its dict
        unchanged); any other mapping is copied.
        """
        design = _new_design(cls)
        # the fields set at once (the frozen dataclass refuses setattr; ~1 us field by field)
        design.__dict__.update(rule=rule, q=q, r=r, T0=T0, targets=targets
                               if type(targets) is MappingProxyType
                               else _frozen_mapping(targets), poles=poles, note=note)
        return design

    @classmethod
    def from_gains(cls, kp: float, ki: float, kd: float, T0: float, *,
                   rule: str = 'manual', targets=None, poles=(), note: str = '') -> 'Design':
        """Return the PID of the parallel gains ``kp, ki, kd`` (``R~ = 1``)."""
        return cls(rule, q_from_parallel(kp, ki, kd, T0), (1.0,), T0, targets or {},
                   poles, note)

    def _q3(self, i: int) -> float:
        return self.q[i] if i < len(self.q) else 0.0

    @property
    def q0(self) -> float:
        """Return ``q0``."""
        return self._q3(0)

    @property
    def q1(self) -> float:
        """Return ``q1`` (0 if ``Q`` is shorter)."""
        return self._q3(1)

    @property
    def q2(self) -> float:
        """Return ``q2`` (0 if ``Q`` is shorter)."""
        return self._q3(2)

    @property
    def gamma(self) -> float:
        """Return ``r1``, docs/tuning.md's ``gamma`` of ``R = (1 - z^-1)(1 + gamma z^-1)``."""
        return self.r[1] if len(self.r) > 1 else 0.0

    @property
    def is_pid(self) -> bool:
        """Return True for ``len(q) <= 3`` and ``len(r) <= 2`` (a PID, possibly with gamma)."""
        return len(self.q) <= 3 and len(self.r) <= 2

    @property
    def delta(self) -> np.ndarray:
        """Return ``[ki T0, kp, kd/T0, ..]``: ``Q`` in powers of ``1 - z^-1``."""
        return delta_from_q(self.q)

    @property
    def gains(self) -> Tuple[float, float, float]:
        """Return ``(kp, ki, kd)`` of ``Q`` (docs/tuning.md's mapping, ``R~`` not included)."""
        g = self.delta
        g = np.concatenate([g, np.zeros(max(0, 3 - g.size))])
        return (float(g[1]), float(g[0] / self.T0), float(g[2] * self.T0))

    @property
    def kp(self) -> float:
        """Return the proportional gain ``kp = K_P``."""
        return self.gains[0]

    @property
    def ki(self) -> float:
        """Return the integral gain ``ki = K_P / T_I``."""
        return self.gains[1]

    @property
    def kd(self) -> float:
        """Return the derivative gain ``kd = K_P T_D``."""
        return self.gains[2]

    @property
    def ideal(self) -> Tuple[float, float, float]:
        """Return ``(K_P, T_I, T_D)``; ValueError when ``kp == 0`` (no ideal form)."""
        return ideal_from_parallel(*self.gains)

    def as_dict(self) -> dict:
        """Return a JSON-serialisable dict (poles as ``[re, im]`` pairs)."""
        kp, ki, kd = self.gains
        return {'rule': self.rule, 'q': list(self.q), 'r': list(self.r), 'T0': self.T0,
                'kp': kp, 'ki': ki, 'kd': kd, 'gamma': self.gamma, 'is_pid': self.is_pid,
                'targets': dict(self.targets),
                'poles': [[p.real, p.imag] for p in self.poles], 'note': self.note}
