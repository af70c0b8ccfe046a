"""Compiling CasADi functions to machine code, cached on disk.

CasADi's SX virtual machine costs about 3 ns per instruction; the build function of a
condensed MPC problem with a Riccati terminal cost has ~10^4 of them (37 us per step
for N = 3). Generated C compiled with the system compiler runs the same arithmetic an
order of magnitude faster. :func:`compile_library` generates the C code and compiles it
once into a shared library under the cache directory; later processes reuse the
library. :class:`nmpc_vpc.condensing.Condensed` loads it with ``casadi.external`` and
the compiled control step calls it directly (:mod:`nmpc_vpc.compiled_step`).

Settings (environment):

- ``NMPC_VPC_CACHE``: cache directory (default ``~/.cache/nmpc_vpc``);
- ``CC``: the C compiler (default ``cc``, then ``gcc``, ``clang``);
- ``NMPC_VPC_CFLAGS``: optimization flags (default :func:`default_flags`: ``-O2``, and
  ``-O1`` for a function of more than :data:`LARGE_FUNCTION` instructions).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from . import _native
from .errors import ModelError
from .notices import compiling


def cache_dir() -> Path:
    """Where compiled functions live (created on demand)."""
    root = os.environ.get("NMPC_VPC_CACHE") or Path.home() / ".cache" / "nmpc_vpc"
    return Path(root) / f"casadi-{ca.__version__}"


def compiler() -> str | None:
    """The C compiler to use, or None when there is none."""
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def compile_library(fn: ca.Function) -> Path:
    """The shared library holding ``fn``'s generated C (compiled on a cache miss).

    The library exports CasADi's C API for ``fn``: ``<name>`` and ``<name>_work``
    (see CasADi's code-generation documentation). A cache entry is the library and,
    beside it, ``<library>.sha256`` with its size and hash; both are written to a
    temporary file and renamed into place (atomic), and the library is used only if it
    matches its record. A damaged or incomplete entry (truncated, replaced, a folder,
    no record) is rebuilt, with a one-line warning.

    Raises
    ------
    ModelError
        No C compiler, or compilation failed (the message has the compiler's output).
    """
    cc = compiler()
    if cc is None:
        raise ModelError("codegen='jit' needs a C compiler (set CC, or install gcc); use "
                         "codegen='buffer' to evaluate without one.")
    flags = os.environ.get("NMPC_VPC_CFLAGS", default_flags(fn)).split()
    key = hashlib.sha256((fn.serialize() + " ".join(flags)).encode()).hexdigest()[:20]
    name = f"{fn.name()}_{key}"
    directory = cache_dir()
    lib = directory / f"{name}.so"
    if lib.exists() or lib.is_symlink():
        problem = verify_entry(lib)
        if problem is None:
            return lib
        warnings.warn(f"nmpc-vpc: the cached build function {lib} is damaged or unverified "
                      f"({problem}); rebuilding it.", RuntimeWarning, stacklevel=3)
        remove_entry(lib)
    directory.mkdir(parents=True, exist_ok=True)
    with compiling(directory), tempfile.TemporaryDirectory(dir=directory) as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        out = Path(tmp) / f"{name}.so"
        proc = subprocess.run([cc, *flags, "-shared", "-fPIC", str(Path(tmp) / f"{name}.c"),
                               "-o", str(out), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise ModelError(f"compiling {fn.name()} with {cc} failed: "
                             f"{proc.stderr.strip()[:500]}")
        record = Path(tmp) / "record"
        record.write_text(_fingerprint(out))
        # The library first, its record last: a record always describes a whole file,
        # and concurrent processes never load half a file.
        os.replace(out, lib)
        os.replace(record, _record_path(lib))
    return lib


def load_function(fn: ca.Function) -> tuple[ca.Function, Path]:
    """``fn`` as machine code from the cache (compiled on a miss), and its library; a
    library that verifies but does not load is rebuilt once (see :func:`compile_library`).
    """
    for attempt in (1, 2):
        library = compile_library(fn)
        try:
            return ca.external(fn.name(), str(library)), library
        except RuntimeError as exc:
            if attempt == 2:
                raise ModelError(f"the compiled function {library} does not load: "
                                 f"{str(exc).splitlines()[0]}") from exc
            warnings.warn(f"nmpc-vpc: the cached function {library} does not load; "
                          "rebuilding it.", RuntimeWarning, stacklevel=3)
            remove_entry(library)
    raise AssertionError  # pragma: no cover


#: Instructions above which a function is compiled with ``-O1``: measured on a 135,000
#: instruction build (a 12-state quadrotor, N = 10), gcc -O2 took 133 s and 1.6 GB,
#: -O1 33 s and 1.0 GB, and the -O1 code ran 5 % slower (132 us against 126 us).
LARGE_FUNCTION = 50_000


def default_flags(fn: ca.Function) -> str:
    """The compiler flags of ``fn`` unless ``NMPC_VPC_CFLAGS`` says otherwise."""
    return "-O1" if fn.n_instructions() > LARGE_FUNCTION else "-O2"


def _record_path(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _fingerprint(path: Path) -> str:
    data = path.read_bytes()
    return f"{len(data)} {hashlib.sha256(data).hexdigest()}\n"


def verify_entry(lib: Path) -> str | None:
    """What is wrong with a cache entry (None: it is whole and may be loaded)."""
    record = _record_path(lib)
    try:
        expected = record.read_text()
    except (OSError, UnicodeDecodeError):
        return "no size and hash recorded beside it"
    try:
        actual = _fingerprint(lib)
    except OSError as exc:
        return f"unreadable: {exc.strerror or exc}"
    return None if actual == expected else "its size or hash differs from the record"


def remove_entry(lib: Path) -> None:
    """Delete a cache entry (the library and its record), whatever they have become."""
    for path in (lib, _record_path(lib)):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


class CFunction:
    """A compiled CasADi function that kernels call by address: its entry point, and the
    argument and result pointer arrays and work vectors of its C API, bound once to
    arrays that never move.

    Parameters
    ----------
    library : Path
        The shared library (:func:`load_function`).
    name : str
        The function's name in it.
    inputs, outputs : list of ndarray
        Contiguous float64 arrays its inputs are read from and its outputs written to
        (one per input and output; kept alive here).

    Attributes
    ----------
    slots : list of int
        What a kernel's context holds, in :func:`nmpc_vpc._native.call_casadi`'s order:
        the function's address, those of its ``arg`` and ``res`` pointer arrays, of ``iw``
        and of ``w``.
    """

    def __init__(self, library: Path, name: str, inputs: list[np.ndarray],
                 outputs: list[np.ndarray]) -> None:
        import ctypes

        self.library = ctypes.CDLL(str(library))
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(self.library, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (v.value for v in sizes)
        self.args = np.zeros(max(n_arg, len(inputs)), dtype=np.intp)
        self.results = np.zeros(max(n_res, len(outputs)), dtype=np.intp)
        self.args[:len(inputs)] = [a.ctypes.data for a in inputs]
        self.results[:len(outputs)] = [a.ctypes.data for a in outputs]
        self.iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self.w = np.zeros(max(n_w, 1))
        self.slots = [_native.address(getattr(self.library, name)), self.args.ctypes.data,
                      self.results.ctypes.data, self.iw.ctypes.data, self.w.ctypes.data]
        self.arrays = (inputs, outputs)  # what the pointers point at
