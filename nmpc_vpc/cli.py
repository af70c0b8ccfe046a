"""The ``nmpc-vpc`` command line.

User mistakes (unknown solver, scenario, bad horizon, ...) print one line naming the
legal values and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from .errors import NmpcVpcError

EPILOG_SOLVERS = """examples:
  nmpc-vpc solvers
  nmpc-vpc solvers --qpsolvers      # also list qpsolvers:<name> back-ends
"""


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2."""


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join([line, sep, *body])


def cmd_solvers(args: argparse.Namespace) -> int:
    from .solvers import available_solvers, solver_info

    def yes(flag: bool) -> str:
        return "yes" if flag else "-"

    rows = []
    for name in available_solvers(include_qpsolvers=args.qpsolvers):
        info = solver_info(name)
        rows.append([name, info.kind, info.version or "?", yes(info.warm_start), yes(info.duals),
                     yes(info.detects_infeasibility), yes(info.stateful_update),
                     "sparse" if info.sparse else "dense", yes(info.neural)])
    print(_table(rows, ["solver", "kind", "version", "warm", "duals", "infeas.", "stateful",
                        "matrices", "neural"]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nmpc-vpc`` (exposed for documentation and tests)."""
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="nmpc-vpc",
        description="Nonlinear MPC with pluggable QP solvers; reproduces Hu et al. (2019).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"nmpc-vpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("solvers", help="list the solver registry with versions and capabilities",
                       description="List the registered QP back-ends.", epilog=EPILOG_SOLVERS,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--qpsolvers", action="store_true",
                   help="also list the solvers reachable as qpsolvers:<name>")
    p.set_defaults(func=cmd_solvers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nmpc-vpc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return func(args)
    except (UsageError, NmpcVpcError) as exc:
        print(f"nmpc-vpc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
