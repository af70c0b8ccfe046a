"""The corrected VPCDNN in the compiled step: the back-end's packed problem, refilled
by the same :func:`~nmpc_vpc.solvers._neural_kernels.core.refill` and run by the
:func:`~nmpc_vpc.solvers._neural_kernels.vpcdnn.vpcdnn_run` that
:class:`~nmpc_vpc.solvers.vpcdnn.VPCDNNBackend` calls (see :mod:`nmpc_vpc.step.stage`),
compiled for the controller's QP sizes: the solve callback is a copy of
:mod:`.vpcdnn_solve` on the kernel of those sizes (:func:`solve_callback_for`, §7.9)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numba import carray

from ... import _native
from ..._native import f64_array, f64_array2, i64_array
from ...jit import cached_cfunc
from ...qp import QP
from ...sized import fill_template, load_copy
from ...solvers import SolverOptions, Status, WarmStart
from ...solvers._neural_kernels import core as kernel_core
from ...solvers.vpcdnn import VPCDNNBackend
from ...solvers.vpcdnn_codegen import kernel_for
from .. import layout, stage
from ..stage import (
    STAGE_RESTRUCTURED,
    STAGE_UPDATED,
    UPDATE_SIGNATURE,
    SetupFailed,
    Stage,
    address,
)
from .vpcdnn_solve import (
    NS_DATA,
    NS_DATA_LEN,
    NS_G,
    NS_H,
    NS_INTS,
    NS_INTS_LEN,
    NS_LB,
    NS_LEN,
    NS_M,
    NS_N,
    NS_P,
    NS_Q,
    NS_UB,
)

#: The solve callback's template, and its import of the kernel, which each copy points at
#: the kernel of its sizes.
SOLVE_TEMPLATE = Path(__file__).with_name("vpcdnn_solve.py")
KERNEL_IMPORT = "from nmpc_vpc.solvers._neural_kernels.vpcdnn import vpcdnn_run  # @kernel"
# The files the update callback compiles in: refill (core), the context's layout (the
# template), the return codes (stage).
_SOURCES = [__file__, str(SOLVE_TEMPLATE), stage.__file__, kernel_core.__file__,
            _native.__file__]

_solve_callbacks: dict[tuple[int, ...], Any] = {}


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


def solve_callback_for(sizes: Sequence[int]) -> Any:
    """The stage's solve callback (a numba ``CFunc``) for packed problems of these sizes
    ``(n, m, pe, mg, nu, nl)``: a copy of :mod:`.vpcdnn_solve` on
    :func:`~nmpc_vpc.solvers.vpcdnn_codegen.kernel_for`'s kernel, compiled as it is
    first imported on a machine (15-25 s, announced on the ``"nmpc_vpc"`` logger; in the
    controller's first step, which sets the stage up on its QP), then loaded from
    numba's cache."""
    key = tuple(int(v) for v in sizes)
    entry = _solve_callbacks.get(key)
    if entry is None:
        kernel = kernel_for(key)
        text = fill_template(SOLVE_TEMPLATE, {
            KERNEL_IMPORT: f"from {kernel.__name__} import vpcdnn_run  # generated"})
        copy = load_copy(text, "vpcdnn", "solve_" + "_".join(map(str, key)),
                         [_native, layout, stage],
                         lambda copy: None)  # (a C callback compiles as it is defined)
        entry = _solve_callbacks[key] = copy.solve_entry
    return entry


class VPCDNNStage(Stage):
    """The corrected VPCDNN's stage."""

    solver: ClassVar[str] = "vpcdnn"
    uses_warm_start: ClassVar[bool] = True
    update_callback = vpcdnn_update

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
        backend.pack(qp)  # (its kernel is not the one the stage runs: not compiled)
        pk = backend.packed
        if not pk.all_rows or pk.pe or not pk.has_bounds:
            raise SetupFailed("vpcdnn's compiled step needs every row bound finite")
        self.backend = backend  # owns the packed problem
        self.solve_callback = solve_callback_for(pk.ints[:6])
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
