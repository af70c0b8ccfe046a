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
- ``NMPC_VPC_CFLAGS``: optimization flags (default ``-O2``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from .errors import ModelError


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
    (see CasADi's code-generation documentation).

    Raises
    ------
    ModelError
        No C compiler, or compilation failed (the message has the compiler's output).
    """
    cc = compiler()
    if cc is None:
        raise ModelError("codegen='jit' needs a C compiler (set CC, or install gcc); use "
                         "codegen='buffer' to evaluate without one.")
    flags = os.environ.get("NMPC_VPC_CFLAGS", "-O2").split()
    key = hashlib.sha256((fn.serialize() + " ".join(flags)).encode()).hexdigest()[:20]
    name = f"{fn.name()}_{key}"
    directory = cache_dir()
    lib = directory / f"{name}.so"
    if not lib.exists():
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=directory) as tmp:
            gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            gen.add(fn)
            gen.generate(tmp + os.sep)
            out = Path(tmp) / f"{name}.so"
            proc = subprocess.run([cc, *flags, "-shared", "-fPIC", str(Path(tmp) / f"{name}.c"),
                                   "-o", str(out), "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                raise ModelError(f"compiling {fn.name()} with {cc} failed: "
                                 f"{proc.stderr.strip()[:500]}")
            os.replace(out, lib)  # atomic: concurrent processes never load half a file
    return lib
