"""The condensed QP of a control step, derived by CasADi and compiled (docs/formulation.md §3).

A formulation (:mod:`nmpc_vpc.formulations`) writes one step's predicted states and
inputs, its cost and its constraint blocks as CasADi expressions of the decision
``dec = (d, s)``: ``d`` stacks the input increments ``Du_0, ..., Du_{Nu-1}`` (inputs are
held after ``Nu``), ``s`` the slacks of soft constraints (one per entry of a soft block,
shared by its stages). :class:`Condensed` adds what every formulation shares (the
increment weights, the rows of the input bounds and input rows, the slack penalties).
Everything is affine in ``dec`` (the dynamics are linear or linearized), so CasADi's
derivatives give the QP exactly::

    P = d2J/ddec2,  q = dJ/ddec (dec = 0),  G = dg/ddec,  h = -g(dec = 0)

That happens once, at construction, into one ``casadi.Function`` (the *build function*,
its inputs and outputs :data:`BUILD_INPUTS`, :data:`BUILD_OUTPUTS`), evaluated each
control step through a ``casadi.FunctionBuffer`` (no per-call Python overhead, where an
ordinary call with ``.full()`` costs ~60 us), compiled to machine code by default
(``codegen="auto"``, see :mod:`nmpc_vpc.codegen`).
"""

from __future__ import annotations

import copy
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .codegen import cache_dir, compiler, load_function
from .errors import ModelError
from .formulations.base import Formulation
from .notices import compiling
from .qp import QP

#: The build function's inputs, in order: the measured state, the previous formulation
#: input, the time, the stage parameters ``(N + 1) x n_params`` (those not compiled in),
#: the linearization plan. Its outputs: the QP (matrices transposed: CasADi's
#: column-major buffer is then numpy's C order), the predictions at ``dec = 0`` and
#: their sensitivities, what StepInfo.error shows, the stage parameters used.
BUILD_INPUTS = ("x", "w_prev", "t", "params", "plan_x", "plan_u")
IN_X, IN_W_PREV, IN_T, IN_PARAMS, IN_PLAN_X, IN_PLAN_U = range(6)
BUILD_OUTPUTS = ("P", "q", "Gt", "h", "z_free", "z_jac_t", "u_free", "u_jac_t", "report",
                 "params_used")
(OUT_P, OUT_Q, OUT_G, OUT_H, OUT_Z_FREE, OUT_Z_JAC, OUT_U_FREE, OUT_U_JAC, OUT_REPORT,
 OUT_PARAMS) = range(10)


@dataclass
class BuildOutput:
    """Result of one evaluation of a :class:`Condensed` build function (buffer views)."""

    qp: QP
    z_free: np.ndarray  # (N+1, nz) predicted formulation states at dec = 0
    z_jac: np.ndarray  # ((N+1) nz, ndec) their sensitivity to dec
    u_free: np.ndarray  # (N, nu) planned physical inputs at dec = 0
    u_jac: np.ndarray  # (N nu, ndec)
    report: np.ndarray  # what StepInfo.error shows (the tracking error X_e, ...)
    params: np.ndarray  # (N+1, n_params) the stage parameters used


