"""QP generators for tests, benchmarks and examples; test doubles of solvers.

Everything here is seeded and deterministic. :func:`paper_qp` builds the paper's
condensed QP (docs/formulation.md §3.2) directly with numpy, independently of the
CasADi condensing in :mod:`nmpc_vpc.condensing`, so that each can check the other.
:func:`registered_solver` registers a test double for the length of a ``with`` block;
:func:`hostile_backend` makes one that misbehaves (fault injection).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from .qp import QP
from .solvers.base import Backend, SolverInfo
from .solvers.registry import register_solver, restore_solver, unregister_solver
from .solvers.result import RawSolution, Status, WarmStart
from .solvers.solver import DEFAULT_SOLVER, solve


@contextmanager
def registered_solver(backend_cls: type[Backend], replace: bool = False) -> Iterator[SolverInfo]:
    """Register a back-end for the length of a ``with`` block, then unregister it.

    Parameters
    ----------
    backend_cls : Backend subclass
        The back-end, registered under ``backend_cls.info.name`` (see
        :func:`nmpc_vpc.register_solver`).
    replace : bool, default False
        Allow replacing an entry of the same name (a built-in, a plug-in, ...). The
        replaced entry is restored on exit. Without it, an existing name raises
        ``ValueError`` and the registry is left as it was.

    Yields
    ------
    SolverInfo
        The registered capabilities.

    Examples
    --------
    >>> import nmpc_vpc as nv
    >>> class Echo(nv.Backend):
    ...     info = nv.SolverInfo("echo", "test double", None, None, False, True, False,
    ...                          False, False, True)
    ...     def setup(self, qp): ...
    ...     def solve(self, warm): ...
    >>> with registered_solver(Echo):
    ...     "echo" in nv.available_solvers()
    True
    >>> "echo" in nv.available_solvers()
    False
    """
    name = getattr(getattr(backend_cls, "info", None), "name", None)
    replaced = unregister_solver(name) if replace and isinstance(name, str) else None
    try:
        info = register_solver(backend_cls)
    except BaseException:
        if replaced is not None:
            restore_solver(replaced)
        raise
    try:
        yield info
    finally:
        unregister_solver(info.name)
        if replaced is not None:
            restore_solver(replaced)


def _spd(rng: np.random.Generator, n: int, cond: float) -> np.ndarray:
    """Symmetric positive definite matrix with condition number ``cond``.

    Eigenvalues span ``[cond^-1/2, cond^1/2]`` so that objectives stay O(1)-O(100) and an
    absolute tolerance of 1e-7 remains meaningful.
    """
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    half = 0.5 * np.log10(cond)
    eig = np.logspace(-half, half, n) if n > 1 else np.ones(1)
    P = (Q * eig) @ Q.T
    return 0.5 * (P + P.T)


def random_qp(
    rng: np.random.Generator | int,
    n: int = 10,
    m_ineq: int = 15,
    m_eq: int = 0,
    cond: float = 10.0,
    bounds: bool = True,
    infinite_fraction: float = 0.0,
) -> QP:
    """A feasible, strictly convex random QP with some constraints active.

    Parameters
    ----------
    rng : Generator or int
        Random generator or seed.
    n, m_ineq, m_eq : int
        Variables, inequality rows, equality rows (``m_eq < n``).
    cond : float
        Condition number of ``P``.
    bounds : bool
        Add bounds ``lb <= x <= ub``.
    infinite_fraction : float
        Fraction of bound and ``h`` entries set to +-inf (absent).

    Notes
    -----
    A point ``x0`` is drawn first and the constraints are built to hold there with
    random slack (half of the rows tight, half loose), so the problem is feasible; the
    linear cost pulls the optimum against a random subset of them.
    """
    rng = np.random.default_rng(rng)
    P = _spd(rng, n, cond)
    x0 = rng.uniform(-1.0, 1.0, n)
    q = -P @ (x0 + 2.0 * rng.standard_normal(n))  # unconstrained optimum far from x0
    G = h = A = b = lb = ub = None
    if m_ineq:
        G = rng.standard_normal((m_ineq, n))
        slack = np.where(rng.random(m_ineq) < 0.5, 0.0, rng.uniform(0.1, 2.0, m_ineq))
        h = G @ x0 + slack
        h[rng.random(m_ineq) < infinite_fraction] = np.inf
    if m_eq:
        A = rng.standard_normal((m_eq, n))
        b = A @ x0
    if bounds:
        lb = x0 - rng.uniform(0.0, 1.5, n)
        ub = x0 + rng.uniform(0.0, 1.5, n)
        lb[rng.random(n) < infinite_fraction] = -np.inf
        ub[rng.random(n) < infinite_fraction] = np.inf
    return QP(P, q, G, h, A, b, lb, ub)


def infeasible_qp(n: int = 3) -> QP:
    """``x_0 <= -1`` and ``x_0 >= 1``: primal infeasible."""
    G = np.zeros((2, n))
    G[0, 0], G[1, 0] = 1.0, -1.0
    return QP(np.eye(n), np.ones(n), G, np.array([-1.0, -1.0]))


def unbounded_qp(n: int = 3) -> QP:
    """A PSD cost with a free descent direction along ``x_0``: dual infeasible."""
    P = np.eye(n)
    P[0, 0] = 0.0
    q = np.zeros(n)
    q[0] = -1.0
    return QP(P, q, np.eye(n)[1:], np.ones(n - 1))


def paper_qp(
    x_e: np.ndarray | None = None,
    u_e_prev: np.ndarray | None = None,
    v_r: float = 0.2,
    omega_r: float = 0.2,
    N: int = 3,
    Nu: int = 2,
    T: float = 0.1,
    eta1: float = 3.0,
    eta2: float = 1.0,
    u_max: tuple[float, float] = (0.3, 0.6),
    du_max: tuple[float, float] = (0.03, 0.06),
    x_max: float = 1.0,
) -> QP:
    """The paper's condensed QP, eqs. (18)-(26), as §3.2 reconstructs it.

    Parameters
    ----------
    x_e : (3,) array, optional
        Error state ``X_e(j-1)`` the lag-one prediction starts from (default
        ``(0.05, -0.03, 0.02)``).
    u_e_prev : (2,) array, optional
        Previous error input ``u_e(j-1)`` (default ``(0.01, -0.02)``).
    v_r, omega_r : float
        Reference velocities.
    N, Nu : int
        Prediction and control horizons; 4 Nu + 6 N rows, 2 Nu variables.
    T : float
        Sampling period.
    eta1, eta2 : float
        Weights ``Q = eta1 I``, ``R = eta2 I``.
    u_max, du_max, x_max : bounds
        ``|u_e| <= u_max``, ``|Du_e| <= du_max``, ``|X_e| <= x_max`` (the defaults of
        docs/formulation.md §3.2).
    """
    x_e = np.array([0.05, -0.03, 0.02]) if x_e is None else np.asarray(x_e, dtype=float)
    u_prev = np.array([0.01, -0.02]) if u_e_prev is None else np.asarray(u_e_prev, float)
    psi2 = T * np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])  # eq. (14)

    def psi1(X: np.ndarray) -> np.ndarray:  # eq. (13)
        return X + T * np.array([omega_r * X[1], -omega_r * X[0] + v_r * X[2], 0.0])

    H = np.zeros((3 * N, 2 * Nu))  # eq. (18): psi2 in block columns 1..min(i, Nu)
    for i in range(N):
        for k in range(min(i + 1, Nu)):
            H[3 * i:3 * i + 3, 2 * k:2 * k + 2] = psi2
    nu = np.zeros(3 * N)  # nu1hat + nu2hat, the free response of the lag-one model
    X = x_e.copy()
    for i in range(N):
        nu[3 * i:3 * i + 3] = psi1(X) + psi2 @ u_prev
        X = nu[3 * i:3 * i + 3]
    Q, R = eta1 * np.eye(3 * N), eta2 * np.eye(2 * Nu)
    M = 2.0 * (H.T @ Q @ H + R)  # eq. (26)
    c = 2.0 * H.T @ Q @ nu
    Ihat = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(2))
    ubar = np.tile(u_prev, Nu)
    umax, xmax = np.tile(u_max, Nu), np.full(3 * N, x_max)
    E = np.vstack([Ihat, -Ihat, H, -H])
    r = np.concatenate([umax - ubar, umax + ubar, xmax - nu, xmax + nu])
    dumax = np.tile(du_max, Nu)
    return QP(M, c, E, r, lb=-dumax, ub=dumax)


def paper_qp_sequence(count: int, seed: int = 0, **kwargs) -> list[QP]:
    """Related paper QPs, as met along a closed loop (slowly drifting error state)."""
    rng = np.random.default_rng(seed)
    x_e = np.array([0.2, 0.0, 0.0])
    u = np.zeros(2)
    out = []
    for _ in range(count):
        out.append(paper_qp(x_e, u, **kwargs))
        x_e = 0.97 * x_e + 0.01 * rng.standard_normal(3)
        u = np.clip(u + 0.01 * rng.standard_normal(2), -0.2, 0.2)
    return out


#: The ways :func:`hostile_backend` can misbehave.
HOSTILE_BEHAVIOURS = ("raises", "returns_none", "nan_x", "wrong_x", "nan_duals",
                      "nan_bound_duals", "complex_x", "slow", "claims_infeasible")


def hostile_backend(behaviour: str, *, delay: float = 0.05) -> type[Backend]:
    """A back-end that misbehaves in one way, for fault-injection tests.

    Each claims success (except the first two and the last), so that only our
    own check stands between it and the plant: a closed loop driven by any of them must
    fall back on every step and never send a non-finite, complex or out-of-bounds input.

    Parameters
    ----------
    behaviour : str
        One of :data:`HOSTILE_BEHAVIOURS`: raise in ``solve``; return None; return NaN
        in ``x``; return a wrong ``x`` (zeros, with zero multipliers); return NaN
        multipliers of the rows / of the bounds at the true solution; return a complex
        ``x``; return the true solution after sleeping ``delay`` seconds (with
        ``time_limit < delay`` it is late); claim primal infeasibility of a feasible
        problem.
    delay : float
        Seconds ``"slow"`` sleeps.

    Returns
    -------
    type
        A :class:`~nmpc_vpc.Backend` subclass registered nowhere, named
        ``hostile-<behaviour>`` (register it with :func:`registered_solver`).
    """
    if behaviour not in HOSTILE_BEHAVIOURS:
        raise ValueError(f"behaviour {behaviour!r}: use one of {', '.join(HOSTILE_BEHAVIOURS)}")

    class Hostile(Backend):
        info = SolverInfo(f"hostile-{behaviour}", "test double", None, None, False, True,
                          False, False, True, True, description=f"misbehaves: {behaviour}")

        def setup(self, qp: QP) -> None:
            self.qp = qp

        def solve(self, warm: WarmStart | None) -> RawSolution:
            qp = self.qp
            if behaviour == "raises":
                raise RuntimeError("hostile back-end")
            if behaviour == "returns_none":
                return None  # type: ignore[return-value]
            if behaviour == "claims_infeasible":
                return RawSolution(None, None, None, None, Status.PRIMAL_INFEASIBLE,
                                   "hostile: claims infeasibility")
            true = solve(qp.copy(), DEFAULT_SOLVER)
            x, z, zb = true.x, true.z, true.z_box
            if true.x is None:
                x, z, zb = np.zeros(qp.n), np.zeros(qp.m_ineq), np.zeros(qp.n)
            if behaviour == "nan_x":
                x = np.full(qp.n, np.nan)
            elif behaviour == "wrong_x":
                x, z, zb = np.zeros(qp.n), np.zeros(qp.m_ineq), np.zeros(qp.n)
            elif behaviour == "nan_duals":
                z = np.full(qp.m_ineq, np.nan)
            elif behaviour == "nan_bound_duals":
                zb = np.full(qp.n, np.nan)
            elif behaviour == "complex_x":
                x = x + 1j
            elif behaviour == "slow":
                time.sleep(delay)
            return RawSolution(x, None, z if qp.m_ineq else None,
                               zb if qp.lb is not None or qp.ub is not None else None,
                               Status.SOLVED, "hostile: claims success")

    Hostile.__name__ = Hostile.__qualname__ = f"Hostile_{behaviour}"
    return Hostile
