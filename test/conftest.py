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

"""Shared pytest fixtures."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the shared data set beside the repository; SERVO_IDENT_SHARED_DATA overrides the directory
# (for a checkout that does not sit next to shared/, such as a git worktree)
SHARED_DATA = Path(os.environ.get('SERVO_IDENT_SHARED_DATA') or ROOT.parent / 'shared' / 'data')


@pytest.fixture
def ros():
    """Yield an isolated in-process ROS harness (one Context), torn down afterwards."""
    from rosutil import RosHarness
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def hydraulic_csv() -> Path:
    """Return the shared measured hydraulic data set, or skip when it is not beside the repo."""
    path = SHARED_DATA / 'hydraulic_actuator.csv'
    if not path.exists():
        pytest.skip(f'shared data set not found at {path}')
    return path
