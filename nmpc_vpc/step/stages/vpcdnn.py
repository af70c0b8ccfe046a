"""The corrected VPCDNN in the compiled step: the back-end's packed problem, refilled
by the same :func:`~nmpc_vpc.solvers._neural_kernels.core.refill` and run by the same
:func:`~nmpc_vpc.solvers._neural_kernels.vpcdnn.vpcdnn_run` that
:class:`~nmpc_vpc.solvers.vpcdnn.VPCDNNBackend` calls (see :mod:`nmpc_vpc.step.stage`)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numba import carray

from ... import _native, kkt
from ..._native import f64_array, f64_array2, i64_array
from ...jit import cached_cfunc
from ...qp import QP
from ...solvers import SolverOptions, Status, WarmStart
from ...solvers._neural_kernels import core as kernel_core
from ...solvers._neural_kernels import vpcdnn as vpcdnn_kernel
from ...solvers.vpcdnn import VPCDNNBackend
from ..layout import RS_FOUND, RS_QP_ITER, RS_RAW, RS_WARM, STAGE_REPORT_LEN
from ..stage import (
    SOLVE_SIGNATURE,
    STAGE_RESTRUCTURED,
    STAGE_UPDATED,
    UPDATE_SIGNATURE,
    SetupFailed,
    Stage,
    address,
)

# The stage's context: the packed problem, its index array, the network's buffer (state
# and scratch; lengths after each), the kernel's ``ctl`` (one run of at most max_iter
# steps); where the built QP is; its sizes. Nothing is allocated per solve.
(NS_DATA, NS_DATA_LEN, NS_INTS, NS_INTS_LEN, NS_BUF, NS_BUF_LEN, NS_CTL, NS_P, NS_Q,
 NS_G, NS_H, NS_LB, NS_UB, NS_N, NS_M) = range(15)
NS_LEN = 15

# The files the callbacks compile in: refill (core), vpcdnn_run (its module, core, kkt).
_SOURCES = [__file__, kernel_core.__file__, vpcdnn_kernel.__file__, kkt.__file__,
            _native.__file__]


@cached_cfunc(UPDATE_SIGNATURE, _SOURCES, "stage_vpcdnn_update", error_model="numpy")
def vpcdnn_update(context, report):  # pragma: no cover - compiled
    """Refill the packed problem from the built QP; RESTRUCTURED when a row bound is no
    longer finite (the network's rows would change)."""
    c = carray(context, (NS_LEN,))
    n, m = c[NS_N], c[NS_M]
    data = f64_array(c[NS_DATA], c[NS_DATA_LEN])
    ints = i64_array(c[NS_INTS], c[NS_INTS_LEN])
    q = f64_array(c[NS_Q], n)
    G = f64_array2(c[NS_G], m, n)  # (views from addresses: no runtime reshape per step)
    ok = kernel_core.refill(data, ints, f64_array2(c[NS_P], n, n), q, G,
                            f64_array(c[NS_H], m), G[:0], q[:0],  # no equality rows
                            f64_array(c[NS_LB], n), f64_array(c[NS_UB], n))
    return STAGE_UPDATED if ok else STAGE_RESTRUCTURED


@cached_cfunc(SOLVE_SIGNATURE, _SOURCES, "stage_vpcdnn_solve", error_model="numpy")
def vpcdnn_solve(context, warm, warm_given, out, report):  # pragma: no cover - compiled
    """Run the network (from ``warm`` if given, which has the network's warm-start
    layout ``x | z | z_box`` here: the built QP has no equality rows)."""
    c = carray(context, (NS_LEN,))
    rep = carray(report, (STAGE_REPORT_LEN,))
    n, m = c[NS_N], c[NS_M]
    buf = f64_array(c[NS_BUF], c[NS_BUF_LEN])
    start = carray(warm, (2 * n + m,)) if warm_given else buf[:0]
    steps, code = vpcdnn_kernel.vpcdnn_run(f64_array(c[NS_DATA], c[NS_DATA_LEN]),
                                           i64_array(c[NS_INTS], c[NS_INTS_LEN]), buf, start,
                                           f64_array2(c[NS_BUF], 0, 1),  # no trace
                                           i64_array(c[NS_CTL], 3))
    carray(out, (2 * n + m,))[:] = buf[:2 * n + m]  # buf = [x | z | z_box | state]
    rep[RS_RAW], rep[RS_QP_ITER], rep[RS_FOUND], rep[RS_WARM] = code, steps, 1, warm_given
    return 0


class VPCDNNStage(Stage):
    """The corrected VPCDNN's stage."""

    solver: ClassVar[str] = "vpcdnn"
    uses_warm_start: ClassVar[bool] = True
    update_callback = vpcdnn_update
    solve_callback = vpcdnn_solve

    @classmethod
    def unsupported_reason(cls, options: SolverOptions) -> str | None:
        native = options.native
        if native.get("record") or native.get("jit") is False or options.time_limit is not None:
            return "vpcdnn with record=True, jit=False or a time_limit runs in Python chunks"
        if options.verbose:
            return "verbose=True prints from Python"
        return None

    def __init__(self, options: SolverOptions, qp: QP, warm: WarmStart | None) -> None:
        backend = VPCDNNBackend(options)
        backend.setup(qp)
        pk = backend.packed
        if not pk.all_rows or pk.pe or not pk.has_bounds:
            raise SetupFailed("vpcdnn's compiled step needs every row bound finite")
        self.backend = backend  # owns the packed problem
        self._buf = np.empty(backend.buf_size)
        self._ctl = np.array([0, backend.max_iter, 1], dtype=np.int64)
        n, m = qp.n, qp.m_ineq
        empty = self._empty = np.zeros(1)  # a valid address for absent rows
        self.context = np.array([
            address(backend.data), backend.data.size, address(pk.ints), pk.ints.size,
            address(self._buf), self._buf.size, address(self._ctl), address(qp.P),
            address(qp.q), address(qp.G if m else empty), address(qp.h if m else empty),
            address(qp.lb), address(qp.ub), n, m], dtype=np.int64)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (self.context, self.backend.data, self.backend.packed.ints, self._buf,
                self._ctl)

    def claim(self, raw: int, iterations: int, update_failed: bool) -> tuple[Status, str]:
        return self.backend.claim(raw, iterations, False)


STAGE = VPCDNNStage
