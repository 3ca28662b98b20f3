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

"""launch/servo_ident.launch.py: three nodes, each with its parameter file, installed."""

import ast
import importlib.util
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'servo_ident.launch.py'


def _console_scripts() -> dict:
    """Return ``{name: target}`` of setup.py's console scripts (parsed, not run)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'entry_points':
            scripts = ast.literal_eval(node.value)['console_scripts']
            return dict(s.replace(' ', '').split('=') for s in scripts)
    raise AssertionError('setup.py has no entry_points')


def _launch_nodes() -> tuple:
    tree = ast.parse(LAUNCH.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == 'NODES':
            return ast.literal_eval(node.value)
    raise AssertionError('launch file declares no NODES')


def test_launch_file_nodes_exist_and_have_their_config():
    nodes = _launch_nodes()
    assert nodes == ('plant', 'identifier', 'miac')
    scripts = _console_scripts()
    for name in nodes:
        assert scripts[name] == f'servo_ident.nodes.{name}:main'
        params = yaml.safe_load((ROOT / 'config' / f'{name}.yaml').read_text())
        assert list(params) == [name] and 'ros__parameters' in params[name]


def test_setup_installs_the_launch_file():
    text = (ROOT / 'setup.py').read_text()
    assert "('share/' + package_name + '/launch', glob('launch/*.launch.py'))" in text


def test_launch_description_has_three_nodes_with_params_files(monkeypatch, tmp_path):
    pytest.importorskip('launch')
    pytest.importorskip('launch_ros')
    from launch.launch_context import LaunchContext
    from launch_ros.actions import Node
    import ament_index_python.packages as packages
    monkeypatch.setattr(packages, 'get_package_share_directory', lambda _: str(tmp_path))
    spec = importlib.util.spec_from_file_location('servo_ident_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    nodes = [a for a in description.entities if isinstance(a, Node)]
    assert [n.node_executable for n in nodes] == ['plant', 'identifier', 'miac']
    assert {n.node_package for n in nodes} == {'servo_ident'}
    context = LaunchContext()
    context.launch_configurations['config_dir'] = str(ROOT / 'config')
    for node in nodes:
        (params,) = node._Node__parameters          # one parameter file per node
        path = ''.join(sub.perform(context) for sub in params)
        assert Path(path) == ROOT / 'config' / f'{node.node_executable}.yaml'
