"""One-time compilation is announced (logger "nmpc_vpc", INFO) when it takes a while, in the
library and on the command line (off with --quiet)."""

from __future__ import annotations

import logging
import time

import pytest

import nmpc_vpc as nv
from nmpc_vpc import codegen, notices
from nmpc_vpc.cli import main
from nmpc_vpc.condensing import BUILD_CACHE

COMPILING = "compiling the controller (once, cached in "


@pytest.fixture(autouse=True)
def _no_session_across_tests():
    notices.flush()
    yield
    notices.flush()


@pytest.fixture
def caplog_info(caplog):
    caplog.set_level(logging.INFO, logger="nmpc_vpc")
    return caplog


def messages(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "nmpc_vpc"]


def test_a_long_compilation_is_announced_once_with_its_cache(monkeypatch, caplog_info):
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.05)
    with notices.compiling("/the/cache"), notices.compiling("/inner"):
        time.sleep(0.3)
    with notices.compiling("/next"):  # in a row: the same notice
        time.sleep(0.1)
    notices.flush()
    said = messages(caplog_info)
    assert said[0] == COMPILING + "/the/cache) ..." and said[1].startswith("compiled in ")
    assert len(said) == 2


def test_a_short_one_is_not(monkeypatch, caplog_info):
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 5.0)
    with notices.compiling("/the/cache"):
        pass
    assert messages(caplog_info) == []


def test_building_a_controller_announces_itself(monkeypatch, caplog_info):
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.0)
    BUILD_CACHE.clear()
    sc = nv.scenarios.paper_circle()
    nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="buffer", **sc.controller)
    assert any(m.startswith(COMPILING + "memory") for m in messages(caplog_info))


@pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler")
def test_compiling_c_names_the_disk_cache(tmp_path, monkeypatch, caplog_info):
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path))
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.0)
    BUILD_CACHE.clear()
    sc = nv.scenarios.paper_circle()
    nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", **sc.controller)
    assert any(m.startswith(COMPILING + str(codegen.cache_dir())) for m in messages(caplog_info))


def test_compiling_a_numba_kernel_of_the_package_is_announced(monkeypatch, caplog_info):
    from nmpc_vpc.jit import HAVE_NUMBA, njit

    if not HAVE_NUMBA:
        pytest.skip("numba disabled")
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.0)
    ns = {"__name__": "nmpc_vpc.fake_kernels"}
    exec("def twice(x):\n    return 2 * x\n", ns)
    assert njit(ns["twice"])(21) == 42
    assert any(m.startswith(COMPILING) for m in messages(caplog_info))
    caplog_info.clear()
    ns = {"__name__": "someone_elses"}
    exec("def thrice(x):\n    return 3 * x\n", ns)
    assert njit(ns["thrice"])(1) == 3
    assert messages(caplog_info) == []  # not ours: not announced


@pytest.mark.parametrize("quiet", [False, True])
def test_the_cli_shows_the_notice_unless_quiet(tmp_path, monkeypatch, capsys, quiet):
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.0)
    BUILD_CACHE.clear()
    argv = ["run", "paper-circle", "--duration", "0.2", "--no-plots", "--out", str(tmp_path)]
    assert main(argv + (["--quiet"] if quiet else [])) == 0
    err = capsys.readouterr().err
    assert (COMPILING in err) is not quiet
    assert logging.getLogger("nmpc_vpc").handlers == []  # removed again


def test_short_compilations_with_a_pause_between_are_not_announced(monkeypatch, caplog_info):
    """Each under the threshold, the threshold passing in the pause between them: a row
    of short compilations is not announced as a long one."""
    monkeypatch.setattr(notices, "ANNOUNCE_AFTER", 0.2)
    monkeypatch.setattr(notices, "GAP", 0.3)
    with notices.compiling("/the/cache"):
        time.sleep(0.1)
    time.sleep(0.25)  # the threshold passes here, while nothing compiles
    notices.flush()
    assert messages(caplog_info) == []
