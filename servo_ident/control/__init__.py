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
PID executor, tuning rules and supervision (no ROS imports; docs/tuning.md).

- :class:`ArxModel`: the identified model ``A y = z^-d B u`` as a value object;
- :class:`Design`: every controller ``(1 - z^-1) R~ u = Q e`` a rule returns,
  :class:`DesignRejected` when a rule refuses the model;
- :func:`design` with :data:`RULES`: the tuning rules selected by name;
- :class:`IncrementalPid` (exact executor of any design, velocity-form anti-windup) and
  :class:`PositionalPid` (clamps, back-calculation / conditional integration, filtered
  derivative on measurement, bumpless gain change);
- :class:`Supervisor` with :class:`SupervisorConfig`, :class:`Health` and :class:`Decision`:
  the per-cycle retune guard;
- :func:`closed_loop_poles`, :func:`spectral_radius`, :func:`jury_stable`: the cheap
  closed-loop prediction.
"""

from servo_ident.control.closed_loop import (characteristic_polynomial, closed_loop_poles,
                                             jury_stable, spectral_radius)
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pid import IncrementalPid, PidState, PositionalPid
from servo_ident.control.supervision import Decision, Health, Supervisor, SupervisorConfig
from servo_ident.control.tuning import DEFAULT_RULE, design, rule_targets, RULES
from servo_ident.control.ziegler_nichols import ultimate_point, UltimatePoint

__all__ = [
    'ArxModel', 'characteristic_polynomial', 'closed_loop_poles', 'Decision', 'DEFAULT_RULE',
    'design', 'Design', 'DesignRejected', 'Health', 'IncrementalPid', 'jury_stable',
    'PidState', 'PositionalPid', 'rule_targets', 'RULES', 'spectral_radius', 'Supervisor',
    'SupervisorConfig', 'ultimate_point', 'UltimatePoint',
]
