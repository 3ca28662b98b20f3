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
``servo-ident demo``: a thin delegate to :mod:`servo_ident.demo`.

:mod:`servo_ident.demo` pulls in the plant, the controllers and the node cores (most of a
second), so it is imported only when the demo verb itself is parsed (``full``).
"""


def add_parser(verbs, full: bool = True) -> None:
    """Add the verb to the sub-parsers ``verbs`` (without its options unless ``full``)."""
    p = verbs.add_parser(
        'demo', help='closed-loop demo: plant + identifier + MIAC, then a fixed PID',
        description='Run the simulated stand, the identifier and the MIAC in lockstep with a '
                    'plant change half-way, then the same scenario with a fixed PID designed '
                    'once from the nominal model; write figures and summary.json.')
    if full:
        from servo_ident import demo
        demo.add_arguments(p)
        p.set_defaults(func=demo.run_cli)
