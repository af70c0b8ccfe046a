"""The Riccati recursion written out for given sizes (docs/formulation.md §12.9).

:func:`unrolled_source` writes the two stage loops of the ``"riccati"`` kernels that
every Newton LQ runs, the factorization :func:`~.riccati_kernels._factor` and the
solve :func:`~.riccati_kernels._solve`, as straight-line code for ``nx`` states and
``nu`` inputs: each stage's entries are local scalars, summed in the order of the
template's loops, so the two give the same bits. What that buys: numba passes arrays
as pointers the compiler must assume may alias, so each store into one array makes it
load the others again, and a loop over a few entries leaves most of the machine idle;
scalars live in registers and the compiler schedules a stage's few hundred operations
at once (about 3x on the factorization for 4 states and 1 input, measured).

The code grows like the cube of the stage's size (:func:`factor_products`), and its
compilation with it; above :data:`MAX_PRODUCTS` products the template's loops are kept
(:func:`unrolls`). (Written out, a stage of 5 states and 20 inputs, a block of 10 stages
of the figure 8, §12.8, took 115 s to compile.)
"""

from __future__ import annotations

from collections.abc import Iterable

#: The most products of a stage's factorization written out: 4 states and 1 input (the
#: cart-pole) take 150, 5 and 2 (the figure 8) 356, 8 and 2 take 1169. Written out, a
#: stage compiles slower (each function about 1 s more at 4 and 1, 2 s at 5 and 2, 3 s at
#: 8 and 2, measured), and numba compiles it again into each caller; the figure 8's first
#: controller took 48.4-48.8 s against 41.5-42.5 s with loops, for an interior-point
#: iteration 20 % faster where the ALM does most of the work. So only the smallest stages,
#: whose loops are shortest, are written out.
MAX_PRODUCTS = 200


