"""Calling C from compiled kernels: function pointers and raw memory.

The compiled control step (:mod:`nmpc_vpc.step.compiled`) calls C without going back
to Python: the CasADi-generated build function, the solver stages (numba C callbacks,
:mod:`nmpc_vpc.step.stage`), DAQP, and the C library's clock. Each is reached through
a function pointer held as an integer in the step's context, so one cached kernel
serves every problem (a pointer baked into the code at compile time would change with
every process and every build function).

With numba, every call here is a single LLVM ``inttoptr`` plus a call or a load: no
checks; the callers own the invariants (pointer validity, buffer sizes), established
once in Python. Without numba, the functions that code shared with the Python path
uses (:func:`call_int_ptr_ptr`, :func:`call_void_ptr_ptr`, :func:`load_int32`) are
ctypes calls with the same meaning.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import time

from .jit import HAVE_NUMBA, guard_caches

if HAVE_NUMBA:
    from llvmlite import ir
    from numba import carray, njit, types
    from numba.extending import intrinsic

    _I8P = ir.IntType(8).as_pointer()
    _I32 = ir.IntType(32)
    _I64 = ir.IntType(64)

    def _call(builder, address, restype, argtypes, args):
        fnty = ir.FunctionType(restype, argtypes)
        return builder.call(builder.inttoptr(address, fnty.as_pointer()), args)

    @intrinsic
    def call_casadi(typingctx, fn, arg, res, iw, w):  # pragma: no cover - compiled
        """``int fn(const double** arg, double** res, casadi_int* iw, double* w, int mem)``
        with ``mem = 0``: a CasADi-generated function (its C API)."""
        sig = types.int32(types.intp, types.intp, types.intp, types.intp, types.intp)

        def codegen(context, builder, signature, args):
            ptrs = [builder.inttoptr(a, _I8P) for a in args[1:]]
            return _call(builder, args[0], _I32, [_I8P] * 4 + [_I32],
                         [*ptrs, ir.Constant(_I32, 0)])

        return sig, codegen

    @intrinsic
    def call_int_ptr_ptr(typingctx, fn, flag, a, b):  # pragma: no cover - compiled
        """``int fn(int flag, void* a, void* b)`` (``daqp_update_ldp``)."""
        sig = types.int32(types.intp, types.int32, types.intp, types.intp)

        def codegen(context, builder, signature, args):
            return _call(builder, args[0], _I32, [_I32, _I8P, _I8P],
                         [args[1], builder.inttoptr(args[2], _I8P),
                          builder.inttoptr(args[3], _I8P)])

        return sig, codegen

    @intrinsic
    def call_void_ptr_ptr(typingctx, fn, a, b):  # pragma: no cover - compiled
        """``void fn(void* a, void* b)`` (``daqp_solve``)."""
        sig = types.void(types.intp, types.intp, types.intp)

        def codegen(context, builder, signature, args):
            _call(builder, args[0], ir.VoidType(), [_I8P, _I8P],
                  [builder.inttoptr(args[1], _I8P), builder.inttoptr(args[2], _I8P)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def call_int_int_ptr(typingctx, fn, flag, a):  # pragma: no cover - compiled
        """``int fn(int flag, void* a)`` (``clock_gettime``)."""
        sig = types.int32(types.intp, types.int32, types.intp)

        def codegen(context, builder, signature, args):
            return _call(builder, args[0], _I32, [_I32, _I8P],
                         [args[1], builder.inttoptr(args[2], _I8P)])

        return sig, codegen

    @intrinsic
    def call_i64_ptr_ptr(typingctx, fn, a, b):  # pragma: no cover - compiled
        """``int64 fn(void* a, void* b)`` (a stage's update)."""
        sig = types.int64(types.intp, types.intp, types.intp)

        def codegen(context, builder, signature, args):
            return _call(builder, args[0], _I64, [_I8P, _I8P],
                         [builder.inttoptr(a, _I8P) for a in args[1:]])

        return sig, codegen

    @intrinsic
    def call_i64_ptr_ptr_i64_ptr_ptr(typingctx, fn, a, b, c, d, e):
        # pragma: no cover - compiled
        """``int64 fn(void* a, void* b, int64 c, void* d, void* e)`` (a stage's solve)."""
        sig = types.int64(types.intp, types.intp, types.intp, types.int64, types.intp,
                          types.intp)

        def codegen(context, builder, signature, args):
            a, b, c, d, e = args[1:]
            return _call(builder, args[0], _I64, [_I8P, _I8P, _I64, _I8P, _I8P],
                         [builder.inttoptr(a, _I8P), builder.inttoptr(b, _I8P), c,
                          builder.inttoptr(d, _I8P), builder.inttoptr(e, _I8P)])

        return sig, codegen

    def _pointer_intrinsic(dtype, llvm_type):
        @intrinsic
        def cast(typingctx, address):  # pragma: no cover - compiled
            sig = types.CPointer(dtype)(types.intp)

            def codegen(context, builder, signature, args):
                return builder.inttoptr(args[0], llvm_type.as_pointer())

            return sig, codegen

        return cast

    _f64_pointer = _pointer_intrinsic(types.float64, ir.DoubleType())
    _i64_pointer = _pointer_intrinsic(types.int64, ir.IntType(64))
    _b1_pointer = _pointer_intrinsic(types.boolean, ir.IntType(8))  # numpy's bool: 1 byte

    @njit(cache=True, nogil=True)
    def f64_array(address, n):  # pragma: no cover - compiled
        """The ``n`` doubles at ``address``, as an array (no copy)."""
        return carray(_f64_pointer(address), (n,))

    @njit(cache=True, nogil=True)
    def i64_array(address, n):  # pragma: no cover - compiled
        """The ``n`` int64 at ``address``, as an array (no copy)."""
        return carray(_i64_pointer(address), (n,))

    @njit(cache=True, nogil=True)
    def b1_array(address, n):  # pragma: no cover - compiled
        """The ``n`` booleans (numpy's one-byte bool) at ``address``, as an array."""
        return carray(_b1_pointer(address), (n,))

    # Arrays of more dimensions made at once: ``f64_array(...).reshape(...)`` costs about
    # 20 ns more per array (a runtime reshape), which a kernel that finds a hundred arrays
    # this way pays at every call.
    @njit(cache=True, nogil=True)
    def f64_array2(address, n0, n1):  # pragma: no cover - compiled
        """The ``(n0, n1)`` C-ordered doubles at ``address`` (no copy)."""
        return carray(_f64_pointer(address), (n0, n1))

    @njit(cache=True, nogil=True)
    def f64_array3(address, n0, n1, n2):  # pragma: no cover - compiled
        """The ``(n0, n1, n2)`` C-ordered doubles at ``address`` (no copy)."""
        return carray(_f64_pointer(address), (n0, n1, n2))

    @njit(cache=True, nogil=True)
    def b1_array2(address, n0, n1):  # pragma: no cover - compiled
        """The ``(n0, n1)`` C-ordered booleans at ``address`` (no copy)."""
        return carray(_b1_pointer(address), (n0, n1))

    @njit(cache=True, nogil=True)
    def i64_array2(address, n0, n1):  # pragma: no cover - compiled
        """The ``(n0, n1)`` C-ordered int64 at ``address`` (no copy)."""
        return carray(_i64_pointer(address), (n0, n1))

    @njit(cache=True, nogil=True)
    def monotonic_ns(clock_gettime, timespec):  # pragma: no cover - compiled
        """Nanoseconds of the monotonic clock (``time.perf_counter``'s), read through
        the address of ``clock_gettime`` into the two int64 at ``timespec``."""
        call_int_int_ptr(clock_gettime, CLOCK_MONOTONIC, timespec)
        ts = i64_array(timespec, 2)
        return ts[0] * 1_000_000_000 + ts[1]

    guard_caches(globals())

    @intrinsic
    def prefetch(typingctx, address):  # pragma: no cover - compiled
        """Ask the CPU to bring the cache line at ``address`` in (LLVM's ``prefetch``: a
        hint for reading, kept in every cache level; it never faults)."""
        sig = types.void(types.intp)

        def codegen(context, builder, signature, args):
            # Named by llvmlite for the pointer type, as numba names its own memset: the
            # LLVM of each llvmlite reads that name (typed and opaque pointers alike).
            fnty = ir.FunctionType(ir.VoidType(), [_I8P, _I32, _I32, _I32])
            fn = builder.module.declare_intrinsic("llvm.prefetch", [_I8P], fnty)
            builder.call(fn, [builder.inttoptr(args[0], _I8P), ir.Constant(_I32, 0),
                              ir.Constant(_I32, 3), ir.Constant(_I32, 1)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def load_int32(typingctx, address):  # pragma: no cover - compiled
        """The ``int`` at ``address``."""
        sig = types.int32(types.intp)

        def codegen(context, builder, signature, args):
            return builder.load(builder.inttoptr(args[0], _I32.as_pointer()))

        return sig, codegen

else:  # pragma: no cover - exercised with NMPC_VPC_NO_JIT=1
    _VOIDP, _INT = ctypes.c_void_p, ctypes.c_int

    @functools.cache
    def _c_function(address: int, restype: object, *argtypes: object) -> object:
        return ctypes.CFUNCTYPE(restype, *argtypes)(address)

    def call_int_ptr_ptr(fn: int, flag: int, a: int, b: int) -> int:
        """``int fn(int flag, void* a, void* b)`` (``daqp_update_ldp``)."""
        return _c_function(int(fn), _INT, _INT, _VOIDP, _VOIDP)(int(flag), int(a), int(b))

    def call_void_ptr_ptr(fn: int, a: int, b: int) -> None:
        """``void fn(void* a, void* b)`` (``daqp_solve``)."""
        _c_function(int(fn), None, _VOIDP, _VOIDP)(int(a), int(b))

    def load_int32(address: int) -> int:
        """The ``int`` at ``address``."""
        return ctypes.c_int.from_address(int(address)).value

    def _kernel_only(*args: object) -> None:
        """An intrinsic of the compiled steps' kernels, which never run without numba
        (:func:`kernels_unavailable` says so): defined so that their modules import."""
        raise RuntimeError("a compiled kernel's intrinsic called without numba: "
                           f"{kernels_unavailable()}")

    f64_array = i64_array = b1_array = f64_array2 = f64_array3 = b1_array2 = i64_array2 = \
        monotonic_ns = call_casadi = _kernel_only


def address(fn: ctypes._CFuncPtr) -> int:
    """The address of a ctypes function, as an integer for a kernel's context."""
    return ctypes.cast(fn, ctypes.c_void_p).value or 0


#: The clock behind ``time.perf_counter`` on Linux (0: the platform has no such id).
CLOCK_MONOTONIC = getattr(time, "CLOCK_MONOTONIC", 0)


@functools.cache
def clock_gettime_address() -> int:
    """Address of the C library's ``clock_gettime`` (0 if there is none).

    Kernels time their phases with it (about 20 ns per reading through the vDSO), in
    the same clock as ``time.perf_counter``.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        return address(libc.clock_gettime)
    except (OSError, AttributeError):  # pragma: no cover - not a POSIX C library
        return 0


def kernels_unavailable() -> str | None:
    """Why the compiled steps' kernels, which call C by address and time themselves with
    the monotonic clock, cannot run here (None: they can)."""
    if not HAVE_NUMBA:
        return "numba is unavailable (not installed, or NMPC_VPC_NO_JIT is set)"
    if CLOCK_MONOTONIC == 0 or not clock_gettime_address():
        return "this platform has no clock_gettime(CLOCK_MONOTONIC)"
    return None
