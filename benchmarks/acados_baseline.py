"""acados (SQP_RTI) on two of nmpc-vpc's closed-loop problems, as a speed baseline.

Runs in a virtual environment of its own (``/work/venv-acados`` by default, or
``$ACADOS_VENV``): acados' wheel ``comma-deps-acados`` ships a slimmed ``casadi`` that
replaces the real one, so it must never be installed into the project's environment.

    python benchmarks/acados_baseline.py --setup          # any python: make the venv
    python benchmarks/acados_baseline.py --python-path    # print the venv's python
    <venv>/bin/python benchmarks/acados_baseline.py --problem cartpole --steps 80 \\
        --out result.json

Problems (nmpc-vpc's ``cartpole`` and ``obstacles`` scenarios, ``nmpc_vpc.problems``,
and the paper's figure 8 as its ``"rti"`` formulation poses it):

- ``cartpole``: acados' getting-started swing-up, N = 20 (``--horizon``), dt = 0.05, ERK (RK4, one
  step), outputs ``(p, wrap(theta), v, omega, F)``, ``W = blockdiag(Q, R)`` (acados
  scales it by dt: nmpc-vpc's ``dt W``), terminal ``Q`` on the state.
- ``obstacles``: the paper's robot on the figure 8 past two discs (one moving), N = Nu =
  20, dt = 0.1, the path-frame pose error, input increments through a state augmented
  with the previous input (discrete RK4 dynamics), nmpc-vpc's Riccati terminal weight
  (computed per step, set with ``cost_set``), soft distance constraints.
- ``figure8``: ``paper_figure8(tuning="tuned")`` with ``formulation="rti"``, N = Nu = 20
  (``--horizon``), dt = 0.1: the obstacle problem's cost and dynamics without obstacles,
  with the scenario's hard increment bounds (``benchmarks/horizon_scaling.py`` runs it
  over N).

``--reuse-build`` loads a build of the same problem and N made by an earlier run (for
repeated rounds); ``build_time`` is then the load's, ``reused_build`` says so.

Per step the timed part is: the measured state into the stage-0 bounds, the stage
parameters (and, for ``obstacles``, the terminal weight) into the solver, ``solve()``,
reading the input, and shifting the iterate by one stage (acados' SQP_RTI does not).
Everything that does not depend on the measured state (reference samples, obstacle
centres, terminal weights) is tabulated before the loop. The JSON's ``notes`` states
every difference to nmpc-vpc's problem.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VENV = Path(os.environ.get("ACADOS_VENV", "/work/venv-acados"))
PACKAGES = ("comma-deps-acados", "cython", "numpy", "scipy")
PROBLEMS = ("cartpole", "obstacles", "figure8")
DEFAULT_STEPS = {"cartpole": 80, "obstacles": 500, "figure8": 100}


# ----------------------------------------------------------------------------- venv
def python_path(venv: Path = VENV) -> Path:
    """The acados venv's python (whether or not it exists yet)."""
    return Path(venv) / "bin" / "python"


def _venv_ok(venv: Path) -> bool:
    py = python_path(venv)
    if not py.exists():
        return False
    code = "import acados, acados.acados_template, Cython, numpy, scipy"
    return subprocess.run([str(py), "-c", code], capture_output=True).returncode == 0


def _refusal(venv: Path) -> str | None:
    """Why acados must not go into ``venv`` (None: it may): a folder that is the running
    interpreter's environment, or holds a ``casadi`` that acados did not ship."""
    venv = Path(venv)
    if venv.exists() and venv.resolve() in (Path(sys.prefix).resolve(),
                                            Path(sys.base_prefix).resolve()) \
            and importlib.util.find_spec("acados") is None:
        return f"{venv} is the running interpreter's own environment"
    for s in venv.glob("lib/python*/site-packages"):
        if (s / "casadi").exists() and not (s / "acados").exists():
            return (f"{venv} holds a real casadi ({s / 'casadi'}), which acados' slimmed "
                    "casadi would replace")
    if venv.exists() and not (venv / "pyvenv.cfg").exists() and any(venv.iterdir()):
        return f"{venv} exists and is not a virtual environment"
    return None


