"""The compiled structured step: its set-up and its records (docs/formulation.md §12.5).

:class:`CompiledStructuredStep` runs a structured controller's step with the
``"riccati"`` solver, or with ``"vpcdnn"`` on the stages (§12.7), as one call of
:func:`.structured_kernel.structured_step` (:func:`step_kernel`: one for every size and
solver), which solves the QP through a C callback compiled for its sizes and solver
(:func:`solver_entry`), and wraps what it wrote in a
:class:`~.info.RecordStepInfo`, as :class:`~.compiled.CompiledStep` does for the
condensed QP. It computes what :class:`~.structured.StructuredStep` computes from Python
(tested equal), without the Python between the pieces: 2-3x faster on the figure 8
from N = 20 to 200 (``benchmarks/README.md``, "Long horizons").

It needs (:func:`unsupported_reason` says which is missing): numba and the monotonic
clock; the horizon function compiled to C (``codegen="auto"`` with a C compiler, or
``"jit"``); the ``"riccati"`` or ``"vpcdnn"`` solver without a ``time_limit`` (which the
Python step checks after the fact), vpcdnn with the options its stage-structured form
has (:func:`nmpc_vpc.solvers.vpcdnn_structured.unsupported`).
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from time import perf_counter
from types import ModuleType

import casadi as ca
import numpy as np

from .. import _native, kkt, ocp_build, ocp_kkt
from ..codegen import CFunction, load_function
from ..errors import ModelError
from ..ocp_build import OcpBuild
from ..ocp_qp import SHAPES, OcpQP
from ..qp import Residuals
from ..sized import (
    compile_aside,
    compiled_copy,
    fill_template,
    join_aside,
    load_copy,
    written_copy,
)
from ..solvers import QPResult, Solver, riccati_kernels, riccati_workspace
from ..solvers.result import assemble_result, infeasible_result
from ..solvers.riccati import RiccatiBackend, RiccatiSettings, raw_solution
from ..solvers.riccati_codegen import kernels_for, network_for
from ..solvers.riccati_workspace import NetworkWorkspace, Workspace, network_workspace
from ..solvers.vpcdnn import VPCDNNBackend
from ..solvers.vpcdnn_structured import network_raw_solution, unsupported
from . import core, layout, structured_kernel
from .info import RecordStepInfo, StepInfo
from .layout import (
    RECORD_SCALARS,
    RS_DUAL,
    RS_FOUND,
    RS_GAP,
    RS_OBJECTIVE,
    RS_PRIMAL,
    RS_RAW,
    RS_S_DUAL,
    RS_S_GAP,
    RS_S_PRIMAL,
    RS_S_SIGN,
    RS_SIGN,
    RS_T_QP,
    RS_WARM,
    Layout,
)
from .memory import StepMemory
from .parameters import StageParameters
from .policy import FallbackPolicy
from .structured_kernel import (
    A_CONST,
    A_IN,
    A_IO,
    A_LAYOUT,
    A_NET,
    A_NPAR,
    A_OUT,
    A_QP,
    A_REP,
    A_ROWS,
    A_SOL,
    A_WS,
    ARRAY_KINDS,
    C_ARRAYS,
    C_CLOCK,
    C_HORIZON,
    C_MEM,
    C_MEM_BOUNDS,
    C_N,
    C_REC_BOUNDS,
    C_REPORT,
    C_SELF,
    C_SOLVER,
    C_SQP,
    CTX_LEN,
    IO_LEN,
    P_DT,
    P_RHO,
    P_SOLVED,
    P_TOL,
    RECORD_BLOCKS,
    SCALARS,
    STEP_BAD_STATE,
    STEP_IMPOSSIBLE,
    STEP_RESTRUCTURED,
    STEP_SOLVED,
)

#: The step kernel's helper process yields to the solver's compilation (here and in its
#: own helper), which the step waits for first, and takes the core the solver's helper
#: frees (§12.6); not at the lowest priority, so that other work at the default
#: priority cannot starve it while this process waits for it.
NICENESS = 10
#: The solver callback's template (:mod:`.structured_solve`: read, never imported here,
#: as it names no solver of any size).
ENTRY_TEMPLATE = Path(structured_kernel.__file__).with_name("structured_solve.py")
#: The entry template's import of the solver, which each copy points at its sizes' solver.
RICCATI_IMPORT = "from nmpc_vpc.solvers.riccati_kernels import (  # @riccati"

#: The OcpQP's arrays in the kernel's order (structured_kernel.ARRAY_KINDS).
QP_FIELDS = ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C", "D",
             "lg", "ug", "soft", "Zs", "zs")
assert set(QP_FIELDS) == set(SHAPES)

#: The solvers with a compiled structured step, and the sized module of each that holds
#: its ``qp_solve``.
SOLVERS = {"riccati": kernels_for, "vpcdnn": network_for}

_entries: dict[tuple[str, int, int, int], ModuleType] = {}
#: The step kernel's template line that says which module is the copy.
COPY_LINE = "COPY = False  # @copy"
#: The modules whose compiled functions the step kernel compiles into its own.
STEP_DEPENDENCIES = (ocp_build, ocp_kkt, kkt, core, layout, _native, riccati_workspace,
                     riccati_kernels)
_step: list[ModuleType] = []  # the step kernel's copy (step_kernel_copy)
_DTYPES = {"f": np.float64, "b": np.bool_, "i": np.int64}


def entry_source(solver: ModuleType) -> str:
    """The entry template's text (:mod:`.structured_solve`) calling the QP solver
    ``solver`` (a sized copy of the riccati kernels or of the network on them)."""
    return fill_template(ENTRY_TEMPLATE,
                         {RICCATI_IMPORT: f"from {solver.__name__} import (  # generated"})


def solver_entry(nx: int, nu: int, ng: int, solver: str = "riccati"):
    """The step's QP solver callback (:func:`.structured_solve.solve_entry`) for QPs of
    ``nx`` states, ``nu`` inputs, ``ng`` rows per stage with ``solver`` (a key of
    :data:`SOLVERS`), compiled with the solver (once per machine) or loaded from
    numba's cache."""
    key = (solver, int(nx), int(nu), int(ng))
    module = _entries.get(key)
    if module is None:
        text = entry_source(SOLVERS[solver](*key[1:]))
        deps = [structured_kernel, ocp_build, ocp_kkt, kkt, core, layout, _native]
        module = _entries[key] = load_copy(
            text, "structured_solve", f"{solver}_entry_{key[1]}_{key[2]}_{key[3]}", deps,
            lambda copy: None)  # (a C callback compiles as it is defined: on import)
    return module.solve_entry


