"""The ``"riccati"`` kernels compiled for given sizes (docs/formulation.md §12.2).

:mod:`.riccati_kernels` is written with the state, input and row counts as module
constants; :func:`kernels_for` loads a copy of it with the sizes of a QP filled in
(:func:`nmpc_vpc.sized.load_copy`: written under the cache directory, compiled once per
machine), so that numba unrolls and pipelines every small loop. :func:`network_for`
loads the stage-structured VPCDNN (:mod:`.riccati_network`, §12.7) on the copy of the
same sizes, compiled only when first asked for.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from .. import kkt, ocp_kkt
from ..sized import compile_aside, fill_template, join_aside, load_copy
from . import riccati_kernels, riccati_network, riccati_workspace
from ._neural_kernels import core as neural_core
from .riccati_unrolled import unrolled_source, unrolls

#: The line of the template that holds the sizes.
SIZES_LINE = "NX, NU, NG = -1, -1, -1  # @sizes"
#: The lines of the template around the stage loops :mod:`.riccati_unrolled` writes out.
UNROLLED_BEGIN, UNROLLED_END = "# @unrolled:", "# @end-unrolled"
#: The network template's import of the riccati kernels, which each copy points at its
#: sizes'.
RICCATI_IMPORT = "from nmpc_vpc.solvers.riccati_kernels import (  # @riccati"

_loaded: dict[tuple[int, int, int], ModuleType] = {}
_networks: dict[tuple[int, int, int], ModuleType] = {}


def _sizes(nx: int, nu: int, ng: int) -> dict[str, str]:
    return {SIZES_LINE: f"NX, NU, NG = {nx}, {nu}, {ng}  # generated"}


def ocp_kkt_source(nx: int, nu: int, ng: int) -> str:
    """:mod:`nmpc_vpc.ocp_kkt`'s text with these sizes (and absolute imports): our
    residual check, as the kernels of these sizes call it."""
    return fill_template(ocp_kkt.__file__, {
        **_sizes(nx, nu, ng), "from .jit import njit": "from nmpc_vpc.jit import njit",
        "from .kkt import": "from nmpc_vpc.kkt import"})


def kernel_source(nx: int, nu: int, ng: int, check: str = "nmpc_vpc.ocp_kkt",
                  unrolled: bool | None = None) -> str:
    """The template's text with these sizes (and absolute imports), checking its answers
    with the module ``check`` (the sized copy of :mod:`nmpc_vpc.ocp_kkt`), its stage loops
    written out (:mod:`.riccati_unrolled`) if ``unrolled`` (default: where
    :func:`~.riccati_unrolled.unrolls` says so)."""
    text = fill_template(riccati_kernels.__file__, {
        **_sizes(nx, nu, ng), "from ..jit import njit": "from nmpc_vpc.jit import njit",
        "from ..ocp_kkt import": f"from {check} import",
        "from ..kkt import": "from nmpc_vpc.kkt import",
        "from .riccati_workspace import": "from nmpc_vpc.solvers.riccati_workspace import"})
    if unrolls(nx, nu) if unrolled is None else unrolled:
        begin, end = text.find(UNROLLED_BEGIN), text.find(UNROLLED_END)
        if begin < 0 or end < begin:  # pragma: no cover - a broken install
            raise RuntimeError(f"{riccati_kernels.__file__} lacks its {UNROLLED_BEGIN!r} "
                               f"... {UNROLLED_END!r} lines")
        text = text[:begin] + unrolled_source(nx, nu) + text[end:]
    return text


def kernels_for(nx: int, nu: int, ng: int) -> ModuleType:
    """The kernels compiled for ``nx`` states, ``nu`` inputs and ``ng`` rows per stage.

    Written and imported once per process (compiled once per machine: numba's cache);
    the first use of new sizes is announced on the ``"nmpc_vpc"`` logger.
    """
    key = (int(nx), int(nu), int(ng))
    module = _loaded.get(key)
    if module is None:
        sizes = f"{key[0]}_{key[1]}_{key[2]}"
        # (compiled with the kernels, which call it)
        check = load_copy(ocp_kkt_source(*key), "riccati", f"ocp_kkt_{sizes}", [kkt],
                          lambda copy: None)
        module = _loaded[key] = load_copy(
            kernel_source(*key, check.__name__), "riccati", f"riccati_{sizes}",
            _compiled_dependencies(), lambda copy: _compile(copy, check, *key))
    return module


def network_source(riccati: ModuleType) -> str:
    """:mod:`.riccati_network`'s text importing the riccati kernels ``riccati`` (a sized
    copy)."""
    return fill_template(riccati_network.__file__,
                         {RICCATI_IMPORT: f"from {riccati.__name__} import (  # generated"})


def network_for(nx: int, nu: int, ng: int) -> ModuleType:
    """The stage-structured VPCDNN (:mod:`.riccati_network`) for QPs of these sizes,
    compiled (once per machine) or loaded from numba's cache, on :func:`kernels_for`'s
    copy of the same sizes."""
    key = (int(nx), int(nu), int(ng))
    module = _networks.get(key)
    if module is None:
        text = network_source(kernels_for(*key))
        module = _networks[key] = load_copy(
            text, "riccati", f"network_{key[0]}_{key[1]}_{key[2]}",
            [riccati_workspace, kkt, neural_core], lambda copy: _compile_network(copy, *key))
    return module


def _compiled_dependencies() -> list[ModuleType]:
    """The modules whose compiled functions each copy of the kernels calls (the check's
    copy is named in its text)."""
    return [riccati_workspace, kkt]


def _compile(module: ModuleType, check: ModuleType, nx: int, nu: int, ng: int) -> None:
    """Compile (or load from numba's cache) the kernels, on a one-stage QP. The first
    time on a machine with two cores, the ALM is compiled in a helper process while this
    one compiles the IPM (with the check): about 40 % less time (§12.6)."""
    from ..ocp_qp import OcpQP

    qp = OcpQP.zeros(1, nx, nu, ng)
    qp.R[0] = np.eye(nu)
    ws = module.workspace(1, nx, nu, ng)
    lay = qp.layout()
    n = int(lay["n"])
    data = (qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu, qp.ubu,
            qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs)
    point = (lay["x"], lay["u"], lay["sl"], lay["su"], np.empty(n), np.empty(nx),
             np.empty(0), np.empty(n), np.empty(9))
    # (the arguments' types are those solve passes on: the helper's machine code is then
    # the one solve's compilation looks up in numba's cache)
    helper = compile_aside([check, module], "solve_alm", (*data, ws, 1e-6, 1, 1e6, False))
    if helper is not None:
        try:
            module.solve_ipm(*data, ws, 1e-6, 1, *point)
        except BaseException:  # (an interrupt, say): no helper left behind
            join_aside(helper, stop=True)
            raise
        join_aside(helper)
    module.solve(*data, ws, 1e-6, 1, 1, 1e6, True, False, *point)


def _compile_network(module: ModuleType, nx: int, nu: int, ng: int) -> None:
    """Compile (or load from numba's cache) the network, on a one-stage QP."""
    from ..ocp_qp import OcpQP

    qp = OcpQP.zeros(1, nx, nu, ng)
    qp.R[0] = np.eye(nu)
    ws = riccati_workspace.workspace(1, nx, nu, ng)
    nw = riccati_workspace.network_workspace(1, nx, nu, ng)
    lay = qp.layout()
    n = int(lay["n"])
    module.solve(qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu,
                 qp.ubu, qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs, ws, nw,
                 np.zeros(neural_core.N_PAR), 1, True, True, lay["x"], lay["u"], lay["sl"],
                 lay["su"], np.empty(n), np.empty(nx), np.empty(0), np.empty(n), np.empty(9))
