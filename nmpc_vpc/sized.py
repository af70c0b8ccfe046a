"""Compiled kernels specialized for given sizes: copies of a template module.

A kernel whose loops have bounds known to the compiler is unrolled and pipelined (about
2.5x faster than the same loops over runtime sizes, measured on the ``"riccati"``
kernels). A template module holds its sizes as constants on one line;
:func:`fill_template` fills them (and whatever else differs) in, and :func:`load_copy`
writes the copy under the cache directory (``NMPC_VPC_CACHE``,
:func:`nmpc_vpc.codegen.cache_dir`) and imports it, and numba compiles it once per
machine, caching the machine code next to the copy (as acados generates its solver once
per problem). A copy whose text is not what the template gives (damaged, or from an older
template) is rewritten; one whose numba cache does not load is recompiled.

The first compilation of a copy can be shared between two processes
(:func:`compile_aside`): a helper compiles one of its functions, numba caches it, and the
caller, compiling another meanwhile, loads it from the cache when it compiles the
functions that call both (docs/formulation.md §12.6).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import pickle
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType

from .codegen import cache_dir
from .notices import compiling


def load_copy(text: str, folder: str, stem: str, dependencies: Sequence[ModuleType],
              compile_copy: Callable[[ModuleType], None]) -> ModuleType:
    """Write (if needed), import and compile the copy of a template: :func:`written_copy`,
    then :func:`compiled_copy`.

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
    return compiled_copy(written_copy(text, folder, stem, dependencies), compile_copy)


def written_copy(text: str, folder: str, stem: str, dependencies: Sequence[ModuleType]
                 ) -> ModuleType:
    """The copy of a template written (if needed) and imported, not compiled yet: what
    :func:`compile_aside` hands a helper before this process compiles it too
    (:func:`compiled_copy`). The arguments are :func:`load_copy`'s."""
    deps = "".join(Path(m.__file__).read_text() for m in dependencies)
    digest = hashlib.sha256((text + deps).encode()).hexdigest()[:16]
    name = f"{stem}_{digest}"
    path = cache_dir() / folder / f"{name}.py"
    if not path.is_file() or path.read_text(errors="replace") != text:
        _write_atomically(path, text)
    try:
        return _import_copy(module_name(name), path)
    except Exception as exc:  # a damaged bytecode cache (or its numba cache at import)
        _discard_caches(path, exc)
        return _import_copy(module_name(name), path)


def compiled_copy(copy: ModuleType, compile_copy: Callable[[ModuleType], None]
                  ) -> ModuleType:
    """The copy of :func:`written_copy`, compiled by ``compile_copy`` (or loaded from
    numba's cache), and stamped as compiled on this machine. A numba cache that does not
    load (damaged) is deleted and the copy compiled again, once, imported afresh: the
    module returned is then not ``copy``."""
    try:
        return _compile(copy, compile_copy)
    except Exception as exc:  # a damaged numba cache of the copy: rebuild it, once
        path = Path(copy.__file__)
        _discard_caches(path, exc)
        return _compile(_import_copy(copy.__name__, path), compile_copy)


def _discard_caches(path: Path, exc: Exception) -> None:
    """Delete the caches of the copy at ``path`` (its bytecode, numba's machine code, its
    stamp) that failed to load with ``exc``, saying so: it is then imported and
    compiled afresh."""
    warnings.warn(f"the compiled kernels {path} could not be loaded "
                  f"({type(exc).__name__}: {exc}); recompiling them.", RuntimeWarning,
                  stacklevel=4)
    for stale in (path.parent / "__pycache__").glob(f"{path.stem}.*"):
        stale.unlink(missing_ok=True)  # this copy's caches only (others may be in use)
    _built_stamp(path).unlink(missing_ok=True)


def fill_template(path: str | Path, replacements: Mapping[str, str]) -> str:
    """The text of the template ``path`` with each line (or fragment) of
    ``replacements`` replaced by its value: a copy's sizes, its imports.

    Raises
    ------
    RuntimeError
        The template lacks one of them (a broken install).
    """
    text = Path(path).read_text()
    missing = [old for old in replacements if old not in text]
    if missing:
        raise RuntimeError(f"the template {path} lacks {missing!r}")
    for old, new in replacements.items():
        text = text.replace(old, new)
    return text


def module_name(stem_and_digest: str) -> str:
    """The name a copy is imported under (what another copy's import names)."""
    return f"nmpc_vpc_{stem_and_digest}"


