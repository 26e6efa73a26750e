"""vmdm.datasets: the restricted unpickler and the HumanAct12 converter."""
import json
import os
import pickle

import numpy as np
import pytest

import vmdm
from vmdm import datasets


def _humanact12_fixture(path, protocol=4, camera_frame=True):
    """A small humanact12poses.pkl: 3 clips of a walking SMPL body, optionally in camera axes (Y down)."""
    rng = np.random.default_rng(1)
    poses, joints, ys = [], [], []
    for i, frames in enumerate((90, 70, 40)):
        t = np.arange(frames) / 20.0
        p = np.zeros((frames, 24, 3))
        p[:, 1, 0] = 0.5 * np.sin(2 * np.pi * t)       # left hip swings
        p[:, 2, 0] = -0.5 * np.sin(2 * np.pi * t)      # right hip swings
        p[:, 0, 1] = 0.3 * i                           # some heading
        p += rng.normal(0, 0.01, p.shape)
        trans = np.stack([0.2 * t, np.full(frames, 0.9), 1.0 * t], -1)
        j = vmdm.fk(p, trans)
        if camera_frame:  # Y down, Z into the scene: the world turned by pi about X
            R = np.diag([1.0, -1.0, -1.0])
            root = vmdm.axis_angle_to_matrix(p[:, 0].copy())
            p[:, 0] = vmdm.matrix_to_axis_angle(np.einsum("ij,fjk->fik", R, root))
            j = j @ R.T
        poses.append(p.reshape(frames, 72))
        joints.append(j)
        ys.append(np.int64([1, 2, 11][i]))
    with open(path, "wb") as f:
        pickle.dump({"poses": poses, "joints3D": joints, "y": ys}, f, protocol=protocol)
    return poses, joints, ys


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_restricted_unpickler_loads_numpy_data(tmp_path, protocol):
    payload = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": [np.int64(3), 2.5, "x", (1, 2)],
               "c": np.array([1, 2], dtype=np.uint8), "d": {"nested": np.zeros((0, 3))}}
    got = datasets.restricted_loads(pickle.dumps(payload, protocol=protocol))
    assert np.array_equal(got["a"], payload["a"]) and got["a"].dtype == np.float32
    assert got["b"] == payload["b"]
    assert got["d"]["nested"].shape == (0, 3)


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_restricted_unpickler_rejects_code(tmp_path, protocol):
    marker = tmp_path / "pwned"
    evil = pickle.dumps({"poses": [np.zeros((2, 72))], "y": [_Evil(marker)]}, protocol=protocol)
    with pytest.raises(pickle.UnpicklingError, match="system"):
        datasets.restricted_loads(evil)
    assert not marker.exists(), "the payload ran"
    for module, name in [("builtins", "eval"), ("builtins", "getattr"), ("builtins", "__import__"),
                         ("numpy", "load"), ("subprocess", "Popen"), ("numpy.testing", "rundocs")]:
        crafted = b"c" + module.encode() + b"\n" + name.encode() + b"\n."  # protocol-0 GLOBAL opcode
        with pytest.raises(pickle.UnpicklingError, match=name):
            datasets.restricted_loads(crafted)


def test_humanact12_conversion_detects_up_and_labels(tmp_path):
    pkl = tmp_path / "humanact12poses.pkl"
    poses, joints, ys = _humanact12_fixture(pkl)
    out = tmp_path / "clips.npz"
    assert datasets.convert_humanact12(str(pkl), str(out)) == 3
    with np.load(out) as f:
        assert str(f["format"]) == "vmdm.motions"
        assert list(f["lengths"]) == [90, 70, 40]
        labels = [json.loads(s)["action"] for s in f["labels"]]
        assert labels == ["walk", "run", "throw"]
        p = f["poses"].astype(np.float64)
        tr = f["trans"].astype(np.float64)
    # after the conversion the body stands up along +Y again
    pos = vmdm.fk(p, tr)
    assert (pos[:, 15, 1] - pos[:, 7, 1]).min() > 1.0
    assert datasets.detect_up(np.asarray(joints[0])) == "-y"


def test_humanact12_cli_rejects_malicious_pickle(tmp_path):
    import subprocess
    import sys
    marker = tmp_path / "pwned"
    pkl = tmp_path / "humanact12poses.pkl"
    pkl.write_bytes(pickle.dumps({"poses": [], "y": _Evil(marker)}))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run(["/usr/bin/python3", "-m", "vmdm.datasets", "humanact12", "--input", str(pkl),
                           "--out", str(tmp_path / "x.npz")], capture_output=True, text=True, env=env)
    assert proc.returncode != 0
    assert "refusing" in proc.stderr
    assert not marker.exists()


