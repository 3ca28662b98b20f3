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
Shorter start-up for the cached numba kernels of the offline path.

The first numba function a process compiles or loads from the cache makes numba register
its numpy support, and one of those modules (``numba.np.arraymath``) checks at import time
that a BLAS is available by importing ``scipy.linalg``: 0.2 to 0.9 s on the project's
machine, for kernels that call no BLAS. :func:`defer_blas_check` imports that module with
the check answered from the presence of scipy instead, so ``scipy.linalg`` is imported only
when compiled code really uses numba's BLAS wrappers (they run the original check then).
It changes nothing when numba's internals are not as expected, when the module is already
imported, or when scipy is missing.
"""

import importlib.util
import sys


def defer_blas_check() -> bool:
    """Import ``numba.np.arraymath`` without importing scipy.linalg; return True if done."""
    if 'numba.np.arraymath' in sys.modules or importlib.util.find_spec('scipy') is None:
        return False
    try:
        from numba.np import linalg
    except ImportError:  # pragma: no cover - numba is a declared dependency
        return False
    original = getattr(linalg, 'ensure_blas', None)
    if original is None:  # pragma: no cover - another numba layout
        return False
    linalg.ensure_blas = _scipy_present
    try:
        import numba.np.arraymath  # noqa: F401  (evaluates its BLAS check now)
    finally:
        linalg.ensure_blas = original
    return True


def _scipy_present() -> None:
    """Stand in for numba's BLAS check: scipy is installed, its import can wait."""
