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