def _compile(copy: ModuleType, compile_copy: Callable[[ModuleType], None]) -> ModuleType:
    path = Path(copy.__file__)
    with compiling(path.parent):
        compile_copy(copy)
    try:
        _write_atomically(_built_stamp(path), _compiled_by())
    except OSError:  # (only the next first compilation's helper is lost)
        pass
    return copy


#: Seconds a helper of :func:`compile_aside` may take; one that takes longer is stopped
#: (its caller then compiles what it would have).
ASIDE_TIMEOUT = 300.0


def compile_aside(modules: Sequence[ModuleType], function: str, args: tuple,
                  niceness: int = 0) -> subprocess.Popen | None:
    """Start compiling the function ``function`` of the copy ``modules[-1]`` in a helper
    process, by calling it with ``args`` (picklable, and cheap to run), for numba to cache
    while the caller compiles something else. A helper of positive ``niceness`` yields
    the cores to the processes of the default priority (where the system has one): for
    work the caller needs last, not to slow what it needs first.

    ``modules`` are the copies the helper imports, in order (the others are those the
    last one imports). Returns the helper
    (for :func:`join_aside`), or None where one cannot help or be started: a single core,
    a copy compiled on this machine before, no Python interpreter to run (a frozen
    application).
    """
    target = Path(modules[-1].__file__)
    if _usable_cores() < 2 or _compiled_here(target):
        return None
    if not sys.executable or getattr(sys, "frozen", False):  # no interpreter to start
        return None
    try:
        request = pickle.dumps(([(m.__name__, m.__file__) for m in modules], function, args,
                                niceness))
    except (pickle.PicklingError, TypeError, AttributeError):
        return None
    # (the helper's imports resolve as this process's do: its nmpc_vpc, not one that
    # happens to be in the working directory)
    code = (f"import sys; sys.path[:0] = {[p for p in sys.path if p]!r}; "
            "from nmpc_vpc.sized import serve_aside; serve_aside()")
    try:
        helper = subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:  # no process to spare: the caller compiles it all
        return None
    assert helper.stdin is not None
    try:
        helper.stdin.write(request)
        helper.stdin.close()
    except OSError:  # it ended before reading (a broken interpreter, say)
        join_aside(helper, stop=True)
        return None
    return helper


def join_aside(helper: subprocess.Popen | None, stop: bool = False) -> None:
    """Wait for a helper of :func:`compile_aside` (None: none was started), or with
    ``stop`` end it (the caller's compilation failed). One that failed or overran costs
    only time: its function is then compiled by the caller."""
    if helper is None:
        return
    if not stop:
        try:
            helper.wait(timeout=ASIDE_TIMEOUT)
            return
        except subprocess.TimeoutExpired:
            pass
    helper.kill()
    helper.wait()


def _usable_cores() -> int:
    """The cores this process may run on (its affinity where the system tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def serve_aside() -> None:
    """The helper process of :func:`compile_aside`: reads its request on standard input,
    imports the copies and calls the function (numba compiles and caches it)."""
    copies, function, args, niceness = pickle.load(sys.stdin.buffer)
    if niceness > 0 and hasattr(os, "nice"):
        os.nice(niceness)
    module = None
    for name, file in copies:
        module = _import_copy(name, Path(file))
    getattr(module, function)(*args)


def _import_copy(name: str, path: Path) -> ModuleType:
    """Import the copy at ``path`` as the module ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # (numba's cache pickles by module name)
    spec.loader.exec_module(module)
    return module


def _built_stamp(path: Path) -> Path:
    """The file that says the copy at ``path`` was compiled here once, and by what
    (:func:`_compiled_by`): numba's cache then holds it, unless damaged (then it is
    compiled again, without a helper)."""
    return path.with_suffix(".built")


def _compiled_by() -> str:
    """What a copy's stamp records: the Python and numba that compiled it, and where
    numba cached it (after an upgrade, or with another cache, it is compiled afresh)."""
    try:
        from numba import __version__ as numba_version
        from numba.core import config
    except ImportError:  # (a broken numba: the copies run as plain Python)
        return f"{sys.version} numba -"
    return f"{sys.version} numba {numba_version} cache {config.CACHE_DIR or '-'}"


def _compiled_here(path: Path) -> bool:
    """Whether the copy at ``path`` was compiled by this Python and numba, into this
    cache (its stamp says so)."""
    try:
        return _built_stamp(path).read_text() == _compiled_by()
    except OSError:
        return False


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)  # a concurrent process reads the old file or the new one