def step_kernel_copy() -> ModuleType:
    """The copy of :mod:`.structured_kernel` the step runs, written and imported once
    per process (:func:`nmpc_vpc.sized.written_copy`), compiled or not yet."""
    if not _step:
        text = fill_template(structured_kernel.__file__, {COPY_LINE: "COPY = True  # generated"})
        _step.append(written_copy(text, "structured_step", "step", STEP_DEPENDENCIES))
    return _step[0]


def step_kernel():
    """The compiled structured step kernel (of :func:`step_kernel_copy`), compiled once
    per machine (or loaded from numba's cache)."""
    kernel = step_kernel_copy().structured_step
    if not kernel.signatures:
        _step[0] = compiled_copy(_step[0], _compile_kernel)
        kernel = _step[0].structured_step
    return kernel


def _compile_kernel(copy: ModuleType) -> None:
    copy.compile_kernel()
    copy.structured_step.disable_compile()  # (a call of other types is an error, not 18 s)


def compile_step_aside() -> subprocess.Popen | None:
    """Start compiling the step kernel in a helper process (:func:`.sized.compile_aside`)
    if it was never compiled on this machine for these sources (its copy's stamp), so
    that it compiles while this process compiles a solver (§12.6); None if not needed
    or not possible."""
    copy = step_kernel_copy()
    if copy.structured_step.signatures:
        return None
    # (at a low priority: the solver's compilation, here and in its own helper, is
    # what the step waits for first; this one takes the core the solver's helper frees)
    return compile_aside([copy], "compile_kernel", (), niceness=NICENESS)


