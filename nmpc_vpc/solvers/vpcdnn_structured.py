"""``"vpcdnn"`` on a stage-structured QP: the network's workspace for an OcpQP (§12.7).

:class:`~nmpc_vpc.solvers.vpcdnn.VPCDNNBackend` hands an
:class:`~nmpc_vpc.ocp_qp.OcpQP` to a :class:`StageNetwork` instead of packing it dense:
the same network, options and stopping rule, each step's linear solve a Riccati
recursion over the stages (:mod:`.riccati_network`, compiled for the QP's sizes), so a
step costs ``O(N (nx + nu)^3)`` rather than ``O((N (nx + nu))^3)``.

Like ``"riccati"`` it starts from the origin of the QP (in a control step, the shifted
plan) and from its own last multipliers, shifted one stage, after a solved QP (not
shifted for a later QP of one SQP step: ``Solver.solve(..., same_horizon=True)``); it takes
no start from the caller. It runs in one kernel call, so a ``time_limit`` is checked
after the fact (by the Solver, as for ``"riccati"``). The options it does not have
(:func:`unsupported`) send an OcpQP to the dense network, assembled.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..ocp_qp import OcpQP
from . import riccati_network as net
from ._neural_kernels import HAVE_NUMBA
from .base import RawSolution
from .result import Status
from .riccati_codegen import network_for
from .riccati_workspace import network_workspace, workspace

_CLAIMS = {net.MAX_ITER: (Status.MAX_ITER, "max_iter: %d steps without meeting tol"),
           net.STALLED: (Status.NUMERICAL_ERROR, "line search failed at step %d: no step "
                         "along J^-1 F(e) decreases ||e||"),
           net.NOT_FINITE: (Status.NUMERICAL_ERROR, "not finite: the QP's data, or the state "
                            "after step %d (diverged); no answer"),
           net.NOT_CONVEX: (Status.NUMERICAL_ERROR, "not convex (step %d): a stage's Hessian "
                            "[R S; S' Q] is not positive semidefinite or a soft row's Zs < 0 "
                            "(OcpQP.check_convexity names it), or a Riccati pivot is not "
                            "positive (the QP is not strictly convex in the inputs along the "
                            "dynamics); no answer"),
           net.WRONG_SIZES: (Status.NUMERICAL_ERROR, "kernels compiled for other sizes "
                             "(step %d)")}


#: The codes after which the kernel wrote no answer.
NO_ANSWER = (net.NOT_CONVEX, net.NOT_FINITE, net.WRONG_SIZES)


def unsupported(settings: dict[str, Any]) -> str | None:
    """Why the network with these options cannot run on the stage structure (None: it
    can): the options of the dense network that it does not have (an OcpQP is then solved
    assembled, by the dense network)."""
    if settings["activation"] != "linear":
        return (f"activation = {settings['activation']!r} (the network on stages has the "
                "Newton LQ of the linear activation only)")
    if settings["record"]:
        return "record = True (the network on stages runs in one kernel call, untraced)"
    if not (settings["jit"] and HAVE_NUMBA):
        return "jit = False (the network on stages is compiled only; it has no numpy twin)"
    return None


class StageNetwork:
    """The network's workspace for OcpQPs of one structure.

    Parameters
    ----------
    qp : OcpQP
        The first QP (its sizes and soft rows fix the workspace).
    par : ndarray
        The network's parameters at the ``P_*`` indices of the dense kernels.
    max_iter : int
        Network steps per solve.
    """

    def __init__(self, qp: OcpQP, par: np.ndarray, max_iter: int) -> None:
        N, nx, nu, ng = qp.N, qp.nx, qp.nu, qp.ng
        self._kern = network_for(nx, nu, ng)
        self._ws = workspace(N, nx, nu, ng)
        self._nw = network_workspace(N, nx, nu, ng)
        self._layout = qp.layout()  # fixed by the structure (the Solver compares it)
        self._par, self._max_iter = par, int(max_iter)
        self._qp = qp
        self._solved_before = False  # whose multipliers start the next solve
        self._kkt = np.empty(9)  # our check of its answer (the Solver checks it again)

    def update(self, qp: OcpQP) -> bool:
        """Take the next QP of the same structure (the Solver compares structures)."""
        self._qp = qp
        return True

    def solve(self, warm_given: bool = False, same_horizon: bool = False) -> RawSolution:
        """Run the network from the origin and the last multipliers (see the module
        docstring; ``same_horizon``: not shifted, the QP is on the last one's horizon);
        ``warm_given``: the caller gave a start, which is not used (the answer's info
        says so)."""
        qp, ws, lay = self._qp, self._ws, self._layout
        n = int(lay["n"])
        x, y, z, z_box = np.empty(n), np.empty(qp.N * qp.nx), np.empty(qp.m_ineq), np.empty(n)
        before = self._solved_before
        code, steps, mu = self._kern.solve(
            qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu, qp.ubu,
            qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs, ws, self._nw, self._par,
            self._max_iter, before, before and not same_horizon, lay["x"], lay["u"],
            lay["sl"], lay["su"], x, y, z, z_box, self._kkt)
        self._solved_before = code == net.SOLVED
        raw = network_raw_solution(int(code), int(steps), float(mu), x, y, z, z_box, before)
        if warm_given:
            raw.info["warm_start"] = ("not used: on a stage-structured QP the network starts "
                                      "from the QP's origin and its own last multipliers")
        return raw


def network_raw_solution(code: int, steps: int, mu: float, x: np.ndarray, y: np.ndarray,
                         z: np.ndarray, z_box: np.ndarray, warm_started: bool) -> RawSolution:
    """The back-end's answer from what :func:`.riccati_network.solve` returned (the point's
    vectors as it wrote them: the converged point, or the best one seen)."""
    info = {"network_steps": steps, "mu": mu, "linear_solve": "riccati"}
    if code == net.SOLVED:
        claim, text = Status.SOLVED, f"converged: residuals <= tol after {steps} steps"
    else:
        claim, text = _CLAIMS[code]
        text %= steps
    if code in NO_ANSWER:  # nothing was written
        return RawSolution(None, None, None, None, claim, text, steps,
                           warm_started=warm_started, info=info)
    return RawSolution(x, y, z if z.size else None, z_box, claim, text, steps,
                       warm_started=warm_started, info=info)
