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
One source, two executions: the physics as plain Python and as numba machine code.

Every physics function is written once, as plain scalar Python, and decorated with
:func:`kernel`. Called from Python it *is* that plain function (the reference
implementation, and what ``dynamics`` uses); called from a compiled function numba compiles
it inline. :func:`compile_kernel` turns a top-level function (the RK4 sample step) into a
cached ``numba.njit`` dispatcher.

numba's on-disk cache only watches the file of the top-level function, not the modules it
calls. The cache entry is therefore named after a digest of every physics source file of
this package, so an edit anywhere in ``servo_ident/plant`` compiles afresh instead of
silently running stale machine code (``test_plant_kernel`` also compares both executions).
Without numba everything still runs, in plain Python.
"""

import hashlib
from pathlib import Path
import types
from typing import Callable

try:
    import numba
    from numba.extending import register_jitable
except ImportError:  # pragma: no cover - numba is a declared dependency
    numba = None

#: True when the compiled kernels are available.
HAVE_NUMBA = numba is not None


def _source_digest() -> str:
    """Return a short digest of the plant package's source files."""
    digest = hashlib.sha1()
    for path in sorted(Path(__file__).parent.glob('*.py')):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


SOURCE_DIGEST = _source_digest()


def kernel(func: Callable) -> Callable:
    """Mark a plain scalar function as callable from compiled code; return it unchanged."""
    if numba is None:
        return func
    return register_jitable(func)


def compile_kernel(func: Callable) -> Callable:
    """
    Return ``func`` compiled lazily with ``numba.njit(cache=True)``, or ``func`` itself.

    The cache entry carries :data:`SOURCE_DIGEST` in its name (see the module docstring).
    The plain function stays available as the dispatcher's ``py_func``.
    """
    if numba is None:
        return func
    clone = types.FunctionType(func.__code__, func.__globals__, func.__name__,
                               func.__defaults__, func.__closure__)
    clone.__module__ = func.__module__
    clone.__doc__ = func.__doc__
    clone.__qualname__ = f'{func.__qualname__}_{SOURCE_DIGEST}'
    return numba.njit(cache=True, fastmath=False)(clone)
