"""What a closed loop recorded: :class:`SimResult`, its arrays, metrics and files.

:func:`nmpc_vpc.simulate` and :func:`nmpc_vpc.simulate_batch` make them; :meth:`SimResult.save`
and :meth:`SimResult.load` write and read them (a damaged or foreign file is a
:class:`~nmpc_vpc.errors.FileFormatError` naming what is wrong).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError
from .margins import Margins
from .metrics import Metrics, compute_metrics, input_violation
from .models import wrap_angle
from .npz import read_npz
from .qp import QP

SIM_ARRAYS = ("time", "state", "input", "reference", "reference_input", "error", "w", "w_prev",
              "success", "qp_iterations", "sqp_iterations", "residual", "build_time",
              "solve_time", "glue_time", "step_time", "fallback", "status", "check_time",
              "output", "output_reference", "parameters", "margins")
#: Arrays a result may lack: the planar tracking ones without a planar reference, the
#: problem's without a Problem, and those absent from files written before they existed.
_OPTIONAL = ("check_time", "reference", "reference_input", "error", "output",
             "output_reference", "parameters", "margins")


@dataclass(eq=False)
class SimResult:
    """Arrays of a closed-loop run (``K`` steps, ``K + 1`` samples).

    Attributes
    ----------
    time : (K+1,) array
        Sample times.
    state : (K+1, nx) array
        Plant states.
    input : (K, nu) array
        Inputs applied (before input noise).
    reference : (K+1, 5) array or None
        ``x_r, y_r, theta_r, v_r, omega_r`` at the samples (planar tracking only).
    reference_input : (K+1, nu) array or None
        The model's reference input ``u_r``.
    error : (K+1, 3) array or None
        Tracking error ``(x_e, y_e, theta_e)`` (eq. 3).
    w, w_prev : (K, nu) arrays
        The formulation's input and its previous value at each step (``u_e`` for the
        paper formulation), for constraint checks.
    success : (K,) bool array
        Whether our residual check accepted the QP of each step.
    status, fallback : (K,) str arrays
        QP status and fallback used (``""`` for none).
    qp_iterations, sqp_iterations : (K,) arrays
        Back-end iterations and QPs per step.
    residual : (K,) array
        Largest KKT residual of each step's QP solution.
    build_time, solve_time, glue_time, step_time : (K,) arrays
        Seconds per step (see :class:`nmpc_vpc.controller.StepInfo`).
    check_time : (K,) array
        The part of ``solve_time`` spent in our KKT check (of the step's last QP).
    output, output_reference : (K, ny) arrays or None
        With a :class:`~nmpc_vpc.Problem`: the stage output ``y(x_k, u_k, p_k)`` at each
        step and its reference (names: ``meta["output_names"]``).
    parameters : (K, n_p) array or None
        The problem's parameters at each step (stage 0).
    margins : (K, G) array or None
        The least margin of each constraint group at each step (docs/formulation.md
        §11.5; names and softness: ``meta["margins"]``, see :attr:`constraint_margins`).
    meta : dict
        Scenario, solver, formulation, horizons, options, seed, package versions.
    limits : dict
        The controller's limits (for :attr:`metrics`).
    qps : list of QP or None
        The QP of every step, if recorded (``record_qps=True``); None for a step whose
        QP's data were not finite (a structured QP, whose solver then said so).
    """

    time: np.ndarray
    state: np.ndarray
    input: np.ndarray
    reference: np.ndarray | None
    reference_input: np.ndarray | None
    error: np.ndarray | None
    w: np.ndarray
    w_prev: np.ndarray
    success: np.ndarray
    qp_iterations: np.ndarray
    sqp_iterations: np.ndarray
    residual: np.ndarray
    build_time: np.ndarray
    solve_time: np.ndarray
    glue_time: np.ndarray
    step_time: np.ndarray
    fallback: np.ndarray
    status: np.ndarray
    check_time: np.ndarray | None = None
    output: np.ndarray | None = None
    output_reference: np.ndarray | None = None
    parameters: np.ndarray | None = None
    margins: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    limits: dict[str, Any] = field(default_factory=dict)
    qps: list[QP] = field(default_factory=list)

    @property
    def constraint_margins(self) -> Margins | None:
        """The :attr:`margins` with their names and softness (None: not recorded)."""
        info = self.meta.get("margins")
        if self.margins is None or not info:
            return None
        return Margins(tuple(g["name"] for g in info), tuple(bool(g["soft"]) for g in info),
                       self.margins)

    @property
    def output_error(self) -> np.ndarray | None:
        """``y - y_ref`` at each step, angle outputs wrapped (None without a Problem)."""
        if self.output is None or self.output_reference is None:
            return None
        diff = self.output - self.output_reference
        angles = list(self.meta.get("angle_outputs", []))
        if angles:
            diff[:, angles] = wrap_angle(diff[:, angles])
        return diff

    @cached_property
    def metrics(self) -> Metrics:
        """Tracking, constraint, solver and timing metrics (see :class:`Metrics`)."""
        margins = self.constraint_margins
        if margins is not None:
            viol = margins.violation()
        else:  # a file written before the margins were recorded
            viol = input_violation(self.w, self.w_prev, self.input, self.limits) \
                if self.limits else 0.0
        names = self.meta.get("output_names") or []
        band = {int(k): float(v) for k, v in (self.meta.get("band") or {}).items()}
        return compute_metrics(
            self.time, self.error, self.success, int(np.sum(self.fallback != "")),
            self.step_time, self.solve_time, self.build_time, self.glue_time,
            self.qp_iterations, viol, float(self.meta.get("transient", 10.0)),
            output_error=self.output_error, output_names=names, band=band, margins=margins)

    @property
    def label(self) -> str:
        """``scenario / formulation / solver / N``, for legends."""
        m = self.meta
        return (f"{m.get('scenario', '?')} {m.get('formulation', '?')} {m.get('solver', '?')} "
                f"N={m.get('horizon', '?')}")

    def plot(self, out_dir: str | Path | None = None, **kwargs: Any):
        """The run's figures (see :func:`nmpc_vpc.plots.run_figures`): the paper's for
        planar tracking, outputs, inputs and constraint margins for a Problem's run."""
        from .plots import run_figures

        return run_figures(self, out_dir=out_dir, **kwargs)

    def save(self, path: str | Path) -> Path:
        """Write the arrays and the metadata to an ``.npz`` file (no pickles)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {k: np.asarray(getattr(self, k)) for k in SIM_ARRAYS
                  if getattr(self, k) is not None}
        arrays["fallback"] = arrays["fallback"].astype(str)
        arrays["status"] = arrays["status"].astype(str)
        limits = {k: (None if v is None else [np.asarray(a).tolist() for a in v]
                      if isinstance(v, tuple) else np.asarray(v).tolist()
                      if isinstance(v, np.ndarray) else v) for k, v in self.limits.items()}
        arrays["meta_json"] = np.array(json.dumps({"meta": self.meta, "limits": limits},
                                                  default=_json_default))
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimResult:
        """Read a result written by :meth:`save`.

        Nothing is unpickled, every array's header is checked against the size of its
        data before the data are read, and every array is checked against ``time``
        (``K + 1`` samples: ``K + 1`` rows for the sampled arrays, ``K`` for the per-step
        ones) and for its type.

        Raises
        ------
        FileFormatError
            The file is missing, a folder, not an ``.npz`` archive, truncated or corrupt,
            lacks an array, holds an array of the wrong type or length, or bad metadata.
        """
        path = Path(path)
        data = read_npz(path, "a SimResult file", {**_KINDS, "meta_json": "U"},
                         "write one with SimResult.save, e.g. by 'nmpc-vpc run'")
        missing = [k for k in (*SIM_ARRAYS, "meta_json")
                   if data.get(k) is None and k not in _OPTIONAL]
        if missing:
            names = ", ".join(map(repr, missing[:3])) + (
                f" and {len(missing) - 3} more" if len(missing) > 3 else "")
            raise FileFormatError(
                f"{path}: no array {names}: not a SimResult file (write one with "
                "SimResult.save, e.g. by 'nmpc-vpc run').", path, missing[0])
        _check_lengths(path, data)
        meta, limits = _load_meta(path, data["meta_json"])
        return cls(**{k: data.get(k) for k in SIM_ARRAYS}, meta=meta,
                   limits=limits)


_FLOAT, _INT = "biuf", "iu"
#: Legal dtype kinds of the arrays of a SimResult file.
_KINDS = {**dict.fromkeys(SIM_ARRAYS, _FLOAT), "success": "b", "qp_iterations": _INT,
          "sqp_iterations": _INT, "fallback": "U", "status": "U"}
#: Arrays of K + 1 samples (the others have one entry per step, K) and their columns:
#: None for a vector, 0 for "as many as the input", -1 for "one or more", -2 for "any".
_SAMPLED = {"time": None, "state": -1, "reference": 5, "reference_input": 0, "error": 3}
_COLUMNS = {**dict.fromkeys(SIM_ARRAYS, None), **_SAMPLED, "input": -1, "w": 0, "w_prev": 0,
            "output": -1, "output_reference": -1, "parameters": -2, "margins": -2}


def _check_lengths(path: Path, data: dict[str, Any]) -> None:
    """Every array of a SimResult file against ``time`` (K + 1 samples) and ``input``."""
    def fail(name: str, what: str) -> FileFormatError:
        return FileFormatError(f"{path}: array {name!r} {what}; the file is corrupt or was "
                               "edited: write it again with SimResult.save.", path, name)

    time = data["time"]
    if time.ndim != 1 or time.shape[0] < 2:
        raise fail("time", f"has shape {time.shape}; it must be a vector of K + 1 >= 2 "
                   "sample times (one step at least)")
    samples = time.shape[0]
    nu = None
    for name in SIM_ARRAYS:  # "input" comes before the arrays that have its columns
        arr = data.get(name)
        if arr is None:
            continue
        rows, per = (samples, "one per sample") if name in _SAMPLED else \
            (samples - 1, "one per step")
        cols = nu if _COLUMNS[name] == 0 else _COLUMNS[name]
        if cols is None:
            ok, need = arr.shape == (rows,), f"{rows} entries ({per}) in one vector"
        else:
            ok = arr.ndim == 2 and arr.shape[0] == rows and (
                arr.shape[1] == cols or (cols == -1 and arr.shape[1] >= 1) or cols == -2)
            need = f"{rows} rows ({per})" + (
                "" if cols == -2 else " and at least one column" if cols == -1
                else f" and {cols} columns" + (" (as 'input')" if _COLUMNS[name] == 0
                                               else ""))
        if not ok:
            raise fail(name, f"has shape {arr.shape} but 'time' has {samples} samples: it "
                       f"must have {need}")
        if name == "input":
            nu = arr.shape[1]


def _load_meta(path: Path, arr: np.ndarray) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``meta`` and ``limits`` of a SimResult file from its ``meta_json`` array."""
    def fail(what: str) -> FileFormatError:
        return FileFormatError(f"{path}: array 'meta_json' {what}; the file is corrupt or was "
                               "edited: write it again with SimResult.save.", path, "meta_json")

    if arr.shape != ():
        raise fail(f"has shape {arr.shape}; it must be one string (shape ())")
    try:
        extra = json.loads(str(arr[()]))
    except json.JSONDecodeError as exc:
        raise fail(f"is not valid JSON ({exc.msg} at character {exc.pos})") from None
    except RecursionError:
        raise fail("is JSON nested too deeply") from None
    if not (isinstance(extra, dict) and isinstance(extra.get("meta"), dict)
            and isinstance(extra.get("limits"), dict)):
        raise fail('must be a JSON object {"meta": {...}, "limits": {...}}')
    if not isinstance(extra["meta"].get("transient", 0.0), (int, float)):
        raise fail(f"has meta.transient = {extra['meta']['transient']!r}; it must be seconds")
    limits: dict[str, Any] = {}
    for k, v in extra["limits"].items():
        try:
            if k == "rows" and v is not None:
                C, d = (np.asarray(a, dtype=float) for a in v)
                limits[k] = (C, d)
            elif isinstance(v, list):
                limits[k] = np.asarray(v, dtype=float)
            else:
                limits[k] = v
        except (TypeError, ValueError):
            raise fail(f"has limits.{k} = {_short(v)}, not numbers"
                       + (" (rows must be [C, d])" if k == "rows" else "")) from None
    return extra["meta"], limits


def _short(value: Any, width: int = 60) -> str:
    text = json.dumps(value)
    return text if len(text) <= width else text[:width - 3] + "..."


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return str(obj)
