"""The solver's part of the compiled step: a *stage* (docs/formulation.md §5.5).

The compiled kernel (:mod:`.compiled`) knows no solver. It builds the QP, checks that
no row is impossible, then calls the controller's stage through two C entry points,
and checks the answer with our residuals. A stage is one module under
:mod:`nmpc_vpc.step.stages` defining a :class:`Stage` subclass (Python: set up the
solver on the first QP, say why a configuration cannot run, decode the raw status)
and two numba C callbacks with these signatures:

``update(context: int64*, report: double*) -> int64``
    Refresh the solver's workspace from the QP just built (whose buffers the stage
    found through the QP given to its constructor). Returns ``STAGE_UPDATED``;
    ``STAGE_FAILED`` with the raw code in ``report`` (the QP is then not solved); or
    ``STAGE_RESTRUCTURED`` when the QP no longer fits the workspace (the controller
    then sets the compiled step up again).
``solve(context: int64*, warm: double*, warm_given: int64, out: double*, report: double*)``
    Solve; write ``x | z | z_box`` (``nd + m + nd`` doubles, qpsolvers' signs) to
    ``out``. ``warm`` is the warm start in the same layout (§5.2), read only if
    ``warm_given``. Returns 0.

A stage may compile its callbacks for the sizes of the QP it is set up on: vpcdnn's
solve is a copy compiled per size (:func:`nmpc_vpc.step.stages.vpcdnn.solve_callback_for`),
which the kernel finds as the instance's :attr:`Stage.solve_callback`.

``context`` is the stage's own int64 array (:attr:`Stage.context`); ``report`` is the
head of the record's scalars: ``RS_RAW``, ``RS_QP_ITER``, ``RS_FOUND``, ``RS_WARM``,
``RS_UPDATE_FAILED`` (:mod:`.layout`), which the stage writes.

To add a solver to the compiled step: write ``nmpc_vpc/step/stages/<name>.py`` with
its stage (the two present ones, ``daqp`` and ``vpcdnn``, are short), and add one line
to :data:`nmpc_vpc.step.stages.STAGES`. Both step paths then run it, and
``tests/test_compiled_step.py`` compares them step by step.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import numpy as np

from ..jit import HAVE_NUMBA
from ..qp import QP
from ..solvers import SolverOptions, Status, WarmStart

#: Return codes of a stage's update.
STAGE_UPDATED, STAGE_FAILED, STAGE_RESTRUCTURED = 0, 1, 2

if HAVE_NUMBA:
    from numba import types

    UPDATE_SIGNATURE = types.int64(types.CPointer(types.int64), types.CPointer(types.float64))
    SOLVE_SIGNATURE = types.int64(types.CPointer(types.int64), types.CPointer(types.float64),
                                  types.int64, types.CPointer(types.float64),
                                  types.CPointer(types.float64))


class SetupFailed(RuntimeError):
    """The solver could not be set up on the first QP (the Python step solves it)."""


def address(a: np.ndarray) -> int:
    """The address of an array's data, for a stage's context."""
    return a.ctypes.data


class Stage(abc.ABC):
    """A solver's stage of the compiled step (see the module docstring).

    Parameters
    ----------
    options : SolverOptions
        The solver's options.
    qp : QP
        The first QP, as the build function's buffers hold it: the stage keeps what
        it needs to find the next QPs there.
    warm : WarmStart or None
        The warm start of that QP.

    Raises
    ------
    SetupFailed
        The solver could not be set up on that QP.
    """

    #: The registry name of the solver.
    solver: ClassVar[str]
    #: Whether the kernel should prepare the shifted warm start for :attr:`solve`.
    uses_warm_start: ClassVar[bool]
    #: The two C callbacks, ``update`` and ``solve`` (numba ``CFunc`` objects): class
    #: attributes, or set by the constructor where they are compiled for the QP's sizes.
    update_callback: Any
    solve_callback: Any

    #: The int64 array the callbacks receive.
    context: np.ndarray

    @classmethod
    def unsupported_reason(cls, options: SolverOptions) -> str | None:
        """Why these options cannot run in the compiled step (None: they can)."""
        return None

    @abc.abstractmethod
    def __init__(self, options: SolverOptions, qp: QP, warm: WarmStart | None) -> None: ...

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays the callbacks read and write at every step, besides the QP's (a
        batch prefetches them for the next controller: :mod:`.batched`)."""
        return (self.context,)

    @abc.abstractmethod
    def claim(self, raw: int, iterations: int, update_failed: bool) -> tuple[Status, str]:
        """The solver's claim and raw status text for a record's raw code."""
