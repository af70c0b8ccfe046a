"""The quadratic program: data, validation, KKT residuals and file I/O.

A :class:`QP` is ::

    minimize    1/2 x' P x + q' x
    subject to  G x <= h,   A x = b,   lb <= x <= ub

with qpsolvers' names and meaning (docs/formulation.md §4.1). The paper's condensed problem
(eqs. 24-26) maps onto it as ``P = M``, ``q = c``, ``G = E``, ``h = r`` and
``lb, ub = Du-, Du+``.

Residuals follow qpbenchmark's definitions, with the dual multipliers in qpsolvers'
sign convention (``z >= 0``; ``z_box < 0`` where a lower bound is active and
``z_box > 0`` where an upper bound is active)::

    primal = max(||A x - b||inf, ||max(G x - h, 0)||inf, ||max(lb - x, 0)||inf,
                 ||max(x - ub, 0)||inf)
    dual   = ||P x + q + G' z + A' y + z_box||inf
    gap    = |x' P x + q' x + h' z + b' y + lb' min(z_box, 0) + ub' max(z_box, 0)|

qpbenchmark does not check the signs of the multipliers; a point with negative
inequality multipliers can then pass all three (it is a KKT point of the problem with
the inequalities read as equalities, which is the error of the paper's eq. 35). We add
a fourth measure, ``dual_sign = max(||min(z, 0)||inf, wrong-sign z_box)``, and a result
counts as solved only when all four meet the tolerance.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import kkt
from .errors import (
    BoundsOrderError,
    FileFormatError,
    NonFiniteError,
    NotConvexError,
    NotSymmetricError,
    QPValidationError,
    ShapeError,
)
from .jit import HAVE_NUMBA
from .npz import REAL_KINDS, read_npz

if TYPE_CHECKING:  # pragma: no cover
    import qpsolvers

Matrix = np.ndarray | sp.spmatrix | sp.sparray

_FIELDS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
#: Sparse QPs with more variables are checked for convexity by a sparse factorization
#: (:meth:`QP._check_psd_sparse`), smaller ones densely.
DENSE_CONVEXITY_LIMIT = 2000


class Residuals(NamedTuple):
    """KKT residuals of a candidate primal-dual point, computed by nmpc-vpc, and the
    scale each is measured against (docs/formulation.md §4.3-§4.4).

    Attributes
    ----------
    primal : float
        Largest violation of ``G x <= h``, ``A x = b`` and the bounds.
    dual : float
        Infinity norm of the gradient of the Lagrangian.
    gap : float
        Absolute duality gap.
    dual_sign : float
        Largest sign violation of the inequality and bound multipliers.
    primal_scale, dual_scale, gap_scale, sign_scale : float
        What each residual is measured against: at least 1 for data of ordinary
        magnitude (so that ``tol`` is an absolute tolerance there), the size of the
        terms it sums when they are larger, and proportionally smaller for data much
        smaller than 1. A point is certified when every residual is at most ``tol``
        times its scale (:meth:`meets`).
    """

    primal: float
    dual: float
    gap: float
    dual_sign: float = 0.0
    primal_scale: float = 1.0
    dual_scale: float = 1.0
    gap_scale: float = 1.0
    sign_scale: float = 1.0

    @property
    def max(self) -> float:
        """The largest of the four residuals."""
        return max(self.primal, self.dual, self.gap, self.dual_sign)

    @property
    def relative(self) -> tuple[float, float, float, float]:
        """The four residuals divided by their scales."""
        return (self.primal / self.primal_scale, self.dual / self.dual_scale,
                self.gap / self.gap_scale, self.dual_sign / self.sign_scale)

    @property
    def relative_max(self) -> float:
        """The largest relative residual: what :meth:`meets` compares with ``tol``."""
        return max(self.relative)

    def meets(self, tol: float) -> bool:
        """Whether every residual is at most ``tol`` times its scale (NaN never meets
        it): the verdict of §4.4."""
        return bool(self.primal <= tol * self.primal_scale and self.dual <= tol * self.dual_scale
                    and self.gap <= tol * self.gap_scale
                    and self.dual_sign <= tol * self.sign_scale)

    @classmethod
    def unavailable(cls) -> Residuals:
        """Residuals of a result without a primal point: all infinite."""
        return cls(math.inf, math.inf, math.inf, math.inf)


def _fail(kind: type, message: str, field: str, index: tuple[int, ...] | None = None):
    raise kind(message, field, index)


def _idx(index: tuple[int, ...]) -> str:
    return "[" + ", ".join(str(int(i)) for i in index) + "]"


def _real_array(value: Any, field: str) -> np.ndarray:
    """``value`` as a float64 array; a QPValidationError naming ``field`` for anything
    that is not an array of real numbers (complex, strings, dicts, objects)."""
    if isinstance(value, (str, bytes, dict, set)):
        _fail(ShapeError, f"QP.{field} is a {type(value).__name__}: give an array of real "
              "numbers.", field)
    if np.iscomplexobj(value):
        _fail(QPValidationError, f"QP.{field} holds complex numbers: a QP's data are real. "
              f"Pass the real part if that is what you mean (np.real({field})).", field)
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"dtype {arr.dtype}")
        return arr.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        _fail(ShapeError, f"QP.{field} cannot be read as an array of real numbers ({exc}).",
              field)
    raise AssertionError  # pragma: no cover - _fail raises


def _as_matrix(value: Any, field: str, n: int | None) -> Matrix:
    """Normalize a matrix field to float64 dense or CSC; check its column count."""
    if sp.issparse(value):
        if np.iscomplexobj(value.data):
            _fail(QPValidationError, f"QP.{field} holds complex numbers: a QP's data are "
                  "real.", field)
        mat = sp.csc_matrix(value, dtype=np.float64)
    else:
        mat = _real_array(value, field)
        if mat.ndim == 1 and field in ("G", "A"):
            mat = mat.reshape(1, -1)  # a single constraint row, as qpsolvers allows
        elif mat.ndim == 0 and field == "P":
            mat = mat.reshape(1, 1)
        if mat.ndim != 2:
            _fail(ShapeError, f"QP.{field} must be a 2-D matrix; got an array of shape "
                  f"{mat.shape}.", field)
    if n is not None and mat.shape[1] != n:
        _fail(ShapeError, f"QP.{field} has shape {mat.shape} but q has {n} entries: {field} "
              f"must have {n} columns, one per decision variable.", field)
    return mat


def _as_vector(value: Any, field: str, size: int, what: str) -> np.ndarray:
    if sp.issparse(value):
        _fail(ShapeError, f"QP.{field} is a sparse matrix: give a dense 1-D vector "
              f"({field}.toarray().ravel()).", field)
    vec = _real_array(value, field)
    if vec.ndim == 0 and size == 1:
        vec = vec.reshape(1)
    if vec.ndim != 1 or vec.shape[0] != size:
        _fail(ShapeError, f"QP.{field} has shape {vec.shape}; it must be a 1-D vector of "
              f"length {size} ({what}). Use .ravel() on a column vector.", field)
    return np.ascontiguousarray(vec)


def _check_finite(arr: Matrix, field: str, allow_inf: bool) -> None:
    data = arr.data if sp.issparse(arr) else arr
    bad = np.isnan(data) if allow_inf else ~np.isfinite(data)
    if not bad.any():
        return
    if sp.issparse(arr):
        coo = arr.tocoo()
        k = int(np.flatnonzero(np.isnan(coo.data) if allow_inf else ~np.isfinite(coo.data))[0])
        index = (int(coo.row[k]), int(coo.col[k]))
        value = coo.data[k]
    else:
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        value = arr[index]
    if allow_inf:
        hint = "use +inf (or -inf for lower bounds) for an absent bound, never NaN"
    else:
        hint = "every entry must be finite; check the data that built it"
    _fail(NonFiniteError, f"QP.{field}{_idx(index)} is {value}: {hint}.", field, index)


class QP:
    """A convex quadratic program in qpsolvers' form.

    ``minimize 1/2 x'Px + q'x  subject to  Gx <= h, Ax = b, lb <= x <= ub``.

    Parameters
    ----------
    P : (n, n) array_like or scipy sparse matrix
        Symmetric positive semidefinite cost matrix (the full matrix, not a triangle).
    q : (n,) array_like
        Linear cost.
    G, h : (m, n) matrix and (m,) vector, optional
        Inequality constraints ``G x <= h``; ``h`` may hold ``+inf`` (row inactive).
    A, b : (p, n) matrix and (p,) vector, optional
        Equality constraints ``A x = b``.
    lb, ub : (n,) vectors, optional
        Bounds; ``-inf`` / ``+inf`` entries mean "no bound".
    validate : bool, default True
        Check shapes, finiteness, bound order, symmetry and convexity. Code that
        generates QPs of known structure (the NMPC condensing) may turn it off.
    check_convexity : bool, default True
        Check that ``P`` is positive semidefinite: a Cholesky factorization with a tiny
        shift (an eigenvalue decomposition when it fails) for dense problems and sparse
        ones up to ``DENSE_CONVEXITY_LIMIT`` variables, the inertia of a sparse
        factorization above.
    sym_tol : float, default 1e-9
        Relative tolerance of the symmetry check, ``|P - P'| <= sym_tol max(1, |P|)``.

    Raises
    ------
    ShapeError, NonFiniteError, BoundsOrderError, NotSymmetricError, NotConvexError
        All subclasses of :class:`ValueError`, with the field and index in the message.

    Examples
    --------
    >>> import numpy as np, nmpc_vpc as nv
    >>> qp = nv.QP(P=np.eye(2), q=[1.0, -1.0], G=[[1.0, 1.0]], h=[0.5], lb=[-1, -1], ub=[1, 1])
    >>> qp.n, qp.m_ineq, qp.m_eq
    (2, 1, 0)
    """

    # Treated as immutable once built (caches below): to change a problem, make a new QP.
    # The QP that NMPC's condensing returns is the exception: its arrays are buffers
    # refreshed in place every control step (same shapes); see QP.copy().
    __slots__ = (*_FIELDS, "_kernel_args", "_structure")

    def __init__(
        self,
        P: Any,
        q: Any,
        G: Any = None,
        h: Any = None,
        A: Any = None,
        b: Any = None,
        lb: Any = None,
        ub: Any = None,
        *,
        validate: bool = True,
        check_convexity: bool = True,
        sym_tol: float = 1e-9,
    ) -> None:
        self._kernel_args: tuple | None = None
        self._structure: tuple | None = None
        if not validate:
            self.P, self.q, self.G, self.h = P, q, G, h
            self.A, self.b, self.lb, self.ub = A, b, lb, ub
            return
        if sp.issparse(q):
            _fail(ShapeError, "QP.q is a sparse matrix: give a dense 1-D vector "
                  "(q.toarray().ravel()).", "q")
        q = _real_array(q, "q")
        if q.ndim == 0:
            q = q.reshape(1)
        if q.ndim != 1:
            _fail(ShapeError, f"QP.q has shape {q.shape}; it must be a 1-D vector "
                  "(one entry per decision variable). Use .ravel() on a column vector.", "q")
        n = q.shape[0]
        if n == 0:
            _fail(ShapeError, "QP.q is empty: a QP needs at least one variable.", "q")
        P = _as_matrix(P, "P", n)
        if P.shape[0] != n:
            _fail(ShapeError, f"QP.P has shape {P.shape} but q has {n} entries: P must be "
                  f"({n}, {n}).", "P")
        self.P = P
        self.q = np.ascontiguousarray(q)
        self.G, self.h = self._pair(G, h, "G", "h", n, "one per inequality row")
        self.A, self.b = self._pair(A, b, "A", "b", n, "one per equality row")
        self.lb = None if lb is None else _as_vector(lb, "lb", n, "one per variable")
        self.ub = None if ub is None else _as_vector(ub, "ub", n, "one per variable")
        self._validate(check_convexity, sym_tol)

    @staticmethod
    def _pair(M: Any, v: Any, mname: str, vname: str, n: int, what: str):
        if M is None and v is None:
            return None, None
        if M is None or v is None:
            given, missing = (mname, vname) if v is None else (vname, mname)
            _fail(ShapeError, f"QP.{given} is given without QP.{missing}: pass both or "
                  "neither.", missing)
        M = _as_matrix(M, mname, n)
        v = _as_vector(v, vname, M.shape[0], what)
        if M.shape[0] == 0:
            return None, None
        return M, v

    def _validate(self, check_convexity: bool, sym_tol: float) -> None:
        for field, allow_inf in (("P", False), ("q", False), ("G", False), ("A", False),
                                 ("b", False), ("h", True), ("lb", True), ("ub", True)):
            value = getattr(self, field)
            if value is not None:
                _check_finite(value, field, allow_inf)
        if self.lb is not None and self.ub is not None:
            bad = np.flatnonzero(self.lb > self.ub)
            if bad.size:
                i = int(bad[0])
                _fail(BoundsOrderError, f"QP.lb[{i}] = {self.lb[i]} exceeds QP.ub[{i}] = "
                      f"{self.ub[i]}: each lower bound must not exceed its upper bound; "
                      "swap or widen them.", "lb", (i,))
        self._check_symmetric(sym_tol)
        if check_convexity:
            self._check_psd()

    def _check_symmetric(self, sym_tol: float) -> None:
        P = self.P
        diff = P - P.T
        if sp.issparse(diff):
            diff = diff.tocoo()
            if diff.nnz == 0:
                return
            k = int(np.argmax(np.abs(diff.data)))
            worst, index = abs(diff.data[k]), (int(diff.row[k]), int(diff.col[k]))
            scale = max(1.0, abs(P).max())
        else:
            if diff.size == 0:
                return
            flat = int(np.argmax(np.abs(diff)))
            worst = float(np.abs(diff).flat[flat])
            index = tuple(int(i) for i in np.unravel_index(flat, diff.shape))
            scale = max(1.0, float(np.abs(P).max()))
        if worst > sym_tol * scale:
            i, j = index
            _fail(NotSymmetricError, f"QP.P is not symmetric: P[{i}, {j}] - P[{j}, {i}] = "
                  f"{P[i, j] - P[j, i]:.3g}. Pass the full symmetric matrix (from an upper "
                  "triangle U: P = U + U.T - diag(diag(U))), or symmetrize with (P + P.T)/2.",
                  "P", (i, j))

    def _check_psd(self) -> None:
        n = self.n
        if sp.issparse(self.P) and n > DENSE_CONVEXITY_LIMIT:
            self._check_psd_sparse()
            return
        P = self.P.toarray() if sp.issparse(self.P) else self.P
        scale = max(1.0, float(np.abs(P).max()))
        try:
            np.linalg.cholesky(P + (1e-10 * scale) * np.eye(n))
            return
        except np.linalg.LinAlgError:
            pass
        eigval, eigvec = np.linalg.eigh(P)
        if eigval[0] >= -1e-9 * scale:
            return
        i = int(np.argmax(np.abs(eigvec[:, 0])))
        _fail(NotConvexError, f"QP.P is not positive semidefinite: its smallest eigenvalue "
              f"is {eigval[0]:.3g}, with the eigenvector largest at x[{i}], so the QP is not "
              "convex. Fix the cost (e.g. add weight on that variable), or pass "
              "check_convexity=False if you know better.", "P", (i,))

    def _check_psd_sparse(self) -> None:
        """The convexity test of a large sparse ``P``: the inertia of ``P + eps I`` from a
        sparse symmetric factorization (Sylvester's law: with diagonal pivots only,
        ``P + eps I = L D L'`` up to a symmetric permutation, and the signs of ``D`` are
        the signs of its eigenvalues)."""
        P = sp.csc_matrix(self.P)
        scale = max(1.0, float(abs(P).max()))
        shifted = (P + (1e-10 * scale) * sp.identity(self.n, format="csc")).tocsc()
        try:
            lu = spla.splu(shifted, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            symmetric = np.array_equal(lu.perm_r, lu.perm_c)
            pivots = lu.U.diagonal()
        except RuntimeError:  # exactly singular: P has an eigenvalue -1e-10 scale
            symmetric, pivots = True, np.array([-1.0])
        if symmetric and (pivots > 0).all():
            return
        if not symmetric:  # an off-diagonal pivot: the signs say nothing; ask Lanczos
            lam = float(spla.eigsh(P, k=1, which="SA", return_eigenvectors=False,
                                   tol=1e-8, maxiter=20 * self.n)[0])
            if lam >= -1e-9 * scale:
                return
        _fail(NotConvexError, "QP.P is not positive semidefinite (a sparse factorization of "
              "P + 1e-10 max|P| I has a negative pivot), so the QP is not convex. Fix the "
              "cost, or pass check_convexity=False if you know better.", "P")

    def _check_shapes(self) -> None:
        """Every field has the shape the others imply, and is a float64 array (checked
        even when the values are not, ``validate=False``: compiled kernels read exactly
        these lengths)."""
        def bad(field: str, what: str) -> None:
            _fail(ShapeError, f"QP.{field} {what} (a QP made with validate=False must "
                  "still have consistent float64 arrays).", field)

        q = self.q
        if not (isinstance(q, np.ndarray) and q.ndim == 1 and q.dtype == np.float64):
            bad("q", "must be a 1-D float64 array")
        n = q.shape[0]
        if n == 0:
            bad("q", "is empty: a QP needs at least one variable")
        if self.P is None or self.P.shape != (n, n):
            bad("P", f"must have shape ({n}, {n})")
        for M, v, mn, vn in ((self.G, self.h, "G", "h"), (self.A, self.b, "A", "b")):
            if (M is None) != (v is None):
                bad(vn if v is None else mn, f"is missing while QP.{mn if v is None else vn} "
                    "is given")
            if M is not None:
                if M.ndim != 2 or M.shape[1] != n:
                    bad(mn, f"must have {n} columns")
                if not (isinstance(v, np.ndarray) and v.shape == (M.shape[0],)
                        and v.dtype == np.float64):
                    bad(vn, f"must be a float64 vector of length {M.shape[0]}")
        for name in ("lb", "ub"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, np.ndarray) and v.shape == (n,)
                                      and v.dtype == np.float64):
                bad(name, f"must be a float64 vector of length {n}")
        for name in ("P", "G", "A"):
            M = getattr(self, name)
            if isinstance(M, np.ndarray) and M.dtype != np.float64:
                bad(name, "must be a float64 array")

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.q.shape[0]

    @property
    def m_ineq(self) -> int:
        """Number of rows of ``G``."""
        return 0 if self.G is None else self.G.shape[0]

    @property
    def m_eq(self) -> int:
        """Number of rows of ``A``."""
        return 0 if self.A is None else self.A.shape[0]

    @property
    def is_sparse(self) -> bool:
        """Whether any matrix field is a scipy sparse matrix."""
        return self.structure()[-1]

    def structure(self) -> tuple:
        """What a solver workspace depends on: sizes, which blocks exist, sparsity."""
        if self._structure is None:
            self._check_shapes()
            sparse = any(sp.issparse(M) for M in (self.P, self.G, self.A) if M is not None)
            self._structure = (self.n, self.m_ineq, self.m_eq, self.lb is not None,
                               self.ub is not None, sparse)
        return self._structure

    def copy(self) -> QP:
        """A deep copy (arrays copied), e.g. to keep a buffer-backed QP beyond its step."""
        def cp(a: Any) -> Any:
            return None if a is None else a.copy()

        return QP(*(cp(getattr(self, f)) for f in _FIELDS), validate=False)

    def lower_bounds(self) -> np.ndarray:
        """``lb`` with absent bounds as ``-inf`` (a new array when ``lb`` is None)."""
        return np.full(self.n, -np.inf) if self.lb is None else self.lb

    def upper_bounds(self) -> np.ndarray:
        """``ub`` with absent bounds as ``+inf`` (a new array when ``ub`` is None)."""
        return np.full(self.n, np.inf) if self.ub is None else self.ub

    def dense(self) -> QP:
        """This QP with every matrix as a dense array (self when already dense)."""
        if not self.is_sparse:
            return self
        return QP(*(_dense(getattr(self, f)) for f in _FIELDS), validate=False)

    def trivially_infeasible(self) -> str | None:
        """Name the first constraint that no ``x`` satisfies (``h[i] = -inf`` and the
        like), or return None. Such rows are legal data but no back-end should see them."""
        args = self._dense_kernel_args()
        if args is not None:
            field, i = kkt.first_impossible(args[3], args[6], args[7])
            if field < 0:
                return None
            return f"QP.{('h', 'lb', 'ub')[field]}[{i}] = {('-inf', 'inf', '-inf')[field]}"
        checks = (("h", self.h, -np.inf), ("lb", self.lb, np.inf), ("ub", self.ub, -np.inf))
        for field, vec, bad in checks:
            if vec is not None:
                hit = np.flatnonzero(vec == bad)
                if hit.size:
                    return f"QP.{field}[{int(hit[0])}] = {bad}"
        return None

    def _dense_kernel_args(self) -> tuple | None:
        """(P, q, G, h, A, b, lb, ub) with empty blocks and full bounds, for the compiled
        kernels; None for sparse QPs or without numba. Computed once per QP."""
        if self._kernel_args is None:
            if not HAVE_NUMBA or self.is_sparse:  # is_sparse checks the shapes first
                return None
            n = self.n
            empty_rows, empty = np.zeros((0, n)), np.zeros(0)
            self._kernel_args = (
                self.P, self.q,
                self.G if self.G is not None else empty_rows,
                self.h if self.h is not None else empty,
                self.A if self.A is not None else empty_rows,
                self.b if self.b is not None else empty,
                self.lower_bounds(), self.upper_bounds(),
            )
        return self._kernel_args

    def __repr__(self) -> str:
        kind = "sparse" if self.is_sparse else "dense"
        nb = 0 if self.lb is None and self.ub is None else self.n
        return (f"QP(n={self.n}, m_ineq={self.m_ineq}, m_eq={self.m_eq}, bounds={nb}, "
                f"{kind})")

    # ------------------------------------------------------------------ evaluation
    def objective(self, x: Any) -> float:
        """Cost ``1/2 x'Px + q'x`` at ``x``."""
        x = np.asarray(x, dtype=np.float64)
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    def residuals(
        self,
        x: Any,
        y: Any = None,
        z: Any = None,
        z_box: Any = None,
    ) -> Residuals:
        """KKT residuals of ``(x, y, z, z_box)`` (see the module docstring).

        Missing, misshapen, complex or non-finite multipliers for constraints that exist
        make the dual residual, the gap and the sign measure infinite; a missing,
        complex or non-finite ``x`` makes all four infinite: such a point certifies
        nothing (docs/formulation.md §4.3).

        Parameters
        ----------
        x : (n,) array_like
            Primal point.
        y : (m_eq,) array_like, optional
            Multipliers of ``A x = b``.
        z : (m_ineq,) array_like, optional
            Multipliers of ``G x <= h`` (nonnegative at a KKT point).
        z_box : (n,) array_like, optional
            Multipliers of the bounds (negative at active lower bounds).

        Returns
        -------
        Residuals
        """
        return self.check(x, y, z, z_box)[0]

    def check(
        self,
        x: Any,
        y: Any = None,
        z: Any = None,
        z_box: Any = None,
    ) -> tuple[Residuals, float]:
        """:meth:`residuals` and :meth:`objective` in one pass.

        Dense QPs use a compiled kernel (:mod:`nmpc_vpc.kkt`) that performs the
        same arithmetic as the numpy reference in well under a microsecond.
        Returns ``(residuals, objective)``; the objective is NaN without a valid ``x``.
        """
        if x is None or np.iscomplexobj(x):  # a complex point certifies nothing
            return Residuals.unavailable(), math.nan
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n,):
            return Residuals.unavailable(), math.nan
        args = self._dense_kernel_args()
        if args is None:
            if not np.isfinite(x).all():
                return Residuals.unavailable(), math.nan
            return self._residuals_numpy(x, y, z, z_box), self.objective(x)
        # Missing or misshapen multipliers cannot certify anything; the kernel does not
        # bounds-check, so every array handed to it has exactly its block's length.
        y = _multipliers(y, self.m_eq)
        z = _multipliers(z, self.m_ineq)
        has_bounds = self.lb is not None or self.ub is not None
        z_box = _multipliers(z_box, self.n if has_bounds else 0)
        missing = ((self.m_eq and y is None) or (self.m_ineq and z is None)
                   or (has_bounds and z_box is None))
        primal, dual, gap, sign, obj, *scales = kkt.dense_kkt(
            *args, x,
            np.zeros(self.m_eq) if y is None else y,
            np.zeros(self.m_ineq) if z is None else z,
            np.zeros(self.n) if z_box is None else z_box)
        if missing:  # without them optimality cannot be certified
            return Residuals(primal, math.inf, math.inf, math.inf, scales[0]), obj
        return Residuals(primal, dual, gap, sign, *scales), obj

    def residuals_reference(
        self,
        x: Any,
        y: Any = None,
        z: Any = None,
        z_box: Any = None,
    ) -> Residuals:
        """The numpy reference implementation of :meth:`residuals`.

        The formulas of the module docstring in plain numpy, for any matrix type: what
        :meth:`residuals` computes for sparse QPs (or without numba), and what the
        compiled kernel it uses for dense ones must agree with. Takes the same arguments
        as :meth:`residuals`; a missing, misshapen or non-finite ``x`` gives
        :meth:`Residuals.unavailable`.
        """
        if x is None or np.iscomplexobj(x):
            return Residuals.unavailable()
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n,) or not np.isfinite(x).all():
            return Residuals.unavailable()
        return self._residuals_numpy(x, y, z, z_box)

    def _residuals_numpy(self, x: np.ndarray, y: Any, z: Any, z_box: Any) -> Residuals:
        """The reference implementation of :meth:`residuals` (numpy, any matrix type):
        the definitions of §4.3 and the scales of §4.4, term by term."""
        y = _multipliers(y, self.m_eq)
        z = _multipliers(z, self.m_ineq)
        bounded = self.lb is not None or self.ub is not None
        z_box = _multipliers(z_box, self.n if bounded else 0)
        floor = kkt.SCALE_FLOOR

        def norm(v: np.ndarray) -> float:  # the largest magnitude of a vector
            return float(np.max(np.abs(v), initial=0.0))

        def mag(M: Matrix) -> float:  # the largest entry of a matrix
            return float(abs(M).max()) if M.shape[0] * M.shape[1] else 0.0

        Px = self.P @ x
        grad = Px + self.q
        terms = {"xPx": float(x @ Px), "qx": float(self.q @ x)}
        duals_ok = True
        sign = 0.0
        primal, primal_n = 0.0, 0.0  # the largest violation; the largest relative to its block
        s_dual = [norm(Px), norm(self.q)]
        cost = max(mag(self.P), norm(self.q))

        def violated(viol: float, *scales: float) -> None:
            nonlocal primal, primal_n
            if viol > 0.0:
                primal = max(primal, viol)
                primal_n = max(primal_n, viol / max(*scales))

        if self.G is not None:
            Gx, hf = self.G @ x, self.h[np.isfinite(self.h)]
            violated(float(np.max(Gx - self.h, initial=0.0)), norm(Gx), norm(hf),
                     min(1.0, max(mag(self.G), norm(hf)) / floor))
            if z is None:
                duals_ok = False
            else:
                Gz = self.G.T @ z
                grad = grad + Gz
                s_dual.append(norm(Gz))
                terms["hz"] = _finite_dot(self.h, z)
                # z >= 0, and z = 0 on rows with h = +inf (they can never be active).
                sign = max(sign, float(np.max(-z, initial=0.0)),
                           float(np.max(np.abs(z[np.isinf(self.h)]), initial=0.0)))
        if self.A is not None:
            Ax = self.A @ x
            violated(float(np.max(np.abs(Ax - self.b))), norm(Ax), norm(self.b),
                     min(1.0, max(mag(self.A), norm(self.b)) / floor))
            if y is None:
                duals_ok = False
            else:
                Ay = self.A.T @ y
                grad = grad + Ay
                s_dual.append(norm(Ay))
                terms["by"] = float(self.b @ y)
        lb, ub = self.lower_bounds(), self.upper_bounds()
        if bounded:
            fb = np.concatenate([lb[np.isfinite(lb)], ub[np.isfinite(ub)]])
            violated(float(max(np.max(lb - x), np.max(x - ub))), norm(x), norm(fb),
                     min(1.0, norm(fb) / floor))
            if z_box is None:
                duals_ok = False
            else:
                grad = grad + z_box
                s_dual.append(norm(z_box))
                neg, pos = np.minimum(z_box, 0.0), np.maximum(z_box, 0.0)
                terms["lbz"], terms["ubz"] = _finite_dot(lb, neg), _finite_dot(ub, pos)
                # A multiplier pushing against an absent bound has the wrong sign.
                sign = max(sign, float(np.max(-neg[np.isinf(lb)], initial=0.0)),
                           float(np.max(pos[np.isinf(ub)], initial=0.0)))
        s_primal = primal / primal_n if primal_n > 0.0 else 1.0
        if not duals_ok:
            return Residuals(primal, math.inf, math.inf, math.inf, s_primal)
        dual = float(np.max(np.abs(grad), initial=0.0))
        gap = sum(terms.values())
        if not (math.isfinite(dual) and math.isfinite(gap)):
            return Residuals(primal, math.inf, math.inf, math.inf, s_primal)
        cost_floor = min(1.0, cost / floor)
        s_gap = max(*(abs(t) for t in terms.values()), cost_floor)
        s_sign = max(norm(z) if z is not None else 0.0,
                     norm(z_box) if z_box is not None else 0.0, cost_floor)
        return Residuals(primal, dual, abs(gap), sign, s_primal, max(*s_dual, cost_floor),
                         s_gap, s_sign)

    # ------------------------------------------------------------------ conversion and I/O
    def to_qpsolvers(self) -> qpsolvers.Problem:
        """This QP as a :class:`qpsolvers.Problem` (arrays shared, not copied)."""
        import qpsolvers

        return qpsolvers.Problem(self.P, self.q, self.G, self.h, self.A, self.b, self.lb,
                                 self.ub)

    @classmethod
    def from_qpsolvers(cls, problem: qpsolvers.Problem, **kwargs: Any) -> QP:
        """Build (and validate) a QP from a :class:`qpsolvers.Problem`."""
        return cls(*(getattr(problem, f) for f in _FIELDS), **kwargs)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the QP as an ``.npz`` file in qpsolvers' layout.

        Absent fields are stored as 0-d object arrays, as ``qpsolvers.Problem.save``
        does, so that ``qpsolvers.Problem.load`` (and qpbenchmark) read the file and see
        them as None. Sparse matrices are stored dense. Returns the path written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {f: (_dense(getattr(self, f)) if getattr(self, f) is not None
                      else np.array(None)) for f in _FIELDS}
        np.savez(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, **kwargs: Any) -> QP:
        """Read a QP from an ``.npz`` file written by :meth:`save` or by qpsolvers.

        Nothing is unpickled (a file from elsewhere cannot run code) and nothing is
        allocated before the header of each array has been checked against the size of
        its data: a 0-d object array is qpsolvers' way of writing an absent field and
        reads as None; an object array of any other shape is refused. The loaded data
        are validated (``**kwargs`` go to :class:`QP`).

        Raises
        ------
        FileFormatError
            The file is missing, a folder, not an ``.npz`` archive, truncated or corrupt,
            lacks ``P`` or ``q``, or holds an object array or a non-numeric array.
        QPValidationError
            The data do not make a valid QP (the message starts with the file's name).
        """
        fields: dict[str, Any] = read_npz(
            path, "a QP file", dict.fromkeys(_FIELDS, REAL_KINDS),
            "write one with QP.save, qpsolvers.Problem.save or 'nmpc-vpc export-qps'")
        missing = [f for f in ("P", "q") if fields.get(f) is None]
        if missing:
            raise FileFormatError(
                f"{path}: no array {' and no array '.join(missing)}: a QP file holds at least "
                "P and q in qpsolvers' layout (write one with QP.save or "
                "qpsolvers.Problem.save).", path, missing[0])
        try:
            return cls(**{f: fields.get(f) for f in _FIELDS}, **kwargs)
        except QPValidationError as exc:
            raise type(exc)(f"{path}: {exc}", exc.field, exc.index) from None


def _multipliers(v: Any, size: int) -> np.ndarray | None:
    """``v`` as a float vector of length ``size``, or None if absent, misshapen or complex
    (none of which certifies anything)."""
    if v is None or size == 0 or np.iscomplexobj(v):
        return None
    v = np.asarray(v, dtype=np.float64)
    return v if v.shape == (size,) else None


def _dense(M: Any) -> Any:
    return M.toarray() if sp.issparse(M) else M


def _finite_dot(bound: np.ndarray, mult: np.ndarray) -> float:
    """``bound' mult`` over the finite entries of ``bound``.

    Multipliers of infinite bounds are measured by ``Residuals.dual_sign`` instead, so
    that a solver's 1e-17 on a free row neither poisons the gap with inf nor passes unseen.
    """
    finite = np.isfinite(bound)
    if finite.all():
        return float(bound @ mult)
    return float(bound[finite] @ mult[finite])
