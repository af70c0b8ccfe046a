"""The solver registry: built-in back-ends, plug-ins, and ``qpsolvers:<name>``.

Built-ins are declared here with their capabilities and imported only when first
used, so that ``import nmpc_vpc`` does not pay for every solver library. Third-party
back-ends register through :func:`register_solver` or the entry-point group
``nmpc_vpc.solvers`` (each entry point names a :class:`Backend` subclass).

Plug-ins are loaded when a name is asked for that is not registered yet, or when the
registry is listed, and never while ``nmpc_vpc`` itself is being imported: a plug-in
does ``import nmpc_vpc as nv`` and subclasses ``nv.Backend``, which needs the package
whole. Looking up a registered name (a built-in back-end's module does, for its own
capabilities, when it is imported) does not load them.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points

from ..errors import UnknownSolverError
from .base import OWN_PACKAGE, Backend, SolverInfo

ENTRY_POINT_GROUP = "nmpc_vpc.solvers"
QPSOLVERS_PREFIX = "qpsolvers:"


@dataclass
class _Entry:
    info: SolverInfo
    load: Callable[[], type[Backend]]


def _lazy(path: str) -> Callable[[], type[Backend]]:
    module, cls = path.split(":")

    def load() -> type[Backend]:
        return getattr(importlib.import_module(module, __package__), cls)

    return load


_BUILTINS = [
    (SolverInfo("daqp", "dual active set (C)", "daqp", "daqp", warm_start=True, duals=True,
                detects_infeasibility=True, stateful_update=True, sparse=False, dense=True,
                time_limit=True, description="DAQP dual active-set solver (C, dense)"),
     ".daqp_backend:DAQPBackend"),
    (SolverInfo("osqp", "ADMM, with polishing", "osqp", "osqp", warm_start=True, duals=True,
                detects_infeasibility=True, stateful_update=True, sparse=True, dense=False,
                time_limit=True, description="OSQP operator-splitting solver, with polishing"),
     ".osqp_backend:OSQPBackend"),
    (SolverInfo("clarabel", "interior point (Rust)", "clarabel", "clarabel", warm_start=False,
                duals=True, detects_infeasibility=True, stateful_update=True, sparse=True,
                dense=False, time_limit=True,
                description="Clarabel interior-point conic solver (Rust)"),
     ".clarabel_backend:ClarabelBackend"),
    (SolverInfo("proxsuite", "prox. augmented Lagrangian", "proxsuite", "proxsuite",
                warm_start=True, duals=True, detects_infeasibility=True, stateful_update=True,
                sparse=False, dense=True, time_limit=False,
                description="ProxSuite ProxQP, dense backend"),
     ".proxsuite_backend:ProxSuiteBackend"),
    (SolverInfo("riccati", "Riccati: ALM Newton, interior point", OWN_PACKAGE, None,
                warm_start=False, duals=True, detects_infeasibility=False,
                stateful_update=True, sparse=False, dense=False, structured=True,
                time_limit=False,
                description="stage-structured QPs: augmented-Lagrangian semismooth Newton, "
                            "falling back to a primal-dual interior point, each Newton step "
                            "one Riccati recursion (docs/formulation.md §12.2)"),
     ".riccati:RiccatiBackend"),
    (SolverInfo("vpcdnn", "neural: corrected VPCDNN", OWN_PACKAGE, None,
                warm_start=True, duals=True, detects_infeasibility=False,
                stateful_update=True, sparse=False, dense=True, neural=True, time_limit=True,
                structured=True,
                description="corrected VPCDNN: varying-gain zeroing dynamics on the "
                            "smoothed Fischer-Burmeister KKT map (docs/formulation.md §7); "
                            "on a stage-structured QP each step is a Riccati recursion "
                            "(§12.7)"),
     ".vpcdnn:VPCDNNBackend"),
    (SolverInfo("vpcdnn-paper", "neural: eq. (35) as printed", OWN_PACKAGE, None,
                warm_start=True, duals=True, detects_infeasibility=False, stateful_update=True,
                sparse=False, dense=True, neural=True, time_limit=True, convergent=False,
                description="VPCDNN eq. (35) as printed, for comparison (§6)"),
     ".vpcdnn:VPCDNNPaperBackend"),
    (SolverInfo("grnn", "neural: gradient network", OWN_PACKAGE, None,
                warm_start=True, duals=True, detects_infeasibility=False, stateful_update=True,
                sparse=False, dense=True, neural=True, time_limit=True,
                description="projected primal-dual gradient network, constant gain (§8.1)"),
     ".grnn:GRNNBackend"),
    (SolverInfo("grnn-paper", "neural: gradient on W p = l", OWN_PACKAGE,
                None, warm_start=True, duals=True, detects_infeasibility=False,
                stateful_update=True, sparse=False, dense=True, neural=True, time_limit=True,
                convergent=False, description="gradient network on the paper's W p = l (§8.2)"),
     ".grnn:GRNNPaperBackend"),
]

_registry: dict[str, _Entry] = {
    info.name: _Entry(info, _lazy(path)) for info, path in _BUILTINS
}
_plugins_loaded = False
#: Names registered from entry points (what :func:`reset_plugins` forgets).
_from_plugins: set[str] = set()


def _package_initializing() -> bool:
    """Whether ``import nmpc_vpc`` is still running (a plug-in could not use it yet)."""
    spec = getattr(sys.modules.get(__package__.partition(".")[0]), "__spec__", None)
    return bool(getattr(spec, "_initializing", False))


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded or _package_initializing():
        return  # once; and not before the package is whole (tried again at the next call)
    _plugins_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            backend = ep.load()
            info = getattr(backend, "info", None)
            entry = _registry.get(getattr(info, "name", ep.name))
            if entry is not None and entry.info is info:
                continue  # the plug-in registered itself when it was imported
            dist = getattr(ep, "dist", None)
            if isinstance(info, SolverInfo) and info.package is None and dist is not None:
                # Its version is its distribution's, not nmpc-vpc's.
                backend.info = dataclasses.replace(info, package=dist.name)
            _from_plugins.add(register_solver(backend, replace=False).name)
        except Exception as exc:  # a broken plug-in must not break the toolkit
            warnings.warn(f"nmpc-vpc: solver plug-in {ep.name!r} ({ep.value}) could not be "
                          f"loaded: {exc}", RuntimeWarning, stacklevel=2)


def reset_plugins() -> list[str]:
    """Forget the plug-ins loaded from entry points, so that the next lookup loads them
    again (after installing one in a running session, and in tests).

    Returns the names it unregistered.
    """
    global _plugins_loaded
    names = sorted(_from_plugins)
    for name in names:
        _registry.pop(name, None)
    _from_plugins.clear()
    _plugins_loaded = False
    return names


def register_solver(backend: type[Backend], *, replace: bool = False) -> SolverInfo:
    """Add a back-end to the registry under ``backend.info.name``.

    Parameters
    ----------
    backend : Backend subclass
        A class with an ``info`` :class:`SolverInfo` and the :class:`Backend` methods.
    replace : bool, default False
        Allow replacing an existing entry of the same name.

    Returns
    -------
    SolverInfo
        The registered capabilities.
    """
    if not (isinstance(backend, type) and issubclass(backend, Backend)):
        raise TypeError(f"register_solver expects a Backend subclass, got {backend!r}.")
    info = getattr(backend, "info", None)
    if not isinstance(info, SolverInfo):
        raise TypeError(f"{backend.__name__}.info must be a SolverInfo.")
    if info.name.startswith(QPSOLVERS_PREFIX):
        raise ValueError(f"solver names starting with {QPSOLVERS_PREFIX!r} are reserved.")
    if info.name in _registry and not replace:
        raise ValueError(f"a solver named {info.name!r} is already registered; pass "
                         "replace=True to override it.")
    _registry[info.name] = _Entry(info, lambda: backend)
    return info


def unregister_solver(name: str) -> _Entry | None:
    """Remove a registered back-end (mainly for tests and plug-in development).

    Returns the removed entry (None if ``name`` was not registered), which
    :func:`restore_solver` puts back as it was.
    """
    return _registry.pop(name, None)


def restore_solver(entry: _Entry) -> None:
    """Put back an entry :func:`unregister_solver` removed, replacing any of its name.

    The entry keeps what it had: a built-in stays declared by the registry and imported
    on first use.
    """
    _registry[entry.info.name] = entry


@functools.cache
def _module_available(module: str) -> bool:
    # find_spec searches the file system (~50 us): once per module is enough.
    return importlib.util.find_spec(module) is not None


def _is_available(info: SolverInfo) -> bool:
    return info.module is None or _module_available(info.module)


def available_solvers(include_qpsolvers: bool = False) -> list[str]:
    """Names of the back-ends that can run here.

    Parameters
    ----------
    include_qpsolvers : bool, default False
        Also list ``qpsolvers:<name>`` for every solver qpsolvers finds installed.
    """
    _load_plugins()
    names = [name for name, entry in _registry.items() if _is_available(entry.info)]
    if include_qpsolvers:
        names += [QPSOLVERS_PREFIX + s for s in qpsolvers_solvers()]
    return names


def builtin_solvers() -> list[str]:
    """The back-ends that ship with nmpc-vpc, in table order (installed or not)."""
    return [info.name for info, _ in _BUILTINS]


def registered_solvers() -> list[str]:
    """Every registered name, installed or not."""
    _load_plugins()
    return list(_registry)


def qpsolvers_solvers() -> list[str]:
    """Names of the solvers qpsolvers finds installed (usable as ``qpsolvers:<name>``)."""
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - a declared dependency
        return []
    return sorted(qpsolvers.available_solvers)


def _unknown(name: str) -> UnknownSolverError:
    via = ", ".join(QPSOLVERS_PREFIX + s for s in qpsolvers_solvers()) or "none"
    return UnknownSolverError(
        f"unknown solver {name!r}. Available: {', '.join(available_solvers())}. Through "
        f"qpsolvers: {via}. To add one: install its package (e.g. pip install piqp, then "
        "use 'qpsolvers:piqp'), or register a Backend with nmpc_vpc.register_solver()."
    )


def _entry(name: str) -> _Entry:
    if not isinstance(name, str):
        raise UnknownSolverError(f"solver must be a name (str), got {name!r}.")
    if name.startswith(QPSOLVERS_PREFIX):
        from .qpsolvers_backend import qpsolvers_entry

        inner = name[len(QPSOLVERS_PREFIX):]
        if inner not in qpsolvers_solvers():
            raise UnknownSolverError(
                f"qpsolvers cannot reach solver {inner!r} here. qpsolvers finds: "
                f"{', '.join(qpsolvers_solvers())}. Install it (pip install {inner}) or "
                "pick one of those."
            )
        info, backend = qpsolvers_entry(inner)
        return _Entry(info, lambda: backend)
    entry = _registry.get(name)
    if entry is None:  # registered names never need the plug-ins (see the module docstring)
        _load_plugins()
        entry = _registry.get(name)
    if entry is None:
        raise _unknown(name)
    if not _is_available(entry.info):
        raise UnknownSolverError(f"solver {name!r} is registered but its package is not "
                                 f"installed: pip install {entry.info.package}")
    return entry


def solver_info(name: str) -> SolverInfo:
    """Capabilities of a solver (see :class:`SolverInfo`)."""
    return _entry(name).info


def backend_class(name: str) -> type[Backend]:
    """The :class:`Backend` subclass behind a solver name (imports it on first use)."""
    return _entry(name).load()
