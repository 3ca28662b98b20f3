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

r"""
Several servo_ident nodes in one process: the rclpy counterpart of a component container.

    ros2 run servo_ident compose identifier miac --ros-args --params-file config/demo.yaml

The named nodes (default ``identifier miac``; any of ``plant identifier miac``, each at most
once) are built in this process and spun by one executor; each reads its own section of the
params file, and ``-p`` overrides apply to all of them. Topics, parameters, services and
/diagnostics are exactly those of the separate executables. What it saves is the process
boundary. With the plant's ``loop: compiled`` it is the 1 kHz layout::

    ros2 run servo_ident compose plant identifier miac --ros-args \
        --params-file config/realtime.yaml

where the plant's compiled loop runs the MIAC's PID law and the identifier and the redesign
run beside it (:mod:`servo_ident.nodes.attached`, README "Real time").
"""

import sys
from typing import Optional, Sequence

from servo_ident.nodes import common
from servo_ident.nodes.identifier import Identifier
from servo_ident.nodes.miac import Miac
from servo_ident.nodes.plant import Plant

#: The nodes that can be composed, by executable name.
NODES = {'plant': Plant, 'identifier': Identifier, 'miac': Miac}
DEFAULT = ('identifier', 'miac')


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``compose [NODE ...] [--executor events|single] --ros-args ...``."""
    argv = list(sys.argv if args is None else args)
    parser = common.executor_parser(
        'compose', 'Run several servo_ident nodes in one process, on one executor.')
    parser.add_argument('nodes', nargs='*', metavar='NODE',
                        help=f'nodes to run, of {", ".join(NODES)} (default: '
                        f'{" ".join(DEFAULT)})')
    opts = common.parse_node_args(parser, argv)
    if opts is None:
        return 2
    names = opts.nodes or list(DEFAULT)
    unknown = [n for n in names if n not in NODES]
    if unknown:
        parser.error(f'unknown node {unknown[0]!r} (choose from {", ".join(NODES)})')
    if len(set(names)) != len(names):
        parser.error(f'each node at most once, got {" ".join(names)}')
    return common.run_nodes([NODES[n] for n in names], argv, 'compose',
                            common.executor_factory(opts.executor))


if __name__ == '__main__':
    raise SystemExit(main())
