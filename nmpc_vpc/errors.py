"""Exceptions raised by nmpc-vpc.

Every error a user can cause is a ``ValueError`` subclass whose message names the
offending field (and index, where there is one) and says how to fix it.
"""

from __future__ import annotations

import os


class NmpcVpcError(Exception):
    """Base class of every exception raised on purpose by nmpc-vpc."""


class QPValidationError(NmpcVpcError, ValueError):
    """A QP's data are malformed.

    Attributes
    ----------
    field : str
        Name of the offending QP field (``"P"``, ``"q"``, ``"G"``, ...).
    index : tuple of int or None
        Index of the first offending entry, when there is one.
    """

    def __init__(self, message: str, field: str, index: tuple[int, ...] | None = None):
        super().__init__(message)
        self.field = field
        self.index = index


class ShapeError(QPValidationError):
    """A QP field has the wrong shape, or two fields disagree on a dimension."""


class NonFiniteError(QPValidationError):
    """A QP field holds NaN (anywhere) or +-inf (where infinity has no meaning)."""


class BoundsOrderError(QPValidationError):
    """A lower bound exceeds its upper bound (``lb[i] > ub[i]``)."""


class NotSymmetricError(QPValidationError):
    """The cost matrix ``P`` is not symmetric within the tolerance."""


class NotConvexError(QPValidationError):
    """The cost matrix ``P`` is not positive semidefinite: the QP is not convex."""


class UnknownSolverError(NmpcVpcError, ValueError):
    """A solver name is not in the registry, or its package is not installed."""


class SolverOptionError(NmpcVpcError, ValueError):
    """An option is unknown to the chosen solver, or its value is invalid."""


class ModelError(NmpcVpcError, ValueError):
    """A dynamic model, reference or controller setting is malformed."""


class FileFormatError(NmpcVpcError, ValueError):
    """A file cannot be read as what it should be (``QP.load``, ``SimResult.load``, ...).

    Every problem reading a file raises it, a missing file and a folder included (so that
    one ``except FileFormatError`` covers them all): not a zip / ``.npz`` archive,
    truncated or corrupt data, an array whose header claims more data than the file
    holds, an object array (never unpickled), a missing or ill-typed array, arrays of
    inconsistent lengths, bad JSON metadata. The message names the file, the array
    (where there is one), what is wrong and how to fix it.

    Attributes
    ----------
    path : str
        The file.
    field : str or None
        The offending array (member of the archive), when there is one.
    """

    def __init__(self, message: str, path: str | os.PathLike, field: str | None = None):
        super().__init__(message)
        self.path = os.fspath(path)
        self.field = field


class BatchStepError(NmpcVpcError, RuntimeError):
    """Some controllers of a batch step raised (:meth:`nmpc_vpc.ControllerBatch.step`).

    The others took their step. Attributes: ``failed``, controller index -> its
    exception; ``inputs``, the ``(B, nu)`` inputs (NaN rows for the failed); ``info``,
    the :class:`~nmpc_vpc.BatchStepInfo` (``success`` False for the failed).
    """

    def __init__(self, message: str, failed: dict, inputs: object, info: object) -> None:
        super().__init__(message)
        self.failed, self.inputs, self.info = failed, inputs, info


class LowSuccessWarning(RuntimeWarning):
    """A closed loop ran with too few QPs solved (:data:`nmpc_vpc.simulate.WARN_BELOW`):
    the other steps were driven by the failure policy, not by the controller's QP."""


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2."""
