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
Named settings of the estimators: ``preset_options(method, name)`` -> keyword options.

``paper`` is every method's shipped default, the settings of the seed paper as
docs/estimators.md reconstructs them (AWRLS: rho = 0.99, delayed order, book formula, no
floor on phi). Other presets come out of ``python -m servo_ident.studies.awrls`` (README,
"Adaptation studies"); they are selectable, not the default.

Use: ``make_estimator('awrls', structure, **preset_options('awrls', 'tracking'))``.
"""

from types import MappingProxyType
from typing import Dict, Mapping

from servo_ident.estimation.methods import method_options

PRESETS: Mapping[str, Mapping[str, Mapping[str, object]]] = MappingProxyType({
    'awrls': MappingProxyType({
        'paper': MappingProxyType({}),
        'tracking': MappingProxyType({'rho': 0.1, 'phi_min': 0.9}),
    }),
})
"""Per method, per preset name, the options that differ from the method's defaults."""


def preset_names(method: str) -> tuple:
    """Return the preset names of ``method`` (every method has ``paper``)."""
    method_options(method)                    # raises ValueError for an unknown method
    return ('paper',) + tuple(n for n in PRESETS.get(method, {}) if n != 'paper')


def preset_options(method: str, name: str) -> Dict[str, object]:
    """
    Return the full method options of preset ``name`` (defaults plus the preset's changes).

    Raises ValueError for an unknown method or preset, naming the valid presets.
    """
    options = method_options(method)
    if name not in preset_names(method):
        raise ValueError(f'unknown preset {name!r} for method {method!r} '
                         f'(choose from {", ".join(preset_names(method))})')
    options.update(PRESETS.get(method, {}).get(name, {}))
    return options
