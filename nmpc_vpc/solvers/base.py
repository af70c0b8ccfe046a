"""The contract between nmpc-vpc and a QP back-end.

A back-end is a small class: it sets up a workspace for a :class:`~nmpc_vpc.QP`,
optionally updates it in place for a QP of the same structure, and solves, returning
a :class:`RawSolution` in qpsolvers' dual sign convention. It does not time itself,
check residuals or decide the final status: :class:`~nmpc_vpc.solvers.Solver` does
that, identically for every back-end.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..checks import is_integer
from ..errors import SolverOptionError
from ..qp import QP
from .result import RawSolution, WarmStart

#: The ``package`` of the back-ends that ship with nmpc-vpc (their version is ours).
OWN_PACKAGE = "nmpc-vpc"


@dataclass(frozen=True)
class SolverInfo:
    """Capabilities of a back-end: the table the tests and the CLI are driven by.

    Attributes
    ----------
    name : str
        Registry name.
    kind : str
        Algorithm family ("active-set", "interior-point", "ADMM", "neural", ...).
    package : str or None
        The distribution that provides it (for the version and install hints):
        ``"nmpc-vpc"`` for the back-ends that ship with it; None for a plug-in loaded
        from an entry point means the distribution that declares the entry point.
    module : str or None
        Python module that must be importable for the back-end to be available.
    warm_start : bool
        Uses a primal (and dual) warm start.
    duals : bool
        Returns multipliers (needed to certify optimality).
    detects_infeasibility : bool
        Reports primal/dual infeasibility rather than running out of iterations.
    stateful_update : bool
        Updates its workspace in place between QPs of the same structure.
    sparse : bool
        Works on sparse matrices natively.
    dense : bool
        Works on dense matrices natively.
    neural : bool
        A neural-dynamic (ODE) solver.
    time_limit : bool
        Enforces ``time_limit`` itself; otherwise it is checked after the solve.
    structured : bool
        Solves stage-structured QPs (:class:`~nmpc_vpc.ocp_qp.OcpQP`) itself; the others
        get an OcpQP assembled sparse (docs/formulation.md §12). With neither ``sparse``
        nor ``dense`` it solves only those (:attr:`structured_only`).
    convergent : bool
        Converges to the KKT point of every convex QP it accepts. False for faithful
        reproductions of published methods that cannot (the paper's eq. 35): from
        those, tests expect honest non-solved statuses, not answers.
    description : str
        One line for tables.
    """

    name: str
    kind: str
    package: str | None
    module: str | None
    warm_start: bool
    duals: bool
    detects_infeasibility: bool
    stateful_update: bool
    sparse: bool
    dense: bool
    neural: bool = False
    time_limit: bool = False
    convergent: bool = True
    structured: bool = False
    description: str = ""

    @property
    def structured_only(self) -> bool:
        """Solves stage-structured QPs only (``"riccati"``): a controller with it builds
        the structured QP, and a general QP is refused."""
        return self.structured and not (self.sparse or self.dense)

    @property
    def version(self) -> str | None:
        """Installed version of ``package`` (None if unknown or not installed): for the
        back-ends that ship with nmpc-vpc (``package="nmpc-vpc"``) nmpc-vpc's, for a
        plug-in loaded from an entry point its own distribution's."""
        if self.package is None:
            return None
        if self.package == OWN_PACKAGE:
            from .. import __version__

            return __version__
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version(self.package)
        except PackageNotFoundError:
            return None

    def as_dict(self) -> dict[str, Any]:
        """Plain dict, including the version (for JSON and tables)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["version"] = self.version
        return out


@dataclass(frozen=True)
class SolverOptions:
    """The option vocabulary shared by every back-end.

    Attributes
    ----------
    tol : float
        Absolute tolerance on our residuals; mapped onto each back-end's own
        tolerances (as qpbenchmark's ``set_eps_abs`` does, relative ones set to 0).
    max_iter : int or None
        Iteration cap (None: the back-end's default).
    time_limit : float or None
        Seconds (None: no limit).
    verbose : bool
        Let the back-end print. Off by default: no banners, no per-solve lines.
    native : dict
        Back-end specific options, checked against the back-end's own list.
    """

    tol: float = 1e-6
    max_iter: int | None = None
    time_limit: float | None = None
    verbose: bool = False
    native: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.tol, (int, float)) and math.isfinite(self.tol) and self.tol > 0):
            raise SolverOptionError(f"tol = {self.tol!r}: it must be a positive finite number "
                                    "(absolute tolerance on the KKT residuals, e.g. 1e-6).")
        if self.max_iter is not None and (not is_integer(self.max_iter) or self.max_iter < 1):
            raise SolverOptionError(f"max_iter = {self.max_iter!r}: it must be a positive "
                                    "integer, or None for the solver's default.")
        if self.time_limit is not None and not (
            isinstance(self.time_limit, (int, float)) and self.time_limit > 0
        ):
            raise SolverOptionError(f"time_limit = {self.time_limit!r}: it must be a positive "
                                    "number of seconds, or None for no limit.")
        if not isinstance(self.verbose, (bool, np.bool_)):
            raise SolverOptionError(f"verbose = {self.verbose!r}: it must be True or False.")


COMMON_OPTIONS = ("tol", "max_iter", "time_limit", "warm_start", "verbose")

# The common options native_settings maps, and how their values are converted.
_CONVERT: dict[str, Callable[[Any], Any]] = {
    "tol": lambda v: v, "verbose": bool, "max_iter": int, "time_limit": float,
}


def native_settings(options: SolverOptions, table: Mapping[str, str | tuple[str, ...]],
                    fixed: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A back-end's own settings for ``options``, built from its table of names.

    Parameters
    ----------
    options : SolverOptions
        The options of the solve.
    table : mapping
        The back-end's setting name, or tuple of names (each gets the same value), for
        each common option it maps: keys among ``"tol"``, ``"verbose"``, ``"max_iter"``
        and ``"time_limit"``. A common option missing from the table is not passed on.
    fixed : mapping, optional
        Settings that do not depend on ``options`` (relative tolerances set to 0, ...).

    Returns
    -------
    dict
        ``fixed``, then the settings of ``tol``, ``verbose`` (as bool), ``max_iter`` (as
        int) and ``time_limit`` (as float; these two only when not None), then
        ``options.native``, which overrides all of them.

    Examples
    --------
    >>> native_settings(SolverOptions(tol=1e-8, max_iter=100),
    ...                 {"tol": ("eps_abs",), "max_iter": "max_iter"}, {"eps_rel": 0.0})
    {'eps_rel': 0.0, 'eps_abs': 1e-08, 'max_iter': 100}
    """
    unknown = set(table) - set(_CONVERT)
    if unknown:
        raise ValueError(f"native_settings maps {', '.join(_CONVERT)}, not "
                         f"{', '.join(sorted(unknown))}.")
    settings: dict[str, Any] = dict(fixed or {})
    for option, convert in _CONVERT.items():
        value = getattr(options, option)
        if value is None:
            continue
        names = table.get(option, ())
        for name in (names,) if isinstance(names, str) else names:
            settings[name] = convert(value)
    settings.update(options.native)
    return settings


class Backend(abc.ABC):
    """Base class of a QP back-end (see the module docstring).

    Subclasses set ``info`` and implement :meth:`setup` and :meth:`solve`; stateful
    ones also implement :meth:`update`. Register one with
    :func:`nmpc_vpc.register_solver`.
    """

    info: ClassVar[SolverInfo]

    def __init__(self, options: SolverOptions) -> None:
        self.options = options
        self.validate_native(dict(options.native))
        #: Set by the Solver before each :meth:`solve`: the QP is on the same horizon as
        #: the last one (a later QP of one SQP step), so multipliers a back-end carries
        #: from solve to solve are not shifted one stage (as between control steps).
        self.same_horizon = False

    @classmethod
    def native_options(cls) -> Mapping[str, str]:
        """Back-end specific option names (mapped to a short description)."""
        return {}

    def validate_native(self, native: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        """Check the values of back-end specific options; raise SolverOptionError."""

    @abc.abstractmethod
    def setup(self, qp: QP) -> None:
        """Build a fresh workspace for ``qp``."""

    def update(self, qp: QP) -> bool:
        """Update the workspace in place for ``qp``; False if its structure differs.

        The default (a stateless back-end) always answers False, so every solve sets up.
        """
        return False

    @abc.abstractmethod
    def solve(self, warm: WarmStart | None) -> RawSolution:
        """Solve the QP last given to :meth:`setup` or :meth:`update`."""

    @property
    def enforces_time_limit(self) -> bool:
        """Whether this workspace stops a solve at ``time_limit`` itself (else the
        :class:`~nmpc_vpc.solvers.Solver` checks the time after the fact):
        :attr:`SolverInfo.time_limit`, unless a back-end says otherwise for the QP it
        was set up for."""
        return self.info.time_limit
