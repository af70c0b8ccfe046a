"""Reading ``.npz`` files without trusting them: sizes checked before allocating,
nothing unpickled, every problem one :class:`~nmpc_vpc.errors.FileFormatError`.

The file format of :meth:`nmpc_vpc.QP.save` and :meth:`nmpc_vpc.SimResult.save` (and of
qpsolvers' ``Problem.save``) is numpy's: a zip archive of ``.npy`` arrays.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np

from .errors import FileFormatError

#: dtype kinds (``numpy.dtype.kind``) of arrays that hold real numbers.
REAL_KINDS = "biuf"
_KIND_NAMES = {"b": "booleans", "i": "integers", "u": "integers", "f": "floats",
               "U": "text"}


def read_npz(path: str | os.PathLike, what: str, kinds: dict[str, str],
              fix: str) -> dict[str, np.ndarray | None]:
    """The arrays named in ``kinds`` (name -> legal dtype kinds) of an ``.npz`` file.

    Each member's ``.npy`` header is read first (zipfile and numpy's header reader, no
    ``np.load``) and its shape times item size compared with the member's uncompressed
    size before its data are read, so that a crafted header cannot make us allocate
    what the file does not hold. A 0-d object array reads as None (qpsolvers' absent
    field); other object arrays are refused, never unpickled. Members not named are
    skipped; names missing from the file are missing from the answer. Every problem
    raises :class:`FileFormatError` naming the file (and the array).
    """
    path = Path(path)
    hint = f"give the path of {what} ({fix})"
    if not path.exists():
        raise FileFormatError(f"{path}: no such file; {hint}.", path)
    if path.is_dir():
        raise FileFormatError(f"{path} is a folder, not {what}; {hint}.", path)
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        with open(path, "rb") as fh:
            start = fh.read(4)
        what_is = ("the file is empty" if not start else "truncated or corrupt (it starts "
                   "as a zip archive but its directory is missing or broken)"
                   if start == b"PK\x03\x04" else "not an .npz archive (an .npz file is a zip "
                   "archive of .npy arrays)")
        raise FileFormatError(f"{path}: {what_is}; {hint}.", path) from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot be read ({exc.strerror or exc}); {hint}.",
                              path) from None
    except Exception as exc:  # zipfile on a crafted archive: ValueError, EOFError, ...
        raise FileFormatError(f"{path}: not a readable .npz archive ({type(exc).__name__}: "
                              f"{exc}); {hint}.", path) from None
    out: dict[str, np.ndarray | None] = {}
    with archive:
        members = {(i.filename[:-4] if i.filename.endswith(".npy") else i.filename): i
                   for i in archive.infolist()}
        for name, legal in kinds.items():
            if name in members:
                out[name] = _read_member(path, archive, members[name], name, legal)
    return out


def _read_member(path: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo, name: str,
                 legal: str) -> np.ndarray | None:
    """One ``.npy`` member of an archive, checked before its data are read."""
    from numpy.lib import format as npy

    def fail(what: str) -> FileFormatError:
        return FileFormatError(f"{path}: array {name!r} {what}", path, name)

    corrupt = "the file is truncated or corrupt; write it again."
    try:
        with archive.open(info) as fh:
            version = npy.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = npy.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = npy.read_array_header_2_0(fh)
            else:
                raise fail(f"has .npy format version {version[0]}.{version[1]}; only 1.0 and "
                           "2.0 hold the numeric arrays of this file: write it with np.savez.")
            if dtype.hasobject:
                if shape == ():
                    return None  # qpsolvers' absent field, np.array(None): not unpickled
                raise fail(f"is an object array of shape {shape}: its data could only be read "
                           "by unpickling, which nmpc-vpc never does; store it as a numeric "
                           "array (an absent field as the 0-d np.array(None)).")
            if dtype.kind not in legal or dtype.itemsize == 0:
                names = list(dict.fromkeys(_KIND_NAMES[k] for k in legal))
                names = ", ".join(names[:-1]) + " or " * (len(names) > 1) + names[-1]
                raise fail(f"has dtype {dtype}; it must hold {names}: write it again with "
                           "arrays of that type.")
            if any(d < 0 for d in shape):
                raise fail(f"has the shape {shape} in its header: {corrupt}")
            nbytes = math.prod(shape) * dtype.itemsize
            held = info.file_size - fh.tell()
            if nbytes != held:
                raise fail(f"claims shape {shape} of {dtype} ({nbytes} bytes) but holds "
                           f"{max(held, 0)} bytes of data: {corrupt}")
            data = fh.read(nbytes)  # at the end of the member: zipfile checks its CRC
    except FileFormatError:
        raise
    except MemoryError:  # a genuine array too large for this machine  # pragma: no cover
        raise
    except Exception as exc:  # BadZipFile (CRC), zlib.error, EOFError, bad header, ...
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise fail(f"cannot be read ({type(exc).__name__}: {first}): {corrupt}") from None
    if len(data) != nbytes:
        raise fail(f"holds {len(data)} of its {nbytes} bytes: {corrupt}")
    arr = np.frombuffer(data, dtype=dtype)
    return arr.reshape(shape, order="F" if fortran else "C").copy()
