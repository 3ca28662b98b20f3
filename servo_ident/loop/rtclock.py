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
The loop's clock, sleep and memory fence, callable from numba ``nogil`` code.

``clock_ns()`` reads ``CLOCK_MONOTONIC`` (the clock of ``time.monotonic_ns``) and
``sleep_until(t_ns)`` calls ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ...)``: an
absolute deadline, so a late wake does not push the following ones back (docs/design.md,
"The real-time loop"). Both are numba intrinsics that declare the libc symbol by name and
build the ``struct timespec`` on the stack, so the compiled loop calls libc directly, without
the GIL or a Python object, and stays cacheable (a ctypes function pointer would bake an
address into the machine code). ``fence()`` emits a sequentially consistent fence: the
ordering point of the seqlock and of the record ring, and, being opaque to the optimiser,
what keeps shared-array loads inside the loop instead of hoisted out of it.

Linux only (``clock_nanosleep``); the plain-Python stand-ins below serve without numba.
"""

import time

try:
    from llvmlite import ir
    from numba.core import cgutils, types
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - numba is a declared dependency
    intrinsic = None

#: ``CLOCK_MONOTONIC`` and ``TIMER_ABSTIME`` of Linux ``<time.h>``.
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
NS_PER_S = 1_000_000_000


def _timespec_type():
    """Return the LLVM type of ``struct timespec`` on LP64 Linux (two 64-bit fields)."""
    i64 = ir.IntType(64)
    return ir.LiteralStructType([i64, i64])


def _field(builder, ts, index: int):
    """Return a pointer to field ``index`` of the timespec at ``ts``."""
    i32 = ir.IntType(32)
    return builder.gep(ts, [ir.Constant(i32, 0), ir.Constant(i32, index)])


if intrinsic is not None:
    @intrinsic
    def clock_ns(typingctx):
        """Return ``CLOCK_MONOTONIC`` in integer nanoseconds (``clock_gettime``)."""
        def codegen(context, builder, signature, args):
            i32, i64 = ir.IntType(32), ir.IntType(64)
            ts_t = _timespec_type()
            fnty = ir.FunctionType(i32, [i32, ts_t.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, 'clock_gettime')
            ts = cgutils.alloca_once(builder, ts_t)
            builder.call(fn, [ir.Constant(i32, CLOCK_MONOTONIC), ts])
            sec = builder.load(_field(builder, ts, 0))
            nsec = builder.load(_field(builder, ts, 1))
            return builder.add(builder.mul(sec, ir.Constant(i64, NS_PER_S)), nsec)
        return types.int64(), codegen

    @intrinsic
    def sleep_until(typingctx, deadline_ns):
        """Sleep until ``CLOCK_MONOTONIC`` reaches ``deadline_ns``; return the libc code."""
        def codegen(context, builder, signature, args):
            i32, i64 = ir.IntType(32), ir.IntType(64)
            ts_t = _timespec_type()
            fnty = ir.FunctionType(i32, [i32, i32, ts_t.as_pointer(), ts_t.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, 'clock_nanosleep')
            ts = cgutils.alloca_once(builder, ts_t)
            billion = ir.Constant(i64, NS_PER_S)
            builder.store(builder.sdiv(args[0], billion), _field(builder, ts, 0))
            builder.store(builder.srem(args[0], billion), _field(builder, ts, 1))
            rc = builder.call(fn, [ir.Constant(i32, CLOCK_MONOTONIC),
                                   ir.Constant(i32, TIMER_ABSTIME), ts,
                                   ir.Constant(ts_t.as_pointer(), None)])
            return builder.sext(rc, i64)
        return types.int64(types.int64), codegen

    @intrinsic
    def fence(typingctx):
        """Emit a sequentially consistent memory fence."""
        def codegen(context, builder, signature, args):
            builder.fence('seq_cst')
            return context.get_dummy_value()
        return types.void(), codegen
else:  # pragma: no cover - numba is a declared dependency
    def clock_ns() -> int:
        """Return ``CLOCK_MONOTONIC`` in integer nanoseconds."""
        return time.monotonic_ns()

    def sleep_until(deadline_ns: int) -> int:
        """Sleep until ``CLOCK_MONOTONIC`` reaches ``deadline_ns``; return 0."""
        delay = deadline_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)
        return 0

    def fence() -> None:
        """Do nothing: the interpreter orders its own stores."""
