"""Reading files: every problem is one FileFormatError naming the file (and the array).

``QP.load`` and ``SimResult.load`` never unpickle, and check each array's header against
the size of its data before reading it.
"""

from __future__ import annotations

import io
import json
import pickle
import tracemalloc
import zipfile

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.errors import FileFormatError, NmpcVpcError
from nmpc_vpc.sim_result import SIM_ARRAYS


def small_qp() -> nv.QP:
    return nv.QP(P=np.eye(2), q=[1.0, -1.0], G=[[1.0, 1.0]], h=[0.5], lb=[-1, -1], ub=[1, 1])


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory):
    """A run with every array: a planar reference and a Problem (the obstacles)."""
    res = nv.simulate("obstacles", solver="daqp", duration=1.0, codegen="buffer")
    assert all(getattr(res, a) is not None for a in SIM_ARRAYS)
    return res.save(tmp_path_factory.mktemp("sim") / "run.npz")


def arrays_of(path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def npy_header(shape, descr="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue()


def crafted(path, members: dict[str, bytes], method=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=method) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def assert_one_line(exc: FileFormatError, path, *fragments: str) -> None:
    text = str(exc)
    assert str(path) in text and len(text.splitlines()) == 1
    for f in fragments:
        assert f in text
    assert isinstance(exc, (NmpcVpcError, ValueError)) and exc.path == str(path)


# ------------------------------------------------------------------ not a readable archive
def bad_files(tmp_path, valid: bytes) -> dict[str, tuple]:
    """name -> (path, message fragment) of broken files made from a valid one."""
    cases = {}

    def write(name, data, fragment):
        p = tmp_path / f"{name}.npz"
        p.write_bytes(data)
        cases[name] = (p, fragment)

    write("empty", b"", "the file is empty")
    write("text", b"P = [[1, 0], [0, 1]]\nq = [0, 0]\n", "not an .npz archive")
    write("random", np.random.default_rng(0).bytes(2000), "not an .npz archive")
    write("npy", npy_header((1,)) + b"\0" * 8, "not an .npz archive")
    for n in (4, 100, len(valid) // 2, len(valid) - 1):
        write(f"truncated{n}", valid[:n], "truncated or corrupt")
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    cases["folder"] = (folder, "is a folder")
    cases["missing"] = (tmp_path / "nowhere.npz", "no such file")
    return cases


@pytest.mark.parametrize("case", ["empty", "text", "random", "npy", "truncated4",
                                  "truncated100", "truncated_half", "truncated_last",
                                  "folder", "missing"])
@pytest.mark.parametrize("kind", ["qp", "sim"])
def test_broken_files_raise_file_format_error(case, kind, tmp_path, sim_file):
    valid = (small_qp().save(tmp_path / "valid") if kind == "qp" else sim_file).read_bytes()
    cases = bad_files(tmp_path, valid)
    cases["truncated_half"] = cases.pop(f"truncated{len(valid) // 2}")
    cases["truncated_last"] = cases.pop(f"truncated{len(valid) - 1}")
    path, fragment = cases[case]
    load = nv.QP.load if kind == "qp" else nv.SimResult.load
    with pytest.raises(FileFormatError) as exc:
        load(path)
    assert_one_line(exc.value, path, fragment)


def test_a_zip_without_the_arrays(tmp_path):
    path = crafted(tmp_path / "other.npz", {"readme.txt": b"hello"})
    with pytest.raises(FileFormatError) as exc:
        nv.QP.load(path)
    assert_one_line(exc.value, path, "no array P and no array q")
    with pytest.raises(FileFormatError) as exc:
        nv.SimResult.load(path)
    assert_one_line(exc.value, path, "no array 'time', 'state', 'input' and 13 more")
    assert exc.value.field == "time"


def test_a_qp_file_without_q(tmp_path):
    np.savez(tmp_path / "noq.npz", P=np.eye(1))
    with pytest.raises(FileFormatError) as exc:
        nv.QP.load(tmp_path / "noq.npz")
    assert_one_line(exc.value, tmp_path / "noq.npz", "no array q")
    assert exc.value.field == "q"


def test_a_qp_file_is_not_a_sim_result(tmp_path):
    path = small_qp().save(tmp_path / "qp")
    with pytest.raises(FileFormatError, match="not a SimResult file"):
        nv.SimResult.load(path)


# ------------------------------------------------------------------ sizes before allocation
@pytest.mark.parametrize("method", [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED])
def test_a_header_claiming_80_gb_is_refused_without_allocating(tmp_path, method):
    huge = npy_header((10**10,)) + b"\0" * 16
    path = crafted(tmp_path / "huge.npz", {"P.npy": huge, "q.npy": huge}, method)
    tracemalloc.start()
    try:
        with pytest.raises(FileFormatError) as exc:
            nv.QP.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20
    assert_one_line(exc.value, path, "array 'P' claims shape (10000000000,) of float64",
                    "holds 16 bytes")
    assert exc.value.field == "P"


def test_a_header_claiming_less_than_the_data_is_refused(tmp_path):
    path = crafted(tmp_path / "short.npz", {"P.npy": npy_header((1, 1)) + b"\0" * 16,
                                            "q.npy": npy_header((1,)) + b"\0" * 8})
    with pytest.raises(FileFormatError, match="'P' claims shape \\(1, 1\\) of float64 "
                       "\\(8 bytes\\) but holds 16"):
        nv.QP.load(path)


def test_a_header_claiming_a_huge_sim_result_is_refused(tmp_path, sim_file):
    members = {}
    with zipfile.ZipFile(sim_file) as z:
        for name in z.namelist():
            members[name] = z.read(name)
    members["state.npy"] = npy_header((10**9, 3)) + b"\0" * 24
    path = crafted(tmp_path / "huge_sim.npz", members)
    with pytest.raises(FileFormatError, match="'state' claims shape \\(1000000000, 3\\)"):
        nv.SimResult.load(path)


def test_a_corrupt_byte_in_the_data_is_caught_by_the_crc(tmp_path):
    path = small_qp().save(tmp_path / "qp")
    data = bytearray(path.read_bytes())
    one = np.float64(1.0).tobytes()
    data[data.index(one) + 7] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError) as exc:
        nv.QP.load(path)
    assert_one_line(exc.value, path, "array 'P' cannot be read (BadZipFile: Bad CRC-32",
                    "truncated or corrupt")


def test_a_garbled_header_is_a_file_format_error(tmp_path):
    path = crafted(tmp_path / "garbled.npz", {"P.npy": b"\x93NUMPY\x01\x00\x10\x00{'descr': ??}\n",
                                              "q.npy": npy_header((1,)) + b"\0" * 8})
    with pytest.raises(FileFormatError, match="array 'P' cannot be read"):
        nv.QP.load(path)


# ------------------------------------------------------------------ object and text arrays
class _Boom:
    def __reduce__(self):
        import os

        return (os.system, ("touch BOOM_WAS_UNPICKLED",))


def test_a_0d_object_array_is_absent_and_never_unpickled(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert pickle.dumps(_Boom())  # the payload is real
    np.savez(tmp_path / "evil.npz", P=np.eye(1), q=np.zeros(1),
             G=np.array(_Boom(), dtype=object), h=np.array(None))
    qp = nv.QP.load(tmp_path / "evil.npz")
    assert qp.G is None and qp.h is None
    assert not (tmp_path / "BOOM_WAS_UNPICKLED").exists()


@pytest.mark.parametrize("shape", [(1,), (2, 2), (0,)])
def test_an_object_array_of_another_shape_is_refused(tmp_path, monkeypatch, shape):
    monkeypatch.chdir(tmp_path)
    G = np.empty(shape, dtype=object)
    G.flat[:] = [_Boom()] * G.size
    np.savez(tmp_path / "evil.npz", P=np.eye(1), q=np.zeros(1), G=G, h=np.ones(shape[:1]))
    with pytest.raises(FileFormatError) as exc:
        nv.QP.load(tmp_path / "evil.npz")
    assert_one_line(exc.value, tmp_path / "evil.npz",
                    f"array 'G' is an object array of shape {shape}", "never")
    assert exc.value.field == "G"
    assert not (tmp_path / "BOOM_WAS_UNPICKLED").exists()


@pytest.mark.parametrize(("value", "dtype"), [(np.array([["a"]]), "<U1"),
                                              (np.eye(1) * 1j, "complex128"),
                                              (np.array([[b"x"]]), "|S1")])
def test_non_numeric_qp_arrays_are_refused(tmp_path, value, dtype):
    np.savez(tmp_path / "text.npz", P=value, q=np.zeros(1))
    with pytest.raises(FileFormatError) as exc:
        nv.QP.load(tmp_path / "text.npz")
    assert_one_line(exc.value, tmp_path / "text.npz",
                    f"array 'P' has dtype {dtype}; it must hold booleans, integers or floats")


def test_qp_validation_errors_name_the_file(tmp_path):
    np.savez(tmp_path / "nan.npz", P=np.eye(2), q=np.array([0.0, np.nan]))
    with pytest.raises(nv.NonFiniteError) as exc:
        nv.QP.load(tmp_path / "nan.npz")
    assert str(exc.value).startswith(f"{tmp_path / 'nan.npz'}: QP.q[1] is nan")
    assert exc.value.field == "q" and exc.value.index == (1,)


def test_fortran_order_and_compressed_files_still_load(tmp_path):
    P = np.asfortranarray([[2.0, 1.0], [1.0, 3.0]])
    np.savez_compressed(tmp_path / "f.npz", P=P, q=np.zeros(2), lb=np.array(None))
    qp = nv.QP.load(tmp_path / "f.npz")
    np.testing.assert_array_equal(qp.P, P)
    assert qp.lb is None and qp.P.flags.writeable


# ------------------------------------------------------------------ SimResult contents
@pytest.mark.parametrize("name", [a for a in SIM_ARRAYS if a != "time"])
def test_a_sim_result_with_one_array_shortened(tmp_path, sim_file, name):
    arrays = arrays_of(sim_file)
    arrays[name] = arrays[name][:-1]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(FileFormatError) as exc:
        nv.SimResult.load(tmp_path / "short.npz")
    assert_one_line(exc.value, tmp_path / "short.npz", f"array {name!r} has shape",
                    "but 'time' has 11 samples", "SimResult.save")
    assert exc.value.field == name


@pytest.mark.parametrize(("name", "value", "fragment"), [
    ("time", np.zeros(1), "array 'time' has shape (1,)"),
    ("time", np.zeros((11, 1)), "array 'time' has shape (11, 1)"),
    ("w", np.zeros((10, 1)), "array 'w' has shape (10, 1) but 'time' has 11 samples: it must "
     "have 10 rows (one per step) and 2 columns (as 'input')"),
    ("error", np.zeros((11, 2)), "it must have 11 rows (one per sample) and 3 columns"),
    ("success", np.ones((10, 1), bool), "array 'success' has shape (10, 1)"),
    ("state", np.full((11, 3), "x"), "array 'state' has dtype <U1; it must hold booleans, "
     "integers or floats"),
    ("success", np.ones(10), "array 'success' has dtype float64; it must hold booleans"),
    ("qp_iterations", np.ones(10), "'qp_iterations' has dtype float64; it must hold integers"),
    ("status", np.ones(10), "array 'status' has dtype float64; it must hold text"),
    ("meta_json", np.array("{not json"), "array 'meta_json' is not valid JSON"),
    ("meta_json", np.array(["{}"]), "array 'meta_json' has shape (1,)"),
    ("meta_json", np.array("[1, 2]"), "must be a JSON object"),
    ("meta_json", np.array(json.dumps({"meta": {}, "limits": {"w_lb": ["a"]}})),
     'limits.w_lb = ["a"], not numbers'),
    ("meta_json", np.array(json.dumps({"meta": {"transient": "soon"}, "limits": {}})),
     "meta.transient = 'soon'"),
    ("meta_json", np.array("[" * 100000 + "]" * 100000), "meta_json"),
    ("state", np.array([None] * 11, dtype=object), "array 'state' is an object array"),
])
def test_a_sim_result_with_a_bad_array(tmp_path, sim_file, name, value, fragment):
    arrays = arrays_of(sim_file)
    arrays[name] = value
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(FileFormatError) as exc:
        nv.SimResult.load(tmp_path / "bad.npz")
    assert_one_line(exc.value, tmp_path / "bad.npz", fragment)
    assert exc.value.field == name


@pytest.mark.parametrize("name", ["state", "meta_json", "status"])
def test_a_sim_result_without_an_array(tmp_path, sim_file, name):
    arrays = arrays_of(sim_file)
    del arrays[name]
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(FileFormatError, match=f"no array '{name}': not a SimResult file"):
        nv.SimResult.load(tmp_path / "missing.npz")


def test_a_sim_result_without_check_time_still_loads(tmp_path, sim_file):
    arrays = arrays_of(sim_file)
    del arrays["check_time"]  # files written before it existed
    np.savez(tmp_path / "old.npz", **arrays)
    back = nv.SimResult.load(tmp_path / "old.npz")
    assert back.check_time is None and back.metrics == nv.SimResult.load(sim_file).metrics


# ------------------------------------------------------------------ fuzz
@pytest.mark.parametrize("kind", ["qp", "sim"])
def test_random_corruption_never_escapes_as_another_error(tmp_path, sim_file, kind):
    valid = (small_qp().save(tmp_path / "v") if kind == "qp" else sim_file).read_bytes()
    load = nv.QP.load if kind == "qp" else nv.SimResult.load
    rng = np.random.default_rng(1)
    path = tmp_path / "fuzz.npz"
    outcomes = set()
    for _ in range(300):
        data = bytearray(valid)
        for i in rng.integers(0, len(data), size=rng.integers(1, 4)):
            data[i] = int(rng.integers(0, 256))
        path.write_bytes(bytes(data))
        try:
            load(path)
            outcomes.add("loaded")
        except (FileFormatError, nv.QPValidationError) as exc:
            assert len(str(exc).splitlines()) == 1 and str(path) in str(exc)
            outcomes.add(type(exc).__name__)
    assert "FileFormatError" in outcomes
