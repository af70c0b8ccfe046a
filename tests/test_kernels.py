"""The compiled KKT kernel computes exactly what the numpy reference computes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import jit
from nmpc_vpc.testing import paper_qp, random_qp

pytestmark = pytest.mark.skipif(not jit.HAVE_NUMBA, reason="numba unavailable")


def random_point(rng, qp):
    x = rng.standard_normal(qp.n)
    y = rng.standard_normal(qp.m_eq) if qp.m_eq else None
    z = np.abs(rng.standard_normal(qp.m_ineq)) * (rng.random(qp.m_ineq) < 0.5) if qp.m_ineq \
        else None
    if z is not None and rng.random() < 0.3:
        z[0] = -0.1  # a sign error
    zb = rng.standard_normal(qp.n) * (rng.random(qp.n) < 0.5) \
        if qp.lb is not None or qp.ub is not None else None
    return x, y, z, zb


@pytest.mark.parametrize("seed", range(40))
def test_kernel_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    qp = random_qp(seed, n=int(rng.integers(1, 9)), m_ineq=int(rng.integers(0, 12)),
                   m_eq=int(rng.integers(0, 2)), bounds=bool(rng.random() < 0.7),
                   infinite_fraction=0.3)
    x, y, z, zb = random_point(rng, qp)
    fast, obj = qp.check(x, y, z, zb)
    ref = qp.residuals_reference(x, y, z, zb)
    for a, b in zip((fast.primal, fast.dual, fast.gap, fast.dual_sign),
                    (ref.primal, ref.dual, ref.gap, ref.dual_sign), strict=True):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12)
    assert obj == pytest.approx(qp.objective(x), rel=1e-12, abs=1e-12)


def test_missing_or_misshapen_multipliers_give_inf_on_both_paths():
    qp = paper_qp()
    x = np.zeros(4)
    for z, zb in [(None, np.zeros(4)), (np.zeros(25), np.zeros(4)), (np.zeros(26), None)]:
        fast = qp.check(x, None, z, zb)[0]
        ref = qp.residuals_reference(x, None, z, zb)
        assert np.isinf(fast.dual) and np.isinf(ref.dual)
        assert fast.primal == ref.primal


def test_reference_residuals_take_what_residuals_takes():
    qp = paper_qp()
    for x in (None, np.zeros(3), [np.nan, 0.0, 0.0, 0.0]):
        assert qp.residuals_reference(x) == nv.Residuals.unavailable() == qp.residuals(x)
    x = [0.01, -0.02, 0.0, 0.0]  # a list, no multipliers: primal only
    ref = qp.residuals_reference(x)
    assert ref == qp.residuals(x) and np.isfinite(ref.primal) and np.isinf(ref.dual)


def test_trivially_infeasible_same_on_both_paths():
    qp = nv.QP(np.eye(2), np.zeros(2), G=[[1.0, 0.0]], h=[np.inf], lb=[0.0, np.inf],
               ub=[1.0, np.inf])
    assert qp.trivially_infeasible() == "QP.lb[1] = inf"
    assert qp.dense().trivially_infeasible() == "QP.lb[1] = inf"


def _python(script: str, env: dict) -> subprocess.CompletedProcess:
    """``script`` run by a fresh interpreter with the environment ``env``, warnings on."""
    return subprocess.run([sys.executable, "-c", "import warnings\n"
                           "warnings.simplefilter('always')\n" + script], env=env,
                          capture_output=True, text=True, timeout=600)


def test_a_damaged_numba_cache_is_recompiled(tmp_path):
    """Numba reads its cache with pickle: a truncated index or data file once crashed."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    script = ("import nmpc_vpc as nv, nmpc_vpc.testing as T\n"
              "print(nv.solve(T.paper_qp(), 'daqp').status.value)\n")
    first = _python(script, env)
    assert first.returncode == 0 and first.stdout.strip() == "solved", first.stderr
    damaged = [p for p in tmp_path.rglob("*kkt*") if p.suffix in (".nbi", ".nbc")]
    assert damaged
    for p in damaged:
        p.write_bytes(p.read_bytes()[:20])
    again = _python(script, env)
    assert again.returncode == 0 and again.stdout.strip() == "solved", again.stderr
    assert "damaged" in again.stderr and "recompiling" in again.stderr


def test_a_copy_with_damaged_bytecode_is_imported_afresh(tmp_path):
    """A sized copy whose ``.pyc`` is damaged warns and loads (it once raised on every
    run until the cache was cleared); bytecode is written here, as by default."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["NMPC_VPC_CACHE"] = str(tmp_path)
    script = ("from nmpc_vpc.sized import load_copy\n"
              "copy = load_copy('VALUE = 42\\n', 'plain', 'plain', [], lambda m: None)\n"
              "print(copy.VALUE)\n")

    def run():
        return _python(script, env)

    first = run()
    assert first.returncode == 0 and first.stdout.strip() == "42", first.stderr
    pycs = list(tmp_path.rglob("plain_*.pyc"))
    assert pycs
    for p in pycs:
        p.write_bytes(p.read_bytes()[:16] + b"\x00garbage")
    again = run()
    assert again.returncode == 0 and again.stdout.strip() == "42", again.stderr
    assert "could not be loaded" in again.stderr and "recompiling" in again.stderr
    assert run().stderr == ""  # rebuilt: quiet again


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity")
                    else (os.cpu_count() or 1) < 2, reason="one core: no helper process")
def test_a_helper_compiles_a_copy_unless_this_python_and_numba_did(tmp_path, monkeypatch):
    """A copy's stamp says what compiled it: after an upgrade (another stamp) a first
    compilation may be shared with a helper again (``sized.compile_aside``)."""
    from nmpc_vpc import sized

    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path))
    copy = sized.written_copy("def noop():\n    return 0\n", "plain", "noop", [])
    assert sized.compiled_copy(copy, lambda m: None) is copy
    assert sized.compile_aside([copy], "noop", ()) is None  # compiled by this one
    stamp = Path(copy.__file__).with_suffix(".built")
    stamp.write_text("3.10.0 numba 0.57.0 cache -")
    helper = sized.compile_aside([copy], "noop", ())
    assert helper is not None
    sized.join_aside(helper)
    assert helper.returncode == 0
