"""The controller's state between steps, one array shared by both step paths."""

from __future__ import annotations

import numpy as np

from .layout import FLAG_AGE, FLAG_DUALS, FLAG_KERNEL, FLAG_PLAN, FLAG_WARM, memory_layout


class StepMemory:
    """The controller's state between steps (docs/formulation.md §5.1).

    One float64 array, read and written in place by the Python step and by the
    compiled kernel (which finds the blocks through :attr:`bounds`).

    Parameters
    ----------
    nu, nz, N, nd, m : int
        Inputs, formulation states, horizon, decision variables, QP rows.

    Attributes (views of :attr:`array`)
    -----------------------------------
    w_prev, u_prev : (nu,)
        Last formulation input and last applied input.
    plan_x, plan_u : (N + 1, nz), (N, nu)
        The last successful plan (or, before a first step, the reference's).
    last_d, last_z, last_zb : (nd,), (m,), (nd,)
        Decision and multipliers of the last successful QP (the warm start).
    bounds : ndarray of int64
        Block offsets (:class:`~nmpc_vpc.step.layout.Layout`).
    """

    def __init__(self, nu: int, nz: int, N: int, nd: int, m: int) -> None:
        layout = memory_layout(nu, nz, N, nd, m)
        self.bounds = layout.bounds
        self.array = a = np.zeros(layout.length)
        v = layout.views(a)
        self.w_prev, self.u_prev = v["w_prev"], v["u_prev"]
        self.plan_x, self.plan_u = v["plan_x"].reshape(N + 1, nz), v["plan_u"].reshape(N, nu)
        self.last_d, self.last_z, self.last_zb = v["last_d"], v["last_z"], v["last_zb"]
        self.flags = v["flags"]

    def clear(self, u0: np.ndarray) -> None:
        """Forget everything; ``u0`` is the input applied before the first step."""
        self.array[:] = 0.0
        self.u_prev[:] = u0

    def _flag(i: int, doc: str) -> property:
        def get(self: StepMemory) -> int:
            return int(self.flags[i])

        def put(self: StepMemory, value: int) -> None:
            self.flags[i] = value

        return property(get, put, doc=doc)

    plan_state = _flag(FLAG_PLAN, "PLAN_NONE, PLAN_SHIFT (the last successful plan) or "
                                  "PLAN_AS_IS (a reference plan for a first step).")
    plan_age = _flag(FLAG_AGE, "Steps since the last successful plan.")
    has_warm = _flag(FLAG_WARM, "Whether last_d holds the last step's solution.")
    has_duals = _flag(FLAG_DUALS, "Whether last_z / last_zb hold its multipliers.")
    kernel_ready = _flag(FLAG_KERNEL, "The id of the compiled step that may run the next "
                                      "step by itself, or 0 (cleared with the memory).")
    del _flag
