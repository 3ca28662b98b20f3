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
Option schema: one declaration per tunable setting, read by every consumer.

An algorithm declares its settings once as :class:`Option` values (the estimators in a
module-level ``OPTIONS`` tuple, see ``docs/estimators.md``). From that one declaration come
the constructor's validation (:meth:`Option.validate`), the command-line flags and their
defaults (``servo_ident.cli``), the compiled-kernel packing check
(``servo_ident.estimation.kernels``), the README tables (``scripts/param_tables.py``) and
the ROS parameter declarations of the nodes (:meth:`Option.check` gives the reason string
an on-set callback returns). This module is plain Python: no numpy, no ROS.
"""

from dataclasses import dataclass
import math
import numbers
from typing import Any, Optional, Tuple

KINDS = ('real', 'int', 'choice', 'real_or_vector', 'text')
"""Value kinds: a finite real, an integer, one of ``choices``, a real / per-parameter list
of reals (each element in the range), or free text (a path, a name)."""


@dataclass(frozen=True)
class Option:
    """
    One setting: default, admissible range, unit and a one-line description.

    The range is ``low`` .. ``high`` (None: unbounded on that side), open or closed per
    ``low_open`` / ``high_open``; a ``choice`` option takes one of ``choices`` instead.
    ``flag`` is the command-line spelling (default ``--`` plus the name with dashes) and
    ``param`` the ROS parameter name (default the name).
    """

    name: str
    default: Any
    low: Optional[float]
    high: Optional[float]
    unit: str
    doc: str
    choices: Optional[Tuple[str, ...]] = None
    low_open: bool = True
    high_open: bool = False
    kind: str = 'real'
    flag: Optional[str] = None
    param: Optional[str] = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f'option {self.name}: kind must be one of {KINDS}, '
                             f'got {self.kind!r}')
        if (self.kind == 'choice') != (self.choices is not None):
            raise ValueError(f'option {self.name}: choices go with kind "choice" only')
        if self.kind == 'choice' and self.default not in self.choices:
            raise ValueError(f'option {self.name}: default {self.default!r} is not a choice')
        if (self.kind not in ('choice', 'text') and self.default is not None
                and self.check(self.default) is not None):
            raise ValueError(f'option {self.name}: default {self.default!r} is out of range '
                             f'{self.interval}')

    @property
    def cli_flag(self) -> str:
        """Return the command-line flag, e.g. ``--lam-init``."""
        return self.flag or '--' + self.name.replace('_', '-')

    @property
    def param_name(self) -> str:
        """Return the ROS parameter name."""
        return self.param or self.name

    @property
    def interval(self) -> str:
        """Return the admissible range as text, e.g. ``(0, 1]`` or ``one of 'a', 'b'``."""
        if self.kind == 'choice':
            return 'one of ' + ', '.join(map(repr, self.choices))
        if self.kind == 'text':
            return 'any text'
        lo = '(' if self.low_open else '['
        hi = ')' if self.high_open else ']'
        low = '-inf' if self.low is None else f'{self.low:g}'
        high = 'inf' if self.high is None else f'{self.high:g}'
        return f'{lo}{low}, {high}{hi}'

    def _in_range(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.low is not None and not (v > self.low if self.low_open else v >= self.low):
            return False
        if self.high is not None and not (v < self.high if self.high_open
                                          else v <= self.high):
            return False
        return True

    def check(self, value) -> Optional[str]:
        """Return why ``value`` is not admissible (a one-line reason), or None if it is."""
        if self.kind == 'choice':
            if value not in self.choices:
                return f'{self.name} must be {self.interval}, got {value!r}'
            return None
        if self.kind == 'text':
            return None if isinstance(value, str) else \
                f'{self.name} must be a string, got {value!r}'

        if self.kind == 'real_or_vector' and not _is_real(value):
            try:
                values = list(value)
            except TypeError:
                return f'{self.name} must be a real number or a list of them, got {value!r}'
            if not values or not all(_is_real(v) for v in values):
                return f'{self.name} must be real numbers in {self.interval}, got {value!r}'
            if not all(self._in_range(float(v)) for v in values):
                return f'{self.name} must be all in {self.interval}, got {values!r}'
            return None
        if self.kind == 'int':
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                return f'{self.name} must be an integer in {self.interval}, got {value!r}'
        elif not _is_real(value):
            return f'{self.name} must be a real number in {self.interval}, got {value!r}'
        if not self._in_range(float(value)):
            return f'{self.name} must be in {self.interval}, got {value!r}'
        return None

    def validate(self, value):
        """
        Return ``value`` converted (float, int, str, or list of floats); else raise.

        Raises
        ------
        ValueError
            With :meth:`check`'s reason, which names the admissible range.

        """
        reason = self.check(value)
        if reason is not None:
            raise ValueError(reason)
        if self.kind in ('choice', 'text'):
            return value
        if self.kind == 'int':
            return int(value)
        if _is_real(value):
            return float(value)
        return [float(v) for v in value]


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def defaults(options: Tuple[Option, ...]) -> dict:
    """Return ``{name: default}`` of ``options``, in declaration order."""
    return {opt.name: opt.default for opt in options}


def by_name(options: Tuple[Option, ...]) -> dict:
    """Return ``{name: Option}`` of ``options``, refusing duplicate names."""
    table = {}
    for opt in options:
        if opt.name in table:
            raise ValueError(f'option {opt.name!r} declared twice')
        table[opt.name] = opt
    return table


def number_list_problem(value, empty: str) -> Optional[str]:
    """
    Return why ``value`` is not a list of finite numbers, or None (also for None).

    ``empty`` says what an empty list means, for the reason (``'zeros'``, ``'none'``).
    """
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not all(
            _is_real(x) and math.isfinite(x) for x in value):
        return f'must be a list of finite numbers (empty = {empty}), got {value!r}'
    return None
