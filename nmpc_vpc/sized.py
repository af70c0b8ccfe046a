"""Compiled kernels specialized for given sizes: copies of a template module.

A kernel whose loops have bounds known to the compiler is unrolled and pipelined (about
2.5x faster than the same loops over runtime sizes, measured on the ``"riccati"``
kernels). A template module holds its sizes as constants on one line; :func:`load_copy`
writes a copy of it with the sizes (and whatever else differs) filled in under the
cache directory (``NMPC_VPC_CACHE``, :func:`nmpc_vpc.codegen.cache_dir`) and imports
it, and numba compiles it once per machine, caching the machine code next to the copy
(as acados generates its solver once per problem). A copy whose text is not what the
template gives (damaged, or from an older template) is rewritten; one whose numba cache
does not load is recompiled.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType

from .codegen import cache_dir
from .notices import compiling


def load_copy(text: str, folder: str, stem: str, dependencies: Sequence[ModuleType],
              compile_copy: Callable[[ModuleType], None]) -> ModuleType:
    """Write (if needed), import and compile the copy of a template.

    Parameters
    ----------
    text : str
        The copy's source.
    folder : str
        Its folder under the cache directory.
    stem : str
        The start of its module name (the sizes, say); a digest of ``text`` and of the
        ``dependencies``' sources completes it, so a changed template or dependency makes
        a new copy rather than loading stale machine code.
    dependencies : sequence of module
        The modules whose compiled functions the copy calls (numba caches their machine
        code with the copy's).
    compile_copy : callable
        Compiles (or loads from numba's cache) the copy's kernels; announced on the
        ``"nmpc_vpc"`` logger.
    """
    deps = "".join(Path(m.__file__).read_text() for m in dependencies)
    digest = hashlib.sha256((text + deps).encode()).hexdigest()[:16]
    name = f"{stem}_{digest}"
    path = cache_dir() / folder / f"{name}.py"
    if not path.is_file() or path.read_text(errors="replace") != text:
        _write_atomically(path, text)
    try:
        return _import_and_compile(path, name, compile_copy)
    except Exception as exc:  # a damaged numba cache of the copy: rebuild it, once
        warnings.warn(f"the compiled kernels {path} could not be loaded "
                      f"({type(exc).__name__}: {exc}); recompiling them.", RuntimeWarning,
                      stacklevel=3)
        for stale in (path.parent / "__pycache__").glob(f"{name}.*"):
            stale.unlink(missing_ok=True)  # this copy's cache only (others may be in use)
        _write_atomically(path, text)
        return _import_and_compile(path, name, compile_copy)


def module_name(stem_and_digest: str) -> str:
    """The name a copy is imported under (what another copy's import names)."""
    return f"nmpc_vpc_{stem_and_digest}"


def _import_and_compile(path: Path, name: str, compile_copy: Callable[[ModuleType], None]
                        ) -> ModuleType:
    spec = importlib.util.spec_from_file_location(module_name(name), path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (numba's cache pickles by module name)
    spec.loader.exec_module(module)
    with compiling(path.parent):
        compile_copy(module)
    return module


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)  # a concurrent process reads the old file or the new one
