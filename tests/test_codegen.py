"""The compiled build functions compute exactly what the SX virtual machine computes."""

from __future__ import annotations

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import codegen

pytestmark = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler")


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.mark.parametrize("formulation", ["paper", "ltv", "rti"])
def test_jit_equals_virtual_machine(formulation):
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    kw = dict(formulation=formulation, **sc.controller)
    a = nv.NMPC(sc.model, sc.reference, codegen="jit", **kw)
    b = nv.NMPC(sc.model, sc.reference, codegen="buffer", **kw)
    assert a.condensed.codegen == "jit" and b.condensed.codegen == "buffer"
    x = sc.x0.copy()
    for k in range(20):
        ua, _ = a.step(x, 0.1 * k)
        ub, _ = b.step(x, 0.1 * k)
        qa, qb = a.last_qp, b.last_qp
        for f in ("P", "q", "G", "h"):
            np.testing.assert_allclose(getattr(qa, f), getattr(qb, f), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(ua, ub, atol=1e-12)
        x = sc.model.exact_step(x, ua, 0.1)


def test_compiled_library_is_cached_on_disk():
    sc = nv.scenarios.paper_circle()
    nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", **sc.controller)
    libs = list(codegen.cache_dir().glob("*.so"))
    assert libs
    mtimes = {p: p.stat().st_mtime_ns for p in libs}
    from nmpc_vpc import controller

    controller._CONDENSED_CACHE.clear()  # force a rebuild: it must load, not recompile
    nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", **sc.controller)
    assert {p: p.stat().st_mtime_ns for p in libs} == mtimes


def test_default_codegen_is_auto(monkeypatch):
    monkeypatch.delenv("NMPC_VPC_CODEGEN", raising=False)
    sc = nv.scenarios.paper_circle()
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", **sc.controller)
    assert ctrl.condensed.codegen == "jit"  # a compiler is available (skip otherwise)


def test_missing_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(codegen, "compiler", lambda: None)
    from nmpc_vpc import condensing, controller

    monkeypatch.setattr(condensing, "compiler", lambda: None)
    controller._CONDENSED_CACHE.clear()
    sc = nv.scenarios.paper_circle()
    with pytest.raises(nv.ModelError, match="C compiler"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", R=2.0)
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="auto", R=2.0)
    assert ctrl.condensed.codegen == "buffer"
