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

"""Tests of the crash-safe state files (no identified model is lost)."""

import json
import os

import numpy as np
from numpy.testing import assert_array_equal
import pytest

from servo_ident import state_file
from servo_ident.estimation import ArxStructure, Estimator, make_estimator, run_batch
from servo_ident.state_file import load_state, save_state, set_aside, StateFileError


def estimator_state():
    rng = np.random.default_rng(7)
    est = make_estimator('rls', ArxStructure(3, 3, 0), lam=0.99)
    run_batch(est, rng.standard_normal(200), rng.standard_normal(200))
    return est


def test_round_trip_restores_an_estimator_bit_for_bit(tmp_path):
    est = estimator_state()
    path = tmp_path / 'ident.json'
    save_state(str(path), {'estimator': est.state_dict(), 'note': 'x'}, 'identifier')
    back = load_state(str(path), 'identifier')
    assert back['note'] == 'x'
    again = Estimator.from_state(back['estimator'])
    assert_array_equal(again.theta, est.theta)
    assert_array_equal(again.P, est.P)
    assert again.k == est.k
    assert [p.name for p in tmp_path.iterdir()] == ['ident.json']  # no temp file left


def test_missing_file_is_none_and_parent_directories_are_created(tmp_path):
    assert load_state(str(tmp_path / 'nope.json'), 'identifier') is None
    path = tmp_path / 'a' / 'b' / 'state.json'
    save_state(str(path), {'v': 1}, 'identifier')
    assert load_state(str(path), 'identifier') == {'v': 1}


def test_failed_replace_keeps_the_previous_file_and_leaves_no_temp(tmp_path, monkeypatch):
    path = tmp_path / 'state.json'
    save_state(str(path), {'v': 1}, 'identifier')

    def boom(src, dst):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(state_file.os, 'replace', boom)
    with pytest.raises(OSError, match='No space'):
        save_state(str(path), {'v': 2}, 'identifier')
    monkeypatch.undo()
    assert load_state(str(path), 'identifier') == {'v': 1}
    assert [p.name for p in tmp_path.iterdir()] == ['state.json']


def test_data_is_synced_before_the_rename(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append('fsync')
        real_fsync(fd)

    def replace(src, dst):
        events.append('replace')
        real_replace(src, dst)

    monkeypatch.setattr(state_file.os, 'fsync', fsync)
    monkeypatch.setattr(state_file.os, 'replace', replace)
    save_state(str(tmp_path / 's.json'), {'v': 1}, 'identifier')
    assert events[:2] == ['fsync', 'replace']
    assert events[2:] == ['fsync']  # the directory, so the rename survives a power cut


def test_non_finite_state_is_refused_and_nothing_written(tmp_path):
    path = tmp_path / 's.json'
    with pytest.raises(ValueError, match='not finite plain JSON'):
        save_state(str(path), {'theta': [float('nan')]}, 'identifier')
    with pytest.raises(ValueError, match='not finite plain JSON'):
        save_state(str(path), {'x': object()}, 'identifier')
    with pytest.raises(ValueError, match='must be a dict'):
        save_state(str(path), [1], 'identifier')
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('mangle, reason', [
    (lambda text: text[:len(text) // 2], 'is not valid JSON'),
    (lambda text: '', 'is not valid JSON'),
    (lambda text: '[1, 2]', 'is not a servo_ident state file'),
    (lambda text: text.replace('"version": 1', '"version": 99'), 'version 99'),
    (lambda text: text.replace('"kind": "identifier"', '"kind": "plant"'),
     "holds a 'plant' state"),
    (lambda text: text.replace('0.5', '0.25'), 'failed its checksum'),
    (lambda text: text.replace('0.5', 'NaN'), 'is not valid JSON'),
    (lambda text: text.replace('"state": ', '"state": 3, "x": '), 'no state object'),
])
def test_corrupt_or_mismatched_files_raise_a_reason(tmp_path, mangle, reason):
    path = tmp_path / 's.json'
    save_state(str(path), {'theta': [0.5, 1.0]}, 'identifier')
    path.write_text(mangle(path.read_text()))
    with pytest.raises(StateFileError, match=reason):
        load_state(str(path), 'identifier')


def test_unreadable_paths_raise_a_reason(tmp_path, monkeypatch):
    with pytest.raises(StateFileError, match='cannot read'):
        load_state(str(tmp_path), 'identifier')  # a directory
    (tmp_path / 'bin.json').write_bytes(b'\xff\xfe\x00')
    with pytest.raises(StateFileError, match='cannot read'):
        load_state(str(tmp_path / 'bin.json'), 'identifier')
    monkeypatch.setattr(state_file, 'MAX_BYTES', 10)
    (tmp_path / 'big.json').write_text(json.dumps({'format': 'x' * 20}))
    with pytest.raises(StateFileError, match='larger than any state file'):
        load_state(str(tmp_path / 'big.json'), 'identifier')


def test_set_aside_keeps_a_rejected_file_for_inspection(tmp_path):
    path = tmp_path / 's.json'
    assert set_aside(str(path)) is None
    path.write_text('garbage')
    assert set_aside(str(path)) == str(path) + '.rejected'
    assert not path.exists()
    assert (tmp_path / 's.json.rejected').read_text() == 'garbage'
    assert set_aside(str(tmp_path)) is None  # a directory is not moved
