"""The ``"riccati"`` kernels compiled for given sizes (docs/formulation.md §12.2).

:mod:`.riccati_kernels` is written with the state, input and row counts as module
constants; this module writes a copy of it with the sizes of a QP filled in, under the
cache directory (``NMPC_VPC_CACHE``, :func:`nmpc_vpc.codegen.cache_dir`), and imports it.
numba then compiles every small loop with a known bound (unrolled and pipelined, about
2.5x faster than the same loops over runtime sizes here) and caches the machine code next
to the copy, so a size is compiled once per machine, as acados generates its solver once
per problem. A copy whose text is not what the template gives (damaged, or from an
older template) is rewritten.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np

from ..codegen import cache_dir
from ..notices import compiling
from . import riccati_kernels

#: The line of the template that holds the sizes.
SIZES_LINE = "NX, NU, NG = -1, -1, -1  # @sizes"

_loaded: dict[tuple[int, int, int], ModuleType] = {}


def kernel_source(nx: int, nu: int, ng: int) -> str:
    """The template's text with these sizes (and absolute imports)."""
    text = Path(riccati_kernels.__file__).read_text()
    if SIZES_LINE not in text:  # pragma: no cover - a broken install
        raise RuntimeError(f"{riccati_kernels.__file__} lacks its sizes line {SIZES_LINE!r}")
    text = text.replace(SIZES_LINE, f"NX, NU, NG = {nx}, {nu}, {ng}  # generated")
    text = text.replace("from ..jit import njit", "from nmpc_vpc.jit import njit")
    text = text.replace("from ..ocp_kkt import", "from nmpc_vpc.ocp_kkt import")
    return text.replace("from .riccati_workspace import",
                        "from nmpc_vpc.solvers.riccati_workspace import")


def kernels_for(nx: int, nu: int, ng: int) -> ModuleType:
    """The kernels compiled for ``nx`` states, ``nu`` inputs and ``ng`` rows per stage.

    Written and imported once per process (compiled once per machine: numba's cache);
    the first use of new sizes is announced on the ``"nmpc_vpc"`` logger.
    """
    key = (int(nx), int(nu), int(ng))
    module = _loaded.get(key)
    if module is not None:
        return module
    text = kernel_source(*key)
    # the copy's machine code also holds what it imports (numba caches it with the copy)
    deps = "".join(Path(m.__file__).read_text() for m in _compiled_dependencies())
    digest = hashlib.sha256((text + deps).encode()).hexdigest()[:16]
    name = f"riccati_{key[0]}_{key[1]}_{key[2]}_{digest}"
    path = cache_dir() / "riccati" / f"{name}.py"
    if not path.is_file() or path.read_text(errors="replace") != text:
        _write_atomically(path, text)
    try:
        module = _import_and_compile(path, name, key)
    except Exception as exc:  # a damaged numba cache of the copy: rebuild it, once
        warnings.warn(f"the compiled riccati kernels in {path.parent} could not be loaded "
                      f"({type(exc).__name__}: {exc}); recompiling them.", RuntimeWarning,
                      stacklevel=2)
        for stale in (path.parent / "__pycache__").glob(f"{name}.*"):
            stale.unlink(missing_ok=True)  # this copy's cache only (others may be in use)
        _write_atomically(path, text)
        module = _import_and_compile(path, name, key)
    _loaded[key] = module
    return module


def _compiled_dependencies() -> list[ModuleType]:
    """The modules whose compiled functions each copy of the kernels calls."""
    from .. import kkt, ocp_kkt
    from . import riccati_workspace

    return [riccati_workspace, ocp_kkt, kkt]


def _import_and_compile(path: Path, name: str, key: tuple[int, int, int]) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"nmpc_vpc_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (numba's cache pickles by module name)
    spec.loader.exec_module(module)
    with compiling(path.parent):
        _compile(module, *key)
    return module


def _compile(module: ModuleType, nx: int, nu: int, ng: int) -> None:
    """Compile (or load from numba's cache) the kernels, on a one-stage QP."""
    from ..ocp_qp import OcpQP

    qp = OcpQP.zeros(1, nx, nu, ng)
    qp.R[0] = np.eye(nu)
    ws = module.workspace(1, nx, nu, ng)
    lay = qp.layout()
    n = int(lay["n"])
    module.solve(qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu,
                 qp.ubu, qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs, ws, 1e-6, 1, 1,
                 1e6, True, False, lay["x"], lay["u"], lay["sl"], lay["su"], np.empty(n),
                 np.empty(nx), np.empty(0), np.empty(n))


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)  # a concurrent process reads the old file or the new one
