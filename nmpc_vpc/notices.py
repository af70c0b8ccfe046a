"""One-line notices of slow one-time work, through :mod:`logging` (logger ``"nmpc_vpc"``).

Building a controller the first time compiles code: CasADi's build function to C
(:func:`nmpc_vpc.codegen.compile_library`) and the numba kernels of the solvers and the
compiled step. That takes seconds once and is cached on disk afterwards. When such a
compilation lasts longer than :data:`ANNOUNCE_AFTER` seconds, the logger ``"nmpc_vpc"``
says so at INFO level, with where the result is cached, and again when it is done
(compilations in a row, less than :data:`GAP` apart, count as one)::

    compiling the controller (once, cached in ~/.cache/nmpc_vpc/casadi-3.8.2) ...
    compiled in 12.3 s (cached in ~/.cache/nmpc_vpc/casadi-3.8.2, ...: next time it loads
    at once)

The command line shows these lines (``--quiet`` silences them). In a script or a notebook
they show once INFO messages of ``"nmpc_vpc"`` are shown, e.g. with
``logging.basicConfig(level=logging.INFO)`` or :func:`show_notices`.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOGGER = logging.getLogger("nmpc_vpc")
#: Seconds a compilation may take before it is announced.
ANNOUNCE_AFTER = 1.0
#: Compilations less than this many seconds apart are announced as one.
GAP = 0.25

_depth = threading.local()  # nesting, per thread: the outermost announcement speaks
_lock = threading.Lock()


class _Session:
    """Compilations in a row (less than GAP apart): one notice at the start, one at the
    end. Its timers run in their own threads, so that a notice comes when it is due."""

    def __init__(self) -> None:
        self.t0 = self.finished = 0.0
        self.where = ""
        self.caches: dict[str, None] = {}  # every cache filled, in order
        self.said = self.due = False
        self.open = 0
        self.say: threading.Timer | None = None
        self.end: threading.Timer | None = None


_session: _Session | None = None


def _say(session: _Session) -> None:
    with _lock:
        if session is not _session or session.said:
            return
        if not session.open:  # between two compilations of a row: say it at the next
            session.due = True
            return
        session.said = True
    LOGGER.info("compiling the controller (once, cached in %s) ...", session.where)


def _close(session: _Session) -> None:
    global _session
    with _lock:
        if session is not _session or session.open:
            return
        _session = None
        if session.say is not None:
            session.say.cancel()
        said = session.said
    if said:
        LOGGER.info("compiled in %.1f s (cached in %s: next time it loads at once)",
                    session.finished - session.t0, ", ".join(session.caches))


def _timer(delay: float, func, *args) -> threading.Timer:
    timer = threading.Timer(delay, func, args)
    timer.daemon = True
    timer.start()
    return timer


class Announcement:
    """A compilation that announces itself if it lasts: :meth:`start`, then :meth:`stop`.

    Nested announcements (a compilation inside another, in the same thread) are silent:
    the outermost one speaks for all; compilations in a row (less than :data:`GAP` apart)
    are announced as one.
    """

    def __init__(self, where: str | Path) -> None:
        self.where = str(where)
        self._outer = False

    def start(self) -> Announcement:
        global _session
        depth = getattr(_depth, "n", 0)
        _depth.n = depth + 1
        self._outer = depth == 0
        if not self._outer:
            return self
        with _lock:
            session = _session
            if session is None:
                session = _session = _Session()
                session.t0, session.where = time.perf_counter(), self.where
                if ANNOUNCE_AFTER > 0:
                    session.say = _timer(ANNOUNCE_AFTER, _say, session)
            elif session.end is not None:
                session.end.cancel()  # the next compilation of the same row
            session.open += 1
            session.caches[self.where] = None
        if ANNOUNCE_AFTER <= 0 or session.due:
            _say(session)
        return self

    def stop(self) -> None:
        _depth.n = max(0, getattr(_depth, "n", 1) - 1)
        if not self._outer:
            return
        with _lock:
            session = _session
            if session is None:
                return
            session.open -= 1
            if session.open == 0:
                session.finished = time.perf_counter()
                session.end = _timer(GAP, _close, session)


def flush() -> None:
    """Say now that the compilations in a row are done (if none is still running), rather
    than :data:`GAP` seconds after the last one (before a program's last output)."""
    with _lock:
        session = _session
        if session is None or session.open:
            return
        if session.end is not None:
            session.end.cancel()
    _close(session)


@contextmanager
def compiling(where: str | Path) -> Iterator[None]:
    """Announce the block (see the module docstring) if it takes longer than
    :data:`ANNOUNCE_AFTER` seconds; ``where``: the cache it fills."""
    note = Announcement(where).start()
    try:
        yield
    finally:
        note.stop()


class _Handler(logging.StreamHandler):
    """The handler :func:`show_notices` installs (recognised so that it is added once)."""


def show_notices(enabled: bool = True, stream=None) -> logging.Handler | None:
    """Show (or, with ``enabled=False``, stop showing) the INFO notices of ``"nmpc_vpc"``
    on ``stream`` (default: standard error), as bare lines. Returns the handler added."""
    for handler in [h for h in LOGGER.handlers if isinstance(h, _Handler)]:
        LOGGER.removeHandler(handler)
    if not enabled:
        return None
    handler = _Handler(stream if stream is not None else sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler.setLevel(logging.INFO)
    LOGGER.addHandler(handler)
    if LOGGER.getEffectiveLevel() > logging.INFO:
        LOGGER.setLevel(logging.INFO)
    return handler


@contextmanager
def notices_shown(enabled: bool = True, stream=None) -> Iterator[None]:
    """:func:`show_notices` for a block: the logger as it was afterwards."""
    level = LOGGER.level
    handler = show_notices(enabled, stream)
    try:
        yield
    finally:
        flush()
        if handler is not None:
            LOGGER.removeHandler(handler)
        LOGGER.setLevel(level)
