"""The ``"riccati"`` kernels piece by piece, on one QP of a closed loop.

Runs ``--steps`` steps of the cart-pole or the figure 8 (``Nu = N``, the Python
structured step, as ``horizon_scaling.py`` sets them up), takes the stage-structured QP
of the last step and times, each in a compiled loop (best of five blocks), the
interior-point method alone from its cold start (per solve and per iteration) and its
pieces: the slot residuals, the Newton LQ's matrices with the Riccati factorization, the
factorization alone, one Riccati solve, and our residual check: where the time of an
iteration goes (docs/formulation.md §12.2, §12.9). Run:

    python benchmarks/riccati_pieces.py [--problem cartpole] [--horizon 100] [--steps 12]
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.machine import machine_info
from nmpc_vpc.jit import njit
from nmpc_vpc.solvers.riccati_codegen import kernels_for
from nmpc_vpc.solvers.riccati_unrolled import unrolls

PIECES = ("solve_ipm", "slot residuals", "matrices + factorization", "factorization",
          "one solve", "our check")


def closed_loop_qp(problem: str, N: int, steps: int) -> nv.OcpQP:
    """The structured QP of the last of ``steps`` closed-loop steps: the controller and
    the loop of ``horizon_scaling.py`` (beside this script), with the Python step."""
    sys.path.insert(0, str(Path(__file__).parent))
    hs = importlib.import_module("horizon_scaling")
    ctrl = hs.make_controller(problem, N, hs.Path_("structured + riccati, Python step",
                                                   "structured", "riccati", False))
    hs.closed_loop(ctrl, hs.scenario(problem, N), steps)
    return ctrl.structured_step.qp


def timed(qp: nv.OcpQP, tol: float = 1e-6) -> dict:
    """Best-of-five seconds per call of each piece, and the IPM's iterations."""
    K = kernels_for(qp.nx, qp.nu, qp.ng)
    ws = K.workspace(qp.N, qp.nx, qp.nu, qp.ng)
    lay = qp.layout()
    n = int(lay["n"])
    out = (np.empty(n), np.empty(qp.N * qp.nx), np.empty(qp.m_ineq), np.empty(n))
    data = (qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu,
            qp.ubu, qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs)
    index = (lay["x"], lay["u"], lay["sl"], lay["su"])
    kkt = np.empty(9)
    code, iters, _ = K.solve_ipm(*data, ws, tol, 50, *index, *out, kkt)
    solve_ipm, residuals, factor = K.solve_ipm, K.slot_residuals, K.newton_factor
    riccati_factor, riccati_solve, check = K._factor, K._solve, K.checked_point

    @njit
    def loop(piece, reps, A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft,
             Zs, zs, ws, xi, ui, sli, sui, v, y, z, zb, kkt):  # pragma: no cover
        N = A.shape[0]
        acc = 0.0
        for _ in range(reps):
            if piece == 0:
                acc += solve_ipm(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug,
                                 soft, Zs, zs, ws, tol, 50, xi, ui, sli, sui, v, y, z, zb,
                                 kkt)[1]
            elif piece == 1:
                acc += residuals(A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws.x, ws.u, ws.y,
                                 ws.sv, ws.t, ws.lam, ws.act, ws.bnd, ws.rp, ws.e, ws.fx,
                                 ws.fu, ws.gv, ws.z0, True, N)[0]
            elif piece == 2:
                acc += factor(A, B, Q, S, R, C, D, Zs, ws, N)
            elif piece == 3:
                acc += riccati_factor(A, B, ws.Qt, ws.Rt, ws.St, ws.P, ws.L, ws.Ls, ws.PA,
                                      ws.PB, ws.Rk, N)
            elif piece == 4:
                acc += riccati_solve(A, B, ws.P, ws.p, ws.L, ws.Ls, ws.ls, ws.gx, ws.gu,
                                     ws.e, ws.dx, ws.du, ws.ynew, ws.L0, ws.h, ws.v, True, N)
            else:
                acc += check(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft,
                             Zs, zs, ws, xi, ui, sli, sui, v, y, z, zb)[0]
        return acc

    args = (*data, ws, *index, *out, kkt)
    seconds = {}
    for piece, name in enumerate(PIECES):
        reps = 100 if piece == 0 else 1000
        loop(piece, 1, *args)  # compile
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            loop(piece, reps, *args)
            best = min(best, (time.perf_counter() - t0) / reps)
        seconds[name] = best
    return {"code": int(code), "iterations": int(iters), "seconds": seconds}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="cartpole", choices=("cartpole", "figure8"))
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--steps", type=int, default=12, help="closed-loop steps before the QP")
    a = ap.parse_args(argv)
    qp = closed_loop_qp(a.problem, a.horizon, a.steps)
    got = timed(qp)
    m = machine_info()
    print(f"{a.problem}, N = {qp.N}: nx = {qp.nx}, nu = {qp.nu}, ng = {qp.ng}; "
          f"recursion {'written out' if unrolls(qp.nx, qp.nu) else 'in loops'} (§12.9); "
          f"{m.get('cpu', '?')}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    its = got["iterations"]
    for name, sec in got["seconds"].items():
        extra = f" ({sec / its * 1e6:.1f} us per iteration, {its})" if name == "solve_ipm" else ""
        print(f"  {name:>26}: {sec * 1e6:8.2f} us{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