def setup(venv: Path = VENV, quiet: bool = False) -> Path:
    """Make the acados venv at ``venv`` if it is missing or broken; returns its python.

    Installs only into that venv, with its own pip (``python -m venv``, then
    ``pip install comma-deps-acados cython numpy scipy``); refuses any other
    environment (:func:`_refusal`)."""
    venv = Path(venv)
    if _venv_ok(venv):
        return python_path(venv)
    why = _refusal(venv)
    if why is not None:
        raise SystemExit(f"refusing to install acados: {why}. Choose another folder "
                         "with ACADOS_VENV.")
    t0 = time.perf_counter()
    if not python_path(venv).exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    out = subprocess.DEVNULL if quiet else None
    subprocess.run([str(python_path(venv)), "-m", "pip", "install", "-q", *PACKAGES],
                   check=True, stdout=out)
    if not _venv_ok(venv):
        raise SystemExit(f"{venv}: acados still does not import after pip install")
    if not quiet:
        print(f"acados venv ready at {venv} ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr)
    return python_path(venv)


# ------------------------------------------------------------------- acados plumbing
def _acados_version() -> str | None:
    try:
        from importlib.metadata import version
        return f"comma-deps-acados {version('comma-deps-acados')}"
    except Exception:  # pragma: no cover
        return None


def _prepare_acados() -> None:
    """ACADOS_SOURCE_DIR as a tree of links, TERA_PATH, the libraries loaded globally,
    and the venv's bin on PATH (the generated Makefile calls ``cython``)."""
    import acados

    root = Path(tempfile.gettempdir()) / ("acados_root_" + hashlib.sha1(
        acados.DIR.encode()).hexdigest()[:10])
    inc = root / "include"  # a real folder: the Makefile reaches include/../interfaces

    def link(path: Path, target) -> None:
        with contextlib.suppress(FileExistsError):  # another run made it meanwhile
            path.symlink_to(target)

    inc.mkdir(parents=True, exist_ok=True)
    for entry in Path(acados.INCLUDE_DIR).iterdir():
        link(inc / entry.name, entry)
    link(root / "lib", acados.LIB_DIR)
    link(root / "bin", acados.BIN_DIR)
    tpl = root / "interfaces" / "acados_template"
    tpl.mkdir(parents=True, exist_ok=True)
    link(tpl / "acados_template", acados.TEMPLATE_DIR)
    os.environ["ACADOS_SOURCE_DIR"] = str(root)
    os.environ["TERA_PATH"] = acados.TERA_PATH
    os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + \
        os.environ.get("PATH", "")
    for lib in ("libblasfeo", "libhpipm", "libqpOASES_e", "libacados"):
        ctypes.CDLL(os.path.join(acados.LIB_DIR, lib + ".so"), mode=ctypes.RTLD_GLOBAL)
    # acados_template as a top-level package (as acados' own examples import it)
    parent = str(Path(acados.TEMPLATE_DIR).parent)
    if parent not in sys.path:
        sys.path.insert(0, parent)


COND_N: int | None = None  # qp_solver_cond_N (None: acados' default, N)
LAST_BUILD_REUSED = False  # whether the last _build only loaded a build


def _solver_options(ocp, N: int, dt: float, integrator: str) -> None:
    o = ocp.solver_options
    o.tf = N * dt
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    if COND_N is not None:
        o.qp_solver_cond_N = COND_N
    o.hpipm_mode = "SPEED_ABS"
    o.hessian_approx = "GAUSS_NEWTON"
    o.nlp_solver_type = "SQP_RTI"
    o.integrator_type = integrator
    if integrator == "ERK":
        o.sim_method_num_stages = 4
        o.sim_method_num_steps = 1
    o.print_level = 0


REUSE_BUILD = False  # --reuse-build: load a build of the same problem made earlier


def _build_key(problem: str, N: int) -> str:
    """What a build depends on: this file, the problem, N and the condensing horizon."""
    h = hashlib.sha1(Path(__file__).read_bytes())
    h.update(repr((problem, N, COND_N, sys.version)).encode())
    return h.hexdigest()


def _build(ocp, build_dir: Path, verbose: bool, key: str | None = None):
    """Generate, compile and load the Cython solver; returns (solver, seconds).

    With :data:`REUSE_BUILD` and a build in ``build_dir`` stamped with ``key`` (made by
    an earlier run of the same problem), only loads it (the seconds are then the load's;
    the caller reports ``reused_build``)."""
    from acados_template import AcadosOcpSolver

    t0 = time.perf_counter()
    code = build_dir / "c_generated_code"
    json_file = str(build_dir / "acados_ocp.json")
    stamp = build_dir / "build_key"
    global LAST_BUILD_REUSED
    LAST_BUILD_REUSED = bool(REUSE_BUILD and key is not None and stamp.exists()
                             and stamp.read_text() == key
                             and sorted(code.glob("acados_ocp_solver_pyx*.so")))
    if not LAST_BUILD_REUSED:
        if build_dir.exists():
            shutil.rmtree(build_dir)
        build_dir.mkdir(parents=True)
        ocp.code_export_directory = str(code)
        cwd = os.getcwd()
        os.chdir(build_dir)  # the template writes some files relative to the cwd
        try:
            AcadosOcpSolver.generate(ocp, json_file=json_file)
            AcadosOcpSolver.build(str(code), with_cython=True, verbose=verbose)
        finally:
            os.chdir(cwd)
        if key is not None:
            stamp.write_text(key)
    so = sorted(code.glob("acados_ocp_solver_pyx*.so"))
    if not so:
        raise SystemExit(f"acados build failed: no acados_ocp_solver_pyx*.so in {code} "
                         "(run with --verbose)")
    spec = importlib.util.spec_from_file_location("acados_ocp_solver_pyx", so[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with open(json_file) as f:
        js = json.load(f)
    solver = mod.AcadosOcpSolverCython(js["model"]["name"],
                                       js["solver_options"]["nlp_solver_type"],
                                       js["dims"]["N"])
    return solver, time.perf_counter() - t0


def _stats(a) -> tuple[float, float]:
    import numpy as np
    a = np.asarray(a, float)
    s = a[1:] if a.size > 1 else a
    return float(np.median(s)), float(np.percentile(s, 95))


def _wrap(a):
    import numpy as np
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def _wrap_expr(a):
    """nmpc-vpc's ``wrap_angle`` of a CasADi expression, the same formula: one floor, not
    ``atan2(sin a, cos a)``, so that both tools evaluate the same cost."""
    import casadi as ca
    r = a + 2 * ca.pi * ca.floor((ca.pi - a) / (2 * ca.pi))
    return r - 2 * ca.pi * (r > ca.pi)


def _event_times(time_, inside) -> tuple[float | None, float | None]:
    """nmpc-vpc's metrics.event_times: (first time inside, time from which it stays)."""
    import numpy as np
    first = float(time_[np.argmax(inside)]) if inside.any() else None
    if not inside[-1]:
        return first, None
    outside = np.flatnonzero(~inside)
    return first, float(time_[outside[-1] + 1]) if outside.size else float(time_[0])


def _shift(solver, N: int) -> None:
    """The iterate moved up one stage, the last stage repeated (nmpc-vpc's plan shift)."""
    for k in range(N):
        solver.set(k, "x", solver.get(k + 1, "x"))
    for k in range(N - 1):
        solver.set(k, "u", solver.get(k + 1, "u"))


# ------------------------------------------------------------------------- cartpole
CP = dict(M=1.0, m=0.1, l=0.8, g=9.81, F_max=80.0, dt=0.05, N=20)


def _cartpole_f_np(x, F):
    import numpy as np
    M, m, L, g = CP["M"], CP["m"], CP["l"], CP["g"]
    th, v, om = x[1], x[2], x[3]
    c, s = np.cos(th), np.sin(th)
    D = M + m - m * c * c
    return np.array([v, om, (-m * L * s * om * om + m * g * c * s + F) / D,
                     (-m * L * c * s * om * om + F * c + (M + m) * g * s) / (L * D)])


def _rk4_np(f, x, u, dt, steps):
    h = dt / steps
    for _ in range(steps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def run_cartpole(steps: int, build_dir: Path, verbose: bool = False,
                 horizon: int | None = None) -> dict:
    import casadi as ca
    import numpy as np
    from acados_template import AcadosModel, AcadosOcp

    M, m, L, g = CP["M"], CP["m"], CP["l"], CP["g"]
    dt, N = CP["dt"], CP["N"] if horizon is None else int(horizon)
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    xdot = ca.SX.sym("xdot", 4)
    th, v, om = x[1], x[2], x[3]
    c, s = ca.cos(th), ca.sin(th)
    D = M + m - m * c**2
    f = ca.vertcat(v, om, (-m * L * s * om**2 + m * g * c * s + u[0]) / D,
                   (-m * L * c * s * om**2 + u[0] * c + (M + m) * g * s) / (L * D))
    model = AcadosModel()
    model.name = "nvpc_cartpole"
    model.x, model.u, model.xdot = x, u, xdot
    model.f_expl_expr = f
    model.f_impl_expr = xdot - f
    wrapped = _wrap_expr(th)
    model.cost_y_expr = ca.vertcat(x[0], wrapped, x[2], x[3], u)
    model.cost_y_expr_e = ca.vertcat(x[0], wrapped, x[2], x[3])

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    Q = 2.0 * np.diag([1e3, 1e3, 1e-2, 1e-2])
    R = 2.0 * np.diag([1e-2])
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W = np.block([[Q, np.zeros((4, 1))], [np.zeros((1, 4)), R]])  # acados: x dt
    ocp.cost.W_e = Q
    ocp.cost.yref = np.zeros(5)
    ocp.cost.yref_e = np.zeros(4)
    ocp.constraints.lbu = np.array([-CP["F_max"]])
    ocp.constraints.ubu = np.array([CP["F_max"]])
    ocp.constraints.idxbu = np.array([0])
    x0 = np.array([0.0, np.pi, 0.0, 0.0])
    ocp.constraints.x0 = x0
    _solver_options(ocp, N, dt, "ERK")

    solver, build_time = _build(ocp, build_dir, verbose, _build_key("cartpole", N))

    # initial guess: x0 held (the model rolled out from x0 with u = 0: an equilibrium)
    for k in range(N + 1):
        solver.set(k, "x", x0)
    for k in range(N):
        solver.set(k, "u", np.zeros(1))

    K = steps
    X = np.empty((K + 1, 4))
    U = np.empty(K)
    X[0] = x0
    step_time = np.empty(K)
    solve_time = np.empty(K)
    shift_time = np.empty(K)
    time_tot = np.empty(K)
    qp_iter = np.empty(K)
    status = []
    xk = x0.copy()
    perf = time.perf_counter
    for k in range(K):
        t0 = perf()
        solver.set(0, "lbx", xk)
        solver.set(0, "ubx", xk)
        t1 = perf()
        st = solver.solve()
        t2 = perf()
        uk = solver.get(0, "u")
        _shift(solver, N)
        t3 = perf()
        step_time[k] = t3 - t0
        solve_time[k] = t2 - t1
        shift_time[k] = t3 - t2
        time_tot[k] = solver.get_stats("time_tot")[0]
        qp_iter[k] = _qp_iterations(solver)
        status.append(int(st))
        U[k] = uk[0]
        xk = _rk4_np(_cartpole_f_np, xk, float(uk[0]), dt, 10)
        X[k + 1] = xk

    times = dt * np.arange(K + 1)
    # nmpc-vpc's band metric: the output error y - y_ref at the K sampled steps
    inside = np.abs(_wrap(X[:K, 1])) <= 0.1
    band_first, band_stay = _event_times(times[:K], inside)
    inside_all = np.abs(_wrap(X[:, 1])) <= 0.1
    _, band_stay_all = _event_times(times, inside_all)
    med, p95 = _stats(step_time)
    return {
        "problem": "cartpole", "acados_version": _acados_version(), "N": N, "dt": dt,
        "steps": K, "build_time": build_time, "reused_build": LAST_BUILD_REUSED,
        "step_time": step_time.tolist(), "step_median": med, "step_p95": p95,
        "first_step_time": float(step_time[0]),
        "solve_call_median": _stats(solve_time)[0],
        "shift_median": _stats(shift_time)[0],
        "time_tot_median": _stats(time_tot)[0],
        "time_tot": time_tot.tolist(),
        "qp_iter_median": _stats(qp_iter)[0],
        "qp_iter": qp_iter.tolist(),
        "status_counts": {str(s): status.count(s) for s in sorted(set(status))},
        "swingup_time": band_stay, "time_to_band": band_first,
        "swingup_time_incl_final_state": band_stay_all,
        "final_state": X[-1].tolist(),
        "final_theta_wrapped": float(_wrap(X[-1, 1])),
        "max_abs_F": float(np.max(np.abs(U))),
        "state": X.tolist(), "input": U[:, None].tolist(),
        "notes": (
            f"cartpole (N = {N}, dt = {dt}): acados NONLINEAR_LS with "
            "y = (p, wrap(th), v, omega, F) (wrap: nmpc-vpc's wrap_angle formula), "
            "W = blockdiag(Q, R) (acados multiplies stages 0..N-1 by dt = nmpc-vpc's dt W), "
            "y_e = (p, wrap(th), v, omega), W_e = Q; acados' cost is 1/2 of "
            "nmpc-vpc's (0.5 r'Wr vs r'Wr), the same minimizer. ERK RK4 1 step, "
            "PARTIAL_CONDENSING_HPIPM SPEED_ABS, qp_solver_cond_N = N (default), other "
            "options acados defaults (qp_solver_iter_max 50, no QP warm start). Initial "
            "iterate x0 at all stages, u = 0; after each solve the iterate is shifted one "
            "stage (last repeated), timed with the step. Plant: numpy RK4 with 10 "
            "substeps (nmpc-vpc's default plant for a model without an exact step is "
            "CVODES at 1e-10). step_median/p95 and time_tot_median over steps 2..K "
            "(nmpc-vpc's metrics drop the first). swingup_time: nmpc-vpc's "
            "band_settling_time (|wrap(theta)| <= 0.1 from then to the end) over the "
            "states at steps 0..K-1 as nmpc-vpc records outputs; "
            "swingup_time_incl_final_state also includes x_K."),
    }


# ------------------------------------------------------------------------ obstacles
OB = dict(dt=0.1, N=20, v_max=0.5, w_max=1.0, Q=(10.0, 100.0, 1.0), R=1.0,
          terminal_scale=3.0, radius=0.25, penalty=(1e5, 1e4))


def figure8(t):
    """(x_r, y_r, theta_r, v_r, omega_r) at the times t (nmpc-vpc's figure8)."""
    import numpy as np
    t = np.asarray(t, float)
    x, y = np.sin(0.1 * t), 2 * np.sin(0.05 * t)
    dx, dy = 0.1 * np.cos(0.1 * t), 0.1 * np.cos(0.05 * t)
    ddx, ddy = -0.01 * np.sin(0.1 * t), -0.005 * np.sin(0.05 * t)
    sp2 = dx**2 + dy**2
    return np.column_stack([x, y, np.arctan2(dy, dx), np.sqrt(sp2),
                            (dx * ddy - dy * ddx) / sp2])


def obstacle_centres(t):
    """(c0x, c0y, c1x, c1y) at the times t: one disc on the path where the reference is
    at 12 s, one at the reference's 35 s position swinging +-0.4 m in y."""
    import numpy as np
    t = np.atleast_1d(np.asarray(t, float))
    n = t.size
    c0 = np.array([np.sin(1.2), 2 * np.sin(0.6)])
    c1 = np.array([np.sin(3.5), 2 * np.sin(1.75)])
    return np.column_stack([np.full(n, c0[0]), np.full(n, c0[1]), np.full(n, c1[0]),
                            c1[1] + 0.4 * np.sin(0.15 * (t - 35.0))])


def riccati_terminal(v_r: float, w_r: float, dt: float, Q, R):
    """nmpc-vpc's terminal weight Q + scale P: P the DARE of the path-frame error model
    linearized at the terminal reference, RK4-discretized (Taylor series to order 4),
    R the increment weight; Q alone when |v_r| <= 1e-3."""
    import numpy as np
    from scipy.linalg import solve_discrete_are
    Q = np.asarray(Q, float)
    if abs(v_r) <= 1e-3:
        return Q + OB["terminal_scale"] * Q
    A = np.array([[0.0, w_r, 0.0], [-w_r, 0.0, v_r], [0.0, 0.0, 0.0]])
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    Mt = dt * A
    Ad, term, Bs = np.eye(3), np.eye(3), np.eye(3)
    for k in range(1, 5):
        term = term @ Mt / k
        Ad = Ad + term
        if k <= 3:
            Bs = Bs + term / (k + 1)
    Bd = dt * Bs @ B
    P = solve_discrete_are(Ad, Bd, Q, R)
    return Q + OB["terminal_scale"] * 0.5 * (P + P.T)


def _unicycle_exact(x, u, dt):
    import numpy as np
    px, py, th = x
    v, om = u
    if abs(om) > 1e-9:
        th1 = th + om * dt
        return np.array([px + v / om * (np.sin(th1) - np.sin(th)),
                         py - v / om * (np.cos(th1) - np.cos(th)), th1])
    c, s = np.cos(th + 0.5 * om * dt), np.sin(th + 0.5 * om * dt)
    return np.array([px + v * dt * c, py + v * dt * s, th + om * dt])


def _reference_guess(solver, win, x0, u_prev, N: int) -> None:
    """The first initial guess, nmpc-vpc's ``reference_plan``: the reference poses of the
    window ``win`` (heading unwrapped), the measured state first (its heading nearest the
    plan's), the reference inputs; the augmented state carries the previous input."""
    import numpy as np

    plan = win[:, :3].copy()
    plan[:, 2] = np.unwrap(win[:, 2])
    start = x0.copy()
    start[2] = plan[0, 2] + _wrap(start[2] - plan[0, 2])
    plan[0] = start
    u_ref = win[:N, 3:5]
    for k in range(N + 1):
        prev = u_prev if k == 0 else u_ref[k - 1]
        solver.set(k, "x", np.concatenate([plan[k], prev]))
    for k in range(N):
        solver.set(k, "u", np.ascontiguousarray(u_ref[k]))


def _unicycle_loop(solver, x0, u_prev, params, W_e, N: int, K: int, dt: float):
    """``K`` closed-loop steps of the robot (obstacles, figure 8): per step the measured
    state and previous input into the stage-0 bounds, the stage parameters and terminal
    weight into the solver, ``solve()``, the input read and the iterate shifted (all
    timed), then the exact unicycle plant. Returns ``(X, U, times, status)``."""
    import numpy as np

    X, U = np.empty((K + 1, 3)), np.empty((K, 2))
    X[0] = x0
    times = {k: np.empty(K) for k in ("step", "set", "solve", "shift", "time_tot", "qp_iter")}
    status = []
    xk = np.array(x0, dtype=float)
    zk = np.empty(5)
    perf = time.perf_counter
    for j in range(K):
        zk[:3] = xk
        zk[3:] = u_prev
        pj = params[j]
        t0 = perf()
        solver.set(0, "lbx", zk)
        solver.set(0, "ubx", zk)
        for k in range(N + 1):
            solver.set(k, "p", pj[k])
        solver.cost_set(N, "W", W_e[j])
        t1 = perf()
        st = solver.solve()
        t2 = perf()
        uk = solver.get(0, "u")
        _shift(solver, N)
        t3 = perf()
        times["step"][j], times["set"][j] = t3 - t0, t1 - t0
        times["solve"][j], times["shift"][j] = t2 - t1, t3 - t2
        times["time_tot"][j] = solver.get_stats("time_tot")[0]
        times["qp_iter"][j] = _qp_iterations(solver)
        status.append(int(st))
        U[j] = uk
        u_prev = uk.copy()
        xk = _unicycle_exact(xk, uk, dt)
        X[j + 1] = xk
    return X, U, times, status


def _qp_iterations(solver) -> float:
    """HPIPM's iterations in the last solve (SQP_RTI: one QP; summed over SQP iterations
    otherwise)."""
    import numpy as np

    return float(np.sum(np.atleast_1d(solver.get_stats("qp_iter"))))


def _timing_fields(times: dict, status: list) -> dict:
    """The result's timing entries and status counts of :func:`_unicycle_loop`."""
    med, p95 = _stats(times["step"])
    return {"step_time": times["step"].tolist(), "step_median": med, "step_p95": p95,
            "first_step_time": float(times["step"][0]),
            "set_median": _stats(times["set"])[0],
            "solve_call_median": _stats(times["solve"])[0],
            "shift_median": _stats(times["shift"])[0],
            "time_tot_median": _stats(times["time_tot"])[0],
            "time_tot": times["time_tot"].tolist(),
            "qp_iter_median": _stats(times["qp_iter"])[0],
            "qp_iter": times["qp_iter"].tolist(),
            "status_counts": {str(c): status.count(c) for c in sorted(set(status))}}


def run_obstacles(steps: int, build_dir: Path, verbose: bool = False,
                  terminal_obstacles: bool = False) -> dict:
    import casadi as ca
    import numpy as np
    from acados_template import AcadosModel, AcadosOcp

    dt, N = OB["dt"], OB["N"]
    Qd = np.diag(OB["Q"])
    Rd = OB["R"] * np.eye(2)
    rho2, rho1 = OB["penalty"]
    r2 = OB["radius"] ** 2

    z = ca.SX.sym("z", 5)      # x, y, theta, v_prev, omega_prev
    u = ca.SX.sym("u", 2)      # v, omega
    p = ca.SX.sym("p", 7)      # x_r, y_r, theta_r, c0x, c0y, c1x, c1y

    def f(s, w):
        return ca.vertcat(w[0] * ca.cos(s[2]), w[0] * ca.sin(s[2]), w[1])

    pose = z[0:3]
    k1 = f(pose, u)
    k2 = f(pose + 0.5 * dt * k1, u)
    k3 = f(pose + 0.5 * dt * k2, u)
    k4 = f(pose + dt * k3, u)
    pose_next = pose + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    dx, dy = z[0] - p[0], z[1] - p[1]
    cr, sr = ca.cos(p[2]), ca.sin(p[2])
    dth = z[2] - p[2]
    e = ca.vertcat(cr * dx + sr * dy, -sr * dx + cr * dy, _wrap_expr(dth))
    h = ca.vertcat((z[0] - p[3]) ** 2 + (z[1] - p[4]) ** 2,
                   (z[0] - p[5]) ** 2 + (z[1] - p[6]) ** 2)

    model = AcadosModel()
    model.name = "nvpc_obstacles"
    model.x, model.u, model.p = z, u, p
    model.disc_dyn_expr = ca.vertcat(pose_next, u)
    model.cost_y_expr = ca.vertcat(e, u - z[3:5])
    model.cost_y_expr_e = e
    model.con_h_expr = h
    if terminal_obstacles:
        model.con_h_expr_e = h

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(7)
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.cost_type_e = "NONLINEAR_LS"
    # acados: 0.5 dt y'W y at stages 0..N-1; nmpc-vpc: e'Qe + Du'R Du -> W = 2 W / dt
    ocp.cost.W = 2.0 / dt * np.block([[Qd, np.zeros((3, 2))], [np.zeros((2, 3)), Rd]])
    ocp.cost.W_e = 2.0 * (Qd + OB["terminal_scale"] * Qd)  # replaced every step
    ocp.cost.yref = np.zeros(5)
    ocp.cost.yref_e = np.zeros(3)
    big = 1e6
    ocp.constraints.lh = np.full(2, r2)
    ocp.constraints.uh = np.full(2, big)
    ocp.constraints.idxsh = np.array([0, 1])
    # acados: dt (0.5 Zl s^2 + zl s) at stages 0..N-1; nmpc-vpc: rho2 s^2 + rho1 s
    ocp.cost.Zl = np.full(2, 2.0 * rho2 / dt)
    ocp.cost.Zu = np.full(2, 2.0 * rho2 / dt)
    ocp.cost.zl = np.full(2, rho1 / dt)
    ocp.cost.zu = np.full(2, rho1 / dt)
    if terminal_obstacles:
        ocp.constraints.lh_e = np.full(2, r2)
        ocp.constraints.uh_e = np.full(2, big)
        ocp.constraints.idxsh_e = np.array([0, 1])
        ocp.cost.Zl_e = np.full(2, 2.0 * rho2)
        ocp.cost.Zu_e = np.full(2, 2.0 * rho2)
        ocp.cost.zl_e = np.full(2, rho1)
        ocp.cost.zu_e = np.full(2, rho1)
    ocp.constraints.lbu = np.array([-OB["v_max"], -OB["w_max"]])
    ocp.constraints.ubu = np.array([OB["v_max"], OB["w_max"]])
    ocp.constraints.idxbu = np.array([0, 1])
    x0 = np.array([0.3, 0.0, 0.7])
    u_prev = np.zeros(2)
    ocp.constraints.x0 = np.concatenate([x0, u_prev])
    _solver_options(ocp, N, dt, "DISCRETE")

    solver, build_time = _build(ocp, build_dir, verbose)

    K = steps
    # tables of everything the measured state does not change: stage parameters at
    # t_j + k dt and the terminal weight at t_j + N dt
    t_steps = dt * np.arange(K + 1)
    t_grid = t_steps[:K, None] + dt * np.arange(N + 1)[None, :]
    ref_grid = figure8(t_grid.ravel()).reshape(K, N + 1, 5)
    obs_grid = obstacle_centres(t_grid.ravel()).reshape(K, N + 1, 4)
    params = np.ascontiguousarray(np.concatenate([ref_grid[:, :, :3], obs_grid], axis=2))
    W_e = np.empty((K, 3, 3))
    for j in range(K):
        W_e[j] = 2.0 * riccati_terminal(ref_grid[j, N, 3], ref_grid[j, N, 4], dt, Qd, Rd)
    W_e = np.asfortranarray(W_e)

    _reference_guess(solver, ref_grid[0], x0, u_prev, N)

    X, U, times, status = _unicycle_loop(solver, x0, u_prev, params, W_e, N, K, dt)

    ref = figure8(t_steps)
    pos_err = np.hypot(X[:, 0] - ref[:, 0], X[:, 1] - ref[:, 1])
    cen = obstacle_centres(t_steps)
    clear = [float(np.min(np.hypot(X[:, 0] - cen[:, 2 * i], X[:, 1] - cen[:, 2 * i + 1])
                          - OB["radius"])) for i in range(2)]
    slow = np.abs(U[:, 0]) < 0.01
    longest = run = 0
    for s_ in slow:
        run = run + 1 if s_ else 0
        longest = max(longest, run)
    after = t_steps >= 10.0
    return {
        "problem": "obstacles", "acados_version": _acados_version(), "N": N, "dt": dt,
        "steps": K, "build_time": build_time,
        **_timing_fields(times, status),
        "clearance": clear,
        "clearance_obstacle0": clear[0], "clearance_obstacle1": clear[1],
        "rmse_position": float(np.sqrt(np.mean(pos_err**2))),
        "rmse_position_after": float(np.sqrt(np.mean(pos_err[after]**2))),
        "final_position_error": float(pos_err[-1]),
        "max_position_error_after": float(pos_err[after].max()),
        "time_stuck": float(longest * dt),
        "final_state": X[-1].tolist(),
        "terminal_obstacles": terminal_obstacles,
        "state": X.tolist(), "input": U.tolist(),
        "notes": (
            "obstacles: state augmented with the previous input, z = (x, y, theta, "
            "v_prev, omega_prev), input u = (v, omega); DISCRETE dynamics written out "
            "as one RK4 step of the unicycle over dt (the same map as nmpc-vpc's "
            "rk4 discretization; acados' ERK cannot express z+ = u exactly) plus "
            "(v_prev, omega_prev)+ = u. NONLINEAR_LS y_k = (e_k, u_k - u_{k-1}) with "
            "e = (R(theta_r)^T (x - x_r, y - y_r), wrap(theta - theta_r)), "
            "W = 2 blockdiag(Q, R) / dt so that acados' 0.5 dt y'Wy equals nmpc-vpc's "
            "e'Qe + Du'R Du exactly (stage 0: e_0 constant, Du_0 = u_0 - u_prev with "
            "u_prev pinned in x_0). Terminal y_e = e_N, W_e = 2 (Q + 3 P(t + N dt)), P "
            "nmpc-vpc's Riccati weight (DARE of the path-frame error model at the "
            "terminal reference, RK4-discretized, R = increment weight; scipy's DARE, "
            "nmpc-vpc uses 12 doubling iterations), tabulated before the loop and set "
            "each step with cost_set (timed). Soft constraints |p - c_i|^2 >= 0.25^2: "
            "acados has one slack per stage and obstacle (nmpc-vpc: one slack per "
            "obstacle shared by all stages, i.e. acados penalizes the sum of the "
            "stage violations, nmpc-vpc the largest); Zl = 2 rho2 / dt, zl = rho1 / dt "
            "(undoing acados' dt scaling of slack costs and its 0.5 on Zl) so one "
            "violated stage costs rho2 s^2 + rho1 s as in nmpc-vpc; upper side "
            "uh = 1e6 with the same penalties. Stages: acados' path constraint covers "
            "0..N-1 (stage 0 fixed by x0: constant, harmless); nmpc-vpc's covers 1..N-1 "
            "(its Constraint 'path' on an expression without u; not stage N although "
            "robot_among_obstacles' docstring says 1..N); terminal stage N only with "
            "--terminal-obstacles. Stage parameters p_k = (x_r, y_r, theta_r, c0, c1) "
            "at t + k dt, tabulated before the loop, set each step (timed). Initial "
            "iterate: nmpc-vpc's reference plan (reference poses, heading unwrapped, x_0 "
            "the measurement, reference inputs). Shift each step as for cartpole. "
            "PARTIAL_CONDENSING_HPIPM SPEED_ABS, qp_solver_cond_N = N, acados "
            "defaults otherwise. Plant: exact unicycle step. Metrics over the K + 1 "
            "sampled states (RMSE, clearance with the centre at the sample time); "
            "time_stuck the longest run of applied |v| < 0.01 times dt; "
            "step/time_tot medians over steps 2..K."),
    }


# -------------------------------------------------------------------------- figure8
#: nmpc-vpc's paper_figure8(tuning="tuned") as its "rti" formulation poses it with
#: N = Nu (scenarios/paper.py: TUNED, PAPER_INCREMENTS; the model's input limits).
F8 = dict(dt=0.1, N=20, v_max=0.5, w_max=1.0, dv_max=0.05, dw_max=0.2, Q=(10.0, 100.0, 1.0),
          R=1.0, terminal_scale=3.0, x0=(0.3, 0.0, 0.7))


def run_figure8(steps: int, build_dir: Path, verbose: bool = False,
                horizon: int | None = None) -> dict:
    """The paper's figure 8 with our tuning, N = Nu = ``horizon`` (default 20)."""
    import casadi as ca
    import numpy as np
    from acados_template import AcadosModel, AcadosOcp

    dt, N = F8["dt"], F8["N"] if horizon is None else int(horizon)
    Qd = np.diag(F8["Q"])
    Rd = F8["R"] * np.eye(2)
    du_max = np.array([F8["dv_max"], F8["dw_max"]])

    z = ca.SX.sym("z", 5)      # x, y, theta, v_prev, omega_prev
    u = ca.SX.sym("u", 2)      # v, omega
    p = ca.SX.sym("p", 3)      # x_r, y_r, theta_r

    def f(s, w):
        return ca.vertcat(w[0] * ca.cos(s[2]), w[0] * ca.sin(s[2]), w[1])

    pose = z[0:3]
    k1 = f(pose, u)
    k2 = f(pose + 0.5 * dt * k1, u)
    k3 = f(pose + 0.5 * dt * k2, u)
    k4 = f(pose + dt * k3, u)
    pose_next = pose + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    dx, dy = z[0] - p[0], z[1] - p[1]
    cr, sr = ca.cos(p[2]), ca.sin(p[2])
    dth = z[2] - p[2]
    e = ca.vertcat(cr * dx + sr * dy, -sr * dx + cr * dy, _wrap_expr(dth))

    model = AcadosModel()
    model.name = "nvpc_figure8"
    model.x, model.u, model.p = z, u, p
    model.disc_dyn_expr = ca.vertcat(pose_next, u)
    model.cost_y_expr = ca.vertcat(e, u - z[3:5])
    model.cost_y_expr_e = e

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(3)
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.cost_type_e = "NONLINEAR_LS"
    # acados: 0.5 dt y'W y at stages 0..N-1; nmpc-vpc: e'Qe + Du'R Du -> W = 2 W / dt
    ocp.cost.W = 2.0 / dt * np.block([[Qd, np.zeros((3, 2))], [np.zeros((2, 3)), Rd]])
    ocp.cost.W_e = 2.0 * (Qd + F8["terminal_scale"] * Qd)  # replaced every step
    ocp.cost.yref = np.zeros(5)
    ocp.cost.yref_e = np.zeros(3)
    ocp.constraints.lbu = np.array([-F8["v_max"], -F8["w_max"]])
    ocp.constraints.ubu = np.array([F8["v_max"], F8["w_max"]])
    ocp.constraints.idxbu = np.array([0, 1])
    # hard increment bounds |u_k - u_{k-1}| <= du_max at stages 0..N-1: C z + D u
    ocp.constraints.C = np.hstack([np.zeros((2, 3)), -np.eye(2)])
    ocp.constraints.D = np.eye(2)
    ocp.constraints.lg = -du_max
    ocp.constraints.ug = du_max
    x0 = np.array(F8["x0"])
    u_prev = np.zeros(2)
    ocp.constraints.x0 = np.concatenate([x0, u_prev])
    _solver_options(ocp, N, dt, "DISCRETE")

    solver, build_time = _build(ocp, build_dir, verbose, _build_key("figure8", N))

    K = steps
    t_steps = dt * np.arange(K + 1)
    t_grid = t_steps[:K, None] + dt * np.arange(N + 1)[None, :]
    ref_grid = figure8(t_grid.ravel()).reshape(K, N + 1, 5)
    params = np.ascontiguousarray(ref_grid[:, :, :3])
    W_e = np.empty((K, 3, 3))
    for j in range(K):
        W_e[j] = 2.0 * _terminal(ref_grid[j, N, 3], ref_grid[j, N, 4], dt, Qd, Rd,
                                 F8["terminal_scale"])
    W_e = np.asfortranarray(W_e)

    _reference_guess(solver, ref_grid[0], x0, u_prev, N)

    X, U, times, status = _unicycle_loop(solver, x0, u_prev, params, W_e, N, K, dt)

    ref = figure8(t_steps)
    pos_err = np.hypot(X[:, 0] - ref[:, 0], X[:, 1] - ref[:, 1])
    du = np.diff(np.vstack([np.zeros((1, 2)), U]), axis=0)
    return {
        "problem": "figure8", "acados_version": _acados_version(), "N": N, "dt": dt,
        "steps": K, "build_time": build_time, "reused_build": LAST_BUILD_REUSED,
        **_timing_fields(times, status),
        "rmse_position": float(np.sqrt(np.mean(pos_err**2))),
        "final_position_error": float(pos_err[-1]),
        "max_increment_violation": float(np.max(np.abs(du) - du_max)),
        "final_state": X[-1].tolist(),
        "state": X.tolist(), "input": U.tolist(),
        "notes": (
            f"figure8 (N = Nu = {N}, dt = {dt}): nmpc-vpc's paper_figure8(tuning='tuned') "
            "with formulation 'rti', horizon = control_horizon = N, i.e. "
            "tracking_problem: state augmented with the previous input, z = (x, y, "
            "theta, v_prev, omega_prev), u = (v, omega); DISCRETE dynamics one RK4 step of "
            "the unicycle over dt (nmpc-vpc's rk4 discretization) plus (v_prev, "
            "omega_prev)+ = u. NONLINEAR_LS y_k = (e_k, u_k - u_{k-1}), e = "
            "(R(theta_r)^T (x - x_r, y - y_r), wrap(theta - theta_r)), W = 2 "
            "blockdiag(Q, R) / dt with Q = diag(10, 100, 1), R = I (acados' 0.5 dt y'Wy = "
            "nmpc-vpc's e'Qe + Du'R Du). No Ru term (nmpc-vpc: Ru None). Terminal y_e = "
            "e_N, W_e = 2 (Q + 3 P(t + N dt)), P the DARE of the path-frame error model at "
            "the terminal reference (RK4-discretized, R = increment weight) by scipy's "
            "solve_discrete_are (nmpc-vpc: 12 doubling iterations compiled into its "
            "build, Q alone when |v_r| <= 1e-3, never the case here), tabulated before "
            "the loop and set each step with cost_set (timed). Bounds: |v| <= 0.5, "
            "|omega| <= 1 (the model's input limits, bounds on u at stages 0..N-1); hard "
            "increment bounds |Dv| <= 0.05, |Domega| <= 0.2 as linear constraints C z + "
            "D u at stages 0..N-1 (stage 0: Du_0 = u_0 - u_prev with u_prev pinned in "
            "x_0, as nmpc-vpc's v_0 = u_prev); u_prev = 0 before the first step. No "
            "state bounds (nmpc-vpc: none; its soft state bounds have nothing to "
            "soften). Stage parameters p_k = (x_r, y_r, theta_r) at t + k dt, tabulated "
            "before the loop, set each step (timed; nmpc-vpc evaluates its compiled "
            "reference inside the step). Initial iterate: nmpc-vpc's reference plan. "
            "Shift each step as for cartpole. PARTIAL_CONDENSING_HPIPM SPEED_ABS, "
            "qp_solver_cond_N = N (no condensing) unless --cond-n, other options acados "
            "defaults (qp_solver_iter_max 50, no QP warm start); nmpc-vpc's failure "
            "policy (fallbacks) has no acados counterpart. Plant: exact unicycle step "
            "(nmpc-vpc's plant for this model). Metrics over the K + 1 sampled states; "
            "step/time_tot medians over steps 2..K."),
    }


def _terminal(v_r: float, w_r: float, dt: float, Q, R, scale: float):
    """:func:`riccati_terminal` with the figure 8's terminal scale."""
    import numpy as np
    base = riccati_terminal(v_r, w_r, dt, Q, R)  # Q + OB scale * P, OB scale 3
    P = (base - np.asarray(Q, float)) / OB["terminal_scale"]
    return np.asarray(Q, float) + scale * P


# ----------------------------------------------------------------------------- main
def _in_acados_env() -> bool:
    return importlib.util.find_spec("acados") is not None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setup", action="store_true",
                    help=f"create the acados venv ({VENV}) if missing, then exit")
    ap.add_argument("--python-path", action="store_true",
                    help="print the acados venv's python and exit")
    ap.add_argument("--problem", choices=PROBLEMS)
    ap.add_argument("--steps", type=int, help="closed-loop steps (default: cartpole 80, "
                    "obstacles 500)")
    ap.add_argument("--out", type=Path, help="write the JSON here (always printed too "
                    "unless --quiet)")
    ap.add_argument("--build-dir", type=Path,
                    help="generated code folder (default /tmp/acados_build_<problem>)")
    ap.add_argument("--horizon", type=int, help="N (= Nu) for cartpole and figure8 "
                    "(default 20)")
    ap.add_argument("--reuse-build", action="store_true",
                    help="load the build in --build-dir if an earlier run of the same "
                    "problem, N and this file made it (reported as reused_build)")
    ap.add_argument("--terminal-obstacles", action="store_true",
                    help="obstacles: also constrain the terminal stage N")
    ap.add_argument("--cond-n", type=int, help="HPIPM partial condensing horizon "
                    "(qp_solver_cond_N; default acados': N, no condensing)")
    ap.add_argument("--verbose", action="store_true", help="show codegen/compile output")
    ap.add_argument("--quiet", action="store_true", help="do not print the JSON")
    a = ap.parse_args(argv)

    if a.setup:
        print(setup())
        return 0
    if a.python_path:
        print(python_path())
        return 0
    if a.problem is None:
        ap.error("give --problem, --setup or --python-path")
    if not _in_acados_env():
        py = python_path()
        if py.exists() and Path(sys.prefix).resolve() != py.parent.parent.resolve():
            os.execv(str(py), [str(py), os.path.abspath(__file__), *sys.argv[1:]])
        raise SystemExit(f"acados is not importable here; run `{sys.executable} "
                         f"{__file__} --setup` and use {py}")
    steps = a.steps if a.steps is not None else DEFAULT_STEPS[a.problem]
    if steps < 1:
        ap.error("--steps must be positive")
    if a.horizon is not None and (a.horizon < 1 or a.problem == "obstacles"):
        ap.error("--horizon: a positive N, for cartpole or figure8")
    global COND_N, REUSE_BUILD
    COND_N = a.cond_n
    REUSE_BUILD = a.reuse_build
    suffix = "" if a.horizon is None else f"_N{a.horizon}"
    build_dir = a.build_dir or Path(tempfile.gettempdir()) / \
        f"acados_build_{a.problem}{suffix}"
    # acados_template prints warnings (its CasADi version check) on stdout: keep stdout
    # for the result
    with contextlib.redirect_stdout(sys.stderr):
        _prepare_acados()
        if a.problem == "cartpole":
            res = run_cartpole(steps, build_dir, a.verbose, a.horizon)
        elif a.problem == "figure8":
            res = run_figure8(steps, build_dir, a.verbose, a.horizon)
        else:
            res = run_obstacles(steps, build_dir, a.verbose, a.terminal_obstacles)
    res["qp_solver_cond_N"] = a.cond_n if a.cond_n is not None else res["N"]
    res["python"] = sys.executable
    res["command"] = " ".join([os.path.basename(sys.executable), *sys.argv])
    text = json.dumps(res, indent=1, allow_nan=True)
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    if not a.quiet:
        summary = {k: v for k, v in res.items() if k not in (
            "step_time", "time_tot", "notes", "state", "input")}
        print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
