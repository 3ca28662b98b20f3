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
The model-and-health contract between the identifier and the MIAC (no ROS imports).

One :class:`ModelEstimate` per identifier update: the ARX parameters, the stamp of the sample
the update used, and the estimator's numeric health. On the wire it is one
``sensor_msgs/JointState`` on ``/servo/ident/model`` (a stamped, named vector of doubles that
``ros2 topic echo`` prints with its names)::

    header.stamp  the sample instant of the newest (u, y) pair in the update
    name          ['a1', .., 'a<na>', 'b1', .., 'b<nb>', 'delay',
                   'lambda', 'trace_p', 'excitation', 'white_fraction', 'error_trend']
    position      the values, in the order of ``name``

``delay`` is the input delay d of the structure (a float holding an integer).
``white_fraction`` is the fraction of residual autocorrelation lags inside the 99 % bounds
(NaN until the residual window has filled), ``error_trend`` the recent over long-run
a-priori error power (1 = steady), ``excitation`` the smallest eigenvalue of the
forgetting-weighted regressor information, ``trace_p`` the trace of the covariance.
:func:`to_fields` and :func:`from_fields` convert to and from ``(names, values)``; the node
adapter copies those into the message.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

HEALTH_NAMES: Tuple[str, ...] = ('lambda', 'trace_p', 'excitation', 'white_fraction',
                                 'error_trend')
"""The health fields after the parameters and the delay, in wire order."""


@dataclass(frozen=True)
class ModelEstimate:
    """
    One identifier update: ``A(q^-1) y = B(q^-1) u(t-d)`` and its health.

    Attributes
    ----------
    stamp_ns : int
        Sample instant (ns) of the newest (u, y) pair the update used.
    na, nb, delay : int
        The ARX structure.
    theta : numpy.ndarray
        ``[a1..a_na, b1..b_nb]``.
    lam : float
        Forgetting factor of the update.
    trace_p, excitation, white_fraction, error_trend : float
        The estimator's health (module docstring).

    """

    stamp_ns: int
    na: int
    nb: int
    delay: int
    theta: np.ndarray
    lam: float = 1.0
    trace_p: float = math.nan
    excitation: float = math.nan
    white_fraction: float = math.nan
    error_trend: float = 1.0

    def health(self) -> Tuple[float, ...]:
        """Return the health fields in :data:`HEALTH_NAMES` order."""
        return (self.lam, self.trace_p, self.excitation, self.white_fraction,
                self.error_trend)


def field_names(na: int, nb: int) -> List[str]:
    """Return the wire names for an ARX(na, nb) estimate (module docstring)."""
    return ([f'a{i}' for i in range(1, na + 1)] + [f'b{i}' for i in range(1, nb + 1)]
            + ['delay', *HEALTH_NAMES])


def to_fields(est: ModelEstimate) -> Tuple[List[str], List[float]]:
    """Return ``(names, values)`` of ``est`` in wire order."""
    values = [float(v) for v in est.theta] + [float(est.delay), *map(float, est.health())]
    return field_names(est.na, est.nb), values


def from_fields(stamp_ns: int, names: Sequence[str],
                values: Sequence[float]) -> Tuple[Optional[ModelEstimate], str]:
    """
    Parse ``(names, values)`` into an estimate, or return ``(None, reason)``.

    The structure is read from the names (``a*`` then ``b*``), so a receiver sees a change
    of order as a new structure rather than as a malformed message. Non-finite parameters
    are refused; a non-finite health field is passed on (NaN = not known yet).
    """
    names = list(names)
    if len(names) != len(values):
        return None, f'{len(names)} names for {len(values)} values'
    tail = ['delay', *HEALTH_NAMES]
    if len(names) < len(tail) + 2 or names[-len(tail):] != tail:
        return None, f'names must end with {",".join(tail)}'
    head = names[:-len(tail)]
    na = sum(1 for n in head if n.startswith('a'))
    nb = len(head) - na
    if head != field_names(na, nb)[:na + nb] or nb < 1:
        return None, f'parameter names {",".join(head)!r} are not a1..a_na, b1..b_nb'
    theta = np.array(values[:na + nb], dtype=float)
    if not np.all(np.isfinite(theta)):
        return None, 'non-finite theta'
    delay = values[na + nb]
    if not (math.isfinite(delay) and delay >= 0 and delay == int(delay)):
        return None, f'delay {delay!r} is not a non-negative integer'
    h = [float(v) for v in values[na + nb + 1:]]
    return ModelEstimate(stamp_ns=int(stamp_ns), na=na, nb=nb, delay=int(delay), theta=theta,
                         lam=h[0], trace_p=h[1], excitation=h[2], white_fraction=h[3],
                         error_trend=h[4]), ''
