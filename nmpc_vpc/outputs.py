"""Output folders of the command line: which files a run wrote there, so that the next run
into the same folder replaces them instead of leaving them next to its own.

A command that writes into a folder (``run``, ``demo``, ``bench``, ``export-qps``) records
the files it wrote in :data:`MANIFEST` there. The next command writing into that folder
first removes the files of that record, and only those: files the record does not name
(yours, or those of a version of nmpc-vpc that kept no record) are left alone. A record
names paths inside its folder only; an entry that points elsewhere is ignored.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

#: The record of the files a run wrote, in the folder it wrote them to.
MANIFEST = ".nmpc-vpc-outputs.json"
#: How deep below the folder a run's files are looked for (``figures/x.png``: 2).
DEPTH = 2


def _files(folder: Path) -> dict[str, tuple[int, int, int]]:
    """The files at most :data:`DEPTH` levels down, with what tells a rewrite."""
    out: dict[str, tuple[int, int, int]] = {}
    for root, dirs, names in os.walk(folder):
        rel = Path(root).relative_to(folder)
        if len(rel.parts) >= DEPTH - 1:
            dirs[:] = []  # no deeper
        for name in names:
            path = Path(root) / name
            try:
                st = path.lstat()
            except OSError:
                continue
            out[(rel / name).as_posix()] = (st.st_mtime_ns, st.st_size, st.st_ino)
    out.pop(MANIFEST, None)
    return out


class OutputFolder:
    """A folder a command writes to: :meth:`clear_previous` before, :meth:`record` after."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._before: dict[str, tuple[int, int, int]] = {}

    def _recorded(self) -> list[Path]:
        try:
            entries = json.loads((self.path / MANIFEST).read_text(encoding="utf-8"))["files"]
        except (OSError, ValueError, KeyError, TypeError):
            return []
        root = self.path.resolve()
        paths = []
        for entry in entries if isinstance(entries, list) else []:
            if not isinstance(entry, str):
                continue
            path = self.path / entry
            try:
                inside = path.parent.resolve().is_relative_to(root)
            except OSError:
                continue
            if inside and not Path(entry).is_absolute() and ".." not in Path(entry).parts:
                paths.append(path)
        return paths

    def clear_previous(self) -> list[Path]:
        """Remove the files the previous run recorded here; returns them."""
        removed = []
        for path in self._recorded():
            if path.is_symlink() or path.is_file():
                try:
                    path.unlink()
                except OSError:
                    continue
                removed.append(path)
        for folder in sorted({p.parent for p in removed}, key=lambda p: -len(p.parts)):
            if folder != self.path:
                try:
                    folder.rmdir()  # only if the run's files were all it held
                except OSError:
                    pass
        self._before = _files(self.path)
        return removed

    def record(self, command: str = "") -> list[str]:
        """Write the record of the files written since :meth:`clear_previous`."""
        written = sorted(k for k, v in _files(self.path).items() if self._before.get(k) != v)
        try:
            (self.path / MANIFEST).write_text(json.dumps(
                {"command": command, "files": written}, indent=1) + "\n", encoding="utf-8")
        except OSError:  # a folder that stopped being writable: nothing to record
            pass
        return written
