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

"""``servo-ident watch``: the live terminal view (rclpy is imported only when it runs)."""

from servo_ident import watch_view
from servo_ident.cli.options import CliError


def add_parser(verbs) -> None:
    """Add the verb to the sub-parsers ``verbs``."""
    p = verbs.add_parser(
        'watch', help='live terminal view of theta-hat, gains, tracking and health',
        description='Subscribe to the running nodes and show theta-hat, lambda, the errors, '
                    'the MIAC gains and decision, the plant state, /diagnostics and the rate '
                    'of every topic, refreshed in place; Ctrl-C quits.')
    watch_view.add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``servo-ident watch`` (rclpy is imported only here)."""
    try:
        from servo_ident import watch
    except ImportError as err:
        raise CliError(f'watch needs rclpy and the ROS 2 message packages: {err}', 1) from None
    return watch.run(args)
