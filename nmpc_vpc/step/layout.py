"""The flat arrays of a control step, declared once (docs/formulation.md §5).

Both step paths read and write the controller's state between steps in one float64
array, the *memory*; the compiled step also writes what each step reports into one
float64 array, the *record*. Each is a sequence of named blocks whose sizes depend on
the problem: a :class:`Layout` turns the sizes into offsets, and the ``MEM_*`` /
``REC_*`` constants below name the blocks by position, for compiled code (which reads
the offsets from an int64 array: block ``i`` is ``array[bounds[i]:bounds[i + 1]]``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..jit import njit

#: Blocks of the memory: the last formulation input and applied input; the last
#: successful plan (formulation states, inputs); the decision and multipliers of its QP
#: (the warm start); flags (``FLAG_*``).
MEMORY_BLOCKS = ("w_prev", "u_prev", "plan_x", "plan_u", "last_d", "last_z", "last_zb",
                 "flags")
(MEM_W_PREV, MEM_U_PREV, MEM_PLAN_X, MEM_PLAN_U, MEM_LAST_D, MEM_LAST_Z, MEM_LAST_ZB,
 MEM_FLAGS) = range(8)

#: Entries of the memory's flags block. ``kernel_ready`` is the id of the compiled step
#: that may run the controller's next step by itself (0: none; see
#: :func:`nmpc_vpc.step.compiled.ready`).
FLAG_NAMES = ("plan_state", "plan_age", "has_warm", "has_duals", "kernel_ready")
FLAG_PLAN, FLAG_AGE, FLAG_WARM, FLAG_DUALS, FLAG_KERNEL = range(5)
#: ``plan_state``: no plan; the last successful plan (shifted by one stage to linearize
#: the next step); a plan to use as it is (the reference's, before a first step).
PLAN_NONE, PLAN_SHIFT, PLAN_AS_IS = 0, 1, 2

#: Blocks of a compiled step's record: the input to apply and its formulation input,
#: the predictions, the QP's answer (``x | z | z_box``, consecutive: the solver stage
#: writes them at once), the step's report (the tracking error, or the output
#: residual at stage 0), scalars (``RS_*``).
RECORD_BLOCKS = ("u", "w", "z_plan", "u_plan", "x", "z", "z_box", "error", "scalars")
(REC_U, REC_W, REC_Z_PLAN, REC_U_PLAN, REC_X, REC_Z, REC_Z_BOX, REC_ERROR,
 REC_SCALARS) = range(9)

#: Scalars of a record. The first ``STAGE_REPORT_LEN`` are the solver stage's report
#: (written by the stage itself, see :mod:`nmpc_vpc.step.stage`): its raw status code,
#: iterations of this QP, whether it returned a point, whether it was warm-started,
#: whether its update failed. Then the step's: seconds of build, solve (setup, the
#: solver's own call and our check of the last QP), iterations summed over SQP
#: iterations, QPs solved, our residuals, their scales and the objective of the last QP.
RECORD_SCALARS = ("raw", "qp_iterations", "found", "warm_started", "update_failed",
                  "build_time", "solve_time", "setup_time", "qp_time", "check_time",
                  "iterations", "sqp_iterations", "primal", "dual", "gap", "dual_sign",
                  "primal_scale", "dual_scale", "gap_scale", "sign_scale", "objective")
(RS_RAW, RS_QP_ITER, RS_FOUND, RS_WARM, RS_UPDATE_FAILED, RS_T_BUILD, RS_T_SOLVE,
 RS_T_SETUP, RS_T_QP, RS_T_CHECK, RS_ITER, RS_SQP, RS_PRIMAL, RS_DUAL, RS_GAP, RS_SIGN,
 RS_S_PRIMAL, RS_S_DUAL, RS_S_GAP, RS_S_SIGN, RS_OBJECTIVE) = range(21)
STAGE_REPORT_LEN = 5


class Layout:
    """Named consecutive blocks of one flat array.

    Parameters
    ----------
    names : sequence of str
        Block names, in order.
    sizes : sequence of int
        Their lengths.

    Attributes
    ----------
    bounds : ndarray of int64
        ``len(names) + 1`` offsets: block ``i`` is ``array[bounds[i]:bounds[i + 1]]``.
    length : int
        Total length.
    """

    def __init__(self, names: Sequence[str], sizes: Sequence[int]) -> None:
        if len(names) != len(sizes) or any(int(s) < 0 for s in sizes):
            raise ValueError(f"a layout needs one size >= 0 per block: {names}, {sizes}")
        self.names = tuple(names)
        self.bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.length = int(self.bounds[-1])

    def view(self, array: np.ndarray, name: str) -> np.ndarray:
        """Block ``name`` of ``array`` (a view)."""
        i = self.names.index(name)
        return array[self.bounds[i]:self.bounds[i + 1]]

    def views(self, array: np.ndarray) -> dict[str, np.ndarray]:
        """Every block of ``array``, by name (views)."""
        return {name: self.view(array, name) for name in self.names}


def memory_layout(nu: int, nz: int, N: int, nd: int, m: int) -> Layout:
    """The memory's layout for ``nu`` inputs, ``nz`` formulation states, horizon ``N``,
    ``nd`` decision variables and ``m`` rows."""
    return Layout(MEMORY_BLOCKS, (nu, nu, (N + 1) * nz, N * nu, nd, m, nd, len(FLAG_NAMES)))


def record_layout(nu: int, nz: int, N: int, nd: int, m: int, n_report: int) -> Layout:
    """A record's layout (sizes as :func:`memory_layout`; ``n_report``: the size of what
    :attr:`~nmpc_vpc.StepInfo.error` shows)."""
    return Layout(RECORD_BLOCKS, (nu, nu, (N + 1) * nz, N * nu, nd, m, nd, n_report,
                                  len(RECORD_SCALARS)))


@njit(cache=True, nogil=True, inline="always")
def block(array, bounds, i):  # pragma: no cover - compiled
    """Block ``i`` of ``array`` under ``bounds`` (a view), for compiled code."""
    return array[bounds[i]:bounds[i + 1]]