class Condensed:
    """A formulation compiled into one CasADi build function (see the module docstring).

    Parameters
    ----------
    formulation : Formulation
        The transcription.
    codegen : {"auto", "jit", "buffer"}
        ``"jit"``: generate C, compile it with the system compiler (cached on disk, see
        :mod:`nmpc_vpc.codegen`) and evaluate the machine code; ``"buffer"``: evaluate
        the SX function in CasADi's virtual machine; ``"auto"``: jit when a compiler
        is available. Both run through a ``FunctionBuffer``.

    Attributes
    ----------
    n_dec, n_slack, n_rows : int
        Decision size (increments + slacks), number of slacks, number of rows of ``G``.
    row_names : list of str
        What each row of ``G`` constrains.
    lb, ub : ndarray
        Bounds of the decision (the same for every step).
    embedded : bool
        Whether some stage parameters are computed from the time inside the function.
    function : casadi.Function
        The build function.
    inputs, outputs : list of ndarray
        The buffers bound to its inputs and outputs (``BUILD_INPUTS``, ``BUILD_OUTPUTS``),
        for a caller that evaluates the function itself (the compiled step).
    output : BuildOutput
        The views of the outputs that :meth:`evaluate` returns.
    """

    def __init__(self, formulation: Formulation, codegen: str = "buffer") -> None:
        self.formulation = f = formulation
        model = f.model
        N, Nu, nu, nz, nx = f.N, f.Nu, model.nu, f.nz, model.nx
        self.N, self.nu, self.nz, self.n_params = N, nu, nz, f.n_params
        P = f.n_params
        x = ca.SX.sym("x", nx)
        w_prev = ca.SX.sym("w_prev", nu)
        t = ca.SX.sym("t")
        given = ca.SX.sym("params", P * (N + 1))
        plan_x = ca.SX.sym("plan_x", nx * (N + 1))
        plan_u = ca.SX.sym("plan_u", nu * N)
        d = ca.SX.sym("d", nu * Nu)
        params = [f.stage_vector(t + k * f.dt, given[P * k:P * (k + 1)]) for k in range(N + 1)]
        D = [d[nu * i: nu * (i + 1)] for i in range(Nu)]
        # The formulation's input trajectory w_k, held after Nu (§3.1): the decision is
        # the increments, w_k = w_prev + sum_{i <= min(k, Nu-1)} Du_i, or the inputs
        # themselves, w_k = d_min(k, Nu-1) (then input bounds are simple bounds).
        self.input_decision = inputs = f.decision == "inputs"
        if inputs:
            W = [D[min(k, Nu - 1)] for k in range(N)]
            Du = [D[0] - w_prev] + [D[i] - D[i - 1] for i in range(1, Nu)]
        else:
            W, acc = [], w_prev
            for k in range(N):
                if k < Nu:
                    acc = acc + D[k]
                W.append(acc)
            Du = D
        pieces = f.pieces(x, w_prev, W, params, plan_x, plan_u)
        Z, U = pieces.Z, pieces.U
        # ---- cost
        J = pieces.J
        R = ca.DM(f.increment_weight)
        if np.any(f.increment_weight):
            for i in range(Nu):
                J = J + ca.bilin(R, Du[i], Du[i])
        # ---- rows: bounds on w_k, k < Nu (held afterwards), unless they are simple
        # bounds; bounds on the increments when they are not; the input rows
        rows, names = [], []
        lb_w, ub_w = f.input_lb, f.input_ub
        for k in range(Nu):
            for i in range(nu):
                if inputs:  # the increments' bounds, as rows
                    if np.isfinite(f.du_ub[i]):
                        rows.append(Du[k][i] - f.du_ub[i])
                        names.append(f"dw[{k}][{i}] <= {f.du_ub[i]:g}")
                    if np.isfinite(f.du_lb[i]):
                        rows.append(f.du_lb[i] - Du[k][i])
                        names.append(f"dw[{k}][{i}] >= {f.du_lb[i]:g}")
                    continue
                if np.isfinite(ub_w[i]):
                    rows.append(W[k][i] - ub_w[i])
                    names.append(f"w[{k}][{i}] <= {ub_w[i]:g}")
                if np.isfinite(lb_w[i]):
                    rows.append(lb_w[i] - W[k][i])
                    names.append(f"w[{k}][{i}] >= {lb_w[i]:g}")
            if f.input_rows is not None:
                C, dd = f.input_rows
                for r in range(C.shape[0]):
                    rows.append(ca.mtimes(ca.DM(C[r:r + 1]), U[k]) - dd[r])
                    names.append(f"input row {r} at stage {k}")
        # ---- constraint blocks, soft (one slack per bounded entry) or hard
        slacks, penalties = [], []
        for b in pieces.blocks:
            bounded = [i for i in range(b.lower.shape[0])
                       if np.isfinite(b.lower[i]) or np.isfinite(b.upper[i])]
            sl = {}
            if b.soft and bounded:
                s_b = ca.SX.sym("s", len(bounded))  # (names may not be identifiers)
                sl = {i: s_b[j] for j, i in enumerate(bounded)}
                slacks.append(s_b)
                penalties.append((b.penalty, s_b))
            for expr, k in zip(b.exprs, b.stages, strict=True):
                for i in bounded:
                    slack = sl.get(i, 0)
                    if np.isfinite(b.upper[i]):
                        rows.append(expr[i] - slack - b.upper[i])
                        names.append(f"{b.name}[{k}][{i}] <= {b.upper[i]:g}")
                    if np.isfinite(b.lower[i]):
                        rows.append(b.lower[i] - expr[i] - slack)
                        names.append(f"{b.name}[{k}][{i}] >= {b.lower[i]:g}")
        for (quadratic, linear), s_b in penalties:
            J = J + quadratic * ca.sumsqr(s_b) + linear * ca.sum1(s_b)
        sl_all = ca.vertcat(*slacks) if slacks else ca.SX(0, 1)
        ns = int(sl_all.shape[0])
        dec = ca.vertcat(d, sl_all)
        zero = ca.DM.zeros(dec.shape[0])
        g = ca.vertcat(*rows) if rows else ca.SX.zeros(0, 1)
        Pm = ca.substitute(ca.hessian(J, dec)[0], dec, zero)
        q = ca.substitute(ca.gradient(J, dec), dec, zero)
        G = ca.jacobian(g, dec)
        h = -ca.substitute(g, dec, zero)
        Zv, Uv = ca.vertcat(*Z), ca.vertcat(*U)
        box_lb, box_ub = (f.input_lb, f.input_ub) if inputs else (f.du_lb, f.du_ub)
        lb = np.concatenate([np.tile(box_lb, Nu), np.zeros(ns)])
        ub = np.concatenate([np.tile(box_ub, Nu), np.full(ns, np.inf)])
        self.n_dec, self.n_slack, self.n_rows = int(dec.shape[0]), ns, int(g.shape[0])
        self.row_names = names
        self.lb, self.ub = lb, ub
        outputs = [Pm, q, G.T, h, ca.substitute(Zv, dec, zero), ca.jacobian(Zv, dec).T,
                   ca.substitute(Uv, dec, zero), ca.jacobian(Uv, dec).T, pieces.report,
                   ca.vertcat(*params)]
        for i, o in enumerate(outputs):  # affine in dec, so nothing may remain of it
            if ca.depends_on(o, dec):  # pragma: no cover - a formulation bug
                raise AssertionError(f"build output {i} is not affine in the decision")
        self.embedded = any(b.function is not None for b in f.blocks)
        self.function = ca.Function(
            f"build_{f.name}", [x, w_prev, t, given, plan_x, plan_u],
            [ca.densify(o) for o in outputs], list(BUILD_INPUTS), list(BUILD_OUTPUTS),
            {"cse": True})
        if codegen == "auto":
            codegen = "jit" if compiler() is not None else "buffer"
        self.library: Path | None = None  # the compiled shared library ("jit")
        if codegen == "jit":
            self.function, self.library = load_function(self.function)
        elif codegen != "buffer":
            raise ModelError(f"codegen {codegen!r} is unknown; use 'auto', 'jit' or 'buffer'.")
        self.codegen = codegen
        self._setup_buffer()

    # ------------------------------------------------------------------ evaluation
    def _setup_buffer(self) -> None:
        """Bind numpy arrays to the function's inputs and outputs once.

        The QP and the predictions returned by :meth:`evaluate` are views of these
        output buffers: nothing is allocated or copied per step.
        """
        f = self.function
        nd, m, N, nu, nz = self.n_dec, self.n_rows, self.N, self.nu, self.nz
        self.inputs = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outputs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buffer, self._trigger = f.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))
        o = self.outputs
        qp = QP(o[OUT_P].reshape(nd, nd), o[OUT_Q], o[OUT_G].reshape(m, nd) if m else None,
                o[OUT_H] if m else None, None, None, self.lb, self.ub, validate=False)
        self.output = BuildOutput(
            qp, o[OUT_Z_FREE].reshape(N + 1, nz), o[OUT_Z_JAC].reshape((N + 1) * nz, nd),
            o[OUT_U_FREE].reshape(N, nu), o[OUT_U_JAC].reshape(N * nu, nd), o[OUT_REPORT],
            o[OUT_PARAMS].reshape(N + 1, self.n_params))

    def clone(self, formulation: Formulation | None = None) -> Condensed:
        """The same compiled function with buffers of its own (bounds included), for
        ``formulation`` (one with the same key; default this one's)."""
        other = copy.copy(self)
        if formulation is not None:
            other.formulation = formulation
        other.lb, other.ub = self.lb.copy(), self.ub.copy()
        other._setup_buffer()
        return other

    @property
    def parameter_input(self) -> np.ndarray:
        """The build function's stage-parameter input (flat, ``(N + 1) n_params``; the
        compiled-in entries are ignored), written in place by the controller."""
        return self.inputs[IN_PARAMS]

    def evaluate(self, x: np.ndarray, w_prev: np.ndarray, t: float,
                 params: np.ndarray | None = None, plan_x: np.ndarray | None = None,
                 plan_u: np.ndarray | None = None) -> BuildOutput:
        """Build the QP for one control step.

        The returned object (its QP included) is a view of this builder's buffers: it
        is refreshed in place by the next call. Copy what must outlive the step
        (:meth:`nmpc_vpc.QP.copy`).

        Parameters
        ----------
        x : (nx,) array
            Measured state.
        w_prev : (nu,) array
            Previous formulation input (physical input; ``u_e`` for ``"paper"``).
        t : float
            Time of the step.
        params : (N + 1, n_params) array, optional
            Stage parameters (None: those written last, :meth:`set_parameters`).
        plan_x, plan_u : arrays, optional
            Linearization plan ``(N + 1, nx)`` and ``(N, nu)`` (``"rti"`` only).
        """
        a = self.inputs
        a[IN_X][:] = x
        a[IN_W_PREV][:] = w_prev
        a[IN_T][0] = t
        if params is not None:
            a[IN_PARAMS][:] = np.ravel(params)
        if plan_x is not None:
            a[IN_PLAN_X][:] = plan_x.ravel()
            a[IN_PLAN_U][:] = plan_u.ravel()
        self._trigger()
        return self.output


