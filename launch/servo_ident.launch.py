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
Launch the simulated stand, the identifier and the MIAC, each with its parameter file.

    ros2 launch servo_ident servo_ident.launch.py
    ros2 launch servo_ident servo_ident.launch.py config_dir:=/path/to/my/config

``config_dir`` (default: the installed ``share/servo_ident/config``) holds ``plant.yaml``,
``identifier.yaml`` and ``miac.yaml``; ``docs/design.md`` describes the nodes and topics.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node

PACKAGE = 'servo_ident'
NODES = ('plant', 'identifier', 'miac')
"""Executables started (console scripts of setup.py), each with ``<name>.yaml``."""


def generate_launch_description() -> LaunchDescription:
    """Return the three nodes with their parameter files from ``config_dir``."""
    default_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    config_dir = LaunchConfiguration('config_dir')
    actions = [DeclareLaunchArgument(
        'config_dir', default_value=default_dir,
        description='directory with plant.yaml, identifier.yaml and miac.yaml')]
    for name in NODES:
        actions.append(Node(
            package=PACKAGE, executable=name, name=name, output='screen',
            parameters=[PathJoinSubstitution([config_dir, f'{name}.yaml'])]))
    return LaunchDescription(actions)
