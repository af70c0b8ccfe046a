"""The corrected VPCDNN's solve callback in the compiled step (docs/formulation.md §7.9).

This file is a template: the import marked ``@kernel`` names, in each copy, the kernel
module compiled for one controller's QP sizes
(:func:`nmpc_vpc.solvers.vpcdnn_codegen.kernel_for`), and each copy compiles its C
callback :data:`solve_entry` as it is imported
(:func:`nmpc_vpc.step.stages.vpcdnn.solve_callback_for`). The template itself names the
package's kernel and compiles nothing; the stage reads the layout of its context here.
"""

from __future__ import annotations

from numba import carray

from nmpc_vpc._native import f64_array, f64_array2, i64_array
from nmpc_vpc.jit import cached_cfunc
from nmpc_vpc.solvers._neural_kernels.core import MISFIT
from nmpc_vpc.solvers._neural_kernels.vpcdnn import vpcdnn_run  # @kernel
from nmpc_vpc.step.layout import RS_FOUND, RS_QP_ITER, RS_RAW, RS_WARM, STAGE_REPORT_LEN
from nmpc_vpc.step.stage import SOLVE_SIGNATURE

# The stage's context: the packed problem, its index array, the network's buffer (state
# and scratch; lengths after each), the kernel's ``ctl`` (one run of at most max_iter
# steps); where the built QP is; its sizes. Nothing is allocated per solve.
(NS_DATA, NS_DATA_LEN, NS_INTS, NS_INTS_LEN, NS_BUF, NS_BUF_LEN, NS_CTL, NS_P, NS_Q,
 NS_G, NS_H, NS_LB, NS_UB, NS_N, NS_M) = range(15)
NS_LEN = 15


def vpcdnn_solve(context, warm, warm_given, out, report):  # pragma: no cover - compiled
    """Run the network (from ``warm`` if given, which has the network's warm-start
    layout ``x | z | z_box`` here: the built QP has no equality rows)."""
    c = carray(context, (NS_LEN,))
    rep = carray(report, (STAGE_REPORT_LEN,))
    n, m = c[NS_N], c[NS_M]
    buf = f64_array(c[NS_BUF], c[NS_BUF_LEN])
    start = carray(warm, (2 * n + m,)) if warm_given else buf[:0]
    steps, code = vpcdnn_run(f64_array(c[NS_DATA], c[NS_DATA_LEN]),
                             i64_array(c[NS_INTS], c[NS_INTS_LEN]), buf, start,
                             f64_array2(c[NS_BUF], 0, 1),  # no trace
                             i64_array(c[NS_CTL], 3))
    ran = code != MISFIT  # (a kernel of other sizes runs nothing: there is no answer)
    if ran:
        carray(out, (2 * n + m,))[:] = buf[:2 * n + m]  # buf = [x | z | z_box | state]
    rep[RS_RAW], rep[RS_QP_ITER], rep[RS_FOUND], rep[RS_WARM] = code, steps, ran, warm_given
    return 0


#: The callback, compiled as it is defined: in each copy only.
solve_entry = (None if __name__ == "nmpc_vpc.step.stages.vpcdnn_solve" else
               cached_cfunc(SOLVE_SIGNATURE, [__file__], __name__.rpartition(".")[2],
                            error_model="numpy")(vpcdnn_solve))
