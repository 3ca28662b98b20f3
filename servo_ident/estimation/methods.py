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
Estimator factory: :data:`METHODS`, :func:`make_estimator` and the option schema.

Each method module declares its options once (``OPTIONS``, :class:`servo_ident.options.Option`);
:func:`method_options` and :func:`estimator_options` read those declarations, so the
command line, the kernels and the nodes agree with the constructors
(``docs/estimators.md``).
"""

from typing import Dict, Optional, Tuple, Type

from servo_ident.estimation.adf import AWRLS
from servo_ident.estimation.base import build_estimator, COMMON_OPTIONS, Estimator
from servo_ident.estimation.kalman import KalmanRW
from servo_ident.estimation.ngrad import NormalisedGradient
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.rls import RLS
from servo_ident.estimation.window import WindowLS
from servo_ident.estimation.wrls import WRLS
from servo_ident.options import defaults, Option

METHODS = ('rls', 'wrls', 'awrls', 'kalman', 'ngrad', 'window')
"""Method names accepted by :func:`make_estimator`, in documentation order."""

_CLASSES: Dict[str, Type[Estimator]] = {cls.method: cls for cls in (
    RLS, WRLS, AWRLS, KalmanRW, NormalisedGradient, WindowLS)}


def method_options(method: str) -> Dict[str, object]:
    """Return the method-specific options of ``method`` with their defaults."""
    return defaults(estimator_class(method).OPTIONS)


def estimator_options(method: Optional[str] = None) -> Tuple[Option, ...]:
    """
    Return the schema of the estimator options, for a parameter or flag generator.

    With ``method``: the common options (``p0``, ``trace_max``) and that method's. Without:
    the common options, then every method's in :data:`METHODS` order (each name once; the
    ``doc`` of a method option starts with nothing method-specific, so a consumer that
    shows them together should prefix the owning method, see :func:`option_owners`).
    """
    if method is not None:
        return COMMON_OPTIONS + estimator_class(method).OPTIONS
    out = list(COMMON_OPTIONS)
    seen = {opt.name for opt in out}
    for name in METHODS:
        for opt in _CLASSES[name].OPTIONS:
            if opt.name not in seen:
                seen.add(opt.name)
                out.append(opt)
    return tuple(out)


def option_owners(name: str) -> Tuple[str, ...]:
    """Return the methods that declare the option ``name`` (all for a common option)."""
    if name in {opt.name for opt in COMMON_OPTIONS}:
        return METHODS
    return tuple(m for m in METHODS if name in _CLASSES[m]._option_names)


def estimator_class(method: str) -> Type[Estimator]:
    """Return the class of ``method``, or raise ValueError naming the known methods."""
    if method not in METHODS:
        raise ValueError(f'unknown method {method!r} (choose from {", ".join(METHODS)})')
    return _CLASSES[method]


def make_estimator(method: str, structure: ArxStructure, *, p0=1e6, theta0=None,
                   trace_max=None, **options) -> Estimator:
    """
    Return a new estimator of ``method`` for ``structure``.

    Parameters
    ----------
    method : str
        One of :data:`METHODS`.
    structure : ArxStructure
        Model orders and delay.
    p0, theta0, trace_max
        Common options, see :class:`~servo_ident.estimation.base.Estimator`.
    **options
        Method options; names, defaults and ranges in each method module's ``OPTIONS``
        (listed by :func:`estimator_options` and in the README's estimator-options table).

    Raises
    ------
    ValueError
        Unknown method, an option that does not belong to the method, or an invalid value
        (the message names the admissible range).

    """
    estimator_class(method)
    return build_estimator(method, structure, p0=p0, theta0=theta0, trace_max=trace_max,
                           **options)
