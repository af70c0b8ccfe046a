"""The corrected VPCDNN's kernel compiled for one problem's sizes (docs/formulation.md §7.9).

:mod:`._neural_kernels.vpcdnn` is written with the packed problem's sizes as a module
constant, ``-1`` (read at run time) in the package; :func:`kernel_for` loads a copy of it
with the sizes of one problem filled in (:func:`nmpc_vpc.sized.load_copy`: written under
the cache directory, compiled once per machine), so that every loop of a solve has a
constant bound the compiler unrolls. The compiled control step solves each QP of a
controller with the copy of its sizes (:mod:`nmpc_vpc.step.stages.vpcdnn`); a one-shot
``solve`` keeps the package's kernel, which serves every size without compiling.
"""

from __future__ import annotations

from types import ModuleType

from .. import kkt
from ..sized import fill_template, load_copy
from ._neural_kernels import core
from ._neural_kernels import vpcdnn as template

#: The line of the template that holds the sizes.
SIZES_LINE = "SIZES = (-1, -1, -1, -1, -1, -1)  # @sizes"
#: The template's relative imports, and what a copy (a module outside the package)
#: imports instead.
_IMPORTS = {
    "from ... import kkt": "from nmpc_vpc import kkt",
    "from ...jit import": "from nmpc_vpc.jit import",
    "from ...kkt import": "from nmpc_vpc.kkt import",
    "from . import core": "from nmpc_vpc.solvers._neural_kernels import core",
    "from .core import (": "from nmpc_vpc.solvers._neural_kernels.core import (",
}

_loaded: dict[tuple[int, ...], ModuleType] = {}


def kernel_source(sizes: tuple[int, int, int, int, int, int]) -> str:
    """The template's text with these sizes ``(n, m, pe, mg, nu, nl)`` (the head of a
    packed problem's ``ints``, :mod:`._neural_kernels.core`) and absolute imports."""
    if len(sizes) != 6 or min(sizes) < 0:
        raise ValueError(f"sizes must be six counts (n, m, pe, mg, nu, nl), got {sizes!r}")
    return fill_template(template.__file__, {
        SIZES_LINE: f"SIZES = {tuple(int(v) for v in sizes)!r}  # generated", **_IMPORTS})


def kernel_for(sizes: tuple[int, int, int, int, int, int]) -> ModuleType:
    """The kernel module compiled for packed problems of these sizes ``(n, m, pe, mg, nu,
    nl)``: written and imported once per process, compiled once per machine (numba's
    cache; its functions compile when first called, as the package's do)."""
    key = tuple(int(v) for v in sizes)
    module = _loaded.get(key)
    if module is None:
        module = _loaded[key] = load_copy(
            kernel_source(key), "vpcdnn", "vpcdnn_" + "_".join(map(str, key)), [core, kkt],
            lambda copy: None)  # (compiled with its caller: the step's C callback)
    return module