def factor_products(nx: int, nu: int) -> int:
    """The products of one stage of the factorization: ``P A``, ``P B``, ``B'P B``,
    ``B'P A``, the Cholesky factor of ``R_k``, ``L^-1 S_k``, and ``P_k``'s triangle."""
    return (nx ** 3 + 2 * nx * nx * nu + nu * nu * nx + nu ** 3 // 6
            + nu * (nu - 1) // 2 * nx + nx * (nx + 1) // 2 * (nx + nu))


def unrolls(nx: int, nu: int) -> bool:
    """Whether the kernels of these sizes get the straight-line stage loops."""
    return nx >= 1 and nu >= 1 and factor_products(nx, nu) <= MAX_PRODUCTS


def _sum(first: str, terms: Iterable[str], sign: str = "+") -> str:
    """``first`` then each term added (or subtracted), left to right as the loops do."""
    out = first
    for t in terms:
        out = f"{out} {sign} {t}" if out else (t if sign == "+" else f"-{t}")
    return out or "0.0"


def _factor_source(nx: int, nu: int) -> list[str]:
    rx, ru = range(nx), range(nu)
    out = [
        "@njit(cache=True, nogil=True)",
        "def _factor(A, B, Qt, Rt, St, P, L, Ls, PA, PB, Rk, N):  # pragma: no cover - compiled",
        f'    """:func:`_factor` of the template, written out for {nx} states and {nu} '
        'inputs (the scratch ``PA, PB, Rk`` is unused)."""',
        "    for i in range(NX):",
        "        for j in range(NX):",
        "            P[N, i, j] = Qt[N, i, j]",
        "    for k in range(N - 1, -1, -1):",
    ]
    body = out.append
    for i in rx:
        body("        " + "; ".join(f"p{i}_{m} = P[k + 1, {i}, {m}]" for m in rx))
    for m in rx:
        body("        " + "; ".join([f"a{m}_{j} = A[k, {m}, {j}]" for j in rx]
                                    + [f"b{m}_{j} = B[k, {m}, {j}]" for j in ru]))
    for i in rx:  # P_{k+1} A and P_{k+1} B
        for j in rx:
            body(f"        pa{i}_{j} = " + _sum("", (f"p{i}_{m} * a{m}_{j}" for m in rx)))
        for j in ru:
            body(f"        pb{i}_{j} = " + _sum("", (f"p{i}_{m} * b{m}_{j}" for m in rx)))
    for i in ru:  # R_k + B' P B and S_k + B' P A
        for j in ru:
            body(f"        r{i}_{j} = " + _sum(f"Rt[k, {i}, {j}]",
                                              (f"b{m}_{i} * pb{m}_{j}" for m in rx)))
        for j in rx:
            body(f"        s{i}_{j} = " + _sum(f"St[k, {i}, {j}]",
                                              (f"b{m}_{i} * pa{m}_{j}" for m in rx)))
    for j in ru:  # the template's cholesky(R_k)
        body("        d = " + _sum(f"r{j}_{j}", (f"l{j}_{c} * l{j}_{c}" for c in range(j)), "-"))
        body("        if not d > 1e-300:")
        body("            return False")
        body(f"        l{j}_{j} = math.sqrt(d)")
        for i in range(j + 1, nu):
            body(f"        l{i}_{j} = ("
                 + _sum(f"r{i}_{j}", (f"l{i}_{c} * l{j}_{c}" for c in range(j)), "-")
                 + f") / l{j}_{j}")
    for i in ru:
        body("        " + "; ".join(f"L[k, {i}, {j}] = " + (f"l{i}_{j}" if j <= i else "0.0")
                                    for j in ru))
    for i in ru:  # L^-1 S_k, row by row
        body(f"        d = 1.0 / l{i}_{i}")
        for j in rx:
            body(f"        ls{i}_{j} = ("
                 + _sum(f"s{i}_{j}", (f"l{i}_{m} * ls{m}_{j}" for m in range(i)), "-")
                 + ") * d")
        body("        " + "; ".join(f"Ls[k, {i}, {j}] = ls{i}_{j}" for j in rx))
    for i in rx:  # P_k: its lower triangle, mirrored
        for j in range(i + 1):
            expr = _sum(f"Qt[k, {i}, {j}]", (f"a{m}_{i} * pa{m}_{j}" for m in rx))
            expr = _sum(expr, (f"ls{m}_{i} * ls{m}_{j}" for m in ru), "-")
            body(f"        v = {expr}")
            body(f"        P[k, {i}, {j}] = v" + (f"; P[k, {j}, {i}] = v" if j < i else ""))
    body("    return True")
    return out


def _solve_source(nx: int, nu: int) -> list[str]:
    rx, ru = range(nx), range(nu)
    out = [
        "@njit(cache=True, nogil=True)",
        "def _solve(A, B, P, p, L, Ls, ls, gx, gu, e, dx, du, ynew, L0, h, v, fix0, N",
        "           ):  # pragma: no cover - compiled",
        f'    """:func:`_solve` of the template, written out for {nx} states and {nu} '
        'inputs (the scratch ``h, v`` is unused)."""',
        "    for i in range(NX):",
        "        p[N, i] = gx[N, i]",
        "    for k in range(N - 1, -1, -1):",
    ]
    body = out.append
    for i in rx:  # h = p_{k+1} + P_{k+1} e_k
        body(f"        h{i} = " + _sum(f"p[k + 1, {i}]", (f"P[k + 1, {i}, {j}] * e[k, {j}]"
                                                           for j in rx)))
    for i in ru:  # L^-1 (g_u + B' h)
        body(f"        w{i} = " + _sum(f"gu[k, {i}]", (f"B[k, {m}, {i}] * h{m}" for m in rx)))
    for i in ru:
        body(f"        w{i} = ("
             + _sum(f"w{i}", (f"L[k, {i}, {c}] * w{c}" for c in range(i)), "-")
             + f") / L[k, {i}, {i}]")
        body(f"        ls[k, {i}] = w{i}")
    for i in rx:  # p_k = g_x + A' h - (L^-1 S)' w
        expr = _sum(f"gx[k, {i}]", (f"A[k, {m}, {i}] * h{m}" for m in rx))
        body(f"        p[k, {i}] = " + _sum(expr, (f"Ls[k, {m}, {i}] * w{m}" for m in ru), "-"))
    out += [
        "    if fix0:",
        "        for i in range(NX):",
        "            dx[0, i] = 0.0",
        "    else:  # x0 free: P_0 dx_0 = -p_0",
        "        if not cholesky(P[0], L0, NX):",
        "            return False",
        "        for i in range(NX):",
        "            dx[0, i] = -p[0, i]",
        "        _lower_solve(L0, dx[0], NX)",
        "        _upper_solve(L0, dx[0], NX)",
        "    " + "; ".join(f"x{i} = dx[0, {i}]" for i in rx),
        "    for k in range(N):",
    ]
    for i in ru:  # du = -L^-T (ls + (L^-1 S) dx)
        body(f"        w{i} = " + _sum(f"ls[k, {i}]", (f"Ls[k, {i}, {j}] * x{j}" for j in rx)))
    for i in reversed(ru):
        body(f"        w{i} = ("
             + _sum(f"w{i}", (f"L[k, {c}, {i}] * w{c}" for c in range(i + 1, nu)), "-")
             + f") / L[k, {i}, {i}]")
    for i in ru:
        body(f"        w{i} = -w{i}")
        body(f"        du[k, {i}] = w{i}")
    for i in rx:  # dx_{k+1} = e + A dx + B du
        expr = _sum(f"e[k, {i}]", (f"A[k, {i}, {j}] * x{j}" for j in rx))
        body(f"        n{i} = " + _sum(expr, (f"B[k, {i}, {j}] * w{j}" for j in ru)))
    body("        " + "; ".join(f"x{i} = n{i}" for i in rx))
    body("        " + "; ".join(f"dx[k + 1, {i}] = x{i}" for i in rx))
    for i in rx:  # the dynamics multipliers: p_{k+1} + P_{k+1} dx_{k+1}
        body(f"        ynew[k, {i}] = " + _sum(f"p[k + 1, {i}]",
                                               (f"P[k + 1, {i}, {j}] * x{j}" for j in rx)))
    body("    return True")
    return out


def unrolled_source(nx: int, nu: int) -> str:
    """``_factor`` and ``_solve`` written out for ``nx`` states and ``nu`` inputs, to
    stand in the template between its ``@unrolled`` and ``@end-unrolled`` lines."""
    lines = ["# Written out by nmpc_vpc.solvers.riccati_unrolled for these sizes (§12.9)."]
    lines += [*_factor_source(nx, nu), "", "", *_solve_source(nx, nu), "", ""]
    return "\n".join(lines) + "\n"
