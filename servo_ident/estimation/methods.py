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

"""Estimator factory: ``METHODS`` and :func:`make_estimator` (EST_API.md)."""

import inspect
from typing import Dict, Type

from servo_ident.estimation.adf import AWRLS
from servo_ident.estimation.base import Estimator
from servo_ident.estimation.kalman import KalmanRW
from servo_ident.estimation.ngrad import NormalisedGradient
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.rls import RLS
from servo_ident.estimation.window import WindowLS
from servo_ident.estimation.wrls import WRLS

METHODS = ('rls', 'wrls', 'awrls', 'kalman', 'ngrad', 'window')
"""Method names accepted by :func:`make_estimator`, in documentation order."""

_CLASSES: Dict[str, Type[Estimator]] = {cls.method: cls for cls in (
    RLS, WRLS, AWRLS, KalmanRW, NormalisedGradient, WindowLS)}


def method_options(method: str) -> Dict[str, object]:
    """Return the method-specific options of ``method`` with their defaults."""
    cls = _estimator_class(method)
    params = inspect.signature(cls.__init__).parameters
    return {name: params[name].default for name in cls._option_names}


def _estimator_class(method: str) -> Type[Estimator]:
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
        Method options (defaults): rls ``lam=1.0``; wrls ``lam0=0.99, lam_init=0.95``;
        awrls ``rho=0.99, adf_order='delayed', adf_formula='book', phi_min=1e-8,
        xi_min=1e-12, Lam0=0.001, nu0=1e-6``; kalman ``q=1e-6, r2=1.0``;
        ngrad ``gamma=0.5, bias=1e-6``; window ``window=200``.

    Raises
    ------
    ValueError
        Unknown method, an option that does not belong to the method, or an invalid value.

    """
    cls = _estimator_class(method)
    unknown = sorted(set(options) - set(cls._option_names))
    if unknown:
        valid = ', '.join(cls._option_names) or 'none'
        raise ValueError(f'option {unknown[0]!r} does not apply to method {method!r} '
                         f'(its options: {valid})')
    return cls(structure, p0=p0, theta0=theta0, trace_max=trace_max, **options)