def unsupported_reason(build: OcpBuild, solver: Solver) -> str | None:
    """Why a structured controller with this build and solver cannot run the compiled
    step (None: it can)."""
    reason = _native.kernels_unavailable()
    if reason is not None:
        return reason
    if build.library is None:
        return (f"the horizon function is not compiled to C (codegen={build.codegen!r}; "
                "'auto' compiles it when a C compiler exists)")
    if solver.name not in SOLVERS:
        return (f"solver {solver.name!r} has no compiled structured step (those with one: "
                f"{', '.join(map(repr, SOLVERS))})")
    if solver.options.time_limit is not None:
        return "a time_limit is checked by the Python step"
    if solver.name == "vpcdnn":
        backend = solver.new_backend()
        assert isinstance(backend, VPCDNNBackend)
        reason = unsupported(backend.settings)
        if reason is not None:
            return (f"vpcdnn with {reason}: the QP is solved assembled, by the dense network, "
                    "in the Python step")
    return None


class CompiledStructuredStep:
    """The compiled step of one structured controller (see the module docstring).

    Parameters
    ----------
    build : OcpBuild
        Its horizon function (compiled to C) and buffers, bound to its plan and given
        stage parameters.
    report : casadi.Function
        ``(x, u_prev, t, given stage-0 parameters) -> report`` (:attr:`StepInfo.error`).
    qp : OcpQP
        The QP the kernel fills in place (the controller's ``last_qp``).
    memory, policy, parameters
        The controller's.
    solver : Solver
        ``"riccati"`` or ``"vpcdnn"`` (its options; its own workspace is not used).
    sqp_iters : int
        QPs per step.

    Attributes
    ----------
    ctx : ndarray of int64
        The kernel's context (:mod:`.structured_kernel`).
    rebinds : int
        Steps that met other rows than the context was made for (a row's value not
        finite at one of the two plans) and made it again.
    """

    def __init__(self, build: OcpBuild, report: ca.Function, qp: OcpQP, memory: StepMemory,
                 policy: FallbackPolicy, parameters: StageParameters, solver: Solver,
                 sqp_iters: int) -> None:
        ocp = build.ocp
        self.build, self.memory, self.policy, self.parameters, self.qp = (
            build, memory, policy, parameters, qp)
        self.solver_name, self.tol = solver.name, float(solver.options.tol)
        self._sqp_iters = sqp_iters
        backend = solver.new_backend()
        self._network = isinstance(backend, VPCDNNBackend)
        if self._network:  # (unsupported_reason said it is one of the two)
            self.settings = RiccatiSettings(self.tol, backend.max_iter, 0, 0.0, True, True)
            self._npar = backend.network_par()
        else:
            assert isinstance(backend, RiccatiBackend)
            self.settings = backend.settings()
            self._npar = np.zeros(1)
        # (the step kernel, one for every size and solver, compiles in a helper process
        # the first time, while this one compiles the solver: §12.6)
        helper = compile_step_aside()
        try:
            self._riccati = kernels_for(qp.nx, qp.nu, qp.ng)
            self._entry = solver_entry(qp.nx, qp.nu, qp.ng, solver.name)
        except BaseException:  # (an interrupt, say): no helper left behind
            join_aside(helper, stop=True)
            raise
        join_aside(helper)
        self.kernel = step_kernel()
        self._nxm, self._nu, self._N = ocp.model.nx, ocp.model.nu, ocp.N
        # The report function, compiled like the horizon function.
        _, library = load_function(report)
        self._rep_in = [np.zeros(self._nxm), np.zeros(self._nu), np.zeros(1),
                        np.zeros(ocp.n_params)]
        self._rep_out = np.zeros(int(report.nnz_out(0)))
        self._report = CFunction(library, report.name(), self._rep_in, [self._rep_out])
        assert build.library is not None  # unsupported_reason said so
        self._horizon = CFunction(build.library, build.function.name(), build.inputs,
                                   build.outputs)
        self._params = np.zeros(4)
        self._io = np.zeros(IO_LEN)  # the exchange vector of the kernel and its solver
        self._params[[P_TOL, P_RHO, P_DT]] = self.settings.tol, self.settings.rho, ocp.dt
        self._timespec = np.zeros(2, dtype=np.int64)
        # The structure (which rows are soft, which of their sides finite) is the
        # problem's (§12.4): read it from the QP filled at any plan.
        build.build(np.zeros(self._nxm), memory.u_prev, 0.0, qp)
        self._soft: np.ndarray | None = None
        self.rebinds = 0
        self._bind()

    def _bind(self) -> None:
        """Make :attr:`ctx` (and the arrays it points at) for the structure of
        :attr:`qp` as it is filled now."""
        qp, ocp, st, memory = self.qp, self.build.ocp, self.settings, self.memory
        N, nxm, nu = self._N, self._nxm, self._nu
        lay = qp.layout()
        n, m, n_rep = int(lay["n"]), qp.m_ineq, self._rep_out.size
        if self._soft is None or not np.array_equal(self._soft, qp.soft):
            # other soft rows: a new workspace, as the Solver sets one up for the Python
            # step (its multipliers start from zero); other finite sides keep it
            self._ws = self._riccati.workspace(N, qp.nx, qp.nu, qp.ng)
            # (the riccati kernels do not read the network's: a one-stage stand-in)
            self._nw = network_workspace(N if self._network else 1, qp.nx, qp.nu, qp.ng)
            self._params[P_SOLVED] = 0.0
            self._soft = qp.soft.copy()
        ws, nw = self._ws, self._nw
        solution = [np.zeros(n), np.zeros(N * qp.nx), np.zeros(m), np.zeros(n), np.zeros(9)]
        arrays = [getattr(qp, name) for name in QP_FIELDS]
        rows = [np.isfinite(qp.lg), np.isfinite(qp.ug), qp.soft.copy()]
        arrays += [*self.build.constants, *self.build.outputs, *self.build.inputs, *self._rep_in,
                   self._rep_out, *(np.ascontiguousarray(lay[k], dtype=np.int64) for k in
                                    ("x", "u", "sl", "su")), *solution, *rows,
                   *(getattr(ws, f) for f in Workspace._fields),
                   *(getattr(nw, f) for f in NetworkWorkspace._fields), self._npar,
                   self._io]
        assert [len(arrays), A_CONST, A_OUT, A_IN, A_REP, A_LAYOUT, A_SOL, A_ROWS, A_WS, A_NET,
                A_NPAR, A_IO] == [
            len(ARRAY_KINDS), A_QP + len(QP_FIELDS), A_CONST + 19, A_OUT + 15, A_IN + 4,
            A_REP + 5, A_LAYOUT + 4, A_SOL + 5, A_ROWS + 3, A_WS + len(Workspace._fields),
            A_NET + len(NetworkWorkspace._fields), A_NPAR + 1]
        self._arrays = arrays  # the kernel's data: kept alive, never moved
        self.layout = Layout(RECORD_BLOCKS, (nu, (N + 1) * nxm, N * nu, n, N * qp.nx, m, n,
                                             n_rep, len(RECORD_SCALARS) + len(SCALARS)))
        ctx = np.zeros(CTX_LEN, dtype=np.int64)
        ctx[C_N:C_SQP] = [N, nxm, qp.nx, nu, ocp.n_params, n_rep, m]
        ctx[C_SQP:C_CLOCK] = [self._sqp_iters, st.max_iter, st.alm_steps, st.shift, st.warm,
                              self._params.ctypes.data]
        ctx[C_CLOCK:C_HORIZON] = [_native.clock_gettime_address(), self._timespec.ctypes.data]
        ctx[C_HORIZON:C_REPORT] = self._horizon.slots
        ctx[C_REPORT:C_MEM] = self._report.slots
        ctx[C_MEM:C_SOLVER] = [memory.array.ctypes.data, memory.array.size]
        ctx[C_MEM_BOUNDS:C_REC_BOUNDS] = memory.bounds
        ctx[C_REC_BOUNDS:C_ARRAYS] = self.layout.bounds
        ctx[C_SOLVER], ctx[C_SELF] = self._entry.address, ctx.ctypes.data
        for i, (a, kind) in enumerate(zip(arrays, ARRAY_KINDS, strict=True)):
            if a.dtype != _DTYPES[kind[0]] or a.ndim != int(kind[1]) or \
                    not a.flags.c_contiguous:  # pragma: no cover - a bug of this file
                raise AssertionError(f"array {i}: {a.dtype} {a.shape}, not {kind}")
            o = C_ARRAYS + 4 * i
            ctx[o] = a.ctypes.data
            ctx[o + 1:o + 4] = [*a.shape, 1, 1, 1][:3]
        self.ctx = ctx

    def reset(self) -> None:
        """Start the solver's multipliers from zero again, and its ALM's back-off (a
        controller's reset)."""
        self._params[P_SOLVED] = 0.0
        self._ws.alm[:] = 0.0

    def __call__(self, x: np.ndarray, t: float, t0: float
                 ) -> tuple[np.ndarray, StepInfo] | None:
        """One step at ``x``, ``t`` (``t0``: its start on ``perf_counter``); None when the
        QP's rows are not the ones the step was made for (only where a row's value is
        not finite: the Python step takes that one)."""
        rec = np.zeros(self.layout.length)  # what a caller keeps is never overwritten
        code = self.kernel(self.ctx, x, t, rec)
        if code == STEP_RESTRUCTURED:
            # Made for the rows at a plan where some row's value was not finite, or is not
            # now (the QP is filled at this step's plan): made again for these, and run
            # again. Said at the first QP, the kernel wrote nothing but the QP and its
            # scratch; said at a later QP of the step (sqp_iters > 1), the first QP's
            # multipliers are shifted once more by the rerun, where the Python step
            # continues from them (a difference in the start only, never seen)
            self.rebinds += 1
            self._bind()
            rec = np.zeros(self.layout.length)
            code = self.kernel(self.ctx, x, t, rec)
            if code == STEP_RESTRUCTURED:  # pragma: no cover - the same plan, the same rows
                return None
        if code == STEP_SOLVED:
            u = rec[:self._nu]  # the record starts with u
            return u, RecordStepInfo(t, u, None, perf_counter() - t0, self, rec)
        if code == STEP_BAD_STATE:
            raise ModelError(f"state {x!r} must be finite.")
        result = None
        if code == STEP_IMPOSSIBLE:  # as the Solver answers it, without a solve
            result = infeasible_result(self.qp.trivially_infeasible() or "", self.solver_name,
                                       self.tol)
        u, fallback = self.policy.apply(self.memory, x, self.parameters.at(t)[0])
        return u, RecordStepInfo(t, u, fallback, perf_counter() - t0, self, rec, result)

    # ------------------------------------------------------------------ records
    def predictions(self, rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(predicted_states, predicted_inputs)`` of a record (views)."""
        return (self.layout.view(rec, "z_plan").reshape(self._N + 1, self._nxm),
                self.layout.view(rec, "u_plan").reshape(self._N, self._nu))

    def error(self, rec: np.ndarray) -> np.ndarray:
        """The report of a record (a view)."""
        return self.layout.view(rec, "error")

    def scalar(self, rec: np.ndarray, index: int) -> float:
        """The record's scalar ``index`` (``RS_*``)."""
        return float(self.layout.view(rec, "scalars")[index])

    def result(self, rec: np.ndarray) -> QPResult:
        """The :class:`~nmpc_vpc.QPResult` of a record (its arrays are views)."""
        v = self.layout.views(rec)
        s = v["scalars"].tolist()
        k = len(RECORD_SCALARS)
        found = s[RS_FOUND] != 0.0
        if self._network:
            raw = network_raw_solution(int(s[RS_RAW]), int(s[k + 1]), s[k + 4], v["x"], v["y"],
                                       v["z"], v["z_box"], bool(s[RS_WARM]))
        else:
            raw = raw_solution(int(s[RS_RAW]), int(s[k]), int(s[k + 1]), int(s[k + 2]),
                               s[k + 3], s[k + 4], self.settings.alm_steps > 0, v["x"],
                               v["y"], v["z"], v["z_box"])
        raw.info["workspace"] = "compiled step"
        assert found == (raw.x is not None)
        residuals = Residuals(s[RS_PRIMAL], s[RS_DUAL], s[RS_GAP], s[RS_SIGN], s[RS_S_PRIMAL],
                              s[RS_S_DUAL], s[RS_S_GAP], s[RS_S_SIGN])
        # our check ran inside the solver's call (its verdict picks the ALM's answer or
        # the IPM's), so its time is part of the solve's
        return assemble_result(raw, self.solver_name, self.tol, residuals, s[RS_OBJECTIVE],
                               0.0, s[RS_T_QP], 0.0)
