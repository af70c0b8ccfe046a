"""DAQP in the compiled step: the back-end's own workspace, updated and solved by the
same :func:`~nmpc_vpc.solvers.daqp_capi.update` and :func:`~nmpc_vpc.solvers.daqp_capi.solve`
that :class:`~nmpc_vpc.solvers.daqp_backend.DAQPBackend` calls (see
:mod:`nmpc_vpc.step.stage` for the interface)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numba import carray

from ... import _native
from ..._native import f64_array, i64_array
from ...jit import cached_cfunc
from ...qp import QP
from ...solvers import SolverOptions, Status, WarmStart, daqp_capi
from ...solvers.daqp_backend import DAQPBackend, exitflag_claim
from ...solvers.daqp_capi import DAQP_HANDLE_LEN, DAQP_LAM, DAQP_X, stack_bounds
from ..layout import RS_FOUND, RS_QP_ITER, RS_RAW, RS_UPDATE_FAILED, RS_WARM, STAGE_REPORT_LEN
from ..stage import (
    SOLVE_SIGNATURE,
    STAGE_FAILED,
    STAGE_UPDATED,
    UPDATE_SIGNATURE,
    SetupFailed,
    Stage,
    address,
)

# The stage's context: DAQP's handle, the stacked bounds it reads, where the built QP's
# bounds and row bounds are, and the sizes.
(DS_HANDLE, DS_BUPPER, DS_BLOWER, DS_LB, DS_UB, DS_H, DS_N, DS_M, DS_MS) = range(9)
DS_LEN = 9

_SOURCES = [__file__, daqp_capi.__file__, _native.__file__]


@cached_cfunc(UPDATE_SIGNATURE, _SOURCES, "stage_daqp_update")
def daqp_update(context, report):  # pragma: no cover - compiled
    """Stack the built QP's bounds as DAQP reads them and refactor (``update``)."""
    c = carray(context, (DS_LEN,))
    rep = carray(report, (STAGE_REPORT_LEN,))
    m, ms = c[DS_M], c[DS_MS]
    bu, bl = f64_array(c[DS_BUPPER], ms + m), f64_array(c[DS_BLOWER], ms + m)
    stack_bounds(bu, bl, f64_array(c[DS_LB], ms), f64_array(c[DS_UB], ms),
                 f64_array(c[DS_H], m), bu[:0])
    flag = daqp_capi.update(i64_array(c[DS_HANDLE], DAQP_HANDLE_LEN))
    if flag < 0:
        rep[RS_RAW], rep[RS_QP_ITER], rep[RS_FOUND], rep[RS_UPDATE_FAILED] = flag, -1, 0, 1
        return STAGE_FAILED
    return STAGE_UPDATED


@cached_cfunc(SOLVE_SIGNATURE, _SOURCES, "stage_daqp_solve")
def daqp_solve(context, warm, warm_given, out, report):  # pragma: no cover - compiled
    """Solve; the answer into ``out``. DAQP keeps its active set from solve to solve
    (its warm start), so ``warm`` is not read."""
    c = carray(context, (DS_LEN,))
    rep = carray(report, (STAGE_REPORT_LEN,))
    n, m, ms = c[DS_N], c[DS_M], c[DS_MS]
    handle = i64_array(c[DS_HANDLE], DAQP_HANDLE_LEN)
    o = carray(out, (2 * n + m,))
    flag, iterations, warm_started = daqp_capi.solve(
        handle, f64_array(handle[DAQP_X], n), f64_array(handle[DAQP_LAM], ms + m),
        o[:n], o[:0], o[n:n + m], o[n + m:n + m + ms])
    rep[RS_RAW], rep[RS_QP_ITER], rep[RS_FOUND] = flag, iterations, flag > 0
    rep[RS_WARM] = warm_started
    return 0


class DAQPStage(Stage):
    """DAQP's stage: its workspace reads the built QP's matrices where they are."""

    solver: ClassVar[str] = "daqp"
    uses_warm_start: ClassVar[bool] = False
    update_callback = daqp_update
    solve_callback = daqp_solve

    @classmethod
    def unsupported_reason(cls, options: SolverOptions) -> str | None:
        try:
            daqp_capi.check_version()
        except daqp_capi.LayoutError as exc:
            return str(exc)
        return None

    def __init__(self, options: SolverOptions, qp: QP, warm: WarmStart | None) -> None:
        backend = DAQPBackend(options)
        backend.setup(qp)
        if not backend.reads_in_place(qp):  # pragma: no cover - the built QP is dense
            raise SetupFailed("DAQP would read copies of the built QP")
        flag = backend.start(warm)
        if flag < 0:
            raise SetupFailed(f"DAQP setup failed on the first QP (exit flag {flag})")
        self.backend = backend  # owns the workspace and the stacked bounds
        ws = backend.workspace
        n, m = qp.n, qp.m_ineq
        self._empty = np.zeros(1)  # a valid address for absent rows
        h = qp.h if m else self._empty
        self.context = np.array([
            address(ws.handle), address(backend.bupper), address(backend.blower),
            address(qp.lb), address(qp.ub), address(h), n, m, ws.ms], dtype=np.int64)
        if ws.ms != n:  # pragma: no cover - the built QP always has bounds
            raise SetupFailed("DAQP's compiled stage needs the decision's bounds")

    def arrays(self) -> tuple[np.ndarray, ...]:
        # DAQP's own workspace is C memory of its allocation: not listed.
        ws = self.backend.workspace
        return (self.context, ws.handle, ws.x, ws.lam, self.backend.bupper,
                self.backend.blower)

    def claim(self, raw: int, iterations: int, update_failed: bool) -> tuple[Status, str]:
        claim, text = exitflag_claim(raw)
        return claim, f"update {text}" if update_failed else text


STAGE = DAQPStage
