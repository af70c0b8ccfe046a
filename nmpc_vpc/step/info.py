"""What a control step reports: :class:`StepInfo`."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..solvers import QPResult
from .layout import RS_ITER, RS_SQP, RS_T_BUILD, RS_T_SOLVE


class StepInfo:
    """What one control step did.

    Attributes
    ----------
    t : float
        Time of the step.
    u : ndarray
        Input sent to the plant.
    result : QPResult or None
        The (last) QP result.
    fallback : str or None
        None, ``"shifted_plan"`` or ``"reference_input"`` (docs/formulation.md §5.4).
    build_time, solve_time, glue_time, total_time : float
        Seconds: QP construction (CasADi evaluation), the solver call (its residual
        check included), everything else, and the whole step.
    qp_iterations : int
        Iterations of the back-end, summed over SQP iterations.
    sqp_iterations : int
        QPs solved this step.
    predicted_states : ndarray
        ``(N + 1, nz)``: the formulation's state along the plan (tracking error for
        ``"paper"`` / ``"ltv"``, world state for ``"rti"``).
    predicted_inputs : ndarray
        ``(N, nu)`` planned physical inputs.
    error : ndarray
        Tracking error ``X_e`` (eq. 3) at the step.

    After a compiled step, all but ``t``, ``u``, ``fallback`` and ``total_time`` are
    read from the step's record when first accessed (arrays are views of it), which
    keeps that work out of the step's time. The step's QP is :attr:`NMPC.last_qp`
    (a copy).
    """

    __slots__ = (
        "build_time",
        "error",
        "fallback",
        "glue_time",
        "predicted_inputs",
        "predicted_states",
        "qp_iterations",
        "result",
        "solve_time",
        "sqp_iterations",
        "t",
        "total_time",
        "u",
    )

    def __init__(self, t: float, u: np.ndarray, result: QPResult | None, fallback: str | None,
                 build_time: float, solve_time: float, glue_time: float, total_time: float,
                 qp_iterations: int, sqp_iterations: int, predicted_states: np.ndarray,
                 predicted_inputs: np.ndarray, error: np.ndarray) -> None:
        self.t, self.u, self.result, self.fallback = t, u, result, fallback
        self.build_time, self.solve_time = build_time, solve_time
        self.glue_time, self.total_time = glue_time, total_time
        self.qp_iterations, self.sqp_iterations = qp_iterations, sqp_iterations
        self.predicted_states, self.predicted_inputs = predicted_states, predicted_inputs
        self.error = error

    def __repr__(self) -> str:
        r = self.result
        return (f"{type(self).__name__}(t={self.t:g}, u={np.array2string(self.u, precision=4)}, "
                f"status={'none' if r is None else r.status.value}, "
                f"fallback={self.fallback}, total_time={self.total_time * 1e6:.1f}us)")


class RecordReader(Protocol):
    """What reads a compiled step's record (:class:`~nmpc_vpc.step.compiled.CompiledStep`)."""

    def scalar(self, rec: np.ndarray, index: int) -> float: ...
    def result(self, rec: np.ndarray) -> QPResult: ...
    def error(self, rec: np.ndarray) -> np.ndarray: ...
    def predictions(self, rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def _from_record(name: str, index: int | None = None, cast: type = float) -> property:
    """A StepInfo attribute read from a compiled step's record on first access."""
    def get(self: RecordStepInfo) -> Any:
        cache = self._cache
        if name not in cache:
            if index is not None:
                cache[name] = cast(self._reader.scalar(self._rec, index))
            elif name == "result":
                cache[name] = self._reader.result(self._rec)
            elif name == "error":
                cache[name] = self._reader.error(self._rec)
            else:
                cache["predicted_states"], cache["predicted_inputs"] = \
                    self._reader.predictions(self._rec)
        return cache[name]

    return property(get, doc=f"See :class:`StepInfo` ({name}).")


class RecordStepInfo(StepInfo):
    """The StepInfo of a compiled step: what it reports is read from the step's record
    when first accessed (views of it), which keeps that work out of the step's time.

    Parameters
    ----------
    t, u, fallback, total_time
        As :class:`StepInfo`.
    reader : RecordReader
        The compiled step that wrote ``rec``.
    rec : ndarray
        The step's record.
    result : QPResult, optional
        The step's result when it is not read from the record (a QP found infeasible
        before any solve).
    """

    __slots__ = ("_cache", "_reader", "_rec")

    def __init__(self, t: float, u: np.ndarray, fallback: str | None, total_time: float,
                 reader: RecordReader, rec: np.ndarray, result: QPResult | None = None
                 ) -> None:
        self.t, self.u, self.fallback, self.total_time = t, u, fallback, total_time
        self._reader, self._rec = reader, rec
        self._cache: dict[str, Any] = {} if result is None else {"result": result}

    result = _from_record("result")
    build_time = _from_record("build_time", RS_T_BUILD)
    solve_time = _from_record("solve_time", RS_T_SOLVE)
    qp_iterations = _from_record("qp_iterations", RS_ITER, int)
    sqp_iterations = _from_record("sqp_iterations", RS_SQP, int)
    predicted_states = _from_record("predicted_states")
    predicted_inputs = _from_record("predicted_inputs")
    error = _from_record("error")

    @property
    def glue_time(self) -> float:
        """See :class:`StepInfo`."""
        return self.total_time - self.build_time - self.solve_time

    def __reduce__(self) -> tuple:
        """Pickled as the plain :class:`StepInfo` it describes (the record's arrays are
        copied, the compiled step is not kept)."""
        return (StepInfo, (self.t, self.u.copy(), self.result, self.fallback, self.build_time,
                           self.solve_time, self.glue_time, self.total_time,
                           self.qp_iterations, self.sqp_iterations,
                           self.predicted_states.copy(), self.predicted_inputs.copy(),
                           self.error.copy()))
