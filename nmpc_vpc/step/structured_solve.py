"""The QP solve of the compiled structured step, a C callback (docs/formulation.md §12.5).

:func:`solve_entry`, the C callback of :func:`solve_qp`, solves the OcpQP the step kernel
(:func:`nmpc_vpc.step.structured_kernel.structured_step`) filled, with the ``"riccati"``
kernels or the stage-structured ``"vpcdnn"`` network of the QP's sizes, and writes what
they return into the step's exchange vector (``IO_*`` of :mod:`.structured_kernel`).
The step calls it through its address, as the condensed step calls its QP solver
(:mod:`nmpc_vpc.step.stages`): the step kernel is then one for every size and solver,
compiled once per machine, and its compilation shares nothing with the solver's, so the
two can run in two processes at a controller's first use (§12.6).

This file is a template: the import marked ``@riccati`` names, in each copy, the solver
of the QP's sizes (:func:`nmpc_vpc.step.structured_compiled.solver_entry`), whose
``qp_solve`` both solvers have. Everything it reads is found through the step's context
``ctx`` and the exchange vector, both given by address.
"""

from __future__ import annotations

from nmpc_vpc._native import f64_array, i64_array
from nmpc_vpc.jit import cached_cfunc
from nmpc_vpc.solvers.riccati_kernels import (  # @riccati
    TAKES_NETWORK,
    qp_solve,
)
from nmpc_vpc.step.structured_kernel import (
    A_NPAR,
    CTX_LEN,
    IO_ALM_CODE,
    IO_ALM_STEPS,
    IO_IPM,
    IO_LEN,
    IO_MAX_ITER,
    IO_MU,
    IO_NEWTON,
    IO_RET,
    IO_RHO,
    IO_RHO_OUT,
    IO_SHIFT,
    IO_TOL,
    IO_WARM,
    layout_of,
    network_workspace_of,
    qp_of,
    solution_of,
    vector_of,
    workspace_of,
)

#: The callback's C signature: the context's address, the exchange vector's.
SIGNATURE = "void(int64, int64)"


def solve_qp(ctx_address, io_address):  # pragma: no cover - compiled
    """Solve the step's QP (the arrays of ``ctx``) with the settings in the exchange
    vector; write the solver's six return values after them."""
    ctx = i64_array(ctx_address, CTX_LEN)
    io = f64_array(io_address, IO_LEN)
    xi, ui, sli, sui = layout_of(ctx)
    v, y, z, zb, kkt = solution_of(ctx)
    # (the riccati kernels take no network: a constant False prunes the branch, so its
    # workspace is neither typed nor compiled into their callback)
    nw = network_workspace_of(ctx) if TAKES_NETWORK else None
    ret, alm_code, newton, ipm, rho, mu = qp_solve(
        qp_of(ctx), workspace_of(ctx), nw, vector_of(ctx, A_NPAR), io[IO_TOL],
        int(io[IO_MAX_ITER]), int(io[IO_ALM_STEPS]), io[IO_RHO], io[IO_SHIFT] != 0.0,
        io[IO_WARM] != 0.0, xi, ui, sli, sui, v, y, z, zb, kkt)
    io[IO_RET], io[IO_ALM_CODE], io[IO_NEWTON], io[IO_IPM] = ret, alm_code, newton, ipm
    io[IO_RHO_OUT], io[IO_MU] = rho, mu


#: The callback, compiled as it is defined: in each copy only (the template names no
#: solver of any size, and importing it compiles nothing).
solve_entry = (None if __name__ == "nmpc_vpc.step.structured_solve" else
               cached_cfunc(SIGNATURE, [__file__], __name__.rpartition(".")[2])(solve_qp))
