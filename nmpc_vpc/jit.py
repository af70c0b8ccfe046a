"""numba, optional: the ``njit`` shim, compiled C callbacks, and disk-cache upkeep.

Every compiled kernel of nmpc-vpc is written in the subset of Python that numba
compiles and that also runs, unchanged, as plain Python: with numba missing or
disabled (``NMPC_VPC_NO_JIT=1``) :func:`njit` returns the function itself, so the
same code serves both. Kernels are cached on disk (numba's ``cache=True``); the two
helpers at the end keep those caches honest when a kernel's dependencies change. A
compilation of one of nmpc-vpc's kernels that lasts more than a second is announced on
the logger ``"nmpc_vpc"`` (:mod:`nmpc_vpc.notices`).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .notices import Announcement, compiling

try:  # numba is a dependency, but a broken install must not break the toolkit
    if os.environ.get("NMPC_VPC_NO_JIT"):
        raise ImportError("disabled by NMPC_VPC_NO_JIT")
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised with NMPC_VPC_NO_JIT=1
    HAVE_NUMBA = False

    def njit(*args: Any, **kwargs: Any) -> Any:  # type: ignore[no-redef]
        """numba's ``njit`` without numba: the function itself."""
        def wrap(f: Callable) -> Callable:
            return f

        return wrap if not (args and callable(args[0])) else args[0]


def _cache_path(obj: Any = None) -> str:
    """Where numba caches a kernel (a dispatcher or a cfunc): NUMBA_CACHE_DIR, or the
    ``__pycache__`` folders of the package."""
    from numba.core import config

    if config.CACHE_DIR:
        return str(config.CACHE_DIR)
    return f"{Path(__file__).parent}/**/__pycache__"


_LISTENING = False


def announce_compilations(package: str = __name__.partition(".")[0]) -> None:
    """Announce numba's compilations of the kernels of ``package`` that last (one line
    each, through :mod:`nmpc_vpc.notices`); called once, when this module is imported."""
    global _LISTENING
    if not HAVE_NUMBA or _LISTENING:
        return
    _LISTENING = True
    import threading

    from numba.core import event

    open_ = threading.local()

    class Kernels(event.Listener):
        def on_start(self, ev: Any) -> None:
            dispatcher = (ev.data or {}).get("dispatcher")
            module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
            note = (Announcement(_cache_path(dispatcher)).start()
                    if module.partition(".")[0] == package else None)
            open_.stack = [*getattr(open_, "stack", []), note]

        def on_end(self, ev: Any) -> None:
            stack = getattr(open_, "stack", [])
            note = stack.pop() if stack else None
            if note is not None:
                note.stop()

    event.register("numba:compile", Kernels())


announce_compilations()


def _digest(sources: Sequence[str]) -> str:
    return hashlib.sha256(b"".join(Path(f).read_bytes() for f in sources)).hexdigest()


def _flush_if_stale(caches: Sequence[Any], sources: Sequence[str], tag: str) -> bool:
    """Flush ``caches`` (numba cache objects) unless ``sources`` hash as last time."""
    digest = _digest(sources)
    try:
        stamp = Path(caches[0].cache_path) / f"{tag}.deps"
        if stamp.exists() and stamp.read_text() == digest:
            return False
        for cache in caches:
            cache.flush()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, stamp)  # atomic: a concurrent process reads the old or the new
    except OSError:  # pragma: no cover - read-only cache location
        return False
    return True


def _guard(cache: Any, name: str) -> None:
    """Make a damaged cache file of a kernel a recompilation, not a crash: numba reads
    its index and data with pickle and lets any error out (a truncated index, garbage)."""
    load = cache.load_overload

    def guarded(sig: Any, target_context: Any) -> Any:
        try:
            return load(sig, target_context)
        except Exception as exc:  # damaged, truncated, unreadable: compile afresh
            warnings.warn(f"nmpc-vpc: numba's disk cache of {name} is damaged "
                          f"({type(exc).__name__}); recompiling it.", RuntimeWarning,
                          stacklevel=2)
            try:
                cache.flush()
            except OSError:  # pragma: no cover - read-only cache location
                pass
            return None

    cache.load_overload = guarded


def refresh_stale_caches(namespace: dict, sources: Sequence[str], tag: str) -> bool:
    """Flush the disk caches of the cached kernels in ``namespace`` if ``sources`` changed.

    Numba discards a cached kernel when the kernel's own file changes, not when a
    kernel it calls from another file does (its code is compiled into the caller's), so
    after an edit or an upgrade of, e.g., :func:`nmpc_vpc.kkt.dense_kkt`, a caller in
    another module would keep running the old code. The hash of ``sources`` (file paths)
    is kept next to the cache, as ``<tag>.deps``; when it differs, every cached kernel of
    the module is flushed and compiles afresh. Returns whether it flushed. A cache
    directory that cannot be written is left alone (numba then cannot cache there). A
    damaged cache file met later is recompiled with a warning (:func:`guard_caches`).
    """
    if not HAVE_NUMBA:
        return False
    from numba.core.dispatcher import Dispatcher

    module = namespace["__name__"]
    guard_caches(namespace)
    caches = [v._cache for v in namespace.values()
              if isinstance(v, Dispatcher) and v.py_func.__module__ == module
              and hasattr(getattr(v, "_cache", None), "flush")]
    return bool(caches) and _flush_if_stale(caches, sources, tag)


def guard_caches(namespace: dict) -> None:
    """Make every cached kernel defined in ``namespace`` (a module's ``globals()``)
    recompile, with a one-line warning, when its disk cache is damaged."""
    if not HAVE_NUMBA:
        return
    from numba.core.dispatcher import Dispatcher

    module = namespace["__name__"]
    for v in list(namespace.values()):
        cache = getattr(v, "_cache", None)
        if (isinstance(v, Dispatcher) and v.py_func.__module__ == module
                and hasattr(cache, "load_overload")
                and not getattr(cache, "_nmpc_vpc_guard", False)):
            _guard(cache, f"{module}.{v.py_func.__name__}")
            cache._nmpc_vpc_guard = True


def cached_cfunc(signature: Any, sources: Sequence[str], tag: str, **options: Any) -> Callable:
    """``numba.cfunc(signature, cache=True)`` whose cache is flushed when ``sources``
    change (see :func:`refresh_stale_caches`): a C callback that compiled kernels call
    through its address (the stages of the compiled control step).

    A cfunc compiles when it is defined, so the check runs before: each decorated
    function keeps its own stamp, ``<tag>.deps``. ``options`` go to numba (e.g.
    ``error_model``).
    """
    def wrap(func: Callable) -> Any:
        from numba.core import sigutils
        from numba.core.ccallback import CFunc

        cf = CFunc(func, sigutils.normalize_signature(signature), locals={}, options=options)
        cf.enable_caching()
        _guard(cf._cache, f"{func.__module__}.{func.__name__}")
        _flush_if_stale([cf._cache], [*sources, func.__code__.co_filename], tag)
        with compiling(_cache_path(cf)):
            cf.compile()
        return cf

    return wrap
