"""The C++ .npz reader/writer against numpy: numpy reads what C++ writes, C++ reads what numpy writes."""
import zipfile

import numpy as np
import pytest

from vmdm import _core


def _arrays():
    rng = np.random.default_rng(0)
    return {
        "poses": rng.standard_normal((5, 24, 3)).astype(np.float32),
        "trans": rng.standard_normal((5, 3)),
        "clip": np.arange(7, dtype=np.int32) - 3,
        "ids": np.array([-(2 ** 62), 0, 2 ** 62], dtype=np.int64),
        "contacts": (rng.random((5, 4)) > 0.5).astype(np.uint8),
        "flags": np.array([True, False, True]),
        "fps": np.float64(30.0),
        "window": np.int64(64),
        "empty": np.zeros((0, 24, 3), np.float32),
        "vocab": np.array(["walk", "", "café ✓ 🏃", "a" * 40]),
        "meta": np.array('{"sources": ["x"], "ok": true}'),
        "pas_de_deux_é": np.arange(3, dtype=np.int16),  # a UTF-8 member name (zip's UTF-8 flag)
    }


def _check_equal(got, want):
    assert sorted(got) == sorted(want)
    for k, v in want.items():
        g = np.asarray(got[k])
        assert g.shape == np.shape(v), k
        assert g.dtype.kind == np.asarray(v).dtype.kind, (k, g.dtype)
        assert np.array_equal(g, v), k


@pytest.mark.parametrize("compress", [False, True])
def test_numpy_reads_what_cpp_writes(tmp_path, compress):
    path = tmp_path / "cpp.npz"
    _core.write_npz(str(path), _arrays(), compress=compress)
    with np.load(path) as f:
        _check_equal({k: f[k] for k in f.files}, _arrays())
        assert f["poses"].dtype == np.float32 and f["clip"].dtype == np.int32
        assert f["vocab"].dtype == np.dtype("<U40")
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None  # every CRC-32 is right
        method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
        assert all(i.compress_type == method for i in z.infolist())
        assert sorted(z.namelist()) == sorted(k + ".npy" for k in _arrays())


@pytest.mark.parametrize("writer", [np.savez, np.savez_compressed])
def test_cpp_reads_full_zip64(tmp_path, monkeypatch, writer):
    # every ZIP64 record a file over 4 GiB has (64-bit directory fields, ZIP64 end record and
    # locator), forced on a small file by lowering zipfile's limits
    monkeypatch.setattr(zipfile, "ZIP64_LIMIT", 0)
    monkeypatch.setattr(zipfile, "ZIP_FILECOUNT_LIMIT", 0)
    path = tmp_path / "zip64.npz"
    writer(path, **_arrays())
    assert b"PK\x06\x06" in path.read_bytes()
    _check_equal(_core.read_npz(str(path)), _arrays())


@pytest.mark.parametrize("writer", [np.savez, np.savez_compressed])
def test_cpp_reads_what_numpy_writes(tmp_path, writer):
    path = tmp_path / "np.npz"
    extra = {
        "big_endian": np.arange(6, dtype=">f8").reshape(2, 3),
        "fortran": np.asfortranarray(np.arange(12, dtype=np.int16).reshape(3, 4)),
        "u32": np.array([1, 2 ** 32 - 1], dtype=np.uint32),
        "i8": np.array([-128, 127], dtype=np.int8),
    }
    writer(path, **_arrays(), **extra)
    got = _core.read_npz(str(path))
    _check_equal({k: got[k] for k in _arrays()}, _arrays())
    for k, v in extra.items():
        assert np.array_equal(got[k], v), k
    assert got["fortran"].flags["C_CONTIGUOUS"]
    listing = {e["name"]: e for e in _core.list_npz(str(path))}
    assert listing["poses"]["shape"] == (5, 24, 3) and listing["poses"]["descr"] == "<f4"
    assert listing["poses"]["compressed"] == (writer is np.savez_compressed)


def test_unreadable_entries_do_not_block_the_rest(tmp_path):
    path = tmp_path / "mixed.npz"
    np.savez_compressed(path, obj=np.array([{"a": 1}], dtype=object), c=np.ones(2, np.complex64), ok=np.ones(3))
    got = _core.read_npz(str(path))
    assert list(got) == ["ok"]
    reasons = {e["name"]: e["unreadable"] for e in _core.list_npz(str(path))}
    assert "pickle" in reasons["obj"] and "<c8" in reasons["c"] and reasons["ok"] == ""
    with pytest.raises(ValueError, match="obj.*object array"):
        _core.read_npz(str(path), ["obj"])  # asked for by name: an error that says why


def test_malformed_archives_name_the_file(tmp_path):
    good = tmp_path / "good.npz"
    np.savez_compressed(good, poses=np.arange(1000, dtype=np.float32))
    data = good.read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated.npz"):
        _core.read_npz(str(tmp_path / "truncated.npz"))
    corrupt = bytearray(data)
    corrupt[60] ^= 0xFF
    (tmp_path / "corrupt.npz").write_bytes(bytes(corrupt))
    with pytest.raises(ValueError, match=r"corrupt.npz.*poses\.npy"):
        _core.read_npz(str(tmp_path / "corrupt.npz"))
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not an .npz"):
        _core.read_npz(str(tmp_path / "text.npz"))