# --- the restricted unpickler against hostile files (issue 13) -------------------------------
import functools  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class _Call:
    """Pickles as func(*args) (what a hostile file does with __reduce__)."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


def _gadgets(marker):
    """(id, object that would run `touch marker` or worse when unpickled, the global the file names first)."""
    import copyreg
    import operator
    cmd = f"touch {marker}"
    return [
        ("os.system", _Call(os.system, cmd), f"{os.system.__module__}.system"),
        ("subprocess.call", _Call(subprocess.call, ["touch", str(marker)]), "subprocess.call"),
        ("subprocess.Popen", _Call(subprocess.Popen, ["touch", str(marker)]), "subprocess.Popen"),
        ("eval", _Call(eval, f"__import__('os').system({cmd!r})"), "builtins.eval"),
        ("exec", _Call(exec, f"import os; os.system({cmd!r})"), "builtins.exec"),
        ("partial", _Call(functools.partial(os.system, cmd)), "functools.partial"),
        ("copyreg", _Call(copyreg._reconstructor, object, object, None), "copyreg._reconstructor"),
        ("getattr", _Call(getattr, os, "system"), "builtins.getattr"),
        ("attrgetter", _Call(operator.attrgetter("system"), os), "operator.attrgetter"),
        ("numpy.load", _Call(np.load, str(marker), None, True), f"{np.load.__module__}.load"),
        ("numpy.testing", _Call(np.testing.assert_, True), f"{np.testing.assert_.__module__}.assert_"),
        ("pickle.loads", _Call(pickle.loads, b"x"), "_pickle.loads"),
    ]


_RUNS_COMMAND = {"os.system", "subprocess.call", "subprocess.Popen", "eval", "exec", "partial"}


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_hostile_pickles_are_refused_before_running(tmp_path, protocol):
    marker = tmp_path / "pwned"
    for gid, gadget, name in _gadgets(marker):
        pkl = tmp_path / f"{gid}.pkl"
        try:
            data = pickle.dumps({"poses": [np.zeros((2, 72))], "y": [gadget]}, protocol=protocol)
        except (pickle.PicklingError, TypeError, AttributeError):
            continue  # e.g. a partial of a builtin in protocol 0/1
        pkl.write_bytes(data)
        for load in (datasets.restricted_load, datasets.read_humanact12):
            with pytest.raises(datasets.RestrictedPickleError) as info:
                load(str(pkl))
            msg = str(info.value)
            assert msg.startswith(str(pkl) + ":"), msg
            # the global the file names (protocols 0-2 write Python 2 module names, e.g. commands.call)
            import _compat_pickle
            module, attr = name.rsplit(".", 1)
            names = {name, f"{_compat_pickle.REVERSE_IMPORT_MAPPING.get(module, module)}.{attr}",
                     ".".join(_compat_pickle.REVERSE_NAME_MAPPING.get((module, attr), ()))}
            assert any(f"refusing to load global '{n}'" in msg for n in names), (gid, msg)
            assert isinstance(info.value, pickle.UnpicklingError) and isinstance(info.value, ValueError)
        assert not marker.exists(), f"{gid}: the payload ran"
        if gid in _RUNS_COMMAND and protocol == 4:  # the payload is real: plain pickle runs it
            subprocess.run([sys.executable, "-c", "import pickle,sys; pickle.load(open(sys.argv[1],'rb'))", str(pkl)],
                           capture_output=True, timeout=60, env=dict(os.environ, PYTHONPATH=""))
            assert marker.exists(), f"{gid}: the control payload did not run, the test proves nothing"
            marker.unlink()


def test_a_disallowed_global_is_refused_by_name(tmp_path):
    """The allow-list is the documented hook, pickle.Unpickler.find_class (not the private pure-Python
    unpickler): a global outside it is refused with a message naming the file and the global, and
    the module it names is never imported."""
    assert issubclass(datasets.RestrictedUnpickler, pickle.Unpickler)
    assert not issubclass(datasets.RestrictedUnpickler, pickle._Unpickler)
    with pytest.raises(datasets.RestrictedPickleError) as info:
        datasets.RestrictedUnpickler(b".", "f.pkl").find_class("os", "system")
    assert str(info.value) == ("f.pkl: refusing to load global 'os.system': this file may only hold numpy arrays "
                               "and plain builtin values (restricted unpickler)")
    assert "this" not in sys.modules  # importing `this` prints the Zen of Python: a visible side effect
    for protocol, data in ((2, b"\x80\x02cthis\ns\n)R."), (4, b"\x80\x04\x8c\x04this\x8c\x01s\x93)R.")):
        pkl = tmp_path / f"this{protocol}.pkl"
        pkl.write_bytes(data)
        with pytest.raises(datasets.RestrictedPickleError, match=r"this\d\.pkl: refusing to load global 'this\.s'"):
            datasets.restricted_load(str(pkl))
    assert "this" not in sys.modules


def _obj_array_pickle(n_shape, flags=63, items=(1, 2)):
    """A protocol-2 object array whose state claims n_shape elements (numpy 1.24 crashes on a short list)."""
    data = pickle.dumps(np.array(list(items), dtype=object), protocol=2)
    data = data.replace(b"K\x02\x85", b"K" + bytes([n_shape]) + b"\x85", 1)
    return data.replace(b"K?t", b"K" + bytes([flags]) + b"t", 1)


HOSTILE = {
    # 1 MB of TUPLE1 around None, used as a dict key: CPython hashes nested tuples recursively in C
    "deep_tuple_key": (b"\x80\x04}N" + b"\x85" * 1_000_000 + b"K\x01s.", "nested deeper than"),
    "object_array_short_list": (_obj_array_pickle(200), "object array of 200 elements needs a list of 200"),
    "object_dtype_flags_cleared": (_obj_array_pickle(2, flags=0), "may not change the size, alignment or flags"),
    "bytearray8_huge": (b"\x80\x05\x96" + (1 << 40).to_bytes(8, "little") + b".", "1099511627776 bytes in a bytearray8"),
    "bytearray_of_int": (b"\x80\x02c__builtin__\nbytearray\n\x8a\x05\x00\x00\x00\x00\x01\x85R.", "bytearray() only of"),
    "list_of_range": (b"\x80\x02c__builtin__\nlist\nc__builtin__\nxrange\n\x8a\x05\x00\x00\x00\x00\x01\x85R\x85R.",
                      "list() only of"),
    "reconstruct_huge": (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n\x8a\x05\x00\x00\x00\x00\x01"
                         b"\x85C\x01O\x87R.", "expected an empty placeholder array"),
    "ndarray_called": (b"\x80\x02cnumpy\nndarray\n\x8a\x05\x00\x00\x00\x00\x01\x85R.", "REDUCE may only call"),
    "ndarray_newobj": (b"\x80\x02cnumpy\nndarray\nK\x01\x85\x81.", "NEWOBJ"),
    "build_on_dict": (b"\x80\x02}}U\x05splitK\x01sb.", "BUILD (__setstate__) on a dict"),
    "append_to_bytearray": (b"\x80\x05\x96\x01\x00\x00\x00\x00\x00\x00\x00xK\x01a.", "APPEND on a bytearray"),
    "colliding_int_keys": (b"\x80\x04}(" + b"".join(b"\x8a\x0b" + (k * ((1 << 61) - 1)).to_bytes(11, "little", signed=True) + b"N"
                                                  for k in range(1, 25_000)) + b"u.", "dict/set entries"),
    "structured_dtype": (pickle.dumps(np.zeros(2, dtype=[("a", "f4")]), protocol=2), "only simple type codes|not supported"),
    # found by scripts/fuzz_pickle.py: pickle.Unpickler keeps the memo as an array up to the largest
    # index, so LONG_BINPUT 10^9 asks for 8 GB
    "memo_index_huge": (b"\x80\x02Nr" + (10 ** 9).to_bytes(4, "little") + b".", "memo index 1000000000"),
    "persistent_id": (b"\x80\x02U\x01xQ.", "persistent references"),
    "ext_code": (b"\x80\x02\x82\x01.", "copyreg extension codes"),
    "out_of_band": (b"\x80\x05\x97.", "out-of-band buffers"),
    "invalid_opcode": (b"\x80\x02\xff.", "opcode b'\\xff' unknown"),
    "truncated": (pickle.dumps({"poses": [np.zeros((2, 72))]}, protocol=4)[:-30], "not a valid pickle|truncated"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_pickles_fail_cleanly(tmp_path, case):
    data, pattern = HOSTILE[case]
    pkl = tmp_path / f"{case}.pkl"
    pkl.write_bytes(data)
    import time
    t0 = time.perf_counter()
    with pytest.raises(datasets.DatasetFileError) as info:
        datasets.read_humanact12(str(pkl))
    msg = str(info.value)
    assert msg.startswith(str(pkl) + ":")
    assert any(p in msg for p in pattern.split("|")), (pattern, msg)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize("case", ["deep_tuple_key", "object_array_short_list"])
def test_hostile_crash_inputs_do_crash_plain_pickle(tmp_path, case):
    """The regression inputs are real: the unrestricted unpickler dies of them (SIGSEGV)."""
    pkl = tmp_path / "x.pkl"
    pkl.write_bytes(HOSTILE[case][0])
    p = subprocess.run([sys.executable, "-c", "import pickle,sys,numpy; pickle.load(open(sys.argv[1],'rb'))", str(pkl)],
                       capture_output=True, timeout=60)
    assert p.returncode == -signal.SIGSEGV, (p.returncode, p.stderr[-500:])


def test_humanact12_structure_errors_name_the_file(tmp_path):
    cases = {
        "not_dict": [1, 2],
        "poses_not_list": {"poses": 3, "y": [1]},
        "strings": {"poses": [np.array(["a"] * 72).reshape(1, 72)], "y": [1]},
        "nan": {"poses": [np.full((1, 72), np.nan)], "y": [1]},
        "ragged": {"poses": [[[0.0] * 72, [0.0] * 3]], "y": [1]},
        "action_str": {"poses": [np.zeros((1, 72))], "y": ["walk"]},
        "action_empty": {"poses": [np.zeros((1, 72))], "y": [np.zeros(0, dtype=np.int64)]},
        "empty_clip": {"poses": [np.zeros((0, 72))], "y": [1]},
        "joints_shape": {"poses": [np.zeros((2, 72))], "joints3D": [np.zeros((3, 24, 3))], "y": [1]},
        "no_clips": {"poses": [], "y": []},
    }
    for case, obj in cases.items():
        pkl = tmp_path / f"{case}.pkl"
        pkl.write_bytes(pickle.dumps(obj, protocol=4))
        with pytest.raises(datasets.DatasetFileError) as info:
            datasets.read_humanact12(str(pkl))
        assert str(info.value).startswith(str(pkl) + ":"), (case, info.value)


def test_valid_pickles_of_every_protocol_still_load():
    from collections import OrderedDict
    payload = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": np.array(["ab", "c"]),
               "o": np.array([1, "a", None], dtype=object), "set": {1, 2}, "fs": frozenset([3]), "c": 1 + 2j,
               "b": b"by", "ba": bytearray(b"x"), "od": OrderedDict(a=1), "f": np.asfortranarray(np.ones((2, 3))),
               "sc": np.float32(2.5), "big": 10 ** 30, "be": np.array([1.5], dtype=">f8"), "r": range(3)}
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        got = datasets.restricted_loads(pickle.dumps(payload, protocol=protocol))
        for k, v in payload.items():
            if isinstance(v, np.ndarray):
                assert type(got[k]) is np.ndarray and got[k].shape == v.shape and np.array_equal(got[k], v), (protocol, k)
                assert got[k].dtype.kind == v.dtype.kind and got[k].dtype.itemsize == v.dtype.itemsize
            else:
                assert got[k] == v and type(got[k]) is type(v), (protocol, k)
        assert got["f"].flags.f_contiguous


def _run_fuzzer(tmp_path, *args, timeout=120):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    p = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "fuzz_pickle.py"), "--findings",
                        str(tmp_path / "findings"), "--corpus", str(tmp_path / "corpus"), *args],
                       capture_output=True, text=True, timeout=timeout, env=env)
    return p, json.loads(p.stdout)


def test_fuzz_pickle_smoke(tmp_path):
    """~10 s of scripts/fuzz_pickle.py: only data or DatasetFileError, no crash, hang or code run."""
    p, summary = _run_fuzzer(tmp_path, "--seconds", "10", "--batch", "1000")
    assert p.returncode == 0, (summary, p.stderr[-2000:])
    assert summary["findings"] == 0 and not summary["crashes_or_hangs"], summary
    assert summary["executions"] >= 3000 and summary["loaded"] > 0 and summary["refused"] > 0, summary


def test_fuzz_pickle_finds_what_plain_pickle_does(tmp_path):
    """The fuzzer's detectors work: against plain pickle.loads it reports commands run and foreign exceptions."""
    p, summary = _run_fuzzer(tmp_path, "--seconds", "1", "--batch", "200", "--target", "pickle")
    assert p.returncode == 1, summary
    kinds = summary["findings_by_kind"]
    assert any(k.startswith("code-execution") for k in kinds), kinds
    assert any(k.startswith("exception_") for k in kinds), kinds
