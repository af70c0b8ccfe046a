"""The QP type: validation, residuals, conversions and file I/O."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

import nmpc_vpc as nv
from nmpc_vpc.testing import paper_qp, random_qp


def small(**overrides):
    data = dict(P=np.eye(3), q=np.ones(3), G=np.ones((2, 3)), h=np.ones(2),
                A=np.array([[1.0, -1.0, 0.0]]), b=np.zeros(1), lb=-np.ones(3), ub=np.ones(3))
    data.update(overrides)
    return data


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("overrides", "error", "field", "fragments"),
    [
        ({"P": np.eye(4)}, nv.ShapeError, "P", ["(4, 4)", "3 entries"]),
        ({"q": np.ones((3, 1))}, nv.ShapeError, "q", ["1-D", "ravel"]),
        ({"G": np.ones((2, 4))}, nv.ShapeError, "G", ["3 columns"]),
        ({"h": np.ones(3)}, nv.ShapeError, "h", ["length 2"]),
        ({"b": None}, nv.ShapeError, "b", ["without", "both"]),
        ({"lb": np.zeros(2)}, nv.ShapeError, "lb", ["length 3"]),
        ({"P": np.diag([1.0, np.nan, 1.0])}, nv.NonFiniteError, "P", ["P[1, 1]", "nan"]),
        ({"q": np.array([0.0, np.inf, 0.0])}, nv.NonFiniteError, "q", ["q[1]", "inf"]),
        ({"G": np.array([[1.0, 1.0, 1.0], [1.0, np.inf, 0.0]])}, nv.NonFiniteError, "G",
         ["G[1, 1]"]),
        ({"A": np.array([[np.nan, 0.0, 0.0]])}, nv.NonFiniteError, "A", ["A[0, 0]"]),
        ({"b": np.array([np.inf])}, nv.NonFiniteError, "b", ["b[0]"]),
        ({"h": np.array([1.0, np.nan])}, nv.NonFiniteError, "h", ["h[1]", "never NaN"]),
        ({"lb": np.array([0.0, np.nan, 0.0])}, nv.NonFiniteError, "lb", ["lb[1]"]),
        ({"ub": np.array([np.nan, 1.0, 1.0])}, nv.NonFiniteError, "ub", ["ub[0]"]),
        ({"lb": np.array([0.0, 2.0, 0.0])}, nv.BoundsOrderError, "lb",
         ["lb[1] = 2.0", "ub[1] = 1.0", "swap"]),
        ({"P": np.triu(np.ones((3, 3)))}, nv.NotSymmetricError, "P", ["symmetric", "P[0, 1]"]),
        ({"P": np.diag([1.0, 1.0, -2.0])}, nv.NotConvexError, "P",
         ["semidefinite", "-2", "x[2]", "check_convexity=False"]),
    ],
)
def test_bad_input_names_field_index_and_fix(overrides, error, field, fragments):
    with pytest.raises(error) as info:
        nv.QP(**small(**overrides))
    assert isinstance(info.value, ValueError)
    assert info.value.field == field
    message = str(info.value)
    assert f"QP.{field}" in message
    for fragment in fragments:
        assert fragment in message


def test_infinite_bounds_and_h_are_legal():
    qp = nv.QP(**small(h=np.array([np.inf, 1.0]), lb=np.array([-np.inf, 0.0, -1.0]),
                       ub=np.array([np.inf, np.inf, 1.0])))
    assert qp.m_ineq == 2 and qp.trivially_infeasible() is None


def test_trivially_infeasible_rows_are_named():
    qp = nv.QP(**small(h=np.array([1.0, -np.inf])))
    assert qp.trivially_infeasible() == "QP.h[1] = -inf"


def test_convexity_check_can_be_turned_off():
    qp = nv.QP(**small(P=np.diag([1.0, 1.0, -2.0])), check_convexity=False)
    assert qp.n == 3


def test_psd_singular_is_accepted():
    nv.QP(np.diag([1.0, 0.0, 0.0]), np.zeros(3))


def test_sparse_fields_are_validated_and_kept_sparse():
    P = sp.csc_matrix(np.diag([1.0, 2.0, 3.0]))
    qp = nv.QP(P, np.ones(3), G=sp.csr_matrix(np.ones((1, 3))), h=[1.0])
    assert qp.is_sparse and sp.issparse(qp.G)
    bad = sp.csc_matrix(np.array([[1.0, 5.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]))
    with pytest.raises(nv.NotSymmetricError):
        nv.QP(bad, np.ones(3))
    with pytest.raises(nv.NonFiniteError, match=r"P\[2, 2\]"):
        nv.QP(sp.csc_matrix(np.diag([1.0, 1.0, np.nan])), np.ones(3))


def test_empty_constraint_blocks_are_absent():
    qp = nv.QP(np.eye(2), np.zeros(2), G=np.zeros((0, 2)), h=np.zeros(0))
    assert qp.G is None and qp.m_ineq == 0


# --------------------------------------------------------------------------- residuals
def test_residuals_zero_at_a_known_kkt_point():
    # min 1/2|x|^2 - x0 s.t. x0 <= 0.5 (active, z = 0.5), x1 = 0.2 (y = -0.2), x2 >= 0.1
    qp = nv.QP(np.eye(3), [-1.0, 0.0, 0.0], G=[[1.0, 0.0, 0.0]], h=[0.5],
               A=[[0.0, 1.0, 0.0]], b=[0.2], lb=[-np.inf, -np.inf, 0.1], ub=[np.inf] * 3)
    x = np.array([0.5, 0.2, 0.1])
    r = qp.residuals(x, y=[-0.2], z=[0.5], z_box=[0.0, 0.0, -0.1])
    assert r.max < 1e-15
    assert qp.objective(x) == pytest.approx(0.5 * (0.25 + 0.04 + 0.01) - 0.5)


def test_residuals_measure_each_violation():
    qp = nv.QP(np.eye(1), [0.0], G=[[1.0]], h=[1.0], lb=[-1.0], ub=[1.0])
    r = qp.residuals([2.0], z=[0.0], z_box=[0.0])
    assert r.primal == pytest.approx(1.0)  # violates G x <= h and ub by 1
    assert r.dual == pytest.approx(2.0)  # gradient 2, no multiplier
    r = qp.residuals([0.0], z=[-0.5], z_box=[0.5])
    assert r.dual_sign == pytest.approx(0.5)  # negative z
    assert r.gap == pytest.approx(abs(-0.5 + 0.5))


def test_inequalities_read_as_equalities_fail_the_sign_check():
    # The error of the paper's eq. (35): a stationary point of the equality-constrained
    # problem passes qpbenchmark's three residuals but has a negative multiplier.
    qp = nv.QP(np.eye(1), [-1.0], G=[[-1.0]], h=[-0.0])  # x >= 0, optimum x = 1 inactive
    r = qp.residuals([0.0], z=[-1.0])
    assert max(r.primal, r.dual, r.gap) == 0.0
    assert r.dual_sign == 1.0 and not r.meets(1e-6)


def test_missing_multipliers_cannot_certify():
    qp = nv.QP(**small())
    r = qp.residuals(np.zeros(3))
    assert np.isinf(r.dual) and not r.meets(1.0)
    assert nv.Residuals.unavailable().max == np.inf
    assert qp.residuals(np.array([np.nan, 0, 0]), [0.0], [0, 0], np.zeros(3)).primal == np.inf


def test_multipliers_on_infinite_bounds_count_as_sign_errors_not_nan():
    qp = nv.QP(np.eye(2), [1.0, 1.0], G=[[1.0, 0.0]], h=[np.inf], lb=[-np.inf, -1.0],
               ub=[np.inf, np.inf])
    x = np.array([-1.0, -1.0])
    ok = qp.residuals(x, z=[0.0], z_box=[0.0, 0.0])
    assert ok.max == 0.0
    bad = qp.residuals(x, z=[1e-3], z_box=[-1e-4, 0.0])
    assert np.isfinite(bad.gap)
    assert bad.dual_sign == pytest.approx(1e-3)


def test_residuals_match_qpsolvers_definitions():
    qp = random_qp(3, n=6, m_ineq=8, m_eq=2)
    res = nv.solve(qp, "clarabel")
    sol = qpsolvers.Solution(qp.to_qpsolvers())
    sol.x, sol.y, sol.z, sol.z_box = res.x, res.y, res.z, res.z_box
    sol.found = True
    assert res.residuals.primal == pytest.approx(sol.primal_residual(), abs=1e-15)
    assert res.residuals.dual == pytest.approx(sol.dual_residual(), abs=1e-15)
    assert res.residuals.gap == pytest.approx(sol.duality_gap(), abs=1e-15)


# --------------------------------------------------------------------------- conversion and I/O
def test_qpsolvers_round_trip():
    qp = random_qp(1, n=5, m_ineq=4, m_eq=1)
    back = nv.QP.from_qpsolvers(qp.to_qpsolvers())
    for f in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
        np.testing.assert_array_equal(getattr(back, f), getattr(qp, f))


@pytest.mark.parametrize("with_all", [True, False])
def test_save_load_and_qpsolvers_reads_our_files(tmp_path, with_all):
    qp = random_qp(2, n=4, m_ineq=3, m_eq=1 if with_all else 0, bounds=with_all)
    path = qp.save(tmp_path / "one")
    assert path.suffix == ".npz"
    ours = nv.QP.load(path)
    theirs = qpsolvers.Problem.load(str(path))
    for f in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
        a, b = getattr(ours, f), getattr(theirs, f)
        if getattr(qp, f) is None:
            assert a is None and b is None
        else:
            np.testing.assert_array_equal(a, getattr(qp, f))
            np.testing.assert_array_equal(b, getattr(qp, f))


def test_we_read_files_written_by_qpsolvers(tmp_path):
    problem = qpsolvers.Problem(np.eye(2), np.ones(2), lb=np.zeros(2), ub=np.ones(2))
    problem.save(str(tmp_path / "theirs.npz"))
    qp = nv.QP.load(tmp_path / "theirs.npz")
    assert qp.G is None and qp.A is None and qp.lb is not None


class _Boom:
    def __reduce__(self):
        import os

        return (os.system, ("touch BOOM_WAS_UNPICKLED",))


def test_loading_never_unpickles(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    np.savez(tmp_path / "evil.npz", P=np.eye(1), q=np.zeros(1),
             G=np.array([_Boom()], dtype=object), h=np.array(None))
    assert pickle.dumps(_Boom())  # the payload is real
    with pytest.raises(nv.FileFormatError, match="array 'G' is an object array"):
        nv.QP.load(tmp_path / "evil.npz")  # refused, not read as absent (tests/test_files.py)
    assert not (tmp_path / "BOOM_WAS_UNPICKLED").exists()


def test_load_validates(tmp_path):
    np.savez(tmp_path / "bad.npz", P=np.diag([1.0, -1.0]), q=np.zeros(2))
    with pytest.raises(nv.NotConvexError):
        nv.QP.load(tmp_path / "bad.npz")


def test_paper_qp_dimensions_match_spec():
    qp = paper_qp()
    assert (qp.n, qp.m_ineq) == (4, 26)  # §3.2: 4 variables, 26 rows, 8 bounds
    assert qp.lb.shape == qp.ub.shape == (4,)