class BuildCache:
    """The build functions made in this process, by problem: a bounded LRU.

    Deriving and compiling a build function is the expensive part of making a
    controller, so controllers of the same settings (and the same embedded reference)
    share one; each gets a :meth:`Condensed.clone` with buffers of its own, since
    evaluation results are buffer views. Each entry holds about 1 MB and a loaded
    library; at most ``maxsize`` are kept (``NMPC_VPC_BUILD_CACHE``, default 32), the
    least recently used dropped first (controllers made from it keep working: they
    hold their clone).
    """

    def __init__(self, maxsize: int | None = None) -> None:
        if maxsize is None:
            maxsize = int(os.environ.get("NMPC_VPC_BUILD_CACHE", "32"))
        self.maxsize = max(1, maxsize)
        self._entries: OrderedDict[tuple[str, str], Condensed] = OrderedDict()

    def get(self, formulation: Formulation, codegen: str) -> Condensed:
        """A build function for ``formulation``, with buffers of its own."""
        key = (formulation.key(), codegen)
        entry = self._entries.get(key)
        if entry is None:
            where = "memory (codegen='buffer')" if codegen == "buffer" else cache_dir()
            with compiling(where):  # one line if it takes more than a second (notices.py)
                entry = Condensed(formulation, codegen)
            self._entries[key] = entry
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
        self._entries.move_to_end(key)
        return entry.clone(formulation)

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Forget every build function (the next controllers build, or load, anew)."""
        self._entries.clear()


#: The process's build functions (see :class:`BuildCache`).
BUILD_CACHE = BuildCache()
