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
    nv.condensing.BUILD_CACHE.clear()  # force a rebuild: it must load, not recompile
    nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", **sc.controller)
    assert {p: p.stat().st_mtime_ns for p in libs} == mtimes


def test_default_codegen_is_auto(monkeypatch):
    monkeypatch.delenv("NMPC_VPC_CODEGEN", raising=False)
    sc = nv.scenarios.paper_circle()
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", **sc.controller)
    assert ctrl.condensed.codegen == "jit"  # a compiler is available (skip otherwise)


def test_missing_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(codegen, "compiler", lambda: None)
    from nmpc_vpc import condensing

    monkeypatch.setattr(condensing, "compiler", lambda: None)
    condensing.BUILD_CACHE.clear()
    sc = nv.scenarios.paper_circle()
    with pytest.raises(nv.ModelError, match="C compiler"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", R=2.0)
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="auto", R=2.0)
    assert ctrl.condensed.codegen == "buffer"


def _damage(lib, how):
    """Damage a cache entry as another process (or a full disk) would: a new file renamed
    over it, so that this process's mapping of the library it loaded stays intact."""
    import os

    content = {"truncated": lib.read_bytes()[:4096], "text": b"not a library",
               "empty": b""}.get(how)
    if content is not None:
        tmp = lib.with_name("damaged.tmp")
        tmp.write_bytes(content)
        os.replace(tmp, lib)
    elif how == "folder":
        lib.unlink()
        lib.mkdir()
    elif how == "unrecorded":
        lib.with_name(lib.name + ".sha256").unlink()


@pytest.mark.parametrize("how", ["truncated", "text", "empty", "folder", "unrecorded"])
def test_a_damaged_cache_entry_is_rebuilt(how, tmp_path, monkeypatch):
    """Once a SIGBUS (a truncated library was dlopen'ed), now a warning and a rebuild."""
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path / how))
    sc = nv.scenarios.paper_circle()
    kw = dict(formulation="ltv", codegen="jit", **sc.controller)
    nv.condensing.BUILD_CACHE.clear()
    ref_u = nv.NMPC(sc.model, sc.reference, **kw).step(sc.x0, 0.0)[0]
    (lib,) = codegen.cache_dir().glob("*.so")
    _damage(lib, how)
    nv.condensing.BUILD_CACHE.clear()
    with pytest.warns(RuntimeWarning, match="damaged or unverified.*rebuilding"):
        ctrl = nv.NMPC(sc.model, sc.reference, **kw)
    assert codegen.verify_entry(lib) is None and lib.is_file()
    np.testing.assert_allclose(ctrl.step(sc.x0, 0.0)[0], ref_u, atol=1e-12)


def test_the_build_cache_is_bounded():
    cache = nv.condensing.BuildCache(maxsize=2)
    sc = nv.scenarios.paper_circle()
    made = [nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="buffer", R=r)
            for r in (1.0, 2.0, 3.0)]
    for ctrl in made:
        cache.get(ctrl.transcription, "buffer")
    assert len(cache) == 2
    first = cache.get(made[1].transcription, "buffer")  # still there: no build
    assert first.function is cache.get(made[1].transcription, "buffer").function


def test_a_truncated_library_does_not_kill_a_new_process(tmp_path):
    """The reported crash: a truncated build_*.so dlopen'ed by a fresh process (SIGBUS)."""
    import subprocess
    import sys

    env = {**__import__("os").environ, "NMPC_VPC_CACHE": str(tmp_path)}
    script = ("import warnings, nmpc_vpc as nv\n"
              "warnings.simplefilter('always')\n"
              "sc = nv.scenarios.paper_circle()\n"
              "c = nv.NMPC(sc.model, sc.reference, formulation='ltv', codegen='jit')\n"
              "print(c.step(sc.x0, 0.0)[1].result.status.value)\n")
    first = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0 and first.stdout.strip() == "solved", first.stderr
    (lib,) = tmp_path.glob("*/*.so")
    lib.write_bytes(lib.read_bytes()[:4096])
    again = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0 and again.stdout.strip() == "solved", again.stderr
    assert "rebuilding it" in again.stderr
