"""A solver plug-in packaged as the README says: a distribution with an entry point.

The plug-in is a real distribution written into a temporary folder (its module and its
``*.dist-info`` with METADATA and entry_points.txt) and put on ``sys.path``, so that
``importlib.metadata`` finds it as it finds an installed package.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.cli import main
from nmpc_vpc.solvers import reset_plugins

#: The plug-in's module: the README's recipe (``import nmpc_vpc as nv``, a subclass of
#: ``nv.Backend``), with an ADMM that reads its options from ``self.options`` and stops
#: on our own residual test.
PLUGIN = '''
import numpy as np
import scipy.linalg

import nmpc_vpc as nv


class MyADMM(nv.Backend):
    info = nv.SolverInfo("my-admm", "ADMM", None, None, warm_start=False, duals=True,
                         detects_infeasibility=False, stateful_update=False, sparse=False,
                         dense=True, description="a test plug-in")

    def setup(self, qp):
        self.qp = qp.dense()

    def solve(self, warm):
        qp, tol = self.qp, self.options.tol
        max_iter = self.options.max_iter or 20000
        n, m, p = qp.n, qp.m_ineq, qp.m_eq
        C = np.vstack([M for M in (qp.G, qp.A, np.eye(n)) if M is not None])
        lo = np.concatenate([np.full(m, -np.inf), qp.b if p else [], qp.lower_bounds()])
        hi = np.concatenate([qp.h if m else [], qp.b if p else [], qp.upper_bounds()])
        rho, sigma, alpha = 0.1, 1e-6, 1.6
        K = scipy.linalg.cho_factor(qp.P + sigma * np.eye(n) + rho * C.T @ C)
        x, z, y = np.zeros(n), np.zeros(C.shape[0]), np.zeros(C.shape[0])
        for k in range(1, max_iter + 1):
            xt = scipy.linalg.cho_solve(K, sigma * x - qp.q + C.T @ (rho * z - y))
            zt = alpha * (C @ xt) + (1 - alpha) * z
            x = alpha * xt + (1 - alpha) * x
            z_new = np.clip(zt + y / rho, lo, hi)
            y = y + rho * (zt - z_new)
            z = z_new
            duals = (y[m:m + p] if p else None, y[:m] if m else None, y[m + p:])
            if k % 10 == 0 and self.qp.check(x, *duals)[0].meets(tol):
                return nv.RawSolution(x, *duals, nv.Status.SOLVED, "converged", iterations=k)
        return nv.RawSolution(x, *duals, nv.Status.MAX_ITER, "iteration limit",
                              iterations=max_iter)
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """The distribution ``myadmm 0.3.1`` on sys.path, its entry point ``my-admm``."""
    (tmp_path / "myadmm.py").write_text(PLUGIN)
    info = tmp_path / "myadmm-0.3.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myadmm\nVersion: 0.3.1\n")
    (info / "entry_points.txt").write_text("[nmpc_vpc.solvers]\nmy-admm = myadmm:MyADMM\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_plugins()
    yield tmp_path
    reset_plugins()
    sys.modules.pop("myadmm", None)


def small_qp() -> nv.QP:
    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    return nv.QP(P, [1.0, 1.0], G=[[1.0, 1.0]], h=[0.5], A=[[1.0, -1.0]], b=[0.1],
                 lb=[-1.0, -1.0], ub=[0.3, 1.0])


def test_the_plugin_is_listed_and_solves_without_a_warning(plugin):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert "my-admm" in nv.available_solvers()
        res = nv.solve(small_qp(), "my-admm", tol=1e-7)
    assert res.status == nv.Status.SOLVED, res
    np.testing.assert_allclose(res.x, nv.solve(small_qp(), "daqp").x, atol=1e-5)
    assert nv.solver_info("my-admm").version == "0.3.1"  # its own, not nmpc-vpc's


def test_the_solvers_table_shows_the_plugin_and_its_version(plugin, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["solvers"]) == 0
    captured = capsys.readouterr()
    row = next(line for line in captured.out.splitlines() if line.startswith("my-admm"))
    assert "0.3.1" in row and nv.__version__ not in row.split()
    assert captured.err == ""


def test_the_options_reach_the_plugin(plugin):
    res = nv.solve(small_qp(), "my-admm", tol=1e-7, max_iter=10)
    assert res.status == nv.Status.MAX_ITER and res.iterations == 10


def test_a_fresh_process_finds_the_plugin_from_the_command_line(plugin):
    """The console script, in a fresh interpreter: no circular-import warning."""
    out = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-c", textwrap.dedent("""
            import sys
            from nmpc_vpc.cli import main
            sys.exit(main(["solvers"]))
         """)], capture_output=True, text=True, env={**_env(), "PYTHONPATH": str(plugin)})
    assert out.returncode == 0, out.stderr
    assert "my-admm" in out.stdout and out.stderr == ""


def test_a_plugin_that_builds_on_a_builtin_back_end(plugin):
    """Importing a built-in back-end (which looks up its own capabilities) loads no
    plug-ins, so a plug-in may import that back-end's module in turn."""
    (plugin / "mydaqp.py").write_text(textwrap.dedent('''
        import dataclasses

        from nmpc_vpc.solvers.daqp_backend import DAQPBackend

        class MyDAQP(DAQPBackend):
            info = dataclasses.replace(DAQPBackend.info, name="my-daqp")
    '''))
    eps = plugin / "myadmm-0.3.1.dist-info" / "entry_points.txt"
    eps.write_text(eps.read_text() + "my-daqp = mydaqp:MyDAQP\n")
    out = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-c", textwrap.dedent("""
            import nmpc_vpc.solvers.daqp_backend
            import nmpc_vpc as nv
            assert {"my-admm", "my-daqp"} <= set(nv.available_solvers())
            print(nv.solve(nv.QP([[2.0]], [-2.0]), "my-daqp").x)
         """)], capture_output=True, text=True, env={**_env(), "PYTHONPATH": str(plugin)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[1.]" and out.stderr == ""


def test_no_plugin_is_loaded_while_the_package_is_being_imported(plugin, monkeypatch):
    """Loading deferred until ``nmpc_vpc`` is whole, then done at the next lookup."""
    monkeypatch.setattr(nv.__spec__, "_initializing", True, raising=False)
    assert "my-admm" not in nv.available_solvers()
    monkeypatch.setattr(nv.__spec__, "_initializing", False)
    assert "my-admm" in nv.available_solvers()


def test_simulate_warns_when_most_qps_are_not_solved():
    sc = nv.scenarios.paper_circle(duration=1.0)
    with pytest.warns(nv.LowSuccessWarning, match=r"'vpcdnn-paper' solved 0% of the 10 QPs"):
        res = nv.simulate(sc, solver="vpcdnn-paper", formulation="paper")
    assert res.metrics.solve_success_rate == 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error", nv.LowSuccessWarning)
        nv.simulate(sc, solver="daqp", formulation="paper")


def _env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
