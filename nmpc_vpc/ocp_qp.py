"""The stage-structured QP of an optimal control problem (docs/formulation.md §12.1).

An :class:`OcpQP` is the multiple-shooting QP of one control step: per stage ``k = 0..N``
a state ``x_k`` (``nx``) and, for ``k < N``, an input ``u_k`` (``nu``)::

    minimize    sum_{k<N} (1/2 [u;x]' [R_k S_k; S_k' Q_k] [u;x] + r_k'u + q_k'x)
                + 1/2 x_N' Q_N x_N + q_N'x_N  +  slack penalties
    subject to  x_{k+1} = A_k x_k + B_k u_k + b_k           (k = 0..N-1)
                lbx_k <= x_k <= ubx_k,  lbu_k <= u_k <= ubu_k   (x_0: lbx_0 = ubx_0)
                lg_k <= C_k x_k + D_k u_k <= ug_k            (D_N = 0)

The sizes are the same at every stage (rows that do not apply have infinite bounds).
A general row ``i`` of stage ``k`` may be soft (``soft[k, i]``): slacks ``sl, su >= 0``
relax it, ``lg - sl <= C x + D u <= ug + su``, at the price
``1/2 Z sl^2 + z sl + 1/2 Z su^2 + z su`` (``Z = Zs[k, i]``, ``z = zs[k, i]``): one slack
per stage and entry, the structure stays stage-wise.

Arrays are numpy, stage-major (``A[k]`` is ``A_k``): the layout the structured solvers
(:mod:`nmpc_vpc.solvers.riccati`) read. :meth:`OcpQP.to_qp` assembles the same problem
as a sparse :class:`~nmpc_vpc.QP` for any other solver, never dense.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import NonFiniteError, NotConvexError
from .ocp_kkt import bound_facts, ocp_kkt_flat
from .qp import QP, Residuals

#: The layouts of the OcpQPs met so far, by sizes and soft pattern.
_LAYOUTS: dict[tuple, dict[str, np.ndarray]] = {}

#: The arrays of an OcpQP and their shapes in terms of N, nx, nu, ng.
SHAPES = {
    "A": ("N", "nx", "nx"), "B": ("N", "nx", "nu"), "b": ("N", "nx"),
    "Q": ("N+1", "nx", "nx"), "S": ("N", "nu", "nx"), "R": ("N", "nu", "nu"),
    "q": ("N+1", "nx"), "r": ("N", "nu"),
    "lbx": ("N+1", "nx"), "ubx": ("N+1", "nx"), "lbu": ("N", "nu"), "ubu": ("N", "nu"),
    "C": ("N+1", "ng", "nx"), "D": ("N", "ng", "nu"), "lg": ("N+1", "ng"),
    "ug": ("N+1", "ng"), "soft": ("N+1", "ng"), "Zs": ("N+1", "ng"), "zs": ("N+1", "ng"),
}


@dataclass
class OcpQP:
    """A stage-structured QP (see the module docstring); sizes from the arrays."""

    A: np.ndarray
    B: np.ndarray
    b: np.ndarray
    Q: np.ndarray
    S: np.ndarray
    R: np.ndarray
    q: np.ndarray
    r: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbu: np.ndarray
    ubu: np.ndarray
    C: np.ndarray
    D: np.ndarray
    lg: np.ndarray
    ug: np.ndarray
    soft: np.ndarray
    Zs: np.ndarray
    zs: np.ndarray

    @classmethod
    def zeros(cls, N: int, nx: int, nu: int, ng: int = 0) -> OcpQP:
        """An OcpQP of these sizes: zero data, no bounds (infinite), no soft rows."""
        sizes = {"N": N, "N+1": N + 1, "nx": nx, "nu": nu, "ng": ng}
        arrays = {}
        for name, shape in SHAPES.items():
            dims = tuple(sizes[s] for s in shape)
            if name in ("lbx", "lbu", "lg"):
                arrays[name] = np.full(dims, -np.inf)
            elif name in ("ubx", "ubu", "ug"):
                arrays[name] = np.full(dims, np.inf)
            elif name == "soft":
                arrays[name] = np.zeros(dims, dtype=bool)
            else:
                arrays[name] = np.zeros(dims)
        return cls(**arrays)

    @property
    def N(self) -> int:
        """Stages (inputs ``u_0..u_{N-1}``, states ``x_0..x_N``)."""
        return self.A.shape[0]

    @property
    def nx(self) -> int:
        return self.A.shape[1]

    @property
    def nu(self) -> int:
        return self.B.shape[2]

    @property
    def ng(self) -> int:
        return self.C.shape[1]

    def validate(self) -> None:
        """Shapes and values: a ``ValueError`` naming the array and index."""
        sizes = {"N": self.N, "N+1": self.N + 1, "nx": self.nx, "nu": self.nu, "ng": self.ng}
        for name, shape in SHAPES.items():
            arr = getattr(self, name)
            want = tuple(sizes[s] for s in shape)
            if arr.shape != want:
                raise ValueError(f"OcpQP.{name} has shape {arr.shape}; it must be {want}.")
        bad = self.first_not_finite()
        if bad is not None:
            raise ValueError(f"OcpQP.{bad[0]}{list(bad[1])} is not finite.")
        for lo, hi in (("lbx", "ubx"), ("lbu", "ubu"), ("lg", "ug")):
            a, b = getattr(self, lo), getattr(self, hi)
            bad = np.argwhere(np.isnan(a) | np.isnan(b) | (a > b))
            if bad.size:
                raise ValueError(f"OcpQP.{lo}{bad[0].tolist()} exceeds {hi} (or is NaN).")

    def first_not_finite(self, bounds: bool = False) -> tuple[str, tuple[int, ...]] | None:
        """The first entry of the data (not the bounds, where infinity means none) that
        is NaN or infinite, as ``(array name, index)``; with ``bounds`` the first NaN of
        the data or the bounds; None if there is none."""
        for name in SHAPES:
            arr = getattr(self, name)
            if name == "soft":
                continue
            if name in ("lbx", "ubx", "lbu", "ubu", "lg", "ug"):
                bad = np.argwhere(np.isnan(arr)) if bounds else ()
                if len(bad):
                    return name, tuple(int(i) for i in bad[0])
                continue
            if not math.isfinite(arr.sum()):  # (NaN or inf whenever an entry is)
                bad = np.argwhere(~np.isfinite(arr))
                if bad.size:
                    return name, tuple(int(i) for i in bad[0])
        return None

    # ------------------------------------------------------------------ as a QP
    @property
    def n(self) -> int:
        """Variables of :meth:`to_qp` (states, inputs, slacks)."""
        return int(self.layout()["n"])

    @property
    def m_ineq(self) -> int:
        """Inequality rows of :meth:`to_qp` (the finite sides of the general rows)."""
        return int(bound_facts(self.lbx, self.ubx, self.lbu, self.ubu, self.lg, self.ug)[1])

    def structure(self) -> tuple:
        """What a solver workspace depends on: the sizes and which rows are soft."""
        return ("ocp", self.N, self.nx, self.nu, self.ng, self.soft.tobytes())

    def trivially_infeasible(self) -> str | None:
        """Name the first bound that no point satisfies (``lb = +inf`` and the like),
        or None (as :meth:`nmpc_vpc.QP.trivially_infeasible`)."""
        which = bound_facts(self.lbx, self.ubx, self.lbu, self.ubu, self.lg, self.ug)[0]
        if not which:
            return None
        name = ("lbx", "ubx", "lbu", "ubu", "lg", "ug")[which - 1]
        bad = np.inf if which % 2 else -np.inf
        return f"OcpQP.{name}{np.argwhere(getattr(self, name) == bad)[0].tolist()} = {bad}"

    def check_convexity(self) -> None:
        """Raise :class:`~nmpc_vpc.errors.NotConvexError` unless every stage's Hessian
        ``[R S; S' Q]`` (and the slacks' ``Zs``) is positive semidefinite: the convexity of
        the whole QP, whose Hessian is block diagonal by stage, in ``O(N (nx + nu)^3)``."""
        N, nx = self.N, self.nx
        H = np.zeros((N + 1, nx + self.nu, nx + self.nu))
        H[:, :nx, :nx] = self.Q
        H[:N, nx:, nx:] = self.R
        H[:N, nx:, :nx] = self.S
        H[:N, :nx, nx:] = np.swapaxes(self.S, 1, 2)
        scale = np.maximum(1.0, np.abs(H).max(axis=(1, 2)))
        try:  # H + 1e-9 scale I factors only if no eigenvalue is below -1e-9 scale (up to
            # rounding), several times cheaper than the eigenvalues on a condensed block;
            # when it does not, the eigenvalues decide
            np.linalg.cholesky(H + (1e-9 * scale)[:, None, None] * np.eye(H.shape[1]))
            bad = np.zeros(0, dtype=int)
        except np.linalg.LinAlgError:
            low = np.linalg.eigvalsh(H)[:, 0]
            bad = np.flatnonzero(low < -1e-9 * scale)
        if bad.size:
            k = int(bad[0])
            raise NotConvexError(f"OcpQP stage {k}: its Hessian [R S; S' Q] has the eigenvalue "
                                 f"{low[k]:.3g} < 0, so the QP is not convex. Fix the stage "
                                 "cost (add weight).", "Q", (k,))
        if (self.Zs[self.soft] < 0.0).any():
            k, i = np.argwhere(self.soft & (self.Zs < 0.0))[0]
            raise NotConvexError(f"OcpQP.Zs[{k}, {i}] < 0: a soft row's quadratic penalty "
                                 "must be nonnegative.", "Zs", (int(k), int(i)))

    def check(self, x: Any, y: Any = None, z: Any = None, z_box: Any = None
              ) -> tuple[Residuals, float]:
        """Our residuals and the objective of a point in :meth:`to_qp`'s layout and
        conventions (what ``to_qp().check`` returns, computed stage by stage, §12.3)."""
        lay = self.layout()
        n, m_eq = int(lay["n"]), self.N * self.nx
        m_in = self.m_ineq

        def vec(a: Any, size: int) -> np.ndarray | None:
            if a is None:
                return np.zeros(size)
            if np.iscomplexobj(a) or np.shape(a) != (size,):
                return None
            return np.asarray(a, dtype=np.float64)

        v, yv, zv, zb = vec(x, n), vec(y, m_eq), vec(z, m_in), vec(z_box, n)
        if x is None or v is None or yv is None or zv is None or zb is None:
            return Residuals.unavailable(), math.nan
        out = ocp_kkt_flat(self.A, self.B, self.b, self.Q, self.S, self.R, self.q, self.r,
                           self.lbx, self.ubx, self.lbu, self.ubu, self.C, self.D, self.lg,
                           self.ug, self.soft, self.Zs, self.zs, v, yv, zv, zb, lay["x"],
                           lay["u"], lay["sl"], lay["su"])
        return Residuals(out[0], out[1], out[2], out[3], *out[5:]), out[4]

    def row_sides(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inequality rows of :meth:`to_qp`, in order: ``(stage, row, side)`` arrays,
        side ``+1`` for ``C x + D u <= ug``, ``-1`` for ``lg <= C x + D u``."""
        finite = np.stack([np.isfinite(self.ug), np.isfinite(self.lg)], axis=-1)
        k, i, which = np.nonzero(finite)  # stage-major, the upper side first (to_qp's order)
        return k, i, 1 - 2 * which

    def layout(self) -> dict[str, np.ndarray]:
        """Indices of each stage's variables in :meth:`to_qp`'s vector: ``"x"``
        ``(N + 1, nx)``, ``"u"`` ``(N, nu)``, ``"sl"``, ``"su"`` (one per soft row,
        ``-1`` where a row is hard) ``(N + 1, ng)``."""
        key = (self.N, self.nx, self.nu, self.ng, self.soft.tobytes())
        cached = _LAYOUTS.get(key)
        if cached is not None:
            return cached
        N, nx, nu = self.N, self.nx, self.nu
        x = np.zeros((N + 1, nx), dtype=int)
        u = np.zeros((N, nu), dtype=int)
        o = 0
        for k in range(N + 1):
            x[k] = o + np.arange(nx)
            o += nx
            if k < N:
                u[k] = o + np.arange(nu)
                o += nu
        sl = np.full((N + 1, self.ng), -1)
        su = np.full((N + 1, self.ng), -1)
        for k, i in zip(*np.nonzero(self.soft), strict=True):
            sl[k, i], su[k, i] = o, o + 1
            o += 2
        out = {"x": x, "u": u, "sl": sl, "su": su, "n": np.array(o)}
        if len(_LAYOUTS) > 64:
            _LAYOUTS.clear()
        _LAYOUTS[key] = out
        return out

    def to_qp(self, check_convexity: bool = True, dense: bool = False) -> QP:
        """The same problem as a sparse :class:`~nmpc_vpc.QP` (variables in the order of
        :meth:`layout`; the dynamics as equality rows, the general rows as inequality
        rows), or with ``dense`` the same matrices as dense arrays (for a solver of dense
        QPs: a condensed QP's blocks are dense, §12.8). Its convexity is checked stage by
        stage (:meth:`check_convexity`), not by a factorization of the whole Hessian.
        Data that is not finite is a :class:`~nmpc_vpc.errors.NonFiniteError` naming the
        entry."""
        bad = self.first_not_finite()
        if bad is not None:
            raise NonFiniteError(f"OcpQP.{bad[0]}{list(bad[1])} is not finite: check the data "
                                 "that built it (a linearization that overflowed, or a "
                                 "condensed block of unstable dynamics too long, §12.8).",
                                 *bad)
        if check_convexity:
            self.check_convexity()
        entries = _DenseEntries if dense else _Triplets
        N, nx = self.N, self.nx
        lay = self.layout()
        n = int(lay["n"])
        ix, iu, sl, su = lay["x"], lay["u"], lay["sl"], lay["su"]
        # Every block of every stage at once (broadcast row and column indices).
        P = entries()
        P.blocks(ix[:, :, None], ix[:, None, :], self.Q)
        P.blocks(iu[:, :, None], iu[:, None, :], self.R)
        P.blocks(iu[:, :, None], ix[:N, None, :], self.S)
        P.blocks(ix[:N, :, None], iu[:, None, :], np.swapaxes(self.S, 1, 2))
        ks, ii = np.nonzero(self.soft)
        for slack in (sl[ks, ii], su[ks, ii]):
            P.blocks(slack, slack, self.Zs[ks, ii])
        qv, lb, ub = np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf)
        qv[ix], lb[ix], ub[ix] = self.q, self.lbx, self.ubx
        qv[iu], lb[iu], ub[iu] = self.r, self.lbu, self.ubu
        for slack in (sl[ks, ii], su[ks, ii]):
            qv[slack], lb[slack] = self.zs[ks, ii], 0.0
        # A x_k + B u_k - x_{k+1} = -b_k, rows k nx .. (k + 1) nx - 1
        rows = np.arange(N * nx).reshape(N, nx)
        Aeq = entries()
        Aeq.blocks(rows[:, :, None], ix[:N, None, :], self.A)
        Aeq.blocks(rows[:, :, None], iu[:, None, :], self.B)
        Aeq.blocks(rows, ix[1:], np.full((N, nx), -1.0))
        # the finite sides of the general rows, in row_sides' order
        kr, ir, side = self.row_sides()
        m = kr.size
        h = np.where(side > 0, self.ug[kr, ir], -self.lg[kr, ir])
        G = entries()
        r = np.arange(m)
        G.blocks(r[:, None], ix[kr], side[:, None] * self.C[kr, ir])
        st = kr < N  # (the terminal stage has no inputs)
        G.blocks(r[st, None], iu[kr[st]], side[st, None] * self.D[kr[st], ir[st]])
        soft = self.soft[kr, ir]
        G.blocks(r[soft], np.where(side[soft] > 0, su[kr[soft], ir[soft]], sl[kr[soft], ir[soft]]),
                 np.full(int(soft.sum()), -1.0))
        return QP(P.matrix(n, n), qv, G.matrix(m, n) if m else None, h if m else None,
                  Aeq.matrix(N * nx, n), -self.b.reshape(-1), lb, ub, check_convexity=False)

    def solution_from(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x (N + 1, nx), u (N, nu))`` of a solution vector of :meth:`to_qp`."""
        lay = self.layout()
        return v[lay["x"]], v[lay["u"]]


class _Triplets:
    """Entries of a sparse matrix, gathered as (row, column, value) arrays."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def blocks(self, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        """``values`` at ``(rows, cols)``, all three broadcast to one shape."""
        r, c, v = np.broadcast_arrays(rows, cols, np.asarray(values, dtype=float))
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.vals.append(v.ravel())

    def matrix(self, m: int, n: int) -> sp.csc_matrix:
        if not self.rows:
            return sp.csc_matrix((m, n))
        return sp.csc_matrix((np.concatenate(self.vals), (np.concatenate(self.rows),
                                                          np.concatenate(self.cols))),
                             shape=(m, n))


class _DenseEntries(_Triplets):
    """The same entries as a dense matrix. Every block of :meth:`OcpQP.to_qp` has its own
    entries (no two write one place), so they are assigned, not summed."""

    def matrix(self, m: int, n: int) -> np.ndarray:  # type: ignore[override]
        out = np.zeros((m, n))
        for r, c, v in zip(self.rows, self.cols, self.vals, strict=True):
            out[r, c] = v
        return out
