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
Crash-safe JSON state files: no identified model is lost on a crash or restart.

:func:`save_state` never leaves a half-written file behind: the JSON goes to a temporary file
in the same directory, is flushed and ``fsync``-ed, then renamed over the target with
``os.replace`` (atomic on POSIX and Windows) and the directory is synced, so after a crash the
path holds either the previous complete state or the new one.

:func:`load_state` checks everything before handing the state out: the envelope
(``format``, ``version``, ``kind``), a SHA-256 of the canonical JSON of the state (a bit flip
or a hand edit is caught) and strict JSON (no NaN/Infinity). Every defect raises
:class:`StateFileError` with the reason, which a node logs before starting from scratch.
"""

import hashlib
import json
import os
import tempfile
import time
from typing import Any, Optional

FORMAT = 'servo_ident.state'
VERSION = 1
MAX_BYTES = 64 * 1024 * 1024
"""Files larger than this are refused without being read (not a state file of ours)."""


class StateFileError(ValueError):
    """A state file that cannot be used; the message says why."""


def _canonical(state: Any) -> str:
    return json.dumps(state, sort_keys=True, separators=(',', ':'), allow_nan=False)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def save_state(path: str, state: dict, kind: str) -> None:
    """
    Write ``state`` (JSON-serialisable, finite) to ``path`` atomically.

    Parameters
    ----------
    path : str
        Target file; missing parent directories are created.
    state : dict
        The payload (plain lists, numbers, strings, bools, None).
    kind : str
        What the payload is (e.g. ``'identifier'``); :func:`load_state` requires the same.

    Raises
    ------
    ValueError
        The state is not JSON-serialisable or holds NaN/inf (nothing is written).
    OSError
        The file cannot be written (the previous file, if any, is left as it was).

    """
    if not isinstance(state, dict):
        raise ValueError(f'state must be a dict, got {type(state).__name__}')
    try:
        body = _canonical(state)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'state is not finite plain JSON: {exc}') from None
    envelope = {'format': FORMAT, 'version': VERSION, 'kind': kind,
                'saved_at': time.time(), 'sha256': _digest(body)}
    # The state is embedded as its canonical text so the checksum covers exactly those bytes.
    text = json.dumps(envelope, sort_keys=True)[:-1] + ', "state": ' + body + '}\n'
    path = os.path.abspath(path)
    directory = os.path.dirname(path)
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix='.' + os.path.basename(path) + '.',
                               suffix='.tmp')
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _sync_directory(directory)


def _sync_directory(directory: str) -> None:
    """Make the rename durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _no_constants(name: str) -> float:
    raise ValueError(f'non-finite number {name}')


def load_state(path: str, kind: str) -> Optional[dict]:
    """
    Return the state saved at ``path`` by :func:`save_state`, or None when there is no file.

    Raises
    ------
    StateFileError
        The file exists but is unreadable, not valid JSON, not a state file, of another
        version or kind, or its checksum does not match (corrupted or edited).

    """
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f'cannot read {path}: {exc.strerror or exc}') from None
    if size > MAX_BYTES:
        raise StateFileError(f'{path} is {size} bytes, larger than any state file '
                             f'({MAX_BYTES} bytes)')
    try:
        with open(path, 'r', encoding='utf-8') as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise StateFileError(f'cannot read {path}: {exc}') from None
    try:
        data = json.loads(text, parse_constant=_no_constants)
    except ValueError as exc:
        raise StateFileError(f'{path} is not valid JSON ({exc})') from None
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise StateFileError(f'{path} is not a servo_ident state file')
    if data.get('version') != VERSION:
        raise StateFileError(f'{path} has state file version {data.get("version")!r}, '
                             f'expected {VERSION}')
    if data.get('kind') != kind:
        raise StateFileError(f'{path} holds a {data.get("kind")!r} state, expected {kind!r}')
    state = data.get('state')
    if not isinstance(state, dict):
        raise StateFileError(f'{path} has no state object')
    if _digest(_canonical(state)) != data.get('sha256'):
        raise StateFileError(f'{path} failed its checksum (corrupted or edited)')
    return state


def set_aside(path: str) -> Optional[str]:
    """
    Rename an unusable state file to ``<path>.rejected`` and return that path.

    A node that ignores a corrupt or mismatched file keeps it for inspection this way
    instead of overwriting it at its next save. Returns None when there is nothing to move
    or the rename fails.
    """
    if not os.path.isfile(path):
        return None
    target = path + '.rejected'
    try:
        os.replace(path, target)
    except OSError:
        return None
    return target
